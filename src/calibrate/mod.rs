//! Calibration: where each marker sits on its segment, and how long the performer's segments are.
//!
//! Input: a skeleton, a calibration recording (a static trial, or chosen frames of the trial itself)
//! and the markers of a recipe (every position constraint whose goal follows a sensor,
//! `set_goal(h, sensor(name))`: its sensor, its effector joint, its offset as the initial guess and
//! its weight). Output: the marker offsets in their segments' frames, a scaled subject skeleton and
//! the marker RMS before and after. The method, with its equations and sources, is in
//! `docs/calibration.md`; in short, rounds of
//!
//! 1. **posture** on every chosen frame: all markers on one level, weighted least squares (OpenSim's
//!    inverse kinematics objective), solved by primo's solver; the first round uses the offsets the
//!    recipe gives, so the posture is never fitted to offsets that have not been estimated yet;
//! 2. **scales** (optional): with the rotations of step 1 fixed, per-segment factors by linear least
//!    squares over frames, markers moving with their segments (`scale.rs`); then the posture again;
//! 3. **offsets**: each marker expressed in its segment's frame and averaged over frames, pulled
//!    towards the (scaled) initial guess by a regulariser (the guard against offsets absorbing
//!    posture errors); then the posture again;
//!
//! until the mean per-frame marker RMS stops improving by 0.1 %, keeping the best round.

pub mod pose;
pub mod scale;

use crate::kinematics::{forward_kinematics, FkBuffer};
use crate::posture::Posture;
use crate::recordings::Recording;
use crate::script::Recipe;
use crate::skeleton::Skeleton;
use crate::tasks::{TaskKind, TaskSet};
use glam::DVec3;
use serde::Serialize;

pub use pose::{fit_root, PoseFit};

/// One marker of a recipe: the sensor it follows, the joint whose segment carries it and its offset
/// in that joint's frame, metres.
#[derive(Debug, Clone, PartialEq)]
pub struct Marker {
    pub sensor: String,
    pub joint: usize,
    pub offset_m: DVec3,
    /// The constraint's weight within its level (OpenSim's marker weight).
    pub weight: f64,
}

/// What to calibrate and how.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationOptions {
    /// First and last frame (0-based, inclusive) of the calibration recording; `None`: all frames.
    pub frames: Option<(usize, usize)>,
    /// At most this many frames of the range are used, evenly spaced (a static trial repeats one
    /// posture; ten frames average its noise at a tenth of the cost of three hundred).
    pub max_frames: usize,
    /// Fit segment scales.
    pub scale: bool,
    /// Fit marker offsets.
    pub offsets: bool,
    /// Most rounds of posture, scales, offsets.
    pub rounds: usize,
    /// Weight of the initial guess in the offset average, as a fraction of the data (0: the data
    /// alone). The guard against the trivial solution; see the module docs.
    pub offset_prior: f64,
    /// Regulariser of the scale fit, m^2 per frame (see [`scale::fit_scales`]).
    pub scale_regularisation_m2: f64,
    /// After the first round, fit scales and offsets together ([`scale::fit_shape`]) instead of
    /// scales with the offsets fixed.
    pub joint_shape: bool,
    /// A round must lower the RMS by this fraction for another round to run.
    pub min_gain: f64,
    /// Renormalise the scaled masses to this total.
    pub subject_mass_kg: Option<f64>,
    /// Solver iterations per frame of the posture fit (the first frame of a round gets three times
    /// as many).
    pub pose_iterations: usize,
}

impl Default for CalibrationOptions {
    fn default() -> Self {
        CalibrationOptions {
            frames: None,
            max_frames: 10,
            scale: true,
            offsets: true,
            rounds: 6,
            offset_prior: 0.1,
            scale_regularisation_m2: 1e-2,
            joint_shape: true,
            min_gain: 1e-3,
            subject_mass_kg: None,
            pose_iterations: 100,
        }
    }
}

/// One segment's factor in the result.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SegmentScale {
    pub joint: String,
    /// Length of the subject's segment over the input skeleton's.
    pub scale: f64,
}

/// One round of the calibration, for the printed report.
#[derive(Debug, Clone, PartialEq)]
pub struct Round {
    pub rms_m: f64,
    pub what: &'static str,
}

/// The outcome of [`calibrate`].
#[derive(Debug, Clone)]
pub struct CalibrationResult {
    /// The subject skeleton (the input one when scales were not fitted).
    pub skeleton: Skeleton,
    /// The markers with their calibrated offsets (in the subject skeleton's segment frames), in the
    /// order given.
    pub markers: Vec<Marker>,
    /// Every scaled segment's factor, in skeleton order.
    pub scales: Vec<SegmentScale>,
    /// The calibration frames used.
    pub frames: Vec<usize>,
    /// The solved posture on each of those frames.
    pub postures: Vec<Posture>,
    /// Mean over the frames of the per-frame marker RMS, with the input skeleton and offsets.
    pub rms_before_m: f64,
    /// The same with the calibrated skeleton and offsets.
    pub rms_after_m: f64,
    pub rounds: Vec<Round>,
    /// Markers that no calibration frame saw (offsets kept as given).
    pub unseen: Vec<String>,
}

/// Root-mean-square distance between the measured markers and their model markers (effector point
/// plus offset) over the markers present in one frame, metres; `None` when none is present.
pub fn marker_rms_m(fk: &FkBuffer, markers: &[Marker], measured: &[Option<DVec3>]) -> Option<f64> {
    let mut sum = 0.0;
    let mut n = 0usize;
    for (m, p) in markers.iter().zip(measured) {
        if let Some(p) = p {
            sum += (fk.point_world(m.joint, m.offset_m) - *p).length_squared();
            n += 1;
        }
    }
    (n > 0).then(|| (sum / n as f64).sqrt())
}

/// For each marker, the index of its sensor in the recording (case-insensitive), if it has one.
pub fn sensor_indices(recording: &Recording, markers: &[Marker]) -> Vec<Option<usize>> {
    markers.iter().map(|m| recording.sensor_index(&m.sensor)).collect()
}

/// The measured marker positions of one frame (`None` where absent or invalid).
pub fn measured(recording: &Recording, frame: usize, indices: &[Option<usize>]) -> Vec<Option<DVec3>> {
    indices
        .iter()
        .map(|i| {
            i.map(|i| recording.sample(frame, i)).filter(|s| s.valid && s.position.is_finite()).map(|s| s.position)
        })
        .collect()
}

/// The markers of a recipe: every position constraint whose goal follows a sensor. Installs the
/// recipe into a scratch task set (a session installs it again into its own).
pub fn markers_from_recipe(recipe: &mut Recipe, skeleton: &Skeleton) -> Vec<Marker> {
    let mut tasks = TaskSet::new();
    recipe.install(&mut tasks, skeleton);
    markers_of_tasks(recipe, &tasks)
}

/// The markers of an installed recipe, read from the task set it was installed into.
pub fn markers_of_tasks(recipe: &Recipe, tasks: &TaskSet) -> Vec<Marker> {
    recipe
        .sensor_bindings()
        .into_iter()
        .filter_map(|(handle, sensor)| {
            let task = tasks.get(handle)?;
            match &task.kind {
                TaskKind::Position { effector, local_offset_m, .. } => {
                    Some(Marker { sensor, joint: *effector, offset_m: *local_offset_m, weight: task.weight })
                }
                _ => None,
            }
        })
        .collect()
}

/// Puts calibrated offsets on the sensor-bound position constraints of an installed recipe (matched
/// by sensor name and joint); returns how many constraints were changed.
pub fn apply_offsets(recipe: &Recipe, tasks: &mut TaskSet, markers: &[Marker]) -> usize {
    let mut changed = 0;
    for (handle, sensor) in recipe.sensor_bindings() {
        let Some(task) = tasks.goal_mut(handle) else { continue };
        if let TaskKind::Position { effector, local_offset_m, .. } = &mut task.kind {
            if let Some(m) = markers.iter().find(|m| m.joint == *effector && m.sensor.eq_ignore_ascii_case(&sensor)) {
                *local_offset_m = m.offset_m;
                changed += 1;
            }
        }
    }
    changed
}

/// The frames to use: the range (checked against the recording), thinned to `max_frames` evenly
/// spaced frames that see at least three markers.
fn choose_frames(
    recording: &Recording,
    indices: &[Option<usize>],
    options: &CalibrationOptions,
) -> anyhow::Result<Vec<usize>> {
    let n = recording.frame_count();
    if n == 0 {
        anyhow::bail!("the calibration recording has no frame");
    }
    let (a, b) = options.frames.unwrap_or((0, n - 1));
    if a > b || b >= n {
        anyhow::bail!("calibration frames {a}..{b} are outside the recording's frames 0..{}", n - 1);
    }
    let usable: Vec<usize> =
        (a..=b).filter(|&f| measured(recording, f, indices).iter().filter(|p| p.is_some()).count() >= 3).collect();
    if usable.is_empty() {
        anyhow::bail!("no calibration frame in {a}..{b} sees three or more of the recipe's markers");
    }
    let k = options.max_frames.max(1).min(usable.len());
    Ok((0..k).map(|i| usable[if k == 1 { 0 } else { i * (usable.len() - 1) / (k - 1) }]).collect())
}

/// Solves the posture on every frame (the first one from a root alignment, the others warm-started
/// from their predecessor); returns the per-frame RMS.
fn solve_frames(
    skeleton: &Skeleton,
    markers: &[Marker],
    data: &[Vec<Option<DVec3>>],
    postures: &mut [Posture],
    fit: &mut PoseFit,
    first: &mut PoseFit,
    align: bool,
) -> Vec<f64> {
    fit.set_offsets(markers);
    first.set_offsets(markers);
    let mut fk = FkBuffer::new(skeleton);
    let mut rms = Vec::with_capacity(data.len());
    for i in 0..data.len() {
        if i > 0 {
            postures[i] = postures[i - 1].clone();
        }
        if i == 0 {
            if align {
                fit_root(skeleton, &mut postures[0], markers, &data[0]);
            }
            first.solve(skeleton, &mut postures[0], &data[0]);
        } else {
            fit.solve(skeleton, &mut postures[i], &data[i]);
        }
        forward_kinematics(skeleton, &postures[i], &mut fk);
        rms.push(marker_rms_m(&fk, markers, &data[i]).unwrap_or(0.0));
    }
    rms
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        0.0
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

/// New offsets: each marker in its segment's frame, averaged over the frames that see it, with the
/// prior's weight `prior` (a fraction of the data).
fn fit_offsets(
    skeleton: &Skeleton,
    markers: &[Marker],
    priors: &[Marker],
    data: &[Vec<Option<DVec3>>],
    postures: &[Posture],
    prior: f64,
) -> Vec<Marker> {
    let mut fk = FkBuffer::new(skeleton);
    let mut sums = vec![(DVec3::ZERO, 0usize); markers.len()];
    for (posture, measured) in postures.iter().zip(data) {
        forward_kinematics(skeleton, posture, &mut fk);
        for (k, (m, p)) in markers.iter().zip(measured).enumerate() {
            if let Some(p) = p {
                let t = fk.world_from_joint[m.joint];
                sums[k].0 += t.rotation.transpose() * (*p - t.translation);
                sums[k].1 += 1;
            }
        }
    }
    markers
        .iter()
        .zip(priors)
        .zip(&sums)
        .map(|((m, guess), (sum, n))| {
            let mut m = m.clone();
            if *n > 0 {
                let n = *n as f64;
                m.offset_m = (*sum + guess.offset_m * (prior * n)) / (n * (1.0 + prior));
            }
            m
        })
        .collect()
}

/// Calibrates marker offsets and (optionally) segment scales on frames of `recording`; see the
/// module documentation. Errors name the frames; the caller adds the file.
pub fn calibrate(
    skeleton: &Skeleton,
    recording: &Recording,
    markers: &[Marker],
    options: &CalibrationOptions,
) -> anyhow::Result<CalibrationResult> {
    if markers.is_empty() {
        anyhow::bail!("the recipe has no marker: no position constraint follows a sensor (set_goal(h, sensor(name)))");
    }
    let indices = sensor_indices(recording, markers);
    let frames = choose_frames(recording, &indices, options)?;
    let data: Vec<Vec<Option<DVec3>>> = frames.iter().map(|&f| measured(recording, f, &indices)).collect();
    let unseen: Vec<String> = markers
        .iter()
        .enumerate()
        .filter(|(k, _)| data.iter().all(|d| d[*k].is_none()))
        .map(|(_, m)| m.sensor.clone())
        .collect();

    let mut skel = skeleton.clone();
    let mut current: Vec<Marker> = markers.to_vec();
    let mut priors: Vec<Marker> = markers.to_vec();
    let mut total_scale = vec![1.0; skel.joint_count()];
    let mut rest = Posture::rest(&skel);
    crate::solver::align_up(&skel, &mut rest, recording.up);
    let mut postures = vec![rest.clone(); frames.len()];
    let mut fit = PoseFit::new(&current, &skel, recording.up, options.pose_iterations);
    let mut first = PoseFit::new(&current, &skel, recording.up, options.pose_iterations * 3);

    let rms = solve_frames(&skel, &current, &data, &mut postures, &mut fit, &mut first, true);
    let rms_before_m = mean(&rms);
    let mut rounds = vec![Round { rms_m: rms_before_m, what: "posture with the given offsets" }];
    let mut best = (rms_before_m, skel.clone(), current.clone(), postures.clone(), total_scale.clone());

    for _ in 0..options.rounds {
        let round_start = rounds.last().map_or(f64::INFINITY, |r| r.rms_m);
        if options.scale {
            let fks: Vec<FkBuffer> = postures
                .iter()
                .map(|p| {
                    let mut fk = FkBuffer::new(&skel);
                    forward_kinematics(&skel, p, &mut fk);
                    fk
                })
                .collect();
            let scale_frames: Vec<scale::ScaleFrame> =
                fks.iter().zip(&data).map(|(fk, d)| scale::ScaleFrame { fk, measured: d }).collect();
            // With offsets to fit too, the first round scales with the offsets held at their guesses
            // (OpenSim's order: scale, then place markers) and later rounds fit both together.
            let joint_fit = options.offsets && options.joint_shape && rounds.len() > 1;
            let fitted = if joint_fit {
                scale::fit_shape(
                    &skel,
                    &current,
                    &priors,
                    &scale_frames,
                    options.scale_regularisation_m2,
                    options.offset_prior.max(1e-6),
                )
            } else {
                scale::fit_scales(&skel, &current, &scale_frames, options.scale_regularisation_m2)
                    .map(|s| (s.clone(), current.iter().map(|m| m.offset_m * s[m.joint]).collect()))
            };
            if let Some((s, offsets)) = fitted {
                skel = scale::scale_skeleton(&skel, &s, None)?;
                for (m, o) in current.iter_mut().zip(offsets) {
                    m.offset_m = o;
                }
                for m in priors.iter_mut() {
                    m.offset_m *= s[m.joint];
                }
                for (t, x) in total_scale.iter_mut().zip(&s) {
                    *t *= x;
                }
                let rms = solve_frames(&skel, &current, &data, &mut postures, &mut fit, &mut first, false);
                rounds.push(Round {
                    rms_m: mean(&rms),
                    what: if joint_fit { "scales and offsets, then posture" } else { "scales, then posture" },
                });
                if mean(&rms) < best.0 {
                    best = (mean(&rms), skel.clone(), current.clone(), postures.clone(), total_scale.clone());
                }
            }
        }
        let offsets_done = options.scale && options.offsets && options.joint_shape && rounds.len() > 2;
        if options.offsets && !offsets_done {
            current = fit_offsets(&skel, &current, &priors, &data, &postures, options.offset_prior.max(0.0));
            let rms = solve_frames(&skel, &current, &data, &mut postures, &mut fit, &mut first, false);
            rounds.push(Round { rms_m: mean(&rms), what: "offsets, then posture" });
        }
        let now = rounds.last().map_or(f64::INFINITY, |r| r.rms_m);
        let improved = now < round_start * (1.0 - options.min_gain);
        if now < best.0 {
            best = (now, skel.clone(), current.clone(), postures.clone(), total_scale.clone());
        }
        if !improved {
            break;
        }
    }
    let (rms_after_m, skel, current, postures, total_scale) = best;
    let skel = match options.subject_mass_kg {
        Some(_) => scale::scale_skeleton(&skel, &vec![1.0; skel.joint_count()], options.subject_mass_kg)?,
        None => skel,
    };
    let segments = scale::scaled_segments(&skel, &current);
    let scales = if options.scale {
        segments
            .iter()
            .enumerate()
            .filter(|(_, s)| s.is_some())
            .map(|(j, _)| SegmentScale { joint: skel.joint(j).name.clone(), scale: total_scale[j] })
            .collect()
    } else {
        Vec::new()
    };
    Ok(CalibrationResult {
        skeleton: skel,
        markers: current,
        scales,
        frames,
        postures,
        rms_before_m,
        rms_after_m,
        rounds,
        unseen,
    })
}

/// The `--offsets-out` file: one entry per marker, offsets in metres in the joint's frame.
#[derive(Debug, Clone, Serialize)]
#[serde(rename = "MarkerOffsets")]
pub struct OffsetsFile {
    pub skeleton: String,
    pub markers: Vec<OffsetEntry>,
}

#[derive(Debug, Clone, Serialize)]
pub struct OffsetEntry {
    pub sensor: String,
    pub joint: String,
    pub offset: (f64, f64, f64),
}

/// The offsets as RON text (see [`OffsetsFile`]).
pub fn offsets_to_ron(skeleton: &Skeleton, markers: &[Marker]) -> String {
    let file = OffsetsFile {
        skeleton: skeleton.name.clone(),
        markers: markers
            .iter()
            .map(|m| OffsetEntry {
                sensor: m.sensor.clone(),
                joint: skeleton.joint(m.joint).name.clone(),
                offset: m.offset_m.into(),
            })
            .collect(),
    };
    let cfg = ron::ser::PrettyConfig::new().depth_limit(2);
    ron::ser::to_string_pretty(&file, cfg).unwrap_or_default()
}

/// Per-frame marker RMS of a solved trial, accumulated frame by frame (for `primo run` and
/// `primo calibrate --trial`).
#[derive(Debug, Clone, Default)]
pub struct RmsStats {
    pub per_frame_m: Vec<f64>,
}

impl RmsStats {
    pub fn push(&mut self, rms_m: Option<f64>) {
        if let Some(r) = rms_m {
            self.per_frame_m.push(r);
        }
    }
    pub fn mean_m(&self) -> f64 {
        mean(&self.per_frame_m)
    }
    pub fn max_m(&self) -> f64 {
        self.per_frame_m.iter().copied().fold(0.0, f64::max)
    }
}
