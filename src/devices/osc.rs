//! OSC over UDP: sensor input ([`OscDevice`], `osc://ADDR:PORT`) and solved-posture output
//! ([`OscOut`]) for Max, Pure Data, SuperCollider and friends. Reference: `docs/osc.md`.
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
use crate::frame::SensorFrame;
use crate::recordings::Sample;
use crate::sinks::{FrameOut, Sink};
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

/// Resolves `ADDR:PORT`, `osc://ADDR:PORT` or `:PORT` (all interfaces).
pub fn parse_socket_addr(text: &str) -> Result<SocketAddr, String> {
    let t = text.trim().trim_start_matches("osc:").trim_start_matches("//").trim_end_matches('/');
    let t = if t.starts_with(':') { format!("0.0.0.0{t}") } else { t.to_string() };
    t.to_socket_addrs()
        .map_err(|e| format!("'{t}' is not an address:port ({e})"))?
        .next()
        .ok_or_else(|| format!("'{t}' resolves to no address"))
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
        let addr = parse_socket_addr(&uri.body).map_err(|m| DeviceError::uri(&text, m))?;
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
fn pack(messages: Vec<OscMessage>, max: usize) -> Vec<Vec<u8>> {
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

/// An OSC address component from a joint or constraint name: characters that OSC reserves
/// (space `#` `*` `,` `/` `?` `[` `]` `{` `}`) and control characters become `_`.
pub fn address_component(name: &str) -> String {
    let s: String = name.chars().map(|c| if c.is_control() || " #*,/?[]{}".contains(c) { '_' } else { c }).collect();
    if s.is_empty() {
        "_".into()
    } else {
        s
    }
}

/// What [`OscOut`] sends and how often.
#[derive(Debug, Clone, PartialEq)]
pub struct OscOutConfig {
    /// Address prefix (default `/primo`).
    pub prefix: String,
    /// Most frames per second to send (`None`: every frame). Frames that come sooner are skipped.
    pub rate_hz: Option<f64>,
    /// `/primo/joint/<joint> x y z`: world joint positions, metres.
    pub joints: bool,
    /// `/primo/angles/<joint> v...`: the joint's degree-of-freedom values.
    pub angles: bool,
    /// Send rotation values in degrees instead of radians (translations stay metres).
    pub degrees: bool,
    /// `/primo/error/<constraint> e` and `/primo/level/<priority> e`: residuals after the solve.
    pub errors: bool,
    /// Largest datagram (frames are split into several bundles beyond it).
    pub max_datagram: usize,
}

impl Default for OscOutConfig {
    fn default() -> Self {
        OscOutConfig {
            prefix: DEFAULT_PREFIX.into(),
            rate_hz: None,
            joints: true,
            angles: true,
            degrees: false,
            errors: true,
            max_datagram: MAX_DATAGRAM,
        }
    }
}

/// Sends solved postures and constraint errors over OSC (see `docs/osc.md` for the addresses). Also a
/// [`Sink`], so a session can hand it every solved frame.
///
/// Every value is a 32-bit float. One frame goes out as one bundle (several when it exceeds
/// `max_datagram`), starting with `/primo/frame index time_s`. Sending never blocks and a failed send
/// (nobody listening, network down) is counted, not raised: a musician's patch that is closed must not
/// stop the capture.
pub struct OscOut {
    socket: UdpSocket,
    target: SocketAddr,
    config: OscOutConfig,
    min_interval: Option<Duration>,
    last_sent: Option<Instant>,
    /// Frames sent.
    pub sent: u64,
    /// Frames skipped by the rate limit.
    pub skipped: u64,
    /// Datagrams that failed to send.
    pub send_errors: u64,
}

/// One constraint's value for [`OscOut::send_values`].
pub struct NamedValue<'a> {
    pub name: &'a str,
    pub value: f64,
}

impl OscOut {
    /// Sends to `target` (`ADDR:PORT` or `osc://ADDR:PORT`).
    pub fn new(target: &str, config: OscOutConfig) -> Result<Self, DeviceError> {
        let addr = parse_socket_addr(target).map_err(|m| DeviceError::uri(target, m))?;
        let bind: SocketAddr = if addr.is_ipv4() { ([0, 0, 0, 0], 0).into() } else { "[::]:0".parse().unwrap_or(addr) };
        let socket =
            UdpSocket::bind(bind).map_err(|e| DeviceError::open(target, format!("cannot open a UDP socket: {e}")))?;
        socket.set_nonblocking(true).map_err(|source| DeviceError::Io { uri: target.to_string(), source })?;
        let min_interval =
            config.rate_hz.filter(|r| r.is_finite() && *r > 0.0).map(|r| Duration::from_secs_f64(1.0 / r));
        Ok(OscOut { socket, target: addr, config, min_interval, last_sent: None, sent: 0, skipped: 0, send_errors: 0 })
    }

    pub fn target(&self) -> SocketAddr {
        self.target
    }

    /// True when the rate limit lets a frame go at `now`; counts a skip otherwise.
    fn rate_allows(&mut self, now: Instant) -> bool {
        if let (Some(min), Some(last)) = (self.min_interval, self.last_sent) {
            // A little slack so that a 60 Hz limit passes a 60 Hz stream with jitter.
            if now.saturating_duration_since(last) + min / 10 < min {
                self.skipped += 1;
                return false;
            }
        }
        true
    }

    /// Sends one frame from plain values: joint positions, joint degree-of-freedom values (with a
    /// flag per value, true for rotations), and constraint and level residuals. Returns false when
    /// the rate limit skipped it.
    pub fn send_values(
        &mut self,
        index: u64,
        time_s: f64,
        joints: &[(&str, DVec3)],
        angles: &[(&str, Vec<(f64, bool)>)],
        errors: &[NamedValue],
        levels: &[(u32, f64)],
    ) -> bool {
        let now = Instant::now();
        if !self.rate_allows(now) {
            return false;
        }
        self.send_unlimited(now, index, time_s, joints, angles, errors, levels);
        true
    }

    #[allow(clippy::too_many_arguments)]
    fn send_unlimited(
        &mut self,
        now: Instant,
        index: u64,
        time_s: f64,
        joints: &[(&str, DVec3)],
        angles: &[(&str, Vec<(f64, bool)>)],
        errors: &[NamedValue],
        levels: &[(u32, f64)],
    ) {
        self.last_sent = Some(now);
        let p = self.config.prefix.trim_end_matches('/').to_string();
        let idx = i32::try_from(index).map_or(OscType::Long(index as i64), OscType::Int);
        let mut messages =
            vec![OscMessage { addr: format!("{p}/frame"), args: vec![idx, OscType::Float(time_s as f32)] }];
        if self.config.joints {
            for (name, pos) in joints {
                messages.push(OscMessage {
                    addr: format!("{p}/joint/{}", address_component(name)),
                    args: pos.to_array().iter().map(|v| OscType::Float(*v as f32)).collect(),
                });
            }
        }
        if self.config.angles {
            for (name, values) in angles {
                if values.is_empty() {
                    continue;
                }
                let args = values
                    .iter()
                    .map(
                        |(v, rot)| OscType::Float(if *rot && self.config.degrees { v.to_degrees() } else { *v } as f32),
                    )
                    .collect();
                messages.push(OscMessage { addr: format!("{p}/angles/{}", address_component(name)), args });
            }
        }
        if self.config.errors {
            for e in errors {
                messages.push(OscMessage {
                    addr: format!("{p}/error/{}", address_component(e.name)),
                    args: vec![OscType::Float(e.value as f32)],
                });
            }
            for (level, value) in levels {
                messages
                    .push(OscMessage { addr: format!("{p}/level/{level}"), args: vec![OscType::Float(*value as f32)] });
            }
        }
        for datagram in pack(messages, self.config.max_datagram.max(64)) {
            if self.socket.send_to(&datagram, self.target).is_err() {
                self.send_errors += 1;
            }
        }
        self.sent += 1;
    }

    /// Sends one solved frame (joint positions from the forward kinematics, degree-of-freedom values
    /// from the posture, residuals from the solve report). Unnamed constraints are called
    /// `<kind><n>`, `n` their position in the report.
    pub fn send_frame(&mut self, o: &FrameOut) -> bool {
        let now = Instant::now();
        if !self.rate_allows(now) {
            return false;
        }
        let sk = o.skeleton;
        let joints: Vec<(&str, DVec3)> =
            sk.joints().iter().enumerate().map(|(j, joint)| (joint.name.as_str(), o.fk.joint_position(j))).collect();
        let angles: Vec<(&str, Vec<(f64, bool)>)> = sk
            .joints()
            .iter()
            .enumerate()
            .map(|(j, joint)| {
                let values = sk
                    .dof_range(j)
                    .map(|d| {
                        let v = o.posture.q.get(d).copied().unwrap_or(0.0);
                        (v, sk.dof(d).kind == crate::skeleton::DofKind::Rotation)
                    })
                    .collect();
                (joint.name.as_str(), values)
            })
            .collect();
        let names: Vec<String> = o
            .report
            .tasks
            .iter()
            .enumerate()
            .map(|(n, t)| {
                let task = o.tasks.get(t.handle);
                match task.and_then(|x| x.name.clone()) {
                    Some(name) => name,
                    None => format!("{}{n}", task.map_or("constraint", |x| x.kind.kind_name())),
                }
            })
            .collect();
        let errors: Vec<NamedValue> =
            o.report.tasks.iter().zip(&names).map(|(t, name)| NamedValue { name, value: t.residual }).collect();
        let levels: Vec<(u32, f64)> =
            o.report.levels.iter().filter(|l| l.tasks > 0).map(|l| (l.priority, l.residual)).collect();
        self.send_unlimited(now, o.index, o.time_s, &joints, &angles, &errors, &levels);
        true
    }
}

impl Sink for OscOut {
    fn frame(&mut self, out: &FrameOut) -> anyhow::Result<()> {
        self.send_frame(out);
        Ok(())
    }
    fn finish(&mut self) -> anyhow::Result<()> {
        Ok(())
    }
    fn describe(&self) -> String {
        format!(
            "OSC out          {} ({} frames sent, {} skipped by the rate limit, {} send errors)",
            self.target, self.sent, self.skipped, self.send_errors
        )
    }
}

/// Sends the messages recipes queue with `osc_send` to one target, one bundle per frame. Like
/// [`OscOut`] it never blocks and counts failed sends instead of raising them.
pub struct RecipeOscSender {
    socket: UdpSocket,
    target: SocketAddr,
    /// Messages sent.
    pub sent: u64,
    /// Datagrams that failed to send.
    pub send_errors: u64,
}

impl RecipeOscSender {
    /// Sends to `target` (`ADDR:PORT` or `osc://ADDR:PORT`).
    pub fn new(target: &str) -> Result<Self, DeviceError> {
        let addr = parse_socket_addr(target).map_err(|m| DeviceError::uri(target, m))?;
        let bind: SocketAddr = if addr.is_ipv4() { ([0, 0, 0, 0], 0).into() } else { "[::]:0".parse().unwrap_or(addr) };
        let socket =
            UdpSocket::bind(bind).map_err(|e| DeviceError::open(target, format!("cannot open a UDP socket: {e}")))?;
        socket.set_nonblocking(true).map_err(|source| DeviceError::Io { uri: target.to_string(), source })?;
        Ok(RecipeOscSender { socket, target: addr, sent: 0, send_errors: 0 })
    }

    pub fn target(&self) -> SocketAddr {
        self.target
    }

    /// Sends one frame's messages (nothing when there are none).
    pub fn send(&mut self, messages: &[crate::script::OscOutgoing]) {
        if messages.is_empty() {
            return;
        }
        let osc = messages
            .iter()
            .map(|m| OscMessage {
                addr: m.address.clone(),
                args: m
                    .values
                    .iter()
                    .map(|v| match v {
                        crate::script::OscValue::Float(x) => OscType::Float(*x),
                        crate::script::OscValue::Int(n) => OscType::Int(*n),
                        crate::script::OscValue::Str(s) => OscType::String(s.clone()),
                        crate::script::OscValue::Bool(b) => OscType::Bool(*b),
                    })
                    .collect(),
            })
            .collect();
        for datagram in pack(osc, MAX_DATAGRAM) {
            if self.socket.send_to(&datagram, self.target).is_err() {
                self.send_errors += 1;
            }
        }
        self.sent += messages.len() as u64;
    }
}
