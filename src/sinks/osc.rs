//! OSC out over UDP: solved postures and residuals ([`OscOut`], a [`Sink`]) and the messages that
//! recipes queue with `osc_send` ([`RecipeOscSender`]). Reference: `docs/osc.md`. The packet
//! encoding and the address parsing are the input side's ([`crate::devices::osc`]), so both
//! directions speak the same protocol.

use super::{FrameOut, Sink};
use crate::devices::osc::{pack, parse_socket_addr, DEFAULT_PREFIX, MAX_DATAGRAM};
use crate::devices::DeviceError;
use crate::script::{OscOutgoing, OscValue};
use glam::DVec3;
use rosc::{OscMessage, OscType};
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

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
        let addr =
            parse_socket_addr(target).map_err(|source| DeviceError::Address { uri: target.to_string(), source })?;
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
        let addr =
            parse_socket_addr(target).map_err(|source| DeviceError::Address { uri: target.to_string(), source })?;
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
    pub fn send(&mut self, messages: &[OscOutgoing]) {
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
                        OscValue::Float(x) => OscType::Float(*x),
                        OscValue::Int(n) => OscType::Int(*n),
                        OscValue::Str(s) => OscType::String(s.clone()),
                        OscValue::Bool(b) => OscType::Bool(*b),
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
