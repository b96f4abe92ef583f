//! What a recipe sends out of its frame: log lines (`log`, `print`) and OSC messages (`osc_send`).
//!
//! Both are bounded, because a recipe is untrusted code run every frame: a loop that logs or sends
//! without end must cost memory and network traffic up to a fixed limit, never more. What goes over
//! the limit is dropped and counted, so the session can say how much was lost. OSC arguments are
//! checked and flattened when `osc_send` is called, so a bad call is an error at its line rather than
//! a malformed packet later.

use super::value::{Args, HostError, HostResult, Value};

/// Log lines kept between two `take_logs` calls; older ones are dropped and counted.
const MAX_LOG_LINES: usize = 1000;
/// Longest log line kept (bytes); longer ones are cut at a character boundary.
const MAX_LOG_LINE_BYTES: usize = 4096;
/// Messages one frame may queue with `osc_send`; more are dropped and counted (a runaway loop in a
/// callback must not flood the network).
pub const MAX_OSC_PER_FRAME: usize = 256;
/// Values in one `osc_send` message.
const MAX_OSC_VALUES: usize = 64;

/// One OSC argument queued by a recipe.
#[derive(Debug, Clone, PartialEq)]
pub enum OscValue {
    Float(f32),
    Int(i32),
    Str(String),
    Bool(bool),
}

/// A message queued by `osc_send`, sent by the session after the frame is solved.
#[derive(Debug, Clone, PartialEq)]
pub struct OscOutgoing {
    pub address: String,
    pub values: Vec<OscValue>,
}

fn flatten_osc(a: &Args, v: &Value, out: &mut Vec<OscValue>, depth: usize) -> Result<(), HostError> {
    let too_many = || a.err(format!("at most {MAX_OSC_VALUES} values per message"));
    let push = |out: &mut Vec<OscValue>, x: OscValue| {
        if out.len() >= MAX_OSC_VALUES {
            Err(too_many())
        } else {
            out.push(x);
            Ok(())
        }
    };
    match v {
        Value::Float(x) => push(out, OscValue::Float(*x as f32)),
        Value::Int(n) => match i32::try_from(*n) {
            Ok(n) => push(out, OscValue::Int(n)),
            Err(_) => push(out, OscValue::Float(*n as f32)),
        },
        Value::Bool(b) => push(out, OscValue::Bool(*b)),
        Value::Str(s) => push(out, OscValue::Str(s.clone())),
        Value::Vec3(p) => p.to_array().iter().try_for_each(|x| push(out, OscValue::Float(*x as f32))),
        Value::Quat(q) => [q.w, q.x, q.y, q.z].iter().try_for_each(|x| push(out, OscValue::Float(*x as f32))),
        Value::Array(items) if depth == 0 => items.iter().try_for_each(|x| flatten_osc(a, x, out, depth + 1)),
        other => Err(a.err(format!(
            "values must be numbers, strings, bools, vec3s, quaternions or one array of these, got {}",
            other.describe()
        ))),
    }
}

/// The recipe's outgoing log lines and OSC messages, each bounded (see the module documentation).
#[derive(Debug, Default)]
pub struct Outbox {
    logs: Vec<String>,
    /// Log lines dropped because more than [`MAX_LOG_LINES`] piled up between two `take_logs`.
    pub dropped_logs: u64,
    osc: Vec<OscOutgoing>,
    /// `osc_send` messages dropped because a frame queued more than [`MAX_OSC_PER_FRAME`].
    pub dropped_osc: u64,
}

impl Outbox {
    /// `log(values...)`: the values printed as both languages print them, separated by spaces.
    pub fn log(&mut self, a: &Args) -> HostResult {
        let line = a.values.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(" ");
        self.push_log(line);
        Ok(Value::Unit)
    }

    /// Adds a log line (also used for `print`).
    pub fn push_log(&mut self, mut line: String) {
        if line.len() > MAX_LOG_LINE_BYTES {
            let mut cut = MAX_LOG_LINE_BYTES;
            while !line.is_char_boundary(cut) {
                cut -= 1;
            }
            line.truncate(cut);
            line.push_str("...");
        }
        if self.logs.len() >= MAX_LOG_LINES {
            self.logs.remove(0);
            self.dropped_logs += 1;
        }
        self.logs.push(line);
    }

    pub fn take_logs(&mut self) -> Vec<String> {
        std::mem::take(&mut self.logs)
    }

    /// `osc_send(address, values)`: checks the address and flattens the values now, so a bad call is
    /// an error at its line, not a malformed packet later.
    pub fn osc_send(&mut self, a: &Args) -> HostResult {
        let address = a.str(0)?;
        if !address.starts_with('/') || address.len() > 256 {
            return Err(
                a.err(format!("the address must start with '/' and be at most 256 characters, got '{address}'"))
            );
        }
        if let Some(c) =
            address.chars().find(|c| c.is_whitespace() || matches!(c, '#' | '*' | '?' | ',' | '[' | ']' | '{' | '}'))
        {
            return Err(a.err(format!("the address '{address}' contains '{c}', which OSC reserves")));
        }
        let mut values = Vec::new();
        flatten_osc(a, a.value(1, "a value or an array of values")?, &mut values, 0)?;
        if self.osc.len() >= MAX_OSC_PER_FRAME {
            self.dropped_osc += 1;
            return Ok(Value::Unit);
        }
        self.osc.push(OscOutgoing { address: address.to_string(), values });
        Ok(Value::Unit)
    }

    /// The messages queued by `osc_send` since the last call.
    pub fn take_osc(&mut self) -> Vec<OscOutgoing> {
        std::mem::take(&mut self.osc)
    }
}
