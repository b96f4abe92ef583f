//! The host side of the recipe API, written once for both languages.
//!
//! A binding (Rhai or Lua) converts its script values into [`Value`]s, calls one entry of
//! [`super::api::FUNCTIONS`] with the [`Host`] locked, and converts the result back. Everything a
//! recipe can do is therefore validated here, with the same messages in both languages, and the two
//! languages cannot drift apart in what they accept.
//!
//! What the host keeps:
//! - a **registry** of script-level constraint ids (`u64`, counted from 1 and never reused) with what
//!   a script may still do with each: a handle is a plain id, so a stale one is detected here
//!   ("constraint #7 was removed") and a forged one cannot exist;
//! - a **command queue**: every call that changes a constraint is validated at once (the error points
//!   at the line that made it) but only recorded; [`Host::commit`] applies the queue at the frame
//!   boundary to the recipe's own copy of its constraints (the *shadow* set, used by `install` and
//!   `describe`) and to the session's [`TaskSet`]. A callback that fails is rolled back as a whole
//!   ([`Host::rollback`]): its constraints keep the goals of the last good frame;
//! - **sensor bindings** (`set_goal(h, sensor(name))`), refreshed every frame by
//!   [`Host::apply_bindings`] whatever the callbacks did, so a recipe error never freezes the
//!   constraints that follow sensors;
//! - the current [`SensorFrame`] (a reused copy) for `frame.sensor(...)`, with a name cache;
//! - what the recipe declared: solver options, log lines, devices and sensor aliases.
//!
//! A constraint without a goal yet (a `position` created without `goal`, before any `set_goal`) or
//! whose bound sensor is missing has `goal_missing` set, so the session's ramps take it out of the
//! solve; with no ramp the activation is switched at once (the same convention as
//! [`TaskSet::activate`]).

use super::suggest::closest;
use super::value::{finite_vec3, priority, unit_quat, weight, Args, HostError, HostResult, Value, MAX_PRIORITY};
use super::RecipeSolverOptions;
use crate::frame::SensorFrame;
use crate::posture::Posture;
use crate::skeleton::Skeleton;
use crate::solver::SolverMode;
use crate::tasks::{ComTarget, Recruiting, Task, TaskHandle, TaskKind, TaskSet};
use glam::{DQuat, DVec3};
use std::collections::HashMap;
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

/// Log lines kept between two `take_logs` calls; older ones are dropped and counted.
const MAX_LOG_LINES: usize = 1000;

/// Messages one frame may queue with `osc_send`; more are dropped and counted (a runaway loop in a
/// callback must not flood the network).
pub const MAX_OSC_PER_FRAME: usize = 256;
/// Values in one `osc_send` message.
const MAX_OSC_VALUES: usize = 64;

/// One OSC argument queued by a recipe.
#[derive(Debug, Clone, PartialEq)]
pub enum OscValue {
    Float(f32),
    Int(i32),
    Str(String),
    Bool(bool),
}

/// A message queued by `osc_send`, sent by the session after the frame is solved.
#[derive(Debug, Clone, PartialEq)]
pub struct OscOutgoing {
    pub address: String,
    pub values: Vec<OscValue>,
}

fn flatten_osc(a: &Args, v: &Value, out: &mut Vec<OscValue>, depth: usize) -> Result<(), HostError> {
    let too_many = || a.err(format!("at most {MAX_OSC_VALUES} values per message"));
    let push = |out: &mut Vec<OscValue>, x: OscValue| {
        if out.len() >= MAX_OSC_VALUES {
            Err(too_many())
        } else {
            out.push(x);
            Ok(())
        }
    };
    match v {
        Value::Float(x) => push(out, OscValue::Float(*x as f32)),
        Value::Int(n) => match i32::try_from(*n) {
            Ok(n) => push(out, OscValue::Int(n)),
            Err(_) => push(out, OscValue::Float(*n as f32)),
        },
        Value::Bool(b) => push(out, OscValue::Bool(*b)),
        Value::Str(s) => push(out, OscValue::Str(s.clone())),
        Value::Vec3(p) => p.to_array().iter().try_for_each(|x| push(out, OscValue::Float(*x as f32))),
        Value::Quat(q) => [q.w, q.x, q.y, q.z].iter().try_for_each(|x| push(out, OscValue::Float(*x as f32))),
        Value::Array(items) if depth == 0 => items.iter().try_for_each(|x| flatten_osc(a, x, out, depth + 1)),
        other => Err(a.err(format!(
            "values must be numbers, strings, bools, vec3s, quaternions or one array of these, got {}",
            other.describe()
        ))),
    }
}

/// What a constraint is, as far as validating calls on it goes.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    Position,
    Orientation,
    Pose,
    FixPosition,
    ComPoint,
    ComSupport,
    LookAt,
    Upright,
    JointTarget { dofs: usize },
    Posture,
}

/// Goal parts a kind needs before it can be solved (bit 1: a point, bit 2: a rotation).
const POINT: u8 = 1;
const ROTATION: u8 = 2;

impl Kind {
    fn needs(self) -> u8 {
        match self {
            Kind::Position | Kind::LookAt | Kind::ComPoint => POINT,
            Kind::Orientation => ROTATION,
            Kind::Pose => POINT | ROTATION,
            _ => 0,
        }
    }
    fn has_offset(self) -> bool {
        matches!(self, Kind::Position | Kind::Pose | Kind::FixPosition)
    }
    fn name(self) -> &'static str {
        match self {
            Kind::Position => "position",
            Kind::Orientation => "orientation",
            Kind::Pose => "pose",
            Kind::FixPosition => "fix_position",
            Kind::ComPoint | Kind::ComSupport => "center_of_mass",
            Kind::LookAt => "look_at",
            Kind::Upright => "upright",
            Kind::JointTarget { .. } => "joint_target",
            Kind::Posture => "posture",
        }
    }
}

/// A new goal, already validated for its constraint's kind.
#[derive(Debug, Clone, PartialEq)]
enum Goal {
    Point(DVec3),
    Rotation(DQuat),
    Values(Vec<f64>),
}

#[derive(Debug, Clone, PartialEq)]
enum Change {
    Priority(u32),
    Weight(f64),
    Recruiting(Recruiting),
    Goal(Goal),
    Bind(String),
    Offset(DVec3),
    Activate,
    Deactivate,
    Remove,
}

#[derive(Debug, Clone)]
enum Command {
    Create { id: u64, task: Box<Task>, binding: Option<String>, parts: u8 },
    Set { id: u64, change: Change },
}

/// What a failed callback must undo in the registry (the queue itself is just dropped).
#[derive(Debug, Clone)]
enum Undo {
    Created(u64),
    Removed(u64),
}

/// One script-level constraint.
#[derive(Debug, Clone)]
struct Entry {
    name: Option<String>,
    kind: Kind,
    effector: Option<usize>,
    /// "position(l_wrist)": for messages and reports.
    label: String,
    /// Removed by the script (at call time, so that later calls in the same callback fail).
    removed: bool,
    /// Created by a callback that then failed: it never existed for the session.
    discarded: bool,
    /// Committed state from here on.
    binding: Option<String>,
    parts: u8,
    shadow: Option<TaskHandle>,
    real: Option<TaskHandle>,
    missing_frames: u64,
    /// `goal_ramp` (seconds): a goal set again after frames without one blends in over this.
    goal_ramp_s: f64,
    /// The frame (count of frames seen) of the last committed `set_goal` with a fixed goal.
    last_goal_frame: Option<u64>,
}

/// A sensor validity change seen by [`Host::begin_frame`].
#[derive(Debug, Clone, PartialEq)]
pub enum SensorEvent {
    Lost(String),
    Found(String),
}

/// Per-constraint count of frames whose goal sensor was missing.
#[derive(Debug, Clone, PartialEq)]
pub struct MissingCount {
    pub id: u64,
    pub name: Option<String>,
    pub label: String,
    pub sensor: String,
    pub frames: u64,
}

/// The language-neutral state behind a recipe's interpreter. See the module documentation.
pub struct Host {
    skeleton: Skeleton,
    entries: Vec<Entry>,
    by_name: HashMap<String, u64>,
    queue: Vec<Command>,
    journal: Vec<Undo>,
    shadow: TaskSet,
    /// Ids whose committed goal follows a sensor (rebuilt when bindings change).
    bound: Vec<u64>,
    bound_dirty: bool,
    frame: SensorFrame,
    has_frame: bool,
    sensor_cache: HashMap<String, Option<usize>>,
    cache_names: Option<Arc<[String]>>,
    prev_names: Option<Arc<[String]>>,
    prev_valid: Vec<bool>,
    pub solver: RecipeSolverOptions,
    logs: Vec<String>,
    pub dropped_logs: u64,
    osc_outbox: Vec<OscOutgoing>,
    /// `osc_send` messages dropped because a frame queued more than [`MAX_OSC_PER_FRAME`].
    pub dropped_osc: u64,
    pub devices: Vec<String>,
    pub aliases: Vec<(String, String)>,
    /// What `calibrate(options)` asked for (the last call wins).
    pub calibration: Option<super::RecipeCalibration>,
    /// Every file the recipe loaded (the recipe first); `files_changed` tells the recipe to copy it.
    pub files: Vec<PathBuf>,
    pub files_changed: bool,
    /// What `filter(sensor, options)` asked for.
    pub filters: crate::filter::FilterConfig,
    /// Frames seen by [`Host::begin_frame`] (for `goal_ramp`: did a goal skip frames?).
    frames_seen: u64,
}

impl Host {
    pub fn new(skeleton: &Skeleton, recipe_file: PathBuf) -> Self {
        Host {
            skeleton: skeleton.clone(),
            entries: Vec::new(),
            by_name: HashMap::new(),
            queue: Vec::new(),
            journal: Vec::new(),
            shadow: TaskSet::new(),
            bound: Vec::new(),
            bound_dirty: false,
            frame: SensorFrame { index: 0, time_s: 0.0, names: Arc::from(Vec::<String>::new()), samples: Vec::new() },
            has_frame: false,
            sensor_cache: HashMap::new(),
            cache_names: None,
            prev_names: None,
            prev_valid: Vec::new(),
            solver: RecipeSolverOptions::default(),
            logs: Vec::new(),
            dropped_logs: 0,
            osc_outbox: Vec::new(),
            dropped_osc: 0,
            devices: Vec::new(),
            aliases: Vec::new(),
            calibration: None,
            files: vec![recipe_file],
            files_changed: true,
            filters: crate::filter::FilterConfig::default(),
            frames_seen: 0,
        }
    }

    // ----- registry -----------------------------------------------------------------------------

    /// The entry of a live constraint, or the message for a stale or unknown id.
    fn live(&self, func: &str, id: u64) -> Result<&Entry, HostError> {
        let entry = id
            .checked_sub(1)
            .and_then(|i| self.entries.get(i as usize))
            .ok_or_else(|| HostError(format!("{func}: constraint #{id} does not exist (not a constraint handle)")))?;
        if entry.discarded {
            return Err(HostError(format!(
                "{func}: constraint #{id} ({}) was discarded: the callback that created it failed",
                entry.label
            )));
        }
        if entry.removed {
            return Err(HostError(format!("{func}: constraint #{id} ({}) was removed", entry.label)));
        }
        Ok(entry)
    }

    fn entry_mut(&mut self, id: u64) -> Option<&mut Entry> {
        id.checked_sub(1).and_then(|i| self.entries.get_mut(i as usize))
    }

    /// A joint index by name or alias, with the closest name suggested on a typo.
    fn joint(&self, func: &str, name: &str) -> Result<usize, HostError> {
        if let Some(j) = self.skeleton.joint_index(name) {
            return Ok(j);
        }
        let candidates = self.skeleton.joints().iter().flat_map(|j| std::iter::once(&j.name).chain(j.aliases.iter()));
        match closest(name, candidates.map(String::as_str)) {
            Some(s) => Err(HostError(format!("{func}: unknown joint '{name}' (did you mean '{s}'?)"))),
            None => Err(HostError(format!("{func}: unknown joint '{name}' (the skeleton has no joint of that name)"))),
        }
    }

    fn joint_name(&self, j: usize) -> &str {
        &self.skeleton.joint(j).name
    }

    /// A joint list (`["l_elbow", "l_wrist"]`).
    fn joint_list(&self, func: &str, what: &str, v: &Value) -> Result<Vec<usize>, HostError> {
        let Value::Array(items) = v else {
            return Err(HostError(format!("{func}: {what} must be an array of joint names, got {}", v.describe())));
        };
        if items.is_empty() {
            return Err(HostError(format!("{func}: {what} is empty: name at least one joint")));
        }
        items
            .iter()
            .map(|item| match item {
                Value::Str(s) => self.joint(func, s),
                other => Err(HostError(format!("{func}: {what} must hold joint names, got {}", other.describe()))),
            })
            .collect()
    }

    fn recruiting(&self, func: &str, kind: Kind, v: &Value) -> Result<Recruiting, HostError> {
        match v {
            Value::Int(_) | Value::Float(_) => {
                let n = match v {
                    Value::Int(n) => *n,
                    Value::Float(x) if x.fract() == 0.0 && x.abs() < 1e9 => *x as i64,
                    _ => return Err(HostError(format!("{func}: recruit count must be an integer, got {v}"))),
                };
                if n < 1 {
                    return Err(HostError(format!("{func}: recruit count must be at least 1, got {n}")));
                }
                if matches!(kind, Kind::ComPoint | Kind::ComSupport | Kind::Posture) {
                    return Err(HostError(format!(
                        "{func}: a {} constraint has no effector to count joints from; recruit a list of joint names",
                        kind.name()
                    )));
                }
                Ok(Recruiting::Chain(n.min(u32::MAX as i64) as usize))
            }
            Value::Array(_) => Ok(Recruiting::Joints(self.joint_list(func, "recruit", v)?)),
            Value::Str(s) if s.eq_ignore_ascii_case("all") => Ok(Recruiting::All),
            other => Err(HostError(format!(
                "{func}: recruit must be a joint count, an array of joint names or \"all\", got {}",
                other.describe()
            ))),
        }
    }

    /// The posture reference: "neutral" (the skeleton's standing pose), "rest" (the zero pose) or a
    /// map joint -> values (other joints 0).
    fn reference(&self, func: &str, v: &Value) -> Result<Vec<f64>, HostError> {
        match v {
            Value::Str(s) if s == "rest" => Ok(Posture::rest(&self.skeleton).q),
            Value::Str(s) if s == "neutral" => Ok(Posture::neutral(&self.skeleton).q),
            Value::Map(fields) => {
                let mut q = vec![0.0; self.skeleton.dof_count()];
                for (joint, values) in fields {
                    let j = self.joint(func, joint)?;
                    let vals = self.joint_values(func, j, values)?;
                    q[self.skeleton.dof_range(j)].copy_from_slice(&vals);
                }
                Ok(q)
            }
            Value::Array(a) if a.is_empty() => Ok(vec![0.0; self.skeleton.dof_count()]),
            other => Err(HostError(format!(
                "{func}: reference must be \"neutral\", \"rest\" or a map of joint names to value arrays, got {}",
                other.describe()
            ))),
        }
    }

    /// Values for every degree of freedom of joint `j` (a number is accepted for a one-dof joint).
    fn joint_values(&self, func: &str, j: usize, v: &Value) -> Result<Vec<f64>, HostError> {
        let dofs = self.skeleton.joint(j).dofs.len();
        let values: Vec<f64> = match v {
            Value::Array(items) => items
                .iter()
                .map(|x| {
                    x.as_f64().ok_or_else(|| {
                        HostError(format!(
                            "{func}: values of '{}' must be numbers, got {}",
                            self.joint_name(j),
                            x.describe()
                        ))
                    })
                })
                .collect::<Result<_, _>>()?,
            Value::Int(_) | Value::Float(_) => vec![v.as_f64().unwrap_or(0.0)],
            other => {
                return Err(HostError(format!(
                    "{func}: values of '{}' must be an array of numbers (radians), got {}",
                    self.joint_name(j),
                    other.describe()
                )))
            }
        };
        if values.len() != dofs {
            return Err(HostError(format!(
                "{func}: joint '{}' has {dofs} degree(s) of freedom, got {} value(s)",
                self.joint_name(j),
                values.len()
            )));
        }
        if let Some(x) = values.iter().find(|x| !x.is_finite()) {
            return Err(HostError(format!("{func}: value {x} for joint '{}' is not finite", self.joint_name(j))));
        }
        Ok(values)
    }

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
            (_, Value::Sensor(name)) if kind.needs() != 0 => Ok(Change::Bind(name.clone())),
            (Kind::Position | Kind::LookAt | Kind::ComPoint | Kind::Pose, Value::Vec3(p)) => {
                Ok(Change::Goal(Goal::Point(finite_vec3(func, "goal", *p)?)))
            }
            (Kind::Orientation | Kind::Pose, Value::Quat(q)) => {
                Ok(Change::Goal(Goal::Rotation(unit_quat(func, "goal", *q)?)))
            }
            (Kind::JointTarget { .. }, _) => {
                let j = joint.unwrap_or(0);
                Ok(Change::Goal(Goal::Values(self.joint_values(func, j, v)?)))
            }
            (Kind::Posture, _) => Ok(Change::Goal(Goal::Values(self.reference(func, v)?))),
            (Kind::Position | Kind::LookAt | Kind::ComPoint, _) => Err(wrong("a vec3 or sensor(name)")),
            (Kind::Orientation, _) => Err(wrong("a quaternion or sensor(name)")),
            (Kind::Pose, _) => Err(wrong("a vec3, a quaternion or sensor(name)")),
        }
    }

    // ----- creation -----------------------------------------------------------------------------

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
                    if let Some(&other) = self.by_name.get(s) {
                        return Err(HostError(format!(
                            "{func}: a constraint named '{s}' already exists (#{other}); names must be unique"
                        )));
                    }
                    name = Some(s.clone());
                }
                "priority" => task.priority = priority(func, v)?,
                "weight" => task.weight = weight(func, v)?,
                "recruit" => task.recruiting = self.recruiting(func, kind, v)?,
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
        let id = self.entries.len() as u64 + 1;
        self.entries.push(Entry {
            name: name.clone(),
            kind,
            effector,
            label,
            removed: false,
            discarded: false,
            binding: None,
            parts: 0,
            shadow: None,
            real: None,
            missing_frames: 0,
            goal_ramp_s,
            last_goal_frame: None,
        });
        if let Some(n) = name {
            self.by_name.insert(n, id);
        }
        self.journal.push(Undo::Created(id));
        self.queue.push(Command::Create { id, task: Box::new(task), binding, parts });
        Ok(Value::Handle(id))
    }

    fn effector_kind(&mut self, a: &Args, kind: Kind) -> HostResult {
        let j = self.joint(a.func, a.str(0)?)?;
        let opts = a.map(1)?;
        let task_kind = match kind {
            Kind::Position => TaskKind::Position { effector: j, local_offset_m: DVec3::ZERO, goal_m: DVec3::ZERO },
            Kind::Orientation => TaskKind::Orientation { effector: j, goal: DQuat::IDENTITY },
            Kind::Pose => {
                TaskKind::Pose { effector: j, local_offset_m: DVec3::ZERO, goal_m: DVec3::ZERO, goal: DQuat::IDENTITY }
            }
            _ => TaskKind::FixPosition { effector: j, local_offset_m: DVec3::ZERO, held_m: None },
        };
        let label = format!("{}({})", kind.name(), self.joint_name(j));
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
                let joints = self.joint_list(a.func, "support joints", v)?;
                let label = format!(
                    "center_of_mass(support {})",
                    joints.iter().map(|&j| self.joint_name(j)).collect::<Vec<_>>().join(", ")
                );
                let kind = TaskKind::CenterOfMass(ComTarget::Support { joints, margin_m: 0.02 });
                self.create(a.func, Kind::ComSupport, kind, label, opts)
            }
            v @ (Value::Vec3(_) | Value::Sensor(_)) => {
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
        let j = self.joint(a.func, a.str(0)?)?;
        let axis = finite_vec3(a.func, "local_axis", a.vec3(1)?)?;
        if axis.length() < 1e-12 {
            return Err(a.err("local_axis must not be the zero vector"));
        }
        let kind = TaskKind::LookAt { effector: j, local_axis: axis.normalize(), target_m: DVec3::ZERO };
        let label = format!("look_at({})", self.joint_name(j));
        self.create(a.func, Kind::LookAt, kind, label, a.map(2)?)
    }

    /// `upright(joint [, opts])`: the axis `opts.axis` of the joint's frame (default: the one that
    /// points up in the neutral pose) along the world up, heading free.
    pub fn upright(&mut self, a: &Args) -> HostResult {
        let j = self.joint(a.func, a.str(0)?)?;
        let local_axis = crate::tasks::upright::default_local_axis(&self.skeleton, j);
        let kind = TaskKind::Upright { effector: j, local_axis };
        let label = format!("upright({})", self.joint_name(j));
        self.create(a.func, Kind::Upright, kind, label, a.map(1)?)
    }

    pub fn joint_target(&mut self, a: &Args) -> HostResult {
        let j = self.joint(a.func, a.str(0)?)?;
        let dofs = self.skeleton.joint(j).dofs.len();
        if dofs == 0 {
            return Err(a.err(format!("joint '{}' has no degree of freedom", self.joint_name(j))));
        }
        let values = self.joint_values(a.func, j, a.value(1, "an array of numbers (radians)")?)?;
        let label = format!("joint_target({})", self.joint_name(j));
        self.create(a.func, Kind::JointTarget { dofs }, TaskKind::JointTarget { joint: j, values }, label, a.map(2)?)
    }

    pub fn posture(&mut self, a: &Args) -> HostResult {
        let reference = self.reference(a.func, a.value(0, "\"neutral\", \"rest\" or a map of joint values")?)?;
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

    fn set(&mut self, id: u64, change: Change) -> HostResult {
        if change == Change::Remove {
            if let Some(e) = self.entry_mut(id) {
                e.removed = true;
                let name = e.name.clone();
                if let Some(n) = name {
                    self.by_name.remove(&n);
                }
            }
            self.journal.push(Undo::Removed(id));
        }
        self.queue.push(Command::Set { id, change });
        Ok(Value::Unit)
    }

    pub fn set_priority(&mut self, a: &Args) -> HostResult {
        let id = a.handle(0)?;
        self.live(a.func, id)?;
        let p = priority(a.func, a.value(1, "a priority level (1 is highest)")?)?;
        self.set(id, Change::Priority(p))
    }
    pub fn set_weight(&mut self, a: &Args) -> HostResult {
        let id = a.handle(0)?;
        self.live(a.func, id)?;
        let w = weight(a.func, a.value(1, "a weight > 0")?)?;
        self.set(id, Change::Weight(w))
    }
    pub fn set_recruiting(&mut self, a: &Args) -> HostResult {
        let id = a.handle(0)?;
        let kind = self.live(a.func, id)?.kind;
        let r = self.recruiting(a.func, kind, a.value(1, "a joint count or an array of joint names")?)?;
        self.set(id, Change::Recruiting(r))
    }
    pub fn set_goal(&mut self, a: &Args) -> HostResult {
        let id = a.handle(0)?;
        let e = self.live(a.func, id)?;
        let (kind, joint) = (e.kind, e.effector);
        let v = a.value(1, "a goal (vec3, quaternion, sensor(name) or values)")?;
        let change = self.goal_change(a.func, kind, joint, v)?;
        self.set(id, change)
    }
    pub fn set_offset(&mut self, a: &Args) -> HostResult {
        let id = a.handle(0)?;
        let kind = self.live(a.func, id)?.kind;
        if !kind.has_offset() {
            return Err(a.err(format!("a {} constraint has no local offset", kind.name())));
        }
        let o = finite_vec3(a.func, "local_offset", a.vec3(1)?)?;
        self.set(id, Change::Offset(o))
    }
    pub fn activate(&mut self, a: &Args) -> HostResult {
        let id = a.handle(0)?;
        self.live(a.func, id)?;
        self.set(id, Change::Activate)
    }
    pub fn deactivate(&mut self, a: &Args) -> HostResult {
        let id = a.handle(0)?;
        self.live(a.func, id)?;
        self.set(id, Change::Deactivate)
    }
    pub fn remove(&mut self, a: &Args) -> HostResult {
        let id = a.handle(0)?;
        self.live(a.func, id)?;
        self.set(id, Change::Remove)
    }
    /// The id of a live named constraint (the bindings' fast path of `constraint(name)`; `None`
    /// goes the generic way, which raises the error).
    pub(crate) fn constraint_id(&self, name: &str) -> Option<u64> {
        self.by_name.get(name).copied()
    }
    pub fn constraint(&mut self, a: &Args) -> HostResult {
        let name = a.str(0)?;
        match self.by_name.get(name) {
            Some(&id) => Ok(Value::Handle(id)),
            None => {
                let hint = closest(name, self.by_name.keys().map(String::as_str))
                    .map(|s| format!(" (did you mean '{s}'?)"))
                    .unwrap_or_default();
                Err(a.err(format!("no constraint named '{name}'{hint}")))
            }
        }
    }
    pub fn sensor(&mut self, a: &Args) -> HostResult {
        let name = a.str(0)?;
        if name.is_empty() {
            return Err(a.err("the sensor name is empty"));
        }
        Ok(Value::Sensor(name.to_string()))
    }

    // ----- declarations -------------------------------------------------------------------------

    /// `lock(joint)` / `unlock(joint)`: overrides the skeleton's default lock of one joint (see
    /// [`crate::rig::helpers`]); the last call for a joint wins.
    pub fn set_lock(&mut self, a: &Args, locked: bool) -> HostResult {
        let j = self.joint(a.func, a.str(0)?)?;
        if self.skeleton.joint(j).dofs.is_empty() {
            return Err(a.err(format!("joint '{}' has no degree of freedom", self.joint_name(j))));
        }
        self.solver.locks.retain(|(k, _)| *k != j);
        self.solver.locks.push((j, locked));
        Ok(Value::Unit)
    }

    /// `prior([#{ priority, weight, model, k, lambda, smoothing, contacts }])`: what the session's
    /// prior (if it has one) should do; the last call wins.
    pub fn prior_opts(&mut self, a: &Args) -> HostResult {
        use crate::prior::{ModelKind, PriorRequest};
        let mut r = PriorRequest::default();
        let (mut model, mut k, mut lambda) = ("knn".to_string(), 8usize, 1e-3f64);
        {
            for (key, v) in a.map(0)? {
                let bad = |expected: &str| a.err(format!("option {key} must be {expected}, got {}", v.describe()));
                match key.as_str() {
                    "priority" => {
                        let p = priority("prior", v)?;
                        if i64::from(p) >= MAX_PRIORITY {
                            return Err(bad(&format!("below {MAX_PRIORITY} (the posture goes one level lower)")));
                        }
                        r.priority = Some(p);
                    }
                    "weight" => r.weight = weight("prior", v)?,
                    "model" => match v {
                        Value::Str(m) if m == "knn" || m == "ridge" => model = m.clone(),
                        _ => return Err(bad("\"knn\" or \"ridge\"")),
                    },
                    "k" => match v {
                        Value::Int(n) if (1..=256).contains(n) => k = *n as usize,
                        _ => return Err(bad("an integer from 1 to 256")),
                    },
                    "lambda" => match v.as_f64() {
                        Some(x) if x.is_finite() && x >= 0.0 => lambda = x,
                        _ => return Err(bad("a number >= 0")),
                    },
                    "smoothing" => match v.as_f64() {
                        Some(x) if x.is_finite() && x >= 0.0 => r.smoothing_hz = x,
                        _ => return Err(bad("a number of Hz >= 0")),
                    },
                    "contacts" => match v {
                        Value::Bool(b) => r.contacts = *b,
                        _ => return Err(bad("true or false")),
                    },
                    _ => {
                        let keys = crate::script::api::PRIOR_KEYS.iter().map(|k| k.0);
                        let hint = closest(key, keys).map(|s| format!(" (did you mean '{s}'?)")).unwrap_or_default();
                        return Err(a.err(format!("unknown prior option '{key}'{hint}")));
                    }
                }
            }
        }
        r.model = if model == "ridge" { ModelKind::Ridge { lambda } } else { ModelKind::Knn { k } };
        self.solver.prior = Some(r);
        Ok(Value::Unit)
    }

    pub fn solver_opts(&mut self, a: &Args) -> HostResult {
        let opts = a.map(0)?;
        let mut s = self.solver.clone();
        for (key, v) in opts {
            let bad = |expected: &str| a.err(format!("option {key} must be {expected}, got {}", v.describe()));
            match key.as_str() {
                "mode" => {
                    s.mode = Some(match v {
                        Value::Str(m) if m == "prioritized" => SolverMode::Prioritized,
                        Value::Str(m) if m == "baseline" => SolverMode::Baseline,
                        _ => return Err(bad("\"prioritized\" or \"baseline\"")),
                    })
                }
                "iterations" => match v {
                    Value::Int(n) if (1..=1_000_000).contains(n) => s.iterations = Some(*n as usize),
                    _ => return Err(bad("an integer from 1 to 1000000")),
                },
                "tolerance" => match v.as_f64() {
                    Some(x) if x.is_finite() && x > 0.0 => s.tolerance = Some(x),
                    _ => return Err(bad("a number > 0")),
                },
                "damping" => match v.as_f64() {
                    Some(x) if x.is_finite() && x >= 0.0 => s.damping = Some(x),
                    _ => return Err(bad("a number >= 0")),
                },
                "budget_us" => match v {
                    Value::Int(n) if *n >= 0 => s.budget_us = Some(*n as u64),
                    _ => return Err(bad("an integer number of microseconds >= 0")),
                },
                _ => {
                    let hint = closest(key, SOLVER_OPTS.iter().copied())
                        .map(|s| format!(" (did you mean '{s}'?)"))
                        .unwrap_or_default();
                    return Err(a.err(format!("unknown solver option '{key}'{hint}")));
                }
            }
        }
        self.solver = s;
        Ok(Value::Unit)
    }

    pub fn log(&mut self, a: &Args) -> HostResult {
        let line = a.values.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(" ");
        self.push_log(line);
        Ok(Value::Unit)
    }

    /// Adds a log line (also used for `print`).
    pub fn push_log(&mut self, mut line: String) {
        if line.len() > 4096 {
            let mut cut = 4096;
            while !line.is_char_boundary(cut) {
                cut -= 1;
            }
            line.truncate(cut);
            line.push_str("...");
        }
        if self.logs.len() >= MAX_LOG_LINES {
            self.logs.remove(0);
            self.dropped_logs += 1;
        }
        self.logs.push(line);
    }

    pub fn take_logs(&mut self) -> Vec<String> {
        std::mem::take(&mut self.logs)
    }

    pub fn has_joint(&mut self, a: &Args) -> HostResult {
        Ok(Value::Bool(self.skeleton.joint_index(a.str(0)?).is_some()))
    }

    pub fn joint_dofs(&mut self, a: &Args) -> HostResult {
        let j = self.joint(a.func, a.str(0)?)?;
        Ok(Value::Int(self.skeleton.joint(j).dofs.len() as i64))
    }

    /// `osc_send(address, values)`: checks the address and flattens the values now, so a bad call is
    /// an error at its line, not a malformed packet later.
    pub fn osc_send(&mut self, a: &Args) -> HostResult {
        let address = a.str(0)?;
        if !address.starts_with('/') || address.len() > 256 {
            return Err(
                a.err(format!("the address must start with '/' and be at most 256 characters, got '{address}'"))
            );
        }
        if let Some(c) =
            address.chars().find(|c| c.is_whitespace() || matches!(c, '#' | '*' | '?' | ',' | '[' | ']' | '{' | '}'))
        {
            return Err(a.err(format!("the address '{address}' contains '{c}', which OSC reserves")));
        }
        let mut values = Vec::new();
        flatten_osc(a, a.value(1, "a value or an array of values")?, &mut values, 0)?;
        if self.osc_outbox.len() >= MAX_OSC_PER_FRAME {
            self.dropped_osc += 1;
            return Ok(Value::Unit);
        }
        self.osc_outbox.push(OscOutgoing { address: address.to_string(), values });
        Ok(Value::Unit)
    }

    /// The messages queued by `osc_send` since the last call.
    pub fn take_osc(&mut self) -> Vec<OscOutgoing> {
        std::mem::take(&mut self.osc_outbox)
    }

    pub fn device(&mut self, a: &Args) -> HostResult {
        let uri = a.str(0)?;
        if uri.is_empty() {
            return Err(a.err("the device URI is empty"));
        }
        if !self.devices.iter().any(|d| d == uri) {
            self.devices.push(uri.to_string());
        }
        Ok(Value::Unit)
    }

    /// `calibrate(options)`: validates the options now (an error points at the call) and records the
    /// request; the session calibrates before its first solved frame (see docs/calibration.md).
    pub fn calibrate_opts(&mut self, a: &Args) -> HostResult {
        let opts = a.map(0)?;
        let mut c = super::RecipeCalibration::default();
        for (key, v) in opts {
            let bad = |expected: &str| a.err(format!("option {key} must be {expected}, got {}", v.describe()));
            let flag = |v: &Value| match v {
                Value::Bool(b) => Ok(*b),
                _ => Err(bad("true or false")),
            };
            match key.as_str() {
                "recording" => match v {
                    Value::Str(s) if !s.is_empty() => c.recording = Some(s.clone()),
                    _ => return Err(bad("a file name (relative to the recipe's folder)")),
                },
                "frames" => {
                    let pair = match v {
                        Value::Array(items) if items.len() == 2 => {
                            let frame = |x: &Value| match x {
                                Value::Int(n) if *n >= 0 => Some(*n as usize),
                                Value::Float(f) if *f >= 0.0 && f.fract() == 0.0 && *f < 1e12 => Some(*f as usize),
                                _ => None,
                            };
                            frame(&items[0]).zip(frame(&items[1]))
                        }
                        _ => None,
                    };
                    match pair {
                        Some((first, last)) if first <= last => c.frames = Some((first, last)),
                        _ => return Err(bad("[first, last]: two frame numbers from 0, first <= last")),
                    }
                }
                "scale" => c.scale = flag(v)?,
                "offsets" => c.offsets = flag(v)?,
                "rounds" => match v {
                    Value::Int(n) if (1..=100).contains(n) => c.rounds = Some(*n as usize),
                    _ => return Err(bad("an integer from 1 to 100")),
                },
                _ => {
                    let hint = closest(key, CALIBRATE_OPTS.iter().copied())
                        .map(|s| format!(" (did you mean '{s}'?)"))
                        .unwrap_or_default();
                    return Err(a.err(format!("unknown calibrate option '{key}'{hint}")));
                }
            }
        }
        self.calibration = Some(c);
        Ok(Value::Unit)
    }

    /// `filter(sensor_or_"*", #{ kind, ...parameters })`: validated now (the error points at the
    /// call), applied by the session (see [`crate::filter`]).
    pub fn filter_opts(&mut self, a: &Args) -> HostResult {
        let sensor = a.str(0)?;
        if sensor.is_empty() {
            return Err(a.err("the sensor name is empty (use \"*\" for every sensor)"));
        }
        let opts = a.map(1)?;
        let mut kind = None;
        let mut params = Vec::new();
        for (key, v) in opts {
            match (key.as_str(), v) {
                ("kind", Value::Str(k)) => kind = Some(k.clone()),
                ("kind", other) => {
                    return Err(a.err(format!(
                        "option kind must be \"one_euro\", \"lowpass\" or \"none\", got {}",
                        other.describe()
                    )))
                }
                (_, v) => match v.as_f64() {
                    Some(x) => params.push((key.clone(), x)),
                    None => return Err(a.err(format!("option {key} must be a number, got {}", v.describe()))),
                },
            }
        }
        let kind = kind.ok_or_else(|| a.err("options need kind: \"one_euro\", \"lowpass\" or \"none\""))?;
        let spec = crate::filter::FilterSpec::from_parts(&kind, &params).map_err(|e| a.err(e))?;
        self.filters.set(sensor, spec);
        Ok(Value::Unit)
    }

    pub fn sensor_alias(&mut self, a: &Args) -> HostResult {
        let alias = a.str(0)?;
        let sensor = a.str(1)?;
        if alias.is_empty() || sensor.is_empty() {
            return Err(a.err("alias and sensor names must not be empty"));
        }
        self.aliases.retain(|(x, _)| !x.eq_ignore_ascii_case(alias));
        self.aliases.push((alias.to_string(), sensor.to_string()));
        self.sensor_cache.clear();
        Ok(Value::Unit)
    }

    // ----- the frame ----------------------------------------------------------------------------

    /// Copies the frame in (reusing buffers) and returns the sensors whose validity changed. A sensor
    /// counts as present before the first frame, so one missing from the start is reported lost once.
    pub fn begin_frame(&mut self, frame: &SensorFrame) -> Vec<SensorEvent> {
        self.frame.index = frame.index;
        self.frame.time_s = frame.time_s;
        if !Arc::ptr_eq(&self.frame.names, &frame.names) {
            self.frame.names = frame.names.clone();
        }
        self.frame.samples.clone_from(&frame.samples);
        self.has_frame = true;
        self.frames_seen += 1;
        let mut events = Vec::new();
        let n = frame.names.len();
        let same_names = self.prev_names.as_ref().is_some_and(|p| Arc::ptr_eq(p, &frame.names) || **p == *frame.names);
        if !same_names {
            // New stream layout: carry validity over by name.
            let mut valid = vec![true; n];
            if let Some(prev) = &self.prev_names {
                for (i, name) in frame.names.iter().enumerate() {
                    if let Some(k) = prev.iter().position(|p| p == name) {
                        valid[i] = self.prev_valid.get(k).copied().unwrap_or(true);
                    }
                }
            }
            self.prev_valid = valid;
            self.prev_names = Some(frame.names.clone());
        }
        for i in 0..n {
            let now = frame.samples.get(i).is_some_and(|s| s.valid);
            if now != self.prev_valid[i] {
                let name = frame.names[i].clone();
                events.push(if now { SensorEvent::Found(name) } else { SensorEvent::Lost(name) });
                self.prev_valid[i] = now;
            }
        }
        events
    }

    /// Index of a sensor in the current frame, by name or alias (cached per stream layout).
    fn sensor_index(&mut self, name: &str) -> Option<usize> {
        if !self.cache_names.as_ref().is_some_and(|c| Arc::ptr_eq(c, &self.frame.names)) {
            self.sensor_cache.clear();
            self.cache_names = Some(self.frame.names.clone());
        }
        if let Some(&i) = self.sensor_cache.get(name) {
            return i;
        }
        let i = self.frame.index_of(name).or_else(|| {
            self.aliases.iter().find(|(a, _)| a.eq_ignore_ascii_case(name)).and_then(|(_, s)| self.frame.index_of(s))
        });
        if self.sensor_cache.len() < 4096 {
            self.sensor_cache.insert(name.to_string(), i);
        }
        i
    }

    /// The valid sample of a sensor now, with a finite position.
    fn sample(&mut self, name: &str) -> Option<crate::recordings::Sample> {
        let i = self.sensor_index(name)?;
        self.frame.samples.get(i).copied().filter(|s| s.valid && s.position.is_finite())
    }

    pub fn frame_sensor(&mut self, a: &Args) -> HostResult {
        Ok(self.sensor_position(a.str(0)?).map_or(Value::Unit, Value::Vec3))
    }
    pub fn frame_has(&mut self, a: &Args) -> HostResult {
        Ok(Value::Bool(self.sensor_present(a.str(0)?)))
    }
    pub fn frame_orientation(&mut self, a: &Args) -> HostResult {
        Ok(self.sensor_orientation(a.str(0)?).map_or(Value::Unit, Value::Quat))
    }
    /// `frame.sensor(name)` for the bindings' typed fast paths, which pass a borrowed name.
    pub(crate) fn sensor_position(&mut self, name: &str) -> Option<DVec3> {
        self.sample(name).map(|s| s.position)
    }
    /// `frame.has(name)`.
    pub(crate) fn sensor_present(&mut self, name: &str) -> bool {
        self.sample(name).is_some()
    }
    /// `frame.orientation(name)`.
    pub(crate) fn sensor_orientation(&mut self, name: &str) -> Option<DQuat> {
        self.sample(name).and_then(|s| s.orientation).and_then(sensor_rotation)
    }
    pub fn frame_time(&self) -> f64 {
        self.frame.time_s
    }
    pub fn frame_index(&self) -> i64 {
        self.frame.index.min(i64::MAX as u64) as i64
    }

    // ----- the frame boundary -------------------------------------------------------------------

    /// Applies the queued commands to the shadow set and, when given, to the session's set.
    pub fn commit(&mut self, mut real: Option<&mut TaskSet>) {
        // Drained rather than dropped: the next frame queues into the same allocation.
        let mut queue = std::mem::take(&mut self.queue);
        for command in queue.drain(..) {
            match command {
                Command::Create { id, task, binding, parts } => {
                    let Some(entry) = id.checked_sub(1).and_then(|i| self.entries.get_mut(i as usize)) else {
                        continue;
                    };
                    if binding.is_some() {
                        self.bound_dirty = true;
                    }
                    entry.binding = binding;
                    entry.parts = parts;
                    entry.shadow = Some(self.shadow.insert((*task).clone()));
                    if let Some(set) = real.as_deref_mut() {
                        entry.real = Some(set.insert(*task));
                    }
                }
                Command::Set { id, change } => {
                    let Some(entry) = id.checked_sub(1).and_then(|i| self.entries.get_mut(i as usize)) else {
                        continue;
                    };
                    let needs = entry.kind.needs();
                    match &change {
                        Change::Goal(g) => {
                            if entry.binding.take().is_some() {
                                self.bound_dirty = true;
                            }
                            entry.parts |= goal_part(g);
                        }
                        Change::Bind(s) => {
                            entry.binding = Some(s.clone());
                            self.bound_dirty = true;
                        }
                        Change::Remove if entry.binding.is_some() => self.bound_dirty = true,
                        _ => {}
                    }
                    // Only a new fixed goal decides `goal_missing` here; bindings decide it in
                    // `apply_bindings`.
                    let missing = entry.parts & needs != needs;
                    if let Some(h) = entry.shadow {
                        apply_change(&mut self.shadow, h, &change, missing);
                    }
                    if let (Some(h), Some(set)) = (entry.real, real.as_deref_mut()) {
                        apply_change(set, h, &change, missing);
                        if let (Change::Goal(_), true) = (&change, self.has_frame) {
                            // A goal that comes back after frames without one (the recipe computes it
                            // from sensors that were missing) blends in from where the effector is.
                            let skipped = entry.last_goal_frame.is_some_and(|f| self.frames_seen > f + 1);
                            if skipped && entry.goal_ramp_s > 0.0 {
                                set.blend_goal(h, entry.goal_ramp_s);
                            }
                            entry.last_goal_frame = Some(self.frames_seen);
                        }
                    }
                    if change == Change::Remove {
                        entry.shadow = None;
                        entry.real = None;
                    }
                }
            }
        }
        self.journal.clear();
        self.queue = queue;
    }

    /// Drops everything a failed callback queued and undoes its registry changes.
    pub fn rollback(&mut self) {
        self.queue.clear();
        let journal = std::mem::take(&mut self.journal);
        for undo in journal.into_iter().rev() {
            match undo {
                Undo::Created(id) => {
                    if let Some(e) = self.entry_mut(id) {
                        e.discarded = true;
                        let name = e.name.clone();
                        if let Some(n) = name {
                            if self.by_name.get(&n) == Some(&id) {
                                self.by_name.remove(&n);
                            }
                        }
                    }
                }
                Undo::Removed(id) => {
                    if let Some(e) = self.entry_mut(id) {
                        e.removed = false;
                        let name = e.name.clone();
                        if let Some(n) = name {
                            self.by_name.insert(n, id);
                        }
                    }
                }
            }
        }
    }

    /// Moves every sensor-bound goal to its sensor's sample now, or marks it missing (and counts).
    pub fn apply_bindings(&mut self, tasks: &mut TaskSet) {
        if self.bound_dirty {
            self.bound = (1..=self.entries.len() as u64)
                .filter(|&id| {
                    let e = &self.entries[id as usize - 1];
                    e.binding.is_some() && !e.removed && !e.discarded
                })
                .collect();
            self.bound_dirty = false;
        }
        if !self.has_frame {
            return;
        }
        for k in 0..self.bound.len() {
            let id = self.bound[k];
            let e = &mut self.entries[id as usize - 1];
            let (Some(h), kind) = (e.real, e.kind) else { continue };
            // Lent out of the entry for the lookup (which needs `&mut self`), not copied.
            let Some(sensor) = e.binding.take() else { continue };
            let sample = self.sample(&sensor);
            self.entries[id as usize - 1].binding = Some(sensor);
            let goal = sample.and_then(|s| {
                let q = s.orientation.and_then(sensor_rotation);
                match kind {
                    Kind::Orientation => q.map(|q| (None, Some(q))),
                    Kind::Pose => q.map(|q| (Some(s.position), Some(q))),
                    _ => Some((Some(s.position), None)),
                }
            });
            let Some(task) = tasks.goal_mut(h) else { continue };
            match goal {
                Some((p, q)) => {
                    if let Some(p) = p {
                        apply_goal(&mut task.kind, &Goal::Point(p));
                    }
                    if let Some(q) = q {
                        apply_goal(&mut task.kind, &Goal::Rotation(q));
                    }
                    set_goal_missing(task, false);
                }
                None => {
                    set_goal_missing(task, true);
                    self.entries[id as usize - 1].missing_frames += 1;
                }
            }
        }
    }

    /// Replaces the content of `tasks` with the committed constraints.
    pub fn install(&mut self, tasks: &mut TaskSet) {
        tasks.clear();
        for e in self.entries.iter_mut() {
            e.real = None;
            if e.removed || e.discarded {
                continue;
            }
            if let Some(task) = e.shadow.and_then(|h| self.shadow.get(h)) {
                let mut task = task.clone();
                if e.binding.is_some() {
                    // Until the first frame says where the sensor is.
                    task.goal_missing = true;
                    task.activation = 0.0;
                }
                e.real = Some(tasks.insert(task));
            }
        }
        self.bound_dirty = true;
    }

    // ----- reports ------------------------------------------------------------------------------

    pub fn constraint_names(&self) -> Vec<String> {
        self.entries.iter().filter(|e| !e.removed && !e.discarded).filter_map(|e| e.name.clone()).collect()
    }

    pub fn missing_frames(&self) -> Vec<MissingCount> {
        self.entries
            .iter()
            .enumerate()
            .filter(|(_, e)| !e.discarded && (e.binding.is_some() || e.missing_frames > 0))
            .map(|(i, e)| MissingCount {
                id: i as u64 + 1,
                name: e.name.clone(),
                label: e.label.clone(),
                sensor: e.binding.clone().unwrap_or_default(),
                frames: e.missing_frames,
            })
            .collect()
    }

    /// (session task, sensor) of every live constraint whose goal follows a sensor, in creation
    /// order (after `install`): the markers that calibration works on.
    pub fn sensor_bindings(&self) -> Vec<(TaskHandle, String)> {
        self.entries
            .iter()
            .filter(|e| !e.removed && !e.discarded)
            .filter_map(|e| Some((e.real?, e.binding.clone()?)))
            .collect()
    }

    /// The session's task for a script id (tests and tools).
    pub fn task_handle(&self, id: u64) -> Option<TaskHandle> {
        self.entries.get(id.checked_sub(1)? as usize).and_then(|e| e.real)
    }

    /// A listing by priority level, for `primo check`.
    pub fn describe(&self, tasks: Option<&TaskSet>) -> String {
        use std::fmt::Write;
        let mut rows: Vec<(u32, bool, String)> = Vec::new();
        let width = self.entries.iter().filter_map(|e| e.name.as_ref()).map(|n| n.chars().count()).max().unwrap_or(1);
        for (i, e) in self.entries.iter().enumerate() {
            if e.removed || e.discarded {
                continue;
            }
            let task = match tasks {
                Some(set) => e.real.and_then(|h| set.get(h)),
                None => e.shadow.and_then(|h| self.shadow.get(h)),
            };
            let Some(t) = task else { continue };
            let mut line = format!("  #{:<3} {:<width$}  {}", i + 1, e.name.as_deref().unwrap_or("-"), e.label);
            if !matches!(t.kind, TaskKind::Posture { .. }) {
                let _ = write!(line, "  weight {}  recruit {}", t.weight, self.describe_recruiting(&t.recruiting));
                let _ = write!(line, "  tolerance {}", t.tolerance);
            }
            if let TaskKind::Posture { gain, .. } = &t.kind {
                let _ = write!(line, "  gain {gain}");
            }
            if t.ramp_s > 0.0 {
                let _ = write!(line, "  ramp {} s", t.ramp_s);
            }
            match &e.binding {
                Some(s) => {
                    let _ = write!(line, "  goal <- sensor {s}");
                }
                None if e.kind.needs() != 0 && e.parts & e.kind.needs() != e.kind.needs() => {
                    line.push_str("  (no goal yet)")
                }
                None => {}
            }
            if !t.enabled {
                line.push_str("  (inactive)");
            }
            rows.push((t.priority, matches!(t.kind, TaskKind::Posture { .. }), line));
        }
        rows.sort_by_key(|(p, posture, _)| (*posture, *p));
        let mut out = String::new();
        let mut level = None;
        for (p, posture, line) in rows {
            let header = if posture { u32::MAX } else { p };
            if level != Some(header) {
                if posture {
                    out.push_str("posture (below every level):\n");
                } else {
                    let _ = writeln!(out, "level {p}:");
                }
                level = Some(header);
            }
            out.push_str(&line);
            out.push('\n');
        }
        if out.is_empty() {
            out.push_str("(no constraints)\n");
        }
        out
    }

    fn describe_recruiting(&self, r: &Recruiting) -> String {
        match r {
            Recruiting::All => "all".into(),
            Recruiting::Chain(n) => format!("{n} up the chain"),
            Recruiting::Joints(js) => js.iter().map(|&j| self.joint_name(j)).collect::<Vec<_>>().join(","),
        }
    }
}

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
pub const SOLVER_OPTS: [&str; 5] = ["mode", "iterations", "tolerance", "damping", "budget_us"];
/// Keys of `calibrate(options)`.
pub const CALIBRATE_OPTS: [&str; 5] = ["recording", "frames", "scale", "offsets", "rounds"];

fn unknown_option(func: &str, key: &str, allowed: &[&str], kind: Kind) -> HostError {
    if ALL_OPTIONS.contains(&key) || COMMON.contains(&key) {
        return HostError(format!("{func}: option '{key}' does not apply to a {} constraint", kind.name()));
    }
    match closest(key, allowed.iter().copied()) {
        Some(s) => HostError(format!("{func}: unknown option '{key}' (did you mean '{s}'?)")),
        None => HostError(format!("{func}: unknown option '{key}' (options: {})", allowed.join(", "))),
    }
}

fn set_offset(kind: &mut TaskKind, o: DVec3) {
    match kind {
        TaskKind::Position { local_offset_m, .. }
        | TaskKind::Pose { local_offset_m, .. }
        | TaskKind::FixPosition { local_offset_m, .. } => *local_offset_m = o,
        _ => {}
    }
}

fn goal_part(g: &Goal) -> u8 {
    match g {
        Goal::Point(_) => POINT,
        Goal::Rotation(_) => ROTATION,
        Goal::Values(_) => 0,
    }
}

/// Writes a goal into a task kind; returns the part it set.
fn apply_goal(kind: &mut TaskKind, g: &Goal) -> u8 {
    match (kind, g) {
        (TaskKind::Position { goal_m, .. } | TaskKind::Pose { goal_m, .. }, Goal::Point(p)) => *goal_m = *p,
        (TaskKind::LookAt { target_m, .. }, Goal::Point(p)) => *target_m = *p,
        (TaskKind::CenterOfMass(ComTarget::Point { goal_m, .. }), Goal::Point(p)) => *goal_m = *p,
        (TaskKind::Orientation { goal, .. } | TaskKind::Pose { goal, .. }, Goal::Rotation(q)) => *goal = *q,
        (TaskKind::JointTarget { values, .. }, Goal::Values(v)) => values.clone_from(v),
        (TaskKind::Posture { reference, .. }, Goal::Values(v)) => reference.clone_from(v),
        _ => return 0,
    }
    goal_part(g)
}

/// A sensor's orientation as a unit quaternion: unchanged when it already is one (so recipes see the
/// device's numbers), normalised when it is a little off, `None` when it is not a rotation at all.
fn sensor_rotation(q: DQuat) -> Option<DQuat> {
    let len = q.length();
    if !q.is_finite() || !len.is_finite() || len < 1e-12 {
        None
    } else if (len - 1.0).abs() < 1e-9 {
        Some(q)
    } else {
        Some(q / len)
    }
}

/// Sets `goal_missing`; without a ramp the activation follows at once (ramps do it otherwise).
fn set_goal_missing(task: &mut Task, missing: bool) {
    if task.goal_missing != missing {
        task.goal_missing = missing;
        if task.ramp_s <= 0.0 {
            task.activation = if task.enabled && !missing { 1.0 } else { 0.0 };
        }
    }
}

fn apply_change(set: &mut TaskSet, h: TaskHandle, change: &Change, missing: bool) {
    match change {
        Change::Priority(p) => {
            if let Some(t) = set.get_mut(h) {
                t.priority = *p;
            }
        }
        Change::Recruiting(r) => {
            if let Some(t) = set.get_mut(h) {
                t.recruiting = r.clone();
            }
        }
        Change::Weight(w) => {
            if let Some(t) = set.goal_mut(h) {
                t.weight = *w;
            }
        }
        Change::Goal(g) => {
            if let Some(t) = set.goal_mut(h) {
                apply_goal(&mut t.kind, g);
                set_goal_missing(t, missing);
            }
        }
        Change::Bind(_) => {
            // The binding pass of this frame sets the goal (or marks it missing).
        }
        Change::Offset(o) => {
            if let Some(t) = set.goal_mut(h) {
                set_offset(&mut t.kind, *o);
            }
        }
        Change::Activate => {
            set.activate(h);
            if let Some(t) = set.goal_mut(h) {
                if t.goal_missing && t.ramp_s <= 0.0 {
                    t.activation = 0.0;
                }
            }
        }
        Change::Deactivate => {
            set.deactivate(h);
        }
        Change::Remove => {
            set.remove(h);
        }
    }
}
