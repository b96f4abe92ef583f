//! A serial port (or pseudo-terminal) feeding a byte-stream decoder: the Flock of Birds binary
//! protocol ([`super::fob`]) or text lines ([`super::lines`]).
//!
//! `serial:PATH?baud=115200&protocol=fob|lines&...` (see `docs/devices.md` for every parameter).
//!
//! A port that fails while open (a USB adapter pulled out, the other end of a pseudo-terminal
//! closed) is not an error: `poll` returns one frame with every sensor marked missing, so constraints
//! that follow those sensors go inactive instead of holding stale goals, then `None` while the device
//! tries to reopen the port every second. A port that cannot be opened at all when the device is
//! created *is* an error, since that is almost always a wrong path.

use super::fob::{FobConfig, FobDecoder, FobRecord};
use super::lines::LinesDecoder;
use super::{parse_names, sleep_until, Device, DeviceError, DeviceStats, StreamDecoder, Uri};
use crate::frame::SensorFrame;
use serialport::SerialPort;
use std::io::{ErrorKind, Read, Write};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// How long a lost port waits between attempts to reopen it.
pub const RETRY_INTERVAL: Duration = Duration::from_secs(1);
/// Read buffer size: the serial driver's own buffer is about this size, so one read drains it.
const READ_CHUNK: usize = 4096;

/// Which decoder reads the bytes.
#[derive(Debug, Clone, PartialEq)]
pub enum SerialProtocol {
    Fob(FobConfig),
    Lines { names: Option<Vec<String>> },
}

/// Settings of a serial device.
#[derive(Debug, Clone, PartialEq)]
pub struct SerialConfig {
    pub path: String,
    pub baud: u32,
    pub protocol: SerialProtocol,
    /// Quiet time that completes a partial frame; `None` derives it from the baud rate.
    pub gap: Option<Duration>,
    /// Fob only: send the record command and STREAM (`@`) to a single bird after opening.
    pub start_stream: bool,
}

impl SerialConfig {
    /// The gap: time for `bytes` bytes at the baud rate (10 bits each: start, 8 data, stop), three
    /// times over, plus 2 ms of scheduling slack. Long enough that records of one frame, sent back to
    /// back, are never split; short enough to add little latency.
    fn gap_for(&self, bytes: usize) -> Duration {
        self.gap.unwrap_or_else(|| {
            let s = 3.0 * bytes as f64 * 10.0 / f64::from(self.baud.max(1));
            Duration::from_secs_f64(s.min(1.0)) + Duration::from_millis(2)
        })
    }
}

/// A serial port device. See the module documentation.
pub struct SerialDevice {
    config: SerialConfig,
    port: Option<Box<dyn SerialPort>>,
    decoder: Box<dyn StreamDecoder>,
    next_retry: Instant,
    reconnects: u64,
    frames: u64,
    report_missing: bool,
    buf: Vec<u8>,
    last_arrival: Option<Instant>,
    last_error: Option<String>,
}

impl SerialDevice {
    /// Opens the port and builds the decoder. `uri` is used in messages only.
    pub fn open(uri: &str, config: SerialConfig) -> Result<Self, DeviceError> {
        let start = Instant::now();
        let decoder: Box<dyn StreamDecoder> = match &config.protocol {
            SerialProtocol::Fob(fob) => {
                let gap = config.gap_for(fob.record_len() * 2);
                Box::new(
                    FobDecoder::new(fob.clone(), gap, start)
                        .map_err(|source| DeviceError::Fob { uri: uri.to_string(), source })?,
                )
            }
            SerialProtocol::Lines { names } => {
                let gap = config.gap_for(4 * 64);
                Box::new(LinesDecoder::new(names.clone(), gap, start))
            }
        };
        let port = open_port(&config.path, config.baud).map_err(|e| DeviceError::open(uri, e))?;
        let mut dev = SerialDevice {
            config,
            port: Some(port),
            decoder,
            next_retry: start,
            reconnects: 0,
            frames: 0,
            report_missing: false,
            buf: vec![0; READ_CHUNK],
            last_arrival: None,
            last_error: None,
        };
        dev.start_stream();
        Ok(dev)
    }

    /// Parses `serial:PATH?...` (parameters are taken out of `uri`).
    pub fn open_uri(uri: &mut Uri) -> Result<Self, DeviceError> {
        let text = uri.text.clone();
        let path = uri.body.trim().to_string();
        if path.is_empty() {
            return Err(DeviceError::uri(&text, "no port path (serial:/dev/ttyUSB0, serial:COM3)"));
        }
        let baud = uri.take_parsed("baud", "a baud rate like 115200", |v| v.parse::<u32>().ok().filter(|b| *b > 0))?;
        let protocol = uri.take("protocol").unwrap_or_else(|| "lines".into()).to_ascii_lowercase();
        let names = uri.take_parsed("names", "comma-separated sensor names", parse_names)?;
        let gap = uri.take_parsed("gap_ms", "milliseconds", |v| v.parse::<f64>().ok().filter(|g| *g >= 0.0))?;
        let protocol = match protocol.as_str() {
            "lines" | "text" => SerialProtocol::Lines { names },
            "fob" | "flock" => {
                let mut fob = FobConfig::default();
                if let Some(r) =
                    uri.take_parsed("record", "position, angles, quaternion, posangles or posquat", FobRecord::parse)?
                {
                    fob.record = r;
                }
                if let Some(n) = uri.take_parsed("birds", "a number of birds", |v| v.parse::<usize>().ok())? {
                    fob.birds = n;
                }
                fob.group = fob.birds > 1;
                if let Some(g) = uri.take_bool("group")? {
                    fob.group = g;
                }
                if let Some(a) = uri.take_parsed("first", "an FBB address (1 to 127)", |v| v.parse::<u8>().ok())? {
                    fob.first_address = a;
                }
                if let Some(s) = uri.take_parsed("scale", "full scale in inches (36, 72 or 144)", |v| {
                    v.trim_end_matches("in").parse::<f64>().ok()
                })? {
                    fob.full_scale_in = s;
                }
                if let Some(i) = uri.take_bool("invert")? {
                    fob.invert_quaternion = i;
                }
                if names.is_some() {
                    fob.names = names;
                }
                fob.validate().map_err(|source| DeviceError::Fob { uri: text.clone(), source })?;
                SerialProtocol::Fob(fob)
            }
            other => return Err(DeviceError::uri(&text, format!("protocol={other}: use fob or lines"))),
        };
        let start_stream = uri.take_bool("start")?.unwrap_or(false);
        if start_stream {
            if let SerialProtocol::Fob(f) = &protocol {
                if f.group {
                    return Err(DeviceError::uri(
                        &text,
                        "start=1 drives a single bird only; configure a flock in group mode with its own tool",
                    ));
                }
            } else {
                return Err(DeviceError::uri(&text, "start=1 is for protocol=fob"));
            }
        }
        uri.finish()?;
        let config = SerialConfig {
            path,
            baud: baud.unwrap_or(115_200),
            protocol,
            gap: gap.map(|g| Duration::from_secs_f64(g / 1000.0)),
            start_stream,
        };
        SerialDevice::open(&text, config)
    }

    pub fn config(&self) -> &SerialConfig {
        &self.config
    }
    /// Whether the port is open now.
    pub fn is_connected(&self) -> bool {
        self.port.is_some()
    }

    fn start_stream(&mut self) {
        let SerialProtocol::Fob(fob) = &self.config.protocol else {
            return;
        };
        if !self.config.start_stream {
            return;
        }
        let cmd = [fob.record.command_byte(), b'@'];
        if let Some(port) = self.port.as_mut() {
            // Best effort: a flock that is already streaming ignores nothing harmful here.
            let _ = port.write_all(&cmd);
        }
    }

    fn lose_port(&mut self, why: String) {
        self.port = None;
        self.decoder.reset();
        self.report_missing = true;
        self.next_retry = Instant::now() + RETRY_INTERVAL;
        self.last_error = Some(why);
    }

    fn try_reopen(&mut self) {
        match open_port(&self.config.path, self.config.baud) {
            Ok(p) => {
                self.port = Some(p);
                self.reconnects += 1;
                self.last_error = None;
                self.start_stream();
            }
            Err(e) => {
                self.last_error = Some(e);
                self.next_retry = Instant::now() + RETRY_INTERVAL;
            }
        }
    }

    fn deliver(&mut self, frame: SensorFrame, at: Instant) -> Option<SensorFrame> {
        self.frames += 1;
        self.last_arrival = Some(at);
        Some(frame)
    }
}

fn open_port(path: &str, baud: u32) -> Result<Box<dyn SerialPort>, String> {
    serialport::new(path, baud)
        .timeout(Duration::from_millis(10))
        .open()
        .map_err(|e| format!("cannot open serial port {path}: {e}"))
}

impl Device for SerialDevice {
    fn sensor_names(&self) -> &Arc<[String]> {
        self.decoder.sensor_names()
    }

    fn poll(&mut self, timeout: Duration) -> Result<Option<SensorFrame>, DeviceError> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some((f, at)) = self.decoder.next_frame() {
                return Ok(self.deliver(f, at));
            }
            let now = Instant::now();
            if self.report_missing {
                self.report_missing = false;
                let f = self.decoder.missing_frame(now);
                return Ok(self.deliver(f, now));
            }
            self.decoder.idle(now);
            if let Some((f, at)) = self.decoder.next_frame() {
                return Ok(self.deliver(f, at));
            }
            if now >= deadline {
                return Ok(None);
            }
            let Some(port) = self.port.as_mut() else {
                if now >= self.next_retry {
                    self.try_reopen();
                } else {
                    sleep_until(deadline.min(self.next_retry));
                }
                continue;
            };
            // Wake up for the deadline or for the decoder's quiet-gap flush, whichever is first.
            let wake = self.decoder.idle_deadline().map_or(deadline, |d| d.min(deadline));
            let wait = wake.saturating_duration_since(now).max(Duration::from_millis(1));
            if let Err(e) = port.set_timeout(wait) {
                self.lose_port(format!("{e}"));
                continue;
            }
            match port.read(&mut self.buf) {
                Ok(0) => self.lose_port("end of file".into()),
                Ok(n) => {
                    let at = Instant::now();
                    self.decoder.feed(&self.buf[..n], at);
                }
                Err(e) if e.kind() == ErrorKind::TimedOut || e.kind() == ErrorKind::WouldBlock => {}
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) => self.lose_port(format!("{e}")),
            }
        }
    }

    fn stats(&self) -> DeviceStats {
        let mut s = self.decoder.stats();
        s.frames = self.frames;
        s.reconnects = self.reconnects;
        s
    }

    fn describe(&self) -> String {
        let state = match (&self.port, &self.last_error) {
            (Some(_), _) => String::new(),
            (None, Some(e)) => format!(" [disconnected: {e}; retrying every second]"),
            (None, None) => " [disconnected]".into(),
        };
        format!("serial {} at {} baud: {}{state}", self.config.path, self.config.baud, self.decoder.describe())
    }

    fn last_arrival(&self) -> Option<Instant> {
        self.last_arrival
    }
}
