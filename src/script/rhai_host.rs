//! The Rhai binding of the recipe API.
//!
//! Every entry of [`api::FUNCTIONS`] becomes a global function, registered once per arity with
//! `Dynamic` parameters; the arguments are converted to [`Value`]s and the host validates them, so
//! the messages are the ones Lua gets. Rhai fills in the call's position when a native function
//! fails, which gives the line and column of every host error.
//!
//! Sandbox: the engine has no file module resolver (a [`SandboxResolver`] serves `import "lib/x"`
//! from the allowed folders only), `eval` is disabled, `print`/`debug` go to the recipe log, and every
//! run has limits on operations, call depth, expression depth and string, array and map sizes; with a
//! time budget ([`Limits::callback_time_budget`]), a progress callback also ends a callback run past
//! its deadline. Rhai's standard packages have no file, process or network functions.
//!
//! The top level is evaluated as a module ([`Module::eval_ast_as_new`]) and registered as a global
//! module, so that the recipe's functions carry their environment (the modules the top level
//! imported, and `global::` constants) into every later call.
//!
//! Callbacks are run by a one-call script (`on_frame(frame)`, compiled once) evaluated with a
//! function-resolution cache ([`Caches`]) that the recipe keeps from one run to the next. Rhai's own
//! `call_fn` starts every run with an empty cache, so every call in a callback would be looked up
//! again on every frame (hashing the argument types and searching every module, then every
//! `Dynamic` variant of the signature): the larger part of a short callback's time. The engine's
//! functions never change after the load, so the cached resolutions stay valid; Rhai itself clears
//! the cache when a run imports a module. Each run still gets a fresh [`GlobalRuntimeState`], and
//! with it the whole operation budget.

use super::api::{self, ApiFn};
use super::budget::{fmt_budget, Callback, Deadline};
use super::frame_view::SensorEvent;
use super::host::{lock, SharedHost};
use super::value::{fmt_quat, fmt_vec3, Args, HostResult, Value};
use super::{ImportPolicy, Limits, RecipeError, RecipeErrorKind};
use glam::{DQuat, DVec3};
use rhai::{
    Array, Caches, Dynamic, Engine, EvalAltResult, ImmutableString, Map, Module, ModuleResolver, Position, Scope,
    Shared, AST, INT,
};
use std::any::TypeId;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// A constraint handle in Rhai.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Handle(pub u64);

/// `sensor(name)` in Rhai.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorRef(pub String);

/// The `frame` argument of `on_frame`: the data itself lives in the host.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameRef;

/// Nesting depth of arrays and maps converted for the host (recipes pass shallow values).
const MAX_DEPTH: usize = 8;
/// Operations between two readings of the clock under a time budget: a Rhai operation takes some
/// tens of nanoseconds and reading the clock about as long, so this keeps the check under 1 % of
/// the run while a loop overshoots its deadline by microseconds only.
const OPERATIONS_PER_CLOCK_CHECK: u64 = 256;

fn to_value(d: &Dynamic, depth: usize) -> Value {
    if d.is_shared() {
        return to_value(&d.flatten_clone(), depth);
    }
    if d.is_unit() {
        Value::Unit
    } else if let Ok(b) = d.as_bool() {
        Value::Bool(b)
    } else if let Ok(i) = d.as_int() {
        Value::Int(i)
    } else if let Ok(f) = d.as_float() {
        Value::Float(f)
    } else if let Ok(s) = d.as_immutable_string_ref() {
        Value::Str(s.to_string())
    } else if let Ok(c) = d.as_char() {
        Value::Str(c.to_string())
    } else if let Some(v) = d.read_lock::<DVec3>() {
        Value::Vec3(*v)
    } else if let Some(q) = d.read_lock::<DQuat>() {
        Value::Quat(*q)
    } else if let Some(h) = d.read_lock::<Handle>() {
        Value::Handle(h.0)
    } else if let Some(s) = d.read_lock::<SensorRef>() {
        Value::Sensor(s.0.clone())
    } else if let Some(e) = d.read_lock::<super::goal_expr::GoalExpr>() {
        Value::Expr(e.clone())
    } else if d.is::<FrameRef>() {
        Value::Frame
    } else if let Ok(a) = d.as_array_ref() {
        if depth >= MAX_DEPTH {
            return Value::Foreign("deeply nested array");
        }
        Value::Array(a.iter().map(|x| to_value(x, depth + 1)).collect())
    } else if let Ok(m) = d.as_map_ref() {
        if depth >= MAX_DEPTH {
            return Value::Foreign("deeply nested map");
        }
        Value::Map(m.iter().map(|(k, v)| (k.to_string(), to_value(v, depth + 1))).collect())
    } else {
        Value::Foreign(d.type_name())
    }
}

fn from_value(v: Value) -> Dynamic {
    match v {
        Value::Unit | Value::Foreign(_) => Dynamic::UNIT,
        Value::Bool(b) => Dynamic::from_bool(b),
        Value::Int(i) => Dynamic::from_int(i),
        Value::Float(f) => Dynamic::from_float(f),
        Value::Str(s) => Dynamic::from(ImmutableString::from(s)),
        Value::Vec3(v) => Dynamic::from(v),
        Value::Quat(q) => Dynamic::from(q),
        Value::Handle(id) => Dynamic::from(Handle(id)),
        Value::Sensor(s) => Dynamic::from(SensorRef(s)),
        Value::Expr(e) => Dynamic::from(e),
        Value::Frame => Dynamic::from(FrameRef),
        Value::Array(items) => Dynamic::from_array(items.into_iter().map(from_value).collect::<Array>()),
        Value::Map(fields) => {
            Dynamic::from_map(fields.into_iter().map(|(k, v)| (k.into(), from_value(v))).collect::<Map>())
        }
    }
}

fn script_error(message: String) -> Box<EvalAltResult> {
    // Position NONE: Rhai fills in the position of the call that failed.
    Box::new(EvalAltResult::ErrorRuntime(message.into(), Position::NONE))
}

/// Calls one API function with converted arguments.
fn call(
    host: &SharedHost,
    f: &ApiFn,
    names: &[&'static str],
    args: &[&mut Dynamic],
) -> Result<Dynamic, Box<EvalAltResult>> {
    let values: Vec<Value> = args.iter().map(|a| to_value(a, 0)).collect();
    call_values(host, f, names, &values)
}

fn call_values(
    host: &SharedHost,
    f: &ApiFn,
    names: &[&'static str],
    values: &[Value],
) -> Result<Dynamic, Box<EvalAltResult>> {
    let result = (f.call)(&mut lock(host), &Args { func: f.name, names, values });
    result.map(from_value).map_err(|e| script_error(e.0))
}

/// Typed registrations of the calls a callback makes every frame. Rhai finds an exact signature
/// before the dynamic ones, and these skip converting the arguments; they end in the same host
/// functions, so they validate and compute exactly the same way.
fn register_fast_paths(engine: &mut Engine, host: &SharedHost) {
    engine.register_fn("vec3", |x: f64, y: f64, z: f64| DVec3::new(x, y, z));
    let (Some(set_goal), Some(constraint)) = (api::find("set_goal"), api::find("constraint")) else { return };
    let h = host.clone();
    engine.register_fn("set_goal", move |handle: Handle, v: DVec3| {
        call_values(&h, set_goal, &["h", "value"], &[Value::Handle(handle.0), Value::Vec3(v)])
    });
    let h = host.clone();
    engine.register_fn("set_goal", move |handle: Handle, q: DQuat| {
        call_values(&h, set_goal, &["h", "value"], &[Value::Handle(handle.0), Value::Quat(q)])
    });
    // A known name is looked up without copying it; an unknown one takes the generic path, which
    // raises the error.
    let h = host.clone();
    engine.register_fn("constraint", move |name: ImmutableString| {
        if let Some(id) = lock(&h).registry.constraint_id(&name) {
            return Ok(Dynamic::from(Handle(id)));
        }
        call_values(&h, constraint, &["name"], &[Value::Str(name.to_string())])
    });
    // The frame methods with a string name (these replace the raw registrations of the same
    // signature); any other argument still reaches the host's message.
    let h = host.clone();
    engine.register_fn("sensor", move |_: &mut FrameRef, name: ImmutableString| {
        lock(&h).frame.sensor_position(&name).map_or(Dynamic::UNIT, Dynamic::from)
    });
    let h = host.clone();
    engine.register_fn("has", move |_: &mut FrameRef, name: ImmutableString| lock(&h).frame.sensor_present(&name));
    let h = host.clone();
    engine.register_fn("orientation", move |_: &mut FrameRef, name: ImmutableString| {
        lock(&h).frame.sensor_orientation(&name).map_or(Dynamic::UNIT, Dynamic::from)
    });
    // Maths need no host: the same helper functions, called without locking it.
    let math = |name: &'static str, f: fn(&Args) -> HostResult, names: &'static [&'static str], values: &[Value]| {
        f(&Args { func: name, names, values }).map(from_value).map_err(|e| script_error(e.0))
    };
    engine.register_fn("quat_axis_angle", move |axis: DVec3, angle: f64| {
        math(
            "quat_axis_angle",
            super::math::m_quat_axis_angle,
            &["axis", "angle"],
            &[Value::Vec3(axis), Value::Float(angle)],
        )
    });
    engine.register_fn("rotate", move |q: DQuat, v: DVec3| {
        math("rotate", super::math::m_rotate, &["q", "v"], &[Value::Quat(q), Value::Vec3(v)])
    });
    engine.register_fn("rad", move |degrees: f64| {
        math("rad", super::math::m_rad, &["degrees"], &[Value::Float(degrees)])
    });
    engine.register_fn("deg", move |radians: f64| {
        math("deg", super::math::m_deg, &["radians"], &[Value::Float(radians)])
    });
}

/// Serves `import "lib/x"` from the allowed folders only, each file once per recipe.
struct SandboxResolver {
    policy: ImportPolicy,
    host: SharedHost,
    cache: Mutex<HashMap<PathBuf, Shared<Module>>>,
    loading: Mutex<Vec<PathBuf>>,
    max_imports: usize,
}

impl ModuleResolver for SandboxResolver {
    fn resolve(
        &self,
        engine: &Engine,
        _source: Option<&str>,
        path: &str,
        pos: Position,
    ) -> Result<Shared<Module>, Box<EvalAltResult>> {
        let refuse = |m: String| Box::new(EvalAltResult::ErrorRuntime(m.into(), pos));
        let file = self.policy.resolve(path, "rhai").map_err(refuse)?;
        if let Some(m) = self.cache.lock().unwrap_or_else(|e| e.into_inner()).get(&file) {
            return Ok(m.clone());
        }
        {
            let mut loading = self.loading.lock().unwrap_or_else(|e| e.into_inner());
            if loading.contains(&file) {
                return Err(refuse(format!("import \"{path}\": import cycle ({} imports itself)", file.display())));
            }
            loading.push(file.clone());
        }
        let source_name = file.display().to_string();
        let result =
            super::imports::register_and_read(&self.host, &file, self.max_imports, &format!("import \"{path}\""))
                .map_err(refuse)
                .and_then(|text| {
                    let mut ast = engine.compile(&text).map_err(|e| {
                        Box::new(EvalAltResult::ErrorInModule(
                            source_name.clone(),
                            Box::new(EvalAltResult::ErrorParsing(*e.0, e.1)),
                            pos,
                        ))
                    })?;
                    ast.set_source(source_name.as_str());
                    Module::eval_ast_as_new(Scope::new(), &ast, engine)
                        .map_err(|e| Box::new(EvalAltResult::ErrorInModule(source_name.clone(), e, pos)))
                });
        self.loading.lock().unwrap_or_else(|e| e.into_inner()).retain(|f| f != &file);
        let module: Shared<Module> = result?.into();
        self.cache.lock().unwrap_or_else(|e| e.into_inner()).insert(file, module.clone());
        Ok(module)
    }
}

/// The compiled call of one callback the recipe defines: `on_frame(frame)` with `frame` a variable.
struct CallSite {
    name: &'static str,
    /// The argument's variable name in `ast`.
    arg: &'static str,
    ast: AST,
}

pub(crate) struct RhaiRecipe {
    engine: Engine,
    /// Holds the callback's argument during a run (rewound after it).
    scope: Scope<'static>,
    /// Function resolutions, kept across callback runs (see the module documentation).
    caches: Caches,
    path: PathBuf,
    limits: Limits,
    on_frame: Option<CallSite>,
    on_lost: Option<CallSite>,
    on_found: Option<CallSite>,
    /// Where each callback starts: the place reported for errors that Rhai gives without a
    /// position (the operation budget, the call depth and the size limits).
    callback_lines: HashMap<String, usize>,
    /// End of the current callback run under a time budget, read by the progress callback.
    deadline: Arc<Deadline>,
    /// Whether the progress callback is set: only once a time budget is, so that runs without one
    /// pay nothing for it.
    watching_time: bool,
}

/// The line of `fn name(` in a source, if any.
fn definition_line(source: &str, name: &str) -> Option<usize> {
    let wanted = format!("fn {name}(");
    let spaced = format!("fn {name} (");
    source.lines().position(|l| l.contains(&wanted) || l.contains(&spaced)).map(|i| i + 1)
}

impl RhaiRecipe {
    pub(crate) fn load(
        source: &str,
        path: &Path,
        host: SharedHost,
        policy: ImportPolicy,
        limits: &Limits,
    ) -> Result<RhaiRecipe, RecipeError> {
        let mut engine = new_engine(&host, limits);
        engine.set_module_resolver(SandboxResolver {
            policy,
            host: host.clone(),
            cache: Mutex::new(HashMap::new()),
            loading: Mutex::new(Vec::new()),
            max_imports: limits.max_imports,
        });
        let mut ast = engine
            .compile(source)
            .map_err(|e| RecipeError::new(path, e.1.line(), e.1.position(), format!("syntax error: {}", e.0)))?;
        ast.set_source(path.display().to_string());
        let has = |name: &str, arity: usize| -> Result<bool, RecipeError> {
            match ast.iter_functions().find(|f| f.name == name) {
                None => Ok(false),
                Some(f) if f.params.len() == arity => Ok(true),
                Some(f) => Err(RecipeError::new(
                    path,
                    None,
                    None,
                    format!("{name} must take {arity} parameter(s), it takes {}", f.params.len()),
                )),
            }
        };
        let has_on_frame = has("on_frame", 1)?;
        let has_lost = has("on_sensor_lost", 1)?;
        let has_found = has("on_sensor_found", 1)?;
        let module =
            Module::eval_ast_as_new(Scope::new(), &ast, &engine).map_err(|e| convert_error(&e, path, limits))?;
        engine.register_global_module(module.into());
        let callback_lines = ["on_frame", "on_sensor_lost", "on_sensor_found"]
            .iter()
            .filter_map(|n| definition_line(source, n).map(|l| (n.to_string(), l)))
            .collect();
        let site = |defined: bool, name: &'static str, arg: &'static str| -> Result<Option<CallSite>, RecipeError> {
            if !defined {
                return Ok(None);
            }
            let mut scope = Scope::new();
            scope.push_dynamic(arg, Dynamic::UNIT);
            let ast = engine.compile_with_scope(&scope, format!("{name}({arg})")).map_err(|e| {
                RecipeError::new(path, None, None, format!("cannot prepare the call of {name}: {}", e.0))
            })?;
            Ok(Some(CallSite { name, arg, ast }))
        };
        let on_frame = site(has_on_frame, "on_frame", "frame")?;
        let on_lost = site(has_lost, "on_sensor_lost", "name")?;
        let on_found = site(has_found, "on_sensor_found", "name")?;
        let mut recipe = RhaiRecipe {
            engine,
            scope: Scope::new(),
            caches: Caches::new(),
            path: path.to_path_buf(),
            limits: limits.clone(),
            on_frame,
            on_lost,
            on_found,
            callback_lines,
            deadline: Arc::new(Deadline::default()),
            watching_time: false,
        };
        recipe.set_time_budget(limits.callback_time_budget);
        Ok(recipe)
    }

    /// The time budget of the next callback runs.
    pub(crate) fn set_time_budget(&mut self, budget: Option<Duration>) {
        self.limits.callback_time_budget = budget;
        if budget.is_some() && !self.watching_time {
            let deadline = self.deadline.clone();
            self.engine.on_progress(move |operations| {
                // Any value ends the run with `ErrorTerminated`, which scripts cannot catch.
                (operations % OPERATIONS_PER_CLOCK_CHECK == 0 && deadline.passed()).then_some(Dynamic::UNIT)
            });
            self.watching_time = true;
        }
    }

    /// Runs one callback with a fresh operation budget and the kept resolution cache.
    fn call(
        engine: &Engine,
        scope: &mut Scope<'static>,
        caches: &mut Caches,
        site: &CallSite,
    ) -> Result<Dynamic, Box<EvalAltResult>> {
        let mut global = engine.new_global_runtime_state();
        // The only entry point of Rhai 1.x that evaluates with the caller's `Caches`.
        #[allow(deprecated)]
        let result = engine.eval_statements_raw(&mut global, caches, scope, site.ast.statements());
        scope.rewind(0);
        result.map_err(|mut e| {
            // As `Engine::call_fn` reports it: without the frame of the call itself, and budget and
            // size errors without a place (the call's place is the one-call script's).
            if matches!(&*e, EvalAltResult::ErrorInFunctionCall(name, ..) if name == site.name) {
                if let EvalAltResult::ErrorInFunctionCall(_, _, inner, _) = *e {
                    e = inner;
                }
            }
            if e.is_system_exception() {
                e.set_position(Position::NONE);
            }
            e
        })
    }

    fn run(&mut self, which: Callback, arg: Dynamic) -> Result<(), RecipeError> {
        let site = match which {
            Callback::OnFrame => &self.on_frame,
            Callback::OnSensorLost => &self.on_lost,
            Callback::OnSensorFound => &self.on_found,
        };
        let Some(site) = site else { return Ok(()) };
        self.scope.push_dynamic(site.arg, arg);
        self.deadline.arm(self.limits.callback_time_budget);
        let result = Self::call(&self.engine, &mut self.scope, &mut self.caches, site);
        self.deadline.disarm();
        result.map(|_| ()).map_err(|e| {
            let mut err = convert_error(&e, &self.path, &self.limits);
            if err.line.is_none() && err.file == self.path {
                err.line = self.callback_lines.get(site.name).copied();
                err.message = format!("{} (in {})", err.message, site.name);
            }
            err
        })
    }

    pub(crate) fn on_frame(&mut self) -> Result<(), RecipeError> {
        self.run(Callback::OnFrame, Dynamic::from(FrameRef))
    }

    pub(crate) fn on_event(&mut self, event: &SensorEvent) -> Result<(), RecipeError> {
        match event {
            SensorEvent::Lost(name) => {
                self.run(Callback::OnSensorLost, Dynamic::from(ImmutableString::from(name.as_str())))
            }
            SensorEvent::Found(name) => {
                self.run(Callback::OnSensorFound, Dynamic::from(ImmutableString::from(name.as_str())))
            }
        }
    }
}

/// A sandboxed engine with the whole API registered.
fn new_engine(host: &SharedHost, limits: &Limits) -> Engine {
    let mut engine = Engine::new();
    engine
        .set_max_operations(limits.rhai_operations)
        .set_max_call_levels(limits.max_call_levels)
        .set_max_expr_depths(limits.max_expr_depth, limits.max_expr_depth / 2)
        .set_max_string_size(limits.max_string_bytes)
        .set_max_array_size(limits.max_array_len)
        .set_max_map_size(limits.max_map_len)
        .set_max_modules(limits.max_imports)
        .set_max_variables(1024)
        .set_max_functions(1024)
        .set_strict_variables(true);
    engine.disable_symbol("eval");
    let h = host.clone();
    engine.on_print(move |s| lock(&h).outbox.push_log(s.to_string()));
    let h = host.clone();
    engine.on_debug(move |s, _, _| lock(&h).outbox.push_log(s.to_string()));
    register_types(&mut engine, host);
    for f in api::FUNCTIONS {
        let names = f.param_names();
        let frame_method = api::FRAME_METHODS.iter().find(|m| m.name == f.name);
        for arity in f.required()..=f.max_args() {
            let host = host.clone();
            let names = names.clone();
            engine.register_raw_fn(f.name, vec![TypeId::of::<Dynamic>(); arity], move |_ctx, args| {
                // `frame.orientation(name)` may resolve here: hand it to the frame method.
                if let (Some(m), true) = (frame_method, args.len() == 2 && args[0].is::<FrameRef>()) {
                    return call(&host, m, &["name"], &args[1..]);
                }
                call(&host, f, &names, args)
            });
        }
    }
    // `log(3.5)` and `log(x, y)` must log, not compute logarithms (the math package's `log`): typed
    // registrations win over the dynamic ones, so override those. `ln` is still there for maths.
    if let Some(f) = api::find("log") {
        let num = [TypeId::of::<f64>(), TypeId::of::<INT>()];
        let mut signatures: Vec<Vec<TypeId>> = num.iter().map(|t| vec![*t]).collect();
        for a in num {
            for b in num {
                signatures.push(vec![a, b]);
            }
        }
        for types in signatures {
            let host = host.clone();
            engine.register_raw_fn("log", types, move |_ctx, args| call(&host, f, &["message"], args));
        }
    }
    for m in api::FRAME_METHODS {
        let names: &'static [&'static str] = Box::leak(m.param_names().into_boxed_slice());
        for ty in [TypeId::of::<ImmutableString>(), TypeId::of::<Dynamic>()] {
            let host = host.clone();
            engine.register_raw_fn(m.name, [TypeId::of::<FrameRef>(), ty], move |_ctx, args| {
                call(&host, m, names, &args[1..])
            });
        }
    }
    register_fast_paths(&mut engine, host);
    let h = host.clone();
    engine.register_get("time", move |_: &mut FrameRef| lock(&h).frame.time_s());
    let h = host.clone();
    engine.register_get("index", move |_: &mut FrameRef| lock(&h).frame.index());
    engine
}

/// Vec3, Quat, Handle, Sensor and Frame: names, fields, operators, printing.
fn register_types(engine: &mut Engine, _host: &SharedHost) {
    engine
        .register_type_with_name::<DVec3>("Vec3")
        .register_type_with_name::<DQuat>("Quat")
        .register_type_with_name::<Handle>("Handle")
        .register_type_with_name::<SensorRef>("Sensor")
        .register_type_with_name::<FrameRef>("Frame");
    engine
        .register_get_set("x", |v: &mut DVec3| v.x, |v: &mut DVec3, x: f64| v.x = x)
        .register_get_set("y", |v: &mut DVec3| v.y, |v: &mut DVec3, y: f64| v.y = y)
        .register_get_set("z", |v: &mut DVec3| v.z, |v: &mut DVec3, z: f64| v.z = z)
        .register_set("x", |v: &mut DVec3, x: INT| v.x = x as f64)
        .register_set("y", |v: &mut DVec3, y: INT| v.y = y as f64)
        .register_set("z", |v: &mut DVec3, z: INT| v.z = z as f64)
        .register_get("w", |q: &mut DQuat| q.w)
        .register_get("x", |q: &mut DQuat| q.x)
        .register_get("y", |q: &mut DQuat| q.y)
        .register_get("z", |q: &mut DQuat| q.z)
        .register_get("id", |h: &mut Handle| h.0 as INT)
        .register_get("name", |s: &mut SensorRef| s.0.clone());
    engine
        .register_fn("+", |a: DVec3, b: DVec3| a + b)
        .register_fn("-", |a: DVec3, b: DVec3| a - b)
        .register_fn("-", |a: DVec3| -a)
        .register_fn("*", |a: DVec3, s: f64| a * s)
        .register_fn("*", |s: f64, a: DVec3| a * s)
        .register_fn("*", |a: DVec3, s: INT| a * s as f64)
        .register_fn("*", |s: INT, a: DVec3| a * s as f64)
        .register_fn("/", |a: DVec3, s: f64| a / s)
        .register_fn("/", |a: DVec3, s: INT| a / s as f64)
        .register_fn("*", |q: DQuat, v: DVec3| q * v)
        .register_fn("*", |a: DQuat, b: DQuat| a * b)
        .register_fn("==", |a: DVec3, b: DVec3| a == b)
        .register_fn("!=", |a: DVec3, b: DVec3| a != b)
        .register_fn("==", |a: DQuat, b: DQuat| a == b)
        .register_fn("!=", |a: DQuat, b: DQuat| a != b)
        .register_fn("==", |a: Handle, b: Handle| a == b)
        .register_fn("!=", |a: Handle, b: Handle| a != b);
    // `frame.sensor(name) == ()` is how a recipe asks whether a sensor is there. Rhai answers a
    // comparison of two different types with `false` (`true` for `!=`) only after its search for an
    // operator fails, which cost 1.2 us per test in the clarinet's callback; these give the same
    // answers directly.
    fn unit_comparisons<T: rhai::Variant + Clone>(engine: &mut Engine) {
        engine
            .register_fn("==", |_: T, _: ()| false)
            .register_fn("!=", |_: T, _: ()| true)
            .register_fn("==", |_: (), _: T| false)
            .register_fn("!=", |_: (), _: T| true);
    }
    unit_comparisons::<DVec3>(engine);
    unit_comparisons::<DQuat>(engine);
    engine
        .register_fn("to_string", |v: &mut DVec3| fmt_vec3(*v))
        .register_fn("to_debug", |v: &mut DVec3| fmt_vec3(*v))
        .register_fn("to_string", |q: &mut DQuat| fmt_quat(*q))
        .register_fn("to_debug", |q: &mut DQuat| fmt_quat(*q))
        .register_fn("to_string", |h: &mut Handle| format!("constraint #{}", h.0))
        .register_fn("to_debug", |h: &mut Handle| format!("constraint #{}", h.0))
        .register_fn("to_string", |s: &mut SensorRef| format!("sensor(\"{}\")", s.0))
        .register_fn("to_debug", |s: &mut SensorRef| format!("sensor(\"{}\")", s.0))
        .register_fn("to_string", |_: &mut FrameRef| "frame".to_string())
        .register_fn("to_debug", |_: &mut FrameRef| "frame".to_string());
    super::rhai_expr::register(engine);
}

/// A Rhai error as a [`RecipeError`] at the innermost place known: errors inside functions and
/// imported modules are unwrapped to the file and line where they happened.
pub(crate) fn convert_error(err: &EvalAltResult, main: &Path, limits: &Limits) -> RecipeError {
    let mut file: Option<String> = None;
    let mut place: (Option<String>, Position) = (None, err.position());
    let mut e = err;
    let mut context = Vec::new();
    loop {
        match e {
            EvalAltResult::ErrorInFunctionCall(name, src, inner, pos) => {
                if !pos.is_none() {
                    place = (file.clone(), *pos);
                }
                if !src.is_empty() {
                    file = Some(src.clone());
                }
                if !name.starts_with("anon$") {
                    context.push(format!("in {name}"));
                }
                e = inner;
            }
            EvalAltResult::ErrorInModule(path, inner, pos) => {
                if !pos.is_none() {
                    place = (file.clone(), *pos);
                }
                file = Some(path.clone());
                context.push(format!("while importing {path}"));
                e = inner;
            }
            _ => break,
        }
    }
    if !e.position().is_none() {
        place = (file, e.position());
    }
    let (file, pos) = place;
    let file = file.map(PathBuf::from).unwrap_or_else(|| main.to_path_buf());
    let mut message = message_of(e, limits);
    if !context.is_empty() && context.len() <= 4 {
        context.reverse();
        message = format!("{message} ({})", context.join(", "));
    }
    let kind = match e {
        EvalAltResult::ErrorTooManyOperations(_) => RecipeErrorKind::OperationBudget,
        EvalAltResult::ErrorTerminated(..) => RecipeErrorKind::TimeBudget,
        _ => RecipeErrorKind::Script,
    };
    RecipeError { file, line: pos.line(), column: pos.position(), message, kind }
}

fn message_of(e: &EvalAltResult, limits: &Limits) -> String {
    match e {
        EvalAltResult::ErrorRuntime(v, _) => v.to_string(),
        EvalAltResult::ErrorTooManyOperations(_) => format!(
            "operation budget exceeded: more than {} operations in one run (an endless loop?)",
            limits.rhai_operations
        ),
        // Only the progress callback terminates a run, and only for the time budget.
        EvalAltResult::ErrorTerminated(..) => format!(
            "time budget exceeded: more than {} in one run (an endless loop?)",
            fmt_budget(limits.callback_time_budget)
        ),
        EvalAltResult::ErrorStackOverflow(_) => {
            format!("too many nested calls (more than {}): endless recursion?", limits.max_call_levels)
        }
        EvalAltResult::ErrorDataTooLarge(what, _) => format!(
            "{what} exceeds the recipe limit (strings {} bytes, arrays {} items, maps {} entries)",
            limits.max_string_bytes, limits.max_array_len, limits.max_map_len
        ),
        EvalAltResult::ErrorFunctionNotFound(sig, _) => {
            let name = sig.split([' ', '(']).next().unwrap_or(sig);
            let known = api::FUNCTIONS.iter().map(|f| f.name).chain(["on_frame", "print", "debug"]);
            let hint = match super::suggest::closest(name, known) {
                Some(s) if s != name => format!(" (did you mean '{s}'?)"),
                Some(_) => " (wrong number or types of arguments)".to_string(),
                None => String::new(),
            };
            format!("unknown function {sig}{hint}")
        }
        EvalAltResult::ErrorParsing(p, _) => format!("syntax error: {p}"),
        other => {
            let s = other.to_string();
            match s.rfind(" (line ") {
                Some(i) if s.ends_with(')') => s[..i].to_string(),
                _ => s,
            }
        }
    }
}
