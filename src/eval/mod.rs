//! Evaluation against ground truth: what a sparse sensor setup loses.
//!
//! A motion clip (BVH, ASF/AMC) is the truth. Virtual sensors are read off it (a joint's world
//! position and orientation on every frame, as `primo convert --markers` does), Gaussian noise is
//! added to their positions, and a recipe is run on them in an ordinary [`Session`] on the clip's own
//! skeleton. The session starts from the skeleton's rest pose, as it would on live data: starting from
//! the clip's first posture would leak the truth into the result. The solved motion is then compared
//! with the truth joint by joint. See `docs/eval.md` for the definitions and measured figures.
//!
//! Every metric is a free function on plain arrays (`positions[frame][joint]`) so that it can be
//! tested on synthetic data, independently of the solver.

use crate::devices::replay::ReplayDevice;
use crate::filter::{FilterConfig, FilterSpec};
use crate::frame::Sample;
use crate::frame::SensorFrame;
use crate::kinematics::{forward_kinematics, FkBuffer};
use crate::posture::Posture;
use crate::recordings::{MotionClip, Recording};
use crate::rig::guess_up_axis;
use crate::script::Recipe;
use crate::session::run_loop::{self, LoopObserver, LoopOptions};
use crate::session::{Mode, Session, SessionOptions};
use crate::skeleton::{aliases::apply_builtin_aliases, Skeleton, UpAxis};
use crate::solver::SolverMode;
pub mod suite;

use glam::{DQuat, DVec3};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// What to evaluate.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalOptions {
    /// Virtual sensors, `name=Joint[@x,y,z],...` (joint names or aliases, case-insensitive; offset in
    /// metres in the joint's frame).
    pub sensors: String,
    /// Standard deviation of the Gaussian noise added to each position axis, millimetres (0: none).
    /// Orientations are left exact: trackers' orientation noise is far below what matters here.
    pub noise_mm: f64,
    /// Seed of the noise generator: the same seed gives the same noise, so runs are comparable.
    pub seed: u64,
    /// Evaluate at most this many frames from the start of the clip.
    pub frames: Option<usize>,
    /// Iteration cap per frame (offline mode; the paper's offline setting is 20).
    pub iterations: usize,
    /// Also run the one-level weighted baseline on the same sensors.
    pub baseline: bool,
    /// Solve on the clip's skeleton with every segment scaled by this factor (1: the clip's own). An
    /// avatar a few per cent off the performer's size is the everyday case of uncalibrated tracking,
    /// and it is where goals start to conflict: a tracker the shorter limb cannot reach.
    pub skeleton_scale: f64,
    /// Sensor filters replacing the recipe's `filter(...)` rules (`--filter`); `None` keeps them.
    pub filter: Option<FilterConfig>,
    /// The pose prior offered to the recipe's `prior(...)` call (`--prior`).
    pub prior: Option<Arc<crate::prior::PriorData>>,
}

impl Default for EvalOptions {
    fn default() -> Self {
        EvalOptions {
            sensors: String::new(),
            noise_mm: 0.0,
            seed: 1,
            frames: None,
            iterations: 20,
            baseline: false,
            skeleton_scale: 1.0,
            filter: None,
            prior: None,
        }
    }
}

/// One virtual sensor: a name, a joint of the clip's skeleton and an offset in that joint's frame.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorSpec {
    pub name: String,
    pub joint: usize,
    pub offset_m: DVec3,
}

/// The errors of one joint, averaged over the frames.
#[derive(Debug, Clone, PartialEq)]
pub struct JointMetrics {
    pub name: String,
    /// Mean position error, centimetres.
    pub position_cm: f64,
    /// Mean world-frame rotation error, degrees.
    pub rotation_deg: f64,
    /// Mean jerk norm of the solved joint, m/s³.
    pub jitter_solved: f64,
    /// Mean jerk norm of the truth joint, m/s³ (the motion's own jerk, for reference).
    pub jitter_truth: f64,
}

/// Share of frames in which one priority level met its tolerances.
#[derive(Debug, Clone, PartialEq)]
pub struct LevelShare {
    pub priority: u32,
    /// Frames in which the level had at least one active task.
    pub frames: usize,
    /// Share (0..1) of those frames in which every active task of the level was within tolerance.
    pub within_tolerance: f64,
    /// The largest residual of any active task of the level, over those frames (metres, or radians for
    /// orientations; a pose task's residual combines both, see the solver's report).
    pub residual_max: f64,
    /// The mean over those frames of the level's largest active-task residual.
    pub residual_mean: f64,
}

/// The metrics of one run (one recipe, one solver mode) against the truth.
#[derive(Debug, Clone, PartialEq)]
pub struct Metrics {
    /// "prioritized" or "baseline".
    pub solver: String,
    pub frames: usize,
    /// Mean per-joint position error (MPJPE), centimetres: mean over frames and over every joint with
    /// degrees of freedom of `|p_solved − p_truth|`.
    pub mpjpe_cm: f64,
    /// Mean rotation error, degrees: mean over frames and joints of the angle of
    /// `R_solvedᵀ R_truth` (world-frame joint orientations).
    pub rotation_deg: f64,
    /// Mean jerk norm of the solved joints, m/s³ (see [`jitter`]).
    pub jitter_solved: f64,
    /// The same for the truth: a solved value far above it is noise the solver let through.
    pub jitter_truth: f64,
    /// Mean horizontal foot speed during truth ground contact, m/s (see [`foot_skating`]); `None` when
    /// the skeleton has no ankles or the truth never has a foot in contact.
    pub foot_skating_m_s: Option<f64>,
    /// Foot-frames in ground contact in the truth (both feet counted), over which skating is averaged.
    pub contact_frames: usize,
    pub per_joint: Vec<JointMetrics>,
    pub levels: Vec<LevelShare>,
    /// Frames solved per second (wall clock of the session loop alone).
    pub fps: f64,
    /// Recipe errors seen during the run (the session never stops on them).
    pub recipe_errors: usize,
    /// With a prior: the mean time of its per-frame query (features and model), microseconds.
    pub prior_query_us: Option<f64>,
}

/// The result of [`evaluate`].
#[derive(Debug, Clone, PartialEq)]
pub struct EvalResult {
    pub recipe: PathBuf,
    pub up: UpAxis,
    pub sensors: Vec<SensorSpec>,
    pub prioritized: Metrics,
    pub baseline: Option<Metrics>,
    /// The sensor filters of the runs above ("none" when unfiltered).
    pub filter: String,
    /// With noise: the prioritized run again with the other choice of filter (solver "unfiltered"
    /// when the runs above were filtered, else "filtered" with the documented default, the zero-phase
    /// low-pass at 6 Hz), and that choice's description.
    pub filter_comparison: Option<(Metrics, String)>,
}

/// Runs `recipe` on virtual sensors read off `clip` and compares the solved motion with the clip.
pub fn evaluate(
    clip: &MotionClip,
    recipe: &Path,
    search_dirs: &[PathBuf],
    options: &EvalOptions,
) -> anyhow::Result<EvalResult> {
    if clip.postures.is_empty() {
        anyhow::bail!("the truth clip has no frame");
    }
    if !(options.noise_mm.is_finite() && options.noise_mm >= 0.0) {
        anyhow::bail!("--noise must be a finite number of millimetres >= 0, got {}", options.noise_mm);
    }
    let mut skeleton = clip.skeleton.clone();
    apply_builtin_aliases(&mut skeleton);
    let n = options.frames.unwrap_or(usize::MAX).min(clip.postures.len());
    if n == 0 {
        anyhow::bail!("--frames 0: nothing to evaluate");
    }
    let truth = MotionClip { skeleton, postures: clip.postures[..n].to_vec(), rate_hz: clip.rate_hz };
    let rate = if truth.rate_hz.is_finite() && truth.rate_hz > 0.0 { truth.rate_hz } else { 120.0 };
    let sensors = parse_sensor_spec(&options.sensors, &truth.skeleton)?;
    let up = guess_up_axis(&truth.skeleton, &truth.postures[0]);
    let mut rec = virtual_sensors(&truth, &sensors, up);
    add_noise(&mut rec, options.noise_mm / 1000.0, options.seed);

    let (truth_pos, truth_rot) = world_joints(&truth.skeleton, &truth.postures);
    let scale = options.skeleton_scale;
    if !(scale.is_finite() && (0.5..=2.0).contains(&scale)) {
        anyhow::bail!("--skeleton-scale must be a number from 0.5 to 2, got {scale}");
    }
    let solve_skeleton = if scale == 1.0 {
        truth.skeleton.clone()
    } else {
        let scales = vec![scale; truth.skeleton.joint_count()];
        crate::calibrate::scale::scale_skeleton(&truth.skeleton, &scales, None)?
    };
    let run = |mode: SolverMode, filter: Option<&FilterConfig>| -> anyhow::Result<(Metrics, FilterConfig)> {
        let (postures, levels, fps, errors, used, prior_us) =
            solve(&solve_skeleton, recipe, search_dirs, &rec, up, mode, options, filter)?;
        let (pos, rot) = world_joints(&solve_skeleton, &postures);
        let mut m = compare(&truth.skeleton, &pos, &rot, &truth_pos, &truth_rot, rate, up);
        m.solver = if mode == SolverMode::Baseline { "baseline" } else { "prioritized" }.into();
        m.levels = levels;
        m.fps = fps;
        m.recipe_errors = errors;
        m.prior_query_us = prior_us;
        Ok((m, used))
    };
    let (prioritized, used) = run(SolverMode::Prioritized, options.filter.as_ref())?;
    let baseline = if options.baseline { Some(run(SolverMode::Baseline, options.filter.as_ref())?.0) } else { None };
    let filter_comparison = if options.noise_mm > 0.0 {
        let (other, label) = if used.is_empty() {
            (FilterConfig::all(FilterSpec::lowpass_default()), "filtered")
        } else {
            (FilterConfig::all(FilterSpec::None), "unfiltered")
        };
        let (mut m, _) = run(SolverMode::Prioritized, Some(&other))?;
        m.solver = label.into();
        Some((m, other.describe()))
    } else {
        None
    };
    Ok(EvalResult {
        recipe: recipe.to_path_buf(),
        up,
        sensors,
        prioritized,
        baseline,
        filter: used.describe(),
        filter_comparison,
    })
}

/// Parses `name=Joint[@x,y,z],...` against a skeleton.
pub fn parse_sensor_spec(spec: &str, skeleton: &Skeleton) -> anyhow::Result<Vec<SensorSpec>> {
    // Split on commas that start a new `name=` item (offsets contain commas too).
    let mut items: Vec<String> = Vec::new();
    for part in spec.split(',') {
        if part.contains('=') || items.is_empty() {
            items.push(part.to_string());
        } else if let Some(last) = items.last_mut() {
            last.push(',');
            last.push_str(part);
        }
    }
    let mut out: Vec<SensorSpec> = Vec::new();
    for item in items.iter().filter(|i| !i.trim().is_empty()) {
        let (name, rest) =
            item.split_once('=').ok_or_else(|| anyhow::anyhow!("--sensors: '{item}' is not name=Joint"))?;
        let (joint_name, offset) = match rest.split_once('@') {
            Some((j, o)) => {
                let v: Vec<f64> = o.split(',').filter_map(|x| x.trim().parse::<f64>().ok()).collect();
                if v.len() != 3 || o.split(',').count() != 3 || v.iter().any(|x| !x.is_finite()) {
                    anyhow::bail!("--sensors: offset '{o}' of '{name}' is not x,y,z in metres");
                }
                (j, DVec3::new(v[0], v[1], v[2]))
            }
            None => (rest, DVec3::ZERO),
        };
        let name = name.trim().to_string();
        if name.is_empty() {
            anyhow::bail!("--sensors: '{item}' has an empty sensor name");
        }
        if out.iter().any(|s| s.name.eq_ignore_ascii_case(&name)) {
            anyhow::bail!("--sensors: sensor '{name}' is given twice");
        }
        let joint = skeleton
            .joint_index(joint_name.trim())
            .ok_or_else(|| anyhow::anyhow!("--sensors: the clip's skeleton has no joint '{}'", joint_name.trim()))?;
        out.push(SensorSpec { name, joint, offset_m: offset });
    }
    if out.is_empty() {
        anyhow::bail!("--sensors: no sensor given (use name=Joint,...)");
    }
    Ok(out)
}

/// The sensors' world positions and orientations on every frame of a clip (the clip's frame, with
/// `up` recorded as the recording's up axis).
pub fn virtual_sensors(clip: &MotionClip, sensors: &[SensorSpec], up: UpAxis) -> Recording {
    let mut rec = Recording::new(sensors.iter().map(|s| s.name.clone()).collect(), 0, clip.rate_hz);
    rec.up = up;
    let mut fk = FkBuffer::new(&clip.skeleton);
    let mut samples = vec![Sample::MISSING; sensors.len()];
    for p in &clip.postures {
        forward_kinematics(&clip.skeleton, p, &mut fk);
        for (s, m) in samples.iter_mut().zip(sensors) {
            *s = Sample {
                position: fk.point_world(m.joint, m.offset_m),
                orientation: Some(fk.world_from_joint[m.joint].quat()),
                valid: true,
            };
        }
        rec.push_frame(&samples);
    }
    rec
}

/// A small deterministic generator (SplitMix64) so that the noise is the same on every platform and
/// for every build, without a dependency.
struct SplitMix64(u64);

impl SplitMix64 {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in (0, 1]: never 0, so the logarithm of Box–Muller is finite.
    fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 1.0) / (1u64 << 53) as f64
    }
    /// Standard normal (Box–Muller).
    fn normal(&mut self) -> f64 {
        let (u1, u2) = (self.uniform(), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// Adds independent Gaussian noise of standard deviation `sigma_m` to every axis of every valid
/// position sample.
pub fn add_noise(rec: &mut Recording, sigma_m: f64, seed: u64) {
    if sigma_m <= 0.0 {
        return;
    }
    let mut rng = SplitMix64(seed);
    for f in 0..rec.frame_count() {
        for s in 0..rec.sensor_count() {
            let mut sample = rec.sample(f, s);
            if sample.valid {
                sample.position += DVec3::new(rng.normal(), rng.normal(), rng.normal()) * sigma_m;
                rec.set_sample(f, s, sample);
            }
        }
    }
}

/// Postures, level shares, frames per second, recipe errors, filters used, prior query time (us).
type Solved = (Vec<Posture>, Vec<LevelShare>, f64, usize, FilterConfig, Option<f64>);

/// Runs a session on the recording; returns the solved postures, the level shares, frames per second,
/// the number of recipe errors and the sensor filters used (`filter` replaces the recipe's; the
/// zero-phase low-pass is applied to a copy of the recording first, as `primo run` does offline).
#[allow(clippy::too_many_arguments)]
fn solve(
    skeleton: &Skeleton,
    recipe_path: &Path,
    search_dirs: &[PathBuf],
    rec: &Recording,
    up: UpAxis,
    solver_mode: SolverMode,
    options: &EvalOptions,
    filter: Option<&FilterConfig>,
) -> anyhow::Result<Solved> {
    let recipe = Recipe::load(recipe_path, skeleton, search_dirs)?;
    let session_options = SessionOptions {
        mode: Mode::Offline { iterations: options.iterations.max(1) },
        up,
        watch: false,
        solver_mode,
        filter: filter.cloned(),
        ..SessionOptions::default()
    };
    let mut session = Session::new(skeleton.clone(), recipe, session_options)?;
    if let Some(prior) = &options.prior {
        session.set_prior(prior.clone())?;
    }
    let used = session.filter_config().clone();
    let mut replayed = rec.clone();
    if used.has_lowpass() {
        used.apply_offline(&mut replayed);
    }
    let mut device = ReplayDevice::unpaced("replay:truth", Arc::new(replayed));
    let mut observer = EvalObserver { postures: Vec::with_capacity(rec.frame_count()), levels: BTreeMap::new() };
    let outcome = run_loop::run(&mut session, &mut device, &LoopOptions::default(), &mut observer)?;
    let fps = if outcome.seconds > 0.0 { outcome.frames as f64 / outcome.seconds } else { 0.0 };
    let EvalObserver { postures, levels } = observer;
    let levels = levels
        .into_iter()
        .map(|(priority, (frames, ok, max, sum))| LevelShare {
            priority,
            frames,
            within_tolerance: ok as f64 / frames as f64,
            residual_max: max,
            residual_mean: sum / frames as f64,
        })
        .collect();
    let prior_us = session.prior().filter(|p| p.queries > 0).map(|p| p.query_us / p.queries as f64);
    Ok((postures, levels, fps, session.errors.len(), used, prior_us))
}

/// Keeps every solved posture and, per priority level, (frames with active tasks, frames within
/// tolerance, largest residual, sum of the per-frame largest residuals).
struct EvalObserver {
    postures: Vec<Posture>,
    levels: BTreeMap<u32, (usize, usize, f64, f64)>,
}

impl LoopObserver for EvalObserver {
    fn after_frame(&mut self, session: &mut Session, _frame: &SensorFrame, _process_us: f64) -> anyhow::Result<()> {
        let mut per_level: BTreeMap<u32, (bool, f64)> = BTreeMap::new();
        for t in session.report().tasks.iter().filter(|t| t.active) {
            let e = per_level.entry(t.priority).or_insert((true, 0.0));
            e.0 &= t.within_tolerance;
            e.1 = e.1.max(t.residual);
        }
        for (p, (ok, worst)) in per_level {
            let e = self.levels.entry(p).or_insert((0, 0, 0.0, 0.0));
            e.0 += 1;
            e.1 += ok as usize;
            e.2 = e.2.max(worst);
            e.3 += worst;
        }
        self.postures.push(session.posture.clone());
        Ok(())
    }
}

/// World positions and orientations of every joint on every frame: `[frame][joint]`.
pub fn world_joints(skeleton: &Skeleton, postures: &[Posture]) -> (Vec<Vec<DVec3>>, Vec<Vec<DQuat>>) {
    let mut fk = FkBuffer::new(skeleton);
    let mut pos = Vec::with_capacity(postures.len());
    let mut rot = Vec::with_capacity(postures.len());
    for p in postures {
        forward_kinematics(skeleton, p, &mut fk);
        pos.push((0..skeleton.joint_count()).map(|j| fk.joint_position(j)).collect());
        rot.push((0..skeleton.joint_count()).map(|j| fk.world_from_joint[j].quat()).collect());
    }
    (pos, rot)
}

/// The joints the metrics cover: those with degrees of freedom (End Sites and fixed helper joints
/// would only repeat their parent's error).
pub fn evaluated_joints(skeleton: &Skeleton) -> Vec<usize> {
    (0..skeleton.joint_count()).filter(|&j| !skeleton.joint(j).dofs.is_empty()).collect()
}

/// Every metric of a solved motion against the truth (levels, fps and errors left empty).
pub fn compare(
    skeleton: &Skeleton,
    pos: &[Vec<DVec3>],
    rot: &[Vec<DQuat>],
    truth_pos: &[Vec<DVec3>],
    truth_rot: &[Vec<DQuat>],
    rate_hz: f64,
    up: UpAxis,
) -> Metrics {
    let joints = evaluated_joints(skeleton);
    let (mpjpe, pos_j) = position_error(pos, truth_pos, &joints);
    let (rot_all, rot_j) = rotation_error_deg(rot, truth_rot, &joints);
    let (jit, jit_j) = jitter(pos, rate_hz, &joints);
    let (jit_t, jit_tj) = jitter(truth_pos, rate_hz, &joints);
    let feet: Vec<usize> = ["l_ankle", "r_ankle"].iter().filter_map(|n| skeleton.joint_index(n)).collect();
    let per_joint = joints
        .iter()
        .enumerate()
        .map(|(k, &j)| JointMetrics {
            name: skeleton.joint(j).name.clone(),
            position_cm: pos_j[k] * 100.0,
            rotation_deg: rot_j[k],
            jitter_solved: jit_j[k],
            jitter_truth: jit_tj[k],
        })
        .collect();
    Metrics {
        solver: String::new(),
        frames: pos.len().min(truth_pos.len()),
        mpjpe_cm: mpjpe * 100.0,
        rotation_deg: rot_all,
        jitter_solved: jit,
        jitter_truth: jit_t,
        foot_skating_m_s: foot_skating(pos, truth_pos, &feet, rate_hz, up),
        contact_frames: foot_contacts(truth_pos, &feet, rate_hz, up).iter().flatten().filter(|&&c| c).count(),
        per_joint,
        levels: Vec::new(),
        fps: 0.0,
        recipe_errors: 0,
        prior_query_us: None,
    }
}

fn mean(sum: f64, n: usize) -> f64 {
    if n == 0 {
        0.0
    } else {
        sum / n as f64
    }
}

/// Mean position error in metres: overall (mean over frames and joints of `|p − p_truth|`, i.e. the
/// MPJPE) and per joint (in the order of `joints`). Frames beyond the shorter sequence are ignored.
pub fn position_error(pos: &[Vec<DVec3>], truth: &[Vec<DVec3>], joints: &[usize]) -> (f64, Vec<f64>) {
    let n = pos.len().min(truth.len());
    let per: Vec<f64> =
        joints.iter().map(|&j| mean((0..n).map(|f| pos[f][j].distance(truth[f][j])).sum(), n)).collect();
    (mean(per.iter().sum::<f64>(), per.len()), per)
}

/// Mean rotation error in degrees: the angle of `R_solvedᵀ R_truth` (the rotation taking the solved
/// world orientation of the joint to the truth's), overall and per joint. World frame rather than
/// local: a local error at the hip moves everything below it, and the world angle shows that.
pub fn rotation_error_deg(rot: &[Vec<DQuat>], truth: &[Vec<DQuat>], joints: &[usize]) -> (f64, Vec<f64>) {
    let n = rot.len().min(truth.len());
    let angle = |a: DQuat, b: DQuat| {
        let d = (a.conjugate() * b).normalize();
        // |w| picks the shorter of q and −q (the same rotation).
        (2.0 * d.w.abs().min(1.0).acos()).to_degrees()
    };
    let per: Vec<f64> = joints.iter().map(|&j| mean((0..n).map(|f| angle(rot[f][j], truth[f][j])).sum(), n)).collect();
    (mean(per.iter().sum::<f64>(), per.len()), per)
}

/// Jitter in m/s³: the mean norm of the third finite difference of each joint's position,
/// `|p[f+3] − 3p[f+2] + 3p[f+1] − p[f]| · rate³` (the jerk, which a smooth motion keeps small and
/// frame-to-frame noise makes large), overall and per joint. Zero with fewer than 4 frames.
pub fn jitter(pos: &[Vec<DVec3>], rate_hz: f64, joints: &[usize]) -> (f64, Vec<f64>) {
    let n = pos.len().saturating_sub(3);
    let r3 = rate_hz.powi(3);
    let per: Vec<f64> = joints
        .iter()
        .map(|&j| {
            let s: f64 =
                (0..n).map(|f| (pos[f + 3][j] - 3.0 * pos[f + 2][j] + 3.0 * pos[f + 1][j] - pos[f][j]).length()).sum();
            mean(s, n) * r3
        })
        .collect();
    (mean(per.iter().sum::<f64>(), per.len()), per)
}

/// Height of a truth foot within this of its lowest over the clip counts as on the ground (metres).
pub const CONTACT_HEIGHT_M: f64 = 0.02;
/// Truth foot speed below this counts as planted (m/s).
pub const CONTACT_SPEED_M_S: f64 = 0.2;

/// Foot skating in m/s: the mean horizontal speed of the solved feet over the frames in which the
/// truth foot is in ground contact. Contact: the truth foot's height (along `up`) within
/// [`CONTACT_HEIGHT_M`] of its minimum over the clip, and its speed (backward difference) below
/// [`CONTACT_SPEED_M_S`]. The truth itself skates little by this definition; a solved foot that slides
/// while the real one is planted is what a viewer sees as skating. `None` without feet or contacts.
pub fn foot_skating(pos: &[Vec<DVec3>], truth: &[Vec<DVec3>], feet: &[usize], rate_hz: f64, up: UpAxis) -> Option<f64> {
    let n = pos.len().min(truth.len());
    let u = up.vector();
    let horizontal = |v: DVec3| v - u * v.dot(u);
    let (mut sum, mut count) = (0.0, 0usize);
    for (k, contact) in foot_contacts(&truth[..n], feet, rate_hz, up).iter().enumerate() {
        let j = feet[k];
        for f in (1..n).filter(|&f| contact[f]) {
            sum += horizontal(pos[f][j] - pos[f - 1][j]).length() * rate_hz;
            count += 1;
        }
    }
    (count > 0).then(|| sum / count as f64)
}

/// Ground contact of each truth foot on each frame (`[foot][frame]`), as defined for
/// [`foot_skating`]; frame 0 never counts (it has no speed).
pub fn foot_contacts(truth: &[Vec<DVec3>], feet: &[usize], rate_hz: f64, up: UpAxis) -> Vec<Vec<bool>> {
    let u = up.vector();
    feet.iter()
        .map(|&j| {
            let min_h = truth.iter().map(|p| p[j].dot(u)).fold(f64::INFINITY, f64::min);
            (0..truth.len())
                .map(|f| {
                    f > 0
                        && truth[f][j].dot(u) - min_h <= CONTACT_HEIGHT_M
                        && (truth[f][j] - truth[f - 1][j]).length() * rate_hz < CONTACT_SPEED_M_S
                })
                .collect()
        })
        .collect()
}
