//! Constraints ("tasks") and the [`TaskSet`] that holds them.
//!
//! A task asks something of the body: an effector point at a goal position, a segment at a goal
//! orientation, the centre of mass over the feet, a joint at a target angle, ... Each task has
//! - a **priority level** (1 is highest; any number of levels): a level is solved only in the space of
//!   motions that leave every higher level unchanged;
//! - a **weight** within its level (levels are weighted least squares);
//! - a **recruited joint set**: the joints allowed to move for it (a list, or a count of joints up the
//!   chain from its effector); the other columns of its Jacobian are zero;
//! - an **activity** with a ramp, so that switching a task on or off never makes the body pop: the
//!   activation moves linearly between 0 and 1 over `ramp_s` seconds of frames. Ramping out, the error
//!   a task asks to correct is scaled by its activation. Ramping in, that is not enough: an offline
//!   solve iterates to convergence, so a scaled step still closes the whole gap in one frame. A task
//!   with a goal point or rotation therefore ramps in by its goal instead (a [`GoalBlend`]): the goal
//!   starts where the effector is and slides to the real goal over the ramp, whatever the number of
//!   iterations. The same blend smooths a computed goal that jumps ([`TaskSet::blend_goal`]);
//! - a **tolerance** (metres or radians) under which it counts as met, and a **clamp** on the norm of
//!   the error step it asks for in one iteration (keeps the linearisation valid).
//!
//! Tasks are addressed by generational [`TaskHandle`]s: a handle to a removed task is stale, and every
//! lookup with it returns `None` (a script error, never a crash).
//!
//! ```
//! use primo::tasks::{TaskSet, TaskKind, Task};
//! use glam::DVec3;
//! let mut tasks = TaskSet::new();
//! let hand = tasks.insert(Task::new(TaskKind::position(5, DVec3::ZERO, DVec3::new(0.3, 0.2, 1.2))).with_priority(2));
//! assert_eq!(tasks.get(hand).map(|t| t.priority), Some(2));
//! tasks.remove(hand);
//! assert!(tasks.get(hand).is_none());
//! ```

pub mod points;
pub mod stack;
pub mod support;
pub mod upright;

mod linearize;

pub use linearize::{error_norm, linearize, recruit_mask, root_chain, task_error, task_residual, TaskScratch};
pub use stack::TaskStack;

use crate::skeleton::{Skeleton, UpAxis};
use glam::{DQuat, DVec3};
use slotmap::{new_key_type, SlotMap};

new_key_type! {
    /// A generational handle to a task in a [`TaskSet`].
    pub struct TaskHandle;
}

impl TaskHandle {
    /// A stable number for reports and scripts (slot index and generation packed together).
    pub fn to_bits(self) -> u64 {
        slotmap::Key::data(&self).as_ffi()
    }
    pub fn from_bits(bits: u64) -> Self {
        slotmap::KeyData::from_ffi(bits).into()
    }
}

/// What the centre-of-mass task aims at.
#[derive(Debug, Clone, PartialEq)]
pub enum ComTarget {
    /// A goal point (3 rows), or only its horizontal part when `horizontal_only`.
    Point { goal_m: DVec3, horizontal_only: bool },
    /// Keep the horizontal projection of the centre of mass inside the support polygon of these joints
    /// (the convex hull of their floor projections) shrunk by `margin_m`: no rows while well inside;
    /// pulled to the nearest inside point when outside; held on the line of the nearest edge (one row
    /// along its normal, no error) while within [`SUPPORT_HOLD_BAND_M`] inside it.
    Support { joints: Vec<usize>, margin_m: f64 },
}

/// The kinds of task. Effectors are joint indices of the skeleton; `local_offset_m` is a point in the
/// effector joint's frame.
#[derive(Debug, Clone, PartialEq)]
pub enum TaskKind {
    Position {
        effector: usize,
        local_offset_m: DVec3,
        goal_m: DVec3,
    },
    Orientation {
        effector: usize,
        goal: DQuat,
    },
    Pose {
        effector: usize,
        local_offset_m: DVec3,
        goal_m: DVec3,
        goal: DQuat,
    },
    /// Holds the effector point where it was when the task became active.
    FixPosition {
        effector: usize,
        local_offset_m: DVec3,
        held_m: Option<DVec3>,
    },
    CenterOfMass(ComTarget),
    /// A unit axis of the effector's frame points at a target (2 rows: the axis's own twist is free).
    LookAt {
        effector: usize,
        local_axis: DVec3,
        target_m: DVec3,
    },
    /// A unit axis of the effector's frame along the world up, the heading free (2 rows: the tilt
    /// about the two floor axes; see [`upright`]).
    Upright {
        effector: usize,
        local_axis: DVec3,
    },
    /// Each degree of freedom of the joint at a target value.
    JointTarget {
        joint: usize,
        values: Vec<f64>,
    },
    /// The lowest-priority attraction to a reference posture (full `q` vector), with a gain (1/iteration).
    /// Its level is ignored: it always acts below every other level.
    Posture {
        reference: Vec<f64>,
        gain: f64,
    },
}

impl TaskKind {
    pub fn position(effector: usize, local_offset_m: DVec3, goal_m: DVec3) -> Self {
        TaskKind::Position { effector, local_offset_m, goal_m }
    }
    /// The effector joint, for kinds that have one.
    pub fn effector(&self) -> Option<usize> {
        match self {
            TaskKind::Position { effector, .. }
            | TaskKind::Orientation { effector, .. }
            | TaskKind::Pose { effector, .. }
            | TaskKind::FixPosition { effector, .. }
            | TaskKind::LookAt { effector, .. }
            | TaskKind::Upright { effector, .. } => Some(*effector),
            TaskKind::JointTarget { joint, .. } => Some(*joint),
            TaskKind::CenterOfMass(_) | TaskKind::Posture { .. } => None,
        }
    }
    /// A short name of the kind, as in the recipe API.
    pub fn kind_name(&self) -> &'static str {
        match self {
            TaskKind::Position { .. } => "position",
            TaskKind::Orientation { .. } => "orientation",
            TaskKind::Pose { .. } => "pose",
            TaskKind::FixPosition { .. } => "fix_position",
            TaskKind::CenterOfMass(_) => "center_of_mass",
            TaskKind::LookAt { .. } => "look_at",
            TaskKind::Upright { .. } => "upright",
            TaskKind::JointTarget { .. } => "joint_target",
            TaskKind::Posture { .. } => "posture",
        }
    }
}

/// Which joints a task may move.
#[derive(Debug, Clone, PartialEq, Default)]
pub enum Recruiting {
    /// Every joint (within the solver's scope).
    #[default]
    All,
    /// These joints only.
    Joints(Vec<usize>),
    /// The effector's joint and the joints above it, counting only joints that have degrees of freedom.
    Chain(usize),
}

/// One constraint. Build with [`Task::new`] and the `with_` methods.
#[derive(Debug, Clone, PartialEq)]
pub struct Task {
    pub kind: TaskKind,
    pub name: Option<String>,
    /// 1 is the highest priority.
    pub priority: u32,
    pub weight: f64,
    pub recruiting: Recruiting,
    /// Residual under which the task is met (metres, or radians for orientations and joints).
    pub tolerance: f64,
    /// Largest error step asked for in one iteration (metres or radians).
    pub max_step: f64,
    /// Seconds to ramp activation from 0 to 1 (and back).
    pub ramp_s: f64,
    /// Whether the task is switched on (the activation ramps towards this).
    pub enabled: bool,
    /// Current activation in [0, 1].
    pub activation: f64,
    /// Set when the goal comes from a sensor whose sample is missing: the task ramps out meanwhile.
    pub goal_missing: bool,
    /// While set, the goal the task aims at slides from where the effector was to its real goal.
    pub blend: Option<GoalBlend>,
}

/// A goal brought in gradually: the task aims at `goal - w d0` (positions) or
/// `slerp(1, r0, w) goal` (rotations), where `d0` / `r0` is how far the effector was from the goal
/// when the blend was captured, and `w = 1 - elapsed / duration` falls linearly to 0. The offset
/// follows the goal: a sensor that moves during the blend is followed, and only the discrepancy at
/// the start is faded. Captured at the first evaluation of the task after the blend starts (the start
/// of the next solve, from the posture the previous frame left).
#[derive(Debug, Clone, PartialEq)]
pub struct GoalBlend {
    pub duration_s: f64,
    pub elapsed_s: f64,
    /// Goal minus effector position at capture (points), metres.
    pub point_offset_m: Option<DVec3>,
    /// `effector * goal^-1` at capture (world frame), for orientation goals.
    pub rotation_offset: Option<DQuat>,
    captured: bool,
}

impl GoalBlend {
    pub fn new(duration_s: f64) -> Self {
        GoalBlend { duration_s, elapsed_s: 0.0, point_offset_m: None, rotation_offset: None, captured: false }
    }
    /// Share of the captured offset still applied (1 at the start, 0 at the end).
    pub fn weight(&self) -> f64 {
        if self.duration_s <= 0.0 {
            0.0
        } else {
            (1.0 - self.elapsed_s / self.duration_s).clamp(0.0, 1.0)
        }
    }
    fn point_goal(&mut self, goal_m: DVec3, effector_m: DVec3) -> DVec3 {
        if !self.captured || self.point_offset_m.is_none() {
            self.point_offset_m = Some(goal_m - effector_m);
        }
        goal_m - self.point_offset_m.unwrap_or(DVec3::ZERO) * self.weight()
    }
    fn rotation_goal(&mut self, goal: DQuat, effector: DQuat) -> DQuat {
        if !self.captured || self.rotation_offset.is_none() {
            let r = effector * goal.conjugate();
            self.rotation_offset = Some(if r.w < 0.0 { -r } else { r });
        }
        let r = self.rotation_offset.unwrap_or(DQuat::IDENTITY);
        DQuat::IDENTITY.slerp(r, self.weight()) * goal
    }
}

/// True for the kinds whose goal a [`GoalBlend`] can move (a point or a rotation to aim at).
pub fn blends_goal(kind: &TaskKind) -> bool {
    matches!(
        kind,
        TaskKind::Position { .. }
            | TaskKind::Orientation { .. }
            | TaskKind::Pose { .. }
            | TaskKind::CenterOfMass(ComTarget::Point { .. })
    )
}

impl Task {
    pub fn new(kind: TaskKind) -> Self {
        Task {
            kind,
            name: None,
            priority: 1,
            weight: 1.0,
            recruiting: Recruiting::All,
            tolerance: 1e-3,
            max_step: 0.1,
            ramp_s: 0.0,
            enabled: true,
            activation: 1.0,
            goal_missing: false,
            blend: None,
        }
    }
    pub fn with_priority(mut self, priority: u32) -> Self {
        self.priority = priority.max(1);
        self
    }
    pub fn with_weight(mut self, weight: f64) -> Self {
        self.weight = weight;
        self
    }
    pub fn with_recruiting(mut self, recruiting: Recruiting) -> Self {
        self.recruiting = recruiting;
        self
    }
    pub fn with_tolerance(mut self, tolerance: f64) -> Self {
        self.tolerance = tolerance;
        self
    }
    pub fn with_name(mut self, name: &str) -> Self {
        self.name = Some(name.to_string());
        self
    }
    pub fn with_ramp(mut self, ramp_s: f64) -> Self {
        self.ramp_s = ramp_s.max(0.0);
        self
    }
    pub fn with_max_step(mut self, max_step: f64) -> Self {
        self.max_step = max_step;
        self
    }
    /// True when the task contributes to the solve now.
    pub fn is_active(&self) -> bool {
        self.activation > 0.0
    }
    /// Number of rows this kind writes at most.
    pub fn max_rows(&self, skeleton: &Skeleton) -> usize {
        match &self.kind {
            TaskKind::Position { .. } | TaskKind::Orientation { .. } | TaskKind::FixPosition { .. } => 3,
            TaskKind::Pose { .. } => 6,
            TaskKind::CenterOfMass(_) => 3,
            TaskKind::LookAt { .. } | TaskKind::Upright { .. } => 2,
            TaskKind::JointTarget { joint, .. } => skeleton.joint(*joint).dofs.len(),
            TaskKind::Posture { .. } => 0,
        }
    }
}

/// The set of tasks of a session, with generational handles.
#[derive(Debug, Clone, Default)]
pub struct TaskSet {
    tasks: SlotMap<TaskHandle, Task>,
    /// Bumped on every structural change, so caches (masks, order) know to rebuild.
    revision: u64,
}

impl TaskSet {
    pub fn new() -> Self {
        Self::default()
    }
    pub fn insert(&mut self, task: Task) -> TaskHandle {
        self.revision += 1;
        self.tasks.insert(task)
    }
    pub fn remove(&mut self, handle: TaskHandle) -> Option<Task> {
        self.revision += 1;
        self.tasks.remove(handle)
    }
    pub fn get(&self, handle: TaskHandle) -> Option<&Task> {
        self.tasks.get(handle)
    }
    /// Mutable access; marks the set as changed.
    pub fn get_mut(&mut self, handle: TaskHandle) -> Option<&mut Task> {
        self.revision += 1;
        self.tasks.get_mut(handle)
    }
    /// Mutable access that does not mark a structural change (goal updates every frame).
    pub fn goal_mut(&mut self, handle: TaskHandle) -> Option<&mut Task> {
        self.tasks.get_mut(handle)
    }
    pub fn len(&self) -> usize {
        self.tasks.len()
    }
    pub fn is_empty(&self) -> bool {
        self.tasks.is_empty()
    }
    pub fn clear(&mut self) {
        self.revision += 1;
        self.tasks.clear();
    }
    pub fn iter(&self) -> impl Iterator<Item = (TaskHandle, &Task)> {
        self.tasks.iter()
    }
    pub fn iter_mut(&mut self) -> impl Iterator<Item = (TaskHandle, &mut Task)> {
        self.tasks.iter_mut()
    }
    pub fn revision(&self) -> u64 {
        self.revision
    }
    /// The task with this name, if any.
    pub fn find(&self, name: &str) -> Option<TaskHandle> {
        self.tasks.iter().find(|(_, t)| t.name.as_deref() == Some(name)).map(|(h, _)| h)
    }
    /// Switches a task on; its activation ramps up from where it is.
    pub fn activate(&mut self, handle: TaskHandle) -> bool {
        match self.tasks.get_mut(handle) {
            Some(t) => {
                if !t.enabled {
                    t.enabled = true;
                    if t.ramp_s <= 0.0 {
                        t.activation = 1.0;
                    }
                    if let TaskKind::FixPosition { held_m, .. } = &mut t.kind {
                        *held_m = None;
                    }
                }
                true
            }
            None => false,
        }
    }
    /// Switches a task off; its activation ramps down to zero.
    pub fn deactivate(&mut self, handle: TaskHandle) -> bool {
        match self.tasks.get_mut(handle) {
            Some(t) => {
                t.enabled = false;
                if t.ramp_s <= 0.0 {
                    t.activation = 0.0;
                }
                true
            }
            None => false,
        }
    }
    /// Brings the task's next goal in gradually over `duration_s` seconds, from where its effector is
    /// at the next solve (see [`GoalBlend`]); a blend already running restarts from there. Returns
    /// false for a stale handle or a kind without a point or rotation goal.
    pub fn blend_goal(&mut self, handle: TaskHandle, duration_s: f64) -> bool {
        match self.tasks.get_mut(handle) {
            Some(t) if blends_goal(&t.kind) && duration_s > 0.0 => {
                t.blend = Some(GoalBlend::new(duration_s));
                true
            }
            _ => false,
        }
    }
    /// Advances every activation ramp and goal blend by one frame of `dt_s` seconds. A task that
    /// starts ramping in (its activation below 1 and rising) starts a [`GoalBlend`] over its ramp
    /// time; the blend ends no earlier than the activation reaches 1.
    pub fn advance_ramps(&mut self, dt_s: f64) {
        for (_, t) in self.tasks.iter_mut() {
            let target = if t.enabled && !t.goal_missing { 1.0 } else { 0.0 };
            if target == 0.0 {
                t.blend = None;
            } else if t.activation < 1.0 && t.blend.is_none() && t.ramp_s > 0.0 && dt_s > 0.0 && blends_goal(&t.kind) {
                // Ramping in (from off, or back from a ramp-out cut short): the goal may be far from
                // the effector, and only a moving goal stops a converging solve from jumping to it.
                t.blend = Some(GoalBlend::new(t.ramp_s));
            }
            if let Some(b) = &mut t.blend {
                b.elapsed_s += dt_s.max(0.0);
                if b.elapsed_s >= b.duration_s {
                    t.blend = None;
                }
            }
            if t.ramp_s <= 0.0 || dt_s <= 0.0 {
                t.activation = target;
            } else {
                let delta = dt_s / t.ramp_s;
                if target > t.activation {
                    t.activation = (t.activation + delta).min(1.0);
                } else if target < t.activation {
                    t.activation = (t.activation - delta).max(0.0);
                }
            }
            if t.activation == 0.0 {
                if let TaskKind::FixPosition { held_m, .. } = &mut t.kind {
                    *held_m = None;
                }
            }
        }
    }
}

/// Depth inside the support polygon (metres) within which a support constraint holds the centre of
/// mass on the nearest edge's line instead of letting it go.
///
/// An inequality that writes no rows while satisfied lets the lower levels push the centre of mass
/// straight out again at the next iteration, and the solve alternates between the two without
/// settling (it does on the clarinet recipe when the knee marker is occluded; `docs/solver.md`
/// gives the figures). Holding the constraint active on
/// its boundary, the way an active set keeps a bound that is reached, stops that; the band only needs
/// to catch the point where the pull back inside left it, so it is kept thin.
pub const SUPPORT_HOLD_BAND_M: f64 = 0.001;

/// Two unit vectors spanning the floor plane for an up axis, in a fixed order.
pub fn floor_basis(up: UpAxis) -> (DVec3, DVec3) {
    match up {
        UpAxis::X => (DVec3::Y, DVec3::Z),
        UpAxis::Y => (DVec3::Z, DVec3::X),
        UpAxis::Z => (DVec3::X, DVec3::Y),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_returning_task_blends_its_goal_in_from_the_effector() {
        let mut tasks = TaskSet::new();
        let goal = DVec3::new(0.1, 0.0, 1.0);
        let h = tasks.insert(Task::new(TaskKind::position(3, DVec3::ZERO, goal)).with_ramp(0.2));
        // Lost: ramps out, no blend.
        tasks.get_mut(h).expect("task").goal_missing = true;
        for _ in 0..30 {
            tasks.advance_ramps(0.01);
        }
        assert_eq!(tasks.get(h).map(|t| (t.activation, t.blend.is_none())), Some((0.0, true)));
        // Back: the first frame starts a blend at 1 - 0.01 / 0.2 of the offset.
        tasks.get_mut(h).expect("task").goal_missing = false;
        tasks.advance_ramps(0.01);
        let t = tasks.get_mut(h).expect("task");
        let b = t.blend.as_mut().expect("a blend starts on re-entry");
        assert!((b.weight() - 0.95).abs() < 1e-12);
        let effector = DVec3::new(0.0, 0.0, 1.0);
        let aimed = b.point_goal(goal, effector);
        assert!((aimed - (effector + (goal - effector) * 0.05)).length() < 1e-12, "{aimed}");
        b.captured = true;
        // The offset is kept while the goal moves on: the sensor is followed.
        let moved = goal + DVec3::new(0.0, 0.02, 0.0);
        assert!((b.point_goal(moved, DVec3::ZERO) - (aimed + DVec3::new(0.0, 0.02, 0.0))).length() < 1e-12);
        for _ in 0..19 {
            tasks.advance_ramps(0.01);
        }
        assert!(tasks.get(h).is_some_and(|t| t.blend.is_none() && t.activation == 1.0), "blend over after 0.2 s");
    }

    #[test]
    fn a_rotation_blend_starts_at_the_effector_orientation() {
        let mut b = GoalBlend::new(0.2);
        let goal = DQuat::from_rotation_z(1.0);
        let effector = DQuat::from_rotation_x(0.5);
        assert!(b.rotation_goal(goal, effector).dot(effector).abs() > 1.0 - 1e-12);
        b.captured = true;
        b.elapsed_s = 0.2;
        assert!(b.rotation_goal(goal, effector).dot(goal).abs() > 1.0 - 1e-12);
    }
}
