//! `primo run`: a recipe on a recording (offline or paced like a live device), to BVH, joint
//! positions, a JSON report and a summary table. With no arguments: the bundled clarinet recipe on the
//! bundled sample recording, outputs under `out/`.

use crate::devices::replay::ReplayDevice;
use crate::frame::SensorFrame;
use crate::recordings::{self, Recording};
use crate::script::Recipe;
use crate::session::batch::{self, BatchPart, BatchRun, Shard};
use crate::session::run_loop::{self, LoopEnd, LoopEvent, LoopObserver, LoopOptions};
use crate::session::{Mode, Session, SessionOptions};
use crate::sinks::{BvhSink, PositionsCsv, RecordSink, ReportJson, RunSummary, WriterThread};
use crate::skeleton::Skeleton;
use crate::solver::SolverMode;
use clap::Args;
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::Arc;

#[derive(Args, Debug, Clone)]
pub struct RunArgs {
    /// The recipe (.rhai or .lua). Default: scripts/clarinet.rhai.
    pub recipe: Option<PathBuf>,
    /// Recordings to process (.c3d, .trc, .csv); several make a batch (use --out-dir). Default: the
    /// bundled recordings/clarinet_synthetic.c3d.
    #[arg(long, num_args = 1..)]
    pub recording: Vec<PathBuf>,
    /// A live device instead of a recording: replay:FILE, serial:PATH?baud=..&protocol=fob|lines,
    /// osc://ADDR:PORT. Implies --online and --watch.
    #[arg(long, conflicts_with = "recording")]
    pub device: Option<String>,
    /// Stop a device session after this many seconds (default: until the stream ends or Ctrl-C).
    #[arg(long)]
    pub seconds: Option<f64>,
    /// Skeleton file (.ron, .bvh or .asf). Default: skeletons/humanoid.ron.
    #[arg(long)]
    pub skeleton: Option<PathBuf>,
    /// Metres per file unit for BVH/ASF skeletons and CSV recordings (m, cm, mm, in or a number).
    #[arg(long)]
    pub units: Option<String>,
    /// Joint name -> H-Anim name map (RON; or `alias = joint` lines) for the skeleton's names,
    /// applied before the built-in tables and the automatic mapping.
    #[arg(long)]
    pub aliases: Option<PathBuf>,
    /// The up axis of the recordings or the device (X, Y or Z), overriding what the file says or
    /// implies (C3D: POINT:Y_SCREEN; TRC: primo's `up=` field, else Y; CSV: `# up=`, else Z).
    #[arg(long, value_parser = super::parse_up_arg)]
    pub up: Option<crate::skeleton::UpAxis>,
    /// Solve every frame until converged, stable or the iteration cap (the default).
    #[arg(long, conflicts_with = "online")]
    pub offline: bool,
    /// Solve a fixed number of iterations per frame (1 unless --iterations), or a --budget-us.
    #[arg(long)]
    pub online: bool,
    /// Iteration cap per frame (offline, default 20) or iterations per frame (online, default 1).
    #[arg(long)]
    pub iterations: Option<usize>,
    /// Time budget per frame in microseconds (online).
    #[arg(long)]
    pub budget_us: Option<u64>,
    /// Solve every constraint on one level with weights (the classical IK baseline).
    #[arg(long)]
    pub baseline: bool,
    /// Sensor filter for every sensor, replacing the recipe's filter(...) rules: none, lowpass[:cutoff=HZ]
    /// (zero-phase, offline runs) or one_euro[:mincutoff=HZ,beta=B,dcutoff=HZ] (see docs/filters.md).
    #[arg(long, value_name = "KIND")]
    pub filter: Option<String>,
    /// A pose prior (primo prior build) for the recipe's prior(...) call; `humanoid`: the shipped
    /// prior of the default humanoid (see docs/prior.md).
    #[arg(long)]
    pub prior: Option<PathBuf>,
    /// Write the solved motion as BVH.
    #[arg(long)]
    pub bvh: Option<PathBuf>,
    /// Write joint positions as CSV (one row per frame, metres, the recording's frame).
    #[arg(long)]
    pub positions: Option<PathBuf>,
    /// Write the solved motion as glTF 2.0 (.glb: skeleton, skin, a box per segment, one animation;
    /// Y up, see docs/outputs.md), at the end of the run.
    #[arg(long)]
    pub gltf: Option<PathBuf>,
    /// Write the per-frame, per-constraint report as JSON.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Write one self-contained HTML page (summary tables, plots, stick-figure snapshots). Needs the
    /// report (written next to the page when --report is not given).
    #[arg(long)]
    pub html: Option<PathBuf>,
    /// Send the solved posture and the constraint errors over OSC to ADDR:PORT (see docs/osc.md).
    #[arg(long)]
    pub osc_out: Option<String>,
    /// Most OSC frames per second (default: every frame).
    #[arg(long)]
    pub osc_rate: Option<f64>,
    /// Watch the recipe and what it imports; reload on save, keeping the posture.
    #[arg(long)]
    pub watch: bool,
    /// Batch output folder: <stem>.bvh, <stem>_positions.csv and <stem>_report.json per recording.
    #[arg(long)]
    pub out_dir: Option<PathBuf>,
    /// Parallel jobs for a batch.
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Process only shard K of N of the batch (1-based, e.g. 2/8; or `slurm`, or `kubernetes/N`: the
    /// shard from the job array's index variable), dealt round-robin by sorted path; merge the
    /// shards' parts with `primo summary DIR` (docs/batch.md).
    #[arg(long)]
    pub shard: Option<String>,
    /// Process at most this many frames of each recording.
    #[arg(long)]
    pub frames: Option<usize>,
    /// Calibration trial (a static pose): marker offsets, and segment scales if the recipe's
    /// `calibrate(...)` asks for them, are fitted on it before the first frame (docs/calibration.md).
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// No progress bar.
    #[arg(long, short)]
    pub quiet: bool,
    /// Serve the browser viewer on a loopback ADDR:PORT (default 127.0.0.1:7420) while the session
    /// runs; a recording is then played at its own rate (see docs/viewer.md).
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = "127.0.0.1:7420")]
    pub view: Option<String>,
    /// Boxed: the viewer's options would make `RunArgs` much the largest command.
    #[command(flatten)]
    pub viewer: Box<super::view::ViewerArgs>,
}

/// Set by Ctrl-C: the frame loops stop at the next frame boundary and every output is completed.
static STOP: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

fn install_ctrl_c() {
    // A second Ctrl-C while finishing ends the process the usual way (the outputs are flushed at
    // least once a second, so they stay readable).
    let _ = ctrlc::set_handler(|| {
        if STOP.swap(true, std::sync::atomic::Ordering::SeqCst) {
            std::process::exit(130);
        }
    });
}

fn stopped() -> bool {
    STOP.load(std::sync::atomic::Ordering::SeqCst)
}

fn add_osc_sink(args: &RunArgs, session: &mut Session) -> anyhow::Result<()> {
    if let Some(target) = &args.osc_out {
        let config = crate::sinks::osc::OscOutConfig { rate_hz: args.osc_rate, ..Default::default() };
        session.add_sink(Box::new(crate::sinks::osc::OscOut::new(target, config)?));
        session.set_osc_target(target)?;
    }
    Ok(())
}

/// The BVH, positions, report and glTF files that were asked for, written on one writer thread
/// ([`WriterThread`]) while the next frames are solved.
fn add_file_sinks(
    session: &mut Session,
    skeleton: &Skeleton,
    rate_hz: f64,
    (bvh, positions, report): (Option<&Path>, Option<&Path>, Option<&Path>),
    gltf: Option<&Path>,
) -> anyhow::Result<()> {
    let mut sinks: Vec<Box<dyn RecordSink + Send>> = Vec::new();
    if let Some(p) = bvh {
        sinks.push(Box::new(BvhSink::create(p, skeleton, rate_hz)?));
    }
    if let Some(p) = positions {
        sinks.push(Box::new(PositionsCsv::create(p, skeleton, rate_hz)?));
    }
    if let Some(p) = report {
        sinks.push(Box::new(ReportJson::create(p, rate_hz)?.with_up(session.options.up)));
    }
    if let Some(p) = gltf {
        // In the session's world (its up axis turned to glTF's +Y).
        sinks.push(Box::new(crate::sinks::gltf::GltfSink::create(p, skeleton, rate_hz, session.options.up)?));
    }
    if !sinks.is_empty() {
        session.add_sink(Box::new(WriterThread::spawn(sinks, Some(session.options.up))?));
    }
    Ok(())
}

/// Everything resolved from the arguments for one recording.
struct Job {
    recording: PathBuf,
    html: Option<PathBuf>,
    bvh: Option<PathBuf>,
    positions: Option<PathBuf>,
    report: Option<PathBuf>,
}

pub fn run(mut args: RunArgs) -> anyhow::Result<()> {
    install_ctrl_c();
    filter_arg(args.filter.as_deref())?;
    if args.device.is_none() && args.recording.is_empty() {
        if let Some(recipe) = &args.recipe {
            if let Some(uri) = declared_device(recipe, &args)? {
                eprintln!(
                    "{}: using the recipe's device {uri} (--recording or --device overrides it)",
                    recipe.display()
                );
                args.device = Some(uri);
            }
        }
    }
    if args.device.is_some() {
        return run_device(args);
    }
    let project = super::project_dir();
    let defaults = args.recipe.is_none() && args.recording.is_empty();
    let recipe_path = args.recipe.clone().unwrap_or_else(|| project.join("scripts/clarinet.rhai"));
    if args.recording.is_empty() {
        args.recording.push(project.join("recordings/clarinet_synthetic.c3d"));
    }
    if defaults && args.bvh.is_none() && args.positions.is_none() && args.report.is_none() && args.out_dir.is_none() {
        args.bvh = Some(PathBuf::from("out/clarinet.bvh"));
        args.positions = Some(PathBuf::from("out/clarinet_positions.csv"));
        args.report = Some(PathBuf::from("out/clarinet_report.json"));
    }
    let units = super::parse_units_arg(args.units.as_deref())?;
    let skeleton = super::load_skeleton_with_aliases(args.skeleton.as_deref(), units, args.aliases.as_deref())?;

    let shard = args
        .shard
        .as_deref()
        .map(|s| Shard::parse(s, |v| std::env::var(v).ok()))
        .transpose()
        .map_err(anyhow::Error::msg)?;
    let batch_recordings = batch::assign(&args.recording, None).map_err(anyhow::Error::msg)?.len();
    let recordings = batch::assign(&args.recording, shard).map_err(anyhow::Error::msg)?;
    if let Some(s) = shard {
        eprintln!("shard {}/{}: {} of {batch_recordings} recording(s)", s.k, s.n, recordings.len());
    }
    let batch = recordings.len() > 1 || args.out_dir.is_some();
    if batch && args.view.is_some() {
        anyhow::bail!("--view shows one recording at a time (not a batch)");
    }
    if batch && (args.bvh.is_some() || args.positions.is_some() || args.report.is_some() || args.gltf.is_some()) {
        anyhow::bail!("with several recordings use --out-dir DIR instead of --bvh/--positions/--report/--gltf");
    }
    let jobs: Vec<Job> = recordings
        .iter()
        .map(|r| {
            if let Some(dir) = &args.out_dir {
                let stem = batch::output_stem(r);
                Job {
                    recording: r.clone(),
                    html: args.html.as_ref().map(|_| dir.join(format!("{stem}.html"))),
                    bvh: Some(dir.join(format!("{stem}.bvh"))),
                    positions: Some(dir.join(format!("{stem}_positions.csv"))),
                    report: Some(dir.join(format!("{stem}_report.json"))),
                }
            } else {
                Job {
                    recording: r.clone(),
                    html: args.html.clone(),
                    bvh: args.bvh.clone(),
                    positions: args.positions.clone(),
                    report: match (&args.report, &args.html) {
                        (None, Some(h)) => Some(h.with_extension("report.json")),
                        (r, _) => r.clone(),
                    },
                }
            }
        })
        .collect();
    let mode = if args.online || args.budget_us.is_some() {
        Mode::Online { iterations: args.iterations.unwrap_or(1), budget_us: args.budget_us }
    } else {
        Mode::Offline { iterations: args.iterations.unwrap_or(20) }
    };
    let search_dirs = vec![project.join("scripts")];
    let progress = !args.quiet && !batch;
    // Read once for the whole batch (a prior file is megabytes; its errors name it, not a recording).
    let prior = prior_arg(args.prior.as_deref())?;
    let run_one = |job: &Job| -> anyhow::Result<RunOutcome> {
        run_recording(&args, &skeleton, &recipe_path, &search_dirs, (mode, prior.as_ref()), job, progress)
    };
    let mut failed = 0;
    let mut part = BatchPart::new(shard, &recipe_path, batch_recordings);
    let mut report = |job: &Job, result: anyhow::Result<RunOutcome>| match result {
        Ok((summary, seconds, notes, viewer)) => {
            print_summary(&job.recording, &summary, seconds, &notes);
            part.runs.push(BatchRun { recording: job.recording.clone(), error: None, seconds, summary });
            // The summary first, then the viewer keeps showing the last frame until Ctrl-C.
            super::view::linger(viewer, stopped);
        }
        Err(e) => {
            failed += 1;
            // Reader errors name the recording themselves; others get its name in front.
            let (name, message) = (job.recording.display().to_string(), format!("{e:#}"));
            let message = if message.starts_with(&name) { message } else { format!("{name}: {message}") };
            eprintln!("error: {message}");
            part.runs.push(BatchRun {
                recording: job.recording.clone(),
                error: Some(message),
                seconds: 0.0,
                summary: RunSummary::default(),
            });
        }
    };
    if jobs.len() <= 1 || args.jobs <= 1 {
        // One at a time, each summary as soon as its recording is done.
        for job in &jobs {
            report(job, run_one(job));
        }
    } else {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(args.jobs).build()?;
        let results: Vec<_> = pool.install(|| jobs.par_iter().map(|j| (j, run_one(j))).collect());
        for (job, result) in results {
            report(job, result);
        }
    }
    if let Some(dir) = &args.out_dir {
        let path = part.write(dir)?;
        if shard.is_none() {
            // Merged from the file, as the shards of a sharded batch are, so both give the same figures.
            let merged = batch::merge(&[(path.clone(), BatchPart::read(&path)?)])?;
            let summary = dir.join("summary.json");
            batch::write_json_atomically(&summary, &merged)?;
            eprintln!("batch summary: {}", summary.display());
        } else {
            eprintln!(
                "batch part: {} (merge every shard's part with: primo summary {})",
                path.display(),
                dir.display()
            );
        }
    }
    if failed > 0 {
        anyhow::bail!("{failed} of {} recording(s) failed", jobs.len());
    }
    Ok(())
}

/// The first device the recipe declares with `device(uri)`. A relative file in a `replay:` URI is
/// taken relative to the recipe's folder when it is not found from the current one, so a recipe and
/// its recording can be shared as one folder.
fn declared_device(recipe_path: &Path, args: &RunArgs) -> anyhow::Result<Option<String>> {
    let units = super::parse_units_arg(args.units.as_deref())?;
    let skeleton = super::load_skeleton_with_aliases(args.skeleton.as_deref(), units, args.aliases.as_deref())?;
    let recipe = Recipe::load(recipe_path, &skeleton, &[super::project_dir().join("scripts")])?;
    let Some(uri) = recipe.declared_devices().first().cloned() else {
        return Ok(None);
    };
    if let Some(rest) = uri.strip_prefix("replay:") {
        let (file, query) = rest.split_once('?').map_or((rest, None), |(f, q)| (f, Some(q)));
        let path = Path::new(file);
        if path.is_relative() && !path.exists() {
            if let Some(dir) = recipe_path.parent() {
                let beside = dir.join(path);
                if beside.exists() {
                    let query = query.map(|q| format!("?{q}")).unwrap_or_default();
                    return Ok(Some(format!("replay:{}{query}", beside.display())));
                }
            }
        }
    }
    Ok(Some(uri))
}

/// `--filter KIND[:name=value,...]` as one rule for every sensor.
pub fn filter_arg(text: Option<&str>) -> anyhow::Result<Option<crate::filter::FilterConfig>> {
    text.map(|t| crate::filter::FilterSpec::parse(t).map(crate::filter::FilterConfig::all).map_err(anyhow::Error::from))
        .transpose()
}

/// What one recording's run gives: the summary, wall time, notes (recipe errors, missing sensors) and
/// the viewer that was serving it, if any.
type RunOutcome = (RunSummary, f64, Vec<String>, Option<crate::viewer::ViewerServer>);

/// Solves one recording; returns the summary, wall time and notes (recipe errors, missing sensors).
fn run_recording(
    args: &RunArgs,
    skeleton: &Skeleton,
    recipe_path: &Path,
    search_dirs: &[PathBuf],
    (mode, prior): (Mode, Option<&Arc<crate::prior::PriorData>>),
    job: &Job,
    progress: bool,
) -> anyhow::Result<RunOutcome> {
    let units = super::parse_units_arg(args.units.as_deref())?;
    let mut recording = recordings::read_markers(&job.recording, units)?;
    if let Some(up) = args.up {
        recording.up = up;
    }
    // What the reader repaired or refused (implausible coordinates, short rows) is said once here.
    for warning in recording.metadata.get("warnings").map_or("", String::as_str).lines() {
        eprintln!("warning: {}: {warning}", job.recording.display());
    }
    let mut recipe = Recipe::load(recipe_path, skeleton, search_dirs)?;
    let calibration = super::calibrate::for_run(
        args.calibration.as_deref(),
        skeleton,
        &mut recipe,
        recipe_path,
        &recording,
        &job.recording,
        units,
    )?;
    let options = SessionOptions {
        mode,
        up: recording.up,
        watch: args.watch,
        solver_mode: if args.baseline { SolverMode::Baseline } else { SolverMode::Prioritized },
        filter: filter_arg(args.filter.as_deref())?,
        ..SessionOptions::default()
    };
    let mut session = Session::new(skeleton.clone(), recipe, options)?;
    if let Some(prior) = prior {
        session.set_prior(prior.clone())?;
    }
    if matches!(mode, Mode::Offline { .. }) {
        // The zero-phase low-pass needs the whole recording, so it runs here, before the first frame.
        let filtered = session.filter_config().apply_offline(&mut recording);
        if filtered > 0 {
            eprintln!("filter: {} on {filtered} sensor(s)", session.filter_config().describe());
        }
    }
    let rms_markers = super::calibrate::apply_for_run(&mut session, calibration.as_ref(), &recording)?;
    let skeleton = &session.skeleton.clone();
    let rate = if recording.rate_hz > 0.0 { recording.rate_hz } else { 100.0 };
    let files = (job.bvh.as_deref(), job.positions.as_deref(), job.report.as_deref());
    add_file_sinks(&mut session, skeleton, rate, files, args.gltf.as_deref())?;
    add_osc_sink(args, &mut session)?;
    let viewer = super::view::start_live(
        args.view.as_deref(),
        &args.viewer,
        &mut session,
        rate,
        &job.recording.display().to_string(),
    )?;
    let frames = args.frames.map_or(recording.frame_count(), |f| f.min(recording.frame_count()));
    let bar = progress.then(|| {
        let bar = indicatif::ProgressBar::new(frames as u64);
        bar.set_style(
            indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} frames  {per_sec}  eta {eta}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        bar
    });
    let recording = Arc::new(recording);
    let uri = format!("replay:{}", job.recording.display());
    // Offline the recording is replayed without pacing; under the viewer at its own rate, so the
    // browser shows the motion as it was performed.
    let mut device = match &viewer {
        Some(_) => {
            let mut d = ReplayDevice::shared(&uri, recording.clone(), 1.0, false)?;
            d.set_spin(std::time::Duration::ZERO);
            d
        }
        None => ReplayDevice::unpaced(&uri, recording.clone()),
    };
    let mut observer = CliObserver {
        bar,
        live: false,
        calibration: (!rms_markers.is_empty())
            .then(|| (crate::session::trial::MarkerRms::new(&session, &rms_markers, &recording), &*recording)),
        marker_rms: crate::calibrate::RmsStats::default(),
    };
    let options = LoopOptions { max_frames: Some(frames as u64), ..LoopOptions::default() };
    let outcome = run_loop::run(&mut session, &mut device, &options, &mut observer)?;
    if let Some(bar) = observer.bar.take() {
        bar.finish_and_clear();
    }
    if outcome.end == LoopEnd::Stopped {
        eprintln!("stopped by Ctrl-C at frame {}; completing the outputs", outcome.frames);
    }
    let marker_rms = observer.marker_rms;
    session.finish()?;
    let seconds = outcome.seconds;
    let mut notes: Vec<String> = session.sinks().flat_map(|s| s.outputs()).collect();
    if let (Some(html), Some(report_path)) = (&job.html, &job.report) {
        let report = crate::plot::Report::from_path(report_path)?;
        // The BVH's postures go with the skeleton read from it (its joints have three rotations
        // each, not the run skeleton's degrees of freedom).
        let motion = match &job.bvh {
            Some(bvh) => {
                let mut clip = recordings::bvh::read_bvh(bvh, 1.0)?;
                clip.skeleton.up = skeleton.up;
                Some(clip)
            }
            None => None,
        };
        crate::plot::html_report(&report, motion.as_ref().map(|c| (&c.skeleton, c.postures.as_slice())), html)?;
        notes.push(format!("HTML report      {}", html.display()));
    }
    if !marker_rms.per_frame_m.is_empty() {
        notes.push(format!(
            "marker RMS per frame (calibrated markers): mean {:.2} mm, max {:.2} mm over {} frames",
            marker_rms.mean_m() * 1000.0,
            marker_rms.max_m() * 1000.0,
            marker_rms.per_frame_m.len()
        ));
    }
    for m in session.recipe.current().missing_frames() {
        if m.frames > 0 {
            notes.push(format!(
                "constraint {} ({}): sensor '{}' missing on {} frame(s)",
                m.name.as_deref().unwrap_or(&m.label),
                m.id,
                m.sensor,
                m.frames
            ));
        }
    }
    if !session.errors.is_empty() {
        notes.push(format!(
            "{} recipe error(s); last: {}",
            session.errors.len(),
            session.errors.last().cloned().unwrap_or_default()
        ));
    }
    Ok((session.summary.clone(), seconds, notes, viewer))
}

fn print_summary(recording: &Path, s: &RunSummary, seconds: f64, notes: &[String]) {
    println!("{}", recording.display());
    println!(
        "  {} frames in {:.2} s ({:.0} frames per second), iterations mean {:.2} max {}, solve {:.0} us per frame",
        s.frames,
        seconds,
        s.frames as f64 / seconds.max(1e-9),
        s.iterations_mean,
        s.iterations_max,
        s.solve_time_us_mean
    );
    println!("  {:>6} {:>14} {:>14} {:>12}", "level", "residual mean", "residual max", "within tol");
    for l in &s.levels {
        println!(
            "  {:>6} {:>14.6} {:>14.6} {:>11.1}%",
            l.priority,
            l.residual_mean,
            l.residual_max,
            100.0 * l.within_tolerance_share
        );
    }
    let statuses: Vec<String> = s.status_counts.iter().map(|(k, v)| format!("{k} {v}")).collect();
    println!("  status: {}; frames with a joint at a limit: {}", statuses.join(", "), s.clamped_frames);
    for n in notes {
        println!("  {n}");
    }
}

/// The online loop: one frame per arriving sample set, solved within the budget, hot reload on.
/// Prints a one-line status every second on stderr and a latency summary at the end.
fn run_device(args: RunArgs) -> anyhow::Result<()> {
    let project = super::project_dir();
    let uri = args.device.clone().unwrap_or_default();
    let recipe_path = args.recipe.clone().unwrap_or_else(|| project.join("scripts/clarinet.rhai"));
    let units = super::parse_units_arg(args.units.as_deref())?;
    let skeleton = super::load_skeleton_with_aliases(args.skeleton.as_deref(), units, args.aliases.as_deref())?;
    let options = crate::devices::DeviceOptions { file_units_m: units, ..Default::default() };
    let mut device = crate::devices::open(&uri, &options)?;
    let recipe = Recipe::load(&recipe_path, &skeleton, &[project.join("scripts")])?;
    let mode = Mode::Online { iterations: args.iterations.unwrap_or(1), budget_us: args.budget_us };
    let session_options = SessionOptions {
        mode,
        up: args.up.unwrap_or(SessionOptions::default().up),
        watch: true,
        solver_mode: if args.baseline { SolverMode::Baseline } else { SolverMode::Prioritized },
        filter: filter_arg(args.filter.as_deref())?,
        ..SessionOptions::default()
    };
    let mut session = Session::new(skeleton.clone(), recipe, session_options)?;
    if let Some(prior) = prior_arg(args.prior.as_deref())? {
        session.set_prior(prior)?;
    }
    // A live stream has no declared rate; 100 Hz sets the BVH frame time and the flush interval.
    let files = (args.bvh.as_deref(), args.positions.as_deref(), args.report.as_deref());
    add_file_sinks(&mut session, &skeleton, 100.0, files, args.gltf.as_deref())?;
    add_osc_sink(&args, &mut session)?;
    let viewer = super::view::start_live(args.view.as_deref(), &args.viewer, &mut session, 0.0, &uri)?;
    eprintln!("{}: {}", uri, device.describe());
    let mut observer = CliObserver { bar: None, live: !args.quiet, calibration: None, marker_rms: Default::default() };
    let options = LoopOptions {
        max_seconds: args.seconds,
        status_every: (!args.quiet).then_some(std::time::Duration::from_secs(1)),
        // Half the frame period for a callback leaves the other half to the solve.
        callback_budget_share: Some(0.5),
        ..LoopOptions::default()
    };
    let outcome = run_loop::run(&mut session, device.as_mut(), &options, &mut observer)?;
    session.finish()?;
    super::view::linger(viewer, stopped);
    let (stats, seconds, late) = (outcome.device, outcome.seconds, outcome.late_frames);
    let latencies = &outcome.latency;
    let n = latencies.count() as usize;
    let p50 = latencies.percentile(0.5);
    let p99 = latencies.percentile(0.99);
    let max = latencies.max_us;
    println!();
    print_summary(
        Path::new(&uri),
        &session.summary,
        seconds,
        &session.sinks().flat_map(|s| s.outputs()).collect::<Vec<_>>(),
    );
    println!("  latency arrival to posture out: p50 {p50:.0} us, p99 {p99:.0} us, max {max:.0} us over {n} frames");
    let st = &session.stages;
    let per = |us: f64| us / (n.max(1) as f64);
    println!(
        "  per frame: acquire {:.0} us, reload check {:.0} us, recipe {:.0} us, solve {:.0} us, sinks {:.0} us; {late} frame(s) late (posture out more than one mean frame interval after arrival{})",
        per(st.acquire_us),
        per(st.reload_us),
        per(st.recipe_us),
        per(st.solve_us),
        per(st.sinks_us),
        outcome.period_s.map(|p| format!(", {:.2} ms", p * 1e3)).unwrap_or_default()
    );
    if session.osc_sent() > 0 || session.osc_unsent > 0 {
        println!("  osc_send: {} message(s) sent, {} without a target", session.osc_sent(), session.osc_unsent);
    }
    println!(
        "  device: {} frames, {} bytes, {} dropped bytes, {} resyncs, {} bad records, {} dropped frames",
        stats.frames, stats.bytes, stats.dropped_bytes, stats.resyncs, stats.bad_records, stats.dropped_frames
    );
    Ok(())
}

/// What `primo run` does around each frame: the progress bar, the calibrated markers' RMS, and
/// printing what the session says (on a live run after the status line's carriage return).
struct CliObserver<'a> {
    bar: Option<indicatif::ProgressBar>,
    live: bool,
    /// The calibrated markers' RMS and the recording they are measured on.
    calibration: Option<(crate::session::trial::MarkerRms<'a>, &'a Recording)>,
    marker_rms: crate::calibrate::RmsStats,
}

impl LoopObserver for CliObserver<'_> {
    fn after_frame(&mut self, session: &mut Session, frame: &SensorFrame, _process_us: f64) -> anyhow::Result<()> {
        if let Some((rms, recording)) = &mut self.calibration {
            self.marker_rms.push(rms.measure(session, recording, frame.index as usize).0);
        }
        if let Some(bar) = &self.bar {
            if frame.index % 16 == 0 {
                bar.set_position(frame.index);
            }
        }
        Ok(())
    }
    fn event(&mut self, frame: u64, event: LoopEvent<'_>) {
        let lead = if self.live { "\n" } else { "" };
        match event {
            LoopEvent::RecipeError(e) => eprintln!("{lead}recipe error (frame {frame}): {e}"),
            LoopEvent::Message(m) => eprintln!("{lead}frame {frame}: {m}"),
            LoopEvent::Log(l) => eprintln!("{lead}recipe: {l}"),
        }
    }
    fn status(&mut self, line: &str) {
        eprint!("\r{line}   ");
    }
    fn should_stop(&self) -> bool {
        stopped()
    }
}

/// Reads `--prior FILE`; `humanoid` names the shipped prior of the default humanoid
/// (`priors/humanoid.prior`, see docs/prior.md).
pub fn prior_arg(path: Option<&Path>) -> anyhow::Result<Option<std::sync::Arc<crate::prior::PriorData>>> {
    path.map(|p| {
        let p = if p == Path::new("humanoid") && !p.exists() {
            super::project_dir().join("priors/humanoid.prior")
        } else {
            p.to_path_buf()
        };
        Ok(std::sync::Arc::new(crate::prior::PriorData::load(&p)?))
    })
    .transpose()
}
