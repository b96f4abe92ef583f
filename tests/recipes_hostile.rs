//! Hostile recipes, in Rhai and in Lua: reading files, running programs, endless loops, memory
//! exhaustion, deep recursion, huge strings, stale and forged handles, wrong argument types and
//! non-finite goals. Each must end in a clear error that names the file and the line, within a
//! bounded time, and the session must survive it: the next frame with good code works, and the
//! solver keeps solving with the last good goals.
//!
//! Contents:
//! - helpers: a small skeleton, frames, and [`survive`], which runs hostile code in frame 1 of a
//!   recipe whose other frames are good;
//! - file and process access; the Lua globals that must be absent; `load` and `require`;
//! - budgets: loops (also inside coroutines and `pcall`), memory, recursion, strings, patterns;
//! - handles, argument types and goals;
//! - errors at load time.

use glam::DVec3;
use primo::frame::SensorFrame;
use primo::kinematics::{forward_kinematics, FkBuffer};
use primo::recordings::Sample;
use primo::script::{Language, Recipe, RecipeError};
use primo::skeleton::Skeleton;
use primo::solver::{Solver, SolverParams};
use primo::tasks::{TaskKind, TaskSet};
use primo::Posture;
use std::path::{Path, PathBuf};
use std::sync::Arc;

const RHAI: Language = Language::Rhai;
const LUA: Language = Language::Lua;

// ----- helpers ---------------------------------------------------------------------------------

#[path = "common/arm.rs"]
mod arm;

/// A free-floating trunk with a left arm (H-Anim names).
fn skeleton() -> Skeleton {
    arm::trunk_and_left_arm()
}

fn recipe_path(lang: Language) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scripts").join(format!("hostile.{}", lang.extension()))
}

fn scripts_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scripts")
}

/// The left hand's sensor, moving a little every frame, within reach.
fn sensor_at(i: u64) -> DVec3 {
    DVec3::new(-0.3, 0.2 + 0.01 * i as f64, 0.2)
}

fn frames(n: u64) -> Vec<SensorFrame> {
    let names: Arc<[String]> = vec!["LHAND".to_string()].into();
    (0..n)
        .map(|i| SensorFrame {
            index: i,
            time_s: i as f64 * 0.01,
            names: names.clone(),
            samples: vec![Sample::at(sensor_at(i))],
        })
        .collect()
}

fn hand(skel: &Skeleton, posture: &Posture) -> DVec3 {
    let mut fk = FkBuffer::new(skel);
    forward_kinematics(skel, posture, &mut fk);
    fk.joint_position(skel.joint_index("l_wrist").unwrap())
}

fn goal_of(recipe: &Recipe, tasks: &TaskSet, name: &str) -> DVec3 {
    match tasks.get(recipe.task_handle(name).expect("constraint")).map(|t| &t.kind) {
        Some(TaskKind::Position { goal_m, .. }) => *goal_m,
        other => panic!("{other:?}"),
    }
}

/// The line where the hostile snippet starts in the recipes [`survive`] builds.
const SNIPPET_LINE: usize = 5;
/// The line of `on_frame` in those recipes: Rhai reports the operation budget, the call depth and
/// the size limits without a position, and primo then names the callback that was running.
const ON_FRAME_LINE: usize = 3;

fn survive_rhai_limit(snippet: &str) -> RecipeError {
    survive_at(RHAI, snippet, ON_FRAME_LINE)
}

fn recipe_with(lang: Language, snippet: &str) -> String {
    match lang {
        Language::Rhai => format!(
            "position(\"l_wrist\", #{{ name: \"lhand\" }});\n\
             fn deep(n) {{ deep(n + 1) }}\n\
             fn on_frame(frame) {{\n\
             \x20   if frame.index == 1 {{\n\
             {snippet}\n\
             \x20   }}\n\
             \x20   set_goal(constraint(\"lhand\"), frame.sensor(\"LHAND\"));\n\
             }}\n"
        ),
        Language::Lua => format!(
            "primo.position(\"l_wrist\", {{ name = \"lhand\" }})\n\
             local function deep(n) return 1 + deep(n + 1) end\n\
             function on_frame(frame)\n\
             \x20 if frame.index == 1 then\n\
             {snippet}\n\
             \x20 end\n\
             \x20 primo.set_goal(primo.constraint(\"lhand\"), frame.sensor(\"LHAND\"))\n\
             end\n"
        ),
    }
}

/// Runs frames 0..4 of a recipe whose frame 1 runs `snippet`. Checks that frame 1 fails in bounded
/// time with an error naming the recipe file and `line` (1 is the snippet's first line; `Some(2)`
/// style absolute lines are given by [`survive_at`]), that the goal stays at frame 0's value
/// through the failed frame and the solver holds it, and that frames 2 and 3 work again. Returns
/// the error.
fn survive(lang: Language, snippet: &str) -> RecipeError {
    survive_at(lang, snippet, SNIPPET_LINE)
}

fn survive_at(lang: Language, snippet: &str, line: usize) -> RecipeError {
    let skel = skeleton();
    let source = recipe_with(lang, snippet);
    let path = recipe_path(lang);
    let mut recipe = Recipe::load_str(&source, lang, &path, &skel, &[scripts_dir()])
        .unwrap_or_else(|e| panic!("{lang}: the recipe must load: {e}\n{source}"));
    let mut tasks = TaskSet::new();
    recipe.install(&mut tasks, &skel);
    let mut posture = Posture::rest(&skel);
    let mut solver = Solver::new();
    let params = SolverParams { max_iterations: 100, ..SolverParams::default() };
    let mut error = None;
    for (i, f) in frames(4).iter().enumerate() {
        // (stopped by the operation or instruction count, which is deterministic; how long that takes
        // is the callbacks bench's business, not a test's)
        let result = recipe.on_frame(f, &mut tasks, &skel);
        tasks.advance_ramps(0.01);
        let report = solver.solve(&skel, &mut tasks, &mut posture, &params);
        assert!(posture.is_finite(), "{lang}: frame {i}: non-finite posture ({:?})", report.status);
        match (i, result) {
            (1, Err(e)) => {
                assert_eq!(e.file, path, "{lang}: {e}");
                assert_eq!(e.line, Some(line), "{lang}: {e}");
                // The failed frame changed nothing: the goal is still frame 0's, and it is solved.
                assert_eq!(goal_of(&recipe, &tasks, "lhand"), sensor_at(0), "{lang}");
                assert!(hand(&skel, &posture).distance(sensor_at(0)) < 1e-3, "{lang}: {:?}", report.status);
                error = Some(e);
            }
            (1, Ok(())) => panic!("{lang}: the hostile frame did not fail:\n{source}"),
            (_, Err(e)) => panic!("{lang}: frame {i} failed: {e}"),
            (_, Ok(())) => {
                assert_eq!(goal_of(&recipe, &tasks, "lhand"), sensor_at(i as u64), "{lang}");
                assert!(hand(&skel, &posture).distance(sensor_at(i as u64)) < 1e-3, "{lang}: {:?}", report.status);
            }
        }
    }
    error.unwrap()
}

fn contains(e: &RecipeError, needle: &str) {
    assert!(e.message.contains(needle), "expected '{needle}' in: {e}");
}

fn load_err(lang: Language, source: &str) -> RecipeError {
    let r = Recipe::load_str(source, lang, &recipe_path(lang), &skeleton(), &[scripts_dir()]);
    let e = r.expect_err("the recipe must not load");
    assert_eq!(e.file, recipe_path(lang), "{e}");
    e
}

// ----- goal expressions -------------------------------------------------------------------------

#[test]
fn goal_expressions_cannot_grow_without_end() {
    // Compiling, printing and dropping an expression recurse over it: a chain nested in a loop, or
    // one doubled by sharing, must be refused where it is built, not overflow the stack later.
    let cases = [
        (
            "let e = sensor(\"LHAND\");\nfor i in 0..1000 { e = e + sensor(\"LHAND\"); }",
            "local e = primo.sensor(\"LHAND\")\nfor i = 1, 1000 do e = e + primo.sensor(\"LHAND\") end",
            "nests more than 256 operations deep",
        ),
        (
            "let e = sensor(\"LHAND\");\nfor i in 0..64 { e = e + e; }",
            "local e = primo.sensor(\"LHAND\")\nfor i = 1, 64 do e = e + e end",
            "more than 20000 operations written out",
        ),
    ];
    for (rhai, lua, needle) in cases {
        for (lang, src) in [(Language::Rhai, rhai), (Language::Lua, lua)] {
            let e = load_err(lang, src);
            contains(&e, needle);
            assert_eq!(e.line, Some(2), "{lang}: {e}");
        }
    }
}

// ----- files and programs ----------------------------------------------------------------------

#[test]
fn reading_files_is_impossible() {
    contains(&survive(RHAI, r#"let text = read_file("/etc/passwd");"#), "unknown function read_file");
    contains(&survive(RHAI, r#"let f = open("/etc/passwd");"#), "unknown function open");
    // (An import whose module is never used is optimised away by Rhai: nothing is read then either.)
    contains(&survive(RHAI, "import \"../../../../etc/passwd\" as p;\nlet x = p::root;"), "refused");
    contains(&survive(RHAI, "import \"/etc/passwd\" as p;\nlet x = p::root;"), "refused");
    contains(&survive(LUA, r#"local f = io.open("/etc/passwd")"#), "global 'io'");
    contains(&survive(LUA, r#"local f = loadfile("/etc/passwd")"#), "global 'loadfile'");
    contains(&survive(LUA, r#"dofile("/etc/passwd")"#), "global 'dofile'");
    contains(&survive(LUA, r#"require("../../../../etc/passwd")"#), "refused");
    contains(&survive(LUA, r#"require("/etc/passwd")"#), "refused");
    contains(&survive(LUA, r#"local lib = package.loadlib("libc.so.6", "system")"#), "global 'package'");
}

#[test]
fn running_programs_is_impossible() {
    contains(&survive(RHAI, r#"system("rm -rf /");"#), "unknown function system");
    contains(&survive(RHAI, r#"exec("sh");"#), "unknown function exec");
    contains(&survive(LUA, r#"os.execute("rm -rf /")"#), "global 'os'");
    contains(&survive(LUA, r#"local p = io.popen("sh")"#), "global 'io'");
}

#[test]
fn lua_has_only_the_safe_libraries() {
    let source = r#"
        primo.log(io, os, debug, package, dofile, loadfile, collectgarbage, loadstring)
        primo.log(type(string), type(table), type(math), type(utf8), type(coroutine), type(primo))
        -- Text chunks load, in their own environment if asked.
        local f = load("return 1 + 1")
        local g = load("return io", "chunk", "t", {})
        primo.log(f(), g())
    "#;
    let mut recipe = Recipe::load_str(source, LUA, &recipe_path(LUA), &skeleton(), &[]).unwrap();
    assert_eq!(
        recipe.take_logs(),
        vec!["() () () () () () () ()", "table table table table table table", "2 ()"],
        "nil prints as ()"
    );
}

#[test]
fn lua_refuses_binary_chunks() {
    let e = survive(LUA, r#"local f = load(string.dump(function() return 1 end))"#);
    contains(&e, "binary chunks are not allowed");
    let e = survive(LUA, r#"local f = load("return 1", "x", "b")"#);
    contains(&e, "binary chunks are not allowed");
}

#[test]
fn rhai_has_no_eval() {
    let e = load_err(RHAI, "let x = 1;\nlet y = eval(\"x + 1\");");
    assert_eq!(e.line, Some(2), "{e}");
    contains(&e, "syntax error");
}

// ----- budgets ---------------------------------------------------------------------------------

#[test]
fn endless_loops_are_stopped() {
    contains(&survive_rhai_limit("loop { }"), "operation budget exceeded");
    contains(&survive_rhai_limit("let i = 0;\nwhile true { i += 1; }"), "operation budget exceeded");
    contains(&survive(LUA, "while true do end"), "instruction budget exceeded");
    contains(&survive(LUA, "repeat local x = 1 until false"), "instruction budget exceeded");
}

#[test]
fn lua_cannot_hide_a_loop_in_a_coroutine_or_catch_its_budget() {
    contains(&survive(LUA, "coroutine.wrap(function() while true do end end)()"), "instruction budget exceeded");
    contains(&survive(LUA, "while true do pcall(function() while true do end end) end"), "instruction budget exceeded");
    contains(
        &survive(LUA, "while true do coroutine.resume(coroutine.create(function() while true do end end)) end"),
        "instruction budget exceeded",
    );
    contains(
        &survive(LUA, "while true do xpcall(function() while true do end end, function(e) return e end) end"),
        "instruction budget exceeded",
    );
    contains(&survive(LUA, "setmetatable({}, { __gc = function() while true do end end })"), "__gc");
}

#[test]
fn endless_loop_at_load_is_stopped() {
    contains(&load_err(RHAI, "let x = 0;\nloop { x += 1; }"), "operation budget exceeded");
    contains(&load_err(LUA, "local x = 0\nwhile true do x = x + 1 end"), "instruction budget exceeded");
}

#[test]
fn memory_exhaustion_is_stopped() {
    contains(&survive_rhai_limit(r#"let s = "x"; loop { s += s; }"#), "exceeds the recipe limit");
    contains(&survive_rhai_limit("let a = []; loop { a.push(a.len()); }"), "exceeds the recipe limit");
    // Rhai does not measure a map on index assignment; the operation budget stops it.
    let e = survive_rhai_limit("let m = #{}; let i = 0; loop { m[`k${i}`] = i; i += 1; }");
    assert!(e.message.contains("exceeds the recipe limit") || e.message.contains("operation budget"), "{e}");
    contains(
        &survive_at(
            LUA,
            "local t, i = {}, 0\nwhile true do i = i + 1; t[i] = string.rep('x', 1024) .. i end",
            SNIPPET_LINE + 1,
        ),
        "out of memory",
    );
    let e = survive_lua_memory("local s = 'x'\nwhile true do s = s .. s end");
    contains(&e, "out of memory");
}

/// Doubling a string reaches the limit in a few instructions, before the instruction hook has seen
/// a line: the error then names the line where `on_frame` starts.
fn survive_lua_memory(snippet: &str) -> RecipeError {
    survive_at(LUA, snippet, 3)
}

#[test]
fn deep_recursion_is_stopped() {
    let e = survive_rhai_limit("deep(0);");
    contains(&e, "too many nested calls");
    let e = survive_at(LUA, "deep(0)", 2);
    assert!(e.message.contains("stack overflow") || e.message.contains("out of memory"), "{e}");
}

#[test]
fn huge_strings_are_refused() {
    contains(&survive_rhai_limit(r#"let s = "".pad(100000000, 'x');"#), "exceeds the recipe limit");
    let e = survive(LUA, r#"local s = string.rep("x", 1 << 40)"#);
    assert!(e.message.contains("too large") || e.message.contains("out of memory"), "{e}");
}

#[test]
fn lua_patterns_that_backtrack_forever_are_refused() {
    let e = survive(LUA, r#"local i = string.find(string.rep("a", 5000), string.rep("a*", 12) .. "b")"#);
    contains(&e, "pattern too complex");
    let e = survive(LUA, r#"local i = (string.rep("a", 5000)):match(string.rep("a-", 12) .. "b")"#);
    contains(&e, "pattern too complex");
}

// ----- handles, arguments, goals ---------------------------------------------------------------

#[test]
fn stale_handles_are_errors() {
    // The removal is rolled back with the failed frame: "lhand" works again in frame 2.
    let e = survive_at(
        RHAI,
        "let h = constraint(\"lhand\");\nremove(h);\nset_goal(h, vec3(0.0, 0.0, 0.0));",
        SNIPPET_LINE + 2,
    );
    contains(&e, "constraint #1 (position(l_wrist)) was removed");
    let e = survive_at(
        LUA,
        "local h = primo.constraint(\"lhand\")\nprimo.remove(h)\nh:set_goal(primo.vec3(0, 0, 0))",
        SNIPPET_LINE + 2,
    );
    contains(&e, "constraint #1 (position(l_wrist)) was removed");
}

#[test]
fn stale_handle_kept_across_frames_is_an_error() {
    let source = r#"
        local extra = primo.position("l_elbow")
        function on_frame(frame)
          if frame.index == 0 then primo.remove(extra) end
          if frame.index == 1 then extra:set_priority(2) end
        end
    "#;
    let skel = skeleton();
    let mut recipe = Recipe::load_str(source, LUA, &recipe_path(LUA), &skel, &[]).unwrap();
    let mut tasks = TaskSet::new();
    recipe.install(&mut tasks, &skel);
    let f = frames(3);
    recipe.on_frame(&f[0], &mut tasks, &skel).unwrap();
    assert!(tasks.is_empty());
    let e = recipe.on_frame(&f[1], &mut tasks, &skel).unwrap_err();
    assert_eq!(e.line, Some(5), "{e}");
    contains(&e, "was removed");
    recipe.on_frame(&f[2], &mut tasks, &skel).unwrap();
}

#[test]
fn forged_handles_are_errors() {
    contains(&survive(RHAI, "set_goal(7, vec3(0.0, 0.0, 0.0));"), "not a constraint handle (got a number)");
    contains(&survive(RHAI, "set_goal(#{ id: 1 }, vec3(0.0, 0.0, 0.0));"), "not a constraint handle (got a map)");
    contains(&survive(RHAI, "activate(\"lhand\");"), "not a constraint handle (got a string)");
    contains(&survive(LUA, "primo.set_goal(1, primo.vec3(0, 0, 0))"), "not a constraint handle (got a number)");
    contains(&survive(LUA, "primo.set_goal({ id = 1 }, primo.vec3(0, 0, 0))"), "not a constraint handle (got a map)");
    // The handle metatable is protected: it cannot be put on another table.
    let e = survive(LUA, "local fake = setmetatable({}, getmetatable(primo.constraint(\"lhand\")))");
    contains(&e, "setmetatable");
    // A handle is known by identity, not by a field: writing one is refused (and `rawset` changes nothing).
    contains(&survive_at(LUA, "local h = primo.constraint(\"lhand\")\nh.id = 3", SNIPPET_LINE + 1), "read-only");
}

#[test]
fn wrong_argument_types_are_errors() {
    contains(&survive(RHAI, "position(42);"), "position: effector must be a string, got a number");
    contains(&survive(LUA, "primo.position(42)"), "position: effector must be a string, got a number");
    contains(&survive(RHAI, "set_priority(constraint(\"lhand\"), \"high\");"), "priority must be an integer level");
    contains(
        &survive(LUA, "primo.set_priority(primo.constraint(\"lhand\"), \"high\")"),
        "priority must be an integer level",
    );
    contains(
        &survive(RHAI, "set_goal(constraint(\"lhand\"), \"up\");"),
        "must be a vec3 or sensor(name), got a string",
    );
    contains(
        &survive(LUA, "primo.set_goal(primo.constraint(\"lhand\"), \"up\")"),
        "must be a vec3 or sensor(name), got a string",
    );
    contains(&survive(RHAI, "position(\"lwrist\");"), "unknown joint 'lwrist' (did you mean 'l_wrist'?)");
    contains(&survive(LUA, "primo.position(\"lwrist\")"), "unknown joint 'lwrist' (did you mean 'l_wrist'?)");
    contains(
        &survive(RHAI, "position(\"l_elbow\", #{ prio: 2 });"),
        "unknown option 'prio' (did you mean 'priority'?)",
    );
    contains(
        &survive(LUA, "primo.position(\"l_elbow\", { prio = 2 })"),
        "unknown option 'prio' (did you mean 'priority'?)",
    );
    contains(&survive(RHAI, "set_priority(constraint(\"lhand\"), 0);"), "priority must be from 1");
    contains(&survive(LUA, "local v = primo.vec3(1, 2, 3) + 4"), "cannot add a vec3 and a number");
    contains(&survive(RHAI, "let v = vec3(1.0, 2.0, 3.0) + 4;"), "unknown function +");
    contains(
        &survive_at(LUA, "local t = {}\nt[1] = t\nprimo.posture({ l_elbow = t }, 0.1)", SNIPPET_LINE + 2),
        "nested more than",
    );
    contains(&survive(LUA, "primo.joint_target(\"l_elbow\", { 1, 2 })"), "has 1 degree(s) of freedom, got 2");
}

#[test]
fn non_finite_goals_are_refused_and_not_applied() {
    let e = survive(RHAI, "set_goal(constraint(\"lhand\"), vec3(0.0 / 0.0, 0.0, 0.0));");
    contains(&e, "not finite");
    let e = survive(LUA, "primo.set_goal(primo.constraint(\"lhand\"), primo.vec3(0/0, 0, 0))");
    contains(&e, "not finite");
    contains(&survive(RHAI, "set_goal(constraint(\"lhand\"), vec3(1.0 / 0.0, 0.0, 0.0));"), "not finite");
    contains(&survive(LUA, "primo.set_goal(primo.constraint(\"lhand\"), primo.vec3(math.huge, 0, 0))"), "not finite");
    contains(&survive(RHAI, "set_weight(constraint(\"lhand\"), 0.0 / 0.0);"), "weight must be a finite number");
    contains(&survive(LUA, "primo.set_weight(primo.constraint(\"lhand\"), 0/0)"), "weight must be a finite number");
    contains(&survive(RHAI, "position(\"l_elbow\", #{ goal: vec3(0.0 / 0.0, 0.0, 0.0) });"), "not finite");
    contains(&survive(LUA, "local q = primo.quat(0, 0, 0, 0)"), "zero quaternion");
}

// ----- load time -------------------------------------------------------------------------------

#[test]
fn errors_at_load_name_the_place() {
    let e = load_err(RHAI, "let a = 1;\nlet b = ;\n");
    assert_eq!((e.line, e.column.is_some()), (Some(2), true), "{e}");
    contains(&e, "syntax error");
    let e = load_err(LUA, "local a = 1\nlocal b = = 2\n");
    assert_eq!(e.line, Some(2), "{e}");
    contains(&e, "syntax error");
    let e = load_err(RHAI, "\n\nposition(\"nope\");");
    assert_eq!(e.line, Some(3), "{e}");
    contains(&e, "unknown joint 'nope'");
    let e = load_err(LUA, "\n\nprimo.position(\"nope\")");
    assert_eq!(e.line, Some(3), "{e}");
    contains(&e, "unknown joint 'nope'");
    let e = load_err(LUA, "on_frame = 5");
    contains(&e, "on_frame must be a function");
    let e = load_err(LUA, "\nlocal function on_frame(frame) end");
    assert_eq!(e.line, Some(2), "{e}");
    contains(&e, "on_frame is local");
    let e = load_err(RHAI, "fn on_frame() { }");
    contains(&e, "on_frame must take 1 parameter");
    // A good recipe still loads after all that.
    Recipe::load_str("position(\"l_wrist\");", RHAI, &recipe_path(RHAI), &skeleton(), &[]).unwrap();
}

#[test]
fn an_error_in_a_library_names_the_library() {
    let dir = std::env::temp_dir().join(format!("primo-hostile-lib-{}", std::process::id()));
    std::fs::create_dir_all(dir.join("lib")).unwrap();
    std::fs::write(dir.join("lib/bad.rhai"), "fn setup() {\n    position(\"nope\");\n}\n").unwrap();
    std::fs::write(
        dir.join("lib/bad.lua"),
        "local M = {}\nfunction M.setup()\n  primo.position(\"nope\")\nend\nreturn M\n",
    )
    .unwrap();
    let skel = skeleton();
    for (lang, src, line) in [
        (RHAI, "import \"lib/bad\" as bad;\nbad::setup();", 2),
        (LUA, "local bad = require(\"lib/bad\")\nbad.setup()", 3),
    ] {
        let e = Recipe::load_str(src, lang, &dir.join(format!("r.{}", lang.extension())), &skel, &[]).unwrap_err();
        let lib = dir.join(format!("lib/bad.{}", lang.extension())).canonicalize().unwrap();
        assert_eq!((e.file.as_path(), e.line), (lib.as_path(), Some(line)), "{lang}: {e}");
        contains(&e, "unknown joint 'nope'");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn import_cycles_are_errors() {
    let dir = std::env::temp_dir().join(format!("primo-hostile-cycle-{}", std::process::id()));
    std::fs::create_dir_all(dir.join("lib")).unwrap();
    std::fs::write(dir.join("lib/a.rhai"), "import \"lib/a\" as a;\n").unwrap();
    std::fs::write(dir.join("lib/a.lua"), "require(\"lib/a\")\n").unwrap();
    let skel = skeleton();
    for (lang, src) in [(RHAI, "import \"lib/a\" as a;"), (LUA, "require(\"lib/a\")")] {
        let e = Recipe::load_str(src, lang, &dir.join(format!("r.{}", lang.extension())), &skel, &[]).unwrap_err();
        assert!(e.message.contains("cycle") || e.message.contains("itself"), "{lang}: {e}");
        assert!(e.line.is_some(), "{lang}: {e}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn symlinks_out_of_the_allowed_folders_are_refused() {
    let dir = std::env::temp_dir().join(format!("primo-hostile-link-{}", std::process::id()));
    let outside = std::env::temp_dir().join(format!("primo-hostile-outside-{}", std::process::id()));
    std::fs::create_dir_all(dir.join("lib")).unwrap();
    std::fs::create_dir_all(&outside).unwrap();
    std::fs::write(outside.join("secret.rhai"), "fn x() { 1 }").unwrap();
    std::fs::write(outside.join("secret.lua"), "return 1").unwrap();
    #[cfg(unix)]
    {
        let _ = std::os::unix::fs::symlink(outside.join("secret.rhai"), dir.join("lib/secret.rhai"));
        let _ = std::os::unix::fs::symlink(outside.join("secret.lua"), dir.join("lib/secret.lua"));
        let skel = skeleton();
        for (lang, src) in [(RHAI, "import \"lib/secret\" as s;"), (LUA, "require(\"lib/secret\")")] {
            let path: &Path = &dir.join(format!("r.{}", lang.extension()));
            let e = Recipe::load_str(src, lang, path, &skel, &[]).unwrap_err();
            contains(&e, "outside the allowed folders");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&outside);
}

#[test]
fn bad_osc_send_calls_are_errors_at_their_line() {
    contains(&survive(RHAI, r#"osc_send("no/slash", 1.0);"#), "the address must start with '/'");
    contains(&survive(LUA, r#"primo.osc_send("/a b", 1.0)"#), "contains ' ', which OSC reserves");
    contains(&survive(RHAI, r#"osc_send("/x", #{ a: 1 });"#), "values must be numbers, strings");
    contains(
        &survive(LUA, "local t = {} for i = 1, 100 do t[i] = i end primo.osc_send(\"/x\", t)"),
        "at most 64 values",
    );
    contains(&survive(RHAI, r#"osc_send("/x", [[1.0]]);"#), "values must be numbers, strings");
}
