//! OSC over UDP: sensor input ([`OscDevice`], `osc://ADDR:PORT`) from Max, Pure Data,
//! SuperCollider and friends, and the datagram encoding that the emulator and the OSC sinks
//! ([`crate::sinks::osc`]) share. Reference: `docs/osc.md`.
//!
//! # Input (`/primo` is the default prefix, `prefix=` changes it)
//!
//! | address | arguments | meaning |
//! |---|---|---|
//! | `/primo/sensor` | `name x y z [qw qx qy qz]` | one sample (numbers may be f, d, i or h) |
//! | `/primo/sensor` | `name` | the sensor reports itself missing |
//! | `/primo/frame` | `[index [time_s]]` | a frame starts (device index and time) |
//! | `/primo/end` | | the frame is complete |
//! | `/primo/names` | `name name ...` | declares sensors and their order ahead of data |
//!
//! A frame is complete at the end of a bundle that contains a `/primo/frame` message (the natural
//! form: one bundle, one datagram, one frame), at `/primo/end`, at the next `/primo/frame`, when a
//! sensor repeats in a frame that no `/primo/frame` opened, or after `gap_ms` (default 5 ms) without
//! input. Frames without a `/primo/frame` message are timed by their first message's arrival.
//! Messages to other addresses are counted as bad records and ignored. Datagrams are checked before
//! decoding (bundles nested deeper than 4, or messages with array arguments, are refused), so a
//! hostile packet cannot exhaust the stack.

use super::{parse_names, Device, DeviceError, DeviceStats, FrameBuilder, Uri};
use crate::frame::{Sample, SensorFrame};
use glam::{DQuat, DVec3};
use rosc::{OscBundle, OscMessage, OscPacket, OscTime, OscType};
use std::io::ErrorKind;
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Default address prefix of every primo OSC message.
pub const DEFAULT_PREFIX: &str = "/primo";
/// Default quiet time that completes a frame.
pub const DEFAULT_GAP: Duration = Duration::from_millis(5);
/// Largest datagram the senders build; bigger frames are split (see [`frame_datagrams`]). Well
/// under the UDP limit and what Max and Pure Data receive without fuss.
pub const MAX_DATAGRAM: usize = 8192;
/// Deepest bundle nesting accepted.
const MAX_BUNDLE_DEPTH: usize = 4;

/// "Immediately", the OSC time tag (0, 1).
const IMMEDIATE: OscTime = OscTime { seconds: 0, fractional: 1 };

/// An OSC address that names no socket address; `address` is the `ADDR:PORT` part as resolved.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum AddressError {
    /// Not `ADDR:PORT`, or a host name the resolver refused; the resolver's error is the cause.
    #[error("'{address}' is not an address:port")]
    Invalid {
        address: String,
        #[source]
        source: std::io::Error,
    },
    #[error("'{address}' resolves to no address")]
    Unresolved { address: String },
}

/// Resolves `ADDR:PORT`, `osc://ADDR:PORT` or `:PORT` (all interfaces).
pub fn parse_socket_addr(text: &str) -> Result<SocketAddr, AddressError> {
    let t = text.trim().trim_start_matches("osc:").trim_start_matches("//").trim_end_matches('/');
    let t = if t.starts_with(':') { format!("0.0.0.0{t}") } else { t.to_string() };
    let mut addrs = match t.to_socket_addrs() {
        Ok(addrs) => addrs,
        Err(source) => return Err(AddressError::Invalid { address: t, source }),
    };
    addrs.next().ok_or(AddressError::Unresolved { address: t })
}

/// Receives sensor samples as OSC messages. See the module documentation.
pub struct OscDevice {
    uri: String,
    socket: UdpSocket,
    local: SocketAddr,
    builder: FrameBuilder,
    prefix: String,
    gap: Duration,
    buf: Vec<u8>,
    stats: DeviceStats,
    last_arrival: Option<Instant>,
}

impl OscDevice {
    /// Listens on `addr` (port 0 picks a free port: see [`OscDevice::local_addr`]).
    pub fn bind(
        uri: &str,
        addr: SocketAddr,
        names: Option<Vec<String>>,
        gap: Duration,
        prefix: &str,
    ) -> Result<Self, DeviceError> {
        let socket =
            UdpSocket::bind(addr).map_err(|e| DeviceError::open(uri, format!("cannot listen on {addr}: {e}")))?;
        let local = socket.local_addr().map_err(|source| DeviceError::Io { uri: uri.to_string(), source })?;
        Ok(OscDevice {
            uri: uri.to_string(),
            socket,
            local,
            builder: FrameBuilder::new(names, Instant::now()),
            prefix: prefix.trim_end_matches('/').to_string(),
            gap,
            buf: vec![0; 65_536],
            stats: DeviceStats::default(),
            last_arrival: None,
        })
    }

    /// Parses `osc://ADDR:PORT?gap_ms=G&prefix=/primo&names=a,b`.
    pub fn open_uri(uri: &mut Uri) -> Result<Self, DeviceError> {
        let text = uri.text.clone();
        let addr = parse_socket_addr(&uri.body).map_err(|source| DeviceError::Address { uri: text.clone(), source })?;
        let gap = uri.take_parsed("gap_ms", "milliseconds", |v| v.parse::<f64>().ok().filter(|g| *g >= 0.0))?;
        let prefix = uri.take("prefix").unwrap_or_else(|| DEFAULT_PREFIX.into());
        if !prefix.starts_with('/') {
            return Err(DeviceError::uri(&text, format!("prefix={prefix}: must start with /")));
        }
        let names = uri.take_parsed("names", "comma-separated sensor names", parse_names)?;
        uri.finish()?;
        let gap = gap.map_or(DEFAULT_GAP, |g| Duration::from_secs_f64(g / 1000.0));
        OscDevice::bind(&text, addr, names, gap, &prefix)
    }

    /// The address the socket listens on.
    pub fn local_addr(&self) -> SocketAddr {
        self.local
    }

    fn datagram(&mut self, len: usize, now: Instant) {
        let bytes = &self.buf[..len];
        if !precheck(bytes, 0) {
            self.stats.bad_records += 1;
            self.stats.dropped_bytes += len as u64;
            return;
        }
        // rosc is a parser of untrusted input; a bug in it must not take the session down.
        let decoded = std::panic::catch_unwind(|| rosc::decoder::decode_udp(bytes).map(|(_, p)| p));
        match decoded {
            Ok(Ok(packet)) => self.packet(packet, now),
            _ => {
                self.stats.bad_records += 1;
                self.stats.dropped_bytes += len as u64;
            }
        }
    }

    fn packet(&mut self, packet: OscPacket, now: Instant) {
        match packet {
            OscPacket::Message(m) => self.message(m, now),
            OscPacket::Bundle(b) => {
                let frame_addr = format!("{}/frame", self.prefix);
                let is_frame = b.content.iter().any(|p| matches!(p, OscPacket::Message(m) if m.addr == frame_addr));
                for p in b.content {
                    self.packet(p, now);
                }
                if is_frame {
                    self.builder.end(now);
                }
            }
        }
    }

    fn message(&mut self, m: OscMessage, now: Instant) {
        let Some(what) = m.addr.strip_prefix(self.prefix.as_str()) else {
            self.stats.bad_records += 1;
            return;
        };
        let ok = match what {
            "/sensor" => self.sensor(&m.args, now),
            "/frame" => {
                let index = m.args.first().and_then(number).filter(|i| *i >= 0.0 && i.fract() == 0.0);
                let time = m.args.get(1).and_then(number);
                if m.args.len() > 2 || (!m.args.is_empty() && index.is_none()) || (m.args.len() == 2 && time.is_none())
                {
                    false
                } else {
                    self.builder.begin(index.map(|i| i as u64), time, now);
                    true
                }
            }
            "/end" => {
                self.builder.end(now);
                true
            }
            "/names" => {
                let names: Option<Vec<&str>> =
                    m.args.iter().map(|a| if let OscType::String(s) = a { Some(s.as_str()) } else { None }).collect();
                match names {
                    Some(n) if n.iter().all(|s| super::valid_name(s)) => {
                        self.builder.declare(&n);
                        true
                    }
                    _ => false,
                }
            }
            _ => false,
        };
        if !ok {
            self.stats.bad_records += 1;
        }
    }

    fn sensor(&mut self, args: &[OscType], now: Instant) -> bool {
        let Some(OscType::String(name)) = args.first() else {
            return false;
        };
        let values: Option<Vec<f64>> = args[1..].iter().map(number).collect();
        let Some(v) = values else {
            return false;
        };
        if !v.iter().all(|x| x.is_finite()) {
            return false;
        }
        let sample = match v.len() {
            0 => None,
            3 | 7 => {
                let orientation = if v.len() == 7 {
                    let q = DQuat::from_xyzw(v[4], v[5], v[6], v[3]);
                    let n = q.length();
                    if !(0.5..=2.0).contains(&n) {
                        return false;
                    }
                    Some(q / n)
                } else {
                    None
                };
                Some(Sample { position: DVec3::new(v[0], v[1], v[2]), orientation, valid: true })
            }
            _ => return false,
        };
        let before = self.builder.unknown_names;
        self.builder.sample(name, sample, now);
        if self.builder.unknown_names != before {
            self.stats.bad_records += 1;
        }
        true
    }
}

/// A numeric OSC argument as f64.
fn number(a: &OscType) -> Option<f64> {
    match a {
        OscType::Float(f) => Some(f64::from(*f)),
        OscType::Double(d) => Some(*d),
        OscType::Int(i) => Some(f64::from(*i)),
        OscType::Long(l) => Some(*l as f64),
        _ => None,
    }
}

/// Walks a datagram's structure without decoding it: bundles at most [`MAX_BUNDLE_DEPTH`] deep, with
/// element sizes inside their bundle, and messages without array type tags.
fn precheck(bytes: &[u8], depth: usize) -> bool {
    if bytes.starts_with(b"#bundle\0") {
        if depth >= MAX_BUNDLE_DEPTH || bytes.len() < 16 {
            return false;
        }
        let mut pos = 16;
        while pos < bytes.len() {
            let Some(size) = bytes.get(pos..pos + 4) else {
                return false;
            };
            let size = u32::from_be_bytes([size[0], size[1], size[2], size[3]]) as usize;
            let Some(elem) = bytes.get(pos + 4..(pos + 4).saturating_add(size)) else {
                return false;
            };
            if !precheck(elem, depth + 1) {
                return false;
            }
            pos += 4 + size;
        }
        true
    } else if bytes.first() == Some(&b'/') {
        // The address string, padded to 4 bytes, then the type tag string.
        let Some(end) = bytes.iter().position(|b| *b == 0) else {
            return false;
        };
        let tags_at = (end + 4) & !3;
        match bytes.get(tags_at..) {
            Some(rest) if rest.first() == Some(&b',') => {
                let tags_end = rest.iter().position(|b| *b == 0).unwrap_or(rest.len());
                !rest[..tags_end].iter().any(|b| *b == b'[' || *b == b']')
            }
            Some(rest) => rest.is_empty(),
            None => true,
        }
    } else {
        false
    }
}

impl Device for OscDevice {
    fn sensor_names(&self) -> &Arc<[String]> {
        self.builder.names()
    }

    fn poll(&mut self, timeout: Duration) -> Result<Option<SensorFrame>, DeviceError> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some((f, at)) = self.builder.pop() {
                self.stats.frames += 1;
                self.last_arrival = Some(at);
                return Ok(Some(f));
            }
            let now = Instant::now();
            self.builder.idle(now, self.gap);
            if let Some((f, at)) = self.builder.pop() {
                self.stats.frames += 1;
                self.last_arrival = Some(at);
                return Ok(Some(f));
            }
            if now >= deadline {
                return Ok(None);
            }
            let wake = self.builder.idle_deadline(self.gap).map_or(deadline, |d| d.min(deadline));
            let wait = wake.saturating_duration_since(now).max(Duration::from_millis(1));
            self.socket
                .set_read_timeout(Some(wait))
                .map_err(|source| DeviceError::Io { uri: self.uri.clone(), source })?;
            match self.socket.recv_from(&mut self.buf) {
                Ok((n, _from)) => {
                    self.stats.bytes += n as u64;
                    self.datagram(n, Instant::now());
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        ErrorKind::WouldBlock
                            | ErrorKind::TimedOut
                            | ErrorKind::Interrupted
                            | ErrorKind::ConnectionReset
                            | ErrorKind::ConnectionRefused
                    ) => {}
                Err(source) => return Err(DeviceError::Io { uri: self.uri.clone(), source }),
            }
        }
    }

    fn stats(&self) -> DeviceStats {
        let mut s = self.stats;
        s.dropped_frames = self.builder.dropped_frames;
        s
    }

    fn describe(&self) -> String {
        format!("OSC on udp {} ({}/..., {} sensors)", self.local, self.prefix, self.builder.names().len())
    }

    fn last_arrival(&self) -> Option<Instant> {
        self.last_arrival
    }
}

fn encode(packet: &OscPacket) -> Vec<u8> {
    let mut out = Vec::new();
    // Encoding into a Vec cannot fail.
    let _ = rosc::encoder::encode_into(packet, &mut out);
    out
}

/// Packs messages into as few bundles of at most `max` bytes as possible (a message larger than
/// `max` is sent alone).
pub fn pack(messages: Vec<OscMessage>, max: usize) -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    let mut current: Vec<OscPacket> = Vec::new();
    let mut size = 16;
    for m in messages {
        let len = encode(&OscPacket::Message(m.clone())).len() + 4;
        if !current.is_empty() && size + len > max {
            out.push(encode(&OscPacket::Bundle(OscBundle {
                timetag: IMMEDIATE,
                content: std::mem::take(&mut current),
            })));
            size = 16;
        }
        current.push(OscPacket::Message(m));
        size += len;
    }
    if !current.is_empty() {
        out.push(encode(&OscPacket::Bundle(OscBundle { timetag: IMMEDIATE, content: current })));
    }
    out
}

/// The datagrams of one sensor frame in the input protocol: one bundle holding `/frame` and every
/// valid sample when it fits in `max` bytes; otherwise a `/frame` message, bundles of samples, and
/// `/end`. Positions and quaternions are sent as 32-bit floats (what Max and Pure Data send), the
/// index as int32 (int64 beyond) and the time as a double.
pub fn frame_datagrams(
    prefix: &str,
    index: u64,
    time_s: f64,
    names: &[String],
    samples: &[Sample],
    max: usize,
) -> Vec<Vec<u8>> {
    let idx = i32::try_from(index).map_or(OscType::Long(index as i64), OscType::Int);
    let frame = OscMessage { addr: format!("{prefix}/frame"), args: vec![idx, OscType::Double(time_s)] };
    let sensor_addr = format!("{prefix}/sensor");
    let mut messages = vec![frame.clone()];
    for (name, s) in names.iter().zip(samples) {
        if !s.valid {
            continue;
        }
        let p = s.position;
        let mut args = vec![
            OscType::String(name.clone()),
            OscType::Float(p.x as f32),
            OscType::Float(p.y as f32),
            OscType::Float(p.z as f32),
        ];
        if let Some(q) = s.orientation {
            args.extend([q.w, q.x, q.y, q.z].map(|v| OscType::Float(v as f32)));
        }
        messages.push(OscMessage { addr: sensor_addr.clone(), args });
    }
    let whole = pack(messages.clone(), usize::MAX);
    if whole.len() == 1 && whole[0].len() <= max {
        return whole;
    }
    let mut out = vec![encode(&OscPacket::Message(frame))];
    out.extend(pack(messages.split_off(1), max));
    out.push(encode(&OscPacket::Message(OscMessage { addr: format!("{prefix}/end"), args: vec![] })));
    out
}

/// The `/names` message declaring sensors in order.
pub fn names_datagram(prefix: &str, names: &[String]) -> Vec<u8> {
    encode(&OscPacket::Message(OscMessage {
        addr: format!("{prefix}/names"),
        args: names.iter().map(|n| OscType::String(n.clone())).collect(),
    }))
}
