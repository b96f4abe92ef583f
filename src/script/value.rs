//! Script values as the host sees them, whatever the language, and the checks that turn them into
//! what a call needs.
//!
//! Each binding converts its own values (Rhai `Dynamic`, Lua `Value`) into [`Value`] before calling
//! the host and back afterwards; everything after that conversion is written once, here, so a wrong
//! argument gets the same message in both languages. [`Args`] carries the function and parameter
//! names so that every message says which call and which parameter was wrong. The number formats
//! ([`fmt_vec3`], [`fmt_quat`], [`Value`]'s `Display`) are Rust's shortest round-trip form in both
//! languages, so a recipe prints the same text whichever language it is written in.

use glam::{DQuat, DVec3};
use std::fmt;

/// Largest priority level a recipe may ask for (levels are sorted, not allocated, so this only
/// catches typos such as `set_priority(h, 10000000)`).
pub const MAX_PRIORITY: i64 = 10_000;

/// A script value as the host sees it, whatever the language.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Unit,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    Vec3(DVec3),
    Quat(DQuat),
    /// A constraint handle: the script-level id.
    Handle(u64),
    /// `sensor(name)`: a goal source, bound with `set_goal`.
    Sensor(String),
    /// An expression over sensors ([`super::goal_expr`]): a goal source computed every frame.
    Expr(super::goal_expr::GoalExpr),
    /// The frame object passed to `on_frame`.
    Frame,
    Array(Vec<Value>),
    /// Named fields, sorted by name (Lua tables have no order; sorting keeps both languages equal).
    Map(Vec<(String, Value)>),
    /// A script value primo has no use for (a function, a closure, ...), by its type name.
    Foreign(&'static str),
}

impl Value {
    /// "a number", "a string", ... for messages.
    pub fn describe(&self) -> String {
        match self {
            Value::Unit => "nothing (unit/nil)".into(),
            Value::Bool(_) => "a boolean".into(),
            Value::Int(_) | Value::Float(_) => "a number".into(),
            Value::Str(_) => "a string".into(),
            Value::Vec3(_) => "a vec3".into(),
            Value::Quat(_) => "a quaternion".into(),
            Value::Handle(_) => "a constraint handle".into(),
            Value::Sensor(_) => "a sensor(...) goal".into(),
            Value::Expr(e) => format!("an expression ({})", e.kind().describe()),
            Value::Frame => "the frame".into(),
            Value::Array(_) => "an array".into(),
            Value::Map(_) => "a map".into(),
            Value::Foreign(t) => format!("a {t}"),
        }
    }
    pub(crate) fn as_f64(&self) -> Option<f64> {
        match self {
            Value::Int(i) => Some(*i as f64),
            Value::Float(f) => Some(*f),
            _ => None,
        }
    }
}

/// Numbers print the same in both languages (Rust's shortest round-trip form).
impl fmt::Display for Value {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Value::Unit => write!(f, "()"),
            Value::Bool(b) => write!(f, "{b}"),
            Value::Int(i) => write!(f, "{i}"),
            Value::Float(x) => write!(f, "{x}"),
            Value::Str(s) => write!(f, "{s}"),
            Value::Vec3(v) => write!(f, "{}", fmt_vec3(*v)),
            Value::Quat(q) => write!(f, "{}", fmt_quat(*q)),
            Value::Handle(id) => write!(f, "constraint #{id}"),
            Value::Sensor(s) => write!(f, "sensor(\"{s}\")"),
            Value::Expr(e) => write!(f, "{e}"),
            Value::Frame => write!(f, "frame"),
            Value::Array(items) => {
                write!(f, "[")?;
                for (i, v) in items.iter().enumerate() {
                    if i > 0 {
                        write!(f, ", ")?;
                    }
                    write!(f, "{v}")?;
                }
                write!(f, "]")
            }
            Value::Map(fields) => {
                write!(f, "#{{")?;
                for (i, (k, v)) in fields.iter().enumerate() {
                    if i > 0 {
                        write!(f, ", ")?;
                    }
                    write!(f, "{k}: {v}")?;
                }
                write!(f, "}}")
            }
            Value::Foreign(t) => write!(f, "<{t}>"),
        }
    }
}

pub fn fmt_vec3(v: DVec3) -> String {
    format!("vec3({}, {}, {})", v.x, v.y, v.z)
}
pub fn fmt_quat(q: DQuat) -> String {
    format!("quat({}, {}, {}, {})", q.w, q.x, q.y, q.z)
}

/// A message for the script, raised as a script error by the binding (which adds the place).
#[derive(Debug, Clone, PartialEq)]
pub struct HostError(pub String);

impl fmt::Display for HostError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

pub type HostResult = Result<Value, HostError>;

/// The arguments of one call, with typed accessors whose errors name the function and the parameter.
pub struct Args<'a> {
    pub func: &'static str,
    pub names: &'a [&'static str],
    pub values: &'a [Value],
}

impl<'a> Args<'a> {
    /// The value of parameter `i`; `None` when absent or unit/nil (optional parameters).
    pub fn opt(&self, i: usize) -> Option<&'a Value> {
        match self.values.get(i) {
            None | Some(Value::Unit) => None,
            Some(v) => Some(v),
        }
    }
    fn name(&self, i: usize) -> &'static str {
        self.names.get(i).copied().unwrap_or("argument")
    }
    pub fn bad(&self, i: usize, expected: &str) -> HostError {
        let got = self.values.get(i).map_or_else(|| "nothing".to_string(), Value::describe);
        HostError(format!("{}: {} must be {expected}, got {got}", self.func, self.name(i)))
    }
    pub fn err(&self, msg: impl fmt::Display) -> HostError {
        HostError(format!("{}: {msg}", self.func))
    }
    pub fn value(&self, i: usize, expected: &str) -> Result<&'a Value, HostError> {
        self.opt(i).ok_or_else(|| self.bad(i, expected))
    }
    /// A finite number (integers are accepted where numbers are).
    pub fn num(&self, i: usize) -> Result<f64, HostError> {
        let x = self.value(i, "a number")?.as_f64().ok_or_else(|| self.bad(i, "a number"))?;
        if x.is_finite() {
            Ok(x)
        } else {
            Err(HostError(format!("{}: {} must be finite, got {x}", self.func, self.name(i))))
        }
    }
    /// A number that may be NaN or infinite (math helpers compute like the language would).
    pub fn any_num(&self, i: usize) -> Result<f64, HostError> {
        self.value(i, "a number")?.as_f64().ok_or_else(|| self.bad(i, "a number"))
    }
    pub fn int(&self, i: usize) -> Result<i64, HostError> {
        match self.value(i, "an integer")? {
            Value::Int(n) => Ok(*n),
            Value::Float(x) if x.fract() == 0.0 && x.abs() < 9.0e15 => Ok(*x as i64),
            _ => Err(self.bad(i, "an integer")),
        }
    }
    pub fn str(&self, i: usize) -> Result<&'a str, HostError> {
        match self.value(i, "a string")? {
            Value::Str(s) => Ok(s),
            _ => Err(self.bad(i, "a string")),
        }
    }
    pub fn vec3(&self, i: usize) -> Result<DVec3, HostError> {
        match self.value(i, "a vec3")? {
            Value::Vec3(v) => Ok(*v),
            _ => Err(self.bad(i, "a vec3")),
        }
    }
    pub fn quat(&self, i: usize) -> Result<DQuat, HostError> {
        match self.value(i, "a quaternion")? {
            Value::Quat(q) => Ok(*q),
            _ => Err(self.bad(i, "a quaternion")),
        }
    }
    pub fn handle(&self, i: usize) -> Result<u64, HostError> {
        match self.opt(i) {
            Some(Value::Handle(id)) => Ok(*id),
            _ => {
                let got = self.values.get(i).map_or_else(|| "nothing".to_string(), Value::describe);
                Err(HostError(format!("{}: not a constraint handle (got {got})", self.func)))
            }
        }
    }
    /// An options map; absent, unit and an empty Lua table are all "no options".
    pub fn map(&self, i: usize) -> Result<&'a [(String, Value)], HostError> {
        match self.opt(i) {
            None => Ok(&[]),
            Some(Value::Map(m)) => Ok(m),
            Some(Value::Array(a)) if a.is_empty() => Ok(&[]),
            Some(_) => Err(self.bad(i, "a map of options")),
        }
    }
}

/// A finite vector, or an error naming `what`.
pub(crate) fn finite_vec3(func: &str, what: &str, v: DVec3) -> Result<DVec3, HostError> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(HostError(format!("{func}: {what} {} is not finite; goals must be finite numbers", fmt_vec3(v))))
    }
}

/// A unit quaternion from any finite non-zero one.
pub(crate) fn unit_quat(func: &str, what: &str, q: DQuat) -> Result<DQuat, HostError> {
    let len = q.length();
    if !q.is_finite() || !len.is_finite() {
        return Err(HostError(format!("{func}: {what} {} is not finite; goals must be finite numbers", fmt_quat(q))));
    }
    if len < 1e-12 {
        return Err(HostError(format!("{func}: {what} is a zero quaternion")));
    }
    Ok(q / len)
}

/// A priority level from 1 (highest) to [`MAX_PRIORITY`].
pub(crate) fn priority(func: &str, v: &Value) -> Result<u32, HostError> {
    let n = match v {
        Value::Int(n) => *n,
        Value::Float(x) if x.fract() == 0.0 && x.abs() < 1e9 => *x as i64,
        _ => {
            return Err(HostError(format!(
                "{func}: priority must be an integer level (1 is highest), got {}",
                v.describe()
            )))
        }
    };
    if !(1..=MAX_PRIORITY).contains(&n) {
        return Err(HostError(format!("{func}: priority must be from 1 (highest) to {MAX_PRIORITY}, got {n}")));
    }
    Ok(n as u32)
}

/// A weight: finite and > 0.
pub(crate) fn weight(func: &str, v: &Value) -> Result<f64, HostError> {
    match v.as_f64() {
        Some(w) if w.is_finite() && w > 0.0 => Ok(w),
        Some(w) => Err(HostError(format!("{func}: weight must be a finite number > 0, got {w}"))),
        None => Err(HostError(format!("{func}: weight must be a number, got {}", v.describe()))),
    }
}
