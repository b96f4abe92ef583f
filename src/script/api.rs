//! The one description of the recipe API: every function's name, parameters, types and
//! documentation, and the host function that implements it.
//!
//! Both bindings register their functions by walking [`FUNCTIONS`] and [`FRAME_METHODS`], and
//! [`super::defs`] writes the editor definitions from the same tables, so a function cannot exist in
//! one language and not the other, or exist without documentation.

use super::host::Host;
use super::math;
use super::value::{Args, HostResult};

/// A parameter or result type, as the documentation and the editor definitions name it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ty {
    Str,
    Num,
    Int,
    Bool,
    Vec3,
    Quat,
    Handle,
    Sensor,
    Frame,
    /// The options map of the creation functions.
    Opts,
    SolverOpts,
    /// The options map of `calibrate`.
    CalibrateOpts,
    /// The options map of `filter`.
    FilterOpts,
    /// The options map of `prior`.
    PriorOpts,
    /// An array of joint names.
    Joints,
    /// A joint count or an array of joint names.
    Recruit,
    /// An array of numbers.
    Values,
    /// `"neutral"`, `"rest"` or a map joint name -> values.
    Reference,
    /// A vec3, a quaternion, `sensor(name)` or values, depending on the constraint.
    Goal,
    /// Support joints (array) or a point goal (vec3 / sensor).
    ComTarget,
    /// A number, vec3 or quaternion.
    Lerpable,
    /// A vec3 or quaternion.
    VecOrQuat,
    Any,
    Unit,
    /// A vec3, or unit/nil when the sample is missing.
    MaybeVec3,
    /// A quaternion, or unit/nil when missing.
    MaybeQuat,
}

impl Ty {
    /// The type in a Rhai definition file (`?` is Rhai's name for "any value").
    pub fn rhai(self) -> &'static str {
        match self {
            Ty::Str => "String",
            Ty::Num => "float",
            Ty::Int => "int",
            Ty::Bool => "bool",
            Ty::Vec3 => "Vec3",
            Ty::Quat => "Quat",
            Ty::Handle => "Handle",
            Ty::Sensor => "Sensor",
            Ty::Frame => "Frame",
            Ty::Opts | Ty::SolverOpts | Ty::CalibrateOpts | Ty::FilterOpts | Ty::PriorOpts | Ty::Reference => "Map",
            Ty::Joints | Ty::Values => "Array",
            Ty::Unit => "()",
            Ty::Recruit
            | Ty::Goal
            | Ty::ComTarget
            | Ty::Lerpable
            | Ty::VecOrQuat
            | Ty::Any
            | Ty::MaybeVec3
            | Ty::MaybeQuat => "?",
        }
    }
    /// The type in a LuaLS annotation.
    pub fn lua(self) -> &'static str {
        match self {
            Ty::Str => "string",
            Ty::Num => "number",
            Ty::Int => "integer",
            Ty::Bool => "boolean",
            Ty::Vec3 => "primo.Vec3",
            Ty::Quat => "primo.Quat",
            Ty::Handle => "primo.Handle",
            Ty::Sensor => "primo.Sensor",
            Ty::Frame => "primo.Frame",
            Ty::Opts => "primo.Options",
            Ty::SolverOpts => "primo.SolverOptions",
            Ty::CalibrateOpts => "primo.CalibrateOptions",
            Ty::FilterOpts => "primo.FilterOptions",
            Ty::PriorOpts => "primo.PriorOptions",
            Ty::Joints => "string[]",
            Ty::Recruit => "integer|string[]",
            Ty::Values => "number[]",
            Ty::Reference => "\"neutral\"|\"rest\"|table<string, number[]>",
            Ty::Goal => "primo.Vec3|primo.Quat|primo.Sensor|number[]",
            Ty::ComTarget => "string[]|primo.Vec3|primo.Sensor",
            Ty::Lerpable => "number|primo.Vec3|primo.Quat",
            Ty::VecOrQuat => "primo.Vec3|primo.Quat",
            Ty::Any => "any",
            Ty::Unit => "nil",
            Ty::MaybeVec3 => "primo.Vec3?",
            Ty::MaybeQuat => "primo.Quat?",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Group {
    Create,
    Modify,
    Sensors,
    Solver,
    Math,
    Misc,
}

impl Group {
    pub fn title(self) -> &'static str {
        match self {
            Group::Create => "Creating constraints",
            Group::Modify => "Changing constraints (applied at the frame boundary)",
            Group::Sensors => "Sensors",
            Group::Solver => "Solver",
            Group::Math => "Math helpers",
            Group::Misc => "Logging and declarations",
        }
    }
}

#[derive(Debug, Clone, Copy)]
pub struct Param {
    pub name: &'static str,
    pub ty: Ty,
    pub optional: bool,
    pub doc: &'static str,
}

pub type HostFn = fn(&mut Host, &Args) -> HostResult;

#[derive(Clone, Copy)]
pub struct ApiFn {
    pub name: &'static str,
    pub group: Group,
    pub params: &'static [Param],
    pub ret: Ty,
    pub doc: &'static str,
    pub call: HostFn,
}

/// Most values one `log(...)` call takes.
pub const MAX_LOG_VALUES: usize = 16;

impl ApiFn {
    /// `log` takes any number of values (up to [`MAX_LOG_VALUES`]), joined by spaces.
    pub fn is_variadic(&self) -> bool {
        self.name == "log"
    }
    /// Most arguments a call takes.
    pub fn max_args(&self) -> usize {
        if self.is_variadic() {
            MAX_LOG_VALUES
        } else {
            self.params.len()
        }
    }
    pub fn required(&self) -> usize {
        self.params.iter().filter(|p| !p.optional).count()
    }
    pub fn param_names(&self) -> Vec<&'static str> {
        self.params.iter().map(|p| p.name).collect()
    }
    /// `position(effector [, opts])`
    pub fn signature(&self) -> String {
        let mut s = format!("{}(", self.name);
        for (i, p) in self.params.iter().enumerate() {
            if p.optional {
                s.push_str(if i == 0 { "[" } else { " [, " });
            } else if i > 0 {
                s.push_str(", ");
            }
            s.push_str(p.name);
            if p.optional {
                s.push(']');
            }
        }
        s.push(')');
        s
    }
}

impl std::fmt::Debug for ApiFn {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.signature())
    }
}

const fn req(name: &'static str, ty: Ty, doc: &'static str) -> Param {
    Param { name, ty, optional: false, doc }
}
const fn opt(name: &'static str, ty: Ty, doc: &'static str) -> Param {
    Param { name, ty, optional: true, doc }
}

const EFFECTOR: Param = req("effector", Ty::Str, "joint name or alias (case-insensitive)");
const OPTS: Param =
    opt("opts", Ty::Opts, "options: name, priority, weight, recruit, tolerance, offset, goal, ramp, max_step, active");
const HANDLE: Param = req("h", Ty::Handle, "a constraint handle");

/// Every global function (Rhai) / member of the `primo` table (Lua).
pub static FUNCTIONS: &[ApiFn] = &[
    // ----- create
    ApiFn {
        name: "position",
        group: Group::Create,
        params: &[EFFECTOR, OPTS],
        ret: Ty::Handle,
        doc: "A point of the effector (its origin, or opts.offset in its frame) at a goal position (metres). Inactive until it has a goal.",
        call: |h, a| h.position(a),
    },
    ApiFn {
        name: "orientation",
        group: Group::Create,
        params: &[EFFECTOR, OPTS],
        ret: Ty::Handle,
        doc: "The effector's frame at a goal orientation (a quaternion, or a sensor with orientation).",
        call: |h, a| h.orientation(a),
    },
    ApiFn {
        name: "pose",
        group: Group::Create,
        params: &[EFFECTOR, OPTS],
        ret: Ty::Handle,
        doc: "Position and orientation together (6 rows). set_goal with a vec3 sets the position part, with a quaternion the orientation part.",
        call: |h, a| h.pose(a),
    },
    ApiFn {
        name: "fix_position",
        group: Group::Create,
        params: &[EFFECTOR, OPTS],
        ret: Ty::Handle,
        doc: "Holds the effector point where it was when the constraint became active (feet on the floor). Takes no goal.",
        call: |h, a| h.fix_position(a),
    },
    ApiFn {
        name: "center_of_mass",
        group: Group::Create,
        params: &[
            req("target", Ty::ComTarget, "support joints (keeps the centre of mass over their support polygon, shrunk by opts.margin, default 0.02 m) or a point goal (vec3 or sensor)"),
            opt("opts", Ty::Opts, "options; margin for a support polygon, horizontal (bool) for a point goal"),
        ],
        ret: Ty::Handle,
        doc: "The whole-body centre of mass over a support polygon, or at a point.",
        call: |h, a| h.center_of_mass(a),
    },
    ApiFn {
        name: "look_at",
        group: Group::Create,
        params: &[EFFECTOR, req("local_axis", Ty::Vec3, "the axis of the effector's frame that must point at the target"), OPTS],
        ret: Ty::Handle,
        doc: "An axis of the effector's frame points at a target (goal: vec3 or sensor). Its twist about the axis is free.",
        call: |h, a| h.look_at(a),
    },
    ApiFn {
        name: "upright",
        group: Group::Create,
        params: &[
            EFFECTOR,
            opt("opts", Ty::Opts, "options: name, priority, weight, recruit, tolerance, ramp, max_step, active, axis"),
        ],
        ret: Ty::Handle,
        doc: "An axis of the effector's frame (opts.axis; default: the one that points up in the neutral pose) along the world up; the heading is free (2 rows). Takes no goal: for setups with no sensor on the torso.",
        call: |h, a| h.upright(a),
    },
    ApiFn {
        name: "joint_target",
        group: Group::Create,
        params: &[req("joint", Ty::Str, "joint name or alias"), req("values", Ty::Values, "one value per degree of freedom (radians, metres for translations)"), OPTS],
        ret: Ty::Handle,
        doc: "Each degree of freedom of a joint at a target value.",
        call: |h, a| h.joint_target(a),
    },
    ApiFn {
        name: "posture",
        group: Group::Create,
        params: &[
            req(
                "reference",
                Ty::Reference,
                "\"neutral\" (the skeleton's standing pose), \"rest\" (every value zero), or a map joint name -> values (other joints 0)",
            ),
            req("gain", Ty::Num, "attraction per iteration, 0 to 1"),
            opt("opts", Ty::Opts, "options: name, recruit, ramp, active"),
        ],
        ret: Ty::Handle,
        doc: "The lowest-priority attraction towards a reference posture; it acts below every level. It never moves the root (the joints from the skeleton's root down to humanoid_root): a posture says how the body stands, not where or which way it faces.",
        call: |h, a| h.posture(a),
    },
    ApiFn {
        name: "lock",
        group: Group::Solver,
        params: &[req("joint", Ty::Str, "joint name or alias")],
        ret: Ty::Unit,
        doc: "Freezes a joint at its neutral value (out of the solver's scope), like the helper bones an imported rig locks by default (primo inspect lists them).",
        call: |h, a| h.set_lock(a, true),
    },
    ApiFn {
        name: "unlock",
        group: Group::Solver,
        params: &[req("joint", Ty::Str, "joint name or alias")],
        ret: Ty::Unit,
        doc: "Frees a joint the skeleton locks by default (a twist bone, a finger with a sensor on it).",
        call: |h, a| h.set_lock(a, false),
    },
    // ----- modify
    ApiFn {
        name: "set_priority",
        group: Group::Modify,
        params: &[HANDLE, req("level", Ty::Int, "1 is the highest priority")],
        ret: Ty::Unit,
        doc: "Moves a constraint to a priority level.",
        call: |h, a| h.set_priority(a),
    },
    ApiFn {
        name: "set_weight",
        group: Group::Modify,
        params: &[HANDLE, req("w", Ty::Num, "weight within its level, > 0")],
        ret: Ty::Unit,
        doc: "Sets the weight of a constraint within its level.",
        call: |h, a| h.set_weight(a),
    },
    ApiFn {
        name: "set_recruiting",
        group: Group::Modify,
        params: &[HANDLE, req("joints", Ty::Recruit, "a count of joints up the chain from the effector, or joint names")],
        ret: Ty::Unit,
        doc: "Sets the joints a constraint may move.",
        call: |h, a| h.set_recruiting(a),
    },
    ApiFn {
        name: "set_goal",
        group: Group::Modify,
        params: &[HANDLE, req("value", Ty::Goal, "vec3, quaternion, sensor(name) (follows that sensor every frame), a goal expression over sensors (evaluated every frame), values or posture reference")],
        ret: Ty::Unit,
        doc: "Sets a fixed goal, or binds the goal to a sensor or to an expression over sensors. NaN or infinite goals are an error and are not applied.",
        call: |h, a| h.set_goal(a),
    },
    ApiFn {
        name: "set_offset",
        group: Group::Modify,
        params: &[HANDLE, req("local_offset", Ty::Vec3, "point in the effector's frame, metres")],
        ret: Ty::Unit,
        doc: "Moves the controlled point of a position, pose or fix_position constraint.",
        call: |h, a| h.set_offset(a),
    },
    ApiFn {
        name: "activate",
        group: Group::Modify,
        params: &[HANDLE],
        ret: Ty::Unit,
        doc: "Switches a constraint on; it ramps in over its ramp time.",
        call: |h, a| h.activate(a),
    },
    ApiFn {
        name: "deactivate",
        group: Group::Modify,
        params: &[HANDLE],
        ret: Ty::Unit,
        doc: "Switches a constraint off; it ramps out over its ramp time.",
        call: |h, a| h.deactivate(a),
    },
    ApiFn {
        name: "remove",
        group: Group::Modify,
        params: &[HANDLE],
        ret: Ty::Unit,
        doc: "Removes a constraint; its handle becomes stale.",
        call: |h, a| h.remove(a),
    },
    ApiFn {
        name: "constraint",
        group: Group::Modify,
        params: &[req("name", Ty::Str, "the name given with opts.name")],
        ret: Ty::Handle,
        doc: "The handle of a named constraint: the way to reach constraints from on_frame (Rhai functions do not see top-level variables).",
        call: |h, a| h.registry.constraint(a),
    },
    // ----- sensors
    ApiFn {
        name: "sensor",
        group: Group::Sensors,
        params: &[req("name", Ty::Str, "sensor (marker) name or alias, case-insensitive")],
        ret: Ty::Sensor,
        doc: "A goal source for set_goal / opts.goal: the constraint follows the sensor every frame and is inactive while its sample is missing. Arithmetic and math helpers on it (s.x, s.orientation, a - b, rotate(q, v), ...) build a goal expression, which primo evaluates every frame and which keeps its last value while a sensor it reads is missing.",
        call: |h, a| h.sensor(a),
    },
    ApiFn {
        name: "sensor_alias",
        group: Group::Sensors,
        params: &[req("alias", Ty::Str, "the name the recipe uses"), req("sensor", Ty::Str, "the device's name for it")],
        ret: Ty::Unit,
        doc: "Declares another name for a sensor.",
        call: |h, a| h.frame.sensor_alias(a),
    },
    ApiFn {
        name: "filter",
        group: Group::Sensors,
        params: &[
            req("sensor", Ty::Str, "a sensor name, or \"*\" for every sensor without its own rule"),
            req("options", Ty::FilterOpts, "kind (\"one_euro\", \"lowpass\" or \"none\") and its parameters"),
        ],
        ret: Ty::Unit,
        doc: "Filters a sensor before the recipe sees it: one_euro (causal, every frame; mincutoff Hz, beta, dcutoff Hz) or lowpass (zero-phase Butterworth over the whole recording, offline runs only; cutoff Hz). primo run/eval --filter replaces these rules. See docs/filters.md.",
        call: |h, a| h.declared.filter_opts(a),
    },
    ApiFn {
        name: "device",
        group: Group::Sensors,
        params: &[req("uri", Ty::Str, "for example \"replay:walk.c3d\"")],
        ret: Ty::Unit,
        doc: "Declares the device the recipe expects (the session decides whether to use it).",
        call: |h, a| h.declared.device(a),
    },
    // ----- solver
    ApiFn {
        name: "solver",
        group: Group::Solver,
        params: &[req("options", Ty::SolverOpts, "mode (\"prioritized\" or \"baseline\"), iterations, tolerance, damping, budget_us")],
        ret: Ty::Unit,
        doc: "Solver settings for this recipe.",
        call: |h, a| h.declared.solver_opts(a),
    },
    ApiFn {
        name: "prior",
        group: Group::Solver,
        params: &[opt("options", Ty::PriorOpts, "priority, weight, model (\"knn\" or \"ridge\"), k, smoothing, contacts")],
        ret: Ty::Unit,
        doc: "Fills what no sensor decides from a pose prior learned from real motion (primo run/eval --prior FILE): planted feet held at level priority, the predicted posture as joint targets at priority + 1 (priority without contacts). Place it below every sensor constraint. Without --prior the recipe runs as if the call were absent (one warning). See docs/prior.md.",
        call: |h, a| h.declared.prior_opts(a),
    },
    ApiFn {
        name: "calibrate",
        group: Group::Solver,
        params: &[opt("options", Ty::CalibrateOpts, "recording, frames [first, last], scale, offsets, rounds")],
        ret: Ty::Unit,
        doc: "Calibrates before the first solved frame: marker offsets of the sensor-bound position constraints (and segment scales with scale: true) from frames of the calibration trial (primo run --calibration FILE, else options.recording, else the trial itself). See docs/calibration.md.",
        call: |h, a| h.declared.calibrate_opts(a),
    },
    // ----- math
    ApiFn {
        name: "vec3",
        group: Group::Math,
        params: &[req("x", Ty::Num, ""), req("y", Ty::Num, ""), req("z", Ty::Num, "")],
        ret: Ty::Vec3,
        doc: "A vector (metres for positions).",
        call: |_, a| math::m_vec3(a),
    },
    ApiFn {
        name: "quat",
        group: Group::Math,
        params: &[req("w", Ty::Num, ""), req("x", Ty::Num, ""), req("y", Ty::Num, ""), req("z", Ty::Num, "")],
        ret: Ty::Quat,
        doc: "A rotation from quaternion components (normalised).",
        call: |_, a| math::m_quat(a),
    },
    ApiFn {
        name: "quat_axis_angle",
        group: Group::Math,
        params: &[req("axis", Ty::Vec3, "rotation axis (normalised)"), req("angle", Ty::Num, "radians")],
        ret: Ty::Quat,
        doc: "A rotation about an axis.",
        call: |_, a| math::m_quat_axis_angle(a),
    },
    ApiFn {
        name: "lerp",
        group: Group::Math,
        params: &[req("a", Ty::Lerpable, ""), req("b", Ty::Lerpable, ""), req("t", Ty::Num, "0 gives a, 1 gives b")],
        ret: Ty::Lerpable,
        doc: "Linear interpolation of numbers or vectors; spherical for quaternions.",
        call: |_, a| math::m_lerp(a),
    },
    ApiFn {
        name: "dot",
        group: Group::Math,
        params: &[req("a", Ty::Vec3, ""), req("b", Ty::Vec3, "")],
        ret: Ty::Num,
        doc: "Dot product.",
        call: |_, a| math::m_dot(a),
    },
    ApiFn {
        name: "cross",
        group: Group::Math,
        params: &[req("a", Ty::Vec3, ""), req("b", Ty::Vec3, "")],
        ret: Ty::Vec3,
        doc: "Cross product.",
        call: |_, a| math::m_cross(a),
    },
    ApiFn {
        name: "normalize",
        group: Group::Math,
        params: &[req("v", Ty::VecOrQuat, "")],
        ret: Ty::VecOrQuat,
        doc: "Unit vector (or quaternion); an error for a zero vector.",
        call: |_, a| math::m_normalize(a),
    },
    ApiFn {
        name: "length",
        group: Group::Math,
        params: &[req("v", Ty::VecOrQuat, "")],
        ret: Ty::Num,
        doc: "Euclidean length.",
        call: |_, a| math::m_length(a),
    },
    ApiFn {
        name: "distance",
        group: Group::Math,
        params: &[req("a", Ty::Vec3, ""), req("b", Ty::Vec3, "")],
        ret: Ty::Num,
        doc: "Distance between two points.",
        call: |_, a| math::m_distance(a),
    },
    ApiFn {
        name: "rotate",
        group: Group::Math,
        params: &[req("q", Ty::Quat, ""), req("v", Ty::Vec3, "")],
        ret: Ty::Vec3,
        doc: "The vector v rotated by q (the same as q * v).",
        call: |_, a| math::m_rotate(a),
    },
    ApiFn {
        name: "inverse",
        group: Group::Math,
        params: &[req("q", Ty::Quat, "")],
        ret: Ty::Quat,
        doc: "The inverse rotation.",
        call: |_, a| math::m_inverse(a),
    },
    ApiFn {
        name: "deg",
        group: Group::Math,
        params: &[req("radians", Ty::Num, "")],
        ret: Ty::Num,
        doc: "Radians to degrees.",
        call: |_, a| math::m_deg(a),
    },
    ApiFn {
        name: "rad",
        group: Group::Math,
        params: &[req("degrees", Ty::Num, "")],
        ret: Ty::Num,
        doc: "Degrees to radians.",
        call: |_, a| math::m_rad(a),
    },
    // ----- misc
    ApiFn {
        name: "log",
        group: Group::Misc,
        params: &[req("message", Ty::Any, "any values (up to 16), joined by spaces; printed by the session")],
        ret: Ty::Unit,
        doc: "Adds a line to the recipe's log (print does the same).",
        call: |h, a| h.outbox.log(a),
    },
    ApiFn {
        name: "has_joint",
        group: Group::Misc,
        params: &[req("joint", Ty::Str, "joint name or alias, case-insensitive")],
        ret: Ty::Bool,
        doc: "True when the skeleton has the joint: a shared recipe can adapt to skeletons without heels, fingers, ...",
        call: |h, a| h.has_joint(a),
    },
    ApiFn {
        name: "joint_dofs",
        group: Group::Misc,
        params: &[req("joint", Ty::Str, "joint name or alias, case-insensitive")],
        ret: Ty::Int,
        doc: "The joint's number of degrees of freedom (an error for an unknown joint): a recipe can give joint values only where the skeleton's joints are the ones it was written for.",
        call: |h, a| h.joint_dofs(a),
    },
    ApiFn {
        name: "osc_send",
        group: Group::Misc,
        params: &[
            req("address", Ty::Str, "an OSC address starting with '/', for example \"/clarinet/bell_height\""),
            req("values", Ty::Any, "a number, string, bool, vec3, quaternion, or an array of these (up to 64 values)"),
        ],
        ret: Ty::Unit,
        doc: "Queues an OSC message, sent after the frame is solved to the session's --osc-out target (32-bit floats; vec3 as x y z, quaternion as w x y z).",
        call: |h, a| h.outbox.osc_send(a),
    },
];

/// Methods of the frame object passed to `on_frame` (`frame.sensor(name)`; in Lua `frame:sensor(name)`
/// works too).
pub static FRAME_METHODS: &[ApiFn] = &[
    ApiFn {
        name: "sensor",
        group: Group::Sensors,
        params: &[req("name", Ty::Str, "sensor name or alias, case-insensitive")],
        ret: Ty::MaybeVec3,
        doc: "The sensor's position in this frame, or unit/nil when its sample is missing.",
        call: |h, a| h.frame.frame_sensor(a),
    },
    ApiFn {
        name: "has",
        group: Group::Sensors,
        params: &[req("name", Ty::Str, "sensor name or alias")],
        ret: Ty::Bool,
        doc: "Whether the sensor was seen in this frame.",
        call: |h, a| h.frame.frame_has(a),
    },
    ApiFn {
        name: "orientation",
        group: Group::Sensors,
        params: &[req("name", Ty::Str, "sensor name or alias")],
        ret: Ty::MaybeQuat,
        doc: "The sensor's orientation (world from sensor), or unit/nil when missing or not measured.",
        call: |h, a| h.frame.frame_orientation(a),
    },
];

/// Read-only fields of the frame object: (name, type, doc).
pub static FRAME_FIELDS: &[(&str, Ty, &str)] =
    &[("time", Ty::Num, "device time of the frame, seconds"), ("index", Ty::Int, "frame number in the stream, from 0")];

/// The callbacks a recipe may define: (signature, doc).
pub static CALLBACKS: &[(&str, &str)] = &[
    ("on_frame(frame)", "Runs every frame, after the sensor-bound goals are updated; commands apply when it returns."),
    ("on_sensor_lost(name)", "Runs when a sensor's sample goes missing (once per change)."),
    ("on_sensor_found(name)", "Runs when a missing sensor is seen again."),
];

/// Option keys of the creation functions: (key, Lua type, doc).
pub static OPTION_KEYS: &[(&str, &str, &str)] = &[
    ("name", "string", "unique name, for constraint(name)"),
    ("priority", "integer", "priority level, 1 is highest (default 1)"),
    ("weight", "number", "weight within the level (default 1)"),
    ("recruit", "integer|string[]", "joints it may move: a count up the chain, or names (default all)"),
    ("tolerance", "number", "residual under which it is met, metres or radians (default 0.001)"),
    ("offset", "primo.Vec3", "controlled point in the effector's frame (position, pose, fix_position)"),
    ("goal", "primo.Vec3|primo.Quat|primo.Sensor|number[]", "initial goal"),
    ("ramp", "number", "seconds to ramp in and out; ramping in, the goal slides in from the effector (default 0)"),
    (
        "goal_ramp",
        "number",
        "seconds over which a goal set again after frames without one slides in from the effector (default 0)",
    ),
    ("max_step", "number", "largest error step per iteration (default 0.1)"),
    ("active", "boolean", "start switched on (default true)"),
    ("margin", "number", "center_of_mass support: inset of the support polygon, metres (default 0.02)"),
    ("horizontal", "boolean", "center_of_mass point: only the horizontal part (default false)"),
    (
        "axis",
        "primo.Vec3",
        "upright: the axis of the effector's frame kept vertical (default: the one up in the neutral pose)",
    ),
];

/// Keys of `calibrate(options)`: (key, Lua type, doc).
pub static CALIBRATE_KEYS: &[(&str, &str, &str)] = &[
    ("recording", "string", "calibration trial, relative to the recipe's folder (primo run --calibration wins)"),
    (
        "frames",
        "integer[]",
        "[first, last] frame, 0-based, inclusive (default: the whole calibration trial, or the trial's first second)",
    ),
    ("scale", "boolean", "also fit segment scales (default false)"),
    ("offsets", "boolean", "fit marker offsets (default true)"),
    ("rounds", "integer", "most rounds of posture, scales, offsets (default 6)"),
];

/// Keys of `filter(sensor, options)`: (key, Lua type, doc).
pub static FILTER_KEYS: &[(&str, &str, &str)] = &[
    ("kind", "\"one_euro\"|\"lowpass\"|\"none\"", "the filter"),
    ("mincutoff", "number", "one_euro: cut-off at rest, Hz (default 1)"),
    ("beta", "number", "one_euro: cut-off increase per m/s (or rad/s) of speed, Hz (default 20)"),
    ("dcutoff", "number", "one_euro: cut-off of the speed estimate, Hz (default 1)"),
    ("cutoff", "number", "lowpass: -3 dB frequency of the zero-phase response, Hz (default 6)"),
];

/// Keys of `prior(options)`: (key, Lua type, doc).
pub static PRIOR_KEYS: &[(&str, &str, &str)] = &[
    ("priority", "integer", "level of the planted feet; the predicted posture goes one below (default: one below the lowest constraint so far)"),
    ("weight", "number", "weight of the predicted posture's constraints (default 1)"),
    ("model", "\"knn\"|\"ridge\"", "k nearest neighbours (default) or ridge regression"),
    ("k", "integer", "knn: neighbours blended (default 64)"),
    ("lambda", "number", "ridge: regularisation relative to the features' variance (default 0.001)"),
    ("smoothing", "number", "cut-off of the prediction's smoothing, Hz (default 4; 0: none)"),
    ("contacts", "boolean", "hold the feet the prior finds planted at level priority, moving only the leg joints no sensor depends on (default true; see docs/prior.md)"),
    ("free_joints", "boolean", "set the joints no other constraint depends on to the prediction before the solve (default true)"),
    ("free_spread", "number", "with free_joints: a free joint whose predicted angle is spread by s degrees among the neighbours takes exp(-(s/free_spread)^2) of it (default 0: all of it; see docs/prior.md)"),
    ("mirror", "boolean", "also search the mirror image of every clip, left and right swapped, where the skeleton is symmetric (default false; see docs/prior.md)"),
];

/// Keys of `solver(options)`: (key, Lua type, doc).
pub static SOLVER_KEYS: &[(&str, &str, &str)] = &[
    ("mode", "\"prioritized\"|\"baseline\"", "strict priorities, or one weighted level (classical IK)"),
    ("iterations", "integer", "iteration cap per frame"),
    ("tolerance", "number", "tolerance of every constraint"),
    ("damping", "number", "largest damping"),
    ("budget_us", "integer", "time budget per frame, microseconds (online)"),
];

pub fn find(name: &str) -> Option<&'static ApiFn> {
    FUNCTIONS.iter().find(|f| f.name == name)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_contract_name_is_in_the_table() {
        for name in [
            "position",
            "orientation",
            "pose",
            "fix_position",
            "center_of_mass",
            "look_at",
            "upright",
            "joint_target",
            "posture",
            "set_priority",
            "set_weight",
            "set_recruiting",
            "set_goal",
            "set_offset",
            "activate",
            "deactivate",
            "remove",
            "constraint",
            "sensor",
            "filter",
            "solver",
            "vec3",
            "quat_axis_angle",
            "lerp",
            "dot",
            "cross",
            "normalize",
            "length",
            "rotate",
            "deg",
            "rad",
        ] {
            assert!(find(name).is_some(), "{name} missing");
        }
    }

    #[test]
    fn names_are_unique_and_optional_params_come_last() {
        for (i, f) in FUNCTIONS.iter().enumerate() {
            assert!(FUNCTIONS[i + 1..].iter().all(|g| g.name != f.name), "{} twice", f.name);
            let first_optional = f.params.iter().position(|p| p.optional).unwrap_or(f.params.len());
            assert!(f.params[first_optional..].iter().all(|p| p.optional), "{}", f.signature());
        }
        assert_eq!(find("position").map(|f| f.signature()).as_deref(), Some("position(effector [, opts])"));
    }
}
