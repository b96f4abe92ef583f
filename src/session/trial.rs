//! A calibrated session run over a whole trial, and the marker RMS of its postures: how `primo
//! calibrate --trial` and `primo run` with a calibration measure a calibration's effect. These drive
//! a [`Session`], so they live with the session rather than in [`crate::calibrate`], which the
//! session itself uses.

use super::Session;
use crate::calibrate::{self, CalibrationResult, Marker, RmsStats};
use crate::frame::SensorFrame;
use crate::kinematics::{forward_kinematics, FkBuffer};
use crate::recordings::Recording;
use anyhow::Context;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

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
    let names: Arc<[String]> = trial.sensor_names.clone().into();
    let all_idx = calibrate::sensor_indices(trial, markers);
    let idx = calibrate::sensor_indices(trial, counted);
    let slack = if trial.rate_hz > 0.0 { 0.5 / trial.rate_hz } else { 1e-9 };
    let mut fk = FkBuffer::new(&session.skeleton);
    let mut stats = RmsStats::default();
    let mut solve_s = 0.0;
    let mut solved = 0usize;
    let (mut first_s, mut last_s) = (f64::NAN, f64::NAN);
    let mut rows = String::from("frame,time_s,rms_m,markers\n");
    for f in 0..trial.frame_count() {
        if f == 0 {
            let measured = calibrate::measured(trial, 0, &all_idx);
            let skeleton = session.skeleton.clone();
            calibrate::fit_root(&skeleton, &mut session.posture, markers, &measured);
        }
        let frame = SensorFrame::from_recording(trial, &names, f);
        let t = frame.time_s;
        let inside = t >= window.0 - slack && t <= window.1 + slack;
        let start = Instant::now();
        session
            .process(&frame)
            .with_context(|| format!("{}: frame {f}", trial.metadata.get("file").map_or("trial", |s| s)))?;
        let elapsed = start.elapsed().as_secs_f64();
        if !inside {
            continue;
        }
        solve_s += elapsed;
        solved += 1;
        if first_s.is_nan() {
            first_s = t;
        }
        last_s = t;
        forward_kinematics(&session.skeleton, &session.posture, &mut fk);
        let measured = calibrate::measured(trial, f, &idx);
        let rms = calibrate::marker_rms_m(&fk, counted, &measured);
        let n = measured.iter().filter(|m| m.is_some()).count();
        if let Some(r) = rms {
            rows.push_str(&format!("{f},{t:.6},{r:.6},{n}\n"));
        }
        stats.push(rms);
    }
    if let Some(path) = csv {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        std::fs::write(path, &rows).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(TrialStats { rms: stats, fps: solved as f64 / solve_s.max(1e-12), first_s, last_s })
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

/// The marker RMS of the session's posture on frame `f` of the trial.
pub fn frame_rms(session: &Session, markers: &[Marker], trial: &Recording, f: usize) -> Option<f64> {
    if markers.is_empty() || f >= trial.frame_count() {
        return None;
    }
    let mut fk = FkBuffer::new(&session.skeleton);
    forward_kinematics(&session.skeleton, &session.posture, &mut fk);
    calibrate::marker_rms_m(&fk, markers, &calibrate::measured(trial, f, &calibrate::sensor_indices(trial, markers)))
}
