//! The Lua 5.4 binding of the recipe API (mlua).
//!
//! The API lives in a global table `primo`, built by walking [`api::FUNCTIONS`]; handles also take
//! the constraint functions as methods (`h:set_goal(v)`). Host errors are raised as
//! `"chunk:line: message"` with the line of the recipe code that made the call, like Lua's own
//! errors, and `lua_errors.rs` parses that back into a [`RecipeError`].
//!
//! Values: vectors and rotations are plain Lua tables (`{x, y, z}`, `{w, x, y, z}`) with primo's
//! metatables, and their arithmetic (`+ - * /`, unary `-`) runs in Lua. Crossing into Rust costs far
//! more than a few Lua instructions (a full userdata per vector, or a Rust-side table access, costs
//! about a microsecond), so the calls a callback makes every frame (`set_goal` with a vector or a
//! rotation, `frame.sensor`, `frame.has`, `frame.orientation`, rotating a vector) pass plain
//! numbers to typed Rust functions. Rotations (`q * v`, `q1 * q2`) and number formatting run in Rust
//! so that both languages give the same bits and the same text. Handles are tables that Rust creates
//! once per constraint and recognises by identity, with a protected metatable, so they cannot be
//! forged from a script.
//!
//! Sandbox:
//! - only the table, string, math, utf8 and coroutine libraries (no io, os, debug, package);
//!   `dofile`, `loadfile`, `collectgarbage` and `warn` are removed, `print` logs;
//! - `load` accepts source text only (a binary chunk is refused: the bytecode loader is not safe
//!   against crafted input), and `require` loads `lib/x.lua` from the allowed folders only;
//! - a memory limit on the whole state, and an instruction budget per run, counted by a hook set for
//!   every thread (coroutines included), which also ends a callback run past its time budget
//!   ([`Limits::callback_time_budget`]). Once either budget is spent, `pcall`, `xpcall`,
//!   `coroutine.resume` and `coroutine.close` re-raise instead of catching, so a script cannot loop
//!   on catching its own budget error; `setmetatable` refuses `__gc` (finalizers run where errors are
//!   swallowed);
//! - Lua patterns are matched in C, where the hook cannot stop them, so `string.find/match/gmatch/gsub`
//!   refuse patterns whose backtracking could explode on the given subject length;
//! - `math.random` is seeded with a constant: a recipe gives the same result on every run.

use super::api::{self, ApiFn};
use super::budget::{fmt_budget, Deadline};
use super::frame_view::SensorEvent;
use super::host::{lock, SharedHost};
use super::lua_errors::{convert_error, innermost};
use super::lua_sandbox::{pattern_cost, safe_load, safe_require, MAX_PATTERN_COST};
use super::value::{fmt_quat, fmt_vec3, Args, HostResult, Value};
use super::{ImportPolicy, Limits, RecipeError, RecipeErrorKind};
use glam::{DQuat, DVec3};
use mlua::chunk::ChunkMode;
use mlua::{Function, HookTriggers, Lua, LuaOptions, MultiValue, StdLib, Table, Value as LuaValue, VmState};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Nesting depth and size of tables converted for the host.
const MAX_DEPTH: usize = 8;
const MAX_TABLE_ENTRIES: usize = 100_000;
/// Chunk name of primo's own Lua code; error places skip its frames.
const PRELUDE_NAME: &str = "=primo";

/// Instruction and time budget of the current run, shared with the hook.
#[derive(Default)]
struct Budget {
    used: AtomicU64,
    /// The instruction or the time budget ran out (from then on `pcall` re-raises).
    exceeded: AtomicBool,
    /// It was the time budget.
    timed_out: AtomicBool,
    /// End of the current callback run; the hook reads the clock only while it is armed, once per
    /// hook call (see [`Limits::lua_hook_interval`]).
    deadline: Deadline,
    /// [`Limits::callback_time_budget`], for the message.
    time_budget: Mutex<Option<Duration>>,
    /// Chunk and line the hook last saw (the best place known for a memory error).
    last: Mutex<Option<(String, usize)>>,
}

impl Budget {
    /// A fresh budget for one run; `time` is the time budget of a callback run (`None` for the
    /// top level, which has none).
    fn reset(&self, time: Option<Duration>) {
        self.used.store(0, Ordering::Relaxed);
        self.exceeded.store(false, Ordering::Relaxed);
        self.timed_out.store(false, Ordering::Relaxed);
        *self.last.lock().unwrap_or_else(|p| p.into_inner()) = None;
        self.deadline.arm(time);
    }
}

/// Chunk names (`recipe.lua`, `lib/feet.lua`) to files, for error messages.
pub(crate) type Chunks = Arc<Mutex<HashMap<String, PathBuf>>>;

/// primo's value types in this Lua state: their metatables (by identity), the handle tables and
/// the goal expressions.
pub(super) struct Types {
    vec3: Table,
    quat: Table,
    sensor: Table,
    handle: Table,
    expr: Table,
    vec3_ptr: usize,
    quat_ptr: usize,
    sensor_ptr: usize,
    expr_ptr: usize,
    /// The expressions the recipe built; an expression in Lua is a table holding its index here.
    pub(super) exprs: Mutex<Vec<super::goal_expr::GoalExpr>>,
    /// One table per constraint id, so that `constraint(name)` returns the same object every frame.
    handles: Mutex<HashMap<u64, Table>>,
    handle_ids: Mutex<HashMap<usize, u64>>,
}

impl Types {
    fn new(lua: &Lua) -> mlua::Result<Types> {
        let (vec3, quat, sensor, handle, expr) =
            (lua.create_table()?, lua.create_table()?, lua.create_table()?, lua.create_table()?, lua.create_table()?);
        Ok(Types {
            vec3_ptr: vec3.to_pointer() as usize,
            quat_ptr: quat.to_pointer() as usize,
            sensor_ptr: sensor.to_pointer() as usize,
            expr_ptr: expr.to_pointer() as usize,
            vec3,
            quat,
            sensor,
            handle,
            expr,
            exprs: Mutex::new(Vec::new()),
            handles: Mutex::new(HashMap::new()),
            handle_ids: Mutex::new(HashMap::new()),
        })
    }

    fn handle_table(&self, lua: &Lua, id: u64) -> mlua::Result<Table> {
        let mut handles = self.handles.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(t) = handles.get(&id) {
            return Ok(t.clone());
        }
        let t = lua.create_table()?;
        t.set_metatable(Some(self.handle.clone()))?;
        self.handle_ids.lock().unwrap_or_else(|p| p.into_inner()).insert(t.to_pointer() as usize, id);
        handles.insert(id, t.clone());
        Ok(t)
    }

    fn handle_id(&self, t: &Table) -> Option<u64> {
        self.handle_ids.lock().unwrap_or_else(|p| p.into_inner()).get(&(t.to_pointer() as usize)).copied()
    }
}

pub(crate) struct LuaRecipe {
    lua: Lua,
    on_frame: Option<Function>,
    on_lost: Option<Function>,
    on_found: Option<Function>,
    frame: Table,
    /// The keys `time` and `index` of `frame`, made once: pushing a Rust `&str` key interns the
    /// string again on every frame.
    frame_keys: (mlua::LuaString, mlua::LuaString),
    budget: Arc<Budget>,
    chunks: Chunks,
    path: PathBuf,
    limits: Limits,
    host: SharedHost,
}

fn lua_err(msg: impl Into<String>) -> mlua::Error {
    mlua::Error::RuntimeError(msg.into())
}

/// `msg` prefixed with the chunk and line of the recipe code that called the current Rust function
/// (primo's own Lua wrappers are skipped).
pub(crate) fn located(lua: &Lua, msg: &str) -> mlua::Error {
    for level in 1..8 {
        let place = lua.inspect_stack(level, |d| {
            let source = d.source();
            let src = source.source.as_deref().unwrap_or("");
            if src.starts_with(PRELUDE_NAME) || source.what == "C" {
                return None; // primo's wrappers: look further up
            }
            let chunk = match src.strip_prefix('@') {
                Some(s) => s.to_string(),
                None => source.short_src.as_deref().unwrap_or("?").to_string(),
            };
            Some(d.current_line().map(|line| (chunk, line)))
        });
        match place {
            None => break,          // no such level
            Some(None) => continue, // skipped
            Some(Some(Some((chunk, line)))) => return lua_err(format!("{chunk}:{line}: {msg}")),
            Some(Some(None)) => break, // recipe code without line information
        }
    }
    lua_err(msg.to_string())
}

fn lua_num(v: &LuaValue) -> Option<f64> {
    match v {
        LuaValue::Integer(i) => Some(*i as f64),
        LuaValue::Number(n) => Some(*n),
        _ => None,
    }
}

fn type_name(v: &LuaValue) -> &'static str {
    match v {
        LuaValue::Nil => "nil",
        LuaValue::Boolean(_) => "boolean",
        LuaValue::Integer(_) | LuaValue::Number(_) => "number",
        LuaValue::String(_) => "string",
        LuaValue::Table(_) => "table",
        LuaValue::Function(_) => "function",
        LuaValue::Thread(_) => "coroutine",
        _ => "userdata",
    }
}

pub(super) fn to_value(types: &Types, v: &LuaValue, depth: usize) -> Result<Value, String> {
    Ok(match v {
        LuaValue::Nil => Value::Unit,
        LuaValue::Boolean(b) => Value::Bool(*b),
        LuaValue::Integer(i) => Value::Int(*i),
        LuaValue::Number(n) => Value::Float(*n),
        LuaValue::String(s) => Value::Str(s.to_string_lossy()),
        LuaValue::Table(t) => {
            if let Some(id) = types.handle_id(t) {
                return Ok(Value::Handle(id));
            }
            let kind = t.metatable().map(|m| m.to_pointer() as usize);
            let num = |k: &str| -> Result<f64, String> {
                let v: LuaValue = t.raw_get(k).map_err(|e| e.to_string())?;
                lua_num(&v).ok_or_else(|| format!("a vector or rotation whose {k} is a {}", type_name(&v)))
            };
            match kind {
                Some(p) if p == types.vec3_ptr => Value::Vec3(DVec3::new(num("x")?, num("y")?, num("z")?)),
                Some(p) if p == types.quat_ptr => {
                    Value::Quat(DQuat::from_xyzw(num("x")?, num("y")?, num("z")?, num("w")?))
                }
                Some(p) if p == types.sensor_ptr => {
                    Value::Sensor(t.raw_get::<String>("name").map_err(|_| "a broken sensor(...) value".to_string())?)
                }
                Some(p) if p == types.expr_ptr => Value::Expr(super::lua_expr::expr_of(types, t)?),
                _ => table_value(types, t, depth)?,
            }
        }
        LuaValue::Function(_) => Value::Foreign("function"),
        LuaValue::Thread(_) => Value::Foreign("coroutine"),
        _ => Value::Foreign("userdata"),
    })
}

/// A list (keys 1..n) becomes an array, named fields a map (sorted by name); a mix is an error.
fn table_value(types: &Types, t: &Table, depth: usize) -> Result<Value, String> {
    if depth >= MAX_DEPTH {
        return Err(format!("tables nested more than {MAX_DEPTH} deep"));
    }
    let n = t.raw_len();
    let mut list: Vec<Option<Value>> = Vec::new();
    let mut fields: Vec<(String, Value)> = Vec::new();
    let mut count = 0usize;
    for pair in t.pairs::<LuaValue, LuaValue>() {
        let (k, v) = pair.map_err(|e| e.to_string())?;
        count += 1;
        if count > MAX_TABLE_ENTRIES {
            return Err(format!("a table with more than {MAX_TABLE_ENTRIES} entries"));
        }
        let v = to_value(types, &v, depth + 1)?;
        match k {
            LuaValue::Integer(i) if i >= 1 && (i as usize) <= n => {
                if list.is_empty() {
                    list.resize(n, None);
                }
                list[i as usize - 1] = Some(v);
            }
            LuaValue::String(s) => fields.push((s.to_string_lossy(), v)),
            _ => return Err("table keys must be names or list positions 1..n".into()),
        }
    }
    if !fields.is_empty() && !list.is_empty() {
        return Err("a table mixes list entries and named fields".into());
    }
    if !fields.is_empty() {
        fields.sort_by(|a, b| a.0.cmp(&b.0));
        return Ok(Value::Map(fields));
    }
    Ok(Value::Array(list.into_iter().map(|v| v.unwrap_or(Value::Unit)).collect()))
}

pub(super) fn from_value(lua: &Lua, types: &Types, v: Value) -> mlua::Result<LuaValue> {
    let with_fields = |mt: &Table, fields: &[(&str, LuaValue)]| -> mlua::Result<LuaValue> {
        let t = lua.create_table_with_capacity(0, fields.len())?;
        for (k, v) in fields {
            t.raw_set(*k, v.clone())?;
        }
        t.set_metatable(Some(mt.clone()))?;
        Ok(LuaValue::Table(t))
    };
    Ok(match v {
        Value::Unit | Value::Foreign(_) | Value::Frame => LuaValue::Nil,
        Value::Bool(b) => LuaValue::Boolean(b),
        Value::Int(i) => LuaValue::Integer(i),
        Value::Float(f) => LuaValue::Number(f),
        Value::Str(s) => LuaValue::String(lua.create_string(&s)?),
        Value::Vec3(v) => with_fields(
            &types.vec3,
            &[("x", LuaValue::Number(v.x)), ("y", LuaValue::Number(v.y)), ("z", LuaValue::Number(v.z))],
        )?,
        Value::Quat(q) => with_fields(
            &types.quat,
            &[
                ("w", LuaValue::Number(q.w)),
                ("x", LuaValue::Number(q.x)),
                ("y", LuaValue::Number(q.y)),
                ("z", LuaValue::Number(q.z)),
            ],
        )?,
        Value::Handle(id) => LuaValue::Table(types.handle_table(lua, id)?),
        Value::Sensor(s) => with_fields(&types.sensor, &[("name", LuaValue::String(lua.create_string(&s)?))])?,
        Value::Expr(e) => with_fields(&types.expr, &[("id", LuaValue::Integer(super::lua_expr::store(types, e)?))])?,
        Value::Array(items) => {
            let t = lua.create_table_with_capacity(items.len(), 0)?;
            for (i, item) in items.into_iter().enumerate() {
                t.raw_set(i + 1, from_value(lua, types, item)?)?;
            }
            LuaValue::Table(t)
        }
        Value::Map(fields) => {
            let t = lua.create_table_with_capacity(0, fields.len())?;
            for (k, item) in fields {
                t.raw_set(k, from_value(lua, types, item)?)?;
            }
            LuaValue::Table(t)
        }
    })
}

/// Runs one host function on converted values; errors carry the recipe's place.
fn run_host(lua: &Lua, host: &SharedHost, f: &ApiFn, names: &[&'static str], values: &[Value]) -> mlua::Result<Value> {
    let result: HostResult = (f.call)(&mut lock(host), &Args { func: f.name, names, values });
    result.map_err(|e| located(lua, &e.0))
}

/// Converts the arguments and calls one API function.
fn call(
    lua: &Lua,
    host: &SharedHost,
    types: &Types,
    f: &ApiFn,
    names: &[&'static str],
    args: &[LuaValue],
) -> mlua::Result<LuaValue> {
    if args.len() > f.max_args() {
        return Err(located(
            lua,
            &format!("{}: takes at most {} argument(s), got {} ({})", f.name, f.max_args(), args.len(), f.signature()),
        ));
    }
    let mut values = Vec::with_capacity(args.len());
    for (i, a) in args.iter().enumerate() {
        match to_value(types, a, 0) {
            Ok(v) => values.push(v),
            Err(e) => {
                let name = names.get(i).copied().unwrap_or("argument");
                return Err(located(lua, &format!("{}: {name}: {e}", f.name)));
            }
        }
    }
    let v = run_host(lua, host, f, names, &values)?;
    from_value(lua, types, v)
}

/// the frame methods and the fast paths (see the module documentation).
const PRELUDE: &str = include_str!("prelude.lua");

impl LuaRecipe {
    pub(crate) fn load(
        source: &str,
        path: &Path,
        host: SharedHost,
        policy: ImportPolicy,
        limits: &Limits,
    ) -> Result<LuaRecipe, RecipeError> {
        let budget = Arc::new(Budget::default());
        let chunks: Chunks = Arc::new(Mutex::new(HashMap::new()));
        let main_chunk =
            path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "recipe.lua".into());
        chunks.lock().unwrap_or_else(|e| e.into_inner()).insert(main_chunk.clone(), path.to_path_buf());
        let setup_error =
            |e: mlua::Error| RecipeError::new(path, None, None, format!("cannot set up the Lua sandbox: {e}"));
        let libs = StdLib::TABLE | StdLib::STRING | StdLib::MATH | StdLib::UTF8 | StdLib::COROUTINE;
        let lua = Lua::new_with(libs, LuaOptions::default()).map_err(setup_error)?;
        let frame = setup(&lua, &host, &budget, &chunks, policy, limits).map_err(setup_error)?;
        *budget.time_budget.lock().unwrap_or_else(|p| p.into_inner()) = limits.callback_time_budget;
        let frame_keys =
            (lua.create_string("time").map_err(setup_error)?, lua.create_string("index").map_err(setup_error)?);
        let recipe = LuaRecipe {
            lua,
            on_frame: None,
            on_lost: None,
            on_found: None,
            frame,
            frame_keys,
            budget,
            chunks,
            path: path.to_path_buf(),
            limits: limits.clone(),
            host,
        };
        let chunk = recipe.lua.load(source).set_name(format!("@{main_chunk}")).set_mode(ChunkMode::Text);
        recipe.run(None, || chunk.exec())?;
        let globals = recipe.lua.globals();
        let callback = |name: &str| -> Result<Option<Function>, RecipeError> {
            match globals.raw_get::<LuaValue>(name) {
                Ok(LuaValue::Function(f)) => Ok(Some(f)),
                Ok(LuaValue::Nil) => Ok(None),
                Ok(other) => Err(RecipeError::new(
                    path,
                    None,
                    None,
                    format!("{name} must be a function, it is a {}", type_name(&other)),
                )),
                Err(e) => Err(RecipeError::new(path, None, None, e.to_string())),
            }
        };
        let (on_frame, on_lost, on_found) =
            (callback("on_frame")?, callback("on_sensor_lost")?, callback("on_sensor_found")?);
        // A `local function on_frame` is invisible to primo: say so instead of never calling it.
        for (name, f) in [("on_frame", &on_frame), ("on_sensor_lost", &on_lost), ("on_sensor_found", &on_found)] {
            let local = format!("local function {name}");
            if let (None, Some(i)) = (f, source.lines().position(|l| l.trim_start().starts_with(&local))) {
                let msg = format!(
                    "{name} is local: define it as a global function (function {name}(...)) so primo can call it"
                );
                return Err(RecipeError::new(path, Some(i + 1), None, msg));
            }
        }
        Ok(LuaRecipe { on_frame, on_lost, on_found, ..recipe })
    }

    /// Runs script code with a fresh budget; converts errors, and collects garbage after a memory
    /// error so that the next frame has room again. `callback` names the place of a memory error
    /// that happened before the instruction hook saw any line of this run (the function's first line).
    /// Callbacks also get the time budget; the top level does not.
    fn run<R>(&self, callback: Option<&Function>, f: impl FnOnce() -> mlua::Result<R>) -> Result<R, RecipeError> {
        self.budget.reset(callback.and(self.limits.callback_time_budget));
        let result = f();
        self.budget.deadline.disarm();
        result.map_err(|e| {
            let memory = matches!(innermost(&e), mlua::Error::MemoryError(_));
            if memory {
                let _ = self.lua.gc_collect();
            }
            let chunks = self.chunks.lock().unwrap_or_else(|p| p.into_inner()).clone();
            let mut last = self.budget.last.lock().unwrap_or_else(|p| p.into_inner()).clone();
            if last.is_none() {
                last = callback.and_then(|f| {
                    let info = f.info();
                    let chunk = info.source?.strip_prefix('@')?.to_string();
                    Some((chunk, info.line_defined?))
                });
            }
            let kind = if !self.budget.exceeded.load(Ordering::Relaxed) {
                RecipeErrorKind::Script
            } else if self.budget.timed_out.load(Ordering::Relaxed) {
                RecipeErrorKind::TimeBudget
            } else {
                RecipeErrorKind::OperationBudget
            };
            convert_error(&e, &self.path, &chunks, last, &self.limits).with_kind(kind)
        })
    }

    /// The time budget of the next callback runs.
    pub(crate) fn set_time_budget(&mut self, budget: Option<Duration>) {
        self.limits.callback_time_budget = budget;
        *self.budget.time_budget.lock().unwrap_or_else(|p| p.into_inner()) = budget;
    }

    pub(crate) fn on_frame(&mut self) -> Result<(), RecipeError> {
        let Some(f) = self.on_frame.clone() else { return Ok(()) };
        let (time, index) = {
            let h = lock(&self.host);
            (h.frame.time_s(), h.frame.index())
        };
        let (frame, (time_key, index_key)) = (&self.frame, &self.frame_keys);
        self.run(Some(&f), || {
            frame.raw_set(time_key, time)?;
            frame.raw_set(index_key, index)?;
            f.call::<()>(frame)
        })
    }

    pub(crate) fn on_event(&mut self, event: &SensorEvent) -> Result<(), RecipeError> {
        let (f, name) = match event {
            SensorEvent::Lost(n) => (self.on_lost.clone(), n),
            SensorEvent::Found(n) => (self.on_found.clone(), n),
        };
        let Some(f) = f else { return Ok(()) };
        self.run(Some(&f), || f.call::<()>(name.as_str()))
    }
}

/// A frame method's name argument, or the host's message for a wrong one.
fn name_arg(lua: &Lua, method: &str, v: &LuaValue) -> mlua::Result<String> {
    match v {
        LuaValue::String(s) => Ok(s.to_string_lossy()),
        other => Err(located(lua, &format!("{method}: name must be a string, got a {}", type_name(other)))),
    }
}

/// The typed functions behind the prelude's fast paths.
fn fast_table(lua: &Lua, host: &SharedHost, types: &Arc<Types>) -> mlua::Result<Table> {
    let fast = lua.create_table()?;
    fast.raw_set(
        "rotate",
        lua.create_function(|_, (w, x, y, z, vx, vy, vz): (f64, f64, f64, f64, f64, f64, f64)| {
            let v = DQuat::from_xyzw(x, y, z, w) * DVec3::new(vx, vy, vz);
            Ok((v.x, v.y, v.z))
        })?,
    )?;
    fast.raw_set(
        "qmul",
        lua.create_function(|_, (aw, ax, ay, az, bw, bx, by, bz): (f64, f64, f64, f64, f64, f64, f64, f64)| {
            let q = DQuat::from_xyzw(ax, ay, az, aw) * DQuat::from_xyzw(bx, by, bz, bw);
            Ok((q.w, q.x, q.y, q.z))
        })?,
    )?;
    fast.raw_set("fmt_vec3", lua.create_function(|_, (x, y, z): (f64, f64, f64)| Ok(fmt_vec3(DVec3::new(x, y, z))))?)?;
    fast.raw_set(
        "fmt_quat",
        lua.create_function(|_, (w, x, y, z): (f64, f64, f64, f64)| Ok(fmt_quat(DQuat::from_xyzw(x, y, z, w))))?,
    )?;
    let t = types.clone();
    fast.raw_set("handle_id", lua.create_function(move |_, h: Table| Ok(t.handle_id(&h).map(|id| id as i64)))?)?;
    let set_goal = api::find("set_goal").ok_or_else(|| lua_err("set_goal missing from the API table"))?;
    for (name, parts) in [("set_goal_point", 3usize), ("set_goal_rotation", 4)] {
        let (h, t) = (host.clone(), types.clone());
        let names = set_goal.param_names();
        let func = lua.create_function(move |lua, args: MultiValue| {
            let handle = to_value(&t, args.front().unwrap_or(&LuaValue::Nil), 0).unwrap_or(Value::Foreign("table"));
            let mut nums = [0.0; 4];
            let mut count = 0;
            for x in args.iter().skip(1).filter_map(lua_num) {
                if count < nums.len() {
                    nums[count] = x;
                }
                count += 1;
            }
            let goal = match (parts, count, nums) {
                (3, 3, [x, y, z, _]) => Value::Vec3(DVec3::new(x, y, z)),
                (4, 4, [w, x, y, z]) => Value::Quat(DQuat::from_xyzw(x, y, z, w)),
                _ => Value::Foreign("vector with a component that is not a number"),
            };
            run_host(lua, &h, set_goal, &names, &[handle, goal]).map(|_| ())
        })?;
        fast.raw_set(name, func)?;
    }
    // `nil` when the host refuses: the prelude then takes the generic path, which raises its error.
    let axis_angle =
        api::find("quat_axis_angle").ok_or_else(|| lua_err("quat_axis_angle missing from the API table"))?;
    let (h, names) = (host.clone(), axis_angle.param_names());
    let func = lua.create_function(move |_, (x, y, z, angle): (f64, f64, f64, f64)| {
        let values = [Value::Vec3(DVec3::new(x, y, z)), Value::Float(angle)];
        Ok(match (axis_angle.call)(&mut lock(&h), &Args { func: axis_angle.name, names: &names, values: &values }) {
            Ok(Value::Quat(q)) => (Some(q.w), q.x, q.y, q.z),
            _ => (None, 0.0, 0.0, 0.0),
        })
    })?;
    fast.raw_set("quat_axis_angle", func)?;
    let constraint = api::find("constraint").ok_or_else(|| lua_err("constraint missing from the API table"))?;
    let (h, t, names) = (host.clone(), types.clone(), constraint.param_names());
    let func = lua.create_function(move |lua, name: mlua::LuaString| {
        let id = match name.to_str() {
            Ok(name) => lock(&h).registry.constraint_id(&name),
            // Not UTF-8: the generic lookup, with the name as the generic path would read it.
            Err(_) => {
                let values = [Value::Str(name.to_string_lossy())];
                match (constraint.call)(&mut lock(&h), &Args { func: constraint.name, names: &names, values: &values })
                {
                    Ok(Value::Handle(id)) => Some(id),
                    _ => None,
                }
            }
        };
        id.map(|id| t.handle_table(lua, id)).transpose()
    })?;
    fast.raw_set("constraint", func)?;
    super::lua_expr::register(lua, &fast, types)?;
    for m in api::FRAME_METHODS {
        let h = host.clone();
        let names = m.param_names();
        let func = lua.create_function(move |lua, name: LuaValue| {
            let mut out = MultiValue::new();
            // The usual call, a UTF-8 name: read in place, without copying it.
            if let LuaValue::String(s) = &name {
                if let Ok(name) = s.to_str() {
                    let mut host = lock(&h);
                    match m.name {
                        "sensor" => match host.frame.sensor_position(&name) {
                            Some(v) => out.extend([v.x, v.y, v.z].map(LuaValue::Number)),
                            None => out.push_back(LuaValue::Nil),
                        },
                        "orientation" => match host.frame.sensor_orientation(&name) {
                            Some(q) => out.extend([q.w, q.x, q.y, q.z].map(LuaValue::Number)),
                            None => out.push_back(LuaValue::Nil),
                        },
                        "has" => out.push_back(LuaValue::Boolean(host.frame.sensor_present(&name))),
                        _ => {}
                    }
                    if !out.is_empty() {
                        return Ok(out);
                    }
                }
            }
            let name = name_arg(lua, m.name, &name)?;
            match run_host(lua, &h, m, &names, &[Value::Str(name)])? {
                Value::Vec3(v) => out.extend([LuaValue::Number(v.x), LuaValue::Number(v.y), LuaValue::Number(v.z)]),
                Value::Quat(q) => out.extend([q.w, q.x, q.y, q.z].map(LuaValue::Number)),
                Value::Bool(b) => out.push_back(LuaValue::Boolean(b)),
                _ => out.push_back(LuaValue::Nil),
            }
            Ok(out)
        })?;
        fast.raw_set(m.name, func)?;
    }
    Ok(fast)
}

/// Installs the sandbox, the `primo` table and the types; returns the frame table.
fn setup(
    lua: &Lua,
    host: &SharedHost,
    budget: &Arc<Budget>,
    chunks: &Chunks,
    policy: ImportPolicy,
    limits: &Limits,
) -> mlua::Result<Table> {
    lua.set_memory_limit(limits.lua_memory_bytes)?;
    // Recipes make many short-lived small tables (vectors): the generational collector suits that.
    lua.gc_set_mode(mlua::state::GcMode::Generational(mlua::state::GcGenParams::default()));
    let types = Arc::new(Types::new(lua)?);
    let globals = lua.globals();
    for name in ["dofile", "loadfile", "collectgarbage", "warn", "loadstring"] {
        globals.raw_set(name, LuaValue::Nil)?;
    }
    let primo = lua.create_table()?;
    for f in api::FUNCTIONS {
        let names = f.param_names();
        let (h, t) = (host.clone(), types.clone());
        let func = lua.create_function(move |lua, args: MultiValue| {
            let args: Vec<LuaValue> = args.into_iter().collect();
            call(lua, &h, &t, f, &names, &args)
        })?;
        primo.raw_set(f.name, func)?;
    }
    globals.raw_set("primo", primo.clone())?;
    let (h, t) = (host.clone(), types.clone());
    globals.raw_set(
        "print",
        lua.create_function(move |_, args: MultiValue| {
            let line: Vec<String> = args
                .iter()
                .map(|a| to_value(&t, a, 0).map_or_else(|_| "<table>".to_string(), |v| v.to_string()))
                .collect();
            lock(&h).outbox.push_log(line.join("\t"));
            Ok(())
        })?,
    )?;
    globals.raw_set("load", safe_load(lua)?)?;
    globals.raw_set("require", safe_require(lua, host, chunks, policy, limits)?)?;

    let b = budget.clone();
    let fatal = lua.create_function(move |_, ()| Ok(b.exceeded.load(Ordering::Relaxed)))?;
    let guard =
        lua.create_function(|lua, (name, subject, pattern, _a3, a4): (String, LuaValue, LuaValue, LuaValue, LuaValue)| {
            let is_text = |v: &LuaValue| matches!(v, LuaValue::String(_) | LuaValue::Integer(_) | LuaValue::Number(_));
            for (i, v) in [(1, &subject), (2, &pattern)] {
                if !is_text(v) {
                    let msg = format!("bad argument #{i} to '{name}' (string expected, got {})", type_name(v));
                    return Err(located(lua, &msg));
                }
            }
            let (LuaValue::String(subject), LuaValue::String(pattern)) = (&subject, &pattern) else { return Ok(()) };
            if name == "find" && !matches!(a4, LuaValue::Nil | LuaValue::Boolean(false)) {
                return Ok(()); // plain search
            }
            let n = subject.as_bytes().len();
            if pattern_cost(&pattern.as_bytes(), n) > MAX_PATTERN_COST {
                return Err(located(
                    lua,
                    &format!(
                        "string.{name}: pattern too complex for a subject of {n} bytes (its backtracking could run for minutes); use fewer repetitions or a shorter string"
                    ),
                ));
            }
            Ok(())
        })?;
    let handle_methods: Vec<&str> =
        api::FUNCTIONS.iter().filter(|f| f.params.first().is_some_and(|p| p.name == "h")).map(|f| f.name).collect();
    let frame = lua.create_table()?;
    let fast = fast_table(lua, host, &types)?;
    lua.load(PRELUDE).set_name(format!("{PRELUDE_NAME} prelude")).set_mode(ChunkMode::Text).call::<()>((
        fatal,
        guard,
        fast,
        types.vec3.clone(),
        types.quat.clone(),
        types.handle.clone(),
        types.sensor.clone(),
        types.expr.clone(),
        frame.clone(),
        primo,
        handle_methods,
    ))?;

    let interval = limits.lua_hook_interval.max(1);
    let max = limits.lua_instructions;
    let b = budget.clone();
    lua.set_global_hook(HookTriggers::new().every_nth_instruction(interval), move |_lua, debug| {
        let used = b.used.fetch_add(interval as u64, Ordering::Relaxed) + interval as u64;
        let line = debug.current_line();
        let source = debug.source();
        let chunk = source.source.as_deref().and_then(|s| s.strip_prefix('@'));
        if let (Some(chunk), Some(line)) = (chunk, line) {
            let mut last = b.last.lock().unwrap_or_else(|p| p.into_inner());
            match last.as_mut() {
                Some((c, l)) if c == chunk => *l = line,
                _ => *last = Some((chunk.to_string(), line)),
            }
        }
        let place = || match (chunk, line) {
            (Some(c), Some(l)) => format!("{c}:{l}: "),
            _ => String::new(),
        };
        if used > max {
            b.exceeded.store(true, Ordering::Relaxed);
            return Err(lua_err(format!(
                "{}instruction budget exceeded: more than {max} Lua instructions in one run (an endless loop?)",
                place()
            )));
        }
        if b.deadline.passed() {
            b.exceeded.store(true, Ordering::Relaxed);
            b.timed_out.store(true, Ordering::Relaxed);
            let budget = *b.time_budget.lock().unwrap_or_else(|p| p.into_inner());
            return Err(lua_err(format!(
                "{}time budget exceeded: more than {} in one run (an endless loop?)",
                place(),
                fmt_budget(budget)
            )));
        }
        Ok(VmState::Continue)
    })?;
    frame.raw_set("time", 0.0)?;
    frame.raw_set("index", 0)?;
    Ok(frame)
}
