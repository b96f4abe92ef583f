//! A text line protocol for do-it-yourself sensors: a microcontroller with an IMU, or any program,
//! prints one line per sample on a serial port. Full reference: `docs/devices.md`.
//!
//! ```text
//! # names head lhand rhand          optional: declares sensors (and their order) ahead of data
//! # frame 12 0.100                  optional: frame 12 starts, device time 0.100 s
//! head 0.01 0.02 1.70 1 0 0 0       name x y z [qw qx qy qz]
//! lhand 0.30 -0.20 1.10
//! rhand -                           the sensor reports itself missing
//! # end                             optional: frame complete now
//! ```
//!
//! - Fields are separated by spaces or tabs; lines end with `\n` (a `\r` before it is ignored).
//! - Positions are in device units (the calibration's `units=` turns them into metres); the optional
//!   quaternion (w first, device from sensor) is normalised and must not be near zero.
//! - Lines starting with `#` other than `# names`, `# frame` and `# end` are comments. Blank lines are
//!   ignored.
//! - Frames: with `# frame` markers a frame runs from its marker to `# end`, to the next marker, or
//!   to a quiet gap; its index and time are the marker's. Without markers a frame is complete when a
//!   sensor repeats (devices that just print sensor after sensor) or after the quiet gap, and its time
//!   is its first line's arrival. `# end` is what gives zero added latency; without it the last frame
//!   waits for the next one or for the gap.
//! - Anything else is a garbage line: counted in `bad_records` (its bytes in `dropped_bytes`) and
//!   skipped. Lines longer than [`MAX_LINE`] bytes are cut (counted as a resync) and discarded up to the
//!   next newline, so a stream of binary noise costs bounded memory.
//!
//! The encoder ([`write_frame`], [`write_names`]) writes numbers in Rust's shortest round-trip form,
//! so a recording played through this protocol arrives bit-exact.

use super::{DeviceStats, FrameBuilder, StreamDecoder};
use crate::frame::{Sample, SensorFrame};
use glam::{DQuat, DVec3};
use std::fmt::Write as _;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Longest line accepted, in bytes (a sample line with a 64-character name and seven numbers in full
/// precision is well under 300).
pub const MAX_LINE: usize = 512;

/// Incremental decoder of the line protocol.
pub struct LinesDecoder {
    line: Vec<u8>,
    /// Discarding the rest of an overlong line.
    skipping: bool,
    skipped: usize,
    builder: FrameBuilder,
    gap: Duration,
    stats: DeviceStats,
    fixed: bool,
}

impl LinesDecoder {
    /// `names`: a fixed sensor list (other names are counted as bad records), or `None` to learn
    /// names as they come. `gap`: quiet time that completes a frame.
    pub fn new(names: Option<Vec<String>>, gap: Duration, start: Instant) -> Self {
        let fixed = names.is_some();
        LinesDecoder {
            line: Vec::with_capacity(MAX_LINE),
            skipping: false,
            skipped: 0,
            builder: FrameBuilder::new(names, start),
            gap,
            stats: DeviceStats::default(),
            fixed,
        }
    }

    fn garbage(&mut self, bytes: usize) {
        self.stats.bad_records += 1;
        self.stats.dropped_bytes += bytes as u64;
    }

    fn process_line(&mut self, now: Instant) {
        let raw = std::mem::take(&mut self.line);
        let len = raw.len() + 1;
        let text = match std::str::from_utf8(&raw) {
            Ok(t) => t.trim_end_matches('\r').trim(),
            Err(_) => {
                self.garbage(len);
                self.line = raw;
                self.line.clear();
                return;
            }
        };
        if !text.is_empty() && !self.parse(text, now) {
            self.garbage(len);
        }
        self.line = raw;
        self.line.clear();
    }

    /// Parses one non-empty line; false if it is garbage.
    fn parse(&mut self, text: &str, now: Instant) -> bool {
        let mut fields = text.split_ascii_whitespace();
        let Some(first) = fields.next() else {
            return true;
        };
        if let Some(rest) = first.strip_prefix('#') {
            // "# frame", "#frame", "# end", ...
            let keyword = if rest.is_empty() { fields.next().unwrap_or("") } else { rest };
            return match keyword {
                "frame" => {
                    let index = fields.next().and_then(|f| f.parse::<u64>().ok());
                    let time = fields.next().and_then(|f| f.parse::<f64>().ok()).filter(|t| t.is_finite());
                    match (index, time, fields.next()) {
                        (Some(i), Some(t), None) => {
                            self.builder.begin(Some(i), Some(t), now);
                            true
                        }
                        _ => false,
                    }
                }
                "end" => {
                    self.builder.end(now);
                    true
                }
                "names" => {
                    let names: Vec<&str> = fields.collect();
                    if names.iter().any(|n| !super::valid_name(n)) {
                        return false;
                    }
                    self.builder.declare(&names);
                    true
                }
                _ => true, // a comment
            };
        }
        let name = first;
        if !super::valid_name(name) {
            return false;
        }
        let rest: Vec<&str> = fields.collect();
        let sample = match rest.as_slice() {
            ["-"] => None,
            _ => match parse_sample(&rest) {
                Some(s) => Some(s),
                None => return false,
            },
        };
        let before = self.builder.unknown_names;
        self.builder.sample(name, sample, now);
        // An unknown name under a fixed list is a bad record but not garbage bytes.
        if self.builder.unknown_names != before {
            self.stats.bad_records += 1;
        }
        true
    }
}

/// `x y z` or `x y z qw qx qy qz`, all finite; the quaternion must have a norm near 1 (0.5 to 2).
fn parse_sample(fields: &[&str]) -> Option<Sample> {
    if fields.len() != 3 && fields.len() != 7 {
        return None;
    }
    let mut v = [0.0f64; 7];
    for (slot, f) in v.iter_mut().zip(fields) {
        *slot = f.parse::<f64>().ok().filter(|x| x.is_finite())?;
    }
    let position = DVec3::new(v[0], v[1], v[2]);
    let orientation = if fields.len() == 7 {
        let q = DQuat::from_xyzw(v[4], v[5], v[6], v[3]);
        let n = q.length();
        if !(0.5..=2.0).contains(&n) {
            return None;
        }
        Some(q / n)
    } else {
        None
    };
    Some(Sample { position, orientation, valid: true })
}

impl StreamDecoder for LinesDecoder {
    fn feed(&mut self, bytes: &[u8], now: Instant) {
        self.stats.bytes += bytes.len() as u64;
        for &b in bytes {
            if b == b'\n' {
                if self.skipping {
                    self.skipping = false;
                    let n = self.skipped + 1;
                    self.skipped = 0;
                    self.garbage(n);
                } else {
                    self.process_line(now);
                }
            } else if self.skipping {
                self.skipped += 1;
            } else if self.line.len() >= MAX_LINE {
                self.stats.resyncs += 1;
                self.skipping = true;
                self.skipped = self.line.len() + 1;
                self.line.clear();
            } else {
                self.line.push(b);
            }
        }
    }
    fn idle(&mut self, now: Instant) {
        self.builder.idle(now, self.gap);
    }
    fn idle_deadline(&self) -> Option<Instant> {
        self.builder.idle_deadline(self.gap)
    }
    fn next_frame(&mut self) -> Option<(SensorFrame, Instant)> {
        let f = self.builder.pop()?;
        self.stats.frames += 1;
        Some(f)
    }
    fn reset(&mut self) {
        let partial = self.line.len() + self.skipped;
        if partial > 0 {
            self.stats.dropped_bytes += partial as u64;
            self.stats.resyncs += 1;
        }
        self.line.clear();
        self.skipping = false;
        self.skipped = 0;
        self.builder.abandon();
    }
    fn missing_frame(&mut self, now: Instant) -> SensorFrame {
        self.builder.missing_frame(now)
    }
    fn sensor_names(&self) -> &Arc<[String]> {
        self.builder.names()
    }
    fn stats(&self) -> DeviceStats {
        let mut s = self.stats;
        s.dropped_frames += self.builder.dropped_frames;
        s
    }
    fn describe(&self) -> String {
        format!("text lines, {} sensors{}", self.builder.names().len(), if self.fixed { " (fixed names)" } else { "" })
    }
}

/// Appends a `# names` line.
pub fn write_names(out: &mut String, names: &[String]) {
    out.push_str("# names");
    for n in names {
        out.push(' ');
        out.push_str(n);
    }
    out.push('\n');
}

/// Appends one frame: `# frame`, one line per valid sample (missing samples are left out, so the
/// receiver marks them missing), `# end`.
pub fn write_frame(out: &mut String, index: u64, time_s: f64, names: &[String], samples: &[Sample]) {
    let _ = writeln!(out, "# frame {index} {time_s}");
    for (name, s) in names.iter().zip(samples) {
        if !s.valid {
            continue;
        }
        let p = s.position;
        let _ = write!(out, "{name} {} {} {}", p.x, p.y, p.z);
        if let Some(q) = s.orientation {
            let _ = write!(out, " {} {} {} {}", q.w, q.x, q.y, q.z);
        }
        out.push('\n');
    }
    out.push_str("# end\n");
}
