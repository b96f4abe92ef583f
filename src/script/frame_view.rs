//! The recipe's view of the current sensor frame: what `frame.sensor(name)`, `frame.has(name)`,
//! `frame.orientation(name)`, `frame.time` and `frame.index` read, what the sensor bindings of the
//! registry follow, and the sensor validity changes that call `on_sensor_lost` / `on_sensor_found`.
//!
//! The view keeps its own copy of the frame, because the callbacks run while the interpreter holds
//! the host and the session's frame is only borrowed for the call to [`super::Recipe::on_frame`]; the
//! copy reuses its buffers, so it costs one copy of the samples per frame. Names are looked up
//! case-insensitively, then through the recipe's sensor aliases (`sensor_alias`, kept here because
//! this is the one place that turns a recipe's sensor name into a sample), and the result is cached
//! per stream layout: a recipe asks for the same dozen names every frame, and a device keeps its
//! names for the whole stream (a new layout, a new `Arc`, clears the cache).

use super::value::{Args, HostResult, Value};
use crate::frame::{Sample, SensorFrame};
use glam::{DQuat, DVec3};
use std::collections::HashMap;
use std::sync::Arc;

/// Names remembered per stream layout; a recipe that invents names without end (`"m" + i`) stops
/// being cached there instead of growing the map.
const MAX_CACHED_NAMES: usize = 4096;

/// A sensor validity change seen by [`FrameView::begin`].
#[derive(Debug, Clone, PartialEq)]
pub enum SensorEvent {
    Lost(String),
    Found(String),
}

/// The current frame as the recipe sees it (see the module documentation).
pub struct FrameView {
    frame: SensorFrame,
    /// False until the first [`FrameView::begin`]: the top level runs before any frame.
    has_frame: bool,
    /// Frames seen by [`FrameView::begin`] (for `goal_ramp`: did a goal skip frames?).
    frames_seen: u64,
    /// (alias, sensor) from `sensor_alias`, the last declaration of an alias winning.
    aliases: Vec<(String, String)>,
    /// Sensor index (or none) by the name a recipe asked for, valid for `cache_names`.
    cache: HashMap<String, Option<usize>>,
    cache_names: Option<Arc<[String]>>,
    /// The layout and validity of the previous frame, for the lost/found events.
    prev_names: Option<Arc<[String]>>,
    prev_valid: Vec<bool>,
}

impl Default for FrameView {
    fn default() -> Self {
        FrameView {
            frame: SensorFrame { index: 0, time_s: 0.0, names: Arc::from(Vec::<String>::new()), samples: Vec::new() },
            has_frame: false,
            frames_seen: 0,
            aliases: Vec::new(),
            cache: HashMap::new(),
            cache_names: None,
            prev_names: None,
            prev_valid: Vec::new(),
        }
    }
}

impl FrameView {
    /// Copies the frame in (reusing buffers) and returns the sensors whose validity changed. A sensor
    /// counts as present before the first frame, so one missing from the start is reported lost once.
    pub fn begin(&mut self, frame: &SensorFrame) -> Vec<SensorEvent> {
        self.frame.index = frame.index;
        self.frame.time_s = frame.time_s;
        if !Arc::ptr_eq(&self.frame.names, &frame.names) {
            self.frame.names = frame.names.clone();
        }
        self.frame.samples.clone_from(&frame.samples);
        self.has_frame = true;
        self.frames_seen += 1;
        let mut events = Vec::new();
        let n = frame.names.len();
        let same_names = self.prev_names.as_ref().is_some_and(|p| Arc::ptr_eq(p, &frame.names) || **p == *frame.names);
        if !same_names {
            // New stream layout: carry validity over by name.
            let mut valid = vec![true; n];
            if let Some(prev) = &self.prev_names {
                for (i, name) in frame.names.iter().enumerate() {
                    if let Some(k) = prev.iter().position(|p| p == name) {
                        valid[i] = self.prev_valid.get(k).copied().unwrap_or(true);
                    }
                }
            }
            self.prev_valid = valid;
            self.prev_names = Some(frame.names.clone());
        }
        for i in 0..n {
            let now = frame.samples.get(i).is_some_and(|s| s.valid);
            if now != self.prev_valid[i] {
                let name = frame.names[i].clone();
                events.push(if now { SensorEvent::Found(name) } else { SensorEvent::Lost(name) });
                self.prev_valid[i] = now;
            }
        }
        events
    }

    /// The number of the current frame among the frames seen (from 1), or `None` before the first:
    /// the clock of `goal_ramp`, which asks whether a goal skipped frames.
    pub fn frames_seen(&self) -> Option<u64> {
        self.has_frame.then_some(self.frames_seen)
    }

    /// `sensor_alias(alias, sensor)`: `alias` names `sensor` in `frame.sensor(...)` and in sensor
    /// goals from now on.
    pub fn sensor_alias(&mut self, a: &Args) -> HostResult {
        let alias = a.str(0)?;
        let sensor = a.str(1)?;
        if alias.is_empty() || sensor.is_empty() {
            return Err(a.err("alias and sensor names must not be empty"));
        }
        self.aliases.retain(|(x, _)| !x.eq_ignore_ascii_case(alias));
        self.aliases.push((alias.to_string(), sensor.to_string()));
        self.cache.clear();
        Ok(Value::Unit)
    }

    /// The aliases declared so far: (alias, sensor).
    pub fn aliases(&self) -> &[(String, String)] {
        &self.aliases
    }

    /// Index of a sensor in the current frame, by name or alias (cached per stream layout).
    fn sensor_index(&mut self, name: &str) -> Option<usize> {
        if !self.cache_names.as_ref().is_some_and(|c| Arc::ptr_eq(c, &self.frame.names)) {
            self.cache.clear();
            self.cache_names = Some(self.frame.names.clone());
        }
        if let Some(&i) = self.cache.get(name) {
            return i;
        }
        let i = self.frame.index_of(name).or_else(|| {
            self.aliases.iter().find(|(a, _)| a.eq_ignore_ascii_case(name)).and_then(|(_, s)| self.frame.index_of(s))
        });
        if self.cache.len() < MAX_CACHED_NAMES {
            self.cache.insert(name.to_string(), i);
        }
        i
    }

    /// The valid sample of a sensor now, with a finite position.
    fn sample(&mut self, name: &str) -> Option<Sample> {
        let i = self.sensor_index(name)?;
        self.frame.samples.get(i).copied().filter(|s| s.valid && s.position.is_finite())
    }

    /// Where a sensor goal points now: the sensor's position (metres) and, when it measures one, its
    /// rotation as a unit quaternion; `None` when the sensor is missing from this frame.
    pub(crate) fn goal_sample(&mut self, name: &str) -> Option<(DVec3, Option<DQuat>)> {
        self.sample(name).map(|s| (s.position, s.orientation.and_then(sensor_rotation)))
    }

    /// `frame.sensor(name)`: a vec3, or unit/nil when missing.
    pub fn frame_sensor(&mut self, a: &Args) -> HostResult {
        Ok(self.sensor_position(a.str(0)?).map_or(Value::Unit, Value::Vec3))
    }
    /// `frame.has(name)`.
    pub fn frame_has(&mut self, a: &Args) -> HostResult {
        Ok(Value::Bool(self.sensor_present(a.str(0)?)))
    }
    /// `frame.orientation(name)`: a quaternion, or unit/nil when missing or not measured.
    pub fn frame_orientation(&mut self, a: &Args) -> HostResult {
        Ok(self.sensor_orientation(a.str(0)?).map_or(Value::Unit, Value::Quat))
    }
    /// `frame.sensor(name)` for the bindings' typed fast paths, which pass a borrowed name.
    pub(crate) fn sensor_position(&mut self, name: &str) -> Option<DVec3> {
        self.sample(name).map(|s| s.position)
    }
    /// `frame.has(name)`.
    pub(crate) fn sensor_present(&mut self, name: &str) -> bool {
        self.sample(name).is_some()
    }
    /// `frame.orientation(name)`.
    pub(crate) fn sensor_orientation(&mut self, name: &str) -> Option<DQuat> {
        self.sample(name).and_then(|s| s.orientation).and_then(sensor_rotation)
    }
    /// `frame.time`: device time of the frame, seconds from the start of the stream.
    pub fn time_s(&self) -> f64 {
        self.frame.time_s
    }
    /// `frame.index`: the frame number in the stream, from 0.
    pub fn index(&self) -> i64 {
        self.frame.index.min(i64::MAX as u64) as i64
    }
}

/// A sensor's orientation as a unit quaternion: unchanged when it already is one (so recipes see the
/// device's numbers), normalised when it is a little off, `None` when it is not a rotation at all.
fn sensor_rotation(q: DQuat) -> Option<DQuat> {
    let len = q.length();
    if !q.is_finite() || !len.is_finite() || len < 1e-12 {
        None
    } else if (len - 1.0).abs() < 1e-9 {
        Some(q)
    } else {
        Some(q / len)
    }
}
