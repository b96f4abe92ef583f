//! A recording replayed in real time through the [`Device`] interface:
//! `replay:FILE[?speed=S&loop=1&spin=US]`.
//!
//! Frame `i` of the stream is due `i / (rate x speed)` seconds after the first poll; `poll` returns
//! it no earlier than that, and waits for it only as long as its timeout allows. Every frame is
//! delivered, in order, even when the consumer falls behind: a replay is used to reproduce sessions,
//! so it never skips data (a consumer that is late gets the frames back to back until it catches up).
//!
//! The wait for a frame sleeps, then spins for its last `spin` microseconds (default
//! [`DEFAULT_SPIN_US`]), because a plain sleep wakes late, by up to about a millisecond on a busy or
//! virtual machine, while a short one is close to exact (figures in `docs/devices.md`). Spinning the
//! whole wait (the default at 1000 Hz)
//! also keeps the core and its caches awake between frames, as a dedicated real-time core would.
//!
//! `time_s` is the recording's own time (continuing to grow across loops), the stream index counts
//! every delivered frame. Without `loop`, the poll after the last frame returns
//! [`DeviceError::EndOfStream`].
//!
//! An offline run is the same device with pacing off ([`ReplayDevice::unpaced`]): every frame is
//! returned at once, so offline and online sessions go through one frame loop
//! ([`crate::session::run_loop`]) and differ only in pacing and in the solver's budget.

use super::{Device, DeviceError, DeviceOptions, DeviceStats, Uri};
use crate::frame::SensorFrame;
use crate::recordings::Recording;
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Default length of the spinning end of each wait, microseconds: about the worst wake-up delay of a
/// sleep (see the module docs), so the last millisecond spins. That is
/// a tenth of a core at 100 Hz and the whole core at 1000 Hz, where the replay then stands in for a
/// device read by a core dedicated to the session.
pub const DEFAULT_SPIN_US: u64 = 1000;

/// A recording played at its own rate.
pub struct ReplayDevice {
    uri: String,
    /// Shared, so an offline caller can keep reading the recording (calibration RMS, truth) while
    /// the loop replays it.
    recording: Arc<Recording>,
    names: Arc<[String]>,
    /// Playback speed factor; `None`: not paced (offline, as fast as the consumer polls).
    speed: Option<f64>,
    looping: bool,
    /// The spinning end of each wait.
    spin: Duration,
    start: Option<Instant>,
    /// Next stream frame to deliver (counts across loops).
    next: u64,
    frames: u64,
    last_arrival: Option<Instant>,
}

impl ReplayDevice {
    /// Replays `recording`; `uri` is used in messages only.
    pub fn new(uri: &str, recording: Recording, speed: f64, looping: bool) -> Result<Self, DeviceError> {
        Self::shared(uri, Arc::new(recording), speed, looping)
    }

    /// Replays a shared recording at `speed` times its rate.
    pub fn shared(uri: &str, recording: Arc<Recording>, speed: f64, looping: bool) -> Result<Self, DeviceError> {
        if !(speed.is_finite() && speed > 0.0) {
            return Err(DeviceError::uri(uri, format!("speed {speed}: must be a positive factor")));
        }
        if !(recording.rate_hz.is_finite() && recording.rate_hz > 0.0) {
            return Err(DeviceError::open(uri, format!("recording rate {} Hz cannot be replayed", recording.rate_hz)));
        }
        if recording.frame_count() == 0 {
            return Err(DeviceError::open(uri, "recording has no frames"));
        }
        Ok(Self::build(uri, recording, Some(speed), looping))
    }

    /// Every frame of the recording, once, without waiting: the offline run. A recording without a
    /// rate is accepted here (its frames all have time 0, as the readers give them).
    pub fn unpaced(uri: &str, recording: Arc<Recording>) -> Self {
        Self::build(uri, recording, None, false)
    }

    fn build(uri: &str, recording: Arc<Recording>, speed: Option<f64>, looping: bool) -> Self {
        let names: Arc<[String]> = recording.sensor_names.clone().into();
        ReplayDevice {
            uri: uri.to_string(),
            recording,
            names,
            speed,
            looping,
            spin: Duration::from_micros(DEFAULT_SPIN_US),
            start: None,
            next: 0,
            frames: 0,
            last_arrival: None,
        }
    }

    /// Parses `replay:FILE?speed=S&loop=1` and reads the file.
    pub fn open_uri(uri: &mut Uri, options: &DeviceOptions) -> Result<Self, DeviceError> {
        let text = uri.text.clone();
        let path = uri.body.trim().to_string();
        if path.is_empty() {
            return Err(DeviceError::uri(&text, "no file (replay:recordings/take.c3d)"));
        }
        let speed = uri.take_parsed("speed", "a positive factor", |v| v.parse::<f64>().ok())?.unwrap_or(options.speed);
        let looping = uri.take_bool("loop")?.unwrap_or(options.looping);
        let spin_us = uri.take_parsed("spin", "microseconds (a whole number)", |v| v.parse::<u64>().ok())?;
        uri.finish()?;
        let recording = crate::recordings::read_markers(Path::new(&path), options.file_units_m)
            .map_err(|source| DeviceError::Recording { uri: text.clone(), source })?;
        let mut device = ReplayDevice::new(&text, recording, speed, looping)?;
        if let Some(us) = spin_us {
            device.set_spin(Duration::from_micros(us));
        }
        Ok(device)
    }

    /// Sets how long the end of each wait spins instead of sleeping (see the module notes).
    pub fn set_spin(&mut self, spin: Duration) {
        self.spin = spin;
    }

    pub fn recording(&self) -> &Recording {
        &self.recording
    }

    /// Seconds after the start at which stream frame `k` is due (paced replays).
    fn due_s(&self, k: u64, speed: f64) -> f64 {
        k as f64 / (self.recording.rate_hz * speed)
    }
}

impl Device for ReplayDevice {
    fn sensor_names(&self) -> &Arc<[String]> {
        &self.names
    }

    fn poll(&mut self, timeout: Duration) -> Result<Option<SensorFrame>, DeviceError> {
        let count = self.recording.frame_count() as u64;
        if !self.looping && self.next >= count {
            return Err(DeviceError::EndOfStream { uri: self.uri.clone() });
        }
        let now = Instant::now();
        let mut arrival = now;
        if let Some(speed) = self.speed {
            let start = *self.start.get_or_insert(now);
            let due = start + Duration::from_secs_f64(self.due_s(self.next, speed));
            if due > now {
                if due > now + timeout {
                    super::sleep_until(now + timeout);
                    return Ok(None);
                }
                super::pace_until(due, self.spin);
                arrival = due;
            }
        }
        let k = self.next;
        let frame = (k % count) as usize;
        let lap = k / count;
        let mut f = SensorFrame::from_recording(&self.recording, &self.names, frame);
        f.index = k;
        if lap > 0 {
            f.time_s = (lap as f64 * count as f64 + frame as f64) / self.recording.rate_hz;
        }
        self.next += 1;
        self.frames += 1;
        self.last_arrival = Some(arrival);
        Ok(Some(f))
    }

    fn stats(&self) -> DeviceStats {
        DeviceStats { frames: self.frames, ..Default::default() }
    }

    fn describe(&self) -> String {
        format!(
            "replay {} ({} sensors, {} frames at {} Hz, {}{})",
            self.uri.trim_start_matches("replay:"),
            self.names.len(),
            self.recording.frame_count(),
            self.recording.rate_hz,
            self.speed.map_or("not paced".to_string(), |s| format!("speed {s}")),
            if self.looping { ", looping" } else { "" }
        )
    }

    fn last_arrival(&self) -> Option<Instant> {
        self.last_arrival
    }
}
