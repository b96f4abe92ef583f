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

pub use stack::TaskStack;

use crate::kinematics::{self, ball, Coordinates, FkBuffer};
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

/// Scratch used while linearising tasks (support polygon points).
#[derive(Debug, Clone, Default)]
pub struct TaskScratch {
    points: Vec<[f64; 2]>,
    hull: Vec<[f64; 2]>,
    shrunk: Vec<[f64; 2]>,
    rows3: Vec<f64>,
    /// Outward normal (floor coordinates) of the edge a support constraint holds the centre of mass
    /// on, when it writes that single row.
    hold_normal: [f64; 2],
}

/// Fills the dof mask of a task from its recruiting and the solver scope.
pub fn recruit_mask(skeleton: &Skeleton, task: &Task, scope: &[bool], mask: &mut Vec<bool>) {
    let n = skeleton.dof_count();
    mask.clear();
    match &task.recruiting {
        Recruiting::All => mask.extend_from_slice(&scope[..n]),
        Recruiting::Joints(joints) => {
            mask.resize(n, false);
            for &j in joints {
                if j < skeleton.joint_count() {
                    for i in skeleton.dof_range(j) {
                        mask[i] = scope[i];
                    }
                }
            }
        }
        Recruiting::Chain(count) => {
            mask.resize(n, false);
            let mut left = *count;
            let mut j = task.kind.effector();
            while let (Some(k), true) = (j, left > 0) {
                let range = skeleton.dof_range(k);
                if !range.is_empty() {
                    for i in range {
                        mask[i] = scope[i];
                    }
                    left -= 1;
                }
                j = skeleton.joint(k).parent;
            }
        }
    }
    if matches!(task.kind, TaskKind::Posture { .. }) {
        for j in root_chain(skeleton) {
            for i in skeleton.dof_range(j) {
                mask[i] = false;
            }
        }
    }
}

/// The joints a posture attraction leaves out: the skeleton's root, which places and turns the whole
/// body. Pulling it towards reference values would pull the body towards the world origin or a fixed
/// heading, which no reference posture means. (On rigs with a floor-level reference bone as root, the
/// pelvis below it stays in the attraction: it only says how the pelvis sits on the reference bone,
/// which carries the heading.)
pub fn root_chain(skeleton: &Skeleton) -> Vec<usize> {
    vec![skeleton.root()]
}

/// The error of a task now, as a vector (metres or radians) with its row count; `None` for tasks that
/// write no rows now (inactive support constraint, posture). Also captures a fix-position's hold point.
pub fn task_error(
    skeleton: &Skeleton,
    fk: &FkBuffer,
    task: &mut Task,
    up: UpAxis,
    scratch: &mut TaskScratch,
) -> Option<([f64; 6], usize)> {
    let mut e = [0.0; 6];
    let blend = &mut task.blend;
    let point_goal = |blend: &mut Option<GoalBlend>, goal_m: DVec3, p: DVec3| match blend {
        Some(b) => b.point_goal(goal_m, p),
        None => goal_m,
    };
    let rotation_goal = |blend: &mut Option<GoalBlend>, goal: DQuat, r: DQuat| match blend {
        Some(b) => b.rotation_goal(goal, r),
        None => goal,
    };
    let rows = match &mut task.kind {
        TaskKind::Position { effector, local_offset_m, goal_m } => {
            let p = fk.point_world(*effector, *local_offset_m);
            put3(&mut e, 0, point_goal(blend, *goal_m, p) - p);
            3
        }
        TaskKind::Orientation { effector, goal } => {
            let r = fk.world_from_joint[*effector].quat();
            put3(&mut e, 0, kinematics::rotation_error(r, rotation_goal(blend, *goal, r)));
            3
        }
        TaskKind::Pose { effector, local_offset_m, goal_m, goal } => {
            let p = fk.point_world(*effector, *local_offset_m);
            let r = fk.world_from_joint[*effector].quat();
            put3(&mut e, 0, point_goal(blend, *goal_m, p) - p);
            put3(&mut e, 3, kinematics::rotation_error(r, rotation_goal(blend, *goal, r)));
            6
        }
        TaskKind::FixPosition { effector, local_offset_m, held_m } => {
            let p = fk.point_world(*effector, *local_offset_m);
            let held = *held_m.get_or_insert(p);
            put3(&mut e, 0, held - p);
            3
        }
        TaskKind::CenterOfMass(ComTarget::Point { goal_m, horizontal_only }) => {
            let d = point_goal(blend, *goal_m, fk.com_world) - fk.com_world;
            if *horizontal_only {
                let (a, b) = floor_basis(up);
                e[0] = d.dot(a);
                e[1] = d.dot(b);
                2
            } else {
                put3(&mut e, 0, d);
                3
            }
        }
        TaskKind::CenterOfMass(ComTarget::Support { joints, margin_m }) => {
            let (a, b) = floor_basis(up);
            scratch.points.clear();
            for &j in joints.iter() {
                let p = fk.joint_position(j);
                scratch.points.push([p.dot(a), p.dot(b)]);
            }
            if scratch.points.is_empty() {
                return None;
            }
            support::convex_hull(&mut scratch.points, &mut scratch.hull);
            support::shrink_polygon(&scratch.hull, *margin_m, &mut scratch.shrunk);
            let c = [fk.com_world.dot(a), fk.com_world.dot(b)];
            if let Some((depth, outward)) = support::depth_inside(&scratch.shrunk, c) {
                if depth >= SUPPORT_HOLD_BAND_M {
                    return None;
                }
                scratch.hold_normal = outward;
                return Some((e, 1));
            }
            let target = support::nearest_inside(&scratch.shrunk, c);
            let d = [target[0] - c[0], target[1] - c[1]];
            if d[0] == 0.0 && d[1] == 0.0 {
                // On a polygon without interior (one or two support points).
                return None;
            }
            e[0] = d[0];
            e[1] = d[1];
            2
        }
        TaskKind::LookAt { effector, local_axis, target_m } => {
            let rot = fk.joint_rotation(*effector);
            let axis = (rot * *local_axis).normalize_or_zero();
            let to_target = (*target_m - fk.joint_position(*effector)).normalize_or_zero();
            let (b1, b2) = perpendicular_basis(axis);
            let c = axis.cross(to_target);
            let s = c.length();
            let angle = s.atan2(axis.dot(to_target));
            let w = if s > 1e-12 {
                c * (angle / s)
            } else if axis.dot(to_target) < 0.0 {
                b1 * angle
            } else {
                DVec3::ZERO
            };
            e[0] = w.dot(b1);
            e[1] = w.dot(b2);
            2
        }
        TaskKind::Upright { effector, local_axis } => {
            let axis = (fk.joint_rotation(*effector) * *local_axis).normalize_or_zero();
            let [x, y] = upright::tilt_error(axis, up);
            e[0] = x;
            e[1] = y;
            2
        }
        TaskKind::JointTarget { joint, values } => {
            let range = skeleton.dof_range(*joint);
            let m = range.len().min(6);
            // q is not in the FK buffer; the caller fills joint errors (see `linearize`).
            let _ = values;
            m
        }
        TaskKind::Posture { .. } => return None,
    };
    if let Some(b) = &mut task.blend {
        b.captured = true;
    }
    Some((e, rows))
}

fn put3(e: &mut [f64; 6], at: usize, v: DVec3) {
    e[at] = v.x;
    e[at + 1] = v.y;
    e[at + 2] = v.z;
}

/// Two unit vectors perpendicular to `axis` and to each other.
fn perpendicular_basis(axis: DVec3) -> (DVec3, DVec3) {
    let helper = if axis.x.abs() < 0.9 { DVec3::X } else { DVec3::Y };
    let b1 = axis.cross(helper).normalize_or_zero();
    let b2 = axis.cross(b1);
    (b1, b2)
}

/// The residual norm of a task's error (what [`linearize`] returns, without writing rows). For joint
/// targets it needs `q`; a joint target with fewer values than the joint has dofs leaves the rest free.
pub fn task_residual(
    skeleton: &Skeleton,
    fk: &FkBuffer,
    q: &[f64],
    task: &mut Task,
    up: UpAxis,
    scratch: &mut TaskScratch,
) -> f64 {
    if let TaskKind::JointTarget { joint, values } = &task.kind {
        let mut sq = 0.0;
        let mut largest = 0.0f64;
        joint_target_error(skeleton, *joint, values, q, |_, _, d| {
            sq += d * d;
            largest = largest.max(d.abs());
        });
        return if sq.is_finite() { sq.sqrt() } else { largest * (sq / (largest * largest)).sqrt() };
    }
    match task_error(skeleton, fk, task, up, scratch) {
        Some((e, m)) => error_norm(&e[..m]),
        None => 0.0,
    }
}

/// The Euclidean norm of an error vector, finite for every finite vector: the sum of squares of a goal
/// about 1e154 m away overflows, and an infinite residual would clamp the task's step to nothing, so
/// the solver would drop the task without a word. Such a vector is scaled by its largest entry first;
/// below that the plain sum is used (the same bits as before for every reachable goal).
pub fn error_norm(e: &[f64]) -> f64 {
    let sq: f64 = e.iter().map(|v| v * v).sum();
    if sq.is_finite() {
        return sq.sqrt();
    }
    let largest = e.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    if !largest.is_finite() {
        return f64::INFINITY;
    }
    largest * e.iter().map(|v| (v / largest) * (v / largest)).sum::<f64>().sqrt()
}

/// Calls `visit(k, i, error)` for every degree of freedom `i` (the joint's `k`-th) of a joint target:
/// the target minus the value, or, on the rotations of a ball joint, the local increment that turns
/// the joint to the target (what the solver's unit column for that dof moves; see
/// [`crate::kinematics::ball`]). A missing value targets the current one.
fn joint_target_error(
    skeleton: &Skeleton,
    joint: usize,
    values: &[f64],
    q: &[f64],
    mut visit: impl FnMut(usize, usize, f64),
) {
    let range = skeleton.dof_range(joint);
    let target = |k: usize| values.get(k).copied().unwrap_or(q[range.start + k]);
    let ball = ball::ball_first_dof(skeleton.joint(joint));
    let ball_error = ball.map(|f| {
        let i = range.start + f;
        let axes = ball::ball_axes(skeleton.joint(joint), f);
        ball::ball_difference(&axes, [q[i], q[i + 1], q[i + 2]], [target(f), target(f + 1), target(f + 2)])
    });
    for (k, i) in range.clone().enumerate() {
        let d = match (ball, ball_error) {
            (Some(f), Some(e)) if (f..f + 3).contains(&k) => e[k - f],
            _ => target(k) - q[i],
        };
        visit(k, i, d);
    }
}

/// Writes one task's rows (Jacobian and clamped, weighted, activation-scaled error) onto the stack.
/// Returns the task's residual norm before the step (0 for a task that writes no rows).
#[allow(clippy::too_many_arguments)]
pub fn linearize(
    skeleton: &Skeleton,
    fk: &FkBuffer,
    q: &[f64],
    task: &mut Task,
    mask: &[bool],
    up: UpAxis,
    scratch: &mut TaskScratch,
    stack: &mut TaskStack,
) -> f64 {
    let n = skeleton.dof_count();
    let w = task.weight.max(0.0).sqrt();
    // A blending goal already makes the ramp; scaling the step too would slow it again online.
    let activation = if task.blend.is_some() { 1.0 } else { task.activation };
    let max_step = task.max_step;
    if let TaskKind::JointTarget { joint, values } = &task.kind {
        let m = skeleton.dof_range(*joint).len();
        let (jac, err) = stack.push_rows(m);
        let mut sq = 0.0;
        joint_target_error(skeleton, *joint, values, q, |k, i, d| {
            sq += d * d;
            if mask[i] {
                jac[k * n + i] = w;
            }
            err[k] = d;
        });
        let residual = if sq.is_finite() { sq.sqrt() } else { error_norm(err) };
        scale_error(err, residual, max_step, w * activation);
        return residual;
    }
    let Some((e, m)) = task_error(skeleton, fk, task, up, scratch) else {
        return 0.0;
    };
    let residual = error_norm(&e[..m]);
    let (jac, err) = stack.push_rows(m);
    err.copy_from_slice(&e[..m]);
    scale_error(err, residual, max_step, w * activation);
    match &task.kind {
        TaskKind::Position { effector, local_offset_m, .. }
        | TaskKind::FixPosition { effector, local_offset_m, .. } => {
            let p = fk.point_world(*effector, *local_offset_m);
            kinematics::point_jacobian_in(INCREMENTS, skeleton, fk, *effector, p, Some(mask), jac);
        }
        TaskKind::Orientation { effector, .. } => {
            kinematics::orientation_jacobian_in(INCREMENTS, skeleton, fk, *effector, Some(mask), jac);
        }
        TaskKind::Pose { effector, local_offset_m, .. } => {
            let p = fk.point_world(*effector, *local_offset_m);
            let (top, bottom) = jac.split_at_mut(3 * n);
            kinematics::point_jacobian_in(INCREMENTS, skeleton, fk, *effector, p, Some(mask), top);
            kinematics::orientation_jacobian_in(INCREMENTS, skeleton, fk, *effector, Some(mask), bottom);
        }
        TaskKind::CenterOfMass(ComTarget::Point { horizontal_only: false, .. }) => {
            kinematics::com_jacobian_in(INCREMENTS, skeleton, fk, Some(mask), jac);
        }
        TaskKind::CenterOfMass(_) => {
            scratch.rows3.resize(3 * n, 0.0);
            kinematics::com_jacobian_in(INCREMENTS, skeleton, fk, Some(mask), &mut scratch.rows3);
            let (a, b) = floor_basis(up);
            if m == 1 {
                let [x, y] = scratch.hold_normal;
                project_rows(&scratch.rows3, n, &[a * x + b * y], jac);
            } else {
                project_rows(&scratch.rows3, n, &[a, b], jac);
            }
        }
        TaskKind::LookAt { effector, local_axis, .. } => {
            scratch.rows3.resize(3 * n, 0.0);
            kinematics::orientation_jacobian_in(INCREMENTS, skeleton, fk, *effector, Some(mask), &mut scratch.rows3);
            let axis = (fk.joint_rotation(*effector) * *local_axis).normalize_or_zero();
            let (b1, b2) = perpendicular_basis(axis);
            project_rows(&scratch.rows3, n, &[b1, b2], jac);
        }
        TaskKind::Upright { effector, local_axis } => {
            scratch.rows3.resize(3 * n, 0.0);
            kinematics::orientation_jacobian_in(INCREMENTS, skeleton, fk, *effector, Some(mask), &mut scratch.rows3);
            let axis = (fk.joint_rotation(*effector) * *local_axis).normalize_or_zero();
            upright::tilt_rows(axis, up, &scratch.rows3, n, jac);
        }
        TaskKind::JointTarget { .. } | TaskKind::Posture { .. } => {}
    }
    if w != 1.0 {
        for v in jac.iter_mut() {
            *v *= w;
        }
    }
    residual
}

/// The solver steps ball joints in local rotation increments (see [`crate::kinematics::ball`]), so
/// every task row is written in those coordinates.
const INCREMENTS: Coordinates = Coordinates::Increments;

/// Scales an error step: norm-clamped to `max_step`, then multiplied by `factor`.
fn scale_error(err: &mut [f64], norm: f64, max_step: f64, factor: f64) {
    let clamp = if max_step > 0.0 && norm > max_step { max_step / norm } else { 1.0 };
    let s = clamp * factor;
    for v in err.iter_mut() {
        *v *= s;
    }
}

/// rows_out[k] = dirs[k]^T * rows3 (rows3 is 3 x n).
fn project_rows(rows3: &[f64], n: usize, dirs: &[DVec3], out: &mut [f64]) {
    for (k, d) in dirs.iter().enumerate() {
        for i in 0..n {
            out[k * n + i] = d.x * rows3[i] + d.y * rows3[n + i] + d.z * rows3[2 * n + i];
        }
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
