//! C3D: the binary marker format of optical motion capture (Vicon, Qualisys, Motion Analysis, ...).
//!
//! # What this module relies on
//!
//! A C3D file is a sequence of 512-byte blocks, numbered from 1:
//!
//! - **Header** (block 1), 16-bit words: word 1 holds the block number of the parameter section in
//!   its first byte and the key `0x50` in its second; word 2 the number of points; word 3 the number of
//!   analog values per frame (channels × samples per frame); words 4 and 5 the first and last frame
//!   numbers (unsigned); words 7–8 the scale factor (a float: **negative means the data are stored as
//!   floats**, positive means scaled 16-bit integers); word 9 the first block of the data section; word
//!   10 the analog samples per point frame; words 11–12 the point frame rate (a float).
//! - **Parameter section**: its first four bytes are two ignored bytes, the number of 512-byte blocks
//!   of the section, and the processor type, 83 + n: **84 Intel** (little-endian IEEE), **85 DEC**
//!   (little-endian integers, VAX F-floats), **86 MIPS** (big-endian IEEE). The processor type is the
//!   only place that says how every integer and float of the file, header included, is encoded. Then
//!   come records, one after the other: a name length (signed byte; negative = locked), a group id
//!   (signed byte; **negative = a group**, positive = a parameter of the group with that id), the
//!   name, a 16-bit offset from that offset word to the next record (**0 = last record**), then for a
//!   group a description (length byte + text), and for a parameter a type byte (**-1 char, 1 byte,
//!   2 int16, 4 float**), a dimension count, the dimensions (one unsigned byte each, first one
//!   varying fastest, so a char array of `[len, n]` is `n` strings of `len` characters), the data and
//!   a description. All of it is exposed as a typed [`C3dParameters`], looked up by
//!   `get("POINT", "LABELS")`.
//! - **Data section**, from block `POINT:DATA_START`: frame after frame, each frame holding for every
//!   point X, Y, Z and a fourth word, then the analog samples (`ANALOG:USED` channels × samples per
//!   frame), all int16 or all float. In integer files the coordinates are multiplied by
//!   `POINT:SCALE`; in float files they are stored as is. The fourth word, as a signed 16-bit integer
//!   (float files store that integer's value as a float), holds the camera mask in its high byte and
//!   the residual in its low byte; **a negative word marks the sample invalid** (occluded).
//!
//! Parameters are the master copy of the header fields (the header repeats them for quick access);
//! where the two disagree, the parameter value is used unless it does not fit the file while the
//! header value does, and a warning is recorded either way in `metadata["warnings"]`.
//!
//! The reader keeps every point, model outputs included (Plug-in Gait stores angles, forces and
//! powers as points; [`C3dParameters::model_output_labels`] names them), converts `POINT:UNITS`
//! (mm, cm, m) to metres, keeps the C3D frame number of the first frame in
//! [`Recording::first_frame`], and takes the up axis from `POINT:Y_SCREEN` (the axis pointing up on
//! the screen: `"+Z"` means Z up; Z when absent). It never panics and never allocates from an
//! unchecked field: every count is checked against the length of the file before anything is
//! allocated for it, and every error names the file and a byte offset.
//!
//! The writer writes Intel float files (other encodings through [`C3dWriteOptions`]): one parameter
//! section with POINT (USED, LABELS, DESCRIPTIONS, UNITS, RATE, SCALE, DATA_START, FRAMES, X_SCREEN,
//! Y_SCREEN), TRIAL, a minimal ANALOG group (no channels) and MANUFACTURER; invalid samples are written
//! with zero coordinates and a fourth word of -1.
//!
//! ```
//! use primo::recordings::{c3d, Recording, Sample};
//! use glam::DVec3;
//! use std::path::Path;
//!
//! let mut rec = Recording::new(vec!["LASI".into(), "RASI".into()], 0, 100.0);
//! rec.push_frame(&[Sample::at(DVec3::new(0.1, 0.2, 0.9)), Sample::MISSING]);
//! let bytes = c3d::encode_c3d(&rec, &c3d::C3dWriteOptions::default(), Path::new("mem.c3d")).unwrap();
//! let file = c3d::parse_c3d(&bytes, Path::new("mem.c3d")).unwrap();
//! assert_eq!(file.parameters.get("POINT", "LABELS").unwrap().strings(), ["LASI", "RASI"]);
//! assert!(file.recording.sample(0, 0).valid && !file.recording.sample(0, 1).valid);
//! assert!((file.recording.sample(0, 0).position - DVec3::new(0.1, 0.2, 0.9)).length() < 1e-6);
//! ```

use super::{parse_units, Implausible, Location, Recording, RecordingError, Sample, MAX_SENSORS};
use crate::skeleton::UpAxis;
use glam::DVec3;
use std::collections::BTreeSet;
use std::path::Path;

mod write;
pub use write::{encode_c3d, write_c3d, write_c3d_with, C3dWriteOptions};

const BLOCK: usize = 512;
/// The second byte of a C3D file.
const KEY: u8 = 0x50;

/// How the numbers of a C3D file are encoded (byte 4 of the parameter section).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Processor {
    /// Little-endian integers, IEEE floats (84).
    #[default]
    Intel,
    /// Little-endian integers, VAX F-floats (85).
    Dec,
    /// Big-endian integers and IEEE floats (86).
    Mips,
}

impl Processor {
    fn from_byte(b: u8) -> Option<Self> {
        match b {
            84 => Some(Processor::Intel),
            85 => Some(Processor::Dec),
            86 => Some(Processor::Mips),
            _ => None,
        }
    }
    fn byte(self) -> u8 {
        match self {
            Processor::Intel => 84,
            Processor::Dec => 85,
            Processor::Mips => 86,
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Processor::Intel => "intel",
            Processor::Dec => "dec",
            Processor::Mips => "mips",
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Number encodings
// ---------------------------------------------------------------------------------------------

fn decode_i16(p: Processor, b: &[u8]) -> i16 {
    match *b {
        [x, y] if p == Processor::Mips => i16::from_be_bytes([x, y]),
        [x, y] => i16::from_le_bytes([x, y]),
        _ => 0,
    }
}

fn decode_f32(p: Processor, b: &[u8]) -> f64 {
    let [b0, b1, b2, b3] = match *b {
        [b0, b1, b2, b3] => [b0, b1, b2, b3],
        _ => return f64::NAN,
    };
    match p {
        Processor::Intel => f64::from(f32::from_le_bytes([b0, b1, b2, b3])),
        Processor::Mips => f64::from(f32::from_be_bytes([b0, b1, b2, b3])),
        Processor::Dec => dec_to_f64([b0, b1, b2, b3]),
    }
}

/// VAX F-float: two little-endian 16-bit words, the first holding the sign (bit 15), an exponent of
/// bias 128 (bits 14–7) and the top 7 bits of the fraction, the second the low 16 bits. The value is
/// `0.1fff… × 2^(e-128)` with a hidden leading 1, i.e. a quarter of what the same bits would mean as
/// an IEEE float; it is computed in f64 so that the whole DEC range (up to 2^127) converts exactly.
/// Exponent 0 is zero (or, with the sign set, a "reserved operand", returned as NaN).
fn dec_to_f64(b: [u8; 4]) -> f64 {
    let hi = u32::from(u16::from_le_bytes([b[0], b[1]]));
    let lo = u32::from(u16::from_le_bytes([b[2], b[3]]));
    let bits = (hi << 16) | lo;
    let sign = bits >> 31;
    let exp = ((bits >> 23) & 0xff) as i32;
    if exp == 0 {
        return if sign == 0 { 0.0 } else { f64::NAN };
    }
    let mantissa = f64::from((bits & 0x7f_ffff) | 0x80_0000);
    let v = mantissa * 2f64.powi(exp - 152);
    if sign == 0 {
        v
    } else {
        -v
    }
}

/// The inverse of [`dec_to_f64`] for values an f32 can hold; zero for what it cannot.
fn f64_to_dec(v: f64) -> [u8; 4] {
    let q = (v * 4.0) as f32;
    if v == 0.0 || !q.is_normal() {
        return [0; 4];
    }
    let bits = q.to_bits();
    let hi = ((bits >> 16) as u16).to_le_bytes();
    let lo = (bits as u16).to_le_bytes();
    [hi[0], hi[1], lo[0], lo[1]]
}

fn encode_i16(p: Processor, v: i16) -> [u8; 2] {
    match p {
        Processor::Mips => v.to_be_bytes(),
        _ => v.to_le_bytes(),
    }
}

fn encode_f32(p: Processor, v: f64) -> [u8; 4] {
    match p {
        Processor::Intel => (v as f32).to_le_bytes(),
        Processor::Mips => (v as f32).to_be_bytes(),
        Processor::Dec => f64_to_dec(v),
    }
}

fn err_at(path: &Path, offset: usize, message: impl Into<String>) -> RecordingError {
    RecordingError::format(path, Location::Byte(offset as u64), message)
}

/// Checked access to the bytes of a file: every read names its offset when it falls outside.
#[derive(Clone, Copy)]
struct Reader<'a> {
    data: &'a [u8],
    path: &'a Path,
    processor: Processor,
}

impl<'a> Reader<'a> {
    fn bytes(&self, offset: usize, len: usize, what: &str) -> Result<&'a [u8], RecordingError> {
        offset.checked_add(len).and_then(|end| self.data.get(offset..end)).ok_or_else(|| {
            err_at(
                self.path,
                offset,
                format!("{what}: {len} byte(s) needed here, but the file ends at byte {}", self.data.len()),
            )
        })
    }
    fn u8(&self, offset: usize, what: &str) -> Result<u8, RecordingError> {
        Ok(self.bytes(offset, 1, what)?.first().copied().unwrap_or(0))
    }
    fn i8(&self, offset: usize, what: &str) -> Result<i8, RecordingError> {
        Ok(self.u8(offset, what)? as i8)
    }
    fn i16(&self, offset: usize, what: &str) -> Result<i16, RecordingError> {
        Ok(decode_i16(self.processor, self.bytes(offset, 2, what)?))
    }
    fn u16(&self, offset: usize, what: &str) -> Result<u16, RecordingError> {
        Ok(self.i16(offset, what)? as u16)
    }
    fn f32(&self, offset: usize, what: &str) -> Result<f64, RecordingError> {
        Ok(decode_f32(self.processor, self.bytes(offset, 4, what)?))
    }
}

/// Text of C3D names and char parameters: UTF-8 when it is, else Latin-1 (one byte, one char).
fn decode_text(bytes: &[u8]) -> String {
    match std::str::from_utf8(bytes) {
        Ok(s) => s.to_string(),
        Err(_) => bytes.iter().map(|&b| char::from(b)).collect(),
    }
}

fn trim_label(s: &str) -> &str {
    s.trim_matches(|c: char| c.is_whitespace() || c == '\0')
}

// ---------------------------------------------------------------------------------------------
// Header and parameters
// ---------------------------------------------------------------------------------------------

/// The fields of the 512-byte header block, decoded with the file's processor type.
#[derive(Debug, Clone, PartialEq)]
pub struct C3dHeader {
    /// Block number (from 1) of the parameter section.
    pub parameter_block: u8,
    pub point_count: u16,
    /// Analog values per point frame (channels × samples per frame).
    pub analog_values_per_frame: u16,
    pub first_frame: u16,
    pub last_frame: u16,
    pub max_interpolation_gap: u16,
    /// Negative: float storage; positive: integers times this factor.
    pub scale: f64,
    pub data_start_block: u16,
    pub analog_samples_per_frame: u16,
    pub frame_rate: f64,
}

/// The value of one parameter, in storage order (first dimension fastest).
#[derive(Debug, Clone, PartialEq)]
pub enum C3dValue {
    /// Type -1: characters.
    Char(Vec<u8>),
    /// Type 1: bytes (unsigned).
    Byte(Vec<u8>),
    /// Type 2: 16-bit integers (some parameters, e.g. `POINT:USED`, are really unsigned).
    Int16(Vec<i16>),
    /// Type 4: floats.
    Float(Vec<f32>),
}

#[derive(Debug, Clone, PartialEq)]
pub struct C3dGroup {
    pub id: u8,
    pub name: String,
    pub description: String,
    pub locked: bool,
}

#[derive(Debug, Clone, PartialEq)]
pub struct C3dParameter {
    /// The id of the group this parameter belongs to.
    pub group_id: u8,
    pub name: String,
    pub description: String,
    pub locked: bool,
    /// Empty for a scalar.
    pub dimensions: Vec<usize>,
    pub value: C3dValue,
    /// Byte offset of the record in the file.
    pub offset: usize,
}

impl C3dParameter {
    /// Number of elements (characters for a char parameter).
    pub fn len(&self) -> usize {
        match &self.value {
            C3dValue::Char(v) | C3dValue::Byte(v) => v.len(),
            C3dValue::Int16(v) => v.len(),
            C3dValue::Float(v) => v.len(),
        }
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// The strings of a char parameter, trimmed: one per column of the first dimension (a `[21, 193]`
    /// array gives 193 strings, a `[7, 2, 4]` array 8), the whole text for a 0- or 1-dimensional one.
    /// Empty for other types.
    pub fn strings(&self) -> Vec<String> {
        let C3dValue::Char(bytes) = &self.value else { return Vec::new() };
        let width = match self.dimensions.as_slice() {
            [] | [_] => bytes.len(),
            [w, ..] => *w,
        };
        if width == 0 {
            return Vec::new();
        }
        bytes.chunks(width).map(|c| trim_label(&decode_text(c)).to_string()).collect()
    }
    /// The first string of a char parameter (trimmed).
    pub fn string(&self) -> Option<String> {
        self.strings().into_iter().next()
    }
    /// The values of a numeric parameter as f64 (bytes unsigned, int16 signed); empty for chars.
    pub fn f64s(&self) -> Vec<f64> {
        match &self.value {
            C3dValue::Char(_) => Vec::new(),
            C3dValue::Byte(v) => v.iter().map(|&x| f64::from(x)).collect(),
            C3dValue::Int16(v) => v.iter().map(|&x| f64::from(x)).collect(),
            C3dValue::Float(v) => v.iter().map(|&x| f64::from(x)).collect(),
        }
    }
    pub fn first_f64(&self) -> Option<f64> {
        self.f64s().first().copied()
    }
    /// The values as unsigned 16-bit counts: int16 reinterpreted (C3D writers store counts above
    /// 32767 that way), floats kept when they are whole and in range.
    pub fn u16s(&self) -> Vec<u16> {
        match &self.value {
            C3dValue::Char(_) => Vec::new(),
            C3dValue::Byte(v) => v.iter().map(|&x| u16::from(x)).collect(),
            C3dValue::Int16(v) => v.iter().map(|&x| x as u16).collect(),
            C3dValue::Float(v) => {
                v.iter().filter(|x| x.fract() == 0.0 && (0.0..=65535.0).contains(*x)).map(|&x| x as u16).collect()
            }
        }
    }
    /// A count: int16 as unsigned, or a whole non-negative float (of any size).
    pub fn first_count(&self) -> Option<u64> {
        match &self.value {
            C3dValue::Float(v) => {
                v.first().filter(|x| x.fract() == 0.0 && **x >= 0.0 && **x < 4.0e9).map(|&x| x as u64)
            }
            _ => self.u16s().first().map(|&x| u64::from(x)),
        }
    }
}

/// All groups and parameters of a file.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct C3dParameters {
    pub processor: Processor,
    pub groups: Vec<C3dGroup>,
    pub parameters: Vec<C3dParameter>,
}

impl C3dParameters {
    /// A group by name (case-insensitive).
    pub fn group(&self, name: &str) -> Option<&C3dGroup> {
        self.groups.iter().find(|g| g.name.eq_ignore_ascii_case(name))
    }
    /// The parameters of every group of that name (a file may repeat a group name).
    pub fn in_group<'a>(&'a self, group: &str) -> impl Iterator<Item = &'a C3dParameter> + 'a {
        let ids: Vec<u8> = self.groups.iter().filter(|g| g.name.eq_ignore_ascii_case(group)).map(|g| g.id).collect();
        self.parameters.iter().filter(move |p| ids.contains(&p.group_id))
    }
    /// `GROUP:PARAMETER`, case-insensitive; the first one where a file repeats it.
    pub fn get(&self, group: &str, name: &str) -> Option<&C3dParameter> {
        self.in_group(group).find(|p| p.name.eq_ignore_ascii_case(name))
    }
    /// The labels of `GROUP:NAME`, `NAME2`, `NAME3`, ... concatenated (C3D splits arrays of more
    /// than 255 strings that way).
    pub fn strings_continued(&self, group: &str, name: &str) -> Vec<String> {
        let mut out = match self.get(group, name) {
            Some(p) => p.strings(),
            None => return Vec::new(),
        };
        for k in 2.. {
            match self.get(group, &format!("{name}{k}")) {
                Some(p) => out.extend(p.strings()),
                None => break,
            }
        }
        out
    }
    /// Labels of points that are model outputs rather than markers: the lists named by
    /// `POINT:TYPE_GROUPS` (e.g. `ANGLES`, `FORCES`, `MOMENTS`, `POWERS`), or those four names when
    /// the file has no `TYPE_GROUPS`.
    pub fn model_output_labels(&self) -> BTreeSet<String> {
        let mut lists: Vec<String> = match self.get("POINT", "TYPE_GROUPS") {
            // Pairs of (parameter name, type name).
            Some(p) => p.strings().chunks(2).filter_map(|pair| pair.first().cloned()).collect(),
            None => Vec::new(),
        };
        if lists.is_empty() {
            lists = ["ANGLES", "FORCES", "MOMENTS", "POWERS"].iter().map(|s| s.to_string()).collect();
        }
        lists.iter().filter(|l| !l.is_empty()).flat_map(|l| self.strings_continued("POINT", l)).collect()
    }
}

/// Everything read from a C3D file.
#[derive(Debug, Clone)]
pub struct C3dFile {
    pub header: C3dHeader,
    pub parameters: C3dParameters,
    pub recording: Recording,
    /// Repairs and inconsistencies found (also in `recording.metadata["warnings"]`).
    pub warnings: Vec<String>,
}

fn read_header(r: &Reader) -> Result<C3dHeader, RecordingError> {
    Ok(C3dHeader {
        parameter_block: r.u8(0, "header")?,
        point_count: r.u16(2, "header point count")?,
        analog_values_per_frame: r.u16(4, "header analog count")?,
        first_frame: r.u16(6, "header first frame")?,
        last_frame: r.u16(8, "header last frame")?,
        max_interpolation_gap: r.u16(10, "header")?,
        scale: r.f32(12, "header scale factor")?,
        data_start_block: r.u16(16, "header data start")?,
        analog_samples_per_frame: r.u16(18, "header analog samples per frame")?,
        frame_rate: r.f32(20, "header frame rate")?,
    })
}

/// Reads the parameter records from `start` (the 4-byte section header). A malformed record stops
/// the walk with a warning (what was read before it is kept): real files carry junk after the last
/// record often enough, and the caller checks that what it needs is there.
///
/// What the walk allocates is bounded by the section, never by the square of the file: records may
/// not overlap (each "offset to next" must point past the record's data, so every byte is copied at
/// most once; only the last record's data may run past the section's end), and the section is at
/// most 255 blocks (its count is one byte). A count of 0 (seen
/// in the wild) means the writer did not fill it in: the section then ends at the data section when
/// the header places that after it, and after 255 blocks at most.
fn read_parameters(r: &Reader, start: usize, warnings: &mut Vec<String>) -> Result<C3dParameters, RecordingError> {
    let blocks = usize::from(r.u8(start + 2, "parameter section header")?);
    let file_len = r.data.len();
    let section_end = if blocks == 0 {
        let data_start = usize::from(r.u16(16, "header data start")?).saturating_sub(1) * BLOCK;
        let limit = if data_start > start { data_start } else { file_len };
        limit.min(start + usize::from(u8::MAX) * BLOCK).min(file_len)
    } else {
        (start + blocks * BLOCK).min(file_len)
    };
    let mut params = C3dParameters { processor: r.processor, ..Default::default() };
    let mut pos = start + 4;
    while pos + 2 <= section_end {
        match read_record(r, pos, &mut params) {
            Ok(Some(next)) if next < section_end => pos = next,
            Ok(_) => break,
            Err(e) => {
                warnings.push(format!("parameter section: stopped at a malformed record ({e})"));
                break;
            }
        }
    }
    Ok(params)
}

/// Reads one group or parameter record at `pos`; returns the position of the next one, or `None` at
/// the end of the section.
fn read_record(r: &Reader, pos: usize, params: &mut C3dParameters) -> Result<Option<usize>, RecordingError> {
    let name_len_raw = r.i8(pos, "parameter record")?;
    if name_len_raw == 0 {
        return Ok(None);
    }
    let id = r.i8(pos + 1, "parameter record group id")?;
    if id == 0 {
        return Err(err_at(r.path, pos + 1, "parameter record with group id 0"));
    }
    let name_len = usize::from(name_len_raw.unsigned_abs());
    let name = decode_text(r.bytes(pos + 2, name_len, "parameter name")?);
    let name = trim_label(&name).to_string();
    let offset_pos = pos + 2 + name_len;
    let offset = usize::from(r.u16(offset_pos, "parameter record offset")?);
    let locked = name_len_raw < 0;
    let next = (offset != 0).then_some(offset_pos + offset);
    // The description is the last part of a record: one the next record overlaps is taken as absent.
    let description_at = |at: usize| -> String {
        let Ok(n) = r.u8(at, "parameter description length") else { return String::new() };
        let end = at + 1 + usize::from(n);
        if next.is_some_and(|next| next < end) {
            return String::new();
        }
        r.bytes(at + 1, usize::from(n), "").map(decode_text).unwrap_or_default()
    };
    let mut at = offset_pos + 2;
    if id < 0 {
        if next.is_some_and(|next| next < at) {
            return Err(err_at(r.path, offset_pos, format!("group '{name}': the next record overlaps this one")));
        }
        let description = description_at(at);
        params.groups.push(C3dGroup {
            id: id.unsigned_abs(),
            name,
            description: trim_label(&description).to_string(),
            locked,
        });
    } else {
        let ty = r.i8(at, "parameter type")?;
        let elem_size = match ty {
            -1 | 1 => 1,
            2 => 2,
            4 => 4,
            other => return Err(err_at(r.path, at, format!("parameter '{name}': unknown type {other}"))),
        };
        let ndims = usize::from(r.u8(at + 1, "parameter dimension count")?);
        let dimensions: Vec<usize> =
            r.bytes(at + 2, ndims, "parameter dimensions")?.iter().map(|&d| usize::from(d)).collect();
        at += 2 + ndims;
        // At most 255 dimensions of at most 255: the product is checked before anything is read.
        let count = dimensions.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d));
        let size = count.and_then(|c| c.checked_mul(elem_size));
        let (Some(_), Some(size)) = (count, size) else {
            return Err(err_at(r.path, at, format!("parameter '{name}': dimensions {dimensions:?} overflow")));
        };
        let data = r.bytes(at, size, &format!("parameter '{name}' data"))?;
        if let Some(next) = next.filter(|&next| next < at + size) {
            return Err(err_at(
                r.path,
                offset_pos,
                format!(
                    "parameter '{name}': the next record (byte {next}) starts inside this one's data (bytes {at}..{})",
                    at + size
                ),
            ));
        }
        let p = r.processor;
        let value = match ty {
            -1 => C3dValue::Char(data.to_vec()),
            1 => C3dValue::Byte(data.to_vec()),
            2 => C3dValue::Int16(data.chunks_exact(2).map(|c| decode_i16(p, c)).collect()),
            _ => C3dValue::Float(data.chunks_exact(4).map(|c| decode_f32(p, c) as f32).collect()),
        };
        at += size;
        // The description is optional in practice: a record that ends at its data is accepted.
        let description = description_at(at);
        params.parameters.push(C3dParameter {
            group_id: id.unsigned_abs(),
            name,
            description: trim_label(&description).to_string(),
            locked,
            dimensions,
            value,
            offset: pos,
        });
    }
    Ok(next)
}

// ---------------------------------------------------------------------------------------------
// Reading
// ---------------------------------------------------------------------------------------------

/// Reads the points of a C3D file as a [`Recording`] (metres).
pub fn read_c3d(path: &Path) -> Result<Recording, RecordingError> {
    let bytes = std::fs::read(path).map_err(|e| RecordingError::io(path, e))?;
    read_c3d_bytes(&bytes, path)
}

/// Reads the points of C3D bytes; `path_for_errors` only names the source in messages.
pub fn read_c3d_bytes(bytes: &[u8], path_for_errors: &Path) -> Result<Recording, RecordingError> {
    parse_c3d(bytes, path_for_errors).map(|f| f.recording)
}

/// Reads a C3D file with its header and parameters.
pub fn read_c3d_file(path: &Path) -> Result<C3dFile, RecordingError> {
    let bytes = std::fs::read(path).map_err(|e| RecordingError::io(path, e))?;
    parse_c3d(&bytes, path)
}

/// Where the point data are and how they are laid out.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Layout {
    points: usize,
    analog_values: usize,
    float: bool,
    data_start_block: usize,
    frames: usize,
}

impl std::fmt::Display for Layout {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} points, {} analog values, {} storage, data at block {}, {} frames",
            self.points,
            self.analog_values,
            if self.float { "float" } else { "integer" },
            self.data_start_block,
            self.frames
        )
    }
}

impl Layout {
    fn point_bytes(&self) -> usize {
        if self.float {
            16
        } else {
            8
        }
    }
    fn frame_bytes(&self) -> Option<usize> {
        let word = if self.float { 4 } else { 2 };
        self.points.checked_mul(self.point_bytes())?.checked_add(self.analog_values.checked_mul(word)?)
    }
    fn data_start(&self) -> Option<usize> {
        self.data_start_block.checked_sub(1)?.checked_mul(BLOCK)
    }
    /// The end of the data section, if it lies within a file of `len` bytes.
    fn end_within(&self, len: usize, parameter_start: usize) -> Option<usize> {
        // With no frames the data do not bound the point count (one label is allocated per point).
        if self.points > MAX_SENSORS {
            return None;
        }
        let start = self.data_start()?;
        if start <= parameter_start {
            return None;
        }
        let end = start.checked_add(self.frames.checked_mul(self.frame_bytes()?)?)?;
        (end <= len).then_some(end)
    }
}

/// Reads C3D bytes completely: header, parameters and points.
pub fn parse_c3d(bytes: &[u8], path: &Path) -> Result<C3dFile, RecordingError> {
    if bytes.len() < BLOCK {
        return Err(err_at(
            path,
            bytes.len(),
            format!("not a C3D file: {} bytes, shorter than the 512-byte header", bytes.len()),
        ));
    }
    let key = bytes.get(1).copied().unwrap_or(0);
    if key != KEY {
        return Err(err_at(path, 1, format!("not a C3D file: byte 1 is 0x{key:02x}, expected 0x50")));
    }
    let parameter_block = usize::from(bytes.first().copied().unwrap_or(0));
    if parameter_block < 2 {
        return Err(err_at(path, 0, format!("parameter section at block {parameter_block} (must be 2 or more)")));
    }
    let parameter_start = (parameter_block - 1) * BLOCK;
    let probe = Reader { data: bytes, path, processor: Processor::Intel };
    let proc_byte = probe.u8(parameter_start + 3, "parameter section header (processor type)")?;
    let processor = Processor::from_byte(proc_byte).ok_or_else(|| {
        err_at(path, parameter_start + 3, format!("unknown processor type {proc_byte} (expected 84, 85 or 86)"))
    })?;
    let r = Reader { data: bytes, path, processor };
    let header = read_header(&r)?;
    let mut warnings = Vec::new();
    let parameters = read_parameters(&r, parameter_start, &mut warnings)?;
    let recording = build_recording(&r, &header, &parameters, parameter_start, &mut warnings)?;
    Ok(C3dFile { header, parameters, recording, warnings })
}

fn finite_positive(v: Option<f64>) -> Option<f64> {
    v.filter(|x| x.is_finite() && *x > 0.0)
}

/// Frame count and first frame number. The header holds 16-bit frame numbers; longer trials
/// saturate it and keep the real numbers in `TRIAL:ACTUAL_START_FIELD` / `ACTUAL_END_FIELD`, two
/// 16-bit words each (low word first).
fn frame_range(header: &C3dHeader, params: &C3dParameters, warnings: &mut Vec<String>) -> (u64, i64) {
    let first = u64::from(header.first_frame);
    let last = u64::from(header.last_frame);
    let header_frames = if last >= first { last - first + 1 } else { 0 };
    let field = |name: &str| -> Option<u64> {
        let w = params.get("TRIAL", name)?.u16s();
        match w.as_slice() {
            [lo, hi, ..] => Some(u64::from(*lo) | (u64::from(*hi) << 16)),
            [lo] => Some(u64::from(*lo)),
            [] => None,
        }
    };
    let trial = match (field("ACTUAL_START_FIELD"), field("ACTUAL_END_FIELD")) {
        (Some(s), Some(e)) if e >= s && s > 0 => Some((s, e - s + 1)),
        _ => None,
    };
    let point_frames = params.get("POINT", "FRAMES").and_then(|p| p.first_count());
    if header.last_frame == u16::MAX || header_frames == 0 {
        if let Some((s, n)) = trial {
            return (n, s as i64);
        }
        if let Some(n) = point_frames.filter(|&n| n > 0) {
            return (n, first.max(1) as i64);
        }
    }
    if let Some((_, n)) = trial.filter(|&(_, n)| n != header_frames) {
        warnings.push(format!(
            "header frames {first}..{last} ({header_frames} frames) disagree with TRIAL:ACTUAL_*_FIELD ({n}); using the header"
        ));
    }
    (header_frames, first as i64)
}

fn build_recording(
    r: &Reader,
    header: &C3dHeader,
    params: &C3dParameters,
    parameter_start: usize,
    warnings: &mut Vec<String>,
) -> Result<Recording, RecordingError> {
    let path = r.path;
    let len = r.data.len();
    let point = |name: &str| params.get("POINT", name);

    // Frame rate: POINT:RATE, else the header.
    let rate = finite_positive(point("RATE").and_then(|p| p.first_f64()))
        .or_else(|| finite_positive(Some(header.frame_rate)))
        .ok_or_else(|| {
            err_at(path, 20, format!("no valid frame rate (header {}, no usable POINT:RATE)", header.frame_rate))
        })?;
    if let Some(pr) = finite_positive(point("RATE").and_then(|p| p.first_f64())) {
        if (pr - header.frame_rate).abs() > 1e-3 * pr {
            warnings
                .push(format!("POINT:RATE {pr} differs from the header rate {}; using POINT:RATE", header.frame_rate));
        }
    }

    let scale_param = point("SCALE").and_then(|p| p.first_f64()).filter(|s| s.is_finite());
    let scale = scale_param.unwrap_or(header.scale);
    if !scale.is_finite() {
        return Err(err_at(path, 12, format!("scale factor {scale} is not a number")));
    }

    let (frames, first_frame) = frame_range(header, params, warnings);
    let frames = usize::try_from(frames).unwrap_or(usize::MAX);

    // Analog values per frame: ANALOG:USED channels × samples per frame.
    // Samples per frame: ANALOG:RATE / POINT:RATE when that is a whole number, else header word 10.
    let analog_spf = finite_positive(params.get("ANALOG", "RATE").and_then(|p| p.first_f64()))
        .map(|ar| ar / rate)
        .filter(|ratio| (ratio - ratio.round()).abs() < 1e-6 && (0.0..=65535.0).contains(ratio))
        .map_or(usize::from(header.analog_samples_per_frame), |ratio| ratio.round() as usize);
    let analog_used = params.get("ANALOG", "USED").and_then(|p| p.first_count());

    // The parameter layout first, the header's as a fallback when the former does not fit the file.
    let from_params = Layout {
        points: point("USED").and_then(|p| p.first_count()).map_or(usize::from(header.point_count), |n| n as usize),
        analog_values: analog_used
            .map_or(usize::from(header.analog_values_per_frame), |c| (c as usize).saturating_mul(analog_spf)),
        float: scale < 0.0,
        data_start_block: point("DATA_START")
            .and_then(|p| p.first_count())
            .map_or(usize::from(header.data_start_block), |n| n as usize),
        frames,
    };
    let from_header = Layout {
        points: usize::from(header.point_count),
        analog_values: usize::from(header.analog_values_per_frame),
        float: header.scale < 0.0,
        data_start_block: usize::from(header.data_start_block),
        frames,
    };
    let (layout, data_end) = match from_params.end_within(len, parameter_start) {
        Some(end) => (from_params, end),
        None => match from_header.end_within(len, parameter_start) {
            Some(end) => {
                warnings.push(format!(
                    "the parameters ({from_params}) do not fit the file; using the header ({from_header})"
                ));
                (from_header, end)
            }
            None => return Err(layout_error(path, len, parameter_start, &from_params)),
        },
    };
    if layout == from_params && from_params != from_header {
        warnings.push(format!(
            "the header ({from_header}) differs from the parameters ({from_params}); using the parameters"
        ));
    }

    // Units.
    let (units_m, units) = match point("UNITS").and_then(|p| p.string()) {
        Some(u) => match parse_units(&u) {
            Some(m) => (m, u),
            None => {
                warnings.push(format!("POINT:UNITS '{u}' not understood; assuming mm"));
                (0.001, "mm".to_string())
            }
        },
        None => {
            warnings.push("no POINT:UNITS; assuming mm".into());
            (0.001, "mm".to_string())
        }
    };

    // Labels (LABELS, LABELS2, ...), one per point.
    let mut labels = params.strings_continued("POINT", "LABELS");
    labels.truncate(layout.points);
    let named = labels.len();
    let mut unnamed = 0;
    labels.resize(layout.points, String::new());
    for (i, l) in labels.iter_mut().enumerate() {
        if l.is_empty() {
            *l = format!("point{}", i + 1);
            unnamed += 1;
        }
    }
    if unnamed > 0 {
        warnings.push(format!(
            "{unnamed} of {} points have no label (POINT:LABELS gives {named}); named pointN",
            layout.points
        ));
    }

    let up = match point("Y_SCREEN").and_then(|p| p.string()).map(|s| s.to_ascii_uppercase()) {
        Some(s) if s.contains('X') => UpAxis::X,
        Some(s) if s.contains('Y') => UpAxis::Y,
        _ => UpAxis::Z,
    };

    // Points.
    let mut rec = Recording::new(labels, 0, rate);
    rec.first_frame = first_frame;
    rec.source_units = units;
    rec.up = up;
    let start = layout.data_start().unwrap_or(0);
    let frame_bytes = layout.frame_bytes().unwrap_or(0);
    if layout.points > 0 && frame_bytes > 0 {
        let data = r.bytes(start, data_end.saturating_sub(start), "data section")?;
        let p = r.processor;
        let point_bytes = layout.point_bytes();
        let points_len = layout.points * point_bytes;
        let int_scale = scale * units_m;
        let mut frame_samples = Vec::with_capacity(layout.points);
        let mut implausible = Implausible::default();
        // Every frame fits the file (checked above): reserving them all costs 72 bytes of memory
        // per 8 or 16 bytes read, and saves the copies of a growing vector.
        rec.reserve_frames(data.len() / frame_bytes);
        for (index, frame) in data.chunks_exact(frame_bytes).enumerate() {
            frame_samples.clear();
            let Some(point_data) = frame.get(..points_len) else { break };
            for w in point_data.chunks_exact(point_bytes) {
                let sample = if layout.float {
                    let c = |i: usize| decode_f32(p, w.get(4 * i..4 * i + 4).unwrap_or(&[]));
                    // The fourth word is the value of the residual/camera integer, as a float.
                    let (x, y, z, res) = (c(0), c(1), c(2), c(3));
                    let pos = DVec3::new(x, y, z) * units_m;
                    if res.trunc() >= 0.0 && pos.is_finite() {
                        Sample::at(pos)
                    } else {
                        Sample::MISSING
                    }
                } else {
                    let c = |i: usize| decode_i16(p, w.get(2 * i..2 * i + 2).unwrap_or(&[]));
                    let pos = DVec3::new(f64::from(c(0)), f64::from(c(1)), f64::from(c(2))) * int_scale;
                    if c(3) >= 0 {
                        Sample::at(pos)
                    } else {
                        Sample::MISSING
                    }
                };
                frame_samples.push(implausible.check(sample, || Location::Byte((start + index * frame_bytes) as u64)));
            }
            if frame_samples.len() == layout.points {
                rec.push_frame(&frame_samples);
            }
        }
        warnings.extend(implausible.warning());
    }

    let md = &mut rec.metadata;
    md.insert("format".into(), "c3d".into());
    md.insert("c3d.processor".into(), r.processor.name().into());
    md.insert("c3d.storage".into(), if layout.float { "float" } else { "integer" }.into());
    md.insert("c3d.analog_values_per_frame".into(), layout.analog_values.to_string());
    if let Some(a) = finite_positive(params.get("ANALOG", "RATE").and_then(|p| p.first_f64())) {
        md.insert("c3d.analog_rate_hz".into(), a.to_string());
    }
    for (key, group, name) in [
        ("manufacturer", "MANUFACTURER", "COMPANY"),
        ("software", "MANUFACTURER", "SOFTWARE"),
        ("software_version", "MANUFACTURER", "VERSION_LABEL"),
        ("subject", "SUBJECTS", "NAMES"),
    ] {
        if let Some(v) = params.get(group, name).and_then(|p| p.string()).filter(|s| !s.is_empty()) {
            md.insert(key.into(), v);
        }
    }
    if !warnings.is_empty() {
        md.insert("warnings".into(), warnings.join("\n"));
    }
    Ok(rec)
}

fn layout_error(path: &Path, len: usize, parameter_start: usize, l: &Layout) -> RecordingError {
    if l.points > MAX_SENSORS {
        return err_at(path, 2, format!("{} points: more than the {MAX_SENSORS} a recording may hold", l.points));
    }
    let Some(start) = l.data_start().filter(|&s| s > parameter_start) else {
        return err_at(
            path,
            16,
            format!("data section at block {} is not after the parameter section", l.data_start_block),
        );
    };
    let Some(frame_bytes) = l.frame_bytes() else {
        return err_at(path, 2, format!("{} points and {} analog values overflow", l.points, l.analog_values));
    };
    let needed = (l.frames as u128) * (frame_bytes as u128) + start as u128;
    err_at(
        path,
        len,
        format!(
            "file ends at byte {len}, but {} frames of {} points and {} analog values ({frame_bytes} bytes each) \
             from byte {start} need {needed} bytes",
            l.frames, l.points, l.analog_values
        ),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn p() -> PathBuf {
        PathBuf::from("test.c3d")
    }

    fn sample_recording(points: usize, frames: usize) -> Recording {
        let names = (0..points).map(|i| format!("M{i}")).collect();
        let mut rec = Recording::new(names, 0, 120.0);
        rec.first_frame = 17;
        rec.source_units = "mm".into();
        for f in 0..frames {
            let row: Vec<Sample> = (0..points)
                .map(|i| {
                    if (i + f) % 5 == 0 {
                        Sample::MISSING
                    } else {
                        Sample::at(DVec3::new(i as f64 * 0.01 - 1.0, f as f64 * 0.003, 0.9 + 0.001 * i as f64))
                    }
                })
                .collect();
            rec.push_frame(&row);
        }
        rec
    }

    #[test]
    fn dec_float_known_values() {
        // 1.0 in VAX F: exponent 129, no fraction bits: word 0x4080.
        assert_eq!(dec_to_f64([0x80, 0x40, 0, 0]), 1.0);
        assert_eq!(dec_to_f64([0x80, 0xC0, 0, 0]), -1.0);
        assert_eq!(dec_to_f64([0, 0, 0, 0]), 0.0);
        assert!(dec_to_f64([0, 0x80, 0, 0]).is_nan());
        for v in [1.0, -2.5, 0.1, 1234.5678, -0.001, 3.0e30, 1.0e-30] {
            let back = dec_to_f64(f64_to_dec(v));
            assert!((back - v).abs() <= v.abs() * 1e-7, "{v} -> {back}");
        }
        // The largest DEC exponent, beyond what the IEEE reading of the same bits would allow.
        assert!(dec_to_f64([0xff, 0x7f, 0xff, 0xff]) > 1.0e38);
    }

    #[test]
    fn round_trips_every_encoding() {
        let rec = sample_recording(7, 23);
        for processor in [Processor::Intel, Processor::Dec, Processor::Mips] {
            for integer in [false, true] {
                let opts = C3dWriteOptions { processor, integer };
                let bytes = encode_c3d(&rec, &opts, &p()).unwrap();
                assert_eq!(bytes.len() % BLOCK, 0);
                let file = parse_c3d(&bytes, &p()).unwrap();
                let back = &file.recording;
                assert!(file.warnings.is_empty(), "{:?}", file.warnings);
                assert_eq!(back.sensor_names, rec.sensor_names);
                assert_eq!(back.frame_count(), 23);
                assert_eq!(back.first_frame, 17);
                assert_eq!(back.rate_hz, 120.0);
                assert_eq!(back.metadata["c3d.processor"], processor.name());
                let tol = if integer { 1e-4 } else { 1e-6 };
                for f in 0..23 {
                    for s in 0..7 {
                        let (a, b) = (rec.sample(f, s), back.sample(f, s));
                        assert_eq!(a.valid, b.valid, "{processor:?} {integer} {f} {s}");
                        if a.valid {
                            assert!((a.position - b.position).length() < tol, "{:?} {:?}", a.position, b.position);
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn more_than_255_labels_continue() {
        let rec = sample_recording(300, 2);
        let bytes = encode_c3d(&rec, &C3dWriteOptions::default(), &p()).unwrap();
        let file = parse_c3d(&bytes, &p()).unwrap();
        assert_eq!(file.parameters.get("POINT", "LABELS").unwrap().strings().len(), 255);
        assert_eq!(file.parameters.get("point", "labels2").unwrap().strings().len(), 45);
        assert_eq!(file.recording.sensor_names, rec.sensor_names);
        assert_eq!(file.parameters.get("POINT", "USED").unwrap().first_count(), Some(300));
    }

    #[test]
    fn multi_dimensional_char_arrays() {
        let param = C3dParameter {
            group_id: 1,
            name: "TYPE_GROUPS".into(),
            description: String::new(),
            locked: false,
            dimensions: vec![7, 2, 2],
            value: C3dValue::Char(b"ANGLES ANGLE  POWERS POWER  ".to_vec()),
            offset: 0,
        };
        assert_eq!(param.strings(), ["ANGLES", "ANGLE", "POWERS", "POWER"]);
    }

    #[test]
    fn huge_counts_are_refused_before_allocating() {
        let rec = sample_recording(3, 4);
        let mut bytes = encode_c3d(&rec, &C3dWriteOptions::default(), &p()).unwrap();
        // Header: 65535 points and last frame 65534; parameters: change POINT:USED too.
        bytes[2..4].copy_from_slice(&u16::MAX.to_le_bytes());
        bytes[8..10].copy_from_slice(&65534u16.to_le_bytes());
        let file = parse_c3d(&bytes, &p());
        let e = file.unwrap_err().to_string();
        assert!(e.contains("test.c3d") && e.contains("byte"), "{e}");
    }

    #[test]
    fn rejects_non_c3d() {
        assert!(parse_c3d(b"hello", &p()).unwrap_err().to_string().contains("byte 5"));
        let zeros = vec![0u8; 2048];
        assert!(parse_c3d(&zeros, &p()).is_err());
    }

    #[test]
    fn empty_recording_round_trips() {
        let rec = Recording::new(vec!["A".into()], 0, 60.0);
        let bytes = encode_c3d(&rec, &C3dWriteOptions::default(), &p()).unwrap();
        let back = parse_c3d(&bytes, &p()).unwrap().recording;
        assert_eq!(back.sensor_names, ["A"]);
        assert_eq!(back.frame_count(), 0);
    }

    #[test]
    fn up_axis_round_trips() {
        for up in [UpAxis::X, UpAxis::Y, UpAxis::Z] {
            let mut rec = sample_recording(2, 2);
            rec.up = up;
            let bytes = encode_c3d(&rec, &C3dWriteOptions::default(), &p()).unwrap();
            assert_eq!(parse_c3d(&bytes, &p()).unwrap().recording.up, up);
        }
    }
}
