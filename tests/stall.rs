//! A recipe cannot stall a session: a callback that runs out of its budget (operations, instructions
//! or wall-clock time) on several frames in a row is suspended until the recipe is reloaded, in
//! Rhai and in Lua alike.
//!
//! Each test runs the same recipe in both languages: a sensor-bound constraint `lhand` (its goal
//! follows the sensor LHAND without the script) and a computed one, `elbow`, whose goal `on_frame`
//! sets from the frame index unless a condition makes it loop forever first. `on_frame` logs one
//! line per call, which counts the calls. The budgets are small (the default ones would make each
//! overrun take a second in a debug build) except where only the time budget may stop a loop.

use glam::DVec3;
use primo::frame::SensorFrame;
use primo::recordings::Sample;
use primo::script::{Callback, Language, Limits, LiveRecipe, Recipe, RecipeError, RecipeErrorKind, ReloadOutcome};
use primo::skeleton::Skeleton;
use primo::tasks::{TaskKind, TaskSet};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

const LANGUAGES: [Language; 2] = [Language::Rhai, Language::Lua];

#[path = "common/arm.rs"]
mod arm;

/// A free-floating trunk with a left arm (H-Anim names).
fn skeleton() -> Skeleton {
    arm::trunk_and_left_arm()
}

/// Budgets small enough that an overrun takes milliseconds in a debug build.
fn small_budgets() -> Limits {
    Limits { rhai_operations: 20_000, lua_instructions: 200_000, ..Limits::default() }
}

/// The LHAND sensor in frame `i`, in metres.
fn sensor_at(i: u64) -> DVec3 {
    DVec3::new(-0.3, 0.2 + 0.01 * i as f64, 0.2)
}

/// The elbow goal `on_frame` sets in frame `i`, in metres.
fn elbow_goal(i: u64) -> DVec3 {
    DVec3::new(0.1 * i as f64, 0.0, 0.5)
}

fn frame(i: u64, lhand_valid: bool) -> SensorFrame {
    let names: Arc<[String]> = vec!["LHAND".to_string()].into();
    SensorFrame {
        index: i,
        time_s: i as f64 * 0.01,
        names,
        samples: vec![Sample { valid: lhand_valid, ..Sample::at(sensor_at(i)) }],
    }
}

/// The recipe; `on_frame` loops forever when `looping` (an expression of `frame`, the same text in
/// both languages) is true. `on_frame` starts at line 4 in both.
fn source(lang: Language, looping: &str, lost_loops: bool) -> String {
    match lang {
        Language::Rhai => format!(
            "position(\"l_wrist\", #{{ name: \"lhand\", goal: sensor(\"LHAND\") }});\n\
             position(\"l_elbow\", #{{ name: \"elbow\" }});\n\
             fn on_sensor_lost(name) {{ log(\"lost \" + name); {} }}\n\
             fn on_frame(frame) {{\n\
             \x20   log(\"on_frame \" + frame.index);\n\
             \x20   if {looping} {{ loop {{ }} }}\n\
             \x20   set_goal(constraint(\"elbow\"), vec3(0.1 * frame.index.to_float(), 0.0, 0.5));\n\
             }}\n",
            if lost_loops { "loop { }" } else { "" }
        ),
        Language::Lua => format!(
            "primo.position(\"l_wrist\", {{ name = \"lhand\", goal = primo.sensor(\"LHAND\") }})\n\
             primo.position(\"l_elbow\", {{ name = \"elbow\" }})\n\
             function on_sensor_lost(name) print(\"lost \" .. name); {} end\n\
             function on_frame(frame)\n\
             \x20 print(\"on_frame \" .. frame.index)\n\
             \x20 if {looping} then while true do end end\n\
             \x20 primo.set_goal(primo.constraint(\"elbow\"), primo.vec3(0.1 * frame.index, 0.0, 0.5))\n\
             end\n",
            if lost_loops { "while true do end" } else { "" }
        ),
    }
}

const ON_FRAME_LINE: usize = 4;

fn path(lang: Language) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scripts").join(format!("stall.{}", lang.extension()))
}

fn load(lang: Language, source: &str, limits: &Limits) -> Recipe {
    Recipe::load_str_with_limits(source, lang, &path(lang), &skeleton(), &[], limits)
        .unwrap_or_else(|e| panic!("{lang}: the recipe must load: {e}\n{source}"))
}

fn goal_of(recipe: &Recipe, tasks: &TaskSet, name: &str) -> Option<DVec3> {
    match tasks.get(recipe.task_handle(name)?).map(|t| &t.kind) {
        Some(TaskKind::Position { goal_m, .. }) => Some(*goal_m),
        _ => None,
    }
}

/// How many `on_frame` calls the recipe logged since the last call.
fn calls(recipe: &mut Recipe) -> usize {
    recipe.take_logs().iter().filter(|l| l.starts_with("on_frame")).count()
}

/// One frame: the result, and the number of `on_frame` calls it made.
fn step(recipe: &mut Recipe, tasks: &mut TaskSet, f: &SensorFrame) -> (Result<(), RecipeError>, usize) {
    let result = recipe.on_frame(f, tasks, &skeleton());
    (result, calls(recipe))
}

fn assert_suspension_error(lang: Language, e: &RecipeError, callback: &str) {
    assert_eq!(e.kind, RecipeErrorKind::Suspended, "{lang}: {e}");
    let wanted =
        format!("{callback} exceeded its budget on 3 consecutive frames; suspended until the recipe is reloaded");
    assert!(e.message.starts_with(&wanted), "{lang}: {e}");
    assert_eq!(e.file, path(lang), "{lang}: {e}");
    assert!(e.line.is_some(), "{lang}: the suspension names no line: {e}");
}

#[test]
fn an_endless_on_frame_is_called_three_times_then_suspended() {
    for lang in LANGUAGES {
        let limits = small_budgets();
        assert_eq!(limits.suspend_after_overruns, 3);
        let mut recipe = load(lang, &source(lang, "frame.index >= 2", false), &limits);
        let mut tasks = TaskSet::new();
        recipe.install(&mut tasks, &skeleton());
        let mut errors = Vec::new();
        let mut total_calls = 0;
        for i in 0..10 {
            let (result, n) = step(&mut recipe, &mut tasks, &frame(i, true));
            total_calls += n;
            match (i, result) {
                (0 | 1, r) => assert!(r.is_ok(), "{lang}: frame {i}: {r:?}"),
                (2..=4, Err(e)) => errors.push(e),
                (2..=4, Ok(())) => panic!("{lang}: frame {i} did not fail"),
                (_, r) => {
                    assert!(r.is_ok(), "{lang}: frame {i}: a suspended callback must not report again: {r:?}");
                    assert_eq!(n, 0, "{lang}: frame {i}: the suspended on_frame was called");
                }
            }
            // The computed goal keeps frame 1's value; the sensor-bound one follows its sensor.
            let kept = elbow_goal(i.min(1));
            assert_eq!(goal_of(&recipe, &tasks, "elbow"), Some(kept), "{lang}: frame {i}");
            assert_eq!(goal_of(&recipe, &tasks, "lhand"), Some(sensor_at(i)), "{lang}: frame {i}");
        }
        assert_eq!(total_calls, 5, "{lang}: 2 good calls and 3 overruns");
        for e in &errors[..2] {
            assert_eq!(e.kind, RecipeErrorKind::OperationBudget, "{lang}: {e}");
            assert!(e.message.contains("budget exceeded"), "{lang}: {e}");
        }
        assert_suspension_error(lang, &errors[2], "on_frame");
        assert_eq!(recipe.suspended_callbacks(), &[Callback::OnFrame], "{lang}");
    }
}

#[test]
fn a_loop_on_some_frames_only_is_not_suspended() {
    for lang in LANGUAGES {
        // Two overruns in a row, then a good frame, over and over.
        let looping = "frame.index % 3 > 0";
        let mut recipe = load(lang, &source(lang, looping, false), &small_budgets());
        let mut tasks = TaskSet::new();
        let mut total_calls = 0;
        for i in 0..12 {
            let (result, n) = step(&mut recipe, &mut tasks, &frame(i, true));
            total_calls += n;
            if i % 3 == 0 {
                assert!(result.is_ok(), "{lang}: frame {i}: {result:?}");
                assert_eq!(goal_of(&recipe, &tasks, "elbow"), Some(elbow_goal(i)), "{lang}: frame {i}");
            } else {
                let e = result.expect_err("the loop must fail");
                assert_eq!(e.kind, RecipeErrorKind::OperationBudget, "{lang}: frame {i}: {e}");
                assert_eq!(goal_of(&recipe, &tasks, "elbow"), Some(elbow_goal(i - i % 3)), "{lang}: frame {i}");
            }
        }
        assert_eq!(total_calls, 12, "{lang}: on_frame must be called on every frame");
        assert!(recipe.suspended_callbacks().is_empty(), "{lang}");
    }
}

#[test]
fn a_reload_resumes_a_suspended_callback_and_a_failed_one_does_not() {
    for lang in LANGUAGES {
        let dir = std::env::temp_dir().join(format!("primo-stall-{}-{}", std::process::id(), lang.extension()));
        std::fs::create_dir_all(&dir).expect("temporary folder");
        let file = dir.join(format!("recipe.{}", lang.extension()));
        std::fs::write(&file, source(lang, "true", false)).expect("write the recipe");
        let skel = skeleton();
        let recipe = Recipe::load_with_limits(&file, &skel, &[], &small_budgets()).expect("the recipe loads");
        let mut live = LiveRecipe::new(recipe, false).expect("live recipe");
        let mut tasks = TaskSet::new();
        for i in 0..4 {
            let result = live.current_mut().on_frame(&frame(i, true), &mut tasks, &skel);
            assert_eq!(result.is_err(), i < 3, "{lang}: frame {i}: {result:?}");
        }
        assert_eq!(live.suspended_callbacks(), &[Callback::OnFrame], "{lang}");

        // A reload that fails keeps the old recipe, and it stays suspended.
        let broken = match lang {
            Language::Rhai => "fn on_frame(frame) {",
            Language::Lua => "function on_frame(frame)",
        };
        std::fs::write(&file, broken).expect("write the recipe");
        assert!(matches!(live.reload_now(&mut tasks, &skel), ReloadOutcome::Failed(_)), "{lang}");
        assert_eq!(live.suspended_callbacks(), &[Callback::OnFrame], "{lang}");

        // The fixed recipe runs on_frame again, with the same budgets.
        std::fs::write(&file, source(lang, "false", false)).expect("write the recipe");
        assert_eq!(live.reload_now(&mut tasks, &skel), ReloadOutcome::Reloaded(1), "{lang}");
        assert!(live.suspended_callbacks().is_empty(), "{lang}");
        assert_eq!(live.current().limits(), &small_budgets(), "{lang}");
        for i in 4..7 {
            let result = live.current_mut().on_frame(&frame(i, true), &mut tasks, &skel);
            assert!(result.is_ok(), "{lang}: frame {i}: {result:?}");
            assert_eq!(calls(live.current_mut()), 1, "{lang}: frame {i}");
            assert_eq!(goal_of(live.current(), &tasks, "elbow"), Some(elbow_goal(i)), "{lang}: frame {i}");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}

#[test]
fn the_time_budget_stops_a_loop_the_operation_count_would_not() {
    for lang in LANGUAGES {
        // Billions of operations: in these tests only the time budget can end the loop.
        let limits = Limits { rhai_operations: 1 << 40, lua_instructions: 1 << 44, ..Limits::default() };
        let mut recipe = load(lang, &source(lang, "true", false), &limits);
        recipe.set_callback_time_budget(Some(Duration::from_millis(20)));
        assert_eq!(recipe.limits().callback_time_budget, Some(Duration::from_millis(20)));
        let mut tasks = TaskSet::new();
        recipe.install(&mut tasks, &skeleton());
        let unset = goal_of(&recipe, &tasks, "elbow");
        let mut total_calls = 0;
        for i in 0..5 {
            let (result, n) = step(&mut recipe, &mut tasks, &frame(i, true));
            total_calls += n;
            match (i, result) {
                (0 | 1, Err(e)) => {
                    assert_eq!(e.kind, RecipeErrorKind::TimeBudget, "{lang}: {e}");
                    assert!(e.message.contains("time budget exceeded: more than 20 ms in one run"), "{lang}: {e}");
                    assert_eq!(e.file, path(lang), "{lang}: {e}");
                    assert!(e.line.is_some_and(|l| l >= ON_FRAME_LINE), "{lang}: {e}");
                }
                (2, Err(e)) => assert_suspension_error(lang, &e, "on_frame"),
                (3 | 4, r) => assert!(r.is_ok(), "{lang}: frame {i}: {r:?}"),
                (_, r) => panic!("{lang}: frame {i}: {r:?}"),
            }
            assert_eq!(goal_of(&recipe, &tasks, "elbow"), unset, "{lang}: frame {i}: the goal was never set");
            assert_eq!(goal_of(&recipe, &tasks, "lhand"), Some(sensor_at(i)), "{lang}: frame {i}");
        }
        assert_eq!(total_calls, 3, "{lang}");
    }
}

#[test]
fn lua_cannot_catch_its_time_budget() {
    let limits = Limits {
        lua_instructions: 1 << 44,
        callback_time_budget: Some(Duration::from_millis(20)),
        ..Limits::default()
    };
    let source = "function on_frame(frame)\n  while true do pcall(function() while true do end end) end\nend\n";
    let mut recipe = load(Language::Lua, source, &limits);
    let mut tasks = TaskSet::new();
    let e = recipe.on_frame(&frame(0, true), &mut tasks, &skeleton()).expect_err("the loop must be stopped");
    assert_eq!(e.kind, RecipeErrorKind::TimeBudget, "{e}");
    assert_eq!(e.line, Some(2), "{e}");
}

#[test]
fn the_time_budget_of_a_live_recipe_survives_a_reload() {
    for lang in LANGUAGES {
        let dir = std::env::temp_dir().join(format!("primo-stall-time-{}-{}", std::process::id(), lang.extension()));
        std::fs::create_dir_all(&dir).expect("temporary folder");
        let file = dir.join(format!("recipe.{}", lang.extension()));
        std::fs::write(&file, source(lang, "true", false)).expect("write the recipe");
        let skel = skeleton();
        let limits = Limits { rhai_operations: 1 << 40, lua_instructions: 1 << 44, ..Limits::default() };
        let recipe = Recipe::load_with_limits(&file, &skel, &[], &limits).expect("the recipe loads");
        let mut live = LiveRecipe::new(recipe, false).expect("live recipe");
        live.set_callback_time_budget(Some(Duration::from_millis(20)));
        let mut tasks = TaskSet::new();
        assert_eq!(live.reload_now(&mut tasks, &skel), ReloadOutcome::Reloaded(1), "{lang}");
        let e = live.current_mut().on_frame(&frame(0, true), &mut tasks, &skel).expect_err("the loop must stop");
        assert_eq!(e.kind, RecipeErrorKind::TimeBudget, "{lang}: {e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}

#[test]
fn an_endless_on_sensor_lost_is_suspended_after_three_runs() {
    for lang in LANGUAGES {
        let mut recipe = load(lang, &source(lang, "false", true), &small_budgets());
        let mut tasks = TaskSet::new();
        let mut lost_runs = 0;
        for i in 0..10 {
            // LHAND is lost on odd frames and found on even ones.
            let result = recipe.on_frame(&frame(i, i % 2 == 0), &mut tasks, &skeleton());
            let logs = recipe.take_logs();
            lost_runs += logs.iter().filter(|l| l.starts_with("lost LHAND")).count();
            let on_frame_ran = logs.iter().any(|l| l.starts_with("on_frame"));
            match (i, result) {
                (1 | 3, Err(e)) => {
                    assert_eq!(e.kind, RecipeErrorKind::OperationBudget, "{lang}: {e}");
                    assert!(!on_frame_ran, "{lang}: frame {i}: a failed frame runs no more callbacks");
                }
                (5, Err(e)) => assert_suspension_error(lang, &e, "on_sensor_lost"),
                (_, r) => {
                    assert!(r.is_ok(), "{lang}: frame {i}: {r:?}");
                    assert!(on_frame_ran, "{lang}: frame {i}: on_frame must still run");
                }
            }
        }
        assert_eq!(lost_runs, 3, "{lang}");
        assert_eq!(recipe.suspended_callbacks(), &[Callback::OnSensorLost], "{lang}");
    }
}
