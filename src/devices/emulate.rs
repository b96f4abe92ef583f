//! The emulator: a recording played out as a live device, at real-time pacing, so that the live
//! path (serial decoders, OSC input, reconnection, a session's online mode) can be exercised
//! without hardware.
//!
//! Targets:
//! - `serial:PATH[?baud=B]`: an existing serial port (a USB adapter looped to another, or one end of
//!   a `socat` pair). A port that fails is reopened every second; frames meanwhile are dropped.
//! - `pty`: a pseudo-terminal the emulator creates (Unix). Its path, printed when `announce` is set
//!   and given by [`Emulator::pty_path`], is what a receiver opens with `serial:PATH`. The emulator
//!   keeps the terminal's other end open, so receivers may come and go.
//! - `osc://ADDR:PORT`: OSC datagrams to that address (the protocol argument is ignored; OSC is its
//!   own protocol).
//!
//! Pacing: output frame `k` is written `k / rate` seconds after the start. Without `rate_hz` every
//! recording frame is sent at the recording's rate times `speed`; with it, frames are picked from
//! the recording at time `k x speed / rate` (nearest frame), so a 100 Hz take can be sent at 30 Hz.
//! A write that cannot complete before the next frame is due (nobody reading a pseudo-terminal, a
//! slow serial line) is abandoned and the frame counted as dropped: a live device does not wait for
//! its reader either.

use super::fob::{FobConfig, FobEncoder, FobRecord};
use super::osc::{frame_datagrams, names_datagram, parse_socket_addr, DEFAULT_PREFIX, MAX_DATAGRAM};
use super::DeviceError;
use crate::recordings::Recording;
use serialport::SerialPort;
use std::io::ErrorKind;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The byte protocol written to a serial or pseudo-terminal target.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Protocol {
    /// The text line protocol (one line per sample).
    #[default]
    Lines,
    /// The Flock of Birds binary protocol, stream mode.
    Fob,
}

/// Everything about an emulation besides the recording and the target.
#[derive(Debug, Clone, PartialEq)]
pub struct EmulateConfig {
    pub protocol: Protocol,
    /// Output frame rate (default: the recording's rate times `speed`).
    pub rate_hz: Option<f64>,
    /// Playback speed factor.
    pub speed: f64,
    /// Start again at the first frame after the last.
    pub looping: bool,
    /// Baud rate for a `serial:` target (a pseudo-terminal ignores it).
    pub baud: u32,
    /// FoB record (default: POSITION/QUATERNION if the recording has orientations, else POSITION).
    pub fob_record: Option<FobRecord>,
    /// FoB position full scale in inches (default: the smallest of 36, 72, 144 that holds the data).
    pub fob_scale_in: Option<f64>,
    /// OSC address prefix.
    pub osc_prefix: String,
    /// Stop after this many frames (tests and demonstrations).
    pub max_frames: Option<u64>,
    /// Print the target (the pseudo-terminal path) and the URI to receive it with on stderr.
    pub announce: bool,
}

impl Default for EmulateConfig {
    fn default() -> Self {
        EmulateConfig {
            protocol: Protocol::Lines,
            rate_hz: None,
            speed: 1.0,
            looping: false,
            baud: 115_200,
            fob_record: None,
            fob_scale_in: None,
            osc_prefix: DEFAULT_PREFIX.into(),
            max_frames: None,
            announce: false,
        }
    }
}

/// What an emulation did.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct EmulateStats {
    /// Frames written completely.
    pub frames: u64,
    pub bytes: u64,
    /// Frames abandoned because the target did not take them in time, or was lost.
    pub dropped_frames: u64,
    /// Values beyond the protocol's range (FoB positions beyond full scale), clamped.
    pub clipped_values: u64,
    pub write_errors: u64,
    /// Times a lost `serial:` target was opened again.
    pub reopens: u64,
    /// Times the recording started again (looping).
    pub laps: u64,
    pub elapsed_s: f64,
}

/// Plays `recording` to `to` (`serial:PATH`, `pty`, `osc://ADDR:PORT`) in the calling thread until
/// the recording ends (unless `looping`) or `stop` is set. See [`emulate_with`] for every setting and
/// [`Emulator`] for the threaded form.
pub fn emulate(
    recording: &Recording,
    to: &str,
    protocol: Protocol,
    rate_hz: Option<f64>,
    looping: bool,
    stop: Arc<AtomicBool>,
) -> Result<EmulateStats, DeviceError> {
    let config = EmulateConfig { protocol, rate_hz, looping, ..Default::default() };
    emulate_with(recording, to, &config, stop)
}

/// [`emulate`] with every setting.
pub fn emulate_with(
    recording: &Recording,
    to: &str,
    config: &EmulateConfig,
    stop: Arc<AtomicBool>,
) -> Result<EmulateStats, DeviceError> {
    let mut plan = Plan::new(recording, to, config)?;
    if config.announce {
        plan.announce();
    }
    Ok(plan.run(recording, config, &stop))
}

/// An emulation running on its own thread (tests, and sessions that emulate their own input).
/// The target (a pseudo-terminal in particular) stays open after the last frame until the emulator
/// is joined or dropped, so a reader still gets the bytes it has not read yet. Dropping it stops the
/// thread and waits for it.
pub struct Emulator {
    handle: Option<JoinHandle<(EmulateStats, Plan)>>,
    stop: Arc<AtomicBool>,
    pty_path: Option<String>,
    receive_uri: String,
}

impl Emulator {
    /// Opens the target now (so errors and the pseudo-terminal path are known on return), then plays
    /// on a new thread.
    pub fn spawn(recording: Recording, to: &str, config: EmulateConfig) -> Result<Emulator, DeviceError> {
        let mut plan = Plan::new(&recording, to, &config)?;
        if config.announce {
            plan.announce();
        }
        let pty_path = plan.pty_path.clone();
        let receive_uri = plan.receive_uri.clone();
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let handle = std::thread::Builder::new()
            .name("primo-emulate".into())
            .spawn(move || {
                let stats = plan.run(&recording, &config, &flag);
                (stats, plan)
            })
            .map_err(|e| DeviceError::open(to, format!("cannot start the emulator thread: {e}")))?;
        Ok(Emulator { handle: Some(handle), stop, pty_path, receive_uri })
    }
    /// The pseudo-terminal's path (`pty` target).
    pub fn pty_path(&self) -> Option<&str> {
        self.pty_path.as_deref()
    }
    /// A device URI that receives this emulation (`serial:...?protocol=...`, or `osc://...`).
    pub fn receive_uri(&self) -> &str {
        &self.receive_uri
    }
    /// Asks the thread to stop (it does within about 20 ms).
    pub fn stop(&self) {
        self.stop.store(true, Ordering::Relaxed);
    }
    pub fn is_finished(&self) -> bool {
        self.handle.as_ref().is_none_or(|h| h.is_finished())
    }
    /// Waits for the end (the recording's, or `stop`) and returns the statistics.
    pub fn join(mut self) -> EmulateStats {
        self.handle.take().and_then(|h| h.join().ok()).map(|(stats, _target)| stats).unwrap_or_default()
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        self.stop();
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

enum Encoding {
    Lines,
    Fob(FobEncoder),
    Osc { prefix: String },
}

enum Target {
    Port {
        port: Option<Box<dyn SerialPort>>,
        /// `Some` for a `serial:` target that can be reopened.
        reopen: Option<(String, u32)>,
        next_retry: Instant,
        /// The pseudo-terminal's other end, held open so that writes never see a hang-up.
        #[cfg(unix)]
        _slave: Option<serialport::TTYPort>,
    },
    Osc {
        socket: UdpSocket,
        addr: SocketAddr,
    },
}

/// An opened target and how to encode for it.
pub struct Plan {
    target: Target,
    encoding: Encoding,
    pty_path: Option<String>,
    receive_uri: String,
    description: String,
    warnings: Vec<String>,
}

/// Sensor names safe inside a `names=` URI parameter.
fn uri_names(names: &[String]) -> Option<String> {
    names.iter().all(|n| !n.contains([',', '&', '?', '=', '#'])).then(|| names.join(","))
}

impl Plan {
    fn new(recording: &Recording, to: &str, config: &EmulateConfig) -> Result<Plan, DeviceError> {
        if recording.frame_count() == 0 {
            return Err(DeviceError::open(to, "the recording has no frames"));
        }
        if !(recording.rate_hz.is_finite() && recording.rate_hz > 0.0) {
            return Err(DeviceError::open(to, format!("recording rate {} Hz cannot be paced", recording.rate_hz)));
        }
        if !(config.speed.is_finite() && config.speed > 0.0) {
            return Err(DeviceError::uri(to, format!("speed {}: must be a positive factor", config.speed)));
        }
        if let Some(r) = config.rate_hz {
            if !(r.is_finite() && r > 0.0) {
                return Err(DeviceError::uri(to, format!("rate {r} Hz: must be positive")));
            }
        }
        let mut warnings = Vec::new();
        let to_trim = to.trim();
        let lower = to_trim.to_ascii_lowercase();
        if lower.starts_with("osc:") {
            let addr =
                parse_socket_addr(to_trim).map_err(|source| DeviceError::Address { uri: to.to_string(), source })?;
            let bind: SocketAddr = if addr.is_ipv4() { ([0, 0, 0, 0], 0).into() } else { ([0u16; 8], 0).into() };
            let socket =
                UdpSocket::bind(bind).map_err(|e| DeviceError::open(to, format!("cannot open a UDP socket: {e}")))?;
            socket.set_nonblocking(true).map_err(|source| DeviceError::Io { uri: to.to_string(), source })?;
            let mut receive_uri = format!("osc://{addr}");
            if config.osc_prefix != DEFAULT_PREFIX {
                receive_uri.push_str(&format!("?prefix={}", config.osc_prefix));
            }
            return Ok(Plan {
                target: Target::Osc { socket, addr },
                encoding: Encoding::Osc { prefix: config.osc_prefix.trim_end_matches('/').to_string() },
                pty_path: None,
                receive_uri,
                description: format!("OSC to {addr}"),
                warnings,
            });
        }
        let (encoding, params) = match config.protocol {
            Protocol::Lines => {
                let mut p = "protocol=lines".to_string();
                if let Some(n) = uri_names(&recording.sensor_names) {
                    p.push_str(&format!("&names={n}"));
                }
                (Encoding::Lines, p)
            }
            Protocol::Fob => {
                let fob = fob_config(recording, config, &mut warnings)
                    .map_err(|source| DeviceError::Fob { uri: to.to_string(), source })?;
                let mut p = format!(
                    "protocol=fob&record={}&birds={}&scale={}",
                    fob.record.name(),
                    fob.birds,
                    fob.full_scale_in
                );
                if let Some(n) = fob.names.as_deref().and_then(uri_names) {
                    p.push_str(&format!("&names={n}"));
                }
                let enc = FobEncoder::new(fob).map_err(|source| DeviceError::Fob { uri: to.to_string(), source })?;
                (Encoding::Fob(enc), p)
            }
        };
        if lower == "pty" {
            return Plan::pty(to, encoding, params, warnings);
        }
        let Some(rest) = to_trim.strip_prefix("serial:").or_else(|| to_trim.strip_prefix("SERIAL:")) else {
            return Err(DeviceError::uri(to, "unknown emulator target (use serial:PATH, pty or osc://ADDR:PORT)"));
        };
        let mut uri = super::Uri::parse(&format!("serial:{rest}"))?;
        let baud = uri
            .take_parsed("baud", "a baud rate like 115200", |v| v.parse::<u32>().ok().filter(|b| *b > 0))?
            .unwrap_or(config.baud);
        uri.finish()?;
        let path = uri.body.trim().to_string();
        let port = open_port(&path, baud).map_err(|m| DeviceError::open(to, m))?;
        let bytes_per_s =
            estimate_bytes_per_frame(recording, &encoding) * config.rate_hz.unwrap_or(recording.rate_hz * config.speed);
        if bytes_per_s > f64::from(baud) / 10.0 {
            warnings.push(format!(
                "{bytes_per_s:.0} bytes/s do not fit in {baud} baud ({} bytes/s): frames will be dropped",
                baud / 10
            ));
        }
        Ok(Plan {
            target: Target::Port {
                port: Some(port),
                reopen: Some((path.clone(), baud)),
                next_retry: Instant::now(),
                #[cfg(unix)]
                _slave: None,
            },
            encoding,
            pty_path: None,
            receive_uri: format!("serial:{path}?{params}&baud={baud}"),
            description: format!("serial port {path} at {baud} baud"),
            warnings,
        })
    }

    #[cfg(unix)]
    fn pty(to: &str, encoding: Encoding, params: String, warnings: Vec<String>) -> Result<Plan, DeviceError> {
        let (mut master, slave) = serialport::TTYPort::pair()
            .map_err(|e| DeviceError::open(to, format!("cannot create a pseudo-terminal: {e}")))?;
        let path = slave.name().ok_or_else(|| DeviceError::open(to, "the pseudo-terminal has no path"))?;
        let _ = master.set_timeout(Duration::from_millis(20));
        Ok(Plan {
            target: Target::Port {
                port: Some(Box::new(master)),
                reopen: None,
                next_retry: Instant::now(),
                _slave: Some(slave),
            },
            encoding,
            pty_path: Some(path.clone()),
            receive_uri: format!("serial:{path}?{params}"),
            description: format!("pseudo-terminal {path}"),
            warnings,
        })
    }

    #[cfg(not(unix))]
    fn pty(to: &str, _: Encoding, _: String, _: Vec<String>) -> Result<Plan, DeviceError> {
        Err(DeviceError::open(to, "pseudo-terminals need a Unix system; use serial:PATH with a virtual COM port pair"))
    }

    fn announce(&self) {
        eprintln!("emulating on {}", self.description);
        if let Some(p) = &self.pty_path {
            eprintln!("pty: {p}");
        }
        eprintln!("receive with: --device '{}'", self.receive_uri);
        for w in &self.warnings {
            eprintln!("warning: {w}");
        }
    }

    fn run(&mut self, recording: &Recording, config: &EmulateConfig, stop: &AtomicBool) -> EmulateStats {
        let mut stats = EmulateStats::default();
        let count = recording.frame_count() as u64;
        let rec_rate = recording.rate_hz;
        let out_rate = config.rate_hz.unwrap_or(rec_rate * config.speed);
        let period = 1.0 / out_rate;
        let names_every = out_rate.round().max(1.0) as u64;
        let names: Arc<[String]> = recording.sensor_names.clone().into();
        let start = Instant::now();
        let mut text = String::new();
        let mut bytes: Vec<u8> = Vec::new();
        let mut lap = 0;
        let mut k: u64 = 0;
        loop {
            if stop.load(Ordering::Relaxed) || config.max_frames.is_some_and(|m| k >= m) {
                break;
            }
            let frame_f = match config.rate_hz {
                None => k,
                Some(_) => (k as f64 * period * config.speed * rec_rate).round() as u64,
            };
            if frame_f / count > 0 && !config.looping {
                break;
            }
            if frame_f / count != lap {
                lap = frame_f / count;
                stats.laps += 1;
            }
            let frame = (frame_f % count) as usize;
            let time_s = frame_f as f64 / rec_rate;
            let due = start + Duration::from_secs_f64(k as f64 * period);
            if !wait_until(due, stop) {
                break;
            }
            let samples = recording.frame(frame);
            let mut datagrams = Vec::new();
            bytes.clear();
            match &self.encoding {
                Encoding::Lines => {
                    text.clear();
                    if k % names_every == 0 {
                        super::lines::write_names(&mut text, &names);
                    }
                    super::lines::write_frame(&mut text, k, time_s, &names, samples);
                    bytes.extend_from_slice(text.as_bytes());
                }
                Encoding::Fob(enc) => {
                    stats.clipped_values += enc.encode_frame(samples, &mut bytes) as u64;
                }
                Encoding::Osc { prefix } => {
                    if k % names_every == 0 {
                        datagrams.push(names_datagram(prefix, &names));
                    }
                    datagrams.extend(frame_datagrams(prefix, k, time_s, &names, samples, MAX_DATAGRAM));
                }
            }
            let write_by = due + Duration::from_secs_f64(period).max(Duration::from_millis(20));
            match &mut self.target {
                Target::Osc { socket, addr } => {
                    let mut ok = true;
                    for d in &datagrams {
                        match socket.send_to(d, *addr) {
                            Ok(n) => stats.bytes += n as u64,
                            Err(_) => {
                                stats.write_errors += 1;
                                ok = false;
                            }
                        }
                    }
                    if ok {
                        stats.frames += 1;
                    } else {
                        stats.dropped_frames += 1;
                    }
                }
                Target::Port { port, reopen, next_retry, .. } => {
                    if port.is_none() {
                        if let Some((path, baud)) = reopen.as_ref() {
                            if Instant::now() >= *next_retry {
                                match open_port(path, *baud) {
                                    Ok(p) => {
                                        *port = Some(p);
                                        stats.reopens += 1;
                                    }
                                    Err(_) => *next_retry = Instant::now() + super::serial::RETRY_INTERVAL,
                                }
                            }
                        }
                    }
                    match port.as_mut() {
                        None => stats.dropped_frames += 1,
                        Some(p) => match write_all_by(p.as_mut(), &bytes, write_by) {
                            Ok(()) => {
                                stats.frames += 1;
                                stats.bytes += bytes.len() as u64;
                            }
                            Err(WriteFailure::Late(n)) => {
                                stats.bytes += n as u64;
                                stats.dropped_frames += 1;
                            }
                            Err(WriteFailure::Broken) => {
                                stats.write_errors += 1;
                                stats.dropped_frames += 1;
                                if reopen.is_some() {
                                    *port = None;
                                    *next_retry = Instant::now() + super::serial::RETRY_INTERVAL;
                                }
                            }
                        },
                    }
                }
            }
            k += 1;
        }
        stats.elapsed_s = start.elapsed().as_secs_f64();
        self.linger(stop);
        stats
    }

    /// After the last frame, keeps a pseudo-terminal open until its reader has taken every byte
    /// (at most 2 s, or until `stop`): closing it hangs up the terminal, and a reader loses what it
    /// had not read yet.
    fn linger(&mut self, stop: &AtomicBool) {
        #[cfg(unix)]
        if let Target::Port { _slave: Some(slave), .. } = &self.target {
            let until = Instant::now() + Duration::from_secs(2);
            while Instant::now() < until && !stop.load(Ordering::Relaxed) {
                match slave.bytes_to_read() {
                    Ok(n) if n > 0 => std::thread::sleep(Duration::from_millis(5)),
                    _ => break,
                }
            }
        }
        #[cfg(not(unix))]
        let _ = stop;
    }
}

/// The FoB settings for a recording: one bird per sensor, addresses from 1, group mode for more
/// than one.
fn fob_config(
    recording: &Recording,
    config: &EmulateConfig,
    warnings: &mut Vec<String>,
) -> Result<FobConfig, super::fob::FobConfigError> {
    let has_orientation =
        (0..recording.frame_count()).any(|f| recording.frame(f).iter().any(|s| s.valid && s.orientation.is_some()));
    let record =
        config.fob_record.unwrap_or(if has_orientation { FobRecord::PositionQuaternion } else { FobRecord::Position });
    let birds = recording.sensor_count();
    let max_abs = (0..recording.frame_count())
        .flat_map(|f| recording.frame(f).iter().filter(|s| s.valid).map(|s| s.position.abs().max_element()))
        .fold(0.0f64, f64::max);
    let full_scale_in = match config.fob_scale_in {
        Some(s) => s,
        None => {
            let fits = |inches: f64| inches * super::fob::INCH_M * (8191.0 / 8192.0) >= max_abs;
            let pick = [36.0, 72.0, 144.0].into_iter().find(|s| fits(*s));
            if pick.is_none() && record.has_position() {
                warnings.push(format!(
                    "positions reach {max_abs:.3} m, beyond the largest FoB full scale (144 in = 3.658 m): they will be clipped"
                ));
            }
            pick.unwrap_or(144.0)
        }
    };
    let fob = FobConfig {
        record,
        birds,
        group: birds > 1,
        first_address: 1,
        full_scale_in,
        names: Some(recording.sensor_names.clone()),
        invert_quaternion: false,
    };
    fob.validate()?;
    Ok(fob)
}

fn estimate_bytes_per_frame(recording: &Recording, encoding: &Encoding) -> f64 {
    let n = recording.sensor_count() as f64;
    match encoding {
        Encoding::Lines => 30.0 + n * 70.0,
        Encoding::Fob(e) => n * e.config().record_len() as f64,
        Encoding::Osc { .. } => 0.0,
    }
}

fn open_port(path: &str, baud: u32) -> Result<Box<dyn SerialPort>, String> {
    serialport::new(path, baud)
        .timeout(Duration::from_millis(20))
        .open()
        .map_err(|e| format!("cannot open serial port {path}: {e}"))
}

/// Sleeps until `due` in steps of at most 20 ms; false if `stop` was set meanwhile.
fn wait_until(due: Instant, stop: &AtomicBool) -> bool {
    loop {
        if stop.load(Ordering::Relaxed) {
            return false;
        }
        let now = Instant::now();
        if now >= due {
            return true;
        }
        std::thread::sleep((due - now).min(Duration::from_millis(20)));
    }
}

enum WriteFailure {
    /// Not finished by the deadline (bytes written so far).
    Late(usize),
    Broken,
}

fn write_all_by(port: &mut dyn SerialPort, bytes: &[u8], deadline: Instant) -> Result<(), WriteFailure> {
    let mut off = 0;
    while off < bytes.len() {
        let now = Instant::now();
        if now >= deadline {
            return Err(WriteFailure::Late(off));
        }
        if port.set_timeout((deadline - now).max(Duration::from_millis(1))).is_err() {
            return Err(WriteFailure::Broken);
        }
        match port.write(&bytes[off..]) {
            Ok(0) => return Err(WriteFailure::Broken),
            Ok(n) => off += n,
            Err(e) if matches!(e.kind(), ErrorKind::TimedOut | ErrorKind::WouldBlock | ErrorKind::Interrupted) => {}
            Err(_) => return Err(WriteFailure::Broken),
        }
    }
    Ok(())
}
