// primo recipe API for Rhai: editor definitions.
// Generated from src/script/api.rs (primo::script::defs::rhai_definitions); do not edit.
// Regenerate with: PRIMO_BLESS=1 cargo test --test recipes_api
//
// Callbacks a recipe may define:
//   fn on_frame(frame): Runs every frame, after the sensor-bound goals are updated; commands apply when it returns.
//   fn on_sensor_lost(name): Runs when a sensor's sample goes missing (once per change).
//   fn on_sensor_found(name): Runs when a missing sensor is seen again.
// Reach constraints from callbacks by name: position("l_wrist", #{ name: "lhand" }) at the top
// level, constraint("lhand") in on_frame. Top-level constants are global::NAME in functions.
// Options of the creation functions (opts map): name, priority, weight, recruit, tolerance, offset, goal, ramp, goal_ramp, max_step, active, margin, horizontal, axis.

module static;

// ----- Creating constraints

/// A point of the effector (its origin, or opts.offset in its frame) at a goal position (metres). Inactive until it has a goal.
/// - effector: joint name or alias (case-insensitive)
fn position(effector: String) -> Handle;

/// A point of the effector (its origin, or opts.offset in its frame) at a goal position (metres). Inactive until it has a goal.
/// - effector: joint name or alias (case-insensitive)
/// - opts: options: name, priority, weight, recruit, tolerance, offset, goal, ramp, max_step, active
fn position(effector: String, opts: Map) -> Handle;

/// The effector's frame at a goal orientation (a quaternion, or a sensor with orientation).
/// - effector: joint name or alias (case-insensitive)
fn orientation(effector: String) -> Handle;

/// The effector's frame at a goal orientation (a quaternion, or a sensor with orientation).
/// - effector: joint name or alias (case-insensitive)
/// - opts: options: name, priority, weight, recruit, tolerance, offset, goal, ramp, max_step, active
fn orientation(effector: String, opts: Map) -> Handle;

/// Position and orientation together (6 rows). set_goal with a vec3 sets the position part, with a quaternion the orientation part.
/// - effector: joint name or alias (case-insensitive)
fn pose(effector: String) -> Handle;

/// Position and orientation together (6 rows). set_goal with a vec3 sets the position part, with a quaternion the orientation part.
/// - effector: joint name or alias (case-insensitive)
/// - opts: options: name, priority, weight, recruit, tolerance, offset, goal, ramp, max_step, active
fn pose(effector: String, opts: Map) -> Handle;

/// Holds the effector point where it was when the constraint became active (feet on the floor). Takes no goal.
/// - effector: joint name or alias (case-insensitive)
fn fix_position(effector: String) -> Handle;

/// Holds the effector point where it was when the constraint became active (feet on the floor). Takes no goal.
/// - effector: joint name or alias (case-insensitive)
/// - opts: options: name, priority, weight, recruit, tolerance, offset, goal, ramp, max_step, active
fn fix_position(effector: String, opts: Map) -> Handle;

/// The whole-body centre of mass over a support polygon, or at a point.
/// - target: support joints (keeps the centre of mass over their support polygon, shrunk by opts.margin, default 0.02 m) or a point goal (vec3 or sensor)
fn center_of_mass(target: ?) -> Handle;

/// The whole-body centre of mass over a support polygon, or at a point.
/// - target: support joints (keeps the centre of mass over their support polygon, shrunk by opts.margin, default 0.02 m) or a point goal (vec3 or sensor)
/// - opts: options; margin for a support polygon, horizontal (bool) for a point goal
fn center_of_mass(target: ?, opts: Map) -> Handle;

/// An axis of the effector's frame points at a target (goal: vec3 or sensor). Its twist about the axis is free.
/// - effector: joint name or alias (case-insensitive)
/// - local_axis: the axis of the effector's frame that must point at the target
fn look_at(effector: String, local_axis: Vec3) -> Handle;

/// An axis of the effector's frame points at a target (goal: vec3 or sensor). Its twist about the axis is free.
/// - effector: joint name or alias (case-insensitive)
/// - local_axis: the axis of the effector's frame that must point at the target
/// - opts: options: name, priority, weight, recruit, tolerance, offset, goal, ramp, max_step, active
fn look_at(effector: String, local_axis: Vec3, opts: Map) -> Handle;

/// An axis of the effector's frame (opts.axis; default: the one that points up in the neutral pose) along the world up; the heading is free (2 rows). Takes no goal: for setups with no sensor on the torso.
/// - effector: joint name or alias (case-insensitive)
fn upright(effector: String) -> Handle;

/// An axis of the effector's frame (opts.axis; default: the one that points up in the neutral pose) along the world up; the heading is free (2 rows). Takes no goal: for setups with no sensor on the torso.
/// - effector: joint name or alias (case-insensitive)
/// - opts: options: name, priority, weight, recruit, tolerance, ramp, max_step, active, axis
fn upright(effector: String, opts: Map) -> Handle;

/// Each degree of freedom of a joint at a target value.
/// - joint: joint name or alias
/// - values: one value per degree of freedom (radians, metres for translations)
fn joint_target(joint: String, values: Array) -> Handle;

/// Each degree of freedom of a joint at a target value.
/// - joint: joint name or alias
/// - values: one value per degree of freedom (radians, metres for translations)
/// - opts: options: name, priority, weight, recruit, tolerance, offset, goal, ramp, max_step, active
fn joint_target(joint: String, values: Array, opts: Map) -> Handle;

/// The lowest-priority attraction towards a reference posture; it acts below every level. It never moves the root (the joints from the skeleton's root down to humanoid_root): a posture says how the body stands, not where or which way it faces.
/// - reference: "neutral" (the skeleton's standing pose), "rest" (every value zero), or a map joint name -> values (other joints 0)
/// - gain: attraction per iteration, 0 to 1
fn posture(reference: Map, gain: float) -> Handle;

/// The lowest-priority attraction towards a reference posture; it acts below every level. It never moves the root (the joints from the skeleton's root down to humanoid_root): a posture says how the body stands, not where or which way it faces.
/// - reference: "neutral" (the skeleton's standing pose), "rest" (every value zero), or a map joint name -> values (other joints 0)
/// - gain: attraction per iteration, 0 to 1
/// - opts: options: name, recruit, ramp, active
fn posture(reference: Map, gain: float, opts: Map) -> Handle;


// ----- Changing constraints (applied at the frame boundary)

/// Moves a constraint to a priority level.
/// - h: a constraint handle
/// - level: 1 is the highest priority
fn set_priority(h: Handle, level: int) -> ();

/// Sets the weight of a constraint within its level.
/// - h: a constraint handle
/// - w: weight within its level, > 0
fn set_weight(h: Handle, w: float) -> ();

/// Sets the joints a constraint may move.
/// - h: a constraint handle
/// - joints: a count of joints up the chain from the effector, or joint names
fn set_recruiting(h: Handle, joints: ?) -> ();

/// Sets a fixed goal, or binds the goal to a sensor or to an expression over sensors. NaN or infinite goals are an error and are not applied.
/// - h: a constraint handle
/// - value: vec3, quaternion, sensor(name) (follows that sensor every frame), a goal expression over sensors (evaluated every frame), values or posture reference
fn set_goal(h: Handle, value: ?) -> ();

/// Moves the controlled point of a position, pose or fix_position constraint.
/// - h: a constraint handle
/// - local_offset: point in the effector's frame, metres
fn set_offset(h: Handle, local_offset: Vec3) -> ();

/// Switches a constraint on; it ramps in over its ramp time.
/// - h: a constraint handle
fn activate(h: Handle) -> ();

/// Switches a constraint off; it ramps out over its ramp time.
/// - h: a constraint handle
fn deactivate(h: Handle) -> ();

/// Removes a constraint; its handle becomes stale.
/// - h: a constraint handle
fn remove(h: Handle) -> ();

/// The handle of a named constraint: the way to reach constraints from on_frame (Rhai functions do not see top-level variables).
/// - name: the name given with opts.name
fn constraint(name: String) -> Handle;


// ----- Sensors

/// A goal source for set_goal / opts.goal: the constraint follows the sensor every frame and is inactive while its sample is missing. Arithmetic and math helpers on it (s.x, s.orientation, a - b, rotate(q, v), ...) build a goal expression, which primo evaluates every frame and which keeps its last value while a sensor it reads is missing.
/// - name: sensor (marker) name or alias, case-insensitive
fn sensor(name: String) -> Sensor;

/// Declares another name for a sensor.
/// - alias: the name the recipe uses
/// - sensor: the device's name for it
fn sensor_alias(alias: String, sensor: String) -> ();

/// Filters a sensor before the recipe sees it: one_euro (causal, every frame; mincutoff Hz, beta, dcutoff Hz) or lowpass (zero-phase Butterworth over the whole recording, offline runs only; cutoff Hz). primo run/eval --filter replaces these rules. See docs/filters.md.
/// - sensor: a sensor name, or "*" for every sensor without its own rule
/// - options: kind ("one_euro", "lowpass" or "none") and its parameters
fn filter(sensor: String, options: Map) -> ();

/// Declares the device the recipe expects (the session decides whether to use it).
/// - uri: for example "replay:walk.c3d"
fn device(uri: String) -> ();


// ----- Solver

/// Freezes a joint at its neutral value (out of the solver's scope), like the helper bones an imported rig locks by default (primo inspect lists them).
/// - joint: joint name or alias
fn lock(joint: String) -> ();

/// Frees a joint the skeleton locks by default (a twist bone, a finger with a sensor on it).
/// - joint: joint name or alias
fn unlock(joint: String) -> ();

/// Solver settings for this recipe.
/// - options: mode ("prioritized" or "baseline"), iterations, tolerance, damping, budget_us
fn solver(options: Map) -> ();

/// Fills what no sensor decides from a pose prior learned from real motion (primo run/eval --prior FILE): planted feet held at level priority, the predicted posture as joint targets at priority + 1 (priority without contacts). Place it below every sensor constraint. Without --prior the recipe runs as if the call were absent (one warning). See docs/prior.md.
fn prior() -> ();

/// Fills what no sensor decides from a pose prior learned from real motion (primo run/eval --prior FILE): planted feet held at level priority, the predicted posture as joint targets at priority + 1 (priority without contacts). Place it below every sensor constraint. Without --prior the recipe runs as if the call were absent (one warning). See docs/prior.md.
/// - options: priority, weight, model ("knn" or "ridge"), k, smoothing, contacts
fn prior(options: Map) -> ();

/// Calibrates before the first solved frame: marker offsets of the sensor-bound position constraints (and segment scales with scale: true) from frames of the calibration trial (primo run --calibration FILE, else options.recording, else the trial itself). See docs/calibration.md.
fn calibrate() -> ();

/// Calibrates before the first solved frame: marker offsets of the sensor-bound position constraints (and segment scales with scale: true) from frames of the calibration trial (primo run --calibration FILE, else options.recording, else the trial itself). See docs/calibration.md.
/// - options: recording, frames [first, last], scale, offsets, rounds
fn calibrate(options: Map) -> ();


// ----- Math helpers

/// A vector (metres for positions).
fn vec3(x: float, y: float, z: float) -> Vec3;

/// A rotation from quaternion components (normalised).
fn quat(w: float, x: float, y: float, z: float) -> Quat;

/// A rotation about an axis.
/// - axis: rotation axis (normalised)
/// - angle: radians
fn quat_axis_angle(axis: Vec3, angle: float) -> Quat;

/// Linear interpolation of numbers or vectors; spherical for quaternions.
/// - t: 0 gives a, 1 gives b
fn lerp(a: ?, b: ?, t: float) -> ?;

/// Dot product.
fn dot(a: Vec3, b: Vec3) -> float;

/// Cross product.
fn cross(a: Vec3, b: Vec3) -> Vec3;

/// Unit vector (or quaternion); an error for a zero vector.
fn normalize(v: ?) -> ?;

/// Euclidean length.
fn length(v: ?) -> float;

/// Distance between two points.
fn distance(a: Vec3, b: Vec3) -> float;

/// The vector v rotated by q (the same as q * v).
fn rotate(q: Quat, v: Vec3) -> Vec3;

/// The inverse rotation.
fn inverse(q: Quat) -> Quat;

/// Radians to degrees.
fn deg(radians: float) -> float;

/// Degrees to radians.
fn rad(degrees: float) -> float;


// ----- Logging and declarations

/// Adds a line to the recipe's log (print does the same).
/// - message: any values (up to 16), joined by spaces; printed by the session
fn log(message: ?) -> ();

/// Adds a line to the recipe's log (print does the same).
fn log(message: ?, more: ?) -> ();

/// True when the skeleton has the joint: a shared recipe can adapt to skeletons without heels, fingers, ...
/// - joint: joint name or alias, case-insensitive
fn has_joint(joint: String) -> bool;

/// The joint's number of degrees of freedom (an error for an unknown joint): a recipe can give joint values only where the skeleton's joints are the ones it was written for.
/// - joint: joint name or alias, case-insensitive
fn joint_dofs(joint: String) -> int;

/// Queues an OSC message, sent after the frame is solved to the session's --osc-out target (32-bit floats; vec3 as x y z, quaternion as w x y z).
/// - address: an OSC address starting with '/', for example "/clarinet/bell_height"
/// - values: a number, string, bool, vec3, quaternion, or an array of these (up to 64 values)
fn osc_send(address: String, values: ?) -> ();


// ----- The frame passed to on_frame

/// device time of the frame, seconds
fn get time(frame: Frame) -> float;

/// frame number in the stream, from 0
fn get index(frame: Frame) -> int;

/// The sensor's position in this frame, or unit/nil when its sample is missing.
/// - name: sensor name or alias, case-insensitive
fn sensor(frame: Frame, name: String) -> ?;

/// Whether the sensor was seen in this frame.
/// - name: sensor name or alias
fn has(frame: Frame, name: String) -> bool;

/// The sensor's orientation (world from sensor), or unit/nil when missing or not measured.
/// - name: sensor name or alias
fn orientation(frame: Frame, name: String) -> ?;

// ----- Vec3 and Quat

/// Component x of a vector.
fn get x(v: Vec3) -> float;

fn set x(v: Vec3, value: float);

/// Component y of a vector.
fn get y(v: Vec3) -> float;

fn set y(v: Vec3, value: float);

/// Component z of a vector.
fn get z(v: Vec3) -> float;

fn set z(v: Vec3, value: float);

/// Component w of a quaternion.
fn get w(q: Quat) -> float;

/// Component x of a quaternion.
fn get x(q: Quat) -> float;

/// Component y of a quaternion.
fn get y(q: Quat) -> float;

/// Component z of a quaternion.
fn get z(q: Quat) -> float;

/// Vector sum.
op +(Vec3, Vec3) -> Vec3;

/// Vector difference.
op -(Vec3, Vec3) -> Vec3;

/// Negated vector.
op -(Vec3) -> Vec3;

/// Vector scaled.
op *(Vec3, float) -> Vec3;

/// Vector scaled.
op *(float, Vec3) -> Vec3;

/// Vector divided by a number.
op /(Vec3, float) -> Vec3;

/// The vector rotated.
op *(Quat, Vec3) -> Vec3;

/// Rotations composed (the right one first).
op *(Quat, Quat) -> Quat;

/// The script-level id of a constraint handle.
fn get id(h: Handle) -> int;
