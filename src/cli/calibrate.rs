//! `primo calibrate`: marker offsets and segment scales from a calibration trial, written as a
//! subject skeleton (and optionally the offsets); with `--trial`, the recipe is then run on a motion
//! trial with the calibrated model and its marker RMS per frame and frames per second are printed.

pub use crate::session::trial::{apply_for_run, run_trial};

use crate::calibrate::{self, CalibrationOptions, CalibrationResult, Marker};
use crate::recordings::{self, Recording};
use crate::script::Recipe;
use crate::session::{Mode, Session, SessionOptions};
use crate::skeleton::Skeleton;
use anyhow::Context;
use clap::Args;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Args, Debug, Clone)]
pub struct CalibrateArgs {
    /// Skeleton file (.ron, .bvh or .asf). Default: skeletons/humanoid.ron.
    #[arg(long)]
    pub skeleton: Option<PathBuf>,
    /// The calibration trial (.c3d, .trc, .csv): a static pose, or a trial whose frames --frames picks.
    #[arg(long)]
    pub recording: PathBuf,
    /// The recipe whose sensor-bound position constraints are the markers (offsets as initial guesses,
    /// weights as marker weights).
    #[arg(long)]
    pub recipe: PathBuf,
    /// Write the subject skeleton (RON) here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Calibration frames FIRST..LAST (0-based, inclusive). Default: every frame.
    #[arg(long)]
    pub frames: Option<String>,
    /// Use at most this many frames of the range, evenly spaced.
    #[arg(long, default_value_t = 10)]
    pub max_frames: usize,
    /// Write the calibrated marker offsets (RON: sensor, joint, offset in metres) here.
    #[arg(long)]
    pub offsets_out: Option<PathBuf>,
    /// Fit marker offsets only, keeping the segment lengths.
    #[arg(long)]
    pub no_scale: bool,
    /// Most rounds of posture, scales and offsets.
    #[arg(long, default_value_t = 6)]
    pub rounds: usize,
    /// Weight of the initial offsets in the offset average, as a fraction of the data.
    #[arg(long)]
    pub offset_prior: Option<f64>,
    /// Regulariser of the scale fit, m^2 per frame (pulls each segment towards the mean scale).
    #[arg(long)]
    pub scale_regularisation: Option<f64>,
    /// The subject's body mass: the scaled segment masses are renormalised to it.
    #[arg(long)]
    pub mass: Option<f64>,
    /// Metres per file unit for BVH/ASF skeletons and CSV recordings.
    #[arg(long)]
    pub units: Option<String>,
    /// Joint name -> H-Anim name map (RON; or `alias = joint` lines) for the skeleton's names,
    /// applied before the built-in tables and the automatic mapping.
    #[arg(long)]
    pub aliases: Option<PathBuf>,
    /// The up axis of the calibration recording and the trial (X, Y or Z), overriding what their files
    /// say or imply.
    #[arg(long, value_parser = super::parse_up_arg)]
    pub up: Option<crate::skeleton::UpAxis>,
    /// After calibrating, run the recipe on this motion trial with the calibrated model and print its
    /// marker RMS per frame and frames per second.
    #[arg(long)]
    pub trial: Option<PathBuf>,
    /// Time window of the trial for the figures, seconds: A..B (default: the whole trial).
    #[arg(long)]
    pub trial_time: Option<String>,
    /// Count only these markers (comma-separated sensor names) in the trial's RMS, for example the
    /// marker set of another tool's reference result. Default: every marker of the recipe.
    #[arg(long)]
    pub rms_markers: Option<String>,
    /// Iteration cap per frame of the trial (offline).
    #[arg(long, default_value_t = 20)]
    pub iterations: usize,
    /// Write the trial's per-frame RMS as CSV (frame,time_s,rms_m,markers).
    #[arg(long)]
    pub rms_csv: Option<PathBuf>,
}

/// Parses `A..B` (inclusive) into two numbers.
pub fn parse_range<T: std::str::FromStr + PartialOrd + Copy>(text: &str, what: &str) -> anyhow::Result<(T, T)> {
    let bad = || anyhow::anyhow!("{what} '{text}': use A..B with A <= B, for example 0..50");
    let (a, b) = text.split_once("..").ok_or_else(bad)?;
    let a: T = a.trim().parse().map_err(|_| bad())?;
    let b: T = b.trim().parse().map_err(|_| bad())?;
    if a > b {
        return Err(bad());
    }
    Ok((a, b))
}

/// Calibrates the markers of a loaded recipe on frames of a recording; errors name the file.
pub fn calibrate_recipe(
    skeleton: &Skeleton,
    recipe: &mut Recipe,
    recording: &Recording,
    recording_path: &Path,
    options: &CalibrationOptions,
) -> anyhow::Result<CalibrationResult> {
    let markers = calibrate::markers_from_recipe(recipe, skeleton);
    calibrate::calibrate(skeleton, recording, &markers, options)
        .with_context(|| format!("calibrating on {}", recording_path.display()))
}

pub fn run(args: CalibrateArgs) -> anyhow::Result<()> {
    let project = super::project_dir();
    let units = super::parse_units_arg(args.units.as_deref())?;
    let skeleton = super::load_skeleton_with_aliases(args.skeleton.as_deref(), units, args.aliases.as_deref())?;
    let mut recording = recordings::read_markers(&args.recording, units)?;
    if let Some(up) = args.up {
        recording.up = up;
    }
    let search_dirs = vec![project.join("scripts")];
    let mut recipe = Recipe::load(&args.recipe, &skeleton, &search_dirs)?;
    let frames = match &args.frames {
        Some(f) => Some(parse_range::<usize>(f, "--frames")?),
        None => None,
    };
    let options = CalibrationOptions {
        frames,
        max_frames: args.max_frames,
        scale: !args.no_scale,
        rounds: args.rounds,
        subject_mass_kg: args.mass,
        offset_prior: args.offset_prior.unwrap_or(CalibrationOptions::default().offset_prior),
        scale_regularisation_m2: args
            .scale_regularisation
            .unwrap_or(CalibrationOptions::default().scale_regularisation_m2),
        ..CalibrationOptions::default()
    };
    let start = Instant::now();
    let result = calibrate_recipe(&skeleton, &mut recipe, &recording, &args.recording, &options)?;
    let seconds = start.elapsed().as_secs_f64();
    print_result(&args.recording, &result, seconds);
    if let Some(out) = &args.out {
        let mut text = crate::skeleton::file::skeleton_to_ron(&result.skeleton);
        text.insert_str(
            0,
            &format!(
                "// Subject skeleton from `primo calibrate` on {} (recipe {}); see docs/calibration.md.\n",
                args.recording.display(),
                args.recipe.display()
            ),
        );
        write_file(out, &text)?;
        println!("wrote {}", out.display());
    }
    if let Some(out) = &args.offsets_out {
        write_file(out, &calibrate::offsets_to_ron(&result.skeleton, &result.markers))?;
        println!("wrote {}", out.display());
    }
    if let Some(trial) = &args.trial {
        evaluate_trial(&args, &skeleton, &result, trial, units)?;
    }
    Ok(())
}

fn write_file(path: &Path, text: &str) -> anyhow::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// Prints the scales, the rounds and the RMS before and after.
pub fn print_result(recording: &Path, r: &CalibrationResult, seconds: f64) {
    println!(
        "calibration on {}: {} frame(s) ({}), {} markers, {:.2} s",
        recording.display(),
        r.frames.len(),
        r.frames.iter().map(|f| f.to_string()).collect::<Vec<_>>().join(" "),
        r.markers.len(),
        seconds
    );
    if !r.unseen.is_empty() {
        println!("  not in any calibration frame (offsets kept): {}", r.unseen.join(", "));
    }
    if !r.scales.is_empty() {
        println!("  {:<24} {:>8}", "segment (joint)", "scale");
        for s in &r.scales {
            println!("  {:<24} {:>8.4}", s.joint, s.scale);
        }
    }
    for (i, round) in r.rounds.iter().enumerate() {
        println!("  step {i:>2}: marker RMS {:>7.2} mm  ({})", round.rms_m * 1000.0, round.what);
    }
    println!(
        "  marker RMS, mean over the calibration frames: before {:.2} mm, after {:.2} mm",
        r.rms_before_m * 1000.0,
        r.rms_after_m * 1000.0
    );
}

/// The markers whose RMS counts (all, or those named).
fn rms_subset(markers: &[Marker], names: Option<&str>) -> anyhow::Result<Vec<Marker>> {
    let Some(names) = names else { return Ok(markers.to_vec()) };
    let mut out = Vec::new();
    for name in names.split(',').map(str::trim).filter(|n| !n.is_empty()) {
        let found: Vec<&Marker> = markers.iter().filter(|m| m.sensor.eq_ignore_ascii_case(name)).collect();
        if found.is_empty() {
            anyhow::bail!("--rms-markers: '{name}' is not a marker of the recipe");
        }
        out.extend(found.into_iter().cloned());
    }
    Ok(out)
}

/// Runs the recipe on the trial with the calibrated model; prints the RMS per frame (mean, max) and
/// the frames per second of the session loop over the window.
fn evaluate_trial(
    args: &CalibrateArgs,
    skeleton: &Skeleton,
    result: &CalibrationResult,
    trial_path: &Path,
    units: Option<f64>,
) -> anyhow::Result<()> {
    let project = super::project_dir();
    let mut trial = recordings::read_markers(trial_path, units)?;
    if let Some(up) = args.up {
        trial.up = up;
    }
    let recipe = Recipe::load(&args.recipe, skeleton, &[project.join("scripts")])?;
    let options = SessionOptions {
        mode: Mode::Offline { iterations: args.iterations },
        up: trial.up,
        ..SessionOptions::default()
    };
    let mut session = Session::new(result.skeleton.clone(), recipe, options)?;
    session.apply_calibration(result)?;
    let counted = rms_subset(&result.markers, args.rms_markers.as_deref())?;
    let window = match &args.trial_time {
        Some(t) => parse_range::<f64>(t, "--trial-time")?,
        None => (0.0, f64::INFINITY),
    };
    let stats = run_trial(&mut session, &trial, &result.markers, &counted, window, args.rms_csv.as_deref())?;
    println!(
        "trial {} ({:.3}..{:.3} s, {} frames, {} markers counted): marker RMS per frame mean {:.2} mm, max {:.2} mm; {:.0} frames per second",
        trial_path.display(),
        stats.first_s,
        stats.last_s,
        stats.rms.per_frame_m.len(),
        counted.len(),
        stats.rms.mean_m() * 1000.0,
        stats.rms.max_m() * 1000.0,
        stats.fps
    );
    for e in session.errors.iter().take(5) {
        eprintln!("recipe error: {e}");
    }
    Ok(())
}

/// `primo run`'s calibration: when the recipe calls `calibrate(...)` or `--calibration FILE` is
/// given, calibrates the recipe's markers before the first frame, from the calibration trial
/// (`--calibration`, else the recipe's `recording` relative to its folder, else the trial itself:
/// the request's frames, by default its first second). Prints one line; `None` without a request.
pub fn for_run(
    calibration_file: Option<&Path>,
    skeleton: &Skeleton,
    recipe: &mut Recipe,
    recipe_path: &Path,
    trial: &Recording,
    trial_path: &Path,
    units: Option<f64>,
) -> anyhow::Result<Option<CalibrationResult>> {
    let request = match (recipe.calibration_request(), calibration_file) {
        (Some(r), _) => r.clone(),
        (None, Some(_)) => crate::script::RecipeCalibration::default(),
        (None, None) => return Ok(None),
    };
    let beside_recipe =
        request.recording.as_ref().map(|r| recipe_path.parent().map_or_else(|| PathBuf::from(r), |d| d.join(r)));
    let source = calibration_file.map(Path::to_path_buf).or(beside_recipe);
    let own;
    let (recording, path): (&Recording, PathBuf) = match &source {
        Some(p) => {
            own = recordings::read_markers(p, units)?;
            (&own, p.clone())
        }
        None => (trial, trial_path.to_path_buf()),
    };
    let frames = match (request.frames, &source) {
        (Some(f), _) => Some(f),
        (None, Some(_)) => None,
        (None, None) => {
            let second = if trial.rate_hz > 0.0 { trial.rate_hz.round() as usize } else { 30 };
            Some((0, second.clamp(1, trial.frame_count().max(1)) - 1))
        }
    };
    let options = CalibrationOptions {
        frames,
        scale: request.scale,
        offsets: request.offsets,
        rounds: request.rounds.unwrap_or(CalibrationOptions::default().rounds),
        ..CalibrationOptions::default()
    };
    let result = calibrate_recipe(skeleton, recipe, recording, &path, &options)?;
    eprintln!(
        "calibrated on {} ({} frame(s), {} markers{}): marker RMS {:.2} mm -> {:.2} mm",
        path.display(),
        result.frames.len(),
        result.markers.len(),
        if options.scale { ", segment scales" } else { "" },
        result.rms_before_m * 1000.0,
        result.rms_after_m * 1000.0
    );
    Ok(Some(result))
}
