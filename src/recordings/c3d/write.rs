//! Writing C3D files: the header, the parameter section (groups POINT, ANALOG, TRIAL, MANUFACTURER)
//! and the point data, in any processor's byte order, as floats or scaled 16-bit integers. The
//! reader (the parent module) reads back everything written here; its tests check the round trip.

use super::{encode_f32, encode_i16, Processor, BLOCK, KEY};
use crate::recordings::{parse_units, Recording, RecordingError};
use crate::skeleton::UpAxis;
use glam::DVec3;
use std::path::Path;

/// How [`write_c3d_with`] encodes a file. The default (Intel, float) is what [`write_c3d`] writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct C3dWriteOptions {
    pub processor: Processor,
    /// Scaled 16-bit integers instead of floats (resolution: the largest coordinate / 32000).
    pub integer: bool,
}

/// Writes a recording as an Intel, float C3D file (lengths in mm, or m when the source was in m).
pub fn write_c3d(path: &Path, rec: &Recording) -> Result<(), RecordingError> {
    write_c3d_with(path, rec, &C3dWriteOptions::default())
}

pub fn write_c3d_with(path: &Path, rec: &Recording, options: &C3dWriteOptions) -> Result<(), RecordingError> {
    let bytes = encode_c3d(rec, options, path)?;
    std::fs::write(path, bytes).map_err(|e| RecordingError::io(path, e))
}

/// Builds the parameter records of one section.
struct ParamWriter {
    p: Processor,
    out: Vec<u8>,
    /// Position of the offset word of the last record written.
    last_offset: Option<usize>,
}

impl ParamWriter {
    fn record(&mut self, name: &str, id: i8, body: &[u8], desc: &str) -> Result<(), String> {
        let name = name.as_bytes();
        let desc = desc.as_bytes();
        if name.is_empty() || name.len() > 127 || desc.len() > 255 {
            return Err(format!("parameter name or description too long: {}", String::from_utf8_lossy(name)));
        }
        self.out.push(name.len() as u8);
        self.out.push(id as u8);
        self.out.extend_from_slice(name);
        let offset_pos = self.out.len();
        let offset = 2 + body.len() + 1 + desc.len();
        let offset =
            u16::try_from(offset).map_err(|_| format!("parameter {} too large", String::from_utf8_lossy(name)))?;
        self.out.extend_from_slice(&encode_i16(self.p, offset as i16));
        self.out.extend_from_slice(body);
        self.out.push(desc.len() as u8);
        self.out.extend_from_slice(desc);
        self.last_offset = Some(offset_pos);
        Ok(())
    }
    fn group(&mut self, id: u8, name: &str, desc: &str) -> Result<(), String> {
        self.record(name, -(id as i8), &[], desc)
    }
    fn param(&mut self, group: u8, name: &str, ty: i8, dims: &[usize], data: &[u8], desc: &str) -> Result<(), String> {
        let mut body = vec![ty as u8, dims.len() as u8];
        for &d in dims {
            body.push(u8::try_from(d).map_err(|_| format!("parameter {name}: dimension {d} exceeds 255"))?);
        }
        body.extend_from_slice(data);
        self.record(name, group as i8, &body, desc)
    }
    fn int(&mut self, group: u8, name: &str, v: i16, desc: &str) -> Result<(), String> {
        let data = encode_i16(self.p, v);
        self.param(group, name, 2, &[], &data, desc)
    }
    fn ints(&mut self, group: u8, name: &str, v: &[i16], desc: &str) -> Result<(), String> {
        let data: Vec<u8> = v.iter().flat_map(|&x| encode_i16(self.p, x)).collect();
        self.param(group, name, 2, &[v.len()], &data, desc)
    }
    fn float(&mut self, group: u8, name: &str, v: f64, desc: &str) -> Result<(), String> {
        let data = encode_f32(self.p, v);
        self.param(group, name, 4, &[], &data, desc)
    }
    fn text(&mut self, group: u8, name: &str, v: &str, desc: &str) -> Result<(), String> {
        self.param(group, name, -1, &[v.len()], v.as_bytes(), desc)
    }
    /// A `[width, n]` char array, space-padded.
    fn texts(&mut self, group: u8, name: &str, v: &[&str], desc: &str) -> Result<(), String> {
        let width = v.iter().map(|s| s.len()).max().unwrap_or(0).max(1);
        let mut data = Vec::with_capacity(width * v.len());
        for s in v {
            data.extend_from_slice(s.as_bytes());
            data.resize(data.len() + width - s.len(), b' ');
        }
        self.param(group, name, -1, &[width, v.len()], &data, desc)
    }
    /// Char arrays of more than 255 strings continue in NAME2, NAME3, ...
    fn texts_continued(&mut self, group: u8, name: &str, v: &[&str], desc: &str) -> Result<(), String> {
        if v.is_empty() {
            return self.texts(group, name, v, desc);
        }
        for (k, chunk) in v.chunks(255).enumerate() {
            let n = if k == 0 { name.to_string() } else { format!("{name}{}", k + 1) };
            self.texts(group, &n, chunk, desc)?;
        }
        Ok(())
    }
    /// The section with its 4-byte header, padded to whole blocks; the last record points to 0.
    fn finish(mut self) -> Result<Vec<u8>, String> {
        if let Some(pos) = self.last_offset {
            let zero = encode_i16(self.p, 0);
            if let Some(w) = self.out.get_mut(pos..pos + 2) {
                w.copy_from_slice(&zero);
            }
        }
        let total = 4 + self.out.len();
        let blocks = total.div_ceil(BLOCK);
        let blocks_byte =
            u8::try_from(blocks).map_err(|_| format!("parameter section needs {blocks} blocks (at most 255)"))?;
        let mut section = vec![1, KEY, blocks_byte, self.p.byte()];
        section.extend_from_slice(&self.out);
        section.resize(blocks * BLOCK, 0);
        Ok(section)
    }
}

/// Encodes a recording as C3D bytes; `path_for_errors` only names the target in messages.
pub fn encode_c3d(
    rec: &Recording,
    options: &C3dWriteOptions,
    path_for_errors: &Path,
) -> Result<Vec<u8>, RecordingError> {
    let path = path_for_errors;
    let unsupported = |message: String| RecordingError::Unsupported { path: path.to_path_buf(), message };
    let p = options.processor;
    let points = rec.sensor_count();
    let frames = rec.frame_count();
    let points16 = u16::try_from(points).map_err(|_| unsupported(format!("{points} points (C3D holds 65535)")))?;
    if !(rec.rate_hz.is_finite() && rec.rate_hz > 0.0) {
        return Err(unsupported(format!("frame rate {} (C3D needs a positive rate)", rec.rate_hz)));
    }
    let in_metres = parse_units(&rec.source_units) == Some(1.0);
    let (units, units_m) = if in_metres { ("m", 1.0) } else { ("mm", 0.001) };

    // The scale's magnitude is the integer resolution (largest coordinate / 32000, as the format
    // asks, so that the file can be converted to integers); its sign says "float" in float files.
    let mut max_abs: f64 = 0.0;
    for f in 0..frames {
        for s in rec.frame(f) {
            if s.valid && s.position.is_finite() {
                max_abs = max_abs.max(s.position.abs().max_element() / units_m);
            }
        }
    }
    let resolution = if max_abs > 0.0 { max_abs / 32000.0 } else { 1.0 };
    // Stored as f32: use the f32 value everywhere so that integer coordinates decode consistently.
    let resolution = f64::from(resolution as f32);
    let scale = if options.integer { resolution } else { -resolution };

    let first = u32::try_from(rec.first_frame).ok().filter(|&f| f >= 1).unwrap_or(1);
    // Zero frames: last = first - 1, which the reader takes as an empty trial.
    let last = u64::from(first) + frames as u64 - 1;
    let last32 = u32::try_from(last).map_err(|_| unsupported(format!("last frame {last} beyond 2^32")))?;
    let header_first = u16::try_from(first).unwrap_or(u16::MAX);
    let header_last = u16::try_from(last32).unwrap_or(u16::MAX);

    let labels: Vec<&str> = rec.sensor_names.iter().map(|s| s.as_str()).collect();
    if let Some(l) = labels.iter().find(|l| l.len() > 255) {
        return Err(unsupported(format!("label '{l}' longer than 255 bytes")));
    }
    let blank: Vec<&str> = vec![""; points];
    let (x_screen, y_screen) = match rec.up {
        UpAxis::X => ("+Y", "+X"),
        UpAxis::Y => ("+X", "+Y"),
        UpAxis::Z => ("+X", "+Z"),
    };
    let words = |v: u32| [(v & 0xffff) as u16 as i16, (v >> 16) as u16 as i16];
    let frames_u16 = u16::try_from(frames).ok();

    // The section size decides DATA_START, which is itself in the section: build twice if needed.
    let build = |data_start: u16| -> Result<Vec<u8>, String> {
        let mut w = ParamWriter { p, out: Vec::new(), last_offset: None };
        w.group(1, "POINT", "3-D point parameters")?;
        w.int(1, "USED", points16 as i16, "Number of points")?;
        match frames_u16 {
            Some(n) => w.int(1, "FRAMES", n as i16, "Number of frames")?,
            None => w.float(1, "FRAMES", frames as f64, "Number of frames")?,
        }
        w.int(1, "DATA_START", data_start as i16, "First block of the data section")?;
        w.float(1, "SCALE", scale, "Negative: float storage")?;
        w.float(1, "RATE", rec.rate_hz, "Frames per second")?;
        w.text(1, "UNITS", units, "Length units")?;
        w.texts_continued(1, "LABELS", &labels, "Point labels")?;
        w.texts_continued(1, "DESCRIPTIONS", &blank, "Point descriptions")?;
        w.text(1, "X_SCREEN", x_screen, "Axis pointing right on screen")?;
        w.text(1, "Y_SCREEN", y_screen, "Axis pointing up on screen")?;
        w.group(2, "ANALOG", "Analog parameters")?;
        w.int(2, "USED", 0, "Number of analog channels")?;
        w.float(2, "RATE", rec.rate_hz, "Analog samples per second")?;
        w.float(2, "GEN_SCALE", 1.0, "General scale")?;
        w.group(3, "TRIAL", "Trial parameters")?;
        w.ints(3, "ACTUAL_START_FIELD", &words(first), "First frame (low word, high word)")?;
        w.ints(3, "ACTUAL_END_FIELD", &words(last32), "Last frame (low word, high word)")?;
        w.float(3, "CAMERA_RATE", rec.rate_hz, "Camera rate")?;
        w.group(4, "MANUFACTURER", "Software that wrote the file")?;
        w.text(4, "COMPANY", "primo", "")?;
        w.text(4, "SOFTWARE", "primo", "")?;
        w.text(4, "VERSION_LABEL", env!("CARGO_PKG_VERSION"), "")?;
        w.finish()
    };
    let mut section = build(2).map_err(unsupported)?;
    let data_start = u16::try_from(2 + section.len() / BLOCK).map_err(|_| unsupported("too many blocks".into()))?;
    section = build(data_start).map_err(unsupported)?;

    let frame_bytes = points * if options.integer { 8 } else { 16 };
    let mut out = Vec::with_capacity(BLOCK + section.len() + frames * frame_bytes + BLOCK);
    // Header block.
    let mut h = vec![0u8; BLOCK];
    let mut put = |off: usize, b: &[u8]| {
        if let Some(dst) = h.get_mut(off..off + b.len()) {
            dst.copy_from_slice(b);
        }
    };
    put(0, &[2, KEY]);
    put(2, &encode_i16(p, points16 as i16));
    put(4, &encode_i16(p, 0));
    put(6, &encode_i16(p, header_first as i16));
    put(8, &encode_i16(p, header_last as i16));
    put(10, &encode_i16(p, 0));
    put(12, &encode_f32(p, scale));
    put(16, &encode_i16(p, data_start as i16));
    put(18, &encode_i16(p, 1));
    put(20, &encode_f32(p, rec.rate_hz));
    put(298, &encode_i16(p, 12345)); // word 150: 4-character event labels
    out.extend_from_slice(&h);
    out.extend_from_slice(&section);

    for f in 0..frames {
        for s in rec.frame(f) {
            let ok = s.valid && s.position.is_finite();
            let v = if ok { s.position / units_m } else { DVec3::ZERO };
            if options.integer {
                for c in [v.x, v.y, v.z] {
                    let q = (c / resolution).round().clamp(-32767.0, 32767.0) as i16;
                    out.extend_from_slice(&encode_i16(p, q));
                }
                out.extend_from_slice(&encode_i16(p, if ok { 0 } else { -1 }));
            } else {
                for c in [v.x, v.y, v.z, if ok { 0.0 } else { -1.0 }] {
                    out.extend_from_slice(&encode_f32(p, c));
                }
            }
        }
    }
    out.resize(out.len().div_ceil(BLOCK) * BLOCK, 0);
    Ok(out)
}
