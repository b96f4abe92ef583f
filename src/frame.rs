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
