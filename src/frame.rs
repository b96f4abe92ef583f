//! One frame of sensor data, as it flows from a device (or a recording replayed as one) to the recipe,
//! and the [`Sample`] it is made of. Both sit below the recordings and the devices, which produce them.

use glam::{DQuat, DVec3};
use std::sync::Arc;

/// One sensor sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Position in metres, in the recording's frame.
    pub position: DVec3,
    /// Orientation (world from sensor), for sensors that measure one (IMUs, trackers).
    pub orientation: Option<DQuat>,
    /// False when the sensor was not seen in this frame (the position is then meaningless).
    pub valid: bool,
}

impl Sample {
    pub const MISSING: Sample = Sample { position: DVec3::ZERO, orientation: None, valid: false };
    pub fn at(position: DVec3) -> Self {
        Sample { position, orientation: None, valid: true }
    }
}

/// A point that moved faster than this between two frames did not follow a body: no segment of a
/// performer moves this fast (a boxer's fist peaks near 10 m/s), so the stream cut to another take
/// or place (a bind pose before the motion, an edit, a tracker that found its origin again).
pub const CUT_SPEED_M_S: f64 = 20.0;
/// ... and further than this, so that a frame rate far above the body's own bandwidth (or a time
/// stamp step near zero) does not make sensor noise a cut.
pub const CUT_MIN_M: f64 = 0.25;

/// Whether a point that was at `before_m` and is at `now_m` `dt_s` later jumped: moved further than
/// [`CUT_MIN_M`] and faster than [`CUT_SPEED_M_S`]. The session solves such a frame as a first frame,
/// and the offline low-pass filters the samples on either side as separate runs, so that neither
/// smears a teleport over the frames around it.
///
/// ```
/// use glam::DVec3;
/// use primo::frame::jumped;
/// // 2.4 m in one frame at 60 Hz (a recording that starts with a bind pose at the origin):
/// assert!(jumped(DVec3::ZERO, DVec3::new(0.5, 0.0, -2.35), 1.0 / 60.0));
/// // A fast hand, 0.2 m in one frame at 60 Hz (12 m/s):
/// assert!(!jumped(DVec3::ZERO, DVec3::new(0.2, 0.0, 0.0), 1.0 / 60.0));
/// ```
pub fn jumped(before_m: DVec3, now_m: DVec3, dt_s: f64) -> bool {
    (now_m - before_m).length() > CUT_MIN_M.max(CUT_SPEED_M_S * dt_s)
}

/// Named samples at one instant. Sensor names are shared between frames of one stream.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorFrame {
    /// Frame number in the stream, from 0.
    pub index: u64,
    /// Device time of the frame, seconds from the start of the stream.
    pub time_s: f64,
    pub names: Arc<[String]>,
    /// One sample per name (invalid when the sensor was not seen).
    pub samples: Vec<Sample>,
}

impl SensorFrame {
    /// Case-insensitive lookup of a sensor's index.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n.eq_ignore_ascii_case(name))
    }
    /// The sample of a sensor, if the sensor exists and was seen in this frame.
    pub fn get(&self, name: &str) -> Option<&Sample> {
        self.index_of(name).and_then(|i| self.samples.get(i)).filter(|s| s.valid)
    }
}
