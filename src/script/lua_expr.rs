//! The Lua side of goal expressions ([`super::goal_expr`]). An expression is a table with primo's
//! protected `primo.Expr` metatable and one field, the index of the expression in this state's
//! [`Types`]; the prelude gives that metatable and the sensor's the operators, fields and the
//! `math` functions, which all end in `fast.expr_op` here. The API's math helpers (`primo.vec3`,
//! `primo.rotate`, ...) need nothing here: they reach the host with the expression as a value and
//! build there, the same way for Rhai.

use super::goal_expr::{GoalExpr, Op1, Op2};
use super::lua_host::{from_value, located, to_value, Types};
use super::value::Value;
use mlua::{Lua, Table, Value as LuaValue};
use std::sync::Arc;

/// Expressions one Lua state may build: a recipe builds a few dozen at its top level, and this
/// stops a callback that builds them every frame from growing the state without end.
const MAX_EXPRESSIONS: usize = 65_536;

/// The expression an expression table stands for.
pub(super) fn expr_of(types: &Types, t: &Table) -> Result<GoalExpr, String> {
    let id: i64 = t.raw_get("id").map_err(|_| "a broken expression value".to_string())?;
    let exprs = types.exprs.lock().unwrap_or_else(|p| p.into_inner());
    usize::try_from(id).ok().and_then(|i| exprs.get(i)).cloned().ok_or_else(|| "a broken expression value".to_string())
}

/// Keeps an expression for a new expression table; returns its index.
pub(super) fn store(types: &Types, e: GoalExpr) -> mlua::Result<i64> {
    let mut exprs = types.exprs.lock().unwrap_or_else(|p| p.into_inner());
    if exprs.len() >= MAX_EXPRESSIONS {
        return Err(mlua::Error::RuntimeError(format!(
            "more than {MAX_EXPRESSIONS} expressions built: build goal expressions once, at the top level, not in a callback"
        )));
    }
    exprs.push(e);
    Ok(exprs.len() as i64 - 1)
}

fn operand(lua: &Lua, types: &Types, v: &LuaValue) -> mlua::Result<GoalExpr> {
    let value = to_value(types, v, 0).map_err(|m| located(lua, &m))?;
    GoalExpr::operand(&value).ok_or_else(|| located(lua, &format!("cannot use {} in an expression", value.describe())))
}

/// `fast.expr_op(op, a, b)`: the expression `a op b` (or `op(a)`, or the field `b` of `a`).
fn expr_op(lua: &Lua, types: &Types, op: &str, a: &LuaValue, b: &LuaValue) -> mlua::Result<LuaValue> {
    let binary = |op: Op2| -> mlua::Result<Result<GoalExpr, String>> {
        Ok(GoalExpr::binary(op, operand(lua, types, a)?, operand(lua, types, b)?))
    };
    let unary =
        |op: Op1| -> mlua::Result<Result<GoalExpr, String>> { Ok(GoalExpr::unary(op, operand(lua, types, a)?)) };
    let built = match op {
        "add" => binary(Op2::Add)?,
        "sub" => binary(Op2::Sub)?,
        "mul" => binary(Op2::Mul)?,
        "div" => binary(Op2::Div)?,
        "atan" if !b.is_nil() => binary(Op2::Atan2)?,
        "atan" => unary(Op1::Atan)?,
        "unm" => unary(Op1::Neg)?,
        "sqrt" => unary(Op1::Sqrt)?,
        "sin" => unary(Op1::Sin)?,
        "cos" => unary(Op1::Cos)?,
        "tan" => unary(Op1::Tan)?,
        "asin" => unary(Op1::Asin)?,
        "acos" => unary(Op1::Acos)?,
        "abs" => unary(Op1::Abs)?,
        "field" => {
            let key = match b {
                LuaValue::String(s) => s.to_string_lossy(),
                _ => String::new(),
            };
            match (to_value(types, a, 0), key.as_str()) {
                (Ok(Value::Sensor(name)), "orientation") => Ok(GoalExpr::sensor_orientation(&name)),
                (_, "x") => unary(Op1::X)?,
                (_, "y") => unary(Op1::Y)?,
                (_, "z") => unary(Op1::Z)?,
                (Ok(Value::Sensor(_)), _) => {
                    Err(format!("a sensor(...) value has no field '{key}' (it has name, x, y, z, orientation)"))
                }
                _ => Err(format!("an expression has no field '{key}' (a vec3 expression has x, y, z)")),
            }
        }
        other => Err(format!("{other}: not an expression operation")),
    };
    let e = built.map_err(|m| located(lua, &m))?;
    from_value(lua, types, Value::Expr(e))
}

/// Adds `expr_op` and `expr_text` to the prelude's table of Rust functions.
pub(super) fn register(lua: &Lua, fast: &Table, types: &Arc<Types>) -> mlua::Result<()> {
    let t = types.clone();
    fast.raw_set(
        "expr_op",
        lua.create_function(move |lua, (op, a, b): (String, LuaValue, LuaValue)| expr_op(lua, &t, &op, &a, &b))?,
    )?;
    let t = types.clone();
    fast.raw_set(
        "expr_text",
        lua.create_function(move |lua, e: Table| expr_of(&t, &e).map(|e| e.to_string()).map_err(|m| located(lua, &m)))?,
    )?;
    Ok(())
}
