//! Recipes: capture setups written as Rhai or Lua scripts.
//!
//! A recipe creates constraints, sets their priorities, recruited joints and goals, and may compute
//! goals every frame from the sensor data. Recipes are shared between people, so they are treated as
//! untrusted code: each runs in its own sandboxed interpreter with no file, process or network access,
//! with budgets on operations (Rhai) or instructions (Lua), on sizes and on memory, and with imports
//! only from the recipe's own folder and the project's `scripts/` folder.
//!
//! # The API (the same names in both languages)
//!
//! In Rhai these are global functions (and methods: `h.set_goal(v)`); in Lua they are members of the
//! global table `primo` (`primo.set_goal(h, v)`, or `h:set_goal(v)`).
//!
//! | | |
//! |---|---|
//! | create | `position(effector [, opts])`, `orientation`, `pose`, `fix_position`, `center_of_mass(support_joints or point [, opts])`, `look_at(effector, local_axis [, opts])`, `upright(effector [, opts])`, `joint_target(joint, values [, opts])`, `posture(reference, gain [, opts])`; each returns a handle |
//! | options | `name`, `priority`, `weight`, `recruit` (count or joint names), `tolerance`, `offset`, `goal`, `ramp` (s), `goal_ramp` (s), `max_step`, `active`, `margin`, `horizontal` |
//! | modify | `set_priority(h, level)`, `set_weight`, `set_recruiting`, `set_goal(h, vec3 / quat / sensor(name) / values)`, `set_offset`, `activate`, `deactivate`, `remove`, `constraint(name)` |
//! | frame | `frame.sensor(name)` (vec3 or unit/nil), `frame.has(name)`, `frame.orientation(name)`, `frame.time`, `frame.index` |
//! | callbacks | `on_frame(frame)`, `on_sensor_lost(name)`, `on_sensor_found(name)` |
//! | solver | `solver(#{ mode, iterations, tolerance, damping, budget_us })` |
//! | math | `vec3`, `quat`, `quat_axis_angle`, `lerp`, `dot`, `cross`, `normalize`, `length`, `distance`, `rotate`, `inverse`, `deg`, `rad`; `+ - *` on vectors, `q * v` rotates |
//! | expressions | the operators, fields (`.x`, `sensor(name).orientation`), math helpers and the languages' `atan`, `sqrt`, `sin`, ... on `sensor(name)` values build a goal expression, evaluated in Rust every frame once given as a goal ([`goal_expr`]) |
//! | other | `log(msg)` (and `print`), `osc_send(address, values)`, `device(uri)`, `sensor_alias(alias, sensor)` |
//! | filters | `filter(sensor_or_"*", #{ kind: "one_euro" \| "lowpass" \| "none", ... })` (see [`crate::filter`]) |
//!
//! In Lua, vectors and rotations are tables (`v.x`, `q.w`) carrying primo's metatables, so their
//! arithmetic runs in Lua without crossing into Rust; rotations and printing still go through Rust so
//! that both languages give the same bits and the same text.
//!
//! The full reference with parameter types is generated from [`api`] into `scripts/defs/`
//! ([`defs::rhai_definitions`], [`defs::lua_definitions`]).
//!
//! **Reaching constraints from `on_frame`.** Rhai script functions do not see the top level's `let`
//! variables, so the documented idiom, the same in both languages, is to name constraints and look
//! them up: `position("l_wrist", #{ name: "lhand" })` at the top level, `constraint("lhand")` in
//! `on_frame` (Lua: `primo.position("l_wrist", { name = "lhand" })`, `primo.constraint("lhand")`).
//! In Rhai, top-level constants are also readable as `global::NAME`.
//!
//! # Frames and commands
//!
//! Calls that change constraints are validated immediately (so an error names the line that made it)
//! and queued; the queue is applied when the callbacks of a frame return, at the frame boundary, never
//! during a solve. A frame whose callback fails applies none of that callback's commands: constraints
//! keep the goals of the last good frame, while goals bound to sensors still follow their sensors.
//! A callback that runs out of budget on several frames in a row is suspended until the recipe is
//! reloaded ([`Limits::suspend_after_overruns`], [`Recipe::suspended_callbacks`]), so that an endless
//! loop costs a few budgets instead of one on every frame.
//! The caller advances the activation ramps ([`TaskSet::advance_ramps`]) after [`Recipe::on_frame`].
//!
//! ```
//! use primo::script::{Language, Recipe};
//! use primo::skeleton::{Dof, JointSpec, Skeleton};
//! use primo::tasks::TaskSet;
//! use glam::DVec3;
//! use std::path::Path;
//! let skeleton = Skeleton::new(vec![
//!     JointSpec::root("pelvis").with_dofs(Dof::free_root()),
//!     JointSpec::child("l_wrist", "pelvis", DVec3::new(-0.3, 0.0, 0.0)),
//! ]).unwrap();
//! let source = r#"let h = position("l_wrist", #{ name: "lhand", priority: 2, goal: vec3(0.1, 0.2, 1.0) });"#;
//! let mut recipe = Recipe::load_str(source, Language::Rhai, Path::new("demo.rhai"), &skeleton, &[]).unwrap();
//! let mut tasks = TaskSet::new();
//! recipe.install(&mut tasks, &skeleton);
//! assert_eq!(tasks.len(), 1);
//! assert_eq!(recipe.constraint_names(), vec!["lhand".to_string()]);
//! ```

pub mod api;
mod budget;
mod declarations;
pub mod defs;
mod frame_view;
pub mod goal_expr;
pub mod host;
mod imports;
mod joints;
mod lua_errors;
mod lua_expr;
mod lua_host;
mod lua_sandbox;
mod math;
mod outbox;
mod registry;
mod rhai_expr;
mod rhai_host;
mod suggest;
pub mod value;
pub mod watch;

pub use budget::Callback;
pub use outbox::{OscOutgoing, OscValue, MAX_OSC_PER_FRAME};
pub use registry::MissingCount;
pub use watch::{LiveRecipe, RecipeWatcher, ReloadOutcome, WatchError};

use crate::frame::SensorFrame;
use crate::skeleton::Skeleton;
use crate::solver::SolverMode;
use crate::tasks::{TaskHandle, TaskSet};
use frame_view::SensorEvent;
use host::{lock, Host, SharedHost};
pub(crate) use imports::ImportPolicy;
use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// The language of a recipe, from its file extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Language {
    Rhai,
    Lua,
}

impl Language {
    /// `.rhai` or `.lua` (case-insensitive); `None` for anything else.
    pub fn from_path(path: &Path) -> Option<Language> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "rhai" => Some(Language::Rhai),
            "lua" => Some(Language::Lua),
            _ => None,
        }
    }
    pub fn extension(self) -> &'static str {
        match self {
            Language::Rhai => "rhai",
            Language::Lua => "lua",
        }
    }
}

impl fmt::Display for Language {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Language::Rhai => "Rhai",
            Language::Lua => "Lua",
        })
    }
}

/// What kind of failure a [`RecipeError`] is. The budget kinds are told apart from the others
/// because a callback that keeps running out of budget is suspended (see [`Limits::suspend_after_overruns`]),
/// while one that keeps throwing costs little and goes on being called.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum RecipeErrorKind {
    /// A syntax or script error, a refused import, a size, memory or call-depth limit.
    #[default]
    Script,
    /// The run used up its operations (Rhai) or instructions (Lua).
    OperationBudget,
    /// The run went past [`Limits::callback_time_budget`].
    TimeBudget,
    /// A callback ran out of budget on too many frames in a row and is now suspended until the
    /// recipe is reloaded; returned once, on the frame that suspends it.
    Suspended,
}

impl RecipeErrorKind {
    /// An operation, instruction or time budget ran out.
    pub fn is_budget(self) -> bool {
        matches!(self, RecipeErrorKind::OperationBudget | RecipeErrorKind::TimeBudget)
    }
}

/// A recipe error: a syntax error, a script error, a budget exceeded, a refused import. Displays as
/// `file:line:col: message` (the parts that are known).
#[derive(Debug, Clone, PartialEq)]
pub struct RecipeError {
    pub file: PathBuf,
    pub line: Option<usize>,
    pub column: Option<usize>,
    pub message: String,
    pub kind: RecipeErrorKind,
}

impl RecipeError {
    /// An error of kind [`RecipeErrorKind::Script`].
    pub fn new(file: &Path, line: Option<usize>, column: Option<usize>, message: impl Into<String>) -> Self {
        RecipeError { file: file.to_path_buf(), line, column, message: message.into(), kind: RecipeErrorKind::Script }
    }

    /// The same error, of another kind (the hosts tell the budget errors apart).
    pub fn with_kind(mut self, kind: RecipeErrorKind) -> Self {
        self.kind = kind;
        self
    }
}

impl fmt::Display for RecipeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file.display())?;
        if let Some(line) = self.line {
            write!(f, ":{line}")?;
            if let Some(col) = self.column {
                write!(f, ":{col}")?;
            }
        }
        write!(f, ": {}", self.message)
    }
}

impl std::error::Error for RecipeError {}

/// Solver settings a recipe asked for with `solver(...)`; `None` leaves the session's choice.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RecipeSolverOptions {
    pub mode: Option<SolverMode>,
    pub iterations: Option<usize>,
    pub tolerance: Option<f64>,
    pub damping: Option<f64>,
    pub budget_us: Option<u64>,
    /// `lock(joint)` / `unlock(joint)`: (joint index, locked), one entry per joint, in call order.
    pub locks: Vec<(usize, bool)>,
    /// What `prior(options)` asked for (the session uses it when it has a prior).
    pub prior: Option<crate::prior::PriorRequest>,
}

/// What a recipe asked for with `calibrate(options)` (see docs/calibration.md): calibrate marker
/// offsets (and segment scales) before the first solved frame, from frames `first..=last` of the
/// calibration trial (`primo run --calibration FILE`, else `recording`, else the trial itself).
#[derive(Debug, Clone, PartialEq)]
pub struct RecipeCalibration {
    /// A calibration trial, relative to the recipe's folder (the command line's wins).
    pub recording: Option<String>,
    /// First and last frame, 0-based, inclusive; `None`: every frame of a separate calibration
    /// trial, or the first second of the trial itself.
    pub frames: Option<(usize, usize)>,
    pub scale: bool,
    pub offsets: bool,
    pub rounds: Option<usize>,
}

impl Default for RecipeCalibration {
    fn default() -> Self {
        RecipeCalibration { recording: None, frames: None, scale: false, offsets: true, rounds: None }
    }
}

/// Sandbox budgets. Each callback (and the top level at load) gets the full operation or instruction
/// budget again.
///
/// The operation and instruction counts are the limits of offline runs: they stop a loop after the
/// same amount of work on any machine, so a recording gives the same result however loaded the
/// machine is. A time budget ([`Limits::callback_time_budget`]) would not, so it is off by default
/// and meant for online sessions, which must keep up with their frame rate.
///
/// ```
/// let l = primo::script::Limits::default();
/// assert_eq!(l.rhai_operations, 1_000_000);
/// assert_eq!(l.lua_memory_bytes, 64 << 20);
/// assert_eq!(l.callback_time_budget, None); // offline runs stay independent of the machine's load
/// assert_eq!(l.suspend_after_overruns, 3);
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct Limits {
    /// Rhai operations per callback.
    pub rhai_operations: u64,
    /// Lua VM instructions per callback.
    pub lua_instructions: u64,
    /// Instructions between two runs of the hook that enforces `lua_instructions` and the time
    /// budget: a hook on every instruction would slow every callback, so a callback may overshoot
    /// either limit by up to this many instructions.
    pub lua_hook_interval: u32,
    /// Memory of the whole Lua state.
    pub lua_memory_bytes: usize,
    /// Nested function calls (Rhai; Lua's own stack limit applies there).
    pub max_call_levels: usize,
    /// Longest string (Rhai; Lua strings count against the memory limit).
    pub max_string_bytes: usize,
    /// Largest array and map (Rhai). Rhai measures a container on every change, so filling one costs
    /// the square of its size: 10 000 keeps a hostile filling loop well under a second.
    pub max_array_len: usize,
    pub max_map_len: usize,
    /// Deepest expression nesting when parsing (Rhai).
    pub max_expr_depth: usize,
    /// Files a recipe may import.
    pub max_imports: usize,
    /// Wall-clock time per callback run (not the top level: a load may legitimately take longer
    /// than a frame); `None`: none. Checked every 256 operations (Rhai) and by the instruction
    /// hook (Lua, once per [`Limits::lua_hook_interval`]), so a run may overshoot it by the work
    /// between two checks. Online sessions tie it to the frame period ([`Recipe::set_callback_time_budget`]);
    /// offline runs leave it off (see above).
    pub callback_time_budget: Option<Duration>,
    /// A callback that runs out of its budget (operations, instructions or time) on this many frames
    /// in a row is suspended until the recipe is reloaded; 0: never. A recipe's work varies little
    /// from frame to frame, so a callback that ran out three times in a row is looping, not having
    /// one heavy frame, and a time budget missed once because the machine was busy is forgiven; the
    /// loop then costs a few budgets once instead of one on every frame.
    pub suspend_after_overruns: u32,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            rhai_operations: 1_000_000,
            lua_instructions: 20_000_000,
            lua_hook_interval: 1000,
            lua_memory_bytes: 64 << 20,
            max_call_levels: 48,
            max_string_bytes: 1 << 20,
            max_array_len: 10_000,
            max_map_len: 10_000,
            max_expr_depth: 64,
            max_imports: 64,
            callback_time_budget: None,
            suspend_after_overruns: 3,
        }
    }
}

enum Backend {
    Rhai(Box<rhai_host::RhaiRecipe>),
    Lua(Box<lua_host::LuaRecipe>),
}

impl Backend {
    fn on_frame(&mut self) -> Result<(), RecipeError> {
        match self {
            Backend::Rhai(r) => r.on_frame(),
            Backend::Lua(l) => l.on_frame(),
        }
    }
    fn on_event(&mut self, event: &SensorEvent) -> Result<(), RecipeError> {
        match self {
            Backend::Rhai(r) => r.on_event(event),
            Backend::Lua(l) => l.on_event(event),
        }
    }
    fn set_time_budget(&mut self, budget: Option<Duration>) {
        match self {
            Backend::Rhai(r) => r.set_time_budget(budget),
            Backend::Lua(l) => l.set_time_budget(budget),
        }
    }
}

/// A loaded recipe: its interpreter, its constraints (not yet in any [`TaskSet`] until
/// [`Recipe::install`]) and what it declared.
pub struct Recipe {
    path: PathBuf,
    language: Language,
    host: SharedHost,
    backend: Backend,
    solver_options: RecipeSolverOptions,
    files: Vec<PathBuf>,
    devices: Vec<String>,
    aliases: Vec<(String, String)>,
    calibration: Option<RecipeCalibration>,
    filters: crate::filter::FilterConfig,
    installed: bool,
    /// Budget overruns in a row per callback, and the callbacks suspended for them.
    overruns: budget::Overruns,
    /// What a reload needs to load the recipe again the same way.
    pub(crate) search_dirs: Vec<PathBuf>,
    pub(crate) limits: Limits,
}

impl fmt::Debug for Recipe {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Recipe").field("path", &self.path).field("language", &self.language).finish_non_exhaustive()
    }
}

impl Recipe {
    /// Loads and runs the top level in a fresh sandboxed interpreter; the constraints it creates are
    /// not yet in any [`TaskSet`]. `search_dirs` are the folders imports may also come from (the
    /// project's `scripts/`); the recipe's own folder is always allowed.
    pub fn load(path: &Path, skeleton: &Skeleton, search_dirs: &[PathBuf]) -> Result<Recipe, RecipeError> {
        Self::load_with_limits(path, skeleton, search_dirs, &Limits::default())
    }

    pub fn load_with_limits(
        path: &Path,
        skeleton: &Skeleton,
        search_dirs: &[PathBuf],
        limits: &Limits,
    ) -> Result<Recipe, RecipeError> {
        let language = Language::from_path(path)
            .ok_or_else(|| RecipeError::new(path, None, None, "a recipe must be a .rhai or a .lua file"))?;
        let source = std::fs::read_to_string(path)
            .map_err(|e| RecipeError::new(path, None, None, format!("cannot read the recipe: {e}")))?;
        Self::load_str_with_limits(&source, language, path, skeleton, search_dirs, limits)
    }

    /// Like [`Recipe::load`] from a string; `path_for_errors` names it in errors and decides the
    /// recipe's folder for imports.
    pub fn load_str(
        source: &str,
        language: Language,
        path_for_errors: &Path,
        skeleton: &Skeleton,
        search_dirs: &[PathBuf],
    ) -> Result<Recipe, RecipeError> {
        Self::load_str_with_limits(source, language, path_for_errors, skeleton, search_dirs, &Limits::default())
    }

    pub fn load_str_with_limits(
        source: &str,
        language: Language,
        path_for_errors: &Path,
        skeleton: &Skeleton,
        search_dirs: &[PathBuf],
        limits: &Limits,
    ) -> Result<Recipe, RecipeError> {
        let path = path_for_errors.to_path_buf();
        let file = path.canonicalize().unwrap_or_else(|_| path.clone());
        let host: SharedHost = Arc::new(Mutex::new(Host::new(skeleton, file)));
        let policy = ImportPolicy::new(&path, search_dirs);
        let backend = match language {
            Language::Rhai => {
                Backend::Rhai(Box::new(rhai_host::RhaiRecipe::load(source, &path, host.clone(), policy, limits)?))
            }
            Language::Lua => {
                Backend::Lua(Box::new(lua_host::LuaRecipe::load(source, &path, host.clone(), policy, limits)?))
            }
        };
        {
            let mut h = lock(&host);
            h.commit(None);
        }
        let mut recipe = Recipe {
            path,
            language,
            host,
            backend,
            solver_options: RecipeSolverOptions::default(),
            files: Vec::new(),
            devices: Vec::new(),
            aliases: Vec::new(),
            calibration: None,
            filters: crate::filter::FilterConfig::default(),
            installed: false,
            overruns: budget::Overruns::default(),
            search_dirs: search_dirs.to_vec(),
            limits: limits.clone(),
        };
        recipe.sync();
        Ok(recipe)
    }

    /// Copies what the script declared out of the host (after the top level and every frame).
    fn sync(&mut self) {
        let mut h = lock(&self.host);
        if self.solver_options != h.declared.solver {
            self.solver_options = h.declared.solver.clone();
        }
        if h.files_changed {
            self.files.clone_from(&h.files);
            h.files_changed = false;
        }
        if self.devices != h.declared.devices {
            self.devices.clone_from(&h.declared.devices);
        }
        if self.aliases != h.frame.aliases() {
            self.aliases = h.frame.aliases().to_vec();
        }
        if self.calibration != h.declared.calibration {
            self.calibration.clone_from(&h.declared.calibration);
        }
        if self.filters != h.declared.filters {
            self.filters.clone_from(&h.declared.filters);
        }
    }

    /// Replaces the content of `tasks` with this recipe's constraints (at start and on hot reload; the
    /// posture is the caller's and is kept). Constraints bound to sensors wait for the first frame.
    pub fn install(&mut self, tasks: &mut TaskSet, _skeleton: &Skeleton) {
        lock(&self.host).install(tasks);
        self.installed = true;
    }

    /// One frame: sensor validity callbacks (`on_sensor_lost` / `on_sensor_found`), then `on_frame`,
    /// then the queued commands are applied to `tasks` and the sensor-bound goals updated (missing
    /// sample: `goal_missing`, so the constraint ramps out, and counted). On a script error or an
    /// exceeded budget the frame's commands are dropped, the goals keep their last values (bindings
    /// are still applied) and the error is returned. A recipe never installed is installed first.
    ///
    /// A callback that ran out of budget on [`Limits::suspend_after_overruns`] frames in a row is not
    /// called any more until the recipe is reloaded ([`Recipe::suspended_callbacks`]); the frame
    /// that suspends it returns a [`RecipeErrorKind::Suspended`] error instead of the budget error,
    /// and later frames return no error for it.
    pub fn on_frame(
        &mut self,
        frame: &SensorFrame,
        tasks: &mut TaskSet,
        skeleton: &Skeleton,
    ) -> Result<(), RecipeError> {
        if !self.installed {
            self.install(tasks, skeleton);
        }
        let events = lock(&self.host).begin_frame(frame);
        let mut result = Ok(());
        for event in &events {
            let callback = Callback::of_event(event);
            if self.overruns.is_suspended(callback) {
                continue;
            }
            result = self.backend.on_event(event);
            self.overruns.record(callback, &result);
            if result.is_err() {
                break;
            }
        }
        if result.is_ok() && !self.overruns.is_suspended(Callback::OnFrame) {
            result = self.backend.on_frame();
            self.overruns.record(Callback::OnFrame, &result);
        }
        self.overruns.end_frame(&self.limits, &mut result);
        {
            let mut h = lock(&self.host);
            match result {
                Ok(()) => h.commit(Some(tasks)),
                Err(_) => h.rollback(),
            }
            h.apply_bindings(tasks);
        }
        self.sync();
        result
    }

    /// Callbacks suspended for running out of budget on too many frames in a row, in the order they
    /// were suspended (empty: none). Only a reload (a new `Recipe`) resumes them.
    pub fn suspended_callbacks(&self) -> &[Callback] {
        self.overruns.suspended()
    }
    /// Sets [`Limits::callback_time_budget`] for the next callback runs (and the reloads of a
    /// [`LiveRecipe`], which take this recipe's limits).
    pub fn set_callback_time_budget(&mut self, budget: Option<Duration>) {
        self.limits.callback_time_budget = budget;
        self.backend.set_time_budget(budget);
    }
    /// The budgets this recipe runs under.
    pub fn limits(&self) -> &Limits {
        &self.limits
    }
    /// Sensor filters from `filter(...)` calls (empty: none).
    pub fn filters(&self) -> &crate::filter::FilterConfig {
        &self.filters
    }
    /// Solver settings from `solver(...)` calls.
    pub fn solver_options(&self) -> &RecipeSolverOptions {
        &self.solver_options
    }
    /// The recipe and every file it imported (what a watcher must watch).
    pub fn files(&self) -> &[PathBuf] {
        &self.files
    }
    pub fn path(&self) -> &Path {
        &self.path
    }
    pub fn language(&self) -> Language {
        self.language
    }
    /// Names of the live named constraints, in creation order.
    pub fn constraint_names(&self) -> Vec<String> {
        lock(&self.host).registry.constraint_names()
    }
    /// The session's task of a named constraint (after `install`).
    pub fn task_handle(&self, name: &str) -> Option<TaskHandle> {
        let h = lock(&self.host);
        let id = h.registry.constraint(&value::Args {
            func: "task_handle",
            names: &["name"],
            values: &[value::Value::Str(name.into())],
        });
        match id {
            Ok(value::Value::Handle(id)) => h.registry.task_handle(id),
            _ => None,
        }
    }
    /// The constraints by priority level, for `primo check`. With an installed recipe, `tasks` gives
    /// the current values; before `install` the recipe's own copy is described.
    pub fn describe(&self, tasks: &TaskSet, _skeleton: &Skeleton) -> String {
        let h = lock(&self.host);
        let mut out = format!("recipe {} ({})\n", self.path.display(), self.language);
        let s = &self.solver_options;
        let mut solver = Vec::new();
        if let Some(m) = s.mode {
            solver.push(format!("mode {m:?}"));
        }
        if let Some(i) = s.iterations {
            solver.push(format!("iterations {i}"));
        }
        if let Some(t) = s.tolerance {
            solver.push(format!("tolerance {t}"));
        }
        if let Some(d) = s.damping {
            solver.push(format!("damping {d}"));
        }
        if let Some(b) = s.budget_us {
            solver.push(format!("budget {b} us"));
        }
        if !solver.is_empty() {
            out.push_str(&format!("solver: {}\n", solver.join(", ")));
        }
        if !self.filters.is_empty() {
            out.push_str(&format!("filters: {}\n", self.filters.describe()));
        }
        out.push_str(&h.describe(if self.installed { Some(tasks) } else { None }));
        if !self.devices.is_empty() {
            out.push_str(&format!("devices: {}\n", self.devices.join(", ")));
        }
        for (alias, sensor) in &self.aliases {
            out.push_str(&format!("sensor alias: {alias} -> {sensor}\n"));
        }
        if self.files.len() > 1 {
            let imports: Vec<String> = self.files[1..].iter().map(|f| f.display().to_string()).collect();
            out.push_str(&format!("imports: {}\n", imports.join(", ")));
        }
        out
    }
    /// Per sensor-bound constraint: how many frames its sensor was missing.
    pub fn missing_frames(&self) -> Vec<MissingCount> {
        lock(&self.host).registry.missing_frames()
    }
    /// Devices declared with `device(uri)`.
    pub fn declared_devices(&self) -> &[String] {
        &self.devices
    }
    /// What `calibrate(options)` asked for, if the recipe called it.
    pub fn calibration_request(&self) -> Option<&RecipeCalibration> {
        self.calibration.as_ref()
    }
    /// (session task, sensor) of every constraint whose goal follows a sensor, after `install`.
    pub fn sensor_bindings(&self) -> Vec<(TaskHandle, String)> {
        lock(&self.host).registry.sensor_bindings()
    }
    /// Aliases declared with `sensor_alias(alias, sensor)`: (alias, sensor).
    pub fn sensor_aliases(&self) -> &[(String, String)] {
        &self.aliases
    }
    /// Lines from `log(...)` and `print(...)` since the last call.
    pub fn take_logs(&mut self) -> Vec<String> {
        lock(&self.host).outbox.take_logs()
    }
    /// Messages queued by `osc_send` since the last call.
    pub fn take_osc(&mut self) -> Vec<OscOutgoing> {
        lock(&self.host).outbox.take_osc()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_display_has_the_known_parts() {
        let e = RecipeError::new(Path::new("a.rhai"), Some(3), Some(7), "boom");
        assert_eq!(e.to_string(), "a.rhai:3:7: boom");
        let e = RecipeError::new(Path::new("a.lua"), Some(3), None, "boom");
        assert_eq!(e.to_string(), "a.lua:3: boom");
        let e = RecipeError::new(Path::new("a.lua"), None, None, "boom");
        assert_eq!(e.to_string(), "a.lua: boom");
    }

    #[test]
    fn recipes_can_move_between_threads() {
        fn is_send<T: Send>() {}
        is_send::<Recipe>();
        is_send::<LiveRecipe>();
    }

    #[test]
    fn language_from_extension() {
        assert_eq!(Language::from_path(Path::new("x/clarinet.RHAI")), Some(Language::Rhai));
        assert_eq!(Language::from_path(Path::new("x/clarinet.lua")), Some(Language::Lua));
        assert_eq!(Language::from_path(Path::new("x/clarinet.txt")), None);
    }

    #[test]
    fn import_policy_refuses_escapes() {
        let dir = std::env::temp_dir().join(format!("primo-policy-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("lib")).unwrap();
        std::fs::write(dir.join("lib/x.rhai"), "").unwrap();
        let policy = ImportPolicy::new(&dir.join("recipe.rhai"), &[]);
        assert!(policy.resolve("lib/x", "rhai").is_ok());
        assert!(policy.resolve("lib/x.rhai", "rhai").is_ok());
        assert!(policy.resolve("../x", "rhai").unwrap_err().contains("refused"));
        assert!(policy.resolve("/etc/passwd", "rhai").unwrap_err().contains("refused"));
        assert!(policy.resolve("lib/missing", "rhai").unwrap_err().contains("not found"));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
