//! The Rhai side of goal expressions ([`super::goal_expr`]): the operators, fields and Rhai's own
//! float functions on `sensor(name)` values and expressions. The API's math helpers (`vec3`,
//! `rotate`, ...) need nothing here: they take `Dynamic` arguments, reach the host as values and
//! build the expression there, the same way for Lua.
//!
//! Rhai picks a registered function by the exact types of its arguments, so each operator is
//! registered for every pair of operand types that has an expression or a sensor on at least one
//! side; the kind check of [`GoalExpr`] then says which pairs make sense.

use super::goal_expr::{GoalExpr, Op1, Op2};
use super::rhai_host::SensorRef;
use super::value::Value;
use glam::{DQuat, DVec3};
use rhai::{Engine, EvalAltResult, Position, INT};

/// A script value that can stand in an expression.
trait Operand: Clone + Send + Sync + 'static {
    fn value(self) -> Value;
}
impl Operand for GoalExpr {
    fn value(self) -> Value {
        Value::Expr(self)
    }
}
impl Operand for SensorRef {
    fn value(self) -> Value {
        Value::Sensor(self.0)
    }
}
impl Operand for DVec3 {
    fn value(self) -> Value {
        Value::Vec3(self)
    }
}
impl Operand for DQuat {
    fn value(self) -> Value {
        Value::Quat(self)
    }
}
impl Operand for f64 {
    fn value(self) -> Value {
        Value::Float(self)
    }
}
impl Operand for INT {
    fn value(self) -> Value {
        Value::Int(self)
    }
}

fn error(message: String) -> Box<EvalAltResult> {
    Box::new(EvalAltResult::ErrorRuntime(message.into(), Position::NONE))
}

/// The operand of a value that [`Operand`] produced (never `None`: every one of them can stand).
fn operand<T: Operand>(x: T) -> Result<GoalExpr, Box<EvalAltResult>> {
    let v = x.value();
    GoalExpr::operand(&v).ok_or_else(|| error(format!("{} cannot be part of an expression", v.describe())))
}

fn binary<A: Operand, B: Operand>(engine: &mut Engine, name: &'static str, op: Op2) {
    engine.register_fn(name, move |a: A, b: B| -> Result<GoalExpr, Box<EvalAltResult>> {
        GoalExpr::binary(op, operand(a)?, operand(b)?).map_err(error)
    });
}

/// `name(a, b)` for every pair with an expression or a sensor on at least one side.
fn binary_all(engine: &mut Engine, name: &'static str, op: Op2) {
    fn with_other<T: Operand>(engine: &mut Engine, name: &'static str, op: Op2) {
        binary::<GoalExpr, T>(engine, name, op);
        binary::<T, GoalExpr>(engine, name, op);
        binary::<SensorRef, T>(engine, name, op);
        binary::<T, SensorRef>(engine, name, op);
    }
    binary::<GoalExpr, GoalExpr>(engine, name, op);
    binary::<GoalExpr, SensorRef>(engine, name, op);
    binary::<SensorRef, GoalExpr>(engine, name, op);
    binary::<SensorRef, SensorRef>(engine, name, op);
    with_other::<DVec3>(engine, name, op);
    with_other::<DQuat>(engine, name, op);
    with_other::<f64>(engine, name, op);
    with_other::<INT>(engine, name, op);
}

fn unary<A: Operand>(engine: &mut Engine, name: &'static str, op: Op1) {
    engine.register_fn(name, move |a: A| -> Result<GoalExpr, Box<EvalAltResult>> {
        GoalExpr::unary(op, operand(a)?).map_err(error)
    });
}

fn field<A: Operand>(engine: &mut Engine, name: &'static str, op: Op1) {
    engine.register_get(name, move |a: &mut A| -> Result<GoalExpr, Box<EvalAltResult>> {
        GoalExpr::unary(op, operand(a.clone())?).map_err(error)
    });
}

pub(super) fn register(engine: &mut Engine) {
    engine.register_type_with_name::<GoalExpr>("Expr");
    for (name, op) in [("+", Op2::Add), ("-", Op2::Sub), ("*", Op2::Mul), ("/", Op2::Div), ("atan", Op2::Atan2)] {
        binary_all(engine, name, op);
    }
    let functions = [
        ("-", Op1::Neg),
        ("sqrt", Op1::Sqrt),
        ("sin", Op1::Sin),
        ("cos", Op1::Cos),
        ("tan", Op1::Tan),
        ("asin", Op1::Asin),
        ("acos", Op1::Acos),
        ("atan", Op1::Atan),
        ("abs", Op1::Abs),
    ];
    for (name, op) in functions {
        unary::<GoalExpr>(engine, name, op);
        unary::<SensorRef>(engine, name, op);
    }
    for (name, op) in [("x", Op1::X), ("y", Op1::Y), ("z", Op1::Z)] {
        field::<GoalExpr>(engine, name, op);
        field::<SensorRef>(engine, name, op);
    }
    engine
        .register_get("orientation", |s: &mut SensorRef| GoalExpr::sensor_orientation(&s.0))
        .register_fn("to_string", |e: &mut GoalExpr| e.to_string())
        .register_fn("to_debug", |e: &mut GoalExpr| e.to_string());
}
