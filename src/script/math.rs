//! The math helpers of the recipe API (`vec3`, `quat`, `lerp`, `rotate`, ...), written once in Rust
//! for both languages so that a recipe computes the same bits in Rhai and in Lua. (The Lua prelude
//! does vector arithmetic in Lua, which is exact IEEE addition and multiplication either way; what
//! rounds differently, rotations and normalisation, comes here.)
//!
//! The helpers compute like the language would where that is harmless (`vec3(0/0, ...)` is allowed,
//! [`Args::any_num`]) and refuse what would silently give a non-rotation (a zero quaternion).
//!
//! Given a `sensor(name)` or an expression among their arguments, the helpers build an expression
//! instead of computing ([`super::goal_expr`]), which then computes with the functions below.

use super::goal_expr::build_call;
use super::value::{fmt_vec3, unit_quat, Args, HostResult, Value};
use glam::{DQuat, DVec3};

/// `normalize(v)` for vectors: `None` for a vector too short (or not finite) to have a direction.
pub(crate) fn normalized_vec3(v: DVec3) -> Option<DVec3> {
    let len = v.length();
    (len.is_finite() && len > 1e-12).then(|| v / len)
}

/// `quat_axis_angle(axis, angle)`: `None` for an axis that is zero or not finite.
pub(crate) fn axis_angle(axis: DVec3, angle: f64) -> Option<DQuat> {
    (axis.is_finite() && axis.length() >= 1e-12).then(|| DQuat::from_axis_angle(axis.normalize(), angle))
}

pub fn m_vec3(a: &Args) -> HostResult {
    if let Some(expr) = build_call(a) {
        return expr;
    }
    Ok(Value::Vec3(DVec3::new(a.any_num(0)?, a.any_num(1)?, a.any_num(2)?)))
}
pub fn m_quat(a: &Args) -> HostResult {
    let q = DQuat::from_xyzw(a.num(1)?, a.num(2)?, a.num(3)?, a.num(0)?);
    Ok(Value::Quat(unit_quat(a.func, "the quaternion", q)?))
}
pub fn m_quat_axis_angle(a: &Args) -> HostResult {
    if let Some(expr) = build_call(a) {
        return expr;
    }
    let axis = a.vec3(0)?;
    let angle = a.num(1)?;
    match axis_angle(axis, angle) {
        Some(q) => Ok(Value::Quat(q)),
        None => Err(a.err(format!("axis must be a finite non-zero vec3, got {}", fmt_vec3(axis)))),
    }
}
pub fn m_lerp(a: &Args) -> HostResult {
    if let Some(expr) = build_call(a) {
        return expr;
    }
    let t = a.any_num(2)?;
    match (a.value(0, "a number, vec3 or quaternion")?, a.value(1, "the same kind of value as a")?) {
        (Value::Vec3(x), Value::Vec3(y)) => Ok(Value::Vec3(x.lerp(*y, t))),
        (Value::Quat(x), Value::Quat(y)) => Ok(Value::Quat(x.slerp(*y, t))),
        (x, y) => match (x.as_f64(), y.as_f64()) {
            (Some(x), Some(y)) => Ok(Value::Float(x + (y - x) * t)),
            _ => Err(a.err(format!(
                "a and b must be two numbers, vec3s or quaternions, got {} and {}",
                x.describe(),
                y.describe()
            ))),
        },
    }
}
pub fn m_dot(a: &Args) -> HostResult {
    if let Some(expr) = build_call(a) {
        return expr;
    }
    Ok(Value::Float(a.vec3(0)?.dot(a.vec3(1)?)))
}
pub fn m_cross(a: &Args) -> HostResult {
    if let Some(expr) = build_call(a) {
        return expr;
    }
    Ok(Value::Vec3(a.vec3(0)?.cross(a.vec3(1)?)))
}
pub fn m_normalize(a: &Args) -> HostResult {
    if let Some(expr) = build_call(a) {
        return expr;
    }
    match a.value(0, "a vec3 or quaternion")? {
        Value::Vec3(v) => match normalized_vec3(*v) {
            Some(n) => Ok(Value::Vec3(n)),
            None => Err(a.err(format!("cannot normalize {}", fmt_vec3(*v)))),
        },
        Value::Quat(q) => Ok(Value::Quat(unit_quat(a.func, "the quaternion", *q)?)),
        _ => Err(a.bad(0, "a vec3 or quaternion")),
    }
}
pub fn m_length(a: &Args) -> HostResult {
    if let Some(expr) = build_call(a) {
        return expr;
    }
    match a.value(0, "a vec3 or quaternion")? {
        Value::Vec3(v) => Ok(Value::Float(v.length())),
        Value::Quat(q) => Ok(Value::Float(q.length())),
        _ => Err(a.bad(0, "a vec3 or quaternion")),
    }
}
pub fn m_distance(a: &Args) -> HostResult {
    if let Some(expr) = build_call(a) {
        return expr;
    }
    Ok(Value::Float(a.vec3(0)?.distance(a.vec3(1)?)))
}
pub fn m_rotate(a: &Args) -> HostResult {
    if let Some(expr) = build_call(a) {
        return expr;
    }
    Ok(Value::Vec3(a.quat(0)? * a.vec3(1)?))
}
pub fn m_deg(a: &Args) -> HostResult {
    if let Some(expr) = build_call(a) {
        return expr;
    }
    Ok(Value::Float(a.any_num(0)?.to_degrees()))
}
pub fn m_rad(a: &Args) -> HostResult {
    if let Some(expr) = build_call(a) {
        return expr;
    }
    Ok(Value::Float(a.any_num(0)?.to_radians()))
}
pub fn m_inverse(a: &Args) -> HostResult {
    if let Some(expr) = build_call(a) {
        return expr;
    }
    Ok(Value::Quat(a.quat(0)?.inverse()))
}
