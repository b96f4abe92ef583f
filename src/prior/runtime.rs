//! The prior in a session: every frame, after the recipe has set its goals and before the solve, the
//! sensed effectors' goals are turned into features, the model predicts a whole posture, and that
//! prediction becomes constraints below the sensors:
//!
//! - at the request's level N, a foot the prior finds planted is held where it planted (a
//!   fix-position constraint, released when the prior lifts it), by the leg joints no sensor depends
//!   on, so that it cannot disturb a sensor (`PriorRuntime::hold_feet`);
//! - at level N + 1 (N without contacts), the body root at its predicted place relative to the
//!   reference sensor, in the heading frame;
//! - below every level, every unlocked joint below the body root is attracted to its predicted value
//!   in the last null space. At gain 1 that attraction is the least-squares solution of a level of
//!   joint targets on every degree of freedom (the null space's projector applied to the difference),
//!   at the cost of one projection instead of a level with as many rows as the body has degrees of
//!   freedom; [`PRIOR_GAIN`] says why it takes a fifth of that per iteration. The recipe's own
//!   `posture(...)` attraction adds to it.
//!
//! Strict priority does the rest: the sensors above are solved first and exactly, and the prior only
//! decides what they leave free. The features of a sensor whose sample is missing come from the
//! posture solved on the previous frame, so losing a sensor never changes which features are
//! searched.

use super::features::{Effector, EffectorPose, FeatureLayout, TargetLayout, VELOCITY_LAG_S};
use super::file::PriorData;
use super::model::{Model, ModelKind};
use super::search::Query;
use crate::kinematics::{forward_kinematics, wrap_angle, FkBuffer};
use crate::posture::Posture;
use crate::skeleton::{DofKind, Skeleton, UpAxis};
use crate::tasks::{Recruiting, Task, TaskHandle, TaskKind, TaskSet};
use glam::{DMat3, DQuat, DVec3};
use std::collections::VecDeque;
use std::sync::Arc;
use std::time::Instant;

/// What a recipe's `prior(#{ ... })` asks for.
#[derive(Debug, Clone, PartialEq)]
pub struct PriorRequest {
    /// Level of the foot contacts; the predicted pose goes one level below (see the module docs).
    /// `None`: one below the lowest constraint of the recipe.
    pub priority: Option<u32>,
    /// Weight of the predicted pose's constraints.
    pub weight: f64,
    pub model: ModelKind,
    /// Cut-off of the first-order smoothing of the prediction, Hz (0: none).
    pub smoothing_hz: f64,
    /// Hold planted feet.
    pub contacts: bool,
    /// Set the joints no other constraint depends on to the prediction before the solve
    /// ([`free_joints`]); otherwise only the attraction pulls them.
    pub free_joints: bool,
    /// With `free_joints`: where the prediction is unsure, a free joint takes only a share of it.
    /// The share is `exp(-(s / free_spread_rad)^2)`, with `s` the spread of the blended angle (see
    /// [`agreed_share`]). 0: the whole prediction, however unsure.
    pub free_spread_rad: f64,
    /// Also search the mirror image of every clip (left and right swapped; see [`super::mirror`]).
    pub mirror: bool,
}

impl Default for PriorRequest {
    fn default() -> Self {
        PriorRequest {
            priority: None,
            weight: 1.0,
            model: ModelKind::default(),
            smoothing_hz: 4.0,
            contacts: true,
            free_joints: true,
            free_spread_rad: 0.0,
            mirror: false,
        }
    }
}

/// A planted share above this plants a foot, below [`RELEASE_SHARE`] lifts it (hysteresis, so a
/// share near the threshold does not toggle the hold every frame). The share is a blend of 64
/// neighbours: on motion unlike the database they disagree, the share of a standing foot stays
/// below one half, and a hold at 0.65 came too seldom. At 0.3 the feet skate less than without a
/// prior on every subject of the corpus, at the cost of a little on the walks the database knows
/// best, where the held foot is sometimes planted early (the sweep is in docs/prior.md, "Foot
/// contacts").
pub const PLANT_SHARE: f64 = 0.3;
pub const RELEASE_SHARE: f64 = 0.15;
/// Seconds a foot hold takes to ramp in and out (a few frames at 60 to 120 Hz).
pub const CONTACT_RAMP_S: f64 = 0.08;
/// Farthest a held ankle stays from where the predicted leg puts it, metres (see `hold_feet`).
pub const CONTACT_LEASH_M: f64 = 0.1;
/// Gain of the attraction to the predicted posture at weight 1 (share of the remaining difference
/// taken per iteration). A full step (1) is the least-squares answer of a joint-target level, but the
/// solver then spends the frame's iterations bringing the higher levels back after each long
/// null-space step: on fast climbing motion (cmu_01_08, 20 iterations) level 1 was within tolerance on
/// 81 % of the frames at gain 1 and on every frame at 0.2, with the same error (see docs/prior.md).
pub const PRIOR_GAIN: f64 = 0.2;
/// Largest change of a joint (radians, or metres) the prior's attraction asks for in one frame.
pub const MAX_PULL_PER_FRAME: f64 = 0.15;
/// Longest step (metres, radians) the body root's position and orientation goals ask for in one
/// iteration. The root is moved in the null space of every sensor, so the arms and spine bend to keep
/// the sensed effectors still; a long root step moves the sensors' own levels by its second-order
/// effect, and on a frame where the predicted root is far off (decimetres) the iterations then go to
/// bringing those levels back. At the tasks' default (0.1 m) the head tracker of vr_three_point was
/// within its 2 mm on 89 % of the frames of cmu_01_08 (climbing, subject 01 left out of the prior) and
/// the hands on 81 %; at these values on all of them, with the same MPJPE (docs/prior.md).
const ROOT_POSITION_STEP_M: f64 = 0.02;
const ROOT_ORIENTATION_STEP_RAD: f64 = 0.05;
/// Longest move of the reference sensor along the floor between two frames that the body is carried
/// along (see [`carry_body`]): a jump past it (a teleport, a reset of the tracking) is left to the
/// solve.
const MAX_CARRY_M: f64 = 0.5;
/// Tolerance of the prior's constraints (radians, metres): the prediction is not more precise than
/// this, so converging further would only spend iterations.
pub const POSE_TOLERANCE: f64 = 0.02;

/// The model fitted for one set of sensed effectors.
struct Fitted {
    key: Vec<(usize, [u64; 3], bool)>,
    /// Features of the session (world up).
    layout: FeatureLayout,
    targets: TargetLayout,
    model: Model,
}

/// A sensed effector, with its goal position and orientation this frame (`None` where its sample
/// is missing).
type Sensed = (Effector, Option<DVec3>, Option<DQuat>);

/// The prior's state in one session.
pub struct PriorRuntime {
    data: Arc<PriorData>,
    fitted: Option<Fitted>,
    /// Skeleton the model was fitted on ([`Skeleton::id`]): a calibration refits.
    skeleton_id: u64,
    model_kind: ModelKind,
    /// Whether the fitted database holds the clips' mirror images.
    mirrored: bool,
    /// The clips with their mirror images, for the skeleton of that id (`None`: it has no mirror),
    /// kept so that a refit for other sensors does not mirror the database again.
    with_mirror: Option<(u64, Option<Arc<PriorData>>)>,
    /// What the session should tell the user once (a mirror the skeleton cannot have).
    notes: Vec<String>,
    /// The attraction to the predicted posture, and its reference (every degree of freedom).
    posture_task: Option<TaskHandle>,
    reference: Vec<f64>,
    root_tasks: Option<(TaskHandle, TaskHandle)>,
    /// The reference sensor's floor point on the last frame (see [`carry_body`]).
    reference_floor_m: Option<DVec3>,
    feet: [Option<TaskHandle>; 2],
    history: VecDeque<(f64, Vec<DVec3>)>,
    smoothed: Vec<f64>,
    raw: Vec<f64>,
    features: Vec<f64>,
    /// The nearest-neighbour search's state, warm from the last frame.
    search: Query,
    last_time_s: Option<f64>,
    heading: DQuat,
    fk: FkBuffer,
    poses: Vec<EffectorPose>,
    /// `free[j]`: joint `j` moves no constraint but the prior's pose ([`free_joints`]).
    free: Vec<bool>,
    /// The joints each foot's hold may move: the free joints of its leg.
    foot_joints: [Vec<usize>; 2],
    /// Queries answered and the microseconds they took (feature extraction and model).
    pub queries: u64,
    pub query_us: f64,
    /// Sum over queries of the distance to the nearest database frame (k-NN), metres.
    pub nearest_m: f64,
}

impl PriorRuntime {
    /// A prior for sessions on `skeleton`; refused when it was built for another skeleton.
    pub fn new(data: Arc<PriorData>, skeleton: &Skeleton) -> Result<Self, String> {
        let data = match data.header.skeleton.check(skeleton) {
            Ok(()) => data,
            Err(e) => Arc::new(moved_onto(&data, skeleton).map_err(|why| format!("{e}, and {why}"))?),
        };
        if data.frame_count() == 0 {
            return Err("the prior holds no frame".into());
        }
        Ok(PriorRuntime {
            data,
            fitted: None,
            skeleton_id: skeleton.id(),
            model_kind: ModelKind::default(),
            mirrored: false,
            with_mirror: None,
            notes: Vec::new(),
            posture_task: None,
            reference: Vec::new(),
            root_tasks: None,
            reference_floor_m: None,
            feet: [None; 2],
            history: VecDeque::new(),
            smoothed: Vec::new(),
            raw: Vec::new(),
            features: Vec::new(),
            search: Query::default(),
            last_time_s: None,
            heading: DQuat::IDENTITY,
            fk: FkBuffer::new(skeleton),
            poses: Vec::new(),
            free: Vec::new(),
            foot_joints: [Vec::new(), Vec::new()],
            queries: 0,
            query_us: 0.0,
            nearest_m: 0.0,
        })
    }

    /// Whether the model is fitted (for the sensed effectors of the last frame, or of the recipe
    /// when the session was given the prior).
    pub fn is_fitted(&self) -> bool {
        self.fitted.is_some()
    }

    /// Messages for the user since the last call (each said once): a `mirror` request the
    /// skeleton cannot honour.
    pub fn take_notes(&mut self) -> Vec<String> {
        std::mem::take(&mut self.notes)
    }

    pub fn data(&self) -> &PriorData {
        &self.data
    }

    fn owns(&self, h: TaskHandle) -> bool {
        self.posture_task == Some(h)
            || self.root_tasks.is_some_and(|(a, b)| a == h || b == h)
            || self.feet.contains(&Some(h))
    }

    /// Removes every constraint the prior put in `tasks`.
    pub fn clear(&mut self, tasks: &mut TaskSet) {
        if let Some(h) = self.posture_task.take() {
            tasks.remove(h);
        }
        if let Some((a, b)) = self.root_tasks.take() {
            tasks.remove(a);
            tasks.remove(b);
        }
        for h in self.feet.iter_mut().filter_map(|f| f.take()) {
            tasks.remove(h);
        }
        self.reference_floor_m = None;
    }

    /// Fits the model for the effectors the recipe's constraints sense, unless it already is: a
    /// session calls this before its first frame, so that the fit (the forward kinematics of every
    /// database frame, and the index) is not paid inside that frame. A frame whose sensed effectors
    /// changed (a reload) refits in [`Self::update`].
    pub fn prepare(
        &mut self,
        skeleton: &Skeleton,
        tasks: &TaskSet,
        up: UpAxis,
        request: &PriorRequest,
    ) -> Result<(), String> {
        let sensed = self.sensed(tasks, self.contact_level(tasks, request));
        if sensed.is_empty() {
            return Ok(());
        }
        self.fit_for(&sensed, skeleton, up, request)
    }

    /// The level of the prior's foot holds: the request's, or the one below every constraint.
    fn contact_level(&self, tasks: &TaskSet, request: &PriorRequest) -> u32 {
        request.priority.unwrap_or_else(|| {
            tasks
                .iter()
                .filter(|(h, t)| !self.owns(*h) && !matches!(t.kind, TaskKind::Posture { .. }))
                .map(|(_, t)| t.priority)
                .max()
                .unwrap_or(0)
                + 1
        })
    }

    /// Fits the model for `sensed` unless it is fitted for them on this skeleton with this model.
    fn fit_for(
        &mut self,
        sensed: &[Sensed],
        skeleton: &Skeleton,
        up: UpAxis,
        request: &PriorRequest,
    ) -> Result<(), String> {
        // Compared in place: this runs on every frame, and the key is built only for a refit.
        let key_of = |s: &Sensed| (s.0.joint, s.0.offset_m.to_array().map(f64::to_bits), s.0.orientation);
        let refit = match &self.fitted {
            Some(f) => {
                f.key.len() != sensed.len()
                    || f.key.iter().zip(sensed).any(|(k, s)| *k != key_of(s))
                    || self.skeleton_id != skeleton.id()
                    || self.model_kind != request.model
                    || self.mirrored != request.mirror
            }
            None => true,
        };
        if refit {
            let key = sensed.iter().map(key_of).collect();
            let effectors: Vec<Effector> = sensed.iter().map(|s| s.0).collect();
            let data = if request.mirror { self.mirrored_database(skeleton) } else { self.data.clone() };
            self.fitted = Some(fit(&data, skeleton, effectors, up, request.model, key)?);
            self.skeleton_id = skeleton.id();
            self.model_kind = request.model;
            self.mirrored = request.mirror;
            self.history.clear();
            self.last_time_s = None;
            // The reference sensor may be another one now: its move from the old one's floor point
            // is no motion of the performer's.
            self.reference_floor_m = None;
        }
        Ok(())
    }

    /// The prior's clips with their mirror images appended, mirrored once per skeleton; the clips
    /// as recorded, with a note for the user, where the skeleton has no mirror.
    fn mirrored_database(&mut self, skeleton: &Skeleton) -> Arc<PriorData> {
        if !matches!(&self.with_mirror, Some((id, _)) if *id == skeleton.id()) {
            let images = match super::mirror::Mirror::of(skeleton) {
                Ok(mirror) => Some(Arc::new(with_mirror_images(&self.data, &mirror))),
                Err(why) => {
                    self.notes.push(format!(
                        "prior(#{{ mirror: true }}): skeleton '{}' has no mirror image ({why}); the prior searches \
                         the clips as recorded",
                        skeleton.name
                    ));
                    None
                }
            };
            self.with_mirror = Some((skeleton.id(), images));
        }
        match &self.with_mirror {
            Some((_, Some(data))) => data.clone(),
            _ => self.data.clone(),
        }
    }

    /// One frame (see the module documentation). `posture` is the one the previous frame left,
    /// `locked[j]` says which joints are out of the solver's scope.
    #[allow(clippy::too_many_arguments)]
    pub fn update(
        &mut self,
        skeleton: &Skeleton,
        tasks: &mut TaskSet,
        posture: &mut Posture,
        locked: &[bool],
        time_s: f64,
        up: UpAxis,
        request: &PriorRequest,
    ) -> Result<(), String> {
        // A reload clears the task set: forget handles that are gone.
        if self.posture_task.is_some_and(|h| tasks.get(h).is_none())
            || self.root_tasks.is_some_and(|(a, _)| tasks.get(a).is_none())
        {
            self.clear(tasks);
        }
        for f in self.feet.iter_mut() {
            if f.is_some_and(|h| tasks.get(h).is_none()) {
                *f = None;
            }
        }
        forward_kinematics(skeleton, posture, &mut self.fk);
        let contact_level = self.contact_level(tasks, request);
        let pose_level = if request.contacts { contact_level + 1 } else { contact_level };
        let sensed = self.sensed(tasks, contact_level);
        if sensed.is_empty() {
            self.clear(tasks);
            return Ok(());
        }
        self.fit_for(&sensed, skeleton, up, request)?;
        let Some(fitted) = &self.fitted else { return Ok(()) };
        let t0 = Instant::now();

        // Where the sensed effectors are: their goals, or the last solved posture where a sample is
        // missing.
        self.poses.clear();
        for (e, goal_m, goal_rot) in &sensed {
            let fk_pose = EffectorPose {
                position_m: self.fk.point_world(e.joint, e.offset_m),
                rotation: self.fk.world_from_joint[e.joint].quat(),
            };
            self.poses.push(EffectorPose {
                position_m: goal_m.unwrap_or(fk_pose.position_m),
                rotation: goal_rot.unwrap_or(fk_pose.rotation),
            });
        }
        let positions: Vec<DVec3> = self.poses.iter().map(|p| p.position_m).collect();
        let before = self
            .history
            .iter()
            .rev()
            .find(|(t, _)| *t <= time_s - VELOCITY_LAG_S + 1e-9)
            .or(self.history.front())
            .map(|(_, p)| p.clone())
            .unwrap_or_else(|| positions.clone());
        self.history.push_back((time_s, positions));
        while self.history.len() > 2 && self.history[1].0 <= time_s - VELOCITY_LAG_S {
            self.history.pop_front();
        }
        let heading_rotation = if fitted.layout.heading_from_sensor {
            self.poses[fitted.layout.reference].rotation
        } else {
            self.fk.world_from_joint[fitted.layout.heading_joint].quat()
        };
        if let Some(h) = fitted.layout.heading(heading_rotation) {
            self.heading = h;
        }
        let heading = self.heading;
        self.features.resize(fitted.layout.dims(), 0.0);
        fitted.layout.write(&self.poses, &before, heading, &mut self.features);
        self.raw.resize(fitted.targets.len, 0.0);
        self.nearest_m += fitted.model.predict(&self.features, &mut self.raw, &mut self.search);

        // First-order smoothing of the prediction (in the encoded space, where angles are cosines and
        // sines, so it never wraps).
        let dt = self.last_time_s.map_or(0.0, |t| (time_s - t).max(0.0));
        self.last_time_s = Some(time_s);
        let alpha = if self.smoothed.len() != self.raw.len() || request.smoothing_hz <= 0.0 || dt <= 0.0 {
            1.0
        } else {
            1.0 - (-std::f64::consts::TAU * request.smoothing_hz * dt).exp()
        };
        if self.smoothed.len() != self.raw.len() {
            self.smoothed.clone_from(&self.raw);
        }
        for (s, r) in self.smoothed.iter_mut().zip(&self.raw) {
            *s += alpha * (r - *s);
        }
        self.queries += 1;
        self.query_us += t0.elapsed().as_secs_f64() * 1e6;

        let y = &self.smoothed;
        let targets = &fitted.targets;
        let layout = &fitted.layout;
        // The predicted posture below the body root, as the attraction of the last null space (see
        // the module documentation): values near the current ones where an angle wraps.
        if self.reference.len() != skeleton.dof_count() {
            self.reference = vec![0.0; skeleton.dof_count()];
        }
        self.reference.copy_from_slice(&posture.q);
        for &(i, slot, angle) in &targets.dofs {
            let j = skeleton.dof_joint(i);
            if locked.get(j).copied().unwrap_or(false) {
                continue;
            }
            // At most MAX_PULL_PER_FRAME away from where the joint is: the attraction then never asks
            // the solver for a step so long that its linearisation (and with it the higher levels)
            // would have to catch up within the frame's iterations; 0.15 rad per frame is still
            // 9 rad/s at 60 Hz, faster than a limb moves. An angle aims the shorter way round.
            let change =
                if angle { wrap_angle(y[slot + 1].atan2(y[slot]) - posture.q[i]) } else { y[slot] - posture.q[i] };
            // And within the joint's limits: the database holds postures of other performers and
            // rigs, and an attraction towards a value past a limit pushes the joint against it on
            // every iteration, where the clamping loop holds it and the rest of the chain takes up
            // what the attraction still asks for.
            let (lo, hi) = skeleton.dof(i).limits.unwrap_or((f64::NEG_INFINITY, f64::INFINITY));
            self.reference[i] = (posture.q[i] + change.clamp(-MAX_PULL_PER_FRAME, MAX_PULL_PER_FRAME)).clamp(lo, hi);
        }
        // Degrees of freedom that no other constraint depends on (the legs under head and hand
        // trackers) take the prediction at once, in the posture the solve starts from; see
        // [`free_joints`] for why the attraction alone left them behind.
        let (pose_task, root_tasks, feet) = (self.posture_task, self.root_tasks, self.feet);
        let own = |h: TaskHandle| {
            pose_task == Some(h) || root_tasks.is_some_and(|(a, b)| a == h || b == h) || feet.contains(&Some(h))
        };
        free_joints(skeleton, tasks, own, &mut self.free);
        // The joints a planted foot may move: the free ones of its leg (see `hold_feet`).
        for (k, foot) in targets.feet.iter().enumerate() {
            self.foot_joints[k].clear();
            let mut j = *foot;
            while let Some(joint) = j {
                if self.free[joint] && !locked.get(joint).copied().unwrap_or(false) {
                    self.foot_joints[k].push(joint);
                }
                j = skeleton.joint(joint).parent;
            }
        }
        if !request.free_joints {
            self.free.fill(false);
        }
        let share = request.weight.clamp(0.0, 1.0);
        for &(i, slot, angle) in &targets.dofs {
            let j = skeleton.dof_joint(i);
            if !self.free[j] || locked.get(j).copied().unwrap_or(false) {
                continue;
            }
            let change =
                if angle { wrap_angle(y[slot + 1].atan2(y[slot]) - posture.q[i]) } else { y[slot] - posture.q[i] };
            let (lo, hi) = skeleton.dof(i).limits.unwrap_or((f64::NEG_INFINITY, f64::INFINITY));
            let share = if angle { share * agreed_share(y[slot], y[slot + 1], request.free_spread_rad) } else { share };
            posture.q[i] = (posture.q[i] + share * change).clamp(lo, hi);
            self.reference[i] = posture.q[i];
        }
        let gain = (PRIOR_GAIN * request.weight).clamp(0.0, 1.0);
        // Goals change every frame through `goal_mut`, which does not mark the task set as changed:
        // `get_mut` would make the solver rebuild its order and masks on every frame.
        match self.posture_task.and_then(|h| tasks.goal_mut(h)) {
            Some(task) => {
                if let TaskKind::Posture { reference, gain: g } = &mut task.kind {
                    reference.clone_from(&self.reference);
                    *g = gain;
                }
            }
            None => {
                self.posture_task = Some(
                    tasks.insert(
                        Task::new(TaskKind::Posture { reference: self.reference.clone(), gain })
                            .with_name("prior:posture")
                            .with_priority(pose_level),
                    ),
                );
            }
        }
        let root = targets.body;
        // A sensor on the body root's own segment places the root: the root's goals are left out
        // then (see `sensed_on_root`).
        let root_enabled =
            !sensed.iter().any(|(e, goal_m, _)| goal_m.is_some() && sensed_on_root(skeleton, locked, e, root));
        // The body root, placed in the heading frame.
        let s = targets.root_slot;
        let origin = layout.origin(&self.poses);
        // The body goes along with the reference sensor's motion along the floor before the solve
        // (see `carry_body`), so that the root's goal starts each frame about as far off as the
        // last frame left it.
        if let (true, Some(before_m)) = (root_enabled, self.reference_floor_m) {
            let moved_m = origin - before_m;
            if moved_m.length() <= MAX_CARRY_M {
                carry_body(skeleton, &self.fk, posture, locked, root, moved_m);
            }
        }
        self.reference_floor_m = Some(origin);
        let goal_m = layout.root_anchor(&self.poses) + layout.from_frame(heading, DVec3::new(y[s], y[s + 1], y[s + 2]));
        let c = DQuat::from_xyzw(y[s + 3], y[s + 4], y[s + 5], y[s + 6]);
        let current = self.fk.world_from_joint[root].quat();
        let mut goal =
            if c.length_squared() > 1e-12 { layout.rotation_from_frame(heading, c.normalize()) } else { current };
        // Without a sensed orientation at the reference the heading is the solved posture's own, and
        // a predicted turn of the body root relative to it would turn the heading with it on the next
        // frame, and so on: the body would spin. So the root keeps its current heading; the prior
        // decides its tilt and its place, the sensors its turning.
        if !layout.heading_from_sensor {
            goal = keep_heading(goal, current, layout.up());
        }
        match self.root_tasks {
            Some((a, b)) => {
                if let Some(TaskKind::Position { goal_m: g, .. }) = tasks.goal_mut(a).map(|t| &mut t.kind) {
                    *g = goal_m;
                }
                if let Some(TaskKind::Orientation { goal: g, .. }) = tasks.goal_mut(b).map(|t| &mut t.kind) {
                    *g = goal;
                }
                for h in [a, b] {
                    let changed = tasks.get(h).is_some_and(|t| {
                        t.priority != pose_level || t.weight != request.weight || t.enabled != root_enabled
                    });
                    if let (true, Some(t)) = (changed, tasks.get_mut(h)) {
                        t.priority = pose_level;
                        t.weight = request.weight;
                        t.enabled = root_enabled;
                    }
                }
            }
            None => {
                let mut position = Task::new(TaskKind::position(root, DVec3::ZERO, goal_m))
                    .with_name("prior:root_position")
                    .with_priority(pose_level)
                    .with_weight(request.weight)
                    .with_tolerance(POSE_TOLERANCE)
                    .with_max_step(ROOT_POSITION_STEP_M);
                let mut orientation = Task::new(TaskKind::Orientation { effector: root, goal })
                    .with_name("prior:root_orientation")
                    .with_priority(pose_level)
                    .with_weight(request.weight)
                    .with_tolerance(POSE_TOLERANCE)
                    .with_max_step(ROOT_ORIENTATION_STEP_RAD);
                position.enabled = root_enabled;
                orientation.enabled = root_enabled;
                self.root_tasks = Some((tasks.insert(position), tasks.insert(orientation)));
            }
        }
        if request.contacts {
            forward_kinematics(skeleton, posture, &mut self.fk);
        }
        self.hold_feet(tasks, contact_level, request.contacts);
        Ok(())
    }

    /// Planted feet: while the prior's planted share of a foot is high ([`PLANT_SHARE`], released
    /// below [`RELEASE_SHARE`]), its ankle is held where it was when it planted, at the contact level.
    ///
    /// The hold recruits only the free joints of that leg (`foot_joints`, from [`free_joints`]):
    /// joints that move no sensor. Its Jacobian is then zero on every degree of freedom a higher level
    /// uses, so strict priority gives it its whole step and it cannot disturb the sensors, not even by
    /// second-order effects. A hold that recruited the body root and the spine (every joint up the
    /// chain) fought the head tracker whenever the head moved away from a planted foot, and the
    /// trackers' levels then missed their tolerance on some frames (docs/prior.md, "Foot contacts",
    /// has the figures).
    /// A foot with no free joint (a sensed ankle) is not held: its sensor plants it.
    ///
    /// Each hold ramps in and out over [`CONTACT_RAMP_S`], so a release does not snap the leg to the
    /// prediction in one frame.
    fn hold_feet(&mut self, tasks: &mut TaskSet, contact_level: u32, contacts: bool) {
        let Some(fitted) = &self.fitted else { return };
        for (k, foot) in fitted.targets.feet.iter().enumerate() {
            let share = self.smoothed[fitted.targets.contact_slot + k];
            let (Some(ankle), true, false) = (*foot, contacts, self.foot_joints[k].is_empty()) else {
                if let Some(h) = self.feet[k].take() {
                    tasks.remove(h);
                }
                continue;
            };
            let h = match self.feet[k] {
                Some(h) => h,
                None => {
                    let name = if k == 0 { "prior:left_foot" } else { "prior:right_foot" };
                    let mut task =
                        Task::new(TaskKind::FixPosition { effector: ankle, local_offset_m: DVec3::ZERO, held_m: None })
                            .with_name(name)
                            .with_priority(contact_level)
                            .with_tolerance(0.001)
                            .with_ramp(CONTACT_RAMP_S);
                    task.enabled = false;
                    task.activation = 0.0;
                    let h = tasks.insert(task);
                    self.feet[k] = Some(h);
                    h
                }
            };
            let joints = &self.foot_joints[k];
            let changed = tasks.get(h).is_some_and(|t| {
                t.priority != contact_level || !matches!(&t.recruiting, Recruiting::Joints(j) if j == joints)
            });
            if let (true, Some(t)) = (changed, tasks.get_mut(h)) {
                t.priority = contact_level;
                t.recruiting = Recruiting::Joints(joints.clone());
            }
            let Some(t) = tasks.goal_mut(h) else { continue };
            let planted = t.enabled;
            // On a leash: a held point more than CONTACT_LEASH_M from where the predicted leg puts the
            // ankle is drawn after it, so the hold corrects the prediction's skating but never drags
            // the leg to a place the body has left (a wrong contact, or a body root the prediction
            // moved away); a jump back to the prediction would show as a jerk in the leg instead.
            if let TaskKind::FixPosition { held_m: Some(held_m), .. } = &mut t.kind {
                let predicted_m = self.fk.point_world(ankle, DVec3::ZERO);
                let away_m = *held_m - predicted_m;
                if away_m.length() > CONTACT_LEASH_M {
                    *held_m = predicted_m + away_m * (CONTACT_LEASH_M / away_m.length());
                }
            }
            if !planted && share > PLANT_SHARE {
                tasks.activate(h);
            } else if planted && share < RELEASE_SHARE {
                tasks.deactivate(h);
            }
        }
    }

    /// The sensed effectors: joints with a position goal (and an orientation goal, when one is set)
    /// at a level above the prior's, in a stable order. Goals are `None` while the sample is missing.
    fn sensed(&self, tasks: &TaskSet, below: u32) -> Vec<Sensed> {
        let mut out: Vec<Sensed> = Vec::new();
        let mut orientations: Vec<(usize, Option<DQuat>)> = Vec::new();
        for (h, t) in tasks.iter() {
            if t.priority >= below || self.owns(h) || !t.enabled {
                continue;
            }
            let valid = !t.goal_missing;
            match &t.kind {
                TaskKind::Position { effector, local_offset_m, goal_m } => out.push((
                    Effector { joint: *effector, offset_m: *local_offset_m, orientation: false },
                    valid.then_some(*goal_m),
                    None,
                )),
                TaskKind::Pose { effector, local_offset_m, goal_m, goal } => out.push((
                    Effector { joint: *effector, offset_m: *local_offset_m, orientation: true },
                    valid.then_some(*goal_m),
                    valid.then_some(*goal),
                )),
                TaskKind::Orientation { effector, goal } => orientations.push((*effector, valid.then_some(*goal))),
                _ => {}
            }
        }
        for (joint, goal) in orientations {
            if let Some(e) = out.iter_mut().find(|e| e.0.joint == joint && !e.0.orientation) {
                e.0.orientation = true;
                e.2 = goal;
            }
        }
        out.sort_by(|a, b| {
            (a.0.joint, a.0.offset_m.to_array().map(f64::to_bits), a.0.orientation).cmp(&(
                b.0.joint,
                b.0.offset_m.to_array().map(f64::to_bits),
                b.0.orientation,
            ))
        });
        out.dedup_by(|a, b| a.0 == b.0);
        out
    }
}

/// The share of its predicted angle that a free joint takes (`PriorRequest::free_spread_rad`), from
/// the blended cosine and sine of that angle.
///
/// Blending unit vectors shortens them as they disagree. For angles spread as a wrapped normal of
/// standard deviation `s` the blend's length is `R = exp(-s^2 / 2)`, so `R^(2 / spread^2)` is
/// `exp(-(s / spread)^2)`: 1 where the neighbours agree, falling off past `spread`. Why: on joints
/// that the sensors tell little about (the arms under `right_side`'s trunk markers), the neighbours
/// disagree, and a joint set to their blend jumps with it from frame to frame; joints whose
/// neighbours agree (the legs of a walk) gain from the prediction (docs/prior.md, section j).
///
/// ```
/// use primo::prior::runtime::agreed_share;
/// assert_eq!(agreed_share(0.6, 0.8, 0.25), 1.0); // a unit vector: the neighbours agree
/// let s = 0.25f64; // one spread apart: exp(-1)
/// let r = (-s * s / 2.0).exp();
/// assert!((agreed_share(r, 0.0, s) - (-1.0f64).exp()).abs() < 1e-12);
/// assert_eq!(agreed_share(0.1, 0.0, 0.0), 1.0); // 0: always the whole prediction
/// ```
pub fn agreed_share(cos: f64, sin: f64, spread_rad: f64) -> f64 {
    if spread_rad <= 0.0 {
        return 1.0;
    }
    cos.hypot(sin).min(1.0).powf(2.0 / (spread_rad * spread_rad))
}

/// Moves the body root by `moved_m` (world) on the translation dofs of its chain (the root's own, or
/// those of a floor-level bone above it), by the least change of their values, before the solve.
///
/// Why: the prior's root goals are the lowest level, with a step cap and a tolerance of 2 cm each.
/// On a walk the goal moves about 2.5 cm a frame, so a frame that starts where the last one ended
/// stops after one iteration with the root 1.3 to 1.6 cm behind, and the next needs two and ends
/// 0.5 cm behind: the root advances 2 and 4 cm on alternate frames, a jerk four to five times the
/// truth's at the root and all that hangs from it (docs/prior.md, "What is not met"). Carrying the
/// body with the reference sensor (an exact measurement, unlike the prediction) starts each frame
/// near the goal, so the iterations only mend the prediction's own change. The sensors' levels
/// then correct what the carry moved, as they do every frame. A translation moves everything below
/// it rigidly, so a dof's column of the root's Jacobian is its world axis, and the least-change
/// values solve a 3 x 3 system; a chain whose translation axes do not span all three directions
/// (no root translation, or a root that only slides along the floor) is left as it is.
fn carry_body(skeleton: &Skeleton, fk: &FkBuffer, posture: &mut Posture, locked: &[bool], body: usize, moved_m: DVec3) {
    // The unlocked translation dofs from the body root up to the skeleton's root.
    let translations = || {
        std::iter::successors(Some(body), |&j| skeleton.joint(j).parent)
            .filter(|&j| !locked.get(j).copied().unwrap_or(false))
            .flat_map(|j| skeleton.dof_range(j))
            .filter(|&i| skeleton.dof(i).kind == DofKind::Translation && !skeleton.dof(i).locked)
    };
    let normal = translations().fold(DMat3::ZERO, |sum, i| {
        let a = fk.dof_axis_world[i];
        sum + DMat3::from_cols(a * a.x, a * a.y, a * a.z)
    });
    if normal.determinant().abs() < 1e-9 {
        return;
    }
    let multiplier = normal.inverse() * moved_m;
    for i in translations() {
        let (lo, hi) = skeleton.dof(i).limits.unwrap_or((f64::NEG_INFINITY, f64::INFINITY));
        posture.q[i] = (posture.q[i] + fk.dof_axis_world[i].dot(multiplier)).clamp(lo, hi);
    }
}

/// Whether the sensed effector `e` moves with the body root `root` alone: it is the root itself, or
/// hangs from it through joints that cannot move (locked, or without degrees of freedom), with the
/// effector's own joint counted too unless the point is at its origin. A hip marker on the pelvis
/// segment (`right_side`) or a pelvis tracker (`six_point`) is one.
///
/// Why the prior's root goals are left out then: the sensor already places the root, and what it
/// leaves free (the pelvis's turn about the marker) is decided by the other sensors through the
/// spine and legs. The predicted tilt fought them there: on `right_side`, leave-one-subject-out over
/// the corpus, the root goals made the solve jitter up to 3.46 times the truth's (1.71 without them)
/// at a worse MPJPE (23.13 against 21.90 cm; docs/prior.md, section i). Where no sensor is on the
/// root (head and hand trackers) the goals are what places the pelvis, and they stay.
fn sensed_on_root(skeleton: &Skeleton, locked: &[bool], e: &Effector, root: usize) -> bool {
    let immovable = |j: usize| skeleton.joint(j).dofs.is_empty() || locked.get(j).copied().unwrap_or(false);
    if e.joint == root {
        return true;
    }
    if e.offset_m != DVec3::ZERO && !immovable(e.joint) {
        return false;
    }
    let mut j = skeleton.joint(e.joint).parent;
    while let Some(k) = j {
        if k == root {
            return true;
        }
        if !immovable(k) {
            return false;
        }
        j = skeleton.joint(k).parent;
    }
    false
}

/// Marks in `free` the joints whose motion changes no active constraint of `tasks` except the
/// posture attractions and those `ignore` names (the prior's own pose goals): a joint is pinned when
/// it is a strict ancestor of a constraint's effector, or the effector itself unless the constraint
/// is a point at the joint's origin (which the joint's own rotation does not move). A
/// centre-of-mass constraint depends on every joint and pins them all.
///
/// Why: the attraction to the predicted posture acts in the last null space, a fifth of the way per
/// iteration ([`PRIOR_GAIN`]), and the solver stops as soon as every constraint is within its
/// tolerance, often after one or two iterations, since the attraction has no tolerance of its own.
/// On joints the sensors constrain that is the right trade (a long null-space step there disturbs the
/// sensors' levels), but on joints no sensor sees, such as the legs under head and hand trackers, it
/// only made the solved legs lag the prediction: on a walk the thigh's flexion peaked at 30 degrees
/// where the prediction (and the truth) reached 50. Setting those joints to the prediction cannot
/// move any other constraint, so it costs the sensors nothing.
pub fn free_joints(skeleton: &Skeleton, tasks: &TaskSet, ignore: impl Fn(TaskHandle) -> bool, free: &mut Vec<bool>) {
    free.clear();
    free.resize(skeleton.joint_count(), true);
    for (h, t) in tasks.iter() {
        if !t.enabled || ignore(h) {
            continue;
        }
        let point_at_origin = match &t.kind {
            TaskKind::Posture { .. } => continue,
            TaskKind::CenterOfMass(_) => {
                free.fill(false);
                return;
            }
            TaskKind::Position { local_offset_m, .. } | TaskKind::FixPosition { local_offset_m, .. } => {
                *local_offset_m == DVec3::ZERO
            }
            _ => false,
        };
        let Some(effector) = t.kind.effector() else { continue };
        // Up the chain by parent links: this runs every frame, and `chain_to_root` allocates.
        let mut j = Some(effector);
        while let Some(k) = j {
            if k != effector || !point_at_origin {
                free[k] = false;
            }
            j = skeleton.joint(k).parent;
        }
    }
}

/// The prior moved onto another version of its rig ([`super::build::transfer`], clip by clip).
pub fn moved_onto(data: &PriorData, skeleton: &Skeleton) -> Result<PriorData, String> {
    let source = data.skeleton()?;
    let mut clips = Vec::with_capacity(data.header.clips.len());
    for (info, range) in data.clip_ranges() {
        let (postures, _) = super::build::transfer(&source, &data.postures(range), skeleton)?;
        clips.push((info.clone(), postures));
    }
    let mut moved = PriorData::from_clips(skeleton, clips, &data.header.provenance);
    moved.header.built_by.clone_from(&data.header.built_by);
    Ok(moved)
}

/// `target` turned about `up` so that its heading (the floor direction of its most horizontal axis)
/// is that of `current`.
fn keep_heading(target: DQuat, current: DQuat, up: DVec3) -> DQuat {
    let axis = [DVec3::X, DVec3::Y, DVec3::Z]
        .into_iter()
        .min_by(|a, b| (target * *a).dot(up).abs().total_cmp(&(target * *b).dot(up).abs()))
        .unwrap_or(DVec3::X);
    let floor = |v: DVec3| v - up * v.dot(up);
    let (from, to) = (floor(target * axis), floor(current * axis));
    if from.length_squared() < 1e-8 || to.length_squared() < 1e-8 {
        return target;
    }
    DQuat::from_rotation_arc(from.normalize(), to.normalize()) * target
}

/// Computes the database's features and targets for these effectors on `skeleton` and fits the model.
fn fit(
    data: &PriorData,
    skeleton: &Skeleton,
    effectors: Vec<Effector>,
    world_up: UpAxis,
    kind: ModelKind,
    key: Vec<(usize, [u64; 3], bool)>,
) -> Result<Fitted, String> {
    let session = FeatureLayout::new(skeleton, effectors.clone(), world_up.vector()).ok_or("no sensed effector")?;
    // The database is in the frame its motion was recorded in (its own up axis).
    let db = FeatureLayout::new(skeleton, effectors, data.header.up.vector()).ok_or("no sensed effector")?;
    let targets = TargetLayout::new(skeleton);
    let (features, values) = database(data, skeleton, &db, &targets);
    let model = Model::fit(kind, &features, db.dims(), values, targets.len)?;
    Ok(Fitted { key, layout: session, targets, model })
}

/// `data` with the mirror image of every clip appended (same subject, the name marked).
fn with_mirror_images(data: &PriorData, mirror: &super::mirror::Mirror) -> PriorData {
    let mut out = data.clone();
    let d = data.dof_count();
    for (info, range) in data.clip_ranges() {
        let mut info = info.clone();
        info.name.push_str(" (mirrored)");
        out.header.clips.push(info);
        let mut previous: Option<Vec<f64>> = None;
        for f in range {
            let q: Vec<f64> = data.frame(f).iter().map(|&v| v as f64).collect();
            let mirrored = mirror.apply(&q, previous.as_deref());
            out.postures.extend(mirrored.iter().map(|&v| v as f32));
            previous = Some(mirrored);
        }
    }
    debug_assert_eq!(out.postures.len(), out.frame_count() * d);
    out
}

/// Features (`frames x dims`) and encoded targets (`frames x len`) of the whole database.
pub fn database(
    data: &PriorData,
    skeleton: &Skeleton,
    layout: &FeatureLayout,
    targets: &TargetLayout,
) -> (Vec<f64>, Vec<f32>) {
    let frames = data.frame_count();
    let dims = layout.dims();
    let mut features = vec![0.0; frames * dims];
    let mut values = vec![0f32; frames * targets.len];
    let mut fk = FkBuffer::new(skeleton);
    let mut posture = Posture { q: vec![0.0; skeleton.dof_count()] };
    let mut poses = Vec::new();
    for (clip, range) in data.clip_ranges() {
        let rate = if clip.rate_hz.is_finite() && clip.rate_hz > 0.0 { clip.rate_hz } else { 60.0 };
        let lag = ((VELOCITY_LAG_S * rate).round() as usize).max(1);
        let mut all: Vec<Vec<EffectorPose>> = Vec::with_capacity(range.len());
        let mut ankles: Vec<[DVec3; 2]> = Vec::with_capacity(range.len());
        let mut heading = DQuat::IDENTITY;
        for f in range.clone() {
            for (q, &v) in posture.q.iter_mut().zip(data.frame(f)) {
                *q = v as f64;
            }
            forward_kinematics(skeleton, &posture, &mut fk);
            layout.poses(&fk, &mut poses);
            if let Some(h) = layout.heading(fk.world_from_joint[layout.heading_joint].quat()) {
                heading = h;
            }
            let row = &mut values[f * targets.len..(f + 1) * targets.len];
            targets.encode(&posture.q, &fk, layout, layout.root_anchor(&poses), heading, row);
            ankles.push(targets.feet.map(|a| a.map_or(DVec3::splat(f64::NAN), |j| fk.joint_position(j))));
            // The poses VELOCITY_LAG_S earlier in the same clip (its first frame near the start).
            let k = f - range.start;
            let earlier = if k >= lag { &all[k - lag] } else { all.first().unwrap_or(&poses) };
            let before: Vec<DVec3> = earlier.iter().map(|p| p.position_m).collect();
            layout.write(&poses, &before, heading, &mut features[f * dims..(f + 1) * dims]);
            all.push(poses.clone());
        }
        let planted = super::features::planted(&ankles, layout.up(), rate);
        for (k, f) in range.enumerate() {
            for foot in 0..2 {
                values[f * targets.len + targets.contact_slot + foot] = planted[k][foot] as u8 as f32;
            }
        }
    }
    (features, values)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::prior::file::ClipInfo;
    use crate::rig::limits::default_humanoid;
    use crate::tasks::ComTarget;

    fn dof(s: &Skeleton, joint: &str, k: usize) -> usize {
        s.dof_range(s.joint_index(joint).expect(joint)).start + k
    }

    fn joint(s: &Skeleton, name: &str) -> usize {
        s.joint_index(name).expect(name)
    }

    /// Knees and hips bend with the arms' swing, so the trackers' features tell the frames apart.
    fn motion(s: &Skeleton, frames: usize) -> Vec<Posture> {
        (0..frames)
            .map(|f| {
                let t = f as f64 / 60.0;
                let mut p = Posture::neutral(s);
                // Each joint bends towards the wider side of its range.
                let mut bend = |i: usize, amount: f64| {
                    let (lo, hi) = s.dof(i).limits.unwrap_or((-1.0, 1.0));
                    p.q[i] += if hi - p.q[i] >= p.q[i] - lo { amount } else { -amount };
                };
                let squat = 0.5 - 0.5 * (1.7 * t).cos();
                for side in ["l", "r"] {
                    bend(dof(s, &format!("{side}_knee"), 0), 0.9 * squat);
                    bend(dof(s, &format!("{side}_hip"), 0), 0.5 * squat);
                    bend(dof(s, &format!("{side}_shoulder"), 0), 0.8 * (1.7 * t).sin());
                }
                p.clamp_to_limits(s);
                p
            })
            .collect()
    }

    /// A prior of one 60 Hz clip.
    fn prior_of(s: &Skeleton, clip: &[Posture]) -> Arc<PriorData> {
        let info = ClipInfo { name: "m.bvh".into(), subject: None, frames: 0, rate_hz: 60.0, source: "test".into() };
        Arc::new(PriorData::from_clips(s, vec![(info, clip.to_vec())], "test"))
    }

    /// The humanoid, the clip of [`motion`], a runtime with its prior, and the locked joints.
    fn humanoid_with_prior() -> (Skeleton, Vec<Posture>, PriorRuntime, Vec<bool>) {
        let s = default_humanoid().expect("humanoid");
        let clip = motion(&s, 300);
        let prior = PriorRuntime::new(prior_of(&s, &clip), &s).expect("runtime");
        let locked: Vec<bool> = (0..s.joint_count()).map(|j| s.is_locked(j)).collect();
        (s, clip, prior, locked)
    }

    /// Moves every point goal of `tasks` by `by` (the performer moving, sensors and all).
    fn shift_goals(tasks: &mut TaskSet, by: DVec3) {
        let handles: Vec<TaskHandle> = tasks.iter().map(|(h, _)| h).collect();
        for h in handles {
            if let Some(TaskKind::Pose { goal_m, .. } | TaskKind::Position { goal_m, .. }) =
                tasks.goal_mut(h).map(|t| &mut t.kind)
            {
                *goal_m += by;
            }
        }
    }

    /// Head and hands at their place in `truth`, as the VR recipe sets them.
    fn trackers(s: &Skeleton, truth: &Posture) -> TaskSet {
        let mut fk = FkBuffer::new(s);
        forward_kinematics(s, truth, &mut fk);
        let mut tasks = TaskSet::new();
        for (name, level) in [("skullbase", 1), ("l_wrist", 2), ("r_wrist", 2)] {
            let j = joint(s, name);
            let kind = TaskKind::Pose {
                effector: j,
                local_offset_m: DVec3::ZERO,
                goal_m: fk.joint_position(j),
                goal: fk.world_from_joint[j].quat(),
            };
            tasks.insert(Task::new(kind).with_priority(level));
        }
        tasks
    }

    #[test]
    fn only_joints_no_constraint_depends_on_are_free() {
        let s = default_humanoid().expect("humanoid");
        let mut tasks = trackers(&s, &Posture::neutral(&s));
        let mut free = Vec::new();
        free_joints(&s, &tasks, |_| false, &mut free);
        for name in ["l_hip", "l_knee", "r_ankle"] {
            assert!(free[joint(&s, name)], "{name} is seen by no tracker");
        }
        for name in ["skullbase", "l_shoulder", "r_elbow", "r_wrist", "humanoid_root"] {
            assert!(!free[joint(&s, name)], "{name} moves a tracker");
        }
        // A point at a joint's origin does not turn with the joint: the ankle stays free under a held
        // ankle, its knee and hip do not.
        let ankle = joint(&s, "l_ankle");
        let hold = tasks.insert(Task::new(TaskKind::FixPosition {
            effector: ankle,
            local_offset_m: DVec3::ZERO,
            held_m: None,
        }));
        free_joints(&s, &tasks, |_| false, &mut free);
        assert!(free[ankle] && !free[joint(&s, "l_knee")] && !free[joint(&s, "l_hip")] && free[joint(&s, "r_knee")]);
        // ... unless the constraint is the one being ignored.
        free_joints(&s, &tasks, |h| h == hold, &mut free);
        assert!(free[joint(&s, "l_knee")]);
        // The centre of mass depends on every joint.
        tasks
            .insert(Task::new(TaskKind::CenterOfMass(ComTarget::Point { goal_m: DVec3::ZERO, horizontal_only: true })));
        free_joints(&s, &tasks, |h| h == hold, &mut free);
        assert!(free.iter().all(|f| !f));
    }

    /// The attraction aims inside the joint limits even where the database does not: a performer's
    /// posture past this skeleton's range (another rig, another body) must not have the attraction
    /// push a joint against its limit on every iteration.
    #[test]
    fn the_attraction_aims_inside_the_limits() {
        let s = default_humanoid().expect("humanoid");
        let clip = motion(&s, 300);
        let data = prior_of(&s, &clip);
        // The same skeleton with a shoulder that hardly moves, where the clip swings it by 0.8 rad.
        let mut narrow = s.clone();
        let shoulder = dof(&s, "l_shoulder", 0);
        let n = narrow.dof(shoulder).neutral;
        narrow
            .set_dof_limits(shoulder, Some((n - 0.05, n + 0.05)), crate::skeleton::LimitSource::Given)
            .expect("limits");
        let mut prior = PriorRuntime::new(data, &narrow).expect("runtime");
        let frame = (0..clip.len()).max_by(|&a, &b| clip[a].q[shoulder].total_cmp(&clip[b].q[shoulder])).unwrap_or(0);
        assert!(clip[frame].q[shoulder] - n > 0.5, "the clip swings the shoulder past the narrow range");
        let mut tasks = trackers(&narrow, &clip[frame]);
        let mut posture = clip[frame].clone();
        posture.clamp_to_limits(&narrow);
        let locked = vec![false; narrow.joint_count()];
        let request = PriorRequest { model: ModelKind::Knn { k: 1 }, ..PriorRequest::default() };
        prior.update(&narrow, &mut tasks, &mut posture, &locked, 0.0, narrow.up, &request).expect("update");
        let h = tasks.find("prior:posture").expect("the prior's attraction");
        let Some(TaskKind::Posture { reference, .. }) = tasks.get(h).map(|t| &t.kind) else { panic!("a posture task") };
        for (i, &r) in reference.iter().enumerate() {
            if let Some((lo, hi)) = narrow.dof(i).limits {
                assert!(lo - 1e-12 <= r && r <= hi + 1e-12, "dof {i}: {r} outside [{lo}, {hi}]");
            }
        }
        assert!(
            (reference[shoulder] - (n + 0.05)).abs() < 1e-9,
            "the shoulder aims at its limit: {}",
            reference[shoulder]
        );
    }

    /// A foot the prior finds planted is held by the free joints of its own leg only: nothing a
    /// tracker hangs from is recruited, so the hold cannot move a tracker's level.
    #[test]
    fn a_planted_foot_is_held_by_its_own_leg_alone() {
        let s = default_humanoid().expect("humanoid");
        // Standing still with swinging arms: both feet are planted on every frame.
        let clip: Vec<Posture> = (0..240)
            .map(|f| {
                let mut p = Posture::neutral(&s);
                p.q[dof(&s, "l_shoulder", 0)] += 0.6 * (f as f64 / 20.0).sin();
                p.clamp_to_limits(&s);
                p
            })
            .collect();
        let data = prior_of(&s, &clip);
        let mut prior = PriorRuntime::new(data, &s).expect("runtime");
        let mut tasks = trackers(&s, &clip[100]);
        let mut posture = clip[100].clone();
        let locked: Vec<bool> = (0..s.joint_count()).map(|j| s.is_locked(j)).collect();
        prior.update(&s, &mut tasks, &mut posture, &locked, 0.0, s.up, &PriorRequest::default()).expect("update");
        let tracked: Vec<usize> = ["skullbase", "l_wrist", "r_wrist"].iter().map(|n| joint(&s, n)).collect();
        for (name, ankle, hip) in [("prior:left_foot", "l_ankle", "l_hip"), ("prior:right_foot", "r_ankle", "r_hip")] {
            let h = tasks.find(name).unwrap_or_else(|| panic!("{name} held"));
            let t = tasks.get(h).expect("task");
            assert!(t.enabled, "{name} planted");
            assert!(matches!(t.kind, TaskKind::FixPosition { effector, .. } if effector == joint(&s, ankle)));
            let Recruiting::Joints(joints) = &t.recruiting else { panic!("{name}: {:?}", t.recruiting) };
            assert!(joints.contains(&joint(&s, hip)) && joints.contains(&joint(&s, ankle)), "{name}: {joints:?}");
            // The leg, and the pelvis bone the two legs hang from (it carries no tracker), not the body
            // root or the spine.
            for &j in joints {
                assert!(tracked.iter().all(|&e| !s.is_ancestor_or_self(j, e)), "{} moves a tracker", s.joint(j).name);
            }
        }
        // Without contacts, no hold.
        let request = PriorRequest { contacts: false, ..PriorRequest::default() };
        prior.update(&s, &mut tasks, &mut posture, &locked, 1.0 / 60.0, s.up, &request).expect("update");
        assert!(tasks.find("prior:left_foot").is_none() && tasks.find("prior:right_foot").is_none());
    }

    /// The body root's goals stand aside while a sensor on the root's own segment places it (a hip
    /// marker, a pelvis tracker), and are back when that sensor's sample is missing.
    #[test]
    fn the_root_goals_stand_aside_for_a_sensor_on_the_root() {
        let (s, clip, mut prior, locked) = humanoid_with_prior();
        let root = joint(&s, "humanoid_root");
        let effector = |name: &str, offset_m: DVec3| Effector { joint: joint(&s, name), offset_m, orientation: false };
        assert!(sensed_on_root(&s, &locked, &effector("humanoid_root", DVec3::X), root));
        assert!(sensed_on_root(&s, &locked, &effector("r_hip", DVec3::ZERO), root));
        // Off the hip joint's origin, the thigh's own rotation moves the point.
        assert!(!sensed_on_root(&s, &locked, &effector("r_hip", DVec3::new(0.0, -0.1, 0.0)), root));
        for name in ["r_knee", "skullbase", "l_wrist"] {
            assert!(!sensed_on_root(&s, &locked, &effector(name, DVec3::ZERO), root), "{name}");
        }

        let root_goals_enabled = |tasks: &TaskSet| {
            ["prior:root_position", "prior:root_orientation"]
                .map(|name| tasks.find(name).and_then(|h| tasks.get(h)).map(|t| t.enabled).expect(name))
        };
        let truth = &clip[170];
        let mut tasks = trackers(&s, truth);
        let mut posture = truth.clone();
        let request = PriorRequest::default();
        prior.update(&s, &mut tasks, &mut posture, &locked, 0.0, s.up, &request).expect("update");
        assert_eq!(root_goals_enabled(&tasks), [true, true], "head and hands leave the root to the prior");

        let mut fk = FkBuffer::new(&s);
        forward_kinematics(&s, truth, &mut fk);
        let hip = joint(&s, "r_hip");
        let marker =
            tasks.insert(Task::new(TaskKind::position(hip, DVec3::ZERO, fk.joint_position(hip))).with_priority(1));
        prior.update(&s, &mut tasks, &mut posture, &locked, 1.0 / 60.0, s.up, &request).expect("update");
        assert_eq!(root_goals_enabled(&tasks), [false, false], "the hip marker places the root");

        tasks.get_mut(marker).expect("marker").goal_missing = true;
        prior.update(&s, &mut tasks, &mut posture, &locked, 2.0 / 60.0, s.up, &request).expect("update");
        assert_eq!(root_goals_enabled(&tasks), [true, true], "a missing hip marker places nothing");
    }

    /// The legs under head and hand trackers take the prediction in the posture the solve starts from,
    /// the joints that move a tracker are left to the solve (the attraction, below the trackers).
    #[test]
    fn the_legs_take_the_prediction_before_the_solve() {
        let s = default_humanoid().expect("humanoid");
        let clip = motion(&s, 300);
        let data = prior_of(&s, &clip);
        let mut prior = PriorRuntime::new(data, &s).expect("runtime");
        let truth = &clip[170];
        let mut tasks = trackers(&s, truth);
        let start = Posture::neutral(&s);
        let mut posture = start.clone();
        let locked: Vec<bool> = (0..s.joint_count()).map(|j| s.is_locked(j)).collect();
        // One neighbour, so that the prediction is the database frame itself: this test is about
        // where the prediction goes, not how the blend of a 300-frame database averages it.
        let nearest = PriorRequest { model: ModelKind::Knn { k: 1 }, ..PriorRequest::default() };
        prior.update(&s, &mut tasks, &mut posture, &locked, 0.0, s.up, &nearest).expect("update");
        for name in ["l_knee", "r_knee", "l_hip"] {
            let i = dof(&s, name, 0);
            assert!((truth.q[i] - start.q[i]).abs() > 0.15, "the frame bends {name}");
            assert!((posture.q[i] - truth.q[i]).abs() < 0.02, "{name}: {} vs truth {}", posture.q[i], truth.q[i]);
        }
        for name in ["l_shoulder", "r_shoulder", "skullbase"] {
            let i = dof(&s, name, 0);
            assert_eq!(posture.q[i], start.q[i], "{name} moves a tracker: left to the solve");
        }
        // Without free joints only the attraction (in the solve) pulls the legs.
        let mut pulled = start.clone();
        let request = PriorRequest { free_joints: false, ..nearest };
        prior.update(&s, &mut tasks, &mut pulled, &locked, 0.5 / 60.0, s.up, &request).expect("update");
        assert_eq!(pulled, start);
        // At weight 0 the prior asks for nothing.
        let mut still = start.clone();
        let request = PriorRequest { weight: 0.0, ..PriorRequest::default() };
        prior.update(&s, &mut tasks, &mut still, &locked, 1.0 / 60.0, s.up, &request).expect("update");
        assert_eq!(still, start);
    }

    /// Before the solve, the body goes along with the reference sensor's move along the floor (the
    /// head's here), by exactly that move, and only while the root's goals are on: not on the first
    /// frame, not for a jump past `MAX_CARRY_M`, not while a sensor on the root places it.
    #[test]
    fn the_body_goes_along_with_the_reference_sensor() {
        let (s, clip, mut prior, locked) = humanoid_with_prior();
        let root = joint(&s, "humanoid_root");
        let up = s.up.vector();
        let root_pose = |p: &Posture| {
            let mut fk = FkBuffer::new(&s);
            forward_kinematics(&s, p, &mut fk);
            (fk.joint_position(root), fk.world_from_joint[root].quat())
        };
        let request = PriorRequest::default();
        let mut tasks = trackers(&s, &clip[100]);
        let mut posture = clip[100].clone();
        prior.update(&s, &mut tasks, &mut posture, &locked, 0.0, s.up, &request).expect("update");
        let (first_m, first_rot) = root_pose(&posture);
        assert!((first_m - root_pose(&clip[100]).0).length() < 1e-12, "nothing to carry on the first frame");

        // The performer steps 3 cm along the floor and rises 1 cm: the body goes 3 cm along.
        let step_m = DVec3::new(0.03, -0.02, 0.0).reject_from(up).normalize() * 0.03 + up * 0.01;
        shift_goals(&mut tasks, step_m);
        prior.update(&s, &mut tasks, &mut posture, &locked, 1.0 / 60.0, s.up, &request).expect("update");
        let (second_m, second_rot) = root_pose(&posture);
        let carried_m = second_m - first_m;
        assert!((carried_m - step_m.reject_from(up)).length() < 1e-9, "carried {carried_m} for a step of {step_m}");
        assert!(second_rot.angle_between(first_rot) < 1e-12, "the carry does not turn the body");

        // A jump past the limit is left to the solve.
        shift_goals(&mut tasks, DVec3::new(0.7, 0.0, 0.0).reject_from(up));
        prior.update(&s, &mut tasks, &mut posture, &locked, 2.0 / 60.0, s.up, &request).expect("update");
        assert!((root_pose(&posture).0 - second_m).length() < 1e-12, "a 0.7 m jump is not carried");

        // Without the head tracker a wrist becomes the reference, a hand's width from the head
        // along the floor: that is a new reference, not a step, and nothing is carried.
        let head = tasks.iter().find(|(_, t)| t.kind.effector() == Some(joint(&s, "skullbase"))).map(|(h, _)| h);
        let mut no_head = tasks.clone();
        no_head.remove(head.expect("a head tracker"));
        let mut without_head = posture.clone();
        prior.update(&s, &mut no_head, &mut without_head, &locked, 2.5 / 60.0, s.up, &request).expect("update");
        assert!((root_pose(&without_head).0 - second_m).length() < 1e-12, "a new reference is not carried");

        // A sensor on the root places it: no root goals, and no carry.
        let (hip_m, _) = root_pose(&posture);
        tasks.insert(Task::new(TaskKind::position(root, DVec3::ZERO, hip_m)).with_priority(1));
        prior.update(&s, &mut tasks, &mut posture, &locked, 3.0 / 60.0, s.up, &request).expect("update");
        shift_goals(&mut tasks, step_m);
        prior.update(&s, &mut tasks, &mut posture, &locked, 4.0 / 60.0, s.up, &request).expect("update");
        assert!((root_pose(&posture).0 - hip_m).length() < 1e-12, "the root sensor's body is not carried");
    }

    /// The body root's goal is placed from the reference sensor, its height included: trackers 0.3 m
    /// above every frame of the database (a jump higher than any it learned) raise the goal with
    /// them. With the root's height predicted on its own, the goal stayed where the database's roots
    /// were, 0.3 m lower, asking for a body longer than the skeleton.
    #[test]
    fn the_root_goal_rises_with_the_sensors() {
        let (s, clip, mut prior, locked) = humanoid_with_prior();
        let root = joint(&s, "humanoid_root");
        let up = s.up.vector();
        let mut fk = FkBuffer::new(&s);
        forward_kinematics(&s, &clip[100], &mut fk);
        let root_m = fk.joint_position(root);
        let mut tasks = trackers(&s, &clip[100]);
        shift_goals(&mut tasks, up * 0.3);
        let mut posture = clip[100].clone();
        prior.update(&s, &mut tasks, &mut posture, &locked, 0.0, s.up, &PriorRequest::default()).expect("update");
        let goal_m = match tasks.find("prior:root_position").and_then(|h| tasks.get(h)).map(|t| &t.kind) {
            Some(TaskKind::Position { goal_m, .. }) => *goal_m,
            _ => panic!("no root position goal"),
        };
        // The clip moves the legs and arms only, so every frame has the same root below the head.
        let expected_m = root_m + up * 0.3;
        assert!((goal_m - expected_m).length() < 1e-5, "root goal {goal_m}, expected {expected_m}");
    }

    /// With `free_spread`, a free joint takes all of a prediction its neighbours agree on, and only a
    /// share of one they disagree on: here half the database bends the knee 0.8 rad more than the
    /// other half, under the same trackers.
    #[test]
    fn a_free_joint_takes_less_of_a_prediction_its_neighbours_disagree_on() {
        let s = default_humanoid().expect("humanoid");
        let knee = dof(&s, "l_knee", 0);
        let hip = dof(&s, "l_hip", 0);
        let neutral = Posture::neutral(&s);
        let (lo, hi) = s.dof(knee).limits.unwrap_or((-1.5, 1.5));
        let bent = |x: f64| {
            let mut p = neutral.clone();
            p.q[knee] = lo + x * (hi - lo);
            p
        };
        let (a, b) = (bent(0.3), bent(0.3 + 0.8 / (hi - lo)));
        let clip: Vec<Posture> = (0..40).map(|f| if f % 2 == 0 { a.clone() } else { b.clone() }).collect();
        let locked: Vec<bool> = (0..s.joint_count()).map(|j| s.is_locked(j)).collect();
        let all = PriorRequest { model: ModelKind::Knn { k: 40 }, ..PriorRequest::default() };
        // The solve starts with the hip bent away from the database's (where every frame agrees).
        let mut start = neutral.clone();
        start.q[hip] += 0.3;
        start.clamp_to_limits(&s);
        assert!((start.q[hip] - neutral.q[hip]).abs() > 0.1, "the start's hip differs");
        let solve_start = |request: &PriorRequest| {
            let mut prior = PriorRuntime::new(prior_of(&s, &clip), &s).expect("runtime");
            let mut tasks = trackers(&s, &a);
            let mut posture = start.clone();
            prior.update(&s, &mut tasks, &mut posture, &locked, 0.0, s.up, request).expect("update");
            posture
        };
        let mean = 0.5 * (a.q[knee] + b.q[knee]);
        let whole = solve_start(&all);
        assert!((whole.q[knee] - mean).abs() < 1e-4, "the blend: {} against {mean}", whole.q[knee]);
        let spread = 15f64.to_radians();
        let partial = solve_start(&PriorRequest { free_spread_rad: spread, ..all });
        let share = agreed_share((0.4f64).cos(), 0.0, spread);
        let expected = neutral.q[knee] + share * (mean - neutral.q[knee]);
        assert!(share < 0.2, "0.4 rad each way is well past 15 degrees: {share}");
        assert!((partial.q[knee] - expected).abs() < 1e-4, "knee {} against {expected}", partial.q[knee]);
        // The hip, on which every database frame agrees, takes the whole prediction either way.
        for posture in [&whole, &partial] {
            assert!(
                (posture.q[hip] - neutral.q[hip]).abs() < 1e-4,
                "hip {} against {}",
                posture.q[hip],
                neutral.q[hip]
            );
        }
    }

    #[test]
    fn a_mirror_the_skeleton_cannot_have_is_a_note_said_once() {
        use crate::skeleton::{Dof, JointSpec};
        let s = Skeleton::new(vec![
            JointSpec::root("Hips").with_dofs(Dof::free_root()),
            JointSpec::child("Neck", "Hips", DVec3::new(0.0, 0.0, 0.6)).with_dofs(vec![Dof::rot_x(None)]),
            JointSpec::child("Head", "Neck", DVec3::new(0.0, 0.0, 0.2)),
        ])
        .expect("skeleton");
        let clip: Vec<Posture> = (0..30)
            .map(|f| {
                let mut p = Posture::neutral(&s);
                p.q[6] = 0.01 * f as f64;
                p
            })
            .collect();
        let mut prior = PriorRuntime::new(prior_of(&s, &clip), &s).expect("runtime");
        let head: Sensed =
            (Effector { joint: joint(&s, "Head"), offset_m: DVec3::ZERO, orientation: true }, None, None);
        let mirror = PriorRequest { mirror: true, ..PriorRequest::default() };
        prior.fit_for(&[head], &s, UpAxis::Z, &mirror).expect("fit");
        let notes = prior.take_notes();
        assert!(
            notes.len() == 1
                && notes[0].contains("no mirror image")
                && notes[0].contains("no joint has a left or right twin"),
            "{notes:?}"
        );
        // A refit for another model keeps what was found of the mirror: no second note.
        let other = PriorRequest { model: ModelKind::Knn { k: 8 }, ..mirror.clone() };
        prior.fit_for(&[head], &s, UpAxis::Z, &other).expect("refit");
        assert!(prior.is_fitted() && prior.take_notes().is_empty());
        // The humanoid has a mirror: no note.
        let h = default_humanoid().expect("humanoid");
        let mut prior = PriorRuntime::new(prior_of(&h, &motion(&h, 60)), &h).expect("runtime");
        let head: Sensed =
            (Effector { joint: joint(&h, "skullbase"), offset_m: DVec3::ZERO, orientation: true }, None, None);
        prior.fit_for(&[head], &h, UpAxis::Z, &mirror).expect("fit");
        assert!(prior.take_notes().is_empty());
    }
}
