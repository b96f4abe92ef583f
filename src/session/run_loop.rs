//! The one frame loop of primo: frames from a [`Device`] into a [`Session`] until the stream ends, a
//! limit is reached or the caller says stop.
//!
//! Every way of running a recipe goes through [`run`]: `primo run` offline (a recording is a
//! `replay:` device with pacing off, [`ReplayDevice::unpaced`]) and online (any device), a batch
//! (one loop per recording), `primo calibrate --trial`, `primo eval` and `primo accuracy`, and the
//! viewer's live playback (a paced replay). So a recording solved offline and the same recording
//! streamed live see the same frames, the same alias resolution (the recipe's frame view, in
//! [`crate::script`]) and the same order of reload, filter, recipe, solve and sinks
//! ([`Session::process`]); they differ only in pacing and in the solver's per-frame budget.
//!
//! What differs between callers is what they do around each frame (a progress bar, the marker RMS
//! of a calibration, the postures kept for evaluation): that is a [`LoopObserver`]. The loop itself
//! measures what every caller may want to print: frames, wall time, the latency from a frame's
//! arrival to its posture going out, late frames and the status line.
//!
//! ```
//! use primo::session::run_loop::{self, LoopOptions, NoObserver};
//! use std::path::Path;
//! # fn main() -> anyhow::Result<()> {
//! let skeleton = primo::rig::limits::default_humanoid()?;
//! let source = r#"position("r_wrist", #{ goal: sensor("HAND"), priority: 1 });"#;
//! let language = primo::script::Language::Rhai;
//! let recipe = primo::script::Recipe::load_str(source, language, Path::new("demo.rhai"), &skeleton, &[])?;
//! let mut recording = primo::recordings::Recording::new(vec!["HAND".into()], 0, 100.0);
//! for i in 0..10 {
//!     let hand_m = glam::DVec3::new(0.3, -0.2, 1.0 + 0.01 * i as f64);
//!     recording.push_frame(&[primo::frame::Sample::at(hand_m)]);
//! }
//! let mut device = primo::devices::replay::ReplayDevice::unpaced("demo", std::sync::Arc::new(recording));
//! let mut session = primo::session::Session::new(skeleton, recipe, Default::default())?;
//! let outcome = run_loop::run(&mut session, &mut device, &LoopOptions::default(), &mut NoObserver)?;
//! assert_eq!(outcome.frames, 10);
//! assert_eq!(outcome.end, run_loop::LoopEnd::EndOfStream);
//! # Ok(())
//! # }
//! ```
//!
//! [`ReplayDevice::unpaced`]: crate::devices::replay::ReplayDevice::unpaced

use super::live::{LatencyHistogram, PeriodEstimate, StatusLine};
use super::Session;
use crate::devices::{Device, DeviceStats};
use crate::frame::SensorFrame;
use anyhow::Context;
use std::time::{Duration, Instant};

/// When the loop stops by itself, and how it waits.
#[derive(Debug, Clone)]
pub struct LoopOptions {
    /// Stop after this many frames.
    pub max_frames: Option<u64>,
    /// Stop after this many wall-clock seconds.
    pub max_seconds: Option<f64>,
    /// Longest wait inside one poll, so the stop conditions are checked at least this often.
    pub poll_timeout: Duration,
    /// Make a status line (for [`LoopObserver::status`]) this often; `None`: none.
    pub status_every: Option<Duration>,
    /// A live stream: each recipe callback run gets this share of the stream's frame period as a
    /// wall-clock budget (set once the period is known, and again when it drifts by more than a
    /// tenth), at least [`MIN_CALLBACK_BUDGET`]. `None` (offline, and replays that are not paced): only
    /// the deterministic operation counts limit a callback, so results never depend on the load.
    pub callback_budget_share: Option<f64>,
}

/// The least time a callback gets on a live stream: a period estimated from bursty arrivals must
/// not starve it (no sensor stream primo reads is faster than 5 kHz).
pub const MIN_CALLBACK_BUDGET: Duration = Duration::from_micros(200);

impl Default for LoopOptions {
    fn default() -> Self {
        LoopOptions {
            max_frames: None,
            max_seconds: None,
            poll_timeout: Duration::from_millis(100),
            status_every: None,
            callback_budget_share: None,
        }
    }
}

/// What the session said during a frame, for the caller to show.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LoopEvent<'a> {
    /// A recipe error (file:line:col: message); the session goes on with the last good goals.
    RecipeError(&'a str),
    /// A session message (a reload, a filter note).
    Message(&'a str),
    /// A line the recipe logged with `log(...)`.
    Log(&'a str),
}

/// What a caller does around each frame. Every method has a default that does nothing.
pub trait LoopObserver {
    /// Before the frame is processed (a calibration aligns the root on the first frame here).
    fn before_frame(&mut self, _session: &mut Session, _frame: &SensorFrame) -> anyhow::Result<()> {
        Ok(())
    }
    /// After the frame is solved and its outputs written; `process_us` is the time
    /// [`Session::process`] took.
    fn after_frame(&mut self, _session: &mut Session, _frame: &SensorFrame, _process_us: f64) -> anyhow::Result<()> {
        Ok(())
    }
    /// Something the session said while processing frame `frame` (the stream index).
    fn event(&mut self, _frame: u64, _event: LoopEvent<'_>) {}
    /// The status line, every [`LoopOptions::status_every`].
    fn status(&mut self, _line: &str) {}
    /// Asked before every frame and after every empty poll (Ctrl-C).
    fn should_stop(&self) -> bool {
        false
    }
}

/// An observer that does nothing.
pub struct NoObserver;
impl LoopObserver for NoObserver {}

/// Why the loop ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LoopEnd {
    /// The device's stream ended (a replay's last frame).
    EndOfStream,
    /// [`LoopOptions::max_frames`] frames were processed.
    FrameLimit,
    /// [`LoopOptions::max_seconds`] passed.
    TimeLimit,
    /// The observer asked to stop.
    Stopped,
}

/// What one loop measured.
#[derive(Clone)]
pub struct LoopOutcome {
    pub frames: u64,
    /// Wall time of the loop, seconds.
    pub seconds: f64,
    pub end: LoopEnd,
    /// From each frame's arrival (the device's [`Device::last_arrival`]) to its posture out.
    pub latency: LatencyHistogram,
    /// Frames whose posture came out more than one mean frame interval after they arrived (the
    /// next frame was then, on average, already waiting).
    pub late_frames: u64,
    /// The stream's mean frame interval on the arrival clock, seconds (after 64 frames).
    pub period_s: Option<f64>,
    pub device: DeviceStats,
}

impl LoopOutcome {
    /// Frames per second of wall time.
    pub fn fps(&self) -> f64 {
        self.frames as f64 / self.seconds.max(1e-9)
    }
}

/// Runs the session on the device's frames; see the module documentation. A frame that cannot be
/// processed (a sink that cannot write) ends the loop with an error naming the frame; recipe errors
/// do not (they are reported as events and the session goes on).
pub fn run(
    session: &mut Session,
    device: &mut dyn Device,
    options: &LoopOptions,
    observer: &mut dyn LoopObserver,
) -> anyhow::Result<LoopOutcome> {
    let start = Instant::now();
    let mut latency = LatencyHistogram::default();
    let mut period = PeriodEstimate::default();
    let mut status = StatusLine::default();
    let mut last_status = Instant::now();
    let mut late_frames = 0u64;
    let mut frames = 0u64;
    let mut errors_seen = session.errors_total();
    let mut callback_budget: Option<Duration> = None;
    let end = loop {
        if observer.should_stop() {
            break LoopEnd::Stopped;
        }
        if options.max_frames.is_some_and(|n| frames >= n) {
            break LoopEnd::FrameLimit;
        }
        if options.max_seconds.is_some_and(|s| start.elapsed().as_secs_f64() >= s) {
            break LoopEnd::TimeLimit;
        }
        let frame = match device.poll(options.poll_timeout) {
            Ok(Some(frame)) => frame,
            Ok(None) => continue,
            Err(e) if e.is_end_of_stream() => break LoopEnd::EndOfStream,
            Err(e) => return Err(e.into()),
        };
        let arrival = device.last_arrival().unwrap_or_else(Instant::now);
        session.stages.acquire_us += arrival.elapsed().as_secs_f64() * 1e6;
        period.add(arrival);
        if let (Some(share), Some(p)) = (options.callback_budget_share, period.seconds()) {
            let budget = Duration::from_secs_f64(p * share).max(MIN_CALLBACK_BUDGET);
            if callback_budget.is_none_or(|b| (b.as_secs_f64() / budget.as_secs_f64() - 1.0).abs() > 0.1) {
                session.recipe.set_callback_time_budget(Some(budget));
                callback_budget = Some(budget);
            }
        }
        observer.before_frame(session, &frame)?;
        let t0 = Instant::now();
        session.process(&frame).with_context(|| format!("frame {}", frame.index))?;
        let process_us = t0.elapsed().as_secs_f64() * 1e6;
        let latency_s = arrival.elapsed().as_secs_f64();
        latency.add(latency_s * 1e6);
        if period.seconds().is_some_and(|p| latency_s > p) {
            late_frames += 1;
        }
        frames += 1;
        report_events(session, frame.index, &mut errors_seen, observer);
        observer.after_frame(session, &frame, process_us)?;
        if let Some(every) = options.status_every {
            if last_status.elapsed() >= every {
                let seconds = last_status.elapsed().as_secs_f64();
                last_status = Instant::now();
                observer.status(&status.line(session, &latency, seconds, late_frames));
            }
        }
    };
    Ok(LoopOutcome {
        frames,
        seconds: start.elapsed().as_secs_f64(),
        end,
        latency,
        late_frames,
        period_s: period.seconds(),
        device: device.stats(),
    })
}

/// Hands the frame's new recipe errors, messages and logs to the observer. The session keeps only
/// its newest errors, so the new ones are counted by the session's running total.
fn report_events(session: &mut Session, frame: u64, errors_seen: &mut u64, observer: &mut dyn LoopObserver) {
    let total = session.errors_total();
    let new = (total - *errors_seen).min(session.errors.len() as u64) as usize;
    for e in &session.errors[session.errors.len() - new..] {
        observer.event(frame, LoopEvent::RecipeError(e));
    }
    *errors_seen = total;
    for m in session.messages.drain(..) {
        observer.event(frame, LoopEvent::Message(&m));
    }
    for log in session.recipe.current_mut().take_logs() {
        observer.event(frame, LoopEvent::Log(&log));
    }
}
