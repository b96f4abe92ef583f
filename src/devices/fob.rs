//! The Ascension Flock of Birds RS-232 binary protocol, stream mode: a streaming decoder that
//! resynchronises after noise, and an encoder (for the emulator and tests).
//!
//! # The facts this module relies on, and where they come from
//!
//! Sources: Ascension Technology, *Flock of Birds Installation and Operation Guide* (the RS-232
//! command chapter; its table of contents lists the POSITION SCALING and GROUP MODE parameters); the
//! same RS-232 data-record chapter as printed in Ascension's *laserBIRD Installation and Operation
//! Guide* (pages "ANGLES", "QUATERNION", "POSITION/ANGLES", "POSITION/QUATERNION", "OFFSET"), which
//! shares the command set; and the VRPN Flock driver (`vrpn_Tracker_Flock.C`), which documents the
//! group-mode record length and the extended-range scale.
//!
//! - **Words.** Every value is a 16-bit two's complement word sent as two bytes, least significant
//!   byte first. Each byte carries 7 data bits: the LS byte holds bits 8..2 of the word in its bits
//!   6..0, the MS byte holds bits 15..9. Bits 1 and 0 are not transmitted, so the resolution is 14
//!   bits (one step is 4 counts of the 16-bit word).
//! - **Phasing bit.** Bit 7 is set on the first byte of a record and clear on every other byte. That
//!   is the only framing there is, and what the decoder resynchronises on.
//! - **Records** (command byte, words in order):
//!   POSITION `V` 0x56: X, Y, Z (6 bytes);
//!   ANGLES `W` 0x57: Zang, Yang, Xang, i.e. azimuth, elevation, roll: rotations about the sensor's Z,
//!   Y and X axes (6 bytes);
//!   POSITION/ANGLES `Y` 0x59: X, Y, Z, Zang, Yang, Xang (12 bytes);
//!   QUATERNION `\` 0x5C: q0, q1, q2, q3 with q0 the scalar part (8 bytes);
//!   POSITION/QUATERNION `]` 0x5D: X, Y, Z, q0, q1, q2, q3 (14 bytes).
//! - **Scaling.** Positions: full scale 36 inches by default (the OFFSET example: 5.4 in is
//!   5.4 x 32768 / 36 = 4915 counts), 72 inches when the POSITION SCALING parameter selects it, and
//!   144 inches with the extended range transmitter (VRPN). Angles: full scale 180 degrees (0x7FFF is
//!   +179.99, 0x8000 is -180), degrees = signed word x 180 / 32768; azimuth and roll span +-180,
//!   elevation +-90. Quaternion components: 0x7FFF is +0.99996, 0x8000 is -1.0, value = word / 32768.
//! - **Group mode.** With several birds on one RS-232 line (FBB GROUP MODE), every record is followed
//!   by one byte holding the sending bird's FBB address (VRPN reads a 15-byte POSITION/QUATERNION
//!   record, address last). That byte has bit 7 clear.
//! - **Stream mode.** After STREAM (`@`, 0x40) the flock sends records continuously, one per bird
//!   per measurement cycle in address order; POINT (`B`) stops it (VRPN).
//!
//! # What primo makes of them
//!
//! - Positions become metres (`word x full_scale_in x 0.0254 / 32768`); angles become a rotation
//!   `Rz(azimuth) * Ry(elevation) * Rx(roll)` (sensor to transmitter); quaternions are taken as
//!   `w = q0, (x, y, z) = (q1, q2, q3)` of the transmitter-from-sensor rotation, normalised. Some
//!   installations (VRPN keeps an option for it) report the inverse: set `invert_quaternion`
//!   (`invert=1` in the URI) to conjugate it.
//! - A record without a position (ANGLES, QUATERNION) gives a sample at the origin with the
//!   orientation; a record without an orientation gives a sample without one.
//! - Bird `k` (0-based sensor index) has FBB address `first_address + k`. In group mode the decoder
//!   completes a frame when the last bird reports, when an address does not increase (a bird is
//!   missing: its sample is marked missing), or after a quiet gap; with one bird and no group mode,
//!   every record is a frame. The flock sends no timestamp, so `time_s` is the arrival time.
//!
//! # Quantisation (what a round trip through this protocol costs)
//!
//! One 14-bit step is `full_scale / 8192`: positions 0.1116 mm at 36 in, 0.2233 mm at 72 in,
//! 0.4465 mm at 144 in (the encoder rounds, so the error is at most half a step); angles 0.02197
//! degrees (3.835e-4 rad); quaternion components 1.221e-4. The encoder clamps values beyond full
//! scale (and counts them as clipped).
//!
//! # Rejecting garbage
//!
//! After a noise burst, a wrong baud rate or a record cut in half, the decoder drops bytes until the
//! next byte with the phasing bit, counting them ([`DeviceStats::dropped_bytes`]); a phasing byte inside
//! a record abandons the record. The first good record after such a loss counts one resync. A complete record is still rejected, and counted in
//! `bad_records`, when its address byte is out of range, its quaternion is not unit length within
//! 10 percent, or its elevation exceeds 90 degrees. Random bytes can still form a record that passes
//! (a POSITION record has no check beyond its phasing bits); the counters show when that happens.

use super::{DeviceStats, StreamDecoder, MAX_QUEUED_FRAMES};
use crate::frame::{Sample, SensorFrame};
use crate::kinematics::wrap_angle;
use glam::{DQuat, DVec3, EulerRot};
use std::collections::VecDeque;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Metres per inch.
pub const INCH_M: f64 = 0.0254;
/// Steps of a 14-bit value over the positive half range.
const HALF_STEPS: f64 = 8192.0;
/// Highest address a bird may have: the address byte must keep bit 7 clear.
pub const MAX_ADDRESS: u8 = 0x7F;

/// The record a flock streams, chosen on the flock by its command byte.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, clap::ValueEnum)]
pub enum FobRecord {
    /// X, Y, Z.
    Position,
    /// Azimuth, elevation, roll.
    Angles,
    /// q0 (scalar), q1, q2, q3.
    Quaternion,
    /// X, Y, Z, azimuth, elevation, roll.
    #[value(name = "posangles")]
    PositionAngles,
    /// X, Y, Z, q0, q1, q2, q3.
    #[value(name = "posquat")]
    PositionQuaternion,
}

impl FobRecord {
    /// 16-bit words in the record.
    pub fn words(self) -> usize {
        match self {
            FobRecord::Position | FobRecord::Angles => 3,
            FobRecord::Quaternion => 4,
            FobRecord::PositionAngles => 6,
            FobRecord::PositionQuaternion => 7,
        }
    }
    /// The RS-232 command that selects this record on the flock.
    pub fn command_byte(self) -> u8 {
        match self {
            FobRecord::Position => b'V',
            FobRecord::Angles => b'W',
            FobRecord::PositionAngles => b'Y',
            FobRecord::Quaternion => b'\\',
            FobRecord::PositionQuaternion => b']',
        }
    }
    pub fn has_position(self) -> bool {
        matches!(self, FobRecord::Position | FobRecord::PositionAngles | FobRecord::PositionQuaternion)
    }
    pub fn has_orientation(self) -> bool {
        self != FobRecord::Position
    }
    /// The URI spelling: `position`, `angles`, `quaternion`, `posangles`, `posquat`.
    pub fn name(self) -> &'static str {
        match self {
            FobRecord::Position => "position",
            FobRecord::Angles => "angles",
            FobRecord::Quaternion => "quaternion",
            FobRecord::PositionAngles => "posangles",
            FobRecord::PositionQuaternion => "posquat",
        }
    }
    pub fn parse(text: &str) -> Option<FobRecord> {
        match text.to_ascii_lowercase().replace(['/', '_', '-'], "").as_str() {
            "position" | "pos" => Some(FobRecord::Position),
            "angles" => Some(FobRecord::Angles),
            "quaternion" | "quat" => Some(FobRecord::Quaternion),
            "posangles" | "positionangles" => Some(FobRecord::PositionAngles),
            "posquat" | "positionquaternion" => Some(FobRecord::PositionQuaternion),
            _ => None,
        }
    }
}

/// How a flock is set up: what it sends and how to read it.
#[derive(Debug, Clone, PartialEq)]
pub struct FobConfig {
    pub record: FobRecord,
    /// Number of birds (sensors) on the line.
    pub birds: usize,
    /// Group mode: an address byte follows every record. Required for more than one bird.
    pub group: bool,
    /// FBB address of the first bird (the next birds follow in order).
    pub first_address: u8,
    /// Position full scale in inches: 36 (default), 72, or 144 (extended range transmitter).
    pub full_scale_in: f64,
    /// Sensor names, one per bird (default `bird<address>`).
    pub names: Option<Vec<String>>,
    /// Conjugate the reported quaternion (installations that report sensor-from-transmitter).
    pub invert_quaternion: bool,
}

impl Default for FobConfig {
    fn default() -> Self {
        FobConfig {
            record: FobRecord::PositionQuaternion,
            birds: 1,
            group: false,
            first_address: 1,
            full_scale_in: 36.0,
            names: None,
            invert_quaternion: false,
        }
    }
}

/// A [`FobConfig`] the Flock of Birds cannot run: what [`FobConfig::validate`] refuses.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum FobConfigError {
    #[error("birds must be at least 1")]
    NoBird,
    /// The FoB addresses several birds on one line only in group mode (each record then carries its
    /// bird's address).
    #[error("more than one bird on one line needs group mode (group=1)")]
    GroupModeNeeded { birds: usize },
    #[error("addresses {first}..{last} do not fit in 1..{MAX_ADDRESS}")]
    Addresses { first: usize, last: usize },
    #[error("full scale {full_scale_in} in is not a positive length")]
    FullScale { full_scale_in: f64 },
    #[error("{names} names for {birds} birds")]
    NameCount { names: usize, birds: usize },
}

impl FobConfig {
    /// Checks the settings; the error says what is wrong.
    pub fn validate(&self) -> Result<(), FobConfigError> {
        if self.birds == 0 {
            return Err(FobConfigError::NoBird);
        }
        if self.birds > 1 && !self.group {
            return Err(FobConfigError::GroupModeNeeded { birds: self.birds });
        }
        let last = self.first_address as usize + self.birds - 1;
        if self.first_address == 0 || last > MAX_ADDRESS as usize {
            return Err(FobConfigError::Addresses { first: self.first_address as usize, last });
        }
        if !(self.full_scale_in.is_finite() && self.full_scale_in > 0.0) {
            return Err(FobConfigError::FullScale { full_scale_in: self.full_scale_in });
        }
        if let Some(names) = &self.names {
            if names.len() != self.birds {
                return Err(FobConfigError::NameCount { names: names.len(), birds: self.birds });
            }
        }
        Ok(())
    }
    /// Bytes per record including the group-mode address byte.
    pub fn record_len(&self) -> usize {
        2 * self.record.words() + usize::from(self.group)
    }
    /// One 14-bit position step in metres.
    pub fn position_step_m(&self) -> f64 {
        self.full_scale_in * INCH_M / HALF_STEPS
    }
    /// The sensor names, one per bird.
    pub fn sensor_names(&self) -> Vec<String> {
        match &self.names {
            Some(n) => n.clone(),
            None => (0..self.birds).map(|k| format!("bird{}", self.first_address as usize + k)).collect(),
        }
    }
    /// Full scale in metres.
    pub fn full_scale_m(&self) -> f64 {
        self.full_scale_in * INCH_M
    }
}

/// One 14-bit angle step in radians.
pub const ANGLE_STEP_RAD: f64 = std::f64::consts::PI / HALF_STEPS;
/// One 14-bit quaternion component step.
pub const QUATERNION_STEP: f64 = 1.0 / HALF_STEPS;

/// The two bytes of a word: LS byte (bits 8..2) then MS byte (bits 15..9), both with bit 7 clear.
/// Bits 1..0 of the word are lost, as on the wire.
pub fn encode_word(word: i16) -> [u8; 2] {
    let u = word as u16;
    [((u >> 2) & 0x7F) as u8, ((u >> 9) & 0x7F) as u8]
}

/// The word carried by an LS byte and an MS byte (bit 7 of either is ignored).
pub fn decode_word(ls: u8, ms: u8) -> i16 {
    ((u16::from(ms & 0x7F) << 9) | (u16::from(ls & 0x7F) << 2)) as i16
}

/// `value` (with `full_scale` at +-32768 counts) rounded to the nearest 14-bit step; `true` if it was
/// clamped (beyond full scale, or not finite).
pub fn quantize(value: f64, full_scale: f64) -> (i16, bool) {
    let n = (value / full_scale * HALF_STEPS).round();
    if !n.is_finite() {
        return (0, true);
    }
    let clamped = n.clamp(-HALF_STEPS, HALF_STEPS - 1.0);
    ((clamped as i32 * 4) as i16, clamped != n)
}

/// The value of a word with `full_scale` at +-32768 counts.
pub fn dequantize(word: i16, full_scale: f64) -> f64 {
    f64::from(word) * full_scale / 32768.0
}

/// Writes stream-mode records from samples.
#[derive(Debug, Clone)]
pub struct FobEncoder {
    config: FobConfig,
}

impl FobEncoder {
    pub fn new(config: FobConfig) -> Result<Self, FobConfigError> {
        config.validate()?;
        Ok(FobEncoder { config })
    }
    pub fn config(&self) -> &FobConfig {
        &self.config
    }
    /// Appends the record of bird `bird` (0-based) to `out`; returns how many values were clipped to
    /// full scale. A missing sample writes nothing (a flock that lost a bird sends no record for it).
    pub fn encode_sample(&self, bird: usize, sample: &Sample, out: &mut Vec<u8>) -> usize {
        if !sample.valid || bird >= self.config.birds {
            return 0;
        }
        let start = out.len();
        let mut clipped = 0;
        let mut push = |word: i16| out.extend_from_slice(&encode_word(word));
        let record = self.config.record;
        if record.has_position() {
            let fs = self.config.full_scale_m();
            for v in sample.position.to_array() {
                let (w, c) = quantize(v, fs);
                clipped += usize::from(c);
                push(w);
            }
        }
        let q = sample.orientation.unwrap_or(DQuat::IDENTITY).normalize();
        let q = if self.config.invert_quaternion { q.conjugate() } else { q };
        match record {
            FobRecord::Angles | FobRecord::PositionAngles => {
                let (az, el, roll) = q.to_euler(EulerRot::ZYX);
                for a in [az, el, roll] {
                    // +180 degrees is not representable; it is the same angle as -180.
                    let (w, _) = quantize(wrap_angle(a), std::f64::consts::PI);
                    push(w);
                }
            }
            FobRecord::Quaternion | FobRecord::PositionQuaternion => {
                // q and -q are the same rotation; a non-negative scalar part is the usual form.
                let q = if q.w < 0.0 { -q } else { q };
                for v in [q.w, q.x, q.y, q.z] {
                    // Clamping +1.0 to 0.99988 is within one step: not counted as clipping.
                    let (w, _) = quantize(v, 1.0);
                    push(w);
                }
            }
            FobRecord::Position => {}
        }
        if let Some(first) = out.get_mut(start) {
            *first |= 0x80;
        }
        if self.config.group {
            out.push(self.config.first_address + bird as u8);
        }
        clipped
    }
    /// Appends the records of every valid sample of a frame, in bird order (group mode); returns the
    /// number of clipped values.
    pub fn encode_frame(&self, samples: &[Sample], out: &mut Vec<u8>) -> usize {
        samples.iter().take(self.config.birds).enumerate().map(|(k, s)| self.encode_sample(k, s, out)).sum()
    }
}

/// Longest record: POSITION/QUATERNION plus the address byte.
const MAX_RECORD: usize = 15;

/// Streaming decoder: feed it bytes in any chunking, take frames out.
pub struct FobDecoder {
    config: FobConfig,
    names: Arc<[String]>,
    buf: [u8; MAX_RECORD],
    len: usize,
    in_sync: bool,
    frame: Vec<Sample>,
    seen: Vec<bool>,
    last_bird: Option<usize>,
    frame_opened: Option<Instant>,
    last_record: Instant,
    gap: Duration,
    ready: VecDeque<(SensorFrame, Instant)>,
    start: Instant,
    next_index: u64,
    stats: DeviceStats,
}

impl FobDecoder {
    /// A decoder for `config`; `gap` is the quiet time after which a partial group-mode frame is
    /// complete (the serial device derives it from the baud rate).
    pub fn new(config: FobConfig, gap: Duration, start: Instant) -> Result<Self, FobConfigError> {
        config.validate()?;
        let names: Arc<[String]> = config.sensor_names().into();
        let n = config.birds;
        Ok(FobDecoder {
            config,
            names,
            buf: [0; MAX_RECORD],
            len: 0,
            in_sync: true,
            frame: vec![Sample::MISSING; n],
            seen: vec![false; n],
            last_bird: None,
            frame_opened: None,
            last_record: start,
            gap,
            ready: VecDeque::new(),
            start,
            next_index: 0,
            stats: DeviceStats::default(),
        })
    }
    pub fn config(&self) -> &FobConfig {
        &self.config
    }

    fn lose_sync(&mut self, bytes: usize) {
        self.stats.dropped_bytes += bytes as u64;
        self.in_sync = false;
    }

    fn push_byte(&mut self, b: u8, now: Instant) {
        if b & 0x80 != 0 {
            if self.len > 0 {
                // A record start inside a record: the previous one was cut short.
                self.lose_sync(self.len);
            }
            self.buf[0] = b;
            self.len = 1;
        } else if self.len == 0 {
            self.lose_sync(1);
            return;
        } else {
            self.buf[self.len] = b;
            self.len += 1;
        }
        if self.len == self.config.record_len() {
            let n = self.len;
            self.len = 0;
            let record = self.buf;
            match self.parse_record(&record[..n]) {
                Some((bird, sample)) => {
                    if !self.in_sync {
                        self.in_sync = true;
                        self.stats.resyncs += 1;
                    }
                    self.add(bird, sample, now);
                }
                None => {
                    self.stats.bad_records += 1;
                    self.lose_sync(n);
                }
            }
        }
    }

    /// Decodes one complete record; `None` if it fails the checks.
    fn parse_record(&self, rec: &[u8]) -> Option<(usize, Sample)> {
        let words = self.config.record.words();
        let word = |i: usize| decode_word(rec[2 * i], rec[2 * i + 1]);
        let bird = if self.config.group {
            let addr = rec[2 * words] as usize;
            let first = self.config.first_address as usize;
            if addr < first || addr >= first + self.config.birds {
                return None;
            }
            addr - first
        } else {
            0
        };
        let mut next = 0;
        let mut position = DVec3::ZERO;
        if self.config.record.has_position() {
            let fs = self.config.full_scale_m();
            position = DVec3::new(dequantize(word(0), fs), dequantize(word(1), fs), dequantize(word(2), fs));
            next = 3;
        }
        let orientation = match self.config.record {
            FobRecord::Position => None,
            FobRecord::Angles | FobRecord::PositionAngles => {
                let pi = std::f64::consts::PI;
                let (az, el, roll) = (word(next), word(next + 1), word(next + 2));
                if el.unsigned_abs() > 16384 {
                    return None;
                }
                let (az, el, roll) = (dequantize(az, pi), dequantize(el, pi), dequantize(roll, pi));
                Some(DQuat::from_rotation_z(az) * DQuat::from_rotation_y(el) * DQuat::from_rotation_x(roll))
            }
            FobRecord::Quaternion | FobRecord::PositionQuaternion => {
                let c = |i| dequantize(word(next + i), 1.0);
                let q = DQuat::from_xyzw(c(1), c(2), c(3), c(0));
                let n2 = q.length_squared();
                if !(0.81..=1.21).contains(&n2) {
                    return None;
                }
                let q = q.normalize();
                Some(if self.config.invert_quaternion { q.conjugate() } else { q })
            }
        };
        Some((bird, Sample { position, orientation, valid: true }))
    }

    fn add(&mut self, bird: usize, sample: Sample, now: Instant) {
        if self.frame_opened.is_some() && (self.seen[bird] || self.last_bird.is_some_and(|l| bird < l)) {
            self.emit(now);
        }
        if self.frame_opened.is_none() {
            self.frame_opened = Some(now);
        }
        self.frame[bird] = sample;
        self.seen[bird] = true;
        self.last_bird = Some(bird);
        self.last_record = now;
        if bird + 1 == self.config.birds || self.seen.iter().all(|s| *s) {
            self.emit(now);
        }
    }

    fn emit(&mut self, now: Instant) {
        let Some(opened) = self.frame_opened.take() else {
            return;
        };
        let samples = std::mem::replace(&mut self.frame, vec![Sample::MISSING; self.config.birds]);
        self.seen.iter_mut().for_each(|s| *s = false);
        self.last_bird = None;
        let frame = SensorFrame {
            index: self.next_index,
            time_s: opened.saturating_duration_since(self.start).as_secs_f64(),
            names: self.names.clone(),
            samples,
        };
        self.next_index += 1;
        self.stats.frames += 1;
        if self.ready.len() >= MAX_QUEUED_FRAMES {
            self.ready.pop_front();
            self.stats.dropped_frames += 1;
        }
        self.ready.push_back((frame, now));
    }
}

impl StreamDecoder for FobDecoder {
    fn feed(&mut self, bytes: &[u8], now: Instant) {
        self.stats.bytes += bytes.len() as u64;
        for &b in bytes {
            self.push_byte(b, now);
        }
    }
    fn idle(&mut self, now: Instant) {
        if self.frame_opened.is_some() && now.saturating_duration_since(self.last_record) >= self.gap {
            self.emit(now);
        }
    }
    fn idle_deadline(&self) -> Option<Instant> {
        self.frame_opened.map(|_| self.last_record + self.gap)
    }
    fn next_frame(&mut self) -> Option<(SensorFrame, Instant)> {
        self.ready.pop_front()
    }
    fn reset(&mut self) {
        if self.len > 0 {
            let n = self.len;
            self.lose_sync(n);
            self.len = 0;
        }
        self.frame_opened = None;
        self.frame.iter_mut().for_each(|s| *s = Sample::MISSING);
        self.seen.iter_mut().for_each(|s| *s = false);
        self.last_bird = None;
    }
    fn missing_frame(&mut self, now: Instant) -> SensorFrame {
        let index = self.next_index;
        self.next_index += 1;
        SensorFrame {
            index,
            time_s: now.saturating_duration_since(self.start).as_secs_f64(),
            names: self.names.clone(),
            samples: vec![Sample::MISSING; self.config.birds],
        }
    }
    fn sensor_names(&self) -> &Arc<[String]> {
        &self.names
    }
    fn stats(&self) -> DeviceStats {
        self.stats
    }
    fn describe(&self) -> String {
        format!(
            "Flock of Birds {} x{}{} at {} in full scale",
            self.config.record.name(),
            self.config.birds,
            if self.config.group { " (group mode)" } else { "" },
            self.config.full_scale_in
        )
    }
}
