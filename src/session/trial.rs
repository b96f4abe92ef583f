//! A calibrated session run over a whole trial, and the marker RMS of its postures: how `primo
//! calibrate --trial` and `primo run` with a calibration measure a calibration's effect. These drive
//! a [`Session`], so they live with the session rather than in [`crate::calibrate`], which the
//! session itself uses.

use super::run_loop::{self, LoopObserver, LoopOptions};
use super::Session;
use crate::calibrate::{self, CalibrationResult, Marker, RmsStats};
use crate::devices::replay::ReplayDevice;
use crate::frame::SensorFrame;
use crate::kinematics::{forward_kinematics, FkBuffer};
use crate::recordings::Recording;
use anyhow::Context;
use std::path::Path;
use std::sync::Arc;

/// What [`run_trial`] measured over its time window.
pub struct TrialStats {
    pub rms: RmsStats,
    /// Frames solved per second in the window (session loop only).
    pub fps: f64,
    pub first_s: f64,
    pub last_s: f64,
}

/// Runs a calibrated session over a whole trial (so the window's first frame is warm-started as in
/// a normal run), measuring the per-frame RMS of `counted` and the time per frame inside `window`
/// (seconds, inclusive, with half a frame of slack for the times' rounding). The root is aligned to
/// the first frame's markers before it is solved (`calibrate::fit_root`).
pub fn run_trial(
    session: &mut Session,
    trial: &Recording,
    markers: &[Marker],
    counted: &[Marker],
    window: (f64, f64),
    csv: Option<&Path>,
) -> anyhow::Result<TrialStats> {
    let slack = if trial.rate_hz > 0.0 { 0.5 / trial.rate_hz } else { 1e-9 };
    let mut observer = TrialObserver {
        trial,
        markers,
        all_idx: calibrate::sensor_indices(trial, markers),
        counted: MarkerRms::new(session, counted, trial),
        window: (window.0 - slack, window.1 + slack),
        stats: RmsStats::default(),
        solve_us: 0.0,
        solved: 0,
        first_s: f64::NAN,
        last_s: f64::NAN,
        rows: String::from("frame,time_s,rms_m,markers\n"),
    };
    // A copy of the trial for the replay: the observer measures the postures against the caller's.
    let uri = format!("replay:{}", trial.metadata.get("file").map_or("trial", |s| s));
    let mut device = ReplayDevice::unpaced(&uri, Arc::new(trial.clone()));
    run_loop::run(session, &mut device, &LoopOptions::default(), &mut observer)
        .with_context(|| uri.trim_start_matches("replay:").to_string())?;
    let o = observer;
    if let Some(path) = csv {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        std::fs::write(path, &o.rows).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(TrialStats {
        rms: o.stats,
        fps: o.solved as f64 / (o.solve_us * 1e-6).max(1e-12),
        first_s: o.first_s,
        last_s: o.last_s,
    })
}

/// Aligns the root on the first frame and measures the frames inside the window.
struct TrialObserver<'a> {
    trial: &'a Recording,
    markers: &'a [Marker],
    all_idx: Vec<Option<usize>>,
    counted: MarkerRms<'a>,
    /// Seconds, inclusive, slack included.
    window: (f64, f64),
    stats: RmsStats,
    solve_us: f64,
    solved: usize,
    first_s: f64,
    last_s: f64,
    rows: String,
}

impl LoopObserver for TrialObserver<'_> {
    fn before_frame(&mut self, session: &mut Session, frame: &SensorFrame) -> anyhow::Result<()> {
        if frame.index == 0 {
            let measured = calibrate::measured(self.trial, 0, &self.all_idx);
            let skeleton = session.skeleton.clone();
            calibrate::fit_root(&skeleton, &mut session.posture, self.markers, &measured);
        }
        Ok(())
    }

    fn after_frame(&mut self, session: &mut Session, frame: &SensorFrame, process_us: f64) -> anyhow::Result<()> {
        let (f, t) = (frame.index as usize, frame.time_s);
        if t < self.window.0 || t > self.window.1 {
            return Ok(());
        }
        self.solve_us += process_us;
        self.solved += 1;
        if self.first_s.is_nan() {
            self.first_s = t;
        }
        self.last_s = t;
        let (rms, n) = self.counted.measure(session, self.trial, f);
        if let Some(r) = rms {
            self.rows.push_str(&format!("{f},{t:.6},{r:.6},{n}\n"));
        }
        self.stats.push(rms);
        Ok(())
    }
}

/// Applies a calibration to a new session and aligns its root to the trial's first frame; returns
/// the markers whose RMS `primo run` reports (empty without a calibration).
pub fn apply_for_run(
    session: &mut Session,
    calibration: Option<&CalibrationResult>,
    trial: &Recording,
) -> anyhow::Result<Vec<Marker>> {
    let Some(result) = calibration else { return Ok(Vec::new()) };
    session.apply_calibration(result)?;
    if trial.frame_count() > 0 {
        let measured = calibrate::measured(trial, 0, &calibrate::sensor_indices(trial, &result.markers));
        let skeleton = session.skeleton.clone();
        calibrate::fit_root(&skeleton, &mut session.posture, &result.markers, &measured);
    }
    Ok(result.markers.clone())
}

/// The RMS of some markers against a recording, frame by frame, with the sensor lookup done once
/// and one forward-kinematics buffer reused (it runs on every frame of a calibrated run).
pub struct MarkerRms<'a> {
    markers: &'a [Marker],
    indices: Vec<Option<usize>>,
    fk: FkBuffer,
}

impl<'a> MarkerRms<'a> {
    pub fn new(session: &Session, markers: &'a [Marker], recording: &Recording) -> Self {
        MarkerRms {
            markers,
            indices: calibrate::sensor_indices(recording, markers),
            fk: FkBuffer::new(&session.skeleton),
        }
    }

    /// The RMS of the session's posture against frame `f` of `recording` (`None` when no marker was
    /// seen, or past its end), and how many markers were seen.
    pub fn measure(&mut self, session: &Session, recording: &Recording, f: usize) -> (Option<f64>, usize) {
        if self.markers.is_empty() || f >= recording.frame_count() {
            return (None, 0);
        }
        forward_kinematics(&session.skeleton, &session.posture, &mut self.fk);
        let measured = calibrate::measured(recording, f, &self.indices);
        let seen = measured.iter().filter(|m| m.is_some()).count();
        (calibrate::marker_rms_m(&self.fk, self.markers, &measured), seen)
    }
}
