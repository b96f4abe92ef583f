//! The registry of a recipe's constraints: script-level ids, the command queue and its journal, the
//! frame-boundary commit and rollback, the sensor bindings, and the installation into a session's
//! [`TaskSet`].
//!
//! - **Ids.** A recipe holds a constraint as a plain id (`u64`, counted from 1, never reused), so a
//!   stale handle is detected here ("constraint #7 was removed") and a forged one cannot exist.
//! - **Queue.** Every call that changes a constraint is validated at once (the error points at the
//!   line that made it) but only recorded; [`Registry::commit`] applies the queue at the frame
//!   boundary, never during a solve. The calls that must take effect at once for the rest of the
//!   callback (a removal frees the name, so a later `constraint(name)` fails) also change the
//!   registry and are written in the journal; a callback that fails is rolled back as a whole
//!   ([`Registry::rollback`]): the queue is dropped and the journal undone, so its constraints keep
//!   the goals of the last good frame. The session's set is never touched by a failed callback,
//!   because nothing reaches it before the commit.
//! - **Bindings.** `set_goal(h, sensor(name))` binds a goal to a sensor, `set_goal(h, expression)`
//!   to an expression over sensors ([`super::goal_expr`]); [`Registry::apply_bindings`] refreshes
//!   the bound goals every frame whatever the callbacks did, so a recipe error never freezes the
//!   constraints that follow sensors.
//!
//! **One handle, two copies of each task.** Each constraint has one handle, into the session's set
//! (once installed), and the registry keeps its own copy of the committed [`Task`] beside it. A
//! committed change is applied to both, by the one function [`edit`]. The copy cannot go, because the
//! registry does not own the session's set and [`Registry::install`] must be able to fill any set,
//! any number of times, with the committed constraints:
//! - a recipe exists before there is any set: the top level is committed when the recipe is loaded,
//!   and `primo check` describes that state;
//! - the same recipe is installed more than once: calibration installs it into a scratch set to read
//!   its markers, then the session into its own (which also holds tasks that are not the recipe's,
//!   such as the pose prior's), and each gets the constraints as the recipe committed them, with the
//!   changes of every callback committed since;
//! - the session's copy drifts from the committed one by design: sensor goals, activation ramps and
//!   goal blends move it every frame, and a new installation must not inherit them.
//!
//! A constraint without a goal yet (a `position` created without `goal`, before any `set_goal`) or
//! whose bound sensor is missing has `goal_missing` set, so the session's ramps take it out of the
//! solve; with no ramp the activation is switched at once (the same convention as
//! [`TaskSet::activate`]).

use super::frame_view::FrameView;
use super::goal_expr::{ExprKind, NoValue, Program, Val};
use super::joints::Joints;
use super::suggest::did_you_mean;
use super::value::{unit_quat, Args, HostError, HostResult, Value};
use crate::tasks::{ComTarget, Recruiting, Task, TaskHandle, TaskKind, TaskSet};
use glam::{DQuat, DVec3};
use std::collections::HashMap;
use std::sync::Arc;

/// What a constraint is, as far as validating calls on it goes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Kind {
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
    pub(crate) fn needs(self) -> u8 {
        match self {
            Kind::Position | Kind::LookAt | Kind::ComPoint => POINT,
            Kind::Orientation => ROTATION,
            Kind::Pose => POINT | ROTATION,
            _ => 0,
        }
    }
    pub(crate) fn has_offset(self) -> bool {
        matches!(self, Kind::Position | Kind::Pose | Kind::FixPosition)
    }
    /// The kind's name when it has no effector to count recruited joints from.
    pub(crate) fn without_effector(self) -> Option<&'static str> {
        matches!(self, Kind::ComPoint | Kind::ComSupport | Kind::Posture).then(|| self.name())
    }
    pub(crate) fn name(self) -> &'static str {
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
pub(crate) enum Goal {
    Point(DVec3),
    Rotation(DQuat),
    Values(Vec<f64>),
}

/// A validated change to one constraint, queued until the frame boundary.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Change {
    Priority(u32),
    Weight(f64),
    Recruiting(Recruiting),
    Goal(Goal),
    Bind(Binding),
    Offset(DVec3),
    Activate,
    Deactivate,
    Remove,
}

#[derive(Debug, Clone)]
enum Command {
    Create { id: u64, task: Box<Task>, binding: Option<Binding>, parts: u8 },
    Set { id: u64, change: Change },
}

/// What a failed callback must undo in the registry (the queue itself is just dropped).
#[derive(Debug, Clone)]
enum Undo {
    Created(u64),
    Removed(u64),
}

/// A constraint as a creation call built it, before it is registered.
pub(crate) struct NewConstraint {
    pub name: Option<String>,
    pub kind: Kind,
    pub effector: Option<usize>,
    pub label: String,
    pub goal_ramp_s: f64,
    pub task: Task,
    /// What its goal follows, when the creation bound it.
    pub binding: Option<Binding>,
    /// The goal parts ([`POINT`], [`ROTATION`]) the creation gave it.
    pub parts: u8,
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
    binding: Option<Binding>,
    parts: u8,
    /// The committed task (see the module documentation): `None` before the commit that creates
    /// it and after the one that removes it.
    task: Option<Task>,
    /// The task in the session's set, once installed.
    handle: Option<TaskHandle>,
    missing_frames: u64,
    /// `goal_ramp` (seconds): a goal set again after frames without one blends in over this.
    goal_ramp_s: f64,
    /// The frame (count of frames seen) of the last committed `set_goal` with a fixed goal.
    last_goal_frame: Option<u64>,
}

impl Entry {
    /// Records that the session's task `h` got a computed goal on frame `frame` (by a callback's
    /// `set_goal` or an expression). A goal that comes back after frames without one (the sensors
    /// it is computed from were missing) blends in over `goal_ramp` from where the effector is.
    fn goal_set(&mut self, set: &mut TaskSet, h: TaskHandle, frame: u64) {
        let skipped = self.last_goal_frame.is_some_and(|f| frame > f + 1);
        if skipped && self.goal_ramp_s > 0.0 {
            set.blend_goal(h, self.goal_ramp_s);
        }
        self.last_goal_frame = Some(frame);
    }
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

/// The recipe's constraints (see the module documentation).
#[derive(Debug, Default)]
pub struct Registry {
    entries: Vec<Entry>,
    by_name: HashMap<String, u64>,
    queue: Vec<Command>,
    journal: Vec<Undo>,
    /// Ids whose committed goal follows a sensor (rebuilt when bindings change).
    bound: Vec<u64>,
    bound_dirty: bool,
    /// Scratch space of the expressions' evaluation, kept so that frames do not allocate.
    expr_slots: Vec<Val>,
}

/// What a bound goal follows.
#[derive(Debug, Clone)]
pub(crate) enum Binding {
    /// A sensor's sample; while the sensor is missing the goal is missing (the constraint ramps out).
    Sensor(String),
    /// An expression over sensors; while it cannot be computed the goal keeps its last value.
    Expr(Arc<Program>),
}

impl PartialEq for Binding {
    fn eq(&self, other: &Binding) -> bool {
        match (self, other) {
            (Binding::Sensor(a), Binding::Sensor(b)) => a == b,
            (Binding::Expr(a), Binding::Expr(b)) => Arc::ptr_eq(a, b),
            _ => false,
        }
    }
}

impl Binding {
    /// The sensors it reads, for reports ("HEAD", or "CLAR_TOP or CLAR_BELL").
    fn sensors(&self) -> String {
        match self {
            Binding::Sensor(s) => s.clone(),
            Binding::Expr(p) => p.sensors().join(" or "),
        }
    }
}

impl Registry {
    /// The kind and effector of a live constraint, or the message for a stale or unknown id.
    pub(crate) fn live(&self, func: &str, id: u64) -> Result<(Kind, Option<usize>), HostError> {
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
        Ok((entry.kind, entry.effector))
    }

    fn entry_mut(&mut self, id: u64) -> Option<&mut Entry> {
        id.checked_sub(1).and_then(|i| self.entries.get_mut(i as usize))
    }

    /// The id of a live named constraint.
    pub(crate) fn constraint_id(&self, name: &str) -> Option<u64> {
        self.by_name.get(name).copied()
    }

    /// `constraint(name)`: the handle of a live named constraint, with the closest name suggested.
    pub fn constraint(&self, a: &Args) -> HostResult {
        let name = a.str(0)?;
        match self.by_name.get(name) {
            Some(&id) => Ok(Value::Handle(id)),
            None => {
                let hint = did_you_mean(name, self.by_name.keys().map(String::as_str));
                Err(a.err(format!("no constraint named '{name}'{hint}")))
            }
        }
    }

    /// Registers a new constraint and queues its creation; returns its id.
    pub(crate) fn create(&mut self, new: NewConstraint) -> u64 {
        let NewConstraint { name, kind, effector, label, goal_ramp_s, task, binding, parts } = new;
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
            task: None,
            handle: None,
            missing_frames: 0,
            goal_ramp_s,
            last_goal_frame: None,
        });
        if let Some(n) = name {
            self.by_name.insert(n, id);
        }
        self.journal.push(Undo::Created(id));
        self.queue.push(Command::Create { id, task: Box::new(task), binding, parts });
        id
    }

    /// Queues a change to a live constraint (the caller checked it with [`Registry::live`]). A
    /// removal takes effect in the registry at once.
    pub(crate) fn change(&mut self, id: u64, change: Change) -> HostResult {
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

    // ----- the frame boundary -------------------------------------------------------------------

    /// Applies the queued commands to the committed tasks and, when given, to the session's set.
    /// `frames_seen` is the frame view's clock ([`FrameView::frames_seen`]), for `goal_ramp`.
    pub fn commit(&mut self, mut session: Option<&mut TaskSet>, frames_seen: Option<u64>) {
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
                    if let Some(set) = session.as_deref_mut() {
                        entry.handle = Some(set.insert((*task).clone()));
                    }
                    entry.task = Some(*task);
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
                    if let Some(task) = entry.task.as_mut() {
                        edit(task, &change, missing);
                    }
                    if let (Some(h), Some(set)) = (entry.handle, session.as_deref_mut()) {
                        apply(set, h, &change, missing);
                        if let (Change::Goal(_), Some(frame)) = (&change, frames_seen) {
                            entry.goal_set(set, h, frame);
                        }
                    }
                    if change == Change::Remove {
                        entry.task = None;
                        entry.handle = None;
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

    /// Moves every sensor-bound goal to its sensor's sample in `frame`, or marks it missing (and
    /// counts the frame); sets every expression-bound goal to its expression's value, or keeps it
    /// (and counts the frame when a sensor was missing).
    pub fn apply_bindings(&mut self, tasks: &mut TaskSet, frame: &mut FrameView) {
        if self.bound_dirty {
            self.bound = (1..=self.entries.len() as u64)
                .filter(|&id| {
                    let e = &self.entries[id as usize - 1];
                    e.binding.is_some() && !e.removed && !e.discarded
                })
                .collect();
            self.bound_dirty = false;
        }
        let Some(frame_no) = frame.frames_seen() else { return };
        for &id in &self.bound {
            let e = &mut self.entries[id as usize - 1];
            let Some(h) = e.handle else { continue };
            match &e.binding {
                Some(Binding::Sensor(sensor)) => {
                    let goal = frame.goal_sample(sensor).and_then(|(p, q)| match e.kind {
                        Kind::Orientation => q.map(|q| (None, Some(q))),
                        Kind::Pose => q.map(|q| (Some(p), Some(q))),
                        _ => Some((Some(p), None)),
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
                            e.missing_frames += 1;
                        }
                    }
                }
                Some(Binding::Expr(program)) => {
                    let value = program.eval(&mut self.expr_slots, |name, kind| match kind {
                        ExprKind::Quat => frame.sensor_orientation(name).map(Val::Quat),
                        _ => frame.sensor_position(name).map(Val::Vec3),
                    });
                    // Checked and normalised as `set_goal` does with a value.
                    let goal = match value {
                        Ok(Val::Vec3(p)) => Goal::Point(p),
                        Ok(Val::Quat(q)) => match unit_quat("set_goal", "goal", q) {
                            Ok(q) => Goal::Rotation(q),
                            Err(_) => continue,
                        },
                        Ok(Val::Number(_)) | Err(NoValue::Invalid) => continue,
                        Err(NoValue::Missing(_)) => {
                            e.missing_frames += 1;
                            continue;
                        }
                    };
                    // As a callback's `set_goal` is committed (see `commit`).
                    apply(tasks, h, &Change::Goal(goal), false);
                    e.goal_set(tasks, h, frame_no);
                }
                None => {}
            }
        }
    }

    /// Replaces the content of `tasks` with the committed constraints.
    pub fn install(&mut self, tasks: &mut TaskSet) {
        tasks.clear();
        for e in self.entries.iter_mut() {
            e.handle = None;
            if e.removed || e.discarded {
                continue;
            }
            if let Some(task) = &e.task {
                let mut task = task.clone();
                if e.binding.is_some() {
                    // Until the first frame says where the sensor is.
                    task.goal_missing = true;
                    task.activation = 0.0;
                }
                e.handle = Some(tasks.insert(task));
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
                sensor: e.binding.as_ref().map(Binding::sensors).unwrap_or_default(),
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
            .filter_map(|e| match &e.binding {
                Some(Binding::Sensor(s)) => Some((e.handle?, s.clone())),
                _ => None,
            })
            .collect()
    }

    /// The session's task for a script id (tests and tools).
    pub fn task_handle(&self, id: u64) -> Option<TaskHandle> {
        self.entries.get(id.checked_sub(1)? as usize).and_then(|e| e.handle)
    }

    /// A listing by priority level, for `primo check`: the session's tasks when `tasks` is given
    /// (an installed recipe), the committed ones otherwise.
    pub fn describe(&self, tasks: Option<&TaskSet>, joints: Joints) -> String {
        use std::fmt::Write;
        let mut rows: Vec<(u32, bool, String)> = Vec::new();
        let width = self.entries.iter().filter_map(|e| e.name.as_ref()).map(|n| n.chars().count()).max().unwrap_or(1);
        for (i, e) in self.entries.iter().enumerate() {
            if e.removed || e.discarded {
                continue;
            }
            let task = match tasks {
                Some(set) => e.handle.and_then(|h| set.get(h)),
                None => e.task.as_ref(),
            };
            let Some(t) = task else { continue };
            let mut line = format!("  #{:<3} {:<width$}  {}", i + 1, e.name.as_deref().unwrap_or("-"), e.label);
            if !matches!(t.kind, TaskKind::Posture { .. }) {
                let _ = write!(line, "  weight {}  recruit {}", t.weight, joints.describe_recruiting(&t.recruiting));
                let _ = write!(line, "  tolerance {}", t.tolerance);
            }
            if let TaskKind::Posture { gain, .. } = &t.kind {
                let _ = write!(line, "  gain {gain}");
            }
            if t.ramp_s > 0.0 {
                let _ = write!(line, "  ramp {} s", t.ramp_s);
            }
            match &e.binding {
                Some(Binding::Sensor(s)) => {
                    let _ = write!(line, "  goal <- sensor {s}");
                }
                Some(Binding::Expr(p)) => {
                    let _ = write!(line, "  goal <- {}", p.text());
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
}

/// Sets a task's local offset (the kinds that have one).
pub(crate) fn set_offset(kind: &mut TaskKind, o: DVec3) {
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
pub(crate) fn apply_goal(kind: &mut TaskKind, g: &Goal) -> u8 {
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

/// Sets `goal_missing`; without a ramp the activation follows at once (ramps do it otherwise).
fn set_goal_missing(task: &mut Task, missing: bool) {
    if task.goal_missing != missing {
        task.goal_missing = missing;
        if task.ramp_s <= 0.0 {
            task.activation = if task.enabled && !missing { 1.0 } else { 0.0 };
        }
    }
}

/// Applies a committed change to one task: the one code path for the registry's copy and the
/// session's task. A removal is the caller's (it removes the task, not edits it).
fn edit(task: &mut Task, change: &Change, missing: bool) {
    match change {
        Change::Priority(p) => task.priority = *p,
        Change::Recruiting(r) => task.recruiting = r.clone(),
        Change::Weight(w) => task.weight = *w,
        Change::Goal(g) => {
            apply_goal(&mut task.kind, g);
            set_goal_missing(task, missing);
        }
        Change::Bind(_) => {
            // The binding pass of this frame sets the goal (or marks it missing).
        }
        Change::Offset(o) => set_offset(&mut task.kind, *o),
        Change::Activate => {
            // What `TaskSet::activate` does to its task, then: no goal, no activation.
            if !task.enabled {
                task.enabled = true;
                if task.ramp_s <= 0.0 {
                    task.activation = 1.0;
                }
                if let TaskKind::FixPosition { held_m, .. } = &mut task.kind {
                    *held_m = None;
                }
            }
            if task.goal_missing && task.ramp_s <= 0.0 {
                task.activation = 0.0;
            }
        }
        Change::Deactivate => {
            // What `TaskSet::deactivate` does to its task.
            task.enabled = false;
            if task.ramp_s <= 0.0 {
                task.activation = 0.0;
            }
        }
        Change::Remove => {}
    }
}

/// Applies a committed change to the session's task `h`. Priority and recruiting change what the
/// solver's caches are built from, so they go through [`TaskSet::get_mut`], which tells the caches;
/// the other edits happen every frame and leave the structure as it is.
fn apply(set: &mut TaskSet, h: TaskHandle, change: &Change, missing: bool) {
    let task = match change {
        Change::Remove => {
            set.remove(h);
            return;
        }
        Change::Priority(_) | Change::Recruiting(_) => set.get_mut(h),
        _ => set.goal_mut(h),
    };
    if let Some(task) = task {
        edit(task, change, missing);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn goal_of(set: &TaskSet, h: TaskHandle) -> DVec3 {
        match set.get(h).map(|t| &t.kind) {
            Some(TaskKind::Position { goal_m, .. }) => *goal_m,
            other => panic!("not a position task: {other:?}"),
        }
    }

    /// A position constraint on joint 0 with a fixed goal (metres), created by the top level.
    fn registry_with_goal(goal_m: DVec3) -> (Registry, u64) {
        let mut registry = Registry::default();
        let id = registry.create(NewConstraint {
            name: Some("hand".into()),
            kind: Kind::Position,
            effector: Some(0),
            label: "position(root)".into(),
            goal_ramp_s: 0.0,
            task: Task::new(TaskKind::position(0, DVec3::ZERO, goal_m)),
            binding: None,
            parts: POINT,
        });
        registry.commit(None, None);
        (registry, id)
    }

    #[test]
    fn a_second_install_gets_the_committed_state_not_the_sessions() {
        let (mut registry, id) = registry_with_goal(DVec3::new(0.1, 0.2, 1.0));
        let mut session = TaskSet::new();
        registry.install(&mut session);
        let goal_m = DVec3::new(0.3, 0.2, 1.1);
        registry.change(id, Change::Goal(Goal::Point(goal_m))).unwrap();
        registry.commit(Some(&mut session), Some(1));
        let h = registry.task_handle(id).expect("installed");
        assert_eq!(goal_of(&session, h), goal_m);
        // The session moves its copy on its own (ramps, blends); a new installation must not see it.
        session.goal_mut(h).unwrap().activation = 0.25;
        let mut scratch = TaskSet::new();
        registry.install(&mut scratch);
        let h2 = registry.task_handle(id).expect("installed again");
        assert_eq!(goal_of(&scratch, h2), goal_m);
        assert_eq!(scratch.get(h2).unwrap().activation, 1.0);
        assert_eq!(scratch.len(), 1);
    }

    #[test]
    fn a_rolled_back_change_never_reaches_the_session() {
        let goal_m = DVec3::new(0.1, 0.2, 1.0);
        let (mut registry, id) = registry_with_goal(goal_m);
        let mut session = TaskSet::new();
        registry.install(&mut session);
        let h = registry.task_handle(id).unwrap();
        registry.change(id, Change::Goal(Goal::Point(DVec3::new(9.0, 9.0, 9.0)))).unwrap();
        registry.change(id, Change::Remove).unwrap();
        assert_eq!(registry.constraint_id("hand"), None, "a removal frees the name at once");
        registry.rollback();
        registry.commit(Some(&mut session), Some(1));
        assert_eq!(goal_of(&session, h), goal_m);
        assert_eq!(registry.constraint_id("hand"), Some(id), "the rollback gives the name back");
        assert_eq!(registry.live("set_goal", id).map(|(k, _)| k), Ok(Kind::Position));
    }

    #[test]
    fn a_removal_leaves_both_copies() {
        let (mut registry, id) = registry_with_goal(DVec3::new(0.1, 0.2, 1.0));
        let mut session = TaskSet::new();
        registry.install(&mut session);
        registry.change(id, Change::Remove).unwrap();
        registry.commit(Some(&mut session), Some(1));
        assert!(session.is_empty());
        assert_eq!(registry.task_handle(id), None);
        let mut again = TaskSet::new();
        registry.install(&mut again);
        assert!(again.is_empty(), "a removed constraint is not installed again");
        assert!(registry.live("set_goal", id).unwrap_err().0.contains("was removed"));
    }

    #[test]
    fn activation_edits_match_the_task_sets_own() {
        // `edit` repeats what `TaskSet::activate` / `deactivate` do to a task, so that the registry's
        // copy and the session's task go through one function; this keeps the two from drifting.
        for ramp_s in [0.0, 0.2] {
            for goal_missing in [false, true] {
                let mut task = Task::new(TaskKind::FixPosition {
                    effector: 0,
                    local_offset_m: DVec3::ZERO,
                    held_m: Some(DVec3::X),
                })
                .with_ramp(ramp_s);
                task.goal_missing = goal_missing;
                let mut set = TaskSet::new();
                let h = set.insert(task.clone());
                for change in [Change::Deactivate, Change::Activate, Change::Activate, Change::Deactivate] {
                    edit(&mut task, &change, goal_missing);
                    match change {
                        Change::Activate => {
                            set.activate(h);
                            let t = set.goal_mut(h).unwrap();
                            if t.goal_missing && t.ramp_s <= 0.0 {
                                t.activation = 0.0;
                            }
                        }
                        _ => {
                            set.deactivate(h);
                        }
                    }
                    assert_eq!(set.get(h), Some(&task), "ramp {ramp_s} s, goal missing {goal_missing}, {change:?}");
                }
            }
        }
    }
}
