//! The iterative solve of one frame: linearise every task, take one prioritized step, repeat.
//!
//! [`Solver::solve`] warm-starts from the posture it is given (the previous frame's result), and
//! iterates until every active task is within its tolerance (**converged**), the total error stops
//! decreasing (**stable**), the iteration cap is reached (**capped**) or the time budget is spent
//! (**budget**). A step that produces a non-finite value is thrown away: the posture keeps its last
//! finite value and the status says so. The solver owns only scratch memory, sized on first use and
//! whenever the task set grows; the iteration loop itself does not allocate.

use super::priority::{Damping, PrioritySolver, StepParams};
use crate::kinematics::ball::{self, BallDofs};
use crate::kinematics::{forward_kinematics, FkBuffer};
use crate::posture::Posture;
use crate::skeleton::{Skeleton, UpAxis};
use crate::tasks::TaskStack;
use crate::tasks::{self, TaskHandle, TaskKind, TaskScratch, TaskSet};
use std::time::Instant;

/// Factor by which the (squared) error of a level just above its tolerance may grow in one accepted
/// step.
const UNMET_LEVEL_SLACK: f64 = 1.25;
/// The slack applies to the steps a frame takes before this many iterations (and before its cap);
/// after them a frame converges strictly, level by level (an unreachable lower goal must not keep a
/// higher level from settling). With the default cap of 20 that is every step of an offline frame:
/// both stricter windows tried, half the cap, and a strict final guard at the cap, left six_point's
/// feet 3 to 7 mm off their trackers on imported skeletons with mapped limits (cmu_01_01 at scale
/// 1.00, the walk at 0.95), where the slack lets the corrections through. The 1-iteration mode's
/// final guard is strict ([`final_guard_slack`]).
const SLACK_ITERATIONS: usize = 20;

/// Whether the step that made `iterations` steps so far may use the slack in the loop's checks.
fn slack_window(iterations: usize, max_iterations: usize) -> bool {
    iterations < SLACK_ITERATIONS.min(max_iterations)
}

/// The final guard's rule: the slack of the last step of a multi-iteration frame within the window,
/// strict in the 1-iteration real-time mode (where the loop never checked the step).
fn final_guard_slack(iterations: usize, max_iterations: usize) -> bool {
    max_iterations > 1 && iterations <= SLACK_ITERATIONS.min(max_iterations)
}

/// Which algorithm solves the stack.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum SolverMode {
    /// Strict priority levels (Baerlocher & Boulic 2004).
    #[default]
    Prioritized,
    /// Every task on one level, weighted, with constant damping: the "classical IK" baseline.
    Baseline,
}

/// Parameters of a solve. The defaults are the offline setting of Peinado et al.
///
/// ```
/// let p = primo::solver::SolverParams::default();
/// assert_eq!(p.max_iterations, 20);
/// assert!(p.budget_us.is_none());
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct SolverParams {
    pub mode: SolverMode,
    /// Iteration cap per frame (20 offline in the paper; 1 for its real-time mode).
    pub max_iterations: usize,
    /// Optional wall-clock budget per frame, microseconds (online sessions).
    pub budget_us: Option<u64>,
    /// The solve is stable when no priority level's error decreases by more than this fraction in one
    /// iteration (levels are compared one by one, so a higher level still improving keeps it going).
    pub stall_ratio: f64,
    /// Largest change of any degree of freedom in one iteration (radians or metres): a longer step is
    /// scaled down as a whole, which keeps the priorities (every level's motion scales alike) and the
    /// linearisation valid near singularities, where a damped level may still ask for a large motion.
    pub max_joint_step: f64,
    /// Damping and rank thresholds of each step.
    pub step: StepParams,
    /// Constant damping of the one-level baseline.
    pub baseline_damping: f64,
    /// World up axis (for the support polygon).
    pub up: UpAxis,
}

impl Default for SolverParams {
    fn default() -> Self {
        SolverParams {
            mode: SolverMode::Prioritized,
            max_iterations: 20,
            budget_us: None,
            stall_ratio: 1e-4,
            max_joint_step: 0.2,
            step: StepParams::default(),
            baseline_damping: 0.05,
            up: UpAxis::Z,
        }
    }
}

/// How a solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SolveStatus {
    /// Every active task is within its tolerance.
    Converged,
    /// The error stopped decreasing (an unreachable or conflicting goal has settled).
    Stable,
    /// The iteration cap was reached.
    Capped,
    /// The time budget was spent.
    Budget,
    /// A step was not finite; the last finite posture was kept.
    NonFinite,
    /// There was nothing to solve.
    NoTasks,
}

/// The outcome of one task in a solve.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskResidual {
    pub handle: TaskHandle,
    pub priority: u32,
    /// Error norm after the solve (metres or radians).
    pub residual: f64,
    pub active: bool,
    pub within_tolerance: bool,
}

/// The outcome of one priority level.
#[derive(Debug, Clone, PartialEq)]
pub struct LevelResidual {
    pub priority: u32,
    /// Root of the sum of squared residuals of the active tasks of the level.
    pub residual: f64,
    pub tasks: usize,
}

/// Everything a solve reports; reused between frames by [`Solver::solve_into`].
#[derive(Debug, Clone, PartialEq)]
pub struct SolveReport {
    pub status: SolveStatus,
    pub iterations: usize,
    pub tasks: Vec<TaskResidual>,
    pub levels: Vec<LevelResidual>,
    /// Degrees of freedom held at a limit by the clamping loop in the last step.
    pub clamped_dofs: Vec<usize>,
    /// Passes of the joint-limit clamping loop summed over the iterations (one per iteration when no
    /// limit binds).
    pub clamp_passes: usize,
    pub time_us: f64,
}

impl Default for SolveReport {
    fn default() -> Self {
        SolveReport {
            status: SolveStatus::NoTasks,
            iterations: 0,
            tasks: Vec::new(),
            levels: Vec::new(),
            clamped_dofs: Vec::new(),
            clamp_passes: 0,
            time_us: 0.0,
        }
    }
}

impl SolveReport {
    pub fn task(&self, handle: TaskHandle) -> Option<&TaskResidual> {
        self.tasks.iter().find(|t| t.handle == handle)
    }
    pub fn level(&self, priority: u32) -> Option<&LevelResidual> {
        self.levels.iter().find(|l| l.priority == priority)
    }
}

/// One task in solve order, with its dof mask.
#[derive(Debug, Clone)]
struct Entry {
    handle: TaskHandle,
    priority: u32,
    mask: Vec<bool>,
}

/// The frame solver. Holds only scratch memory: drop and rebuild it at any time.
#[derive(Debug, Default)]
pub struct Solver {
    fk: FkBuffer0,
    stack: TaskStack,
    step: PrioritySolver,
    order: Vec<Entry>,
    /// The task set's revision, the dof count and the skeleton's id the order, masks, limits and
    /// ball joints were prepared for.
    order_revision: Option<(u64, usize, u64)>,
    /// The skeleton's ball joints: their steps are local rotation increments (see
    /// [`crate::kinematics::ball`]), integrated after each step.
    balls: Vec<BallDofs>,
    /// `in_ball[i]`: dof `i` is a rotation of a ball joint.
    in_ball: Vec<bool>,
    scope: Vec<bool>,
    /// The dofs (posture indices) [`Solver::set_scope`] asked for; `None`: all.
    scope_request: Option<Vec<usize>>,
    lo: Vec<f64>,
    hi: Vec<f64>,
    dq: Vec<f64>,
    q_next: Vec<f64>,
    posture_dq: Vec<f64>,
    level_error: Vec<f64>,
    level_tolerance: Vec<f64>,
    /// Whether every active task of each level is within its own tolerance.
    level_met: Vec<bool>,
    previous_level_error: Vec<f64>,
    previous_level_met: Vec<bool>,
    q_previous: Vec<f64>,
    scratch: TaskScratch,
    /// True while `fk` holds the forward kinematics of the posture being solved (set by
    /// `linearize_all`, cleared whenever the posture changes), so the final residuals can reuse it.
    fk_current: bool,
    /// What `fk` was last computed for. A frame that starts where the last one ended (the warm start)
    /// reuses it instead of recomputing.
    fk_key: FkKey,
    /// Whether the last frame was already met at its warm start (no step), which predicts the next
    /// one: see the first linearisation in [`Solver::solve_into`]. It changes what is computed
    /// first, never the result.
    last_frame_met_at_start: bool,
}

/// `FkBuffer` with a `Default` for the solver's derive.
#[derive(Debug, Clone, Default)]
struct FkBuffer0(Option<FkBuffer>);

/// The inputs a forward kinematics was computed from: the skeleton's [`Skeleton::id`] and the bits of
/// the joint values.
#[derive(Debug, Clone, Default)]
struct FkKey {
    skeleton: Option<u64>,
    q: Vec<f64>,
}

impl FkKey {
    fn record(&mut self, skeleton: &Skeleton, q: &[f64]) {
        self.skeleton = Some(skeleton.id());
        self.q.clear();
        self.q.extend_from_slice(q);
    }

    fn holds(&self, skeleton: &Skeleton, q: &[f64]) -> bool {
        self.skeleton == Some(skeleton.id())
            && self.q.len() == q.len()
            && self.q.iter().zip(q).all(|(a, b)| a.to_bits() == b.to_bits())
    }
}

impl Solver {
    pub fn new() -> Self {
        Self::default()
    }

    /// Limits the degrees of freedom (posture indices) the whole solver may move: the paper's IK
    /// action on a reduced scope (an arm, a leg, the back), the session's locked joints left out,
    /// and single dofs held while their joint moves (a floor-level reference root keeps its heading
    /// and translation but not its tilt, see [`crate::rig::floor_root`]). On a ball joint a dof
    /// out of scope is an increment about that dof's axis (in the joint's frame) that the solver
    /// never makes, not an Euler channel kept constant. `None` moves every dof.
    pub fn set_scope(&mut self, dofs: Option<Vec<usize>>) {
        if dofs != self.scope_request {
            self.scope_request = dofs;
            self.order_revision = None;
        }
    }

    /// The forward kinematics of the last evaluated posture.
    pub fn fk(&self) -> Option<&FkBuffer> {
        self.fk.0.as_ref()
    }

    fn prepare(&mut self, skeleton: &Skeleton, tasks: &TaskSet) {
        let n = skeleton.dof_count();
        if self
            .fk
            .0
            .as_ref()
            .is_none_or(|fk| fk.dof_axis_world.len() != n || fk.world_from_joint.len() != skeleton.joint_count())
        {
            self.fk.0 = Some(FkBuffer::new(skeleton));
            self.fk_key.skeleton = None;
            self.order_revision = None;
        }
        if self.order_revision == Some((tasks.revision(), n, skeleton.id())) {
            return;
        }
        self.balls = ball::ball_joints(skeleton);
        self.in_ball.clear();
        self.in_ball.resize(n, false);
        for b in &self.balls {
            self.in_ball[b.start..b.start + 3].fill(true);
        }
        self.scope.clear();
        match &self.scope_request {
            None => self.scope.resize(n, true),
            Some(dofs) => {
                self.scope.resize(n, false);
                for &i in dofs.iter().filter(|&&i| i < n) {
                    self.scope[i] = true;
                }
            }
        }
        let (lo, hi) = skeleton.limits();
        self.lo = lo;
        self.hi = hi;
        self.dq.resize(n, 0.0);
        self.q_next.resize(n, 0.0);
        self.posture_dq.resize(n, 0.0);
        self.q_previous.resize(n, 0.0);
        self.order.clear();
        for (handle, task) in tasks.iter() {
            let mut mask = Vec::new();
            tasks::recruit_mask(skeleton, task, &self.scope, &mut mask);
            self.order.push(Entry { handle, priority: task.priority, mask });
        }
        // Stable order: by priority, then by insertion (slot) order, so identical inputs give identical results.
        self.order.sort_by_key(|e| (e.priority, e.handle.to_bits() & 0xffff_ffff));
        self.order_revision = Some((tasks.revision(), n, skeleton.id()));
    }

    /// Solves one frame in place and returns the report.
    pub fn solve(
        &mut self,
        skeleton: &Skeleton,
        tasks: &mut TaskSet,
        posture: &mut Posture,
        params: &SolverParams,
    ) -> SolveReport {
        let mut report = SolveReport::default();
        self.solve_into(skeleton, tasks, posture, params, &mut report);
        report
    }

    /// Solves one frame in place, writing into a reused report.
    pub fn solve_into(
        &mut self,
        skeleton: &Skeleton,
        tasks: &mut TaskSet,
        posture: &mut Posture,
        params: &SolverParams,
        report: &mut SolveReport,
    ) {
        let start = Instant::now();
        let n = skeleton.dof_count();
        if posture.q.len() != n {
            posture.q.resize(n, 0.0);
        }
        self.prepare(skeleton, tasks);
        // The forward kinematics the last frame ended with hold while the posture is unchanged.
        self.fk_current = self.fk_key.holds(skeleton, &posture.q);
        let step_params = match params.mode {
            SolverMode::Prioritized => params.step,
            SolverMode::Baseline => StepParams { damping: Damping::Constant(params.baseline_damping), ..params.step },
        };
        let mut status = SolveStatus::Capped;
        let mut iterations = 0;
        self.previous_level_error.clear();
        self.previous_level_met.clear();
        report.clamped_dofs.clear();
        report.clamp_passes = 0;
        let has_work = tasks.iter().any(|(_, t)| t.is_active());
        if !has_work {
            status = SolveStatus::NoTasks;
        }
        // Step acceptance. The projections keep the priorities to first order only: a lower level that
        // keeps pushing (an unreachable or conflicting goal) makes steps whose second-order effects
        // leak into the higher levels. So each step is checked against the last accepted posture in
        // the lexicographic order of the level errors (highest level first). A step that made a level
        // worse (beyond its tolerance) before any higher level improved is followed by up to four
        // correction steps that solve only the levels down to the one that got worse (a Newton
        // projection back onto what the higher levels require); if that does not restore the order,
        // the step is undone and retried at half the length.
        let mut scale = 1.0f64;
        let mut have_previous = false;
        let mut corrections = 0;
        let mut verified = true;
        // After a stall that left a level outside its tolerance, one step solves the levels down to
        // it alone (see below); once per level and frame, and only for levels above the last one.
        let mut rescue_above = usize::MAX;
        let mut rescued_level = None;
        while has_work && status != SolveStatus::NoTasks {
            // The first linearisation of a frame is followed by a step unless the warm start already
            // meets every task, so it builds the Jacobians at once (the errors come with them),
            // unless the last frame was met at its start, as in a slow or still stretch of a
            // recording, where they would be thrown away. Later ones check the step first and build
            // them only once it is accepted. Either way the errors, and so the result, are the same.
            let first = !have_previous && !self.last_frame_met_at_start;
            let mut all_met = self.linearize_all(skeleton, tasks, posture, params, first);
            let mut jacobians_current = first;
            verified = true;
            let mut correct_levels = None;
            let mut rescue = None;
            // A rescue step that did not move its level on is undone, and the frame ends where it
            // stalled (a goal out of reach, say, whose level no step can improve).
            if let Some(i) = rescued_level.take() {
                let improved = matches!((self.level_error.get(i), self.previous_level_error.get(i)),
                    (Some(now), Some(before)) if *now < before * (1.0 - params.stall_ratio));
                if !improved {
                    posture.q.copy_from_slice(&self.q_previous);
                    self.fk_current = false;
                    status = SolveStatus::Stable;
                    break;
                }
            }
            if have_previous {
                match self.first_worse_level(slack_window(iterations, params.max_iterations)) {
                    Some(level) if corrections < 4 => {
                        correct_levels = Some(level + 1);
                        corrections += 1;
                        verified = false;
                    }
                    Some(_) => {
                        posture.q.copy_from_slice(&self.q_previous);
                        self.fk_current = false;
                        corrections = 0;
                        scale *= 0.5;
                        if scale < 1.0 / 64.0 {
                            status = SolveStatus::Stable;
                            break;
                        }
                        all_met = self.linearize_all(skeleton, tasks, posture, params, false);
                        jacobians_current = false;
                    }
                    None => {
                        let plain = corrections == 0;
                        corrections = 0;
                        if plain && !self.progress(params.stall_ratio) {
                            // A stall with a level still outside its tolerance. Its own dofs may
                            // meet it, but a lower level's share of each step can drive joints into
                            // their limits, the clamping loop then takes those joints from every
                            // level, and the next step frees them again: the active set cycles and
                            // the level stands still. One step of the levels down to the unmet one
                            // alone breaks the cycle. It is judged like any step against the stalled
                            // posture, so a level that cannot be met (a goal out of reach) loses
                            // nothing: the lower levels it disturbed are corrected or it is undone.
                            match self.first_unmet_level() {
                                Some(i) if i + 1 < self.level_error.len() && i < rescue_above => {
                                    rescue = Some(i + 1);
                                    rescue_above = i;
                                    rescued_level = Some(i);
                                }
                                _ => {
                                    status = SolveStatus::Stable;
                                    break;
                                }
                            }
                        }
                        scale = (scale * 2.0).min(1.0);
                    }
                }
            }
            if correct_levels.is_none() {
                if all_met {
                    status = SolveStatus::Converged;
                    break;
                }
                self.previous_level_error.clear();
                self.previous_level_error.extend_from_slice(&self.level_error);
                self.previous_level_met.clear();
                self.previous_level_met.extend_from_slice(&self.level_met);
                self.q_previous.copy_from_slice(&posture.q);
                have_previous = true;
            }
            if iterations >= params.max_iterations {
                break;
            }
            if !jacobians_current {
                self.linearize_all(skeleton, tasks, posture, params, true);
            }
            let posture_dq = match correct_levels.or(rescue) {
                Some(levels) => {
                    self.stack.truncate_levels(levels);
                    None
                }
                None => {
                    if params.mode == SolverMode::Baseline {
                        self.stack.flatten();
                    }
                    if self.has_posture_term(tasks) {
                        Some(&self.posture_dq[..])
                    } else {
                        None
                    }
                }
            };
            let info = self.step.step(
                &self.stack,
                &posture.q,
                &self.lo,
                &self.hi,
                &self.scope,
                posture_dq,
                &step_params,
                &mut self.dq,
                &mut self.q_next,
            );
            iterations += 1;
            report.clamp_passes += info.passes;
            if !info.finite || self.q_next.iter().any(|v| !v.is_finite()) {
                status = SolveStatus::NonFinite;
                break;
            }
            let step_scale = if correct_levels.is_some() { 1.0 } else { scale };
            let longest = self.dq.iter().fold(0.0f64, |m, d| m.max(d.abs()));
            let s =
                if longest * step_scale > params.max_joint_step { params.max_joint_step / longest } else { step_scale };
            if s < 1.0 {
                // Scale the whole step; q + s dq stays inside [lo, hi] because q and q + dq are.
                for i in 0..n {
                    self.dq[i] *= s;
                    self.q_next[i] = (posture.q[i] + self.dq[i]).clamp(self.lo[i], self.hi[i]);
                }
            }
            // The step of a ball joint is a rotation vector, not a change of its Euler angles (which
            // have no limits, so the step above left them at q + dq).
            ball::integrate_ball_dofs(&self.balls, &posture.q, &self.dq, &mut self.q_next);
            posture.q.copy_from_slice(&self.q_next);
            self.fk_current = false;
            verified = false;
            report.clamped_dofs.clear();
            for i in 0..n {
                if self.dq[i] != 0.0 && (self.q_next[i] == self.lo[i] || self.q_next[i] == self.hi[i]) {
                    report.clamped_dofs.push(i);
                }
            }
            if let Some(budget) = params.budget_us {
                if start.elapsed().as_secs_f64() * 1e6 >= budget as f64 {
                    status = SolveStatus::Budget;
                    break;
                }
            }
        }
        // Never return a posture worse (lexicographically) than the last accepted one, in the
        // 1-iteration real-time mode too: a level met at the start of a frame stays met.
        if !verified && have_previous {
            self.linearize_all(skeleton, tasks, posture, params, false);
            if self.first_worse_level(final_guard_slack(iterations, params.max_iterations)).is_some() {
                posture.q.copy_from_slice(&self.q_previous);
                self.fk_current = false;
            }
        }
        // Final residuals at the posture we return (reusing its forward kinematics when the last
        // linearisation was at this very posture).
        let fk_current = self.fk_current;
        self.evaluate_at(skeleton, tasks, posture, params.up, report, fk_current);
        if matches!(status, SolveStatus::Capped | SolveStatus::Budget | SolveStatus::Stable)
            && has_work
            && report.tasks.iter().all(|t| !t.active || t.within_tolerance)
        {
            status = SolveStatus::Converged;
        }
        self.last_frame_met_at_start = iterations == 0 && status == SolveStatus::Converged;
        report.status = status;
        report.iterations = iterations;
        report.time_us = start.elapsed().as_secs_f64() * 1e6;
    }

    fn has_posture_term(&self, tasks: &TaskSet) -> bool {
        self.order.iter().any(|e| matches!(tasks.get(e.handle).map(|t| &t.kind), Some(TaskKind::Posture { .. })))
    }

    /// The first level (index in solve order) at which the new level errors are worse than those of
    /// the last accepted posture in the lexicographic order: going from the highest level down, a
    /// level that grew beyond its tolerance before any level improved. `None` when not worse.
    fn first_worse_level(&self, slack: bool) -> Option<usize> {
        if self.previous_level_error.len() != self.level_error.len() {
            return None;
        }
        for (i, ((before, now), tol)) in
            self.previous_level_error.iter().zip(&self.level_error).zip(&self.level_tolerance).enumerate()
        {
            // A level within its tolerance must stay within it. During the first iterations of a frame
            // one that is not yet within it may get a little worse, so that the lower levels can make
            // progress while it converges (noisy goals rarely let a level meet its tolerance exactly).
            let allowed = if *before > *tol && slack {
                before * UNMET_LEVEL_SLACK
            } else {
                before.max(*tol) * (1.0 + 1e-9) + 1e-18
            };
            if *now > allowed {
                return Some(i);
            }
            // An improvement counts only for a level that was not already within its tolerance.
            if *before > *tol && *now < before * (1.0 - 1e-9) {
                return None;
            }
        }
        None
    }

    /// The first level (index in solve order) whose error is outside its tolerance.
    fn first_unmet_level(&self) -> Option<usize> {
        self.level_error.iter().zip(&self.level_tolerance).position(|(e, t)| e > t)
    }

    /// True when some level that was not met (a task outside its own tolerance) decreased its error
    /// by more than `ratio` since the previous iteration. A met level's error still shrinking is no
    /// reason to go on, and counting it kept frames whose only unmet level was out of reach (a pose
    /// prior's body root) iterating to the cap.
    fn progress(&self, ratio: f64) -> bool {
        if self.previous_level_error.len() != self.level_error.len() {
            return true;
        }
        self.previous_level_error
            .iter()
            .zip(&self.level_error)
            .zip(&self.previous_level_met)
            .any(|((before, now), met)| !met && before - now > ratio * before + 1e-15)
    }

    /// Runs FK (unless it is current) and fills the error of each level; with `jacobians`, also writes
    /// every active task onto the stack and fills the posture step. Returns whether every active task
    /// is within tolerance. The acceptance tests need only the errors, so a frame that converges or
    /// stops after a step never builds the Jacobians at its last posture.
    fn linearize_all(
        &mut self,
        skeleton: &Skeleton,
        tasks: &mut TaskSet,
        posture: &Posture,
        params: &SolverParams,
        jacobians: bool,
    ) -> bool {
        let n = skeleton.dof_count();
        let Some(fk) = self.fk.0.as_mut() else { return true };
        if !self.fk_current {
            forward_kinematics(skeleton, posture, fk);
            self.fk_current = true;
            self.fk_key.record(skeleton, &posture.q);
        }
        if jacobians {
            self.stack.reset(n);
            self.posture_dq.fill(0.0);
        }
        self.level_error.clear();
        self.level_tolerance.clear();
        self.level_met.clear();
        let mut all_met = true;
        let mut current_level = None;
        for entry in &self.order {
            let Some(task) = tasks.goal_mut(entry.handle) else { continue };
            if !task.is_active() {
                continue;
            }
            if let TaskKind::Posture { reference, gain } = &task.kind {
                if !jacobians {
                    continue;
                }
                let g = gain * task.activation;
                for i in 0..n {
                    if entry.mask[i] && !self.in_ball[i] {
                        let r = reference.get(i).copied().unwrap_or(posture.q[i]);
                        self.posture_dq[i] += g * (r - posture.q[i]);
                    }
                }
                // A ball joint moves by local increments, so it is attracted along the rotation
                // that takes it to the reference (a difference of Euler angles is no such step near
                // the singularity, nor across the +-pi seam).
                for b in &self.balls {
                    let i = b.start;
                    let q = [posture.q[i], posture.q[i + 1], posture.q[i + 2]];
                    let r = [0, 1, 2].map(|k| reference.get(i + k).copied().unwrap_or(q[k]));
                    let d = ball::ball_difference(&b.axes, q, r);
                    for (k, dk) in d.iter().enumerate() {
                        if entry.mask[i + k] {
                            self.posture_dq[i + k] += g * dk;
                        }
                    }
                }
                continue;
            }
            // The baseline has one level: its errors are summed as one, so step acceptance does not
            // bring the priorities back in through the back door.
            let level = if params.mode == SolverMode::Baseline { 1 } else { entry.priority };
            if current_level != Some(level) {
                if jacobians {
                    self.stack.begin_level(level);
                }
                self.level_error.push(0.0);
                self.level_tolerance.push(0.0);
                self.level_met.push(true);
                current_level = Some(level);
            }
            let residual = if jacobians {
                tasks::linearize(
                    skeleton,
                    fk,
                    &posture.q,
                    task,
                    &entry.mask,
                    params.up,
                    &mut self.scratch,
                    &mut self.stack,
                )
            } else {
                tasks::task_residual(skeleton, fk, &posture.q, task, params.up, &mut self.scratch)
            };
            if let (Some(e), Some(t)) = (self.level_error.last_mut(), self.level_tolerance.last_mut()) {
                *e += task.weight * residual * residual;
                *t += task.weight * task.tolerance * task.tolerance;
            }
            if residual > task.tolerance {
                all_met = false;
                if let Some(met) = self.level_met.last_mut() {
                    *met = false;
                }
            }
        }
        all_met
    }

    /// Residuals of every task at `posture`, into the report.
    pub fn evaluate(
        &mut self,
        skeleton: &Skeleton,
        tasks: &mut TaskSet,
        posture: &Posture,
        up: UpAxis,
        report: &mut SolveReport,
    ) {
        self.evaluate_at(skeleton, tasks, posture, up, report, false);
    }

    /// [`Solver::evaluate`], skipping the forward kinematics when `fk_current` says `self.fk`
    /// already holds those of `posture`.
    fn evaluate_at(
        &mut self,
        skeleton: &Skeleton,
        tasks: &mut TaskSet,
        posture: &Posture,
        up: UpAxis,
        report: &mut SolveReport,
        fk_current: bool,
    ) {
        self.prepare(skeleton, tasks);
        let Some(fk) = self.fk.0.as_mut() else { return };
        if !fk_current {
            forward_kinematics(skeleton, posture, fk);
            self.fk_key.record(skeleton, &posture.q);
        }
        self.fk_current = true;
        report.tasks.clear();
        report.levels.clear();
        for entry in &self.order {
            let Some(task) = tasks.goal_mut(entry.handle) else { continue };
            if matches!(task.kind, TaskKind::Posture { .. }) {
                continue;
            }
            let active = task.is_active();
            let residual = tasks::task_residual(skeleton, fk, &posture.q, task, up, &mut self.scratch);
            report.tasks.push(TaskResidual {
                handle: entry.handle,
                priority: entry.priority,
                residual,
                active,
                within_tolerance: residual <= task.tolerance,
            });
            match report.levels.last_mut() {
                Some(l) if l.priority == entry.priority => {
                    if active {
                        // (hypot only past overflow: the plain root keeps the reported bits)
                        let sq = l.residual * l.residual + residual * residual;
                        l.residual = if sq.is_finite() { sq.sqrt() } else { l.residual.hypot(residual) };
                        l.tasks += 1;
                    }
                }
                _ => report.levels.push(LevelResidual {
                    priority: entry.priority,
                    residual: if active { residual } else { 0.0 },
                    tasks: usize::from(active),
                }),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Solver;

    /// Progress is judged on the levels that were not met only (some task outside its own
    /// tolerance): a met level creeping closer does not keep a frame going whose unmet level stands
    /// still, and an unmet level that improves does.
    #[test]
    fn only_unmet_levels_make_progress() {
        let mut solver = Solver::new();
        solver.previous_level_met = vec![true, false];
        solver.previous_level_error = vec![0.0005, 0.5];
        solver.level_error = vec![0.0004, 0.5];
        assert!(!solver.progress(1e-4), "level 1 is met; level 2 stood still");
        solver.level_error = vec![0.0005, 0.49];
        assert!(solver.progress(1e-4), "level 2 improved by 2 %");
        solver.previous_level_met = vec![false, false];
        solver.previous_level_error = vec![0.003, 0.5];
        solver.level_error = vec![0.0009, 0.5];
        assert!(solver.progress(1e-4), "level 1 came closer to its tolerance");
    }
}
