//! Devices: where live sensor frames come from.
//!
//! A session polls one [`Device`] for [`SensorFrame`]s. Every source is a device behind the same
//! trait, so the frame loop never knows whether it is replaying a file or reading hardware:
//!
//! | URI | device | module |
//! |---|---|---|
//! | `replay:FILE[?speed=S&loop=1]` | a recording (C3D, TRC, CSV) paced at its own rate | [`replay`] |
//! | `serial:PATH[?baud=B&protocol=fob\|lines&birds=N&...]` | a serial port (or pseudo-terminal) | [`serial`], [`fob`], [`lines`] |
//! | `osc://ADDR:PORT[?gap_ms=G&prefix=/primo]` | OSC messages received on a UDP port | [`osc`] |
//!
//! Every URI also takes `units=` (m, cm, mm, in, ft or metres per unit) and `axes=` (see
//! [`Calibration::axes`]), which override the [`Calibration`] of [`DeviceOptions`]. Unknown
//! parameters are errors, so that a typo does not silently fall back to a default. The full reference
//! is `docs/devices.md`.
//!
//! Design rules of this layer, and why:
//! - **Bytes are hostile.** Decoders never panic on input, never grow a buffer without a cap, and
//!   count what they drop ([`DeviceStats`]) instead of failing: a noisy cable must degrade a session,
//!   not end it.
//! - **A lost port is not an error.** A serial port that disappears is reopened every second; in the
//!   meantime the device reports its sensors missing once and then returns `None` (see [`serial`]).
//! - **One clock per stream.** `SensorFrame::time_s` is the device's own timestamp when the protocol
//!   carries one (replay, `# frame` lines, `/primo/frame` OSC), else the arrival time of the frame's
//!   first byte measured from the moment the device was opened. The wall-clock arrival of the data
//!   that completed the last frame is [`Device::last_arrival`] (latency measurements use it).
//! - **Calibration on the way in.** [`open`] wraps every device so that units, axis convention, world
//!   alignment and sensor offsets are applied to every sample before anyone sees it.
//!
//! The other direction, playing a recording out as a live device for tests and demonstrations, is
//! [`emulate`]; sending solved postures out over OSC is [`crate::sinks::osc::OscOut`].

use crate::frame::{Sample, SensorFrame};
use crate::recordings::RecordingError;
use glam::{DMat3, DQuat, DVec3};
use std::collections::{HashMap, VecDeque};
use std::sync::Arc;
use std::time::{Duration, Instant};
use thiserror::Error;

pub mod emulate;
pub mod fob;
pub mod lines;
pub mod osc;
pub mod replay;
pub mod serial;

/// A source of sensor frames.
///
/// `Send` so that a session may run its device on another thread than the one that opened it.
pub trait Device: Send {
    /// The names of the sensors, in the order of `SensorFrame::samples`. For protocols that learn
    /// their sensors as they come (lines and OSC without a declared name list) the list can grow;
    /// every frame carries the list that was current when it was made, so compare with
    /// `Arc::ptr_eq` and re-resolve names when it changes.
    fn sensor_names(&self) -> &Arc<[String]>;
    /// The next complete frame, or `None` if none completed within `timeout`. Never blocks longer
    /// than `timeout` (plus scheduling jitter). Errors are reserved for conditions a session cannot
    /// work around: a finite stream that ended ([`DeviceError::EndOfStream`]) or a socket that failed.
    fn poll(&mut self, timeout: Duration) -> Result<Option<SensorFrame>, DeviceError>;
    /// Counters since the device was opened.
    fn stats(&self) -> DeviceStats;
    /// One line for logs and the end-of-run summary.
    fn describe(&self) -> String;
    /// When the data that completed the last frame returned by `poll` was read (or, for a replay, when
    /// the frame was due). `None` before the first frame. Frames are decoded as soon as their bytes
    /// are read, so this is the moment the frame became available to primo.
    fn last_arrival(&self) -> Option<Instant> {
        None
    }
}

/// Counters of a device since it was opened. Every decoder counts what it could not use rather than
/// failing, so these numbers are how a user finds a bad cable, a wrong baud rate or a wrong protocol.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct DeviceStats {
    /// Frames returned by `poll`.
    pub frames: u64,
    /// Bytes received (serial: from the port; OSC: UDP payload; replay: 0).
    pub bytes: u64,
    /// Bytes thrown away: noise between records, records cut short, garbage lines.
    pub dropped_bytes: u64,
    /// Times the decoder lost its framing and found it again (binary: a phasing byte inside a record
    /// or a record rejected by its checks; lines: a line cut because it was too long).
    pub resyncs: u64,
    /// Records or lines that had the right framing but could not be used (unparsable numbers, an
    /// address out of range, a quaternion that is not unit, an unknown sensor name, ...).
    pub bad_records: u64,
    /// Times a lost port was opened again.
    pub reconnects: u64,
    /// Complete frames discarded because the consumer did not poll fast enough to drain the decoder's
    /// bounded queue.
    pub dropped_frames: u64,
}

impl DeviceStats {
    /// Field-wise sum (a wrapper's counters plus its inner decoder's).
    pub fn merged(self, o: DeviceStats) -> DeviceStats {
        DeviceStats {
            frames: self.frames + o.frames,
            bytes: self.bytes + o.bytes,
            dropped_bytes: self.dropped_bytes + o.dropped_bytes,
            resyncs: self.resyncs + o.resyncs,
            bad_records: self.bad_records + o.bad_records,
            reconnects: self.reconnects + o.reconnects,
            dropped_frames: self.dropped_frames + o.dropped_frames,
        }
    }
}

/// Everything that can go wrong opening or polling a device. Messages always start with the URI. The
/// variants that wrap a typed cause (`Fob`, `Axes`, `Address`) print the URI only and leave the rest
/// to the cause, so that a printed chain says it once; the older `Io` and `Recording` print their
/// cause too, which a chain printer drops as a repeat.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum DeviceError {
    /// The URI is malformed or names an unknown scheme, parameter or value.
    #[error("{uri}: {message}")]
    Uri { uri: String, message: String },
    /// The device could not be opened (missing port, address in use, ...).
    #[error("{uri}: {message}")]
    Open { uri: String, message: String },
    /// An I/O failure the device cannot recover from.
    #[error("{uri}: {source}")]
    Io {
        uri: String,
        #[source]
        source: std::io::Error,
    },
    /// The recording behind a `replay:` URI could not be read.
    #[error("{uri}: {source}")]
    Recording {
        uri: String,
        #[source]
        source: RecordingError,
    },
    /// The FoB settings of the URI do not make a working Flock of Birds.
    #[error("{uri}")]
    Fob {
        uri: String,
        #[source]
        source: fob::FobConfigError,
    },
    /// The URI's `axes=` mapping is not a rotation.
    #[error("{uri}")]
    Axes {
        uri: String,
        #[source]
        source: AxesError,
    },
    /// The URI's socket address does not resolve.
    #[error("{uri}")]
    Address {
        uri: String,
        #[source]
        source: osc::AddressError,
    },
    /// A finite stream (a replay without loop) delivered its last frame. Not a failure: the session
    /// ends normally.
    #[error("{uri}: end of stream")]
    EndOfStream { uri: String },
}

impl DeviceError {
    pub fn uri(uri: &str, message: impl Into<String>) -> Self {
        DeviceError::Uri { uri: uri.to_string(), message: message.into() }
    }
    pub fn open(uri: &str, message: impl Into<String>) -> Self {
        DeviceError::Open { uri: uri.to_string(), message: message.into() }
    }
    /// True for [`DeviceError::EndOfStream`].
    pub fn is_end_of_stream(&self) -> bool {
        matches!(self, DeviceError::EndOfStream { .. })
    }
}

/// An axis mapping (`axes=a,b,c`, see [`Calibration::axes`]) that is not a rotation.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum AxesError {
    #[error("axes '{spec}': give three device axes, like x,-z,y")]
    Count { spec: String },
    #[error("axes '{spec}': '{part}' is not x, y or z (with an optional -)")]
    Axis { spec: String, part: String },
    #[error("axes '{spec}': this is a mirror, not a rotation (flip the sign of one axis)")]
    Mirror { spec: String },
    #[error("axes '{spec}': each device axis must appear once")]
    Repeated { spec: String },
}

/// Options of [`open`] that are not part of the URI (the URI's own parameters win where both exist).
#[derive(Debug, Clone, PartialEq)]
pub struct DeviceOptions {
    /// Replay speed factor (2.0 plays twice as fast).
    pub speed: f64,
    /// Replay: start again at the first frame after the last.
    pub looping: bool,
    /// Replay: metres per file unit for formats that do not declare their units (CSV).
    pub file_units_m: Option<f64>,
    /// Applied to every sample of every device.
    pub calibration: Calibration,
}

impl Default for DeviceOptions {
    fn default() -> Self {
        DeviceOptions { speed: 1.0, looping: false, file_units_m: None, calibration: Calibration::default() }
    }
}

/// Turns device samples into world samples: units, axis convention and world alignment, and
/// per-sensor offsets.
///
/// For a sample with device position `p` and orientation `q` (device from sensor):
/// ```text
/// p_world = world_from_device * (units_m * p) + translation_m
/// q_world = world_from_device * q
/// p_world += q_world * offset      (sensor with an orientation: offset in the sensor's frame)
/// p_world += offset                (sensor without one: offset in world axes)
/// ```
/// Offsets are in metres (after the unit conversion) and looked up by sensor name, ignoring case. They
/// move the reported point from where the sensor is to where the body landmark is (a tracker strapped
/// on the back of the hand, the joint centre 3 cm below it), which is why they live in the sensor's
/// frame when it has one: the landmark moves with the sensor.
///
/// The default is the identity: metres, device axes are world axes.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    /// Metres per device unit.
    pub units_m: f64,
    /// Rotation from the device's axes to world axes (axis convention and alignment).
    pub world_from_device: DQuat,
    /// World position of the device origin, metres.
    pub translation_m: DVec3,
    /// Offset of the tracked landmark from each sensor, metres (see above for the frame).
    pub sensor_offsets: HashMap<String, DVec3>,
}

impl Default for Calibration {
    fn default() -> Self {
        Calibration {
            units_m: 1.0,
            world_from_device: DQuat::IDENTITY,
            translation_m: DVec3::ZERO,
            sensor_offsets: HashMap::new(),
        }
    }
}

impl Calibration {
    /// True when applying it changes nothing (so [`open`] need not wrap the device).
    pub fn is_identity(&self) -> bool {
        self.units_m == 1.0
            && self.world_from_device == DQuat::IDENTITY
            && self.translation_m == DVec3::ZERO
            && self.sensor_offsets.values().all(|o| *o == DVec3::ZERO)
    }

    /// The rotation named by an axis mapping `"a,b,c"`: world X, Y and Z are, in order, the device
    /// axes `a`, `b` and `c`, each one of `x y z` with an optional `-`. `"x,-z,y"` turns a Y-up device
    /// into a Z-up world (world Y = device -Z, world Z = device Y). Mirrors (determinant -1) are
    /// rejected: they are not rotations, and a sign flip on one axis fixes them.
    pub fn axes(spec: &str) -> Result<DQuat, AxesError> {
        let parts: Vec<&str> = spec.split([',', ' ']).filter(|s| !s.is_empty()).collect();
        if parts.len() != 3 {
            return Err(AxesError::Count { spec: spec.to_string() });
        }
        let mut rows = [DVec3::ZERO; 3];
        for (row, part) in rows.iter_mut().zip(&parts) {
            let (sign, axis) = match part.strip_prefix('-') {
                Some(rest) => (-1.0, rest),
                None => (1.0, part.strip_prefix('+').unwrap_or(part)),
            };
            *row = sign
                * match axis.to_ascii_lowercase().as_str() {
                    "x" => DVec3::X,
                    "y" => DVec3::Y,
                    "z" => DVec3::Z,
                    _ => return Err(AxesError::Axis { spec: spec.to_string(), part: part.to_string() }),
                };
        }
        // Rows of world_from_device: world axis i reads device axis parts[i].
        let m = DMat3::from_cols(rows[0], rows[1], rows[2]).transpose();
        let det = m.determinant();
        if (det - 1.0).abs() > 1e-9 {
            if (det + 1.0).abs() < 1e-9 {
                return Err(AxesError::Mirror { spec: spec.to_string() });
            }
            return Err(AxesError::Repeated { spec: spec.to_string() });
        }
        Ok(DQuat::from_mat3(&m).normalize())
    }

    /// Offset for a sensor name (ignoring case).
    pub fn offset_of(&self, name: &str) -> Option<DVec3> {
        self.sensor_offsets
            .get(name)
            .copied()
            .or_else(|| self.sensor_offsets.iter().find(|(k, _)| k.eq_ignore_ascii_case(name)).map(|(_, v)| *v))
    }

    /// Applies the calibration to one sample, with the sensor's offset (if any). Missing samples are
    /// left as they are.
    pub fn apply_sample(&self, sample: &mut Sample, offset: Option<DVec3>) {
        if !sample.valid {
            return;
        }
        let mut p = self.world_from_device * (sample.position * self.units_m) + self.translation_m;
        let q = sample.orientation.map(|q| (self.world_from_device * q).normalize());
        if let Some(offset) = offset {
            p += match q {
                Some(q) => q * offset,
                None => offset,
            };
        }
        sample.position = p;
        sample.orientation = q;
    }

    /// Applies the calibration to every sample of a frame.
    pub fn apply(&self, frame: &mut SensorFrame) {
        for (i, sample) in frame.samples.iter_mut().enumerate() {
            let offset = frame.names.get(i).and_then(|n| self.offset_of(n));
            self.apply_sample(sample, offset);
        }
    }
}

/// A device whose samples pass through a [`Calibration`]. [`open`] returns one whenever the
/// calibration is not the identity. Offsets are resolved once per sensor-name list, not per sample.
pub struct Calibrated {
    inner: Box<dyn Device>,
    calibration: Calibration,
    offsets_for: Option<Arc<[String]>>,
    offsets: Vec<Option<DVec3>>,
}

impl Calibrated {
    pub fn new(inner: Box<dyn Device>, calibration: Calibration) -> Self {
        Calibrated { inner, calibration, offsets_for: None, offsets: Vec::new() }
    }
    pub fn calibration(&self) -> &Calibration {
        &self.calibration
    }
}

impl Device for Calibrated {
    fn sensor_names(&self) -> &Arc<[String]> {
        self.inner.sensor_names()
    }
    fn poll(&mut self, timeout: Duration) -> Result<Option<SensorFrame>, DeviceError> {
        let Some(mut frame) = self.inner.poll(timeout)? else {
            return Ok(None);
        };
        if !self.offsets_for.as_ref().is_some_and(|n| Arc::ptr_eq(n, &frame.names)) {
            self.offsets = frame.names.iter().map(|n| self.calibration.offset_of(n)).collect();
            self.offsets_for = Some(frame.names.clone());
        }
        for (i, sample) in frame.samples.iter_mut().enumerate() {
            self.calibration.apply_sample(sample, self.offsets.get(i).copied().flatten());
        }
        Ok(Some(frame))
    }
    fn stats(&self) -> DeviceStats {
        self.inner.stats()
    }
    fn describe(&self) -> String {
        format!("{} (calibrated)", self.inner.describe())
    }
    fn last_arrival(&self) -> Option<Instant> {
        self.inner.last_arrival()
    }
}

/// Opens a device by URI (see the module documentation and `docs/devices.md`). The returned device
/// applies `options.calibration`, modified by the URI's `units=` and `axes=` parameters.
pub fn open(uri: &str, options: &DeviceOptions) -> Result<Box<dyn Device>, DeviceError> {
    let mut parsed = Uri::parse(uri)?;
    let mut calibration = options.calibration.clone();
    if let Some(units) = parsed.take("units") {
        calibration.units_m = crate::recordings::parse_units(&units)
            .ok_or_else(|| DeviceError::uri(uri, format!("units={units}: use m, cm, mm, in, ft or metres per unit")))?;
    }
    if let Some(axes) = parsed.take("axes") {
        calibration.world_from_device =
            Calibration::axes(&axes).map_err(|source| DeviceError::Axes { uri: uri.to_string(), source })?;
    }
    let device: Box<dyn Device> = match parsed.scheme.as_str() {
        "replay" => Box::new(replay::ReplayDevice::open_uri(&mut parsed, options)?),
        "serial" => Box::new(serial::SerialDevice::open_uri(&mut parsed)?),
        "osc" => Box::new(osc::OscDevice::open_uri(&mut parsed)?),
        other => {
            return Err(DeviceError::uri(
                uri,
                format!("unknown device scheme '{other}:' (use replay:FILE, serial:PATH or osc://ADDR:PORT)"),
            ))
        }
    };
    parsed.finish()?;
    if calibration.is_identity() {
        Ok(device)
    } else {
        Ok(Box::new(Calibrated::new(device, calibration)))
    }
}

/// A parsed device URI: `scheme:rest?key=value&key=value`. Parameters are taken one by one by the
/// device that understands them; [`Uri::finish`] rejects the ones nobody took.
#[derive(Debug, Clone)]
pub struct Uri {
    /// The whole URI as given (for error messages).
    pub text: String,
    /// Lower-case scheme (`replay`, `serial`, `osc`).
    pub scheme: String,
    /// Everything between the scheme and the `?` (a path, or `//host:port`).
    pub body: String,
    params: Vec<(String, String)>,
}

impl Uri {
    pub fn parse(text: &str) -> Result<Uri, DeviceError> {
        let text = text.trim();
        let Some((scheme, rest)) = text.split_once(':') else {
            return Err(DeviceError::uri(text, "no scheme (use replay:FILE, serial:PATH or osc://ADDR:PORT)"));
        };
        let (body, query) = match rest.split_once('?') {
            Some((b, q)) => (b, Some(q)),
            None => (rest, None),
        };
        let mut params = Vec::new();
        for pair in query.unwrap_or("").split('&').filter(|p| !p.is_empty()) {
            let (k, v) = pair.split_once('=').unwrap_or((pair, "1"));
            let k = k.trim().to_ascii_lowercase();
            if params.iter().any(|(pk, _)| *pk == k) {
                return Err(DeviceError::uri(text, format!("parameter '{k}' given twice")));
            }
            params.push((k, v.trim().to_string()));
        }
        Ok(Uri { text: text.to_string(), scheme: scheme.trim().to_ascii_lowercase(), body: body.to_string(), params })
    }
    /// Removes and returns a parameter.
    pub fn take(&mut self, key: &str) -> Option<String> {
        let i = self.params.iter().position(|(k, _)| k == key)?;
        Some(self.params.remove(i).1)
    }
    /// Removes a parameter and parses it with `parse`, naming the URI and the parameter on failure.
    pub fn take_parsed<T>(
        &mut self,
        key: &str,
        what: &str,
        parse: impl FnOnce(&str) -> Option<T>,
    ) -> Result<Option<T>, DeviceError> {
        match self.take(key) {
            None => Ok(None),
            Some(v) => {
                parse(&v).map(Some).ok_or_else(|| DeviceError::uri(&self.text, format!("{key}={v}: expected {what}")))
            }
        }
    }
    /// Removes a boolean parameter (`1/0`, `true/false`, `yes/no`, `on/off`; a bare key means true).
    pub fn take_bool(&mut self, key: &str) -> Result<Option<bool>, DeviceError> {
        self.take_parsed(key, "1 or 0", |v| match v.to_ascii_lowercase().as_str() {
            "1" | "true" | "yes" | "on" => Some(true),
            "0" | "false" | "no" | "off" => Some(false),
            _ => None,
        })
    }
    /// Errors if parameters remain that no part of the device understood.
    pub fn finish(&self) -> Result<(), DeviceError> {
        if self.params.is_empty() {
            return Ok(());
        }
        let keys: Vec<&str> = self.params.iter().map(|(k, _)| k.as_str()).collect();
        Err(DeviceError::uri(&self.text, format!("unknown parameter(s) for {}: {}", self.scheme, keys.join(", "))))
    }
}

/// Parses a comma-separated sensor name list (`names=a,b,c`).
pub(crate) fn parse_names(text: &str) -> Option<Vec<String>> {
    let names: Vec<String> = text.split(',').map(|s| s.trim().to_string()).collect();
    if names.is_empty() || names.iter().any(|n| !valid_name(n)) {
        return None;
    }
    Some(names)
}

/// Longest sensor name a decoder accepts (names arrive from hostile bytes).
pub const MAX_NAME_LEN: usize = 64;
/// Most sensors a stream may introduce (learned names), so a garbage stream cannot grow the list
/// without bound.
pub const MAX_SENSORS: usize = 256;
/// Most complete frames a decoder keeps for a consumer that polls too slowly; older ones are dropped
/// and counted in [`DeviceStats::dropped_frames`].
pub const MAX_QUEUED_FRAMES: usize = 256;

/// A usable sensor name: 1 to [`MAX_NAME_LEN`] printable characters without spaces, not starting with
/// `#` (the lines protocol's marker).
pub(crate) fn valid_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= MAX_NAME_LEN
        && !name.starts_with('#')
        && name.chars().all(|c| !c.is_control() && !c.is_whitespace())
}

/// Assembles frames from named samples that arrive one by one (the lines protocol and OSC).
///
/// A frame is opened by an explicit marker (`begin`, carrying the device's index and time) or by the
/// first sample after the previous frame. It is complete at `end`, at the next `begin`, when a sensor
/// repeats inside a frame that was not opened explicitly (devices that just print sensor after sensor),
/// or after `gap` without input (`idle`). Sensor names are fixed (given up front) or learned as they
/// come, up to [`MAX_SENSORS`].
pub(crate) struct FrameBuilder {
    names: Arc<[String]>,
    fixed: bool,
    samples: Vec<Sample>,
    seen: Vec<bool>,
    open: bool,
    explicit: Option<(Option<u64>, Option<f64>)>,
    opened_at: Instant,
    last_input: Instant,
    next_index: u64,
    ready: VecDeque<SensorFrame>,
    start: Instant,
    arrivals: VecDeque<Instant>,
    pub unknown_names: u64,
    pub dropped_frames: u64,
}

impl FrameBuilder {
    pub fn new(names: Option<Vec<String>>, start: Instant) -> Self {
        let fixed = names.is_some();
        let names: Arc<[String]> = names.unwrap_or_default().into();
        let n = names.len();
        FrameBuilder {
            names,
            fixed,
            samples: vec![Sample::MISSING; n],
            seen: vec![false; n],
            open: false,
            explicit: None,
            opened_at: start,
            last_input: start,
            next_index: 0,
            ready: VecDeque::new(),
            start,
            arrivals: VecDeque::new(),
            unknown_names: 0,
            dropped_frames: 0,
        }
    }
    pub fn names(&self) -> &Arc<[String]> {
        &self.names
    }
    /// Index of a name, learning it if the list is not fixed. `None`: unknown (counted) or full.
    fn index_of(&mut self, name: &str) -> Option<usize> {
        if let Some(i) = self.names.iter().position(|n| n.eq_ignore_ascii_case(name)) {
            return Some(i);
        }
        if self.fixed || self.names.len() >= MAX_SENSORS || !valid_name(name) {
            self.unknown_names += 1;
            return None;
        }
        let mut v: Vec<String> = self.names.to_vec();
        v.push(name.to_string());
        self.names = v.into();
        self.samples.push(Sample::MISSING);
        self.seen.push(false);
        Some(self.names.len() - 1)
    }
    /// Declares names (in order) ahead of data; ignored when the list is fixed.
    pub fn declare(&mut self, names: &[&str]) {
        if self.fixed {
            return;
        }
        for n in names {
            if valid_name(n) && !self.names.iter().any(|k| k.eq_ignore_ascii_case(n)) {
                let _ = self.index_of(n);
            }
        }
    }
    /// An explicit frame start; completes the frame in progress.
    pub fn begin(&mut self, index: Option<u64>, time_s: Option<f64>, now: Instant) {
        if self.open {
            self.emit(now);
        }
        self.open = true;
        self.explicit = Some((index, time_s.filter(|t| t.is_finite())));
        self.opened_at = now;
        self.last_input = now;
    }
    /// One sample (`None`: the sensor reports itself missing).
    pub fn sample(&mut self, name: &str, sample: Option<Sample>, now: Instant) {
        let Some(i) = self.index_of(name) else {
            return;
        };
        if self.open && self.explicit.is_none() && self.seen[i] {
            self.emit(now);
        }
        if !self.open {
            self.open = true;
            self.explicit = None;
            self.opened_at = now;
        }
        self.samples[i] = sample.unwrap_or(Sample::MISSING);
        self.seen[i] = true;
        self.last_input = now;
    }
    /// An explicit end of frame.
    pub fn end(&mut self, now: Instant) {
        if self.open {
            self.emit(now);
        }
    }
    /// Completes a frame that has had no input for `gap`.
    pub fn idle(&mut self, now: Instant, gap: Duration) {
        if self.open && now.saturating_duration_since(self.last_input) >= gap {
            self.emit(now);
        }
    }
    /// When `idle` would complete the open frame.
    pub fn idle_deadline(&self, gap: Duration) -> Option<Instant> {
        self.open.then(|| self.last_input + gap)
    }
    /// Drops the frame in progress (a port was lost mid-frame).
    pub fn abandon(&mut self) {
        self.open = false;
        self.explicit = None;
        self.samples.iter_mut().for_each(|s| *s = Sample::MISSING);
        self.seen.iter_mut().for_each(|s| *s = false);
    }
    fn emit(&mut self, now: Instant) {
        let (index, time) = self.explicit.take().unwrap_or((None, None));
        let index = index.unwrap_or(self.next_index);
        self.next_index = index.wrapping_add(1);
        let time_s = time.unwrap_or_else(|| self.opened_at.saturating_duration_since(self.start).as_secs_f64());
        let samples = std::mem::replace(&mut self.samples, vec![Sample::MISSING; self.names.len()]);
        self.seen.iter_mut().for_each(|s| *s = false);
        self.open = false;
        if self.ready.len() >= MAX_QUEUED_FRAMES {
            self.ready.pop_front();
            self.arrivals.pop_front();
            self.dropped_frames += 1;
        }
        self.ready.push_back(SensorFrame { index, time_s, names: self.names.clone(), samples });
        self.arrivals.push_back(now);
    }
    /// The oldest complete frame and when it was completed.
    pub fn pop(&mut self) -> Option<(SensorFrame, Instant)> {
        let f = self.ready.pop_front()?;
        let at = self.arrivals.pop_front().unwrap_or(self.start);
        Some((f, at))
    }
    /// A frame with every known sensor missing (reported once when a port is lost).
    pub fn missing_frame(&mut self, now: Instant) -> SensorFrame {
        let index = self.next_index;
        self.next_index = index.wrapping_add(1);
        SensorFrame {
            index,
            time_s: now.saturating_duration_since(self.start).as_secs_f64(),
            names: self.names.clone(),
            samples: vec![Sample::MISSING; self.names.len()],
        }
    }
}

/// A byte-stream protocol decoder (FoB binary or text lines), fed by the serial device and by tests.
pub trait StreamDecoder: Send {
    /// Consumes bytes received at `now`.
    fn feed(&mut self, bytes: &[u8], now: Instant);
    /// Completes a pending frame if the stream has been quiet long enough.
    fn idle(&mut self, now: Instant);
    /// When `idle` may next complete a frame (so a reader can wake up for it).
    fn idle_deadline(&self) -> Option<Instant>;
    /// The oldest complete frame and the instant its last byte was fed.
    fn next_frame(&mut self) -> Option<(SensorFrame, Instant)>;
    /// Forgets a partial record or line (the port was lost); counts its bytes as dropped.
    fn reset(&mut self);
    /// A frame with every sensor missing, numbered in sequence with the decoded frames.
    fn missing_frame(&mut self, now: Instant) -> SensorFrame;
    fn sensor_names(&self) -> &Arc<[String]>;
    /// Decoder counters (`frames` counts decoded frames; `reconnects` is always 0 here).
    fn stats(&self) -> DeviceStats;
    /// Protocol name and settings, for `describe`.
    fn describe(&self) -> String;
}

/// Waits until `deadline`: sleeps until `spin` before it, then spins (returns at once if it has
/// passed). A sleep can wake late by far more than its timer slack (see the replay device's notes);
/// the spin ends on time.
pub(crate) fn pace_until(deadline: Instant, spin: Duration) {
    let now = Instant::now();
    if deadline > now + spin {
        std::thread::sleep(deadline - now - spin);
    }
    while Instant::now() < deadline {
        std::hint::spin_loop();
    }
}

/// Sleeps until `deadline` (returns at once if it has passed).
pub(crate) fn sleep_until(deadline: Instant) {
    pace_until(deadline, Duration::ZERO);
}
