---@meta primo
-- primo recipe API for Lua: LuaLS definitions.
-- Generated from src/script/api.rs (primo::script::defs::lua_definitions); do not edit.
-- Regenerate with: PRIMO_BLESS=1 cargo test --test recipes_api
--
-- Callbacks a recipe may define as globals:
--   function on_frame(frame): Runs every frame, after the sensor-bound goals are updated; commands apply when it returns.
--   function on_sensor_lost(name): Runs when a sensor's sample goes missing (once per change).
--   function on_sensor_found(name): Runs when a missing sensor is seen again.
-- Reach constraints from callbacks by name: primo.position("l_wrist", { name = "lhand" }) at the
-- top level, primo.constraint("lhand") in on_frame.

---A vector (metres for positions). Operators: + - (vectors), * / (numbers), unary -.
---@class primo.Vec3
---@field x number
---@field y number
---@field z number
---@operator add(primo.Vec3): primo.Vec3
---@operator sub(primo.Vec3): primo.Vec3
---@operator mul(number): primo.Vec3
---@operator div(number): primo.Vec3
---@operator unm: primo.Vec3

---A rotation (unit quaternion). q * v rotates a vector, q1 * q2 composes.
---@class primo.Quat
---@field w number
---@field x number
---@field y number
---@field z number
---@operator mul(primo.Vec3): primo.Vec3
---@operator mul(primo.Quat): primo.Quat

---A goal source made by primo.sensor(name).
---@class primo.Sensor
---@field name string

---A constraint handle. The constraint functions are also methods: h:set_goal(v).
---@class primo.Handle
---@field id integer
---@field set_priority fun(self: primo.Handle, level: integer)
---@field set_weight fun(self: primo.Handle, w: number)
---@field set_recruiting fun(self: primo.Handle, joints: integer|string[])
---@field set_goal fun(self: primo.Handle, value: primo.Vec3|primo.Quat|primo.Sensor|number[])
---@field set_offset fun(self: primo.Handle, local_offset: primo.Vec3)
---@field activate fun(self: primo.Handle)
---@field deactivate fun(self: primo.Handle)
---@field remove fun(self: primo.Handle)

---Options of the creation functions.
---@class primo.Options
---@field name? string unique name, for constraint(name)
---@field priority? integer priority level, 1 is highest (default 1)
---@field weight? number weight within the level (default 1)
---@field recruit? integer|string[] joints it may move: a count up the chain, or names (default all)
---@field tolerance? number residual under which it is met, metres or radians (default 0.001)
---@field offset? primo.Vec3 controlled point in the effector's frame (position, pose, fix_position)
---@field goal? primo.Vec3|primo.Quat|primo.Sensor|number[] initial goal
---@field ramp? number seconds to ramp in and out; ramping in, the goal slides in from the effector (default 0)
---@field goal_ramp? number seconds over which a goal set again after frames without one slides in from the effector (default 0)
---@field max_step? number largest error step per iteration (default 0.1)
---@field active? boolean start switched on (default true)
---@field margin? number center_of_mass support: inset of the support polygon, metres (default 0.02)
---@field horizontal? boolean center_of_mass point: only the horizontal part (default false)
---@field axis? primo.Vec3 upright: the axis of the effector's frame kept vertical (default: the one up in the neutral pose)

---Options of primo.solver.
---@class primo.SolverOptions
---@field mode? "prioritized"|"baseline" strict priorities, or one weighted level (classical IK)
---@field iterations? integer iteration cap per frame
---@field tolerance? number tolerance of every constraint
---@field damping? number largest damping
---@field budget_us? integer time budget per frame, microseconds (online)

---Options of primo.filter.
---@class primo.FilterOptions
---@field kind? "one_euro"|"lowpass"|"none" the filter
---@field mincutoff? number one_euro: cut-off at rest, Hz (default 1)
---@field beta? number one_euro: cut-off increase per m/s (or rad/s) of speed, Hz (default 20)
---@field dcutoff? number one_euro: cut-off of the speed estimate, Hz (default 1)
---@field cutoff? number lowpass: -3 dB frequency of the zero-phase response, Hz (default 6)

---Options of primo.prior.
---@class primo.PriorOptions
---@field priority? integer level of the planted feet; the predicted posture goes one below (default: one below the lowest constraint so far)
---@field weight? number weight of the predicted posture's constraints (default 1)
---@field model? "knn"|"ridge" k nearest neighbours (default) or ridge regression
---@field k? integer knn: neighbours blended (default 64)
---@field lambda? number ridge: regularisation relative to the features' variance (default 0.001)
---@field smoothing? number cut-off of the prediction's smoothing, Hz (default 4; 0: none)
---@field contacts? boolean hold the feet the prior finds planted at level priority, moving only the leg joints no sensor depends on (default true; see docs/prior.md)
---@field free_joints? boolean set the joints no other constraint depends on to the prediction before the solve (default true)
---@field free_spread? number with free_joints: a free joint whose predicted angle is spread by s degrees among the neighbours takes exp(-(s/free_spread)^2) of it (default 0: all of it; see docs/prior.md)
---@field mirror? boolean also search the mirror image of every clip, left and right swapped, where the skeleton is symmetric (default false; see docs/prior.md)

---Options of primo.calibrate.
---@class primo.CalibrateOptions
---@field recording? string calibration trial, relative to the recipe's folder (primo run --calibration wins)
---@field frames? integer[] [first, last] frame, 0-based, inclusive (default: the whole calibration trial, or the trial's first second)
---@field scale? boolean also fit segment scales (default false)
---@field offsets? boolean fit marker offsets (default true)
---@field rounds? integer most rounds of posture, scales, offsets (default 6)

---The frame passed to on_frame. Methods work as frame.sensor(name) and frame:sensor(name).
---@class primo.Frame
---@field time number device time of the frame, seconds
---@field index integer frame number in the stream, from 0
---@field sensor fun(name: string): primo.Vec3? The sensor's position in this frame, or unit/nil when its sample is missing.
---@field has fun(name: string): boolean Whether the sensor was seen in this frame.
---@field orientation fun(name: string): primo.Quat? The sensor's orientation (world from sensor), or unit/nil when missing or not measured.

---The recipe API.
primo = {}

-- ----- Creating constraints

--- A point of the effector (its origin, or opts.offset in its frame) at a goal position (metres). Inactive until it has a goal.
---@param effector string joint name or alias (case-insensitive)
---@param opts? primo.Options options: name, priority, weight, recruit, tolerance, offset, goal, ramp, max_step, active
---@return primo.Handle
function primo.position(effector, opts) end

--- The effector's frame at a goal orientation (a quaternion, or a sensor with orientation).
---@param effector string joint name or alias (case-insensitive)
---@param opts? primo.Options options: name, priority, weight, recruit, tolerance, offset, goal, ramp, max_step, active
---@return primo.Handle
function primo.orientation(effector, opts) end

--- Position and orientation together (6 rows). set_goal with a vec3 sets the position part, with a quaternion the orientation part.
---@param effector string joint name or alias (case-insensitive)
---@param opts? primo.Options options: name, priority, weight, recruit, tolerance, offset, goal, ramp, max_step, active
---@return primo.Handle
function primo.pose(effector, opts) end

--- Holds the effector point where it was when the constraint became active (feet on the floor). Takes no goal.
---@param effector string joint name or alias (case-insensitive)
---@param opts? primo.Options options: name, priority, weight, recruit, tolerance, offset, goal, ramp, max_step, active
---@return primo.Handle
function primo.fix_position(effector, opts) end

--- The whole-body centre of mass over a support polygon, or at a point.
---@param target string[]|primo.Vec3|primo.Sensor support joints (keeps the centre of mass over their support polygon, shrunk by opts.margin, default 0.02 m) or a point goal (vec3 or sensor)
---@param opts? primo.Options options; margin for a support polygon, horizontal (bool) for a point goal
---@return primo.Handle
function primo.center_of_mass(target, opts) end

--- An axis of the effector's frame points at a target (goal: vec3 or sensor). Its twist about the axis is free.
---@param effector string joint name or alias (case-insensitive)
---@param local_axis primo.Vec3 the axis of the effector's frame that must point at the target
---@param opts? primo.Options options: name, priority, weight, recruit, tolerance, offset, goal, ramp, max_step, active
---@return primo.Handle
function primo.look_at(effector, local_axis, opts) end

--- An axis of the effector's frame (opts.axis; default: the one that points up in the neutral pose) along the world up; the heading is free (2 rows). Takes no goal: for setups with no sensor on the torso.
---@param effector string joint name or alias (case-insensitive)
---@param opts? primo.Options options: name, priority, weight, recruit, tolerance, ramp, max_step, active, axis
---@return primo.Handle
function primo.upright(effector, opts) end

--- Each degree of freedom of a joint at a target value.
---@param joint string joint name or alias
---@param values number[] one value per degree of freedom (radians, metres for translations)
---@param opts? primo.Options options: name, priority, weight, recruit, tolerance, offset, goal, ramp, max_step, active
---@return primo.Handle
function primo.joint_target(joint, values, opts) end

--- The lowest-priority attraction towards a reference posture; it acts below every level. It never moves the root (the joints from the skeleton's root down to humanoid_root): a posture says how the body stands, not where or which way it faces.
---@param reference "neutral"|"rest"|table<string, number[]> "neutral" (the skeleton's standing pose), "rest" (every value zero), or a map joint name -> values (other joints 0)
---@param gain number attraction per iteration, 0 to 1
---@param opts? primo.Options options: name, recruit, ramp, active
---@return primo.Handle
function primo.posture(reference, gain, opts) end


-- ----- Changing constraints (applied at the frame boundary)

--- Moves a constraint to a priority level.
---@param h primo.Handle a constraint handle
---@param level integer 1 is the highest priority
function primo.set_priority(h, level) end

--- Sets the weight of a constraint within its level.
---@param h primo.Handle a constraint handle
---@param w number weight within its level, > 0
function primo.set_weight(h, w) end

--- Sets the joints a constraint may move.
---@param h primo.Handle a constraint handle
---@param joints integer|string[] a count of joints up the chain from the effector, or joint names
function primo.set_recruiting(h, joints) end

--- Sets a fixed goal, or binds the goal to a sensor or to an expression over sensors. NaN or infinite goals are an error and are not applied.
---@param h primo.Handle a constraint handle
---@param value primo.Vec3|primo.Quat|primo.Sensor|number[] vec3, quaternion, sensor(name) (follows that sensor every frame), a goal expression over sensors (evaluated every frame), values or posture reference
function primo.set_goal(h, value) end

--- Moves the controlled point of a position, pose or fix_position constraint.
---@param h primo.Handle a constraint handle
---@param local_offset primo.Vec3 point in the effector's frame, metres
function primo.set_offset(h, local_offset) end

--- Switches a constraint on; it ramps in over its ramp time.
---@param h primo.Handle a constraint handle
function primo.activate(h) end

--- Switches a constraint off; it ramps out over its ramp time.
---@param h primo.Handle a constraint handle
function primo.deactivate(h) end

--- Removes a constraint; its handle becomes stale.
---@param h primo.Handle a constraint handle
function primo.remove(h) end

--- The handle of a named constraint: the way to reach constraints from on_frame (Rhai functions do not see top-level variables).
---@param name string the name given with opts.name
---@return primo.Handle
function primo.constraint(name) end


-- ----- Sensors

--- A goal source for set_goal / opts.goal: the constraint follows the sensor every frame and is inactive while its sample is missing. Arithmetic and math helpers on it (s.x, s.orientation, a - b, rotate(q, v), ...) build a goal expression, which primo evaluates every frame and which keeps its last value while a sensor it reads is missing.
---@param name string sensor (marker) name or alias, case-insensitive
---@return primo.Sensor
function primo.sensor(name) end

--- Declares another name for a sensor.
---@param alias string the name the recipe uses
---@param sensor string the device's name for it
function primo.sensor_alias(alias, sensor) end

--- Filters a sensor before the recipe sees it: one_euro (causal, every frame; mincutoff Hz, beta, dcutoff Hz) or lowpass (zero-phase Butterworth over the whole recording, offline runs only; cutoff Hz). primo run/eval --filter replaces these rules. See docs/filters.md.
---@param sensor string a sensor name, or "*" for every sensor without its own rule
---@param options primo.FilterOptions kind ("one_euro", "lowpass" or "none") and its parameters
function primo.filter(sensor, options) end

--- Declares the device the recipe expects (the session decides whether to use it).
---@param uri string for example "replay:walk.c3d"
function primo.device(uri) end


-- ----- Solver

--- Freezes a joint at its neutral value (out of the solver's scope), like the helper bones an imported rig locks by default (primo inspect lists them).
---@param joint string joint name or alias
function primo.lock(joint) end

--- Frees a joint the skeleton locks by default (a twist bone, a finger with a sensor on it).
---@param joint string joint name or alias
function primo.unlock(joint) end

--- Solver settings for this recipe.
---@param options primo.SolverOptions mode ("prioritized" or "baseline"), iterations, tolerance, damping, budget_us
function primo.solver(options) end

--- Fills what no sensor decides from a pose prior learned from real motion (primo run/eval --prior FILE): planted feet held at level priority, the predicted posture as joint targets at priority + 1 (priority without contacts). Place it below every sensor constraint. Without --prior the recipe runs as if the call were absent (one warning). See docs/prior.md.
---@param options? primo.PriorOptions priority, weight, model ("knn" or "ridge"), k, smoothing, contacts
function primo.prior(options) end

--- Calibrates before the first solved frame: marker offsets of the sensor-bound position constraints (and segment scales with scale: true) from frames of the calibration trial (primo run --calibration FILE, else options.recording, else the trial itself). See docs/calibration.md.
---@param options? primo.CalibrateOptions recording, frames [first, last], scale, offsets, rounds
function primo.calibrate(options) end


-- ----- Math helpers

--- A vector (metres for positions).
---@param x number
---@param y number
---@param z number
---@return primo.Vec3
function primo.vec3(x, y, z) end

--- A rotation from quaternion components (normalised).
---@param w number
---@param x number
---@param y number
---@param z number
---@return primo.Quat
function primo.quat(w, x, y, z) end

--- A rotation about an axis.
---@param axis primo.Vec3 rotation axis (normalised)
---@param angle number radians
---@return primo.Quat
function primo.quat_axis_angle(axis, angle) end

--- Linear interpolation of numbers or vectors; spherical for quaternions.
---@param a number|primo.Vec3|primo.Quat
---@param b number|primo.Vec3|primo.Quat
---@param t number 0 gives a, 1 gives b
---@return number|primo.Vec3|primo.Quat
function primo.lerp(a, b, t) end

--- Dot product.
---@param a primo.Vec3
---@param b primo.Vec3
---@return number
function primo.dot(a, b) end

--- Cross product.
---@param a primo.Vec3
---@param b primo.Vec3
---@return primo.Vec3
function primo.cross(a, b) end

--- Unit vector (or quaternion); an error for a zero vector.
---@param v primo.Vec3|primo.Quat
---@return primo.Vec3|primo.Quat
function primo.normalize(v) end

--- Euclidean length.
---@param v primo.Vec3|primo.Quat
---@return number
function primo.length(v) end

--- Distance between two points.
---@param a primo.Vec3
---@param b primo.Vec3
---@return number
function primo.distance(a, b) end

--- The vector v rotated by q (the same as q * v).
---@param q primo.Quat
---@param v primo.Vec3
---@return primo.Vec3
function primo.rotate(q, v) end

--- The inverse rotation.
---@param q primo.Quat
---@return primo.Quat
function primo.inverse(q) end

--- Radians to degrees.
---@param radians number
---@return number
function primo.deg(radians) end

--- Degrees to radians.
---@param degrees number
---@return number
function primo.rad(degrees) end


-- ----- Logging and declarations

--- Adds a line to the recipe's log (print does the same).
---@param message any any values (up to 16), joined by spaces; printed by the session
---@param ... any more values
function primo.log(message, ...) end

--- True when the skeleton has the joint: a shared recipe can adapt to skeletons without heels, fingers, ...
---@param joint string joint name or alias, case-insensitive
---@return boolean
function primo.has_joint(joint) end

--- The joint's number of degrees of freedom (an error for an unknown joint): a recipe can give joint values only where the skeleton's joints are the ones it was written for.
---@param joint string joint name or alias, case-insensitive
---@return integer
function primo.joint_dofs(joint) end

--- Queues an OSC message, sent after the frame is solved to the session's --osc-out target (32-bit floats; vec3 as x y z, quaternion as w x y z).
---@param address string an OSC address starting with '/', for example "/clarinet/bell_height"
---@param values any a number, string, bool, vec3, quaternion, or an array of these (up to 64 values)
function primo.osc_send(address, values) end

