//! Goals declared as expressions over sensors, evaluated in Rust on every frame.
//!
//! A goal that is a function of sensor samples (a hand on an instrument, a point between two
//! markers, a head orientation from a prop's axis) can be computed in `on_frame`, but then every
//! frame pays the interpreter for every operation: a few hundred nanoseconds each in Rhai and in
//! Lua, whatever the operation. The same arithmetic written at the top level on `sensor(name)`
//! values is recorded instead of computed: `sensor("BELL") - sensor("TOP")` is a [`GoalExpr`],
//! and so is everything computed from it with the operators (`+ - * /`, unary `-`, `.x .y .z`,
//! `q * v`) and the math helpers (`vec3`, `rotate`, `quat_axis_angle`, `lerp`, `dot`, `cross`,
//! `normalize`, `length`, `distance`, `inverse`, `rad`, `deg`, and the languages' own `atan`,
//! `sqrt`, `sin`, `cos`, `tan`, `asin`, `acos`, `abs`). Given as a goal (`goal:` or `set_goal`),
//! an expression binds the constraint to it: every frame the registry evaluates it from the frame's
//! samples, in Rust, with the same functions the scripts' math helpers call, so the goal has the
//! same bits as the callback that computes it (the tests compare the two).
//!
//! An expression has a kind (a number, a vec3 or a quaternion) checked when it is built, so a
//! wrong combination is an error on the line that wrote it, not on some later frame. While a sensor
//! it reads is missing (or the result is not finite, or a helper would refuse its input, such as a
//! zero axis), the goal keeps its last value, like a callback that returns early when a marker is
//! occluded; when the goal can be computed again after such frames it blends in over the
//! constraint's `goal_ramp`. A constraint bound to a single `sensor(name)` instead lets go of its
//! goal (it ramps out), because a body marker that is gone says nothing about where the body is.
//!
//! Expressions have no branches: what needs a decision each frame stays in `on_frame`.

use super::value::{fmt_quat, fmt_vec3, Args, HostError, HostResult, Value};
use glam::{DQuat, DVec3};
use std::collections::HashMap;
use std::fmt;
use std::sync::Arc;

/// Largest number of steps one compiled expression may have: a recipe builds goals from a handful
/// of operations, and this stops a loop from building one without end.
const MAX_STEPS: usize = 4096;
/// Largest nesting depth of an expression. Compiling, printing and dropping an expression recurse
/// over its nodes, so a recipe (untrusted code) that nests one inside the next in a loop would
/// otherwise overflow the stack; goals nest a dozen levels deep.
const MAX_DEPTH: u32 = 256;
/// Largest number of nodes an expression has written out, sharing expanded: `e = e + e` ten times
/// is 2 047 nodes but only 11 objects, and its text (for `primo check`) has every one of them.
const MAX_WRITTEN_NODES: u64 = 20_000;

/// What an expression evaluates to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExprKind {
    Number,
    Vec3,
    Quat,
}

impl ExprKind {
    pub(crate) fn describe(self) -> &'static str {
        match self {
            ExprKind::Number => "a number",
            ExprKind::Vec3 => "a vec3",
            ExprKind::Quat => "a quaternion",
        }
    }
}

/// A value of an expression: a constant in it, or an intermediate result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Val {
    Number(f64),
    Vec3(DVec3),
    Quat(DQuat),
}

impl Val {
    fn kind(self) -> ExprKind {
        match self {
            Val::Number(_) => ExprKind::Number,
            Val::Vec3(_) => ExprKind::Vec3,
            Val::Quat(_) => ExprKind::Quat,
        }
    }
}

/// One-operand operations.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub(crate) enum Op1 {
    Neg,
    X,
    Y,
    Z,
    Sqrt,
    Sin,
    Cos,
    Tan,
    Asin,
    Acos,
    Atan,
    Abs,
    Deg,
    Rad,
    Length,
    Normalize,
    Inverse,
}

/// Two-operand operations.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub(crate) enum Op2 {
    Add,
    Sub,
    Mul,
    Div,
    Atan2,
    Dot,
    Cross,
    Distance,
    Rotate,
    AxisAngle,
}

impl Op1 {
    fn name(self) -> &'static str {
        match self {
            Op1::Neg => "-",
            Op1::X => "x",
            Op1::Y => "y",
            Op1::Z => "z",
            Op1::Sqrt => "sqrt",
            Op1::Sin => "sin",
            Op1::Cos => "cos",
            Op1::Tan => "tan",
            Op1::Asin => "asin",
            Op1::Acos => "acos",
            Op1::Atan => "atan",
            Op1::Abs => "abs",
            Op1::Deg => "deg",
            Op1::Rad => "rad",
            Op1::Length => "length",
            Op1::Normalize => "normalize",
            Op1::Inverse => "inverse",
        }
    }
    /// The kind of the result, or `None` when the operand's kind does not fit.
    fn result(self, a: ExprKind) -> Option<ExprKind> {
        use ExprKind::*;
        match (self, a) {
            (Op1::Neg, Number | Vec3) => Some(a),
            (Op1::X | Op1::Y | Op1::Z, Vec3) => Some(Number),
            (
                Op1::Sqrt
                | Op1::Sin
                | Op1::Cos
                | Op1::Tan
                | Op1::Asin
                | Op1::Acos
                | Op1::Atan
                | Op1::Abs
                | Op1::Deg
                | Op1::Rad,
                Number,
            ) => Some(Number),
            (Op1::Length, Vec3 | Quat) => Some(Number),
            (Op1::Normalize, Vec3 | Quat) => Some(a),
            (Op1::Inverse, Quat) => Some(Quat),
            _ => None,
        }
    }
}

impl Op2 {
    fn name(self) -> &'static str {
        match self {
            Op2::Add => "+",
            Op2::Sub => "-",
            Op2::Mul => "*",
            Op2::Div => "/",
            Op2::Atan2 => "atan",
            Op2::Dot => "dot",
            Op2::Cross => "cross",
            Op2::Distance => "distance",
            Op2::Rotate => "rotate",
            Op2::AxisAngle => "quat_axis_angle",
        }
    }
    fn infix(self) -> bool {
        matches!(self, Op2::Add | Op2::Sub | Op2::Mul | Op2::Div)
    }
    fn result(self, a: ExprKind, b: ExprKind) -> Option<ExprKind> {
        use ExprKind::*;
        match (self, a, b) {
            (Op2::Add | Op2::Sub, Number, Number) | (Op2::Add | Op2::Sub, Vec3, Vec3) => Some(a),
            (Op2::Mul | Op2::Div, Number, Number) => Some(Number),
            (Op2::Mul | Op2::Div, Vec3, Number) => Some(Vec3),
            (Op2::Mul, Number, Vec3) => Some(Vec3),
            (Op2::Mul, Quat, Vec3) | (Op2::Rotate, Quat, Vec3) => Some(Vec3),
            (Op2::Mul, Quat, Quat) => Some(Quat),
            (Op2::Atan2, Number, Number) => Some(Number),
            (Op2::Dot | Op2::Distance, Vec3, Vec3) => Some(Number),
            (Op2::Cross, Vec3, Vec3) => Some(Vec3),
            (Op2::AxisAngle, Vec3, Number) => Some(Quat),
            _ => None,
        }
    }
}

#[derive(Debug)]
enum Node {
    Constant(Val),
    /// A sensor's position (metres), as `frame.sensor(name)` reads it.
    Position(String),
    /// A sensor's rotation, as `frame.orientation(name)` reads it.
    Orientation(String),
    Unary(Op1, GoalExpr),
    Binary(Op2, GoalExpr, GoalExpr),
    Vec3(GoalExpr, GoalExpr, GoalExpr),
    Lerp(GoalExpr, GoalExpr, GoalExpr),
}

/// An expression over sensors (see the module documentation). Cheap to clone: the nodes are shared,
/// and a subexpression used twice is evaluated once per frame.
#[derive(Debug, Clone)]
pub struct GoalExpr {
    node: Arc<Node>,
    kind: ExprKind,
    /// Nesting depth (a sensor or a constant is 1) and nodes written out, bounded by [`MAX_DEPTH`]
    /// and [`MAX_WRITTEN_NODES`].
    depth: u32,
    written: u64,
}

/// Two expressions are equal when they are the same expression (the same nodes), which is what the
/// queued changes compare.
impl PartialEq for GoalExpr {
    fn eq(&self, other: &GoalExpr) -> bool {
        Arc::ptr_eq(&self.node, &other.node)
    }
}

impl GoalExpr {
    /// A leaf: a sensor or a constant.
    fn leaf(node: Node, kind: ExprKind) -> GoalExpr {
        GoalExpr { node: Arc::new(node), kind, depth: 1, written: 1 }
    }
    /// A node over `children`, refused when it would be deeper or larger than the bounds.
    fn node(node: Node, kind: ExprKind, children: &[&GoalExpr]) -> Result<GoalExpr, String> {
        let depth = 1 + children.iter().map(|c| c.depth).max().unwrap_or(0);
        let written = children.iter().fold(1u64, |n, c| n.saturating_add(c.written));
        if depth > MAX_DEPTH {
            return Err(format!("the expression nests more than {MAX_DEPTH} operations deep"));
        }
        if written > MAX_WRITTEN_NODES {
            return Err(format!("the expression has more than {MAX_WRITTEN_NODES} operations written out"));
        }
        Ok(GoalExpr { node: Arc::new(node), kind, depth, written })
    }
    pub fn kind(&self) -> ExprKind {
        self.kind
    }
    /// A sensor's position.
    pub fn sensor_position(name: &str) -> GoalExpr {
        GoalExpr::leaf(Node::Position(name.to_string()), ExprKind::Vec3)
    }
    /// A sensor's rotation.
    pub fn sensor_orientation(name: &str) -> GoalExpr {
        GoalExpr::leaf(Node::Orientation(name.to_string()), ExprKind::Quat)
    }
    fn constant(v: Val) -> GoalExpr {
        GoalExpr::leaf(Node::Constant(v), v.kind())
    }

    /// The operand a script value stands for in an expression: an expression, a sensor (its
    /// position), or a constant. `None` for values that cannot take part (strings, handles, ...).
    pub(crate) fn operand(v: &Value) -> Option<GoalExpr> {
        match v {
            Value::Expr(e) => Some(e.clone()),
            Value::Sensor(name) => Some(GoalExpr::sensor_position(name)),
            Value::Int(i) => Some(GoalExpr::constant(Val::Number(*i as f64))),
            Value::Float(x) => Some(GoalExpr::constant(Val::Number(*x))),
            Value::Vec3(v) => Some(GoalExpr::constant(Val::Vec3(*v))),
            Value::Quat(q) => Some(GoalExpr::constant(Val::Quat(*q))),
            _ => None,
        }
    }
    /// Whether a value makes a call build an expression instead of computing (an expression or a
    /// sensor among its arguments).
    pub(crate) fn is_symbolic(v: &Value) -> bool {
        matches!(v, Value::Expr(_) | Value::Sensor(_))
    }

    pub(crate) fn unary(op: Op1, a: GoalExpr) -> Result<GoalExpr, String> {
        match op.result(a.kind) {
            Some(kind) => GoalExpr::node(Node::Unary(op, a.clone()), kind, &[&a]),
            None if matches!(op, Op1::X | Op1::Y | Op1::Z) => {
                Err(format!("{} has no field '{}' (only a vec3 expression has x, y, z)", a.kind.describe(), op.name()))
            }
            None => Err(format!("{}: cannot apply it to {}", op.name(), a.kind.describe())),
        }
    }
    pub(crate) fn binary(op: Op2, a: GoalExpr, b: GoalExpr) -> Result<GoalExpr, String> {
        match op.result(a.kind, b.kind) {
            Some(kind) => GoalExpr::node(Node::Binary(op, a.clone(), b.clone()), kind, &[&a, &b]),
            None if op.infix() => {
                Err(format!("cannot {} {} and {} in an expression", verb(op), a.kind.describe(), b.kind.describe()))
            }
            None => Err(format!(
                "{}: cannot apply it to {} and {} in an expression",
                op.name(),
                a.kind.describe(),
                b.kind.describe()
            )),
        }
    }
    fn vec3(x: GoalExpr, y: GoalExpr, z: GoalExpr) -> Result<GoalExpr, String> {
        if [&x, &y, &z].iter().all(|e| e.kind == ExprKind::Number) {
            GoalExpr::node(Node::Vec3(x.clone(), y.clone(), z.clone()), ExprKind::Vec3, &[&x, &y, &z])
        } else {
            Err(format!(
                "vec3: x, y and z must be numbers, got {}, {} and {}",
                x.kind.describe(),
                y.kind.describe(),
                z.kind.describe()
            ))
        }
    }
    fn lerp(a: GoalExpr, b: GoalExpr, t: GoalExpr) -> Result<GoalExpr, String> {
        if a.kind == b.kind && t.kind == ExprKind::Number {
            let kind = a.kind;
            GoalExpr::node(Node::Lerp(a.clone(), b.clone(), t.clone()), kind, &[&a, &b, &t])
        } else {
            Err(format!(
                "lerp: a and b must be of one kind and t a number, got {}, {} and {}",
                a.kind.describe(),
                b.kind.describe(),
                t.kind.describe()
            ))
        }
    }

    /// The compiled program of this expression, ready to evaluate every frame.
    pub(crate) fn compile(&self) -> Result<Arc<Program>, String> {
        let mut c = Compiler {
            steps: Vec::new(),
            slots: HashMap::new(),
            computed: HashMap::new(),
            constants: Vec::new(),
            sensors: Vec::new(),
        };
        c.visit(self)?;
        Ok(Arc::new(Program { steps: c.steps, constants: c.constants, sensors: c.sensors, source: self.clone() }))
    }
}

fn verb(op: Op2) -> &'static str {
    match op {
        Op2::Add => "add",
        Op2::Sub => "subtract",
        Op2::Mul => "multiply",
        _ => "divide",
    }
}

impl GoalExpr {
    fn is_negation(&self) -> bool {
        matches!(&*self.node, Node::Unary(Op1::Neg, _))
    }
}

impl fmt::Display for GoalExpr {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &*self.node {
            Node::Constant(Val::Number(x)) => write!(f, "{x}"),
            Node::Constant(Val::Vec3(v)) => write!(f, "{}", fmt_vec3(*v)),
            Node::Constant(Val::Quat(q)) => write!(f, "{}", fmt_quat(*q)),
            Node::Position(name) => write!(f, "sensor(\"{name}\")"),
            Node::Orientation(name) => write!(f, "sensor(\"{name}\").orientation"),
            // Infix operations print their own parentheses, and calls and sensors need none; only a
            // negation inside a negation or a field needs them.
            Node::Unary(Op1::Neg, a) if a.is_negation() => write!(f, "-({a})"),
            Node::Unary(Op1::Neg, a) => write!(f, "-{a}"),
            Node::Unary(op @ (Op1::X | Op1::Y | Op1::Z), a) if a.is_negation() => write!(f, "({a}).{}", op.name()),
            Node::Unary(op @ (Op1::X | Op1::Y | Op1::Z), a) => write!(f, "{a}.{}", op.name()),
            Node::Unary(op, a) => write!(f, "{}({a})", op.name()),
            Node::Binary(op, a, b) if op.infix() => write!(f, "({a} {} {b})", op.name()),
            Node::Binary(op, a, b) => write!(f, "{}({a}, {b})", op.name()),
            Node::Vec3(x, y, z) => write!(f, "vec3({x}, {y}, {z})"),
            Node::Lerp(a, b, t) => write!(f, "lerp({a}, {b}, {t})"),
        }
    }
}

/// Builds an expression from a math helper's arguments when one of them is symbolic (an expression
/// or a sensor); `None` when none is, and the helper computes as usual.
pub(crate) fn build_call(a: &Args) -> Option<HostResult> {
    if !a.values.iter().any(GoalExpr::is_symbolic) {
        return None;
    }
    let operand = |i: usize| -> Result<GoalExpr, HostError> {
        let v =
            a.values.get(i).ok_or_else(|| a.err(format!("{} is missing", a.names.get(i).unwrap_or(&"an argument"))))?;
        GoalExpr::operand(v).ok_or_else(|| a.bad(i, "a number, vec3, quaternion, sensor(name) or expression"))
    };
    let one = |op: Op1| -> HostResult {
        if a.values.len() != 1 {
            return Err(a.err(format!("takes 1 argument, got {}", a.values.len())));
        }
        GoalExpr::unary(op, operand(0)?).map(Value::Expr).map_err(|m| a.err(m))
    };
    let two = |op: Op2| -> HostResult {
        if a.values.len() != 2 {
            return Err(a.err(format!("takes 2 arguments, got {}", a.values.len())));
        }
        GoalExpr::binary(op, operand(0)?, operand(1)?).map(Value::Expr).map_err(|m| a.err(m))
    };
    let three = |f: fn(GoalExpr, GoalExpr, GoalExpr) -> Result<GoalExpr, String>| -> HostResult {
        if a.values.len() != 3 {
            return Err(a.err(format!("takes 3 arguments, got {}", a.values.len())));
        }
        f(operand(0)?, operand(1)?, operand(2)?).map(Value::Expr).map_err(|m| a.err(m))
    };
    Some(match a.func {
        "vec3" => three(GoalExpr::vec3),
        "lerp" => three(GoalExpr::lerp),
        "quat_axis_angle" => two(Op2::AxisAngle),
        "rotate" => two(Op2::Rotate),
        "dot" => two(Op2::Dot),
        "cross" => two(Op2::Cross),
        "distance" => two(Op2::Distance),
        "normalize" => one(Op1::Normalize),
        "length" => one(Op1::Length),
        "inverse" => one(Op1::Inverse),
        "deg" => one(Op1::Deg),
        "rad" => one(Op1::Rad),
        other => Err(a.err(format!("{other} does not take a sensor(name) or an expression"))),
    })
}

/// One step of a compiled program: computes the slot of its own index from earlier slots. A
/// constant is an index into the program's constants, so that a step is also the key that finds
/// the same computation twice (`d.x` written twice is two nodes but one step).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
enum Step {
    Constant(usize),
    Position(usize),
    Orientation(usize),
    Unary(Op1, usize),
    Binary(Op2, usize, usize),
    Vec3(usize, usize, usize),
    Lerp(usize, usize, usize),
}

struct Compiler {
    steps: Vec<Step>,
    /// Slot of each node already compiled (by address: shared subexpressions once).
    slots: HashMap<*const Node, usize>,
    /// Slot of each computation already compiled (the same operation on the same slots once).
    computed: HashMap<Step, usize>,
    constants: Vec<Val>,
    sensors: Vec<String>,
}

impl Compiler {
    fn visit(&mut self, e: &GoalExpr) -> Result<usize, String> {
        let key = Arc::as_ptr(&e.node);
        if let Some(&slot) = self.slots.get(&key) {
            return Ok(slot);
        }
        let step = match &*e.node {
            Node::Constant(v) => {
                self.constants.push(*v);
                Step::Constant(self.constants.len() - 1)
            }
            Node::Position(name) => Step::Position(self.sensor(name)),
            Node::Orientation(name) => Step::Orientation(self.sensor(name)),
            Node::Unary(op, a) => Step::Unary(*op, self.visit(a)?),
            Node::Binary(op, a, b) => {
                let a = self.visit(a)?;
                Step::Binary(*op, a, self.visit(b)?)
            }
            Node::Vec3(x, y, z) => {
                let (x, y) = (self.visit(x)?, self.visit(y)?);
                Step::Vec3(x, y, self.visit(z)?)
            }
            Node::Lerp(a, b, t) => {
                let (a, b) = (self.visit(a)?, self.visit(b)?);
                Step::Lerp(a, b, self.visit(t)?)
            }
        };
        if let Some(&slot) = self.computed.get(&step) {
            self.slots.insert(key, slot);
            return Ok(slot);
        }
        if self.steps.len() >= MAX_STEPS {
            return Err(format!("the expression has more than {MAX_STEPS} operations"));
        }
        self.steps.push(step);
        let slot = self.steps.len() - 1;
        self.slots.insert(key, slot);
        self.computed.insert(step, slot);
        Ok(slot)
    }
    fn sensor(&mut self, name: &str) -> usize {
        match self.sensors.iter().position(|s| s == name) {
            Some(i) => i,
            None => {
                self.sensors.push(name.to_string());
                self.sensors.len() - 1
            }
        }
    }
}

/// A compiled expression: its steps in evaluation order (the last one is the result), their
/// constants and the sensors it reads.
#[derive(Debug)]
pub(crate) struct Program {
    steps: Vec<Step>,
    constants: Vec<Val>,
    sensors: Vec<String>,
    /// The expression it was compiled from, printed by `primo check` (only then).
    source: GoalExpr,
}

/// Why a program gave no value this frame.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum NoValue {
    /// The sensor of this index in [`Program::sensors`] (the first one found missing) has no
    /// valid sample.
    Missing(usize),
    /// A helper refused its input (a zero axis, a zero vector to normalise) or the result is not
    /// finite.
    Invalid,
}

impl Program {
    pub(crate) fn sensors(&self) -> &[String] {
        &self.sensors
    }
    pub(crate) fn text(&self) -> String {
        self.source.to_string()
    }

    /// Evaluates the program. `read(name, kind)` reads a sensor from the frame: its position
    /// ([`ExprKind::Vec3`]) or its rotation ([`ExprKind::Quat`]); `slots` is scratch space (kept by
    /// the caller so that frames do not allocate).
    pub(crate) fn eval(
        &self,
        slots: &mut Vec<Val>,
        mut read: impl FnMut(&str, ExprKind) -> Option<Val>,
    ) -> Result<Val, NoValue> {
        slots.clear();
        for step in &self.steps {
            let v = match *step {
                Step::Constant(c) => self.constants[c],
                Step::Position(s) => read(&self.sensors[s], ExprKind::Vec3)
                    .filter(|v| matches!(v, Val::Vec3(_)))
                    .ok_or(NoValue::Missing(s))?,
                Step::Orientation(s) => read(&self.sensors[s], ExprKind::Quat)
                    .filter(|v| matches!(v, Val::Quat(_)))
                    .ok_or(NoValue::Missing(s))?,
                Step::Unary(op, a) => unary(op, slots[a]).ok_or(NoValue::Invalid)?,
                Step::Binary(op, a, b) => binary(op, slots[a], slots[b]).ok_or(NoValue::Invalid)?,
                Step::Vec3(x, y, z) => match (slots[x], slots[y], slots[z]) {
                    (Val::Number(x), Val::Number(y), Val::Number(z)) => Val::Vec3(DVec3::new(x, y, z)),
                    _ => return Err(NoValue::Invalid),
                },
                Step::Lerp(a, b, t) => match (slots[a], slots[b], slots[t]) {
                    (Val::Number(x), Val::Number(y), Val::Number(t)) => Val::Number(x + (y - x) * t),
                    (Val::Vec3(x), Val::Vec3(y), Val::Number(t)) => Val::Vec3(x.lerp(y, t)),
                    (Val::Quat(x), Val::Quat(y), Val::Number(t)) => Val::Quat(x.slerp(y, t)),
                    _ => return Err(NoValue::Invalid),
                },
            };
            slots.push(v);
        }
        match slots.last() {
            Some(v @ Val::Number(x)) if x.is_finite() => Ok(*v),
            Some(v @ Val::Vec3(p)) if p.is_finite() => Ok(*v),
            Some(v @ Val::Quat(q)) if q.is_finite() => Ok(*v),
            _ => Err(NoValue::Invalid),
        }
    }
}

/// One-operand steps, computed as the scripts' operators and math helpers compute them
/// (`super::math`), so a declared goal has the bits of the callback that computes it.
fn unary(op: Op1, a: Val) -> Option<Val> {
    Some(match (op, a) {
        (Op1::Neg, Val::Number(x)) => Val::Number(-x),
        (Op1::Neg, Val::Vec3(v)) => Val::Vec3(-v),
        (Op1::X, Val::Vec3(v)) => Val::Number(v.x),
        (Op1::Y, Val::Vec3(v)) => Val::Number(v.y),
        (Op1::Z, Val::Vec3(v)) => Val::Number(v.z),
        (Op1::Length, Val::Vec3(v)) => Val::Number(v.length()),
        (Op1::Length, Val::Quat(q)) => Val::Number(q.length()),
        (Op1::Normalize, Val::Vec3(v)) => Val::Vec3(super::math::normalized_vec3(v)?),
        (Op1::Normalize, Val::Quat(q)) => Val::Quat(super::value::unit_quat("normalize", "", q).ok()?),
        (Op1::Inverse, Val::Quat(q)) => Val::Quat(q.inverse()),
        (op, Val::Number(x)) => Val::Number(match op {
            Op1::Sqrt => x.sqrt(),
            Op1::Sin => x.sin(),
            Op1::Cos => x.cos(),
            Op1::Tan => x.tan(),
            Op1::Asin => x.asin(),
            Op1::Acos => x.acos(),
            Op1::Atan => x.atan(),
            Op1::Abs => x.abs(),
            Op1::Deg => x.to_degrees(),
            Op1::Rad => x.to_radians(),
            _ => return None,
        }),
        _ => return None,
    })
}

/// Two-operand steps (see [`unary`]).
fn binary(op: Op2, a: Val, b: Val) -> Option<Val> {
    use Val::*;
    Some(match (op, a, b) {
        (Op2::Add, Number(x), Number(y)) => Number(x + y),
        (Op2::Sub, Number(x), Number(y)) => Number(x - y),
        (Op2::Mul, Number(x), Number(y)) => Number(x * y),
        (Op2::Div, Number(x), Number(y)) => Number(x / y),
        (Op2::Add, Vec3(x), Vec3(y)) => Vec3(x + y),
        (Op2::Sub, Vec3(x), Vec3(y)) => Vec3(x - y),
        (Op2::Mul, Vec3(v), Number(s)) | (Op2::Mul, Number(s), Vec3(v)) => Vec3(v * s),
        (Op2::Div, Vec3(v), Number(s)) => Vec3(v / s),
        (Op2::Mul | Op2::Rotate, Quat(q), Vec3(v)) => Vec3(q * v),
        (Op2::Mul, Quat(p), Quat(q)) => Quat(p * q),
        (Op2::Atan2, Number(y), Number(x)) => Number(y.atan2(x)),
        (Op2::Dot, Vec3(x), Vec3(y)) => Number(x.dot(y)),
        (Op2::Cross, Vec3(x), Vec3(y)) => Vec3(x.cross(y)),
        (Op2::Distance, Vec3(x), Vec3(y)) => Number(x.distance(y)),
        (Op2::AxisAngle, Vec3(axis), Number(angle)) => Quat(super::math::axis_angle(axis, angle)?),
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn position(name: &str) -> Option<DVec3> {
        match name {
            "A" => Some(DVec3::new(0.1, 0.2, 0.3)),
            "B" => Some(DVec3::new(0.4, -0.2, 1.3)),
            _ => None,
        }
    }
    fn sensors(name: &str, kind: ExprKind) -> Option<Val> {
        (kind == ExprKind::Vec3).then(|| position(name)).flatten().map(Val::Vec3)
    }

    #[test]
    fn kinds_are_checked_when_built() {
        let a = GoalExpr::sensor_position("A");
        let n = GoalExpr::unary(Op1::X, a.clone()).unwrap();
        assert_eq!(n.kind(), ExprKind::Number);
        let err = GoalExpr::binary(Op2::Add, a.clone(), n.clone()).unwrap_err();
        assert_eq!(err, "cannot add a vec3 and a number in an expression");
        let err = GoalExpr::unary(Op1::X, n).unwrap_err();
        assert!(err.contains("no field 'x'"), "{err}");
        let q = GoalExpr::sensor_orientation("A");
        assert_eq!(GoalExpr::binary(Op2::Mul, q, a).unwrap().kind(), ExprKind::Vec3);
    }

    #[test]
    fn a_program_computes_what_the_script_would_and_shares_subexpressions() {
        // Two nodes for sensor A (as `sensor("A")` written twice makes): one read.
        let (a, b) = (GoalExpr::sensor_position("A"), GoalExpr::sensor_position("B"));
        let d = GoalExpr::binary(Op2::Sub, b, GoalExpr::sensor_position("A")).unwrap();
        let half = GoalExpr::binary(Op2::Mul, d.clone(), GoalExpr::constant(Val::Number(0.5))).unwrap();
        let mid = GoalExpr::binary(Op2::Add, a, half).unwrap();
        let yaw = GoalExpr::binary(
            Op2::Atan2,
            GoalExpr::unary(Op1::Neg, GoalExpr::unary(Op1::X, d.clone()).unwrap()).unwrap(),
            GoalExpr::unary(Op1::Y, d.clone()).unwrap(),
        )
        .unwrap();
        let program = mid.compile().unwrap();
        assert_eq!(program.sensors(), ["A".to_string(), "B".to_string()]);
        // A, B, d, 0.5, half, mid: the sensor A read once although the expression names it twice.
        assert_eq!(program.steps.len(), 6);
        // `d.x` twice (two nodes, as two getter calls make) is one step: A, B, d, x, x * x.
        let x = || GoalExpr::unary(Op1::X, d.clone()).unwrap();
        let square = GoalExpr::binary(Op2::Mul, x(), x()).unwrap().compile().unwrap();
        assert_eq!(square.steps.len(), 5);
        let mut slots = Vec::new();
        let (pa, pb) = (position("A").unwrap(), position("B").unwrap());
        assert_eq!(program.eval(&mut slots, sensors), Ok(Val::Vec3(pa + (pb - pa) * 0.5)));
        let d = pb - pa;
        assert_eq!(yaw.compile().unwrap().eval(&mut slots, sensors), Ok(Val::Number((-d.x).atan2(d.y))));
        assert_eq!(mid.to_string(), "(sensor(\"A\") + ((sensor(\"B\") - sensor(\"A\")) * 0.5))");
        assert_eq!(yaw.to_string(), "atan(-(sensor(\"B\") - sensor(\"A\")).x, (sensor(\"B\") - sensor(\"A\")).y)");
    }

    #[test]
    fn deep_or_huge_expressions_are_refused_when_built() {
        let mut deep = GoalExpr::sensor_position("A");
        let mut refused = None;
        for i in 0..1000 {
            match GoalExpr::binary(Op2::Add, deep.clone(), GoalExpr::sensor_position("A")) {
                Ok(e) => deep = e,
                Err(m) => {
                    refused = Some((i, m));
                    break;
                }
            }
        }
        let (i, m) = refused.expect("a chain of 1000 additions is refused");
        assert_eq!(i as u32, MAX_DEPTH - 1);
        assert!(m.contains("nests more than 256"), "{m}");
        // Doubling by sharing: shallow, but its text would have 2^k nodes.
        let mut doubled = GoalExpr::sensor_position("A");
        let mut steps = 0;
        while let Ok(e) = GoalExpr::binary(Op2::Add, doubled.clone(), doubled.clone()) {
            doubled = e;
            steps += 1;
        }
        assert_eq!(steps, 13, "2^14 - 1 = 16383 written nodes fit, 2^15 - 1 do not");
        assert_eq!(doubled.compile().unwrap().steps.len(), 14, "one step per doubling");
    }

    #[test]
    fn missing_sensors_and_refused_inputs_give_no_value() {
        let c = GoalExpr::sensor_position("C");
        let p = GoalExpr::binary(Op2::Add, GoalExpr::sensor_position("A"), c).unwrap().compile().unwrap();
        assert_eq!(p.eval(&mut Vec::new(), sensors), Err(NoValue::Missing(1)));
        let zero = GoalExpr::binary(Op2::Sub, GoalExpr::sensor_position("A"), GoalExpr::sensor_position("A")).unwrap();
        let q = GoalExpr::binary(Op2::AxisAngle, zero.clone(), GoalExpr::constant(Val::Number(1.0))).unwrap();
        assert_eq!(q.compile().unwrap().eval(&mut Vec::new(), sensors), Err(NoValue::Invalid));
        let n = GoalExpr::unary(Op1::Normalize, zero).unwrap();
        assert_eq!(n.compile().unwrap().eval(&mut Vec::new(), sensors), Err(NoValue::Invalid));
        let inf = GoalExpr::binary(
            Op2::Div,
            GoalExpr::unary(Op1::X, GoalExpr::sensor_position("A")).unwrap(),
            GoalExpr::constant(Val::Number(0.0)),
        )
        .unwrap();
        assert_eq!(inf.compile().unwrap().eval(&mut Vec::new(), sensors), Err(NoValue::Invalid));
    }
}
