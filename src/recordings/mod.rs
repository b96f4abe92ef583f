//! Recordings: marker (sensor) data and motion clips, read from and written to the file formats of
//! the field. This module knows nothing of the solver (the bundled sample, which is made by solving,
//! is [`crate::sample`]).
//!
//! A [`Recording`] holds named sensors by frames. Every sample has a position and optionally an
//! orientation, and a validity flag: occlusions are normal in optical capture (C3D marks them with a
//! negative residual, TRC with blank cells or NaN). All lengths are metres once read; the units the
//! source used are kept in [`Recording::source_units`]. The axis convention of the source is kept in
//! [`Recording::up`]; positions are **not** rotated on reading, so a result can be written back in the
//! frame of its input.
//!
//! A [`MotionClip`] is a skeleton with one posture per frame (BVH, ASF/AMC), usable as ground truth.

use crate::frame::SensorFrame;
use crate::posture::Posture;
use crate::skeleton::{Skeleton, UpAxis};
use glam::DVec3;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use thiserror::Error;

pub mod asf;
pub mod bvh;
pub mod c3d;
pub mod csv;
pub mod decimal;
pub mod skeleton_files;
pub mod trc;

/// One sensor sample; it belongs to [`crate::frame`] (devices produce it too) and is named here as
/// well because every reader and writer of this module speaks in samples.
pub use crate::frame::Sample;

/// Reading a recording frame by frame is the recording's business, so this constructor lives here
/// rather than in [`crate::frame`], which sits below the recordings.
impl SensorFrame {
    /// Frame `frame` of a recording.
    pub fn from_recording(recording: &Recording, names: &Arc<[String]>, frame: usize) -> Self {
        SensorFrame {
            index: frame as u64,
            time_s: recording.time_s(frame),
            names: names.clone(),
            samples: recording.frame(frame).to_vec(),
        }
    }
}

/// Named sensors by frames. Samples are stored frame-major: `samples[frame * sensor_count + sensor]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    pub sensor_names: Vec<String>,
    /// Frames per second.
    pub rate_hz: f64,
    /// Number of the first frame in the source (C3D and TRC start at 1).
    pub first_frame: i64,
    /// The units the source file used for lengths (`"mm"`, `"m"`, ...); samples are metres regardless.
    pub source_units: String,
    /// Which axis of the source points up.
    pub up: UpAxis,
    /// Free-form metadata (source format, software, subject, ...).
    pub metadata: BTreeMap<String, String>,
    samples: Vec<Sample>,
}

impl Recording {
    /// An empty recording of `frames` frames of the named sensors, every sample missing.
    pub fn new(sensor_names: Vec<String>, frames: usize, rate_hz: f64) -> Self {
        let n = sensor_names.len();
        Recording {
            sensor_names,
            rate_hz,
            first_frame: 1,
            source_units: "m".into(),
            up: UpAxis::Z,
            metadata: BTreeMap::new(),
            samples: vec![Sample::MISSING; n * frames],
        }
    }
    pub fn sensor_count(&self) -> usize {
        self.sensor_names.len()
    }
    pub fn frame_count(&self) -> usize {
        if self.sensor_names.is_empty() {
            0
        } else {
            self.samples.len() / self.sensor_names.len()
        }
    }
    pub fn duration_s(&self) -> f64 {
        if self.rate_hz > 0.0 {
            self.frame_count() as f64 / self.rate_hz
        } else {
            0.0
        }
    }
    /// Time of a frame in seconds from the first frame.
    pub fn time_s(&self, frame: usize) -> f64 {
        if self.rate_hz > 0.0 {
            frame as f64 / self.rate_hz
        } else {
            0.0
        }
    }
    /// Case-insensitive lookup of a sensor by name.
    pub fn sensor_index(&self, name: &str) -> Option<usize> {
        self.sensor_names.iter().position(|n| n.eq_ignore_ascii_case(name))
    }
    pub fn sample(&self, frame: usize, sensor: usize) -> Sample {
        self.samples[frame * self.sensor_names.len() + sensor]
    }
    pub fn set_sample(&mut self, frame: usize, sensor: usize, sample: Sample) {
        let n = self.sensor_names.len();
        self.samples[frame * n + sensor] = sample;
    }
    /// All samples of one frame, in sensor order.
    pub fn frame(&self, frame: usize) -> &[Sample] {
        let n = self.sensor_names.len();
        &self.samples[frame * n..(frame + 1) * n]
    }
    /// Makes room for `frames` more frames, exactly: readers that know their frame count reserve it
    /// once, so that growing the samples never holds two copies of them.
    pub fn reserve_frames(&mut self, frames: usize) {
        self.samples.reserve_exact(frames.saturating_mul(self.sensor_names.len()));
    }
    /// Appends a frame (must have one sample per sensor).
    pub fn push_frame(&mut self, samples: &[Sample]) {
        assert_eq!(samples.len(), self.sensor_names.len(), "push_frame: wrong sample count");
        self.samples.extend_from_slice(samples);
    }
    /// Number of missing samples of one sensor.
    pub fn gap_count(&self, sensor: usize) -> usize {
        (0..self.frame_count()).filter(|&f| !self.sample(f, sensor).valid).count()
    }
    /// Number of missing samples over all sensors.
    pub fn total_gaps(&self) -> usize {
        self.samples.iter().filter(|s| !s.valid).count()
    }
}

/// A skeleton with one posture per frame: a motion clip (BVH, ASF/AMC).
#[derive(Debug, Clone)]
pub struct MotionClip {
    pub skeleton: Skeleton,
    pub postures: Vec<Posture>,
    pub rate_hz: f64,
}

/// Where in a file a problem is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Location {
    Byte(u64),
    Line(usize),
    LineColumn(usize, usize),
    Frame(usize),
    Whole,
}

impl std::fmt::Display for Location {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Location::Byte(b) => write!(f, "byte {b}"),
            Location::Line(l) => write!(f, "line {l}"),
            Location::LineColumn(l, c) => write!(f, "line {l}, column {c}"),
            Location::Frame(fr) => write!(f, "frame {fr}"),
            Location::Whole => write!(f, "file"),
        }
    }
}

/// Everything that can go wrong reading or writing a recording. The message always names the file
/// and the place.
///
/// The I/O variant prints its cause in its own message and does not also return it from
/// [`std::error::Error::source`]: a chain printer (anyhow's `{:#}`) prints every source after the
/// message, so doing both printed "No such file or directory (os error 2)" twice. The message is the
/// one kept because most callers print an error with `{}` alone.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum RecordingError {
    #[error("{}: {error}", path.display())]
    Io { path: PathBuf, error: std::io::Error },
    #[error("{}: {location}: {message}", path.display())]
    Format { path: PathBuf, location: Location, message: String },
    #[error("{}: unsupported: {message}", path.display())]
    Unsupported { path: PathBuf, message: String },
    /// A well-formed file with nothing to run on: no sensors, or no frames.
    #[error("{}: {message}", path.display())]
    Empty { path: PathBuf, message: String },
}

impl RecordingError {
    pub fn format(path: &Path, location: Location, message: impl Into<String>) -> Self {
        RecordingError::Format { path: path.to_path_buf(), location, message: message.into() }
    }
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        RecordingError::Io { path: path.to_path_buf(), error: source }
    }
}

/// The most sensors a reader accepts in one recording: the 16-bit point count of C3D, far beyond any
/// capture system. It bounds what a header costs (names, column maps) whatever its length.
pub const MAX_SENSORS: usize = u16::MAX as usize;

/// Samples may take at most this many bytes of memory per byte of the file they are read from, plus
/// [`SAMPLE_BUDGET_SLACK`]. A [`Sample`] is 72 bytes, and a text file holds one in as little as three
/// blank cells, or in none when rows are shorter than their header: without a budget a 100 KB file
/// could ask for gigabytes. Files with numbers in their cells are below it (a C3D integer point is
/// 8 bytes of the file for 72 of memory, a TRC sample of `617.2` cells 18 characters), so only files
/// made mostly of absent samples are refused. With the file itself and what a reader keeps beside
/// the samples, every reader stays within 16 times the file's size plus 64 MiB.
pub const SAMPLE_BUDGET_PER_FILE_BYTE: usize = 10;
/// See [`SAMPLE_BUDGET_PER_FILE_BYTE`]: lets small files of many sensors and few cells through.
pub const SAMPLE_BUDGET_SLACK: usize = 16 << 20;

/// Checks that `frames` frames of `sensors` sensors fit the sample budget of a file of `file_bytes`
/// bytes; the error names the file, `location` and both sizes.
pub(crate) fn check_sample_budget(
    path: &Path,
    location: Location,
    file_bytes: usize,
    frames: usize,
    sensors: usize,
) -> Result<(), RecordingError> {
    let budget = file_bytes.saturating_mul(SAMPLE_BUDGET_PER_FILE_BYTE).saturating_add(SAMPLE_BUDGET_SLACK);
    let needed = frames.saturating_mul(sensors).saturating_mul(std::mem::size_of::<Sample>());
    if needed > budget {
        return Err(RecordingError::format(
            path,
            location,
            format!(
                "{frames} frames of {sensors} sensors would take {} MB of memory, more than a {file_bytes}-byte \
                 file can hold ({SAMPLE_BUDGET_PER_FILE_BYTE} bytes per file byte + {} MiB): the rows are mostly \
                 absent samples; refusing",
                needed / 1_000_000,
                SAMPLE_BUDGET_SLACK >> 20
            ),
        ));
    }
    Ok(())
}

/// Coordinates farther than this from the origin (metres, any axis) are not measurements: no capture
/// volume is a thousand kilometres wide, and such values (1e300 in a corrupt file) only turn the
/// solver's residuals into inf and NaN. Readers make those samples invalid and say so in
/// `metadata["warnings"]`.
pub const MAX_COORDINATE_M: f64 = 1.0e6;

/// Whether a position (metres) can be a measurement: finite and within [`MAX_COORDINATE_M`].
pub fn plausible_position(position_m: DVec3) -> bool {
    position_m.is_finite() && position_m.abs().max_element() <= MAX_COORDINATE_M
}

/// Counts the samples a reader rejected as implausible, for one warning with the first place.
#[derive(Debug, Default)]
pub(crate) struct Implausible {
    count: usize,
    first: Option<Location>,
}

impl Implausible {
    /// The sample itself when plausible; else a missing sample, counted at `location`.
    pub(crate) fn check(&mut self, sample: Sample, location: impl FnOnce() -> Location) -> Sample {
        if !sample.valid || plausible_position(sample.position) {
            return sample;
        }
        self.count += 1;
        if self.first.is_none() {
            self.first = Some(location());
        }
        Sample { position: DVec3::ZERO, orientation: sample.orientation, valid: false }
    }
    /// The warning, if any sample was rejected.
    pub(crate) fn warning(&self) -> Option<String> {
        let first = self.first.as_ref()?;
        Some(format!(
            "{first}: {} sample(s) beyond {MAX_COORDINATE_M:e} m from the origin; read as missing",
            self.count
        ))
    }
}

/// Length units: metres per file unit. Parses `m`, `cm`, `mm`, `in`, `ft` or a positive number.
pub fn parse_units(text: &str) -> Option<f64> {
    match text.trim().to_ascii_lowercase().as_str() {
        "m" | "meter" | "meters" | "metre" | "metres" => Some(1.0),
        "cm" | "centimeter" | "centimeters" => Some(0.01),
        "mm" | "millimeter" | "millimeters" => Some(0.001),
        "in" | "inch" | "inches" => Some(0.0254),
        "ft" | "foot" | "feet" => Some(0.3048),
        other => other.parse::<f64>().ok().filter(|v| v.is_finite() && *v > 0.0),
    }
}

/// An up axis as recordings and the command line write it: `X`, `Y` or `Z`, either case, with an
/// optional sign (C3D's `+Z`; the sign is ignored, since down is never the up axis of a file).
pub fn parse_up_axis(text: &str) -> Option<UpAxis> {
    match text.trim().trim_start_matches(['+', '-']).to_ascii_uppercase().as_str() {
        "X" => Some(UpAxis::X),
        "Y" => Some(UpAxis::Y),
        "Z" => Some(UpAxis::Z),
        _ => None,
    }
}

/// The name [`parse_up_axis`] reads back.
pub fn up_axis_name(up: UpAxis) -> &'static str {
    match up {
        UpAxis::X => "X",
        UpAxis::Y => "Y",
        UpAxis::Z => "Z",
    }
}

/// Reads a marker recording, choosing the reader by extension (`.c3d`, `.trc`, `.csv`).
/// `units_m` is used only by formats that do not declare their units (CSV).
///
/// A recording with no sensors or no frames is an error here, though each format's own reader
/// accepts it (a header alone is a well-formed file): nothing can be run, calibrated or replayed on
/// it, and a run that solves nothing and succeeds hides a broken export.
pub fn read_markers(path: &Path, units_m: Option<f64>) -> Result<Recording, RecordingError> {
    let rec = match extension(path).as_str() {
        "c3d" => c3d::read_c3d(path),
        "trc" => trc::read_trc(path),
        "csv" => csv::read_markers_csv(path, units_m.unwrap_or(1.0)),
        other => Err(RecordingError::Unsupported {
            path: path.to_path_buf(),
            message: format!("no marker reader for '.{other}' (use .c3d, .trc or .csv)"),
        }),
    }?;
    let empty = |message: String| RecordingError::Empty { path: path.to_path_buf(), message };
    if rec.sensor_count() == 0 {
        return Err(empty("the recording has no sensors".into()));
    }
    if rec.frame_count() == 0 {
        return Err(empty(format!(
            "the recording has no frames (a header naming {} sensor(s), and no data)",
            rec.sensor_count()
        )));
    }
    Ok(rec)
}

/// Writes a marker recording, choosing the writer by extension.
pub fn write_markers(path: &Path, recording: &Recording) -> Result<(), RecordingError> {
    match extension(path).as_str() {
        "c3d" => c3d::write_c3d(path, recording),
        "trc" => trc::write_trc(path, recording),
        "csv" => csv::write_markers_csv(path, recording),
        other => Err(RecordingError::Unsupported {
            path: path.to_path_buf(),
            message: format!("no marker writer for '.{other}' (use .c3d, .trc or .csv)"),
        }),
    }
}

pub fn extension(path: &Path) -> String {
    path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase()
}
