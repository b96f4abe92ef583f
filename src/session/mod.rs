//! A session: one sensor frame in, one solved posture out to every sink. [`run_loop`] is the one
//! loop that feeds it frames from any device (a recording is a `replay:` device), for every command.
//!
//! One frame of a session (see `ARCHITECTURE.md`): reload the recipe if its files changed (at the
//! frame boundary, keeping the posture), filter the sensors (the One Euro rules of the recipe's
//! `filter(...)` calls or of `--filter`; see [`crate::filter`]), run the recipe's per-frame callback (which updates goals
//! bound to sensors and applies its queued commands), advance the activation ramps, solve (offline:
//! until converged, stable or the iteration cap; online: a fixed iteration or time budget), and hand
//! the posture and the solve report to every sink. A recipe error never stops the session: the error
//! is kept for display, the last good goals stay, and the frame is solved.

pub mod batch;
pub mod live;
pub mod run_loop;
pub mod trial;

use crate::filter::{FilterConfig, OneEuroBank};
use crate::frame::SensorFrame;
use crate::posture::Posture;
use crate::script::{LiveRecipe, Recipe, ReloadOutcome};
use crate::sinks::{FrameOut, RunSummary, Sink};
use crate::skeleton::{Skeleton, UpAxis};
use crate::solver::{SolveReport, Solver, SolverMode, SolverParams};
use crate::tasks::{TaskKind, TaskSet};
use std::time::Instant;

/// How hard each frame is solved.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Mode {
    /// Every frame warm-started and solved until converged, stable or `iterations` (the paper's
    /// offline setting is 20).
    Offline { iterations: usize },
    /// A fixed number of iterations per frame (the paper's real-time mode is 1), or a time budget.
    Online { iterations: usize, budget_us: Option<u64> },
}

/// Options of a session.
#[derive(Debug, Clone)]
pub struct SessionOptions {
    pub mode: Mode,
    /// Iteration cap of the very first frame, which converges from the skeleton's rest pose.
    pub first_frame_iterations: usize,
    /// The world up axis of the sensor data.
    pub up: UpAxis,
    /// Watch the recipe's files and hot-reload them.
    pub watch: bool,
    pub solver_mode: SolverMode,
    /// Sensor filters that replace the recipe's `filter(...)` rules (`--filter`); `None` keeps them.
    pub filter: Option<FilterConfig>,
}

impl Default for SessionOptions {
    fn default() -> Self {
        SessionOptions {
            mode: Mode::Offline { iterations: 20 },
            first_frame_iterations: 300,
            up: UpAxis::Z,
            watch: false,
            solver_mode: SolverMode::Prioritized,
            filter: None,
        }
    }
}

/// Time spent per stage, microseconds, summed over the session.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct StageCounters {
    /// From a sample's arrival to the start of its frame (decoding and queueing; filled by the
    /// online loop, which knows the arrival time).
    pub acquire_us: f64,
    pub reload_us: f64,
    pub recipe_us: f64,
    pub solve_us: f64,
    pub sinks_us: f64,
}

/// A running session.
pub struct Session {
    pub skeleton: Skeleton,
    pub tasks: TaskSet,
    pub posture: Posture,
    pub recipe: LiveRecipe,
    pub options: SessionOptions,
    solver: Solver,
    params: SolverParams,
    report: SolveReport,
    sinks: Vec<Box<dyn Sink>>,
    pub summary: RunSummary,
    pub stages: StageCounters,
    /// Recipe errors seen (file:line:col: message), newest last; at most 100 kept.
    pub errors: Vec<String>,
    /// Errors dropped from the front of `errors` to keep it bounded.
    errors_dropped: u64,
    /// Messages from successful reloads ("reloaded, generation 3").
    pub messages: Vec<String>,
    frames: u64,
    last_time_s: Option<f64>,
    /// Calibrated marker offsets, put back on the constraints after every hot reload.
    calibrated_markers: Option<Vec<crate::calibrate::Marker>>,
    /// Where `osc_send` messages go (`--osc-out`); without one they are counted in `osc_unsent`.
    osc: Option<crate::sinks::osc::RecipeOscSender>,
    /// `osc_send` messages that had no target.
    pub osc_unsent: u64,
    /// The One Euro filters of the sensors, and the filtered copy of the frame they write.
    one_euro: OneEuroBank,
    filtered: Option<SensorFrame>,
    /// The filter rules in force, with the recipe's sensor aliases resolved.
    filters: FilterConfig,
    /// The pose prior (`--prior`), used while the recipe calls `prior(...)`.
    prior: Option<crate::prior::PriorRuntime>,
    prior_warned: bool,
    /// Joints out of the solver's scope (helper bones, `lock`).
    locked: Vec<bool>,
    /// The point goals of the last frame and of this one, by constraint: a frame whose goals jumped
    /// from the last frame's is a cut ([`goals_jumped`]).
    goals: [Vec<(crate::tasks::TaskHandle, glam::DVec3)>; 2],
    /// Whether the last frame ended with its highest level within tolerance (see
    /// [`Session::restart_from_neutral`]).
    highest_met_last: bool,
}

impl Session {
    /// Starts a session: installs the recipe's constraints and aligns the skeleton's up axis with the
    /// world's.
    pub fn new(skeleton: Skeleton, recipe: Recipe, options: SessionOptions) -> anyhow::Result<Self> {
        let mut tasks = TaskSet::new();
        let mut recipe = LiveRecipe::new(recipe, options.watch)?;
        recipe.current_mut().install(&mut tasks, &skeleton);
        // The first frame converges from the neutral standing pose (the zero pose of the default
        // humanoid; on imported rigs the zero pose may have the limbs pointing anywhere).
        let locked: Vec<bool> = (0..skeleton.joint_count()).map(|j| skeleton.is_locked(j)).collect();
        let posture = start_posture(&skeleton, &tasks, &locked, options.up);
        let params = SolverParams::default();
        let mut s = Session {
            skeleton,
            tasks,
            posture,
            recipe,
            options,
            solver: Solver::new(),
            params,
            report: SolveReport::default(),
            sinks: Vec::new(),
            summary: RunSummary::default(),
            stages: StageCounters::default(),
            errors: Vec::new(),
            errors_dropped: 0,
            messages: Vec::new(),
            frames: 0,
            highest_met_last: true,
            last_time_s: None,
            calibrated_markers: None,
            osc: None,
            osc_unsent: 0,
            one_euro: OneEuroBank::default(),
            filtered: None,
            filters: FilterConfig::default(),
            prior: None,
            prior_warned: false,
            locked: Vec::new(),
            goals: [Vec::new(), Vec::new()],
        };
        s.refresh_params();
        s.refresh_filters();
        Ok(s)
    }

    /// Sends the recipe's `osc_send` messages to `target` (`ADDR:PORT`).
    pub fn set_osc_target(&mut self, target: &str) -> anyhow::Result<()> {
        self.osc = Some(crate::sinks::osc::RecipeOscSender::new(target)?);
        Ok(())
    }

    /// Messages sent by `osc_send` so far.
    pub fn osc_sent(&self) -> u64 {
        self.osc.as_ref().map_or(0, |o| o.sent)
    }

    /// Makes a pose prior available to the recipe's `prior(...)` call; refused when the prior was
    /// built for another skeleton.
    pub fn set_prior(&mut self, data: std::sync::Arc<crate::prior::PriorData>) -> anyhow::Result<()> {
        let mut runtime =
            crate::prior::PriorRuntime::new(data, &self.skeleton).map_err(|e| anyhow::anyhow!("--prior: {e}"))?;
        // Fitted now rather than on the first frame, whose latency it would otherwise be. A fit that
        // fails here is tried again, and reported, by each frame's update, as after a reload.
        if let Some(request) = self.recipe.current().solver_options().prior.as_ref() {
            let _ = runtime.prepare(&self.skeleton, &self.tasks, self.options.up, request);
        }
        self.prior = Some(runtime);
        Ok(())
    }

    /// The prior in use, with its query counters.
    pub fn prior(&self) -> Option<&crate::prior::PriorRuntime> {
        self.prior.as_ref()
    }

    pub fn add_sink(&mut self, sink: Box<dyn Sink>) {
        self.sinks.push(sink);
    }

    pub fn sinks(&self) -> impl Iterator<Item = &dyn Sink> {
        self.sinks.iter().map(|s| s.as_ref())
    }

    /// The sensor filters in force: `--filter` when given, else the recipe's `filter(...)` rules.
    /// Offline callers apply its `lowpass` rules to the recording before the first frame
    /// ([`FilterConfig::apply_offline`]); the session applies its `one_euro` rules to every frame.
    pub fn filter_config(&self) -> &FilterConfig {
        &self.filters
    }

    /// Rebuilds the One Euro bank when the rules changed (start, hot reload).
    fn refresh_filters(&mut self) {
        let recipe = self.recipe.current();
        self.filters = match &self.options.filter {
            Some(f) => f.clone(),
            None => recipe.filters().through_aliases(recipe.sensor_aliases()),
        };
        let config = self.filters.clone();
        if *self.one_euro.config() == config && self.frames > 0 {
            return;
        }
        if matches!(self.options.mode, Mode::Online { .. }) && config.has_lowpass() {
            self.messages.push(
                "filter: a lowpass rule needs the whole recording; this online session leaves those sensors \
                 unfiltered (use kind one_euro online)"
                    .into(),
            );
        }
        self.one_euro = OneEuroBank::new(config);
    }

    /// The solver parameters for this frame: the session's mode, then the recipe's `solver(...)`.
    fn refresh_params(&mut self) {
        let mut p = SolverParams { up: self.options.up, mode: self.options.solver_mode, ..SolverParams::default() };
        let o = self.recipe.current().solver_options().clone();
        match self.options.mode {
            Mode::Offline { iterations } => p.max_iterations = o.iterations.unwrap_or(iterations),
            Mode::Online { iterations, budget_us } => {
                p.max_iterations = iterations;
                p.budget_us = budget_us.or(o.budget_us);
                if p.budget_us.is_some() {
                    p.max_iterations = iterations.max(1000);
                }
            }
        }
        if let Some(m) = o.mode {
            p.mode = m;
        }
        if let Some(d) = o.damping {
            if let crate::solver::Damping::Continuous { max, .. } = &mut p.step.damping {
                *max = d;
            }
            p.baseline_damping = d;
        }
        if let Some(tol) = o.tolerance {
            for (_, t) in self.tasks.iter_mut() {
                t.tolerance = tol;
            }
        }
        self.params = p;
        self.apply_locks(&o.locks);
    }

    /// Locked joints (the skeleton's defaults, then the recipe's `lock`/`unlock`) leave the solver's
    /// scope and are set to their neutral values; a floor-level reference root keeps its tilt (see
    /// [`crate::rig::floor_root`]) unless the recipe calls `unlock` on it.
    /// Fingers and toes are locked by default because nothing senses them; a constraint whose
    /// effector is one, or lies below one, senses it, so the digits of its chain are freed (before
    /// the recipe's own `lock`, which wins).
    fn apply_locks(&mut self, overrides: &[(usize, bool)]) {
        let mut locked: Vec<bool> = (0..self.skeleton.joint_count()).map(|j| self.skeleton.is_locked(j)).collect();
        for (_, task) in self.tasks.iter() {
            let mut joint = task.kind.effector();
            while let Some(j) = joint {
                if locked[j] && crate::rig::helpers::digit_of(&self.skeleton, j).is_some() {
                    locked[j] = false;
                }
                joint = self.skeleton.joint(j).parent;
            }
        }
        for &(j, l) in overrides {
            if let Some(slot) = locked.get_mut(j) {
                *slot = l;
            }
        }
        self.locked.clone_from(&locked);
        // A floor-level reference root keeps upright unless the recipe unlocks it (or locks it whole).
        let root = self.skeleton.root();
        let root_unlocked = overrides.iter().any(|&(j, l)| j == root && !l);
        let held = match crate::rig::floor_root::floor_root(&self.skeleton) {
            Some(f) if !root_unlocked && !locked[root] => f.tilt_dofs.to_vec(),
            _ => Vec::new(),
        };
        if held.is_empty() && !locked.iter().any(|&l| l) {
            self.solver.set_scope(None);
            return;
        }
        let mut free = Vec::new();
        for (j, &l) in locked.iter().enumerate() {
            let dofs = self.skeleton.dof_range(j);
            if !l {
                free.extend(dofs.filter(|i| !held.contains(i)));
            } else if j != root {
                // (a locked root keeps where the session put it: its neutral is not aligned with the
                // world's up axis)
                for i in dofs {
                    self.posture.q[i] = self.skeleton.dof(i).neutral;
                }
            }
        }
        self.solver.set_scope(Some(free));
    }

    /// Processes one frame; returns the solve report.
    pub fn process(&mut self, frame: &SensorFrame) -> anyhow::Result<&SolveReport> {
        let t0 = Instant::now();
        match self.recipe.maybe_reload(&mut self.tasks, &self.skeleton) {
            ReloadOutcome::None => {}
            ReloadOutcome::Reloaded(generation) => {
                self.messages.push(format!("recipe reloaded (generation {generation})"));
                self.refresh_params();
                self.refresh_filters();
                if let Some(markers) = &self.calibrated_markers {
                    crate::calibrate::apply_offsets(self.recipe.current(), &mut self.tasks, markers);
                }
            }
            ReloadOutcome::Failed(e) => self.push_error(format!("{e} (keeping the last good recipe)")),
        }
        let t1 = Instant::now();
        let frame: &SensorFrame = if self.one_euro.is_empty() {
            frame
        } else {
            // Filtered into a reused copy: the caller's frame stays the raw data.
            let copy = match &mut self.filtered {
                Some(copy) => {
                    copy.clone_from(frame);
                    copy
                }
                None => self.filtered.insert(frame.clone()),
            };
            self.one_euro.apply(copy);
            copy
        };
        if let Err(e) = self.recipe.current_mut().on_frame(frame, &mut self.tasks, &self.skeleton) {
            push_bounded((&mut self.errors, &mut self.errors_dropped), e.to_string());
        }
        let time_s = frame.time_s;
        let dt = match self.last_time_s {
            Some(t) if frame.time_s > t => frame.time_s - t,
            _ => 0.0,
        };
        self.last_time_s = Some(frame.time_s);
        update_prior(
            &mut self.prior,
            &mut self.prior_warned,
            self.recipe.current().solver_options().prior.as_ref(),
            (&self.skeleton, &mut self.posture, &self.locked),
            &mut self.tasks,
            (time_s, self.options.up),
            (&mut self.errors, &mut self.errors_dropped, &mut self.messages),
        );
        self.tasks.advance_ramps(dt);
        let t2 = Instant::now();
        let mut params = self.params.clone();
        // Cuts matter offline only: online the iteration cap (or budget) always holds.
        let offline = matches!(self.options.mode, Mode::Offline { .. });
        let cut = offline && goals_jumped(&self.tasks, &mut self.goals, dt) && self.frames > 0;
        if cut {
            self.messages.push(format!(
                "frame {}: the sensors jumped (a cut or a new take): solved as a first frame",
                frame.index
            ));
        }
        if self.frames == 0 || cut {
            params.max_iterations = params.max_iterations.max(self.options.first_frame_iterations);
            params.budget_us = None;
            // A performer facing away from the skeleton's front: the body is turned to the sensors
            // first (see `face_goals`), so the first solve does not settle in a twisted body.
            if let Some(p) =
                crate::solver::align::face_goals(&self.skeleton, &self.tasks, &mut self.posture, self.options.up)
            {
                self.messages.push(format!(
                    "first frame: the body turned {:.0} deg and moved {:.2} m to face the sensors",
                    p.yaw_rad.to_degrees(),
                    p.moved_m
                ));
                positions_first(
                    &mut self.solver,
                    (&self.skeleton, &mut self.tasks, &mut self.posture),
                    &params,
                    &mut self.report,
                );
            }
        }
        self.solver.solve_into(&self.skeleton, &mut self.tasks, &mut self.posture, &params, &mut self.report);
        converge_highest_level(
            &mut self.solver,
            (&self.skeleton, &mut self.tasks, &mut self.posture),
            &self.options,
            &params,
            &mut self.report,
        );
        let mut highest_met = highest_level(&self.report).is_none_or(|(met, _)| met);
        if offline && !highest_met && self.highest_met_last && self.frames > 0 && !cut {
            restart_from_neutral(
                &mut self.solver,
                (&self.skeleton, &mut self.tasks, &mut self.posture, &self.locked),
                &self.options,
                &params,
                (&mut self.report, &mut self.messages),
                frame.index,
            );
            highest_met = highest_level(&self.report).is_none_or(|(met, _)| met);
        }
        self.highest_met_last = highest_met;
        let t3 = Instant::now();
        self.summary.add(&self.report);
        let generation = self.recipe.generation();
        let fk = match self.solver.fk() {
            Some(fk) => fk,
            None => return Ok(&self.report),
        };
        // The solver's FK buffer holds the posture it returned (final evaluation).
        let out = FrameOut {
            index: frame.index,
            time_s: frame.time_s,
            skeleton: &self.skeleton,
            posture: &self.posture,
            fk,
            report: &self.report,
            tasks: &self.tasks,
            generation,
            sensors: frame,
            recipe_errors: &self.errors,
        };
        for sink in &mut self.sinks {
            sink.frame(&out)?;
        }
        let outgoing = self.recipe.current_mut().take_osc();
        if !outgoing.is_empty() {
            match &mut self.osc {
                Some(osc) => osc.send(&outgoing),
                None => {
                    if self.osc_unsent == 0 {
                        self.messages
                            .push("osc_send: no OSC target (give --osc-out ADDR:PORT); messages are dropped".into());
                    }
                    self.osc_unsent += outgoing.len() as u64;
                }
            }
        }
        let t4 = Instant::now();
        self.stages.reload_us += (t1 - t0).as_secs_f64() * 1e6;
        self.stages.recipe_us += (t2 - t1).as_secs_f64() * 1e6;
        self.stages.solve_us += (t3 - t2).as_secs_f64() * 1e6;
        self.stages.sinks_us += (t4 - t3).as_secs_f64() * 1e6;
        self.frames += 1;
        Ok(&self.report)
    }

    fn push_error(&mut self, e: String) {
        push_bounded((&mut self.errors, &mut self.errors_dropped), e);
    }

    /// Recipe errors since the start, including those no longer kept in `errors`.
    pub fn errors_total(&self) -> u64 {
        self.errors_dropped + self.errors.len() as u64
    }

    /// Applies a calibration before the first solved frame: the subject skeleton replaces the
    /// session's (same joints, so every handle and index stays valid) and the calibrated offsets go on
    /// the sensor-bound position constraints, now and after every hot reload. Returns how many
    /// constraints got an offset.
    pub fn apply_calibration(&mut self, result: &crate::calibrate::CalibrationResult) -> anyhow::Result<usize> {
        if result.skeleton.joint_count() != self.skeleton.joint_count()
            || result.skeleton.dof_count() != self.skeleton.dof_count()
        {
            anyhow::bail!("the calibrated skeleton does not have the session skeleton's joints and degrees of freedom");
        }
        self.skeleton = result.skeleton.clone();
        let changed = crate::calibrate::apply_offsets(self.recipe.current(), &mut self.tasks, &result.markers);
        self.calibrated_markers = Some(result.markers.clone());
        Ok(changed)
    }

    /// The last solve report.
    pub fn report(&self) -> &SolveReport {
        &self.report
    }

    /// Frames processed so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Completes every sink.
    pub fn finish(&mut self) -> anyhow::Result<()> {
        for sink in &mut self.sinks {
            sink.finish()?;
        }
        Ok(())
    }
}

/// After the first frame's body was turned to the sensors, the pose goals are solved as position
/// goals first, then whole. A limb the turn leaves with its goal orientation about half a turn from
/// the neutral pose's (a hand raised overhead is turned over) has no useful orientation gradient
/// there, and the full solve from that start kept the hand in a wrong branch (`vr_three_point` on a
/// climbing clip turned half round met its hands on no frame); reaching the positions first turns
/// the limb most of the way.
fn positions_first(
    solver: &mut Solver,
    (skeleton, tasks, posture): (&Skeleton, &mut TaskSet, &mut Posture),
    params: &SolverParams,
    report: &mut SolveReport,
) {
    let mut kept = Vec::new();
    for (handle, task) in tasks.iter_mut() {
        if let TaskKind::Pose { effector, local_offset_m, goal_m, .. } = task.kind {
            let whole = std::mem::replace(&mut task.kind, TaskKind::position(effector, local_offset_m, goal_m));
            kept.push((handle, whole));
        }
    }
    if kept.is_empty() {
        return;
    }
    solver.solve_into(skeleton, tasks, posture, params, report);
    for (handle, whole) in kept {
        if let Some(task) = tasks.get_mut(handle) {
            task.kind = whole;
        }
    }
}

/// Whether an enabled point goal (a sensor's position or pose) jumped since the last frame
/// ([`crate::frame::jumped`]); records this frame's goals for the next. Offline, such a frame is
/// solved as a first frame (its iteration cap, and the turn to face the sensors), so that the lower
/// levels do not spend the frames after a cut catching up; the frame's message says when it
/// happened.
fn goals_jumped(tasks: &TaskSet, goals: &mut [Vec<(crate::tasks::TaskHandle, glam::DVec3)>; 2], dt_s: f64) -> bool {
    let [last, now] = goals;
    now.clear();
    now.extend(tasks.iter().filter_map(|(h, t)| match &t.kind {
        TaskKind::Position { goal_m, .. } | TaskKind::Pose { goal_m, .. } if t.enabled && !t.goal_missing => {
            Some((h, *goal_m))
        }
        _ => None,
    }));
    let jumped = now.iter().any(|(h, goal_m)| {
        last.iter().find(|(g, _)| g == h).is_some_and(|(_, before_m)| crate::frame::jumped(*before_m, *goal_m, dt_s))
    });
    std::mem::swap(last, now);
    jumped
}

/// Where a solve from scratch starts (the first frame, a restart): the neutral standing pose, its up
/// axis along the world's, with the mapped hinges that a constraint moves bent a little
/// ([`crate::rig::limits::bend_mapped_hinges`]). A joint moves for a constraint when it lies between
/// the constraint's effector and the root and the constraint recruits one of its free dofs.
fn start_posture(skeleton: &Skeleton, tasks: &TaskSet, locked: &[bool], up: crate::skeleton::UpAxis) -> Posture {
    let mut posture = Posture::neutral(skeleton);
    let scope: Vec<bool> =
        (0..skeleton.dof_count()).map(|i| !locked.get(skeleton.dof_joint(i)).copied().unwrap_or(false)).collect();
    let mut moved = vec![false; skeleton.joint_count()];
    let mut mask = Vec::new();
    for (_, task) in tasks.iter() {
        if !task.enabled || matches!(task.kind, TaskKind::Posture { .. }) {
            continue;
        }
        crate::tasks::recruit_mask(skeleton, task, &scope, &mut mask);
        let mut joint = task.kind.effector();
        while let Some(j) = joint {
            if skeleton.dof_range(j).any(|i| mask.get(i).copied().unwrap_or(false)) {
                moved[j] = true;
            }
            joint = skeleton.joint(j).parent;
        }
    }
    crate::rig::limits::bend_mapped_hinges(skeleton, &mut posture, &moved);
    crate::solver::align_up(skeleton, &mut posture, up);
    posture
}

/// Offline, a frame whose highest level is still outside its tolerance when the iteration cap
/// stops a solve that was still making progress goes on from where it stopped, up to the first
/// frame's cap: an offline run is meant to converge, and a fast movement (a dancer's spin, a kick)
/// can need more than the iterations that suffice on every other frame. A goal the highest level
/// cannot reach ends the solve as stable, not capped, so it costs nothing more; the lower levels
/// keep the usual cap (their goals are often out of reach by design).
fn converge_highest_level(
    solver: &mut Solver,
    (skeleton, tasks, posture): (&Skeleton, &mut TaskSet, &mut Posture),
    options: &SessionOptions,
    params: &SolverParams,
    report: &mut SolveReport,
) {
    if !matches!(options.mode, Mode::Offline { .. })
        || report.status != crate::solver::SolveStatus::Capped
        || params.max_iterations >= options.first_frame_iterations
    {
        return;
    }
    if highest_level(report).is_none_or(|(met, _)| met) {
        return;
    }
    let (done, time_us, passes) = (report.iterations, report.time_us, report.clamp_passes);
    let more = SolverParams { max_iterations: options.first_frame_iterations - done, ..params.clone() };
    solver.solve_into(skeleton, tasks, posture, &more, report);
    report.iterations += done;
    report.time_us += time_us;
    report.clamp_passes += passes;
}

/// Offline, a frame whose highest level ends outside its tolerance while the last frame met it
/// is solved once more from the neutral standing pose, as a first frame (its iteration cap and
/// the turn to face the sensors), and the solve whose highest level is nearer its goals is kept.
///
/// A warm start follows the body from frame to frame, and a fast or extreme movement can carry it
/// into a basin that no step leaves: on a wide lunge retargeted onto the humanoid (corpus clip
/// `cmu_05_06`, frame 234) the pelvis stood 18 cm off with a knee on its extension limit, so
/// every step towards the feet's goals was clamped away and the feet, level 1, stayed 42 mm off
/// for as many iterations as the frame was given. A goal that no posture reaches fails from both
/// starts; it pays the second solve once, on the frame where it starts to fail, since the
/// restart waits for a frame that met its highest level again. Online runs keep their budget.
fn restart_from_neutral(
    solver: &mut Solver,
    (skeleton, tasks, posture, locked): (&Skeleton, &mut TaskSet, &mut Posture, &[bool]),
    options: &SessionOptions,
    params: &SolverParams,
    (report, messages): (&mut SolveReport, &mut Vec<String>),
    frame_index: u64,
) {
    let Some((_, warm_error)) = highest_level(report) else { return };
    let warm_posture = posture.clone();
    let warm_report = report.clone();
    let warm_work = (report.iterations, report.time_us, report.clamp_passes);
    let mut first = params.clone();
    first.max_iterations = first.max_iterations.max(options.first_frame_iterations);
    first.budget_us = None;
    *posture = start_posture(skeleton, tasks, locked, options.up);
    if crate::solver::align::face_goals(skeleton, tasks, posture, options.up).is_some() {
        positions_first(solver, (skeleton, tasks, posture), &first, report);
    }
    solver.solve_into(skeleton, tasks, posture, &first, report);
    let restart_error = highest_level(report).map_or(f64::INFINITY, |(_, error)| error);
    let restart_work = (report.iterations, report.time_us, report.clamp_passes);
    if restart_error < warm_error {
        messages.push(format!(
            "frame {frame_index}: the highest level stayed {:.1} mm off from the last frame's posture; \
             solved again from the neutral pose: {:.1} mm",
            warm_error * 1e3,
            restart_error * 1e3
        ));
    } else {
        // Back to the warm solve: its posture, its residuals, and forward kinematics for the sinks.
        *posture = warm_posture;
        solver.evaluate(skeleton, tasks, posture, options.up, report);
        *report = warm_report;
    }
    // The frame's work counts both solves.
    report.iterations = warm_work.0 + restart_work.0;
    report.time_us = warm_work.1 + restart_work.1;
    report.clamp_passes = warm_work.2 + restart_work.2;
}

/// Whether the highest level with an active task is within its tolerance (every task of it), and
/// its residual as the report gives it; `None` without an active task.
fn highest_level(report: &SolveReport) -> Option<(bool, f64)> {
    let top = report.levels.iter().find(|l| l.tasks > 0)?;
    let met = report.tasks.iter().filter(|t| t.active && t.priority == top.priority).all(|t| t.within_tolerance);
    Some((met, top.residual))
}

/// The prior's constraints for this frame, from the goals the recipe just set (a function of the
/// session's fields rather than a method: the frame being processed still borrows the session).
fn update_prior(
    prior: &mut Option<crate::prior::PriorRuntime>,
    warned: &mut bool,
    request: Option<&crate::prior::PriorRequest>,
    (skeleton, posture, locked): (&Skeleton, &mut Posture, &[bool]),
    tasks: &mut TaskSet,
    (time_s, up): (f64, UpAxis),
    (errors, dropped, messages): (&mut Vec<String>, &mut u64, &mut Vec<String>),
) {
    match (request, prior) {
        (Some(request), Some(prior)) => {
            if let Err(e) = prior.update(skeleton, tasks, posture, locked, time_s, up, request) {
                push_bounded((errors, dropped), format!("prior: {e}"));
            }
            messages.extend(prior.take_notes());
        }
        (Some(_), None) if !*warned => {
            *warned = true;
            messages.push(
                "prior(...): this session has no pose prior (give --prior FILE); the recipe runs without one".into(),
            );
        }
        (None, Some(prior)) => prior.clear(tasks),
        _ => {}
    }
}

/// Keeps the newest 100 recipe errors, counting those it drops.
fn push_bounded((errors, dropped): (&mut Vec<String>, &mut u64), e: String) {
    if errors.len() >= 100 {
        errors.remove(0);
        *dropped += 1;
    }
    errors.push(e);
}
