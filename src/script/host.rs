//! The host side of the recipe API, written once for both languages: the [`Host`] that a recipe's
//! interpreter calls into, composed of one room per job, and the calls that create and change
//! constraints.
//!
//! A binding (Rhai or Lua) converts its script values into [`Value`]s, calls one entry of
//! [`super::api::FUNCTIONS`] with the [`Host`] locked, and converts the result back. Everything a
//! recipe can do is therefore validated on this side, with the same messages in both languages, and
//! the two languages cannot drift apart in what they accept.
//!
//! The rooms:
//! - `registry.rs`: the constraints (ids, command queue, journal, commit and rollback, sensor
//!   bindings, installation into a session's task set);
//! - `frame_view.rs`: the current sensor frame, its validity events and the sensor aliases;
//! - `declarations.rs`: what the recipe declares about its session (devices, filters,
//!   calibration, solver, prior);
//! - `outbox.rs`: log lines and OSC messages, bounded;
//! - `value.rs`, `joints.rs`, `suggest.rs`, `math.rs`: the conversions and
//!   checks every call shares.
//!
//! What stays here is what needs several rooms at once: the creation calls (they parse options
//! against the skeleton and register the result), the change calls (they check a handle in the
//! registry and validate the new value for its kind), and the frame boundary, which hands the frame
//! view's clock and samples to the registry.

use super::declarations::Declarations;
use super::frame_view::{FrameView, SensorEvent};
use super::goal_expr::ExprKind;
use super::joints::Joints;
use super::outbox::Outbox;
use super::registry::{apply_goal, set_offset, Binding, Change, Goal, Kind, NewConstraint, Registry};
use super::suggest::closest;
use super::value::{finite_vec3, priority, unit_quat, weight, Args, HostError, HostResult, Value};
use crate::frame::SensorFrame;
use crate::skeleton::Skeleton;
use crate::tasks::{ComTarget, Task, TaskKind, TaskSet};
use glam::{DQuat, DVec3};
use std::path::PathBuf;
use std::sync::{Arc, Mutex, MutexGuard};

/// The host shared between the interpreter's registered functions and the [`super::Recipe`].
pub(crate) type SharedHost = Arc<Mutex<Host>>;

/// Locks the host. A poisoned lock (a panic elsewhere while it was held) still gives the data: the
/// host's invariants are restored at every frame boundary, and a recipe must never take the session
/// down.
pub(crate) fn lock(host: &SharedHost) -> MutexGuard<'_, Host> {
    host.lock().unwrap_or_else(|e| e.into_inner())
}

/// The language-neutral state behind a recipe's interpreter. See the module documentation.
pub struct Host {
    skeleton: Skeleton,
    pub(crate) registry: Registry,
    pub(crate) frame: FrameView,
    pub(crate) declared: Declarations,
    pub(crate) outbox: Outbox,
    /// Every file the recipe loaded (the recipe first); `files_changed` tells the recipe to copy it.
    pub files: Vec<PathBuf>,
    pub files_changed: bool,
}

impl Host {
    pub fn new(skeleton: &Skeleton, recipe_file: PathBuf) -> Self {
        Host {
            skeleton: skeleton.clone(),
            registry: Registry::default(),
            frame: FrameView::default(),
            declared: Declarations::default(),
            outbox: Outbox::default(),
            files: vec![recipe_file],
            files_changed: true,
        }
    }

    /// The skeleton seen through the names a recipe writes.
    fn joints(&self) -> Joints<'_> {
        Joints { skeleton: &self.skeleton }
    }

    // ----- creation -----------------------------------------------------------------------------

    /// Validates a goal value for a kind; returns the change to queue.
    fn goal_change(&self, func: &str, kind: Kind, joint: Option<usize>, v: &Value) -> Result<Change, HostError> {
        let wrong = |expected: &str| {
            HostError(format!(
                "{func}: the goal of a {} constraint must be {expected}, got {}",
                kind.name(),
                v.describe()
            ))
        };
        match (kind, v) {
            (Kind::FixPosition, _) => Err(HostError(format!(
                "{func}: a fix_position constraint holds the point where it was when it became active; it takes no goal"
            ))),
            (Kind::ComSupport, _) => Err(HostError(format!(
                "{func}: a center_of_mass support constraint follows its support joints; it takes no goal"
            ))),
            (Kind::Upright, _) => Err(HostError(format!(
                "{func}: an upright constraint keeps its axis along the world up; it takes no goal"
            ))),
            (_, Value::Sensor(name)) if kind.needs() != 0 => Ok(Change::Bind(Binding::Sensor(name.clone()))),
            (Kind::Position | Kind::LookAt | Kind::ComPoint | Kind::Orientation, Value::Expr(e)) => {
                let wanted = if kind == Kind::Orientation { ExprKind::Quat } else { ExprKind::Vec3 };
                if e.kind() != wanted {
                    return Err(wrong(if wanted == ExprKind::Quat {
                        "a quaternion, sensor(name) or a quaternion expression"
                    } else {
                        "a vec3, sensor(name) or a vec3 expression"
                    }));
                }
                Ok(Change::Bind(Binding::Expr(e.compile().map_err(|m| HostError(format!("{func}: {m}")))?)))
            }
            (Kind::Pose, Value::Expr(_)) => Err(HostError(format!(
                "{func}: a pose constraint takes no goal expression; bind a position and an orientation constraint instead"
            ))),
            (Kind::Position | Kind::LookAt | Kind::ComPoint | Kind::Pose, Value::Vec3(p)) => {
                Ok(Change::Goal(Goal::Point(finite_vec3(func, "goal", *p)?)))
            }
            (Kind::Orientation | Kind::Pose, Value::Quat(q)) => {
                Ok(Change::Goal(Goal::Rotation(unit_quat(func, "goal", *q)?)))
            }
            (Kind::JointTarget { .. }, _) => {
                let j = joint.unwrap_or(0);
                Ok(Change::Goal(Goal::Values(self.joints().joint_values(func, j, v)?)))
            }
            (Kind::Posture, _) => Ok(Change::Goal(Goal::Values(self.joints().reference(func, v)?))),
            (Kind::Position | Kind::LookAt | Kind::ComPoint, _) => Err(wrong("a vec3 or sensor(name)")),
            (Kind::Orientation, _) => Err(wrong("a quaternion or sensor(name)")),
            (Kind::Pose, _) => Err(wrong("a vec3, a quaternion or sensor(name)")),
        }
    }

    /// Creates a constraint from a kind and its options map; returns its handle.
    fn create(
        &mut self,
        func: &'static str,
        kind: Kind,
        task_kind: TaskKind,
        label: String,
        opts: &[(String, Value)],
    ) -> HostResult {
        let allowed: &[&str] = match kind {
            Kind::Position | Kind::Pose => &COMMON_WITH_OFFSET_GOAL,
            Kind::FixPosition => &COMMON_WITH_OFFSET,
            Kind::Orientation | Kind::LookAt | Kind::JointTarget { .. } => &COMMON_WITH_GOAL,
            Kind::ComPoint => &COM_POINT,
            Kind::ComSupport => &COM_SUPPORT,
            Kind::Posture => &POSTURE_OPTS,
            Kind::Upright => &UPRIGHT_OPTS,
        };
        for (key, _) in opts {
            if !allowed.contains(&key.as_str()) {
                return Err(unknown_option(func, key, allowed, kind));
            }
        }
        let effector = task_kind.effector();
        let joint = if let Kind::JointTarget { .. } = kind { effector } else { None };
        let mut task = Task::new(task_kind);
        let mut name = None;
        let mut changes = Vec::new();
        let mut enabled = true;
        let mut goal_ramp_s = 0.0;
        for (key, v) in opts {
            let bad =
                |expected: &str| HostError(format!("{func}: option {key} must be {expected}, got {}", v.describe()));
            let num = || v.as_f64().filter(|x| x.is_finite());
            match key.as_str() {
                "name" => {
                    let Value::Str(s) = v else { return Err(bad("a string")) };
                    if s.is_empty() {
                        return Err(HostError(format!("{func}: option name must not be empty")));
                    }
                    if let Some(other) = self.registry.constraint_id(s) {
                        return Err(HostError(format!(
                            "{func}: a constraint named '{s}' already exists (#{other}); names must be unique"
                        )));
                    }
                    name = Some(s.clone());
                }
                "priority" => task.priority = priority(func, v)?,
                "weight" => task.weight = weight(func, v)?,
                "recruit" => task.recruiting = self.joints().recruiting(func, kind.without_effector(), v)?,
                "tolerance" => task.tolerance = num().filter(|x| *x >= 0.0).ok_or_else(|| bad("a number >= 0"))?,
                "ramp" => task.ramp_s = num().filter(|x| *x >= 0.0).ok_or_else(|| bad("a number of seconds >= 0"))?,
                "goal_ramp" => {
                    if !crate::tasks::blends_goal(&task.kind) {
                        return Err(HostError(format!(
                            "{func}: option goal_ramp does not apply to a {} constraint (it needs a point or rotation goal)",
                            kind.name()
                        )));
                    }
                    goal_ramp_s = num().filter(|x| *x >= 0.0).ok_or_else(|| bad("a number of seconds >= 0"))?;
                }
                "max_step" => task.max_step = num().filter(|x| *x > 0.0).ok_or_else(|| bad("a number > 0"))?,
                "offset" => {
                    let Value::Vec3(o) = v else { return Err(bad("a vec3")) };
                    set_offset(&mut task.kind, finite_vec3(func, "offset", *o)?);
                }
                "goal" => changes.push(self.goal_change(func, kind, joint, v)?),
                "active" => {
                    let Value::Bool(b) = v else { return Err(bad("a boolean")) };
                    enabled = *b;
                }
                "margin" => {
                    let m = num().ok_or_else(|| bad("a number (metres)"))?;
                    if let TaskKind::CenterOfMass(ComTarget::Support { margin_m, .. }) = &mut task.kind {
                        *margin_m = m;
                    }
                }
                "axis" => {
                    let Value::Vec3(axis) = v else { return Err(bad("a vec3")) };
                    let axis = finite_vec3(func, "axis", *axis)?;
                    if axis.length() < 1e-12 {
                        return Err(HostError(format!("{func}: option axis must not be the zero vector")));
                    }
                    if let TaskKind::Upright { local_axis, .. } = &mut task.kind {
                        *local_axis = axis.normalize();
                    }
                }
                "horizontal" => {
                    let Value::Bool(b) = v else { return Err(bad("a boolean")) };
                    if let TaskKind::CenterOfMass(ComTarget::Point { horizontal_only, .. }) = &mut task.kind {
                        *horizontal_only = *b;
                    }
                }
                _ => return Err(unknown_option(func, key, allowed, kind)),
            }
        }
        let mut binding = None;
        let mut parts = 0;
        for change in changes {
            match change {
                Change::Bind(s) => binding = Some(s),
                Change::Goal(g) => parts |= apply_goal(&mut task.kind, &g),
                _ => {}
            }
        }
        task.name = name.clone();
        task.enabled = enabled;
        let missing = binding.is_some() || parts & kind.needs() != kind.needs();
        task.goal_missing = missing;
        task.activation = if enabled && !missing { 1.0 } else { 0.0 };
        let id = self.registry.create(NewConstraint { name, kind, effector, label, goal_ramp_s, task, binding, parts });
        Ok(Value::Handle(id))
    }

    fn effector_kind(&mut self, a: &Args, kind: Kind) -> HostResult {
        let j = self.joints().joint(a.func, a.str(0)?)?;
        let opts = a.map(1)?;
        let task_kind = match kind {
            Kind::Position => TaskKind::Position { effector: j, local_offset_m: DVec3::ZERO, goal_m: DVec3::ZERO },
            Kind::Orientation => TaskKind::Orientation { effector: j, goal: DQuat::IDENTITY },
            Kind::Pose => {
                TaskKind::Pose { effector: j, local_offset_m: DVec3::ZERO, goal_m: DVec3::ZERO, goal: DQuat::IDENTITY }
            }
            _ => TaskKind::FixPosition { effector: j, local_offset_m: DVec3::ZERO, held_m: None },
        };
        let label = format!("{}({})", kind.name(), self.joints().joint_name(j));
        self.create(a.func, kind, task_kind, label, opts)
    }

    pub fn position(&mut self, a: &Args) -> HostResult {
        self.effector_kind(a, Kind::Position)
    }
    pub fn orientation(&mut self, a: &Args) -> HostResult {
        self.effector_kind(a, Kind::Orientation)
    }
    pub fn pose(&mut self, a: &Args) -> HostResult {
        self.effector_kind(a, Kind::Pose)
    }
    pub fn fix_position(&mut self, a: &Args) -> HostResult {
        self.effector_kind(a, Kind::FixPosition)
    }

    pub fn center_of_mass(&mut self, a: &Args) -> HostResult {
        let opts = a.map(1)?;
        match a.value(0, "an array of support joint names, a vec3 or sensor(name)")? {
            v @ Value::Array(_) => {
                let joints = self.joints().joint_list(a.func, "support joints", v)?;
                let label = format!(
                    "center_of_mass(support {})",
                    joints.iter().map(|&j| self.joints().joint_name(j)).collect::<Vec<_>>().join(", ")
                );
                let kind = TaskKind::CenterOfMass(ComTarget::Support { joints, margin_m: 0.02 });
                self.create(a.func, Kind::ComSupport, kind, label, opts)
            }
            v @ (Value::Vec3(_) | Value::Sensor(_) | Value::Expr(_)) => {
                let kind = TaskKind::CenterOfMass(ComTarget::Point { goal_m: DVec3::ZERO, horizontal_only: false });
                let label = "center_of_mass(point)".to_string();
                // The first argument is the goal: validated and queued like `opts.goal`.
                let mut with_goal: Vec<(String, Value)> = opts.to_vec();
                if with_goal.iter().any(|(k, _)| k == "goal") {
                    return Err(a.err("the goal is given twice (first argument and option goal)"));
                }
                with_goal.push(("goal".into(), v.clone()));
                self.create(a.func, Kind::ComPoint, kind, label, &with_goal)
            }
            _ => Err(a.bad(0, "an array of support joint names, a vec3 or sensor(name)")),
        }
    }

    pub fn look_at(&mut self, a: &Args) -> HostResult {
        let j = self.joints().joint(a.func, a.str(0)?)?;
        let axis = finite_vec3(a.func, "local_axis", a.vec3(1)?)?;
        if axis.length() < 1e-12 {
            return Err(a.err("local_axis must not be the zero vector"));
        }
        let kind = TaskKind::LookAt { effector: j, local_axis: axis.normalize(), target_m: DVec3::ZERO };
        let label = format!("look_at({})", self.joints().joint_name(j));
        self.create(a.func, Kind::LookAt, kind, label, a.map(2)?)
    }

    /// `upright(joint [, opts])`: the axis `opts.axis` of the joint's frame (default: the one that
    /// points up in the neutral pose) along the world up, heading free.
    pub fn upright(&mut self, a: &Args) -> HostResult {
        let j = self.joints().joint(a.func, a.str(0)?)?;
        let local_axis = crate::tasks::upright::default_local_axis(&self.skeleton, j);
        let kind = TaskKind::Upright { effector: j, local_axis };
        let label = format!("upright({})", self.joints().joint_name(j));
        self.create(a.func, Kind::Upright, kind, label, a.map(1)?)
    }

    pub fn joint_target(&mut self, a: &Args) -> HostResult {
        let j = self.joints().joint(a.func, a.str(0)?)?;
        let dofs = self.skeleton.joint(j).dofs.len();
        if dofs == 0 {
            return Err(a.err(format!("joint '{}' has no degree of freedom", self.joints().joint_name(j))));
        }
        let values = self.joints().joint_values(a.func, j, a.value(1, "an array of numbers (radians)")?)?;
        let label = format!("joint_target({})", self.joints().joint_name(j));
        self.create(a.func, Kind::JointTarget { dofs }, TaskKind::JointTarget { joint: j, values }, label, a.map(2)?)
    }

    pub fn posture(&mut self, a: &Args) -> HostResult {
        let reference =
            self.joints().reference(a.func, a.value(0, "\"neutral\", \"rest\" or a map of joint values")?)?;
        let gain = a.num(1)?;
        if gain < 0.0 {
            return Err(a.err(format!("gain must be >= 0, got {gain}")));
        }
        let label = match a.opt(0) {
            Some(Value::Str(s)) if s == "neutral" => "posture(neutral)".to_string(),
            Some(Value::Str(_)) => "posture(rest)".to_string(),
            _ => "posture(reference)".to_string(),
        };
        self.create(a.func, Kind::Posture, TaskKind::Posture { reference, gain }, label, a.map(2)?)
    }

    // ----- changes ------------------------------------------------------------------------------

    pub fn set_priority(&mut self, a: &Args) -> HostResult {
        let id = a.handle(0)?;
        self.registry.live(a.func, id)?;
        let p = priority(a.func, a.value(1, "a priority level (1 is highest)")?)?;
        self.registry.change(id, Change::Priority(p))
    }
    pub fn set_weight(&mut self, a: &Args) -> HostResult {
        let id = a.handle(0)?;
        self.registry.live(a.func, id)?;
        let w = weight(a.func, a.value(1, "a weight > 0")?)?;
        self.registry.change(id, Change::Weight(w))
    }
    pub fn set_recruiting(&mut self, a: &Args) -> HostResult {
        let id = a.handle(0)?;
        let (kind, _) = self.registry.live(a.func, id)?;
        let r = self.joints().recruiting(
            a.func,
            kind.without_effector(),
            a.value(1, "a joint count or an array of joint names")?,
        )?;
        self.registry.change(id, Change::Recruiting(r))
    }
    pub fn set_goal(&mut self, a: &Args) -> HostResult {
        let id = a.handle(0)?;
        let (kind, joint) = self.registry.live(a.func, id)?;
        let v = a.value(1, "a goal (vec3, quaternion, sensor(name) or values)")?;
        let change = self.goal_change(a.func, kind, joint, v)?;
        self.registry.change(id, change)
    }
    pub fn set_offset(&mut self, a: &Args) -> HostResult {
        let id = a.handle(0)?;
        let (kind, _) = self.registry.live(a.func, id)?;
        if !kind.has_offset() {
            return Err(a.err(format!("a {} constraint has no local offset", kind.name())));
        }
        let o = finite_vec3(a.func, "local_offset", a.vec3(1)?)?;
        self.registry.change(id, Change::Offset(o))
    }
    pub fn activate(&mut self, a: &Args) -> HostResult {
        let id = a.handle(0)?;
        self.registry.live(a.func, id)?;
        self.registry.change(id, Change::Activate)
    }
    pub fn deactivate(&mut self, a: &Args) -> HostResult {
        let id = a.handle(0)?;
        self.registry.live(a.func, id)?;
        self.registry.change(id, Change::Deactivate)
    }
    pub fn remove(&mut self, a: &Args) -> HostResult {
        let id = a.handle(0)?;
        self.registry.live(a.func, id)?;
        self.registry.change(id, Change::Remove)
    }
    pub fn sensor(&mut self, a: &Args) -> HostResult {
        let name = a.str(0)?;
        if name.is_empty() {
            return Err(a.err("the sensor name is empty"));
        }
        Ok(Value::Sensor(name.to_string()))
    }

    // ----- skeleton queries and declarations that name joints ------------------------------------

    pub fn has_joint(&mut self, a: &Args) -> HostResult {
        Ok(Value::Bool(self.skeleton.joint_index(a.str(0)?).is_some()))
    }

    pub fn joint_dofs(&mut self, a: &Args) -> HostResult {
        let j = self.joints().joint(a.func, a.str(0)?)?;
        Ok(Value::Int(self.skeleton.joint(j).dofs.len() as i64))
    }

    /// `lock(joint)` / `unlock(joint)`: overrides the skeleton's default lock of one joint (see
    /// [`crate::rig::helpers`]); the last call for a joint wins.
    pub fn set_lock(&mut self, a: &Args, locked: bool) -> HostResult {
        let joints = Joints { skeleton: &self.skeleton };
        self.declared.set_lock(a, locked, joints)
    }

    // ----- the frame boundary -------------------------------------------------------------------

    /// Copies the frame into the frame view; returns the sensors whose validity changed.
    pub fn begin_frame(&mut self, frame: &SensorFrame) -> Vec<SensorEvent> {
        self.frame.begin(frame)
    }

    /// Applies the queued commands to the committed constraints and, when given, to the session's set.
    pub fn commit(&mut self, tasks: Option<&mut TaskSet>) {
        self.registry.commit(tasks, self.frame.frames_seen());
    }

    /// Drops everything a failed callback queued and undoes its registry changes.
    pub fn rollback(&mut self) {
        self.registry.rollback();
    }

    /// Moves every sensor-bound goal to its sensor's sample now, or marks it missing (and counts).
    pub fn apply_bindings(&mut self, tasks: &mut TaskSet) {
        self.registry.apply_bindings(tasks, &mut self.frame);
    }

    /// Replaces the content of `tasks` with the committed constraints.
    pub fn install(&mut self, tasks: &mut TaskSet) {
        self.registry.install(tasks);
    }

    /// A listing of the constraints by priority level, for `primo check`.
    pub fn describe(&self, tasks: Option<&TaskSet>) -> String {
        self.registry.describe(tasks, self.joints())
    }
}

// ----- the option tables of the creation functions -----------------------------------------

const COMMON: [&str; 8] = ["name", "priority", "weight", "recruit", "tolerance", "ramp", "max_step", "active"];
const COMMON_WITH_GOAL: [&str; 10] =
    ["name", "priority", "weight", "recruit", "tolerance", "ramp", "max_step", "active", "goal", "goal_ramp"];
const COMMON_WITH_OFFSET: [&str; 9] =
    ["name", "priority", "weight", "recruit", "tolerance", "ramp", "max_step", "active", "offset"];
const COMMON_WITH_OFFSET_GOAL: [&str; 11] =
    ["name", "priority", "weight", "recruit", "tolerance", "ramp", "max_step", "active", "offset", "goal", "goal_ramp"];
const COM_POINT: [&str; 11] = [
    "name",
    "priority",
    "weight",
    "recruit",
    "tolerance",
    "ramp",
    "max_step",
    "active",
    "goal",
    "horizontal",
    "goal_ramp",
];
const COM_SUPPORT: [&str; 9] =
    ["name", "priority", "weight", "recruit", "tolerance", "ramp", "max_step", "active", "margin"];
const POSTURE_OPTS: [&str; 4] = ["name", "recruit", "ramp", "active"];
const UPRIGHT_OPTS: [&str; 9] =
    ["name", "priority", "weight", "recruit", "tolerance", "ramp", "max_step", "active", "axis"];
/// Every option key of the creation functions (for the editor definitions).
pub const ALL_OPTIONS: [&str; 14] = [
    "name",
    "priority",
    "weight",
    "recruit",
    "tolerance",
    "offset",
    "goal",
    "ramp",
    "max_step",
    "active",
    "margin",
    "horizontal",
    "goal_ramp",
    "axis",
];

fn unknown_option(func: &str, key: &str, allowed: &[&str], kind: Kind) -> HostError {
    if ALL_OPTIONS.contains(&key) || COMMON.contains(&key) {
        return HostError(format!("{func}: option '{key}' does not apply to a {} constraint", kind.name()));
    }
    match closest(key, allowed.iter().copied()) {
        Some(s) => HostError(format!("{func}: unknown option '{key}' (did you mean '{s}'?)")),
        None => HostError(format!("{func}: unknown option '{key}' (options: {})", allowed.join(", "))),
    }
}
