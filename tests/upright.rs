//! `upright(joint, opts)`: a setup with no sensor on the torso keeps the pelvis upright, and the
//! constraint leaves the heading alone. Recipes in Rhai and Lua on the default humanoid.

use glam::DVec3;
use primo::kinematics::{forward_kinematics, FkBuffer};
use primo::script::{Language, Recipe};
use primo::solver::{Solver, SolverParams};
use primo::tasks::{TaskKind, TaskSet};
use primo::{Posture, Skeleton};
use std::path::{Path, PathBuf};

fn root_dir() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn humanoid() -> Skeleton {
    primo::skeleton::file::load_skeleton_ron(&root_dir().join("skeletons/humanoid.ron")).expect("humanoid")
}

fn recipe_path(lang: Language) -> PathBuf {
    root_dir().join("scripts").join(match lang {
        Language::Rhai => "upright_test.rhai",
        Language::Lua => "upright_test.lua",
    })
}

/// Loads and installs a recipe, solves one frame from `posture`, returns the tasks and the posture.
fn solve(lang: Language, src: &str, skeleton: &Skeleton, mut posture: Posture) -> (Recipe, TaskSet, Posture) {
    let mut recipe = Recipe::load_str(src, lang, &recipe_path(lang), skeleton, &[root_dir().join("scripts")])
        .unwrap_or_else(|e| panic!("{lang} recipe failed to load: {e}"));
    let mut tasks = TaskSet::new();
    recipe.install(&mut tasks, skeleton);
    let params = SolverParams { max_iterations: 200, ..SolverParams::default() };
    let report = Solver::new().solve(skeleton, &mut tasks, &mut posture, &params);
    assert!(posture.is_finite(), "{lang}: {:?}", report.status);
    (recipe, tasks, posture)
}

/// The pelvis's angle from vertical (radians) and the heading of its forward (+Y) axis about the
/// world up (+Z).
fn pelvis_tilt_and_heading(skeleton: &Skeleton, posture: &Posture) -> (f64, f64) {
    let mut fk = FkBuffer::new(skeleton);
    forward_kinematics(skeleton, posture, &mut fk);
    let r = fk.joint_rotation(0);
    let up = r * DVec3::Z;
    let forward = r * DVec3::Y;
    (up.dot(DVec3::Z).clamp(-1.0, 1.0).acos(), (-forward.x).atan2(forward.y))
}

/// Both feet held, both hands reaching low and forward, no torso sensor: the pelvis leans to reach
/// unless an upright constraint above the hands keeps it vertical (then the spine and the legs do
/// the reaching).
#[test]
fn reaching_without_a_torso_sensor_keeps_the_pelvis_upright() {
    let skeleton = humanoid();
    let reach = |upright_rhai: &str, upright_lua: &str| {
        let rhai = format!(
            r#"
            fix_position("l_ankle", #{{ priority: 1 }});
            fix_position("r_ankle", #{{ priority: 1 }});
            {upright_rhai}
            position("l_wrist", #{{ priority: 3, goal: vec3(-0.15, 0.55, 0.45) }});
            position("r_wrist", #{{ priority: 3, goal: vec3(0.15, 0.55, 0.45) }});
            "#
        );
        let lua = format!(
            r#"
            primo.fix_position("l_ankle", {{ priority = 1 }})
            primo.fix_position("r_ankle", {{ priority = 1 }})
            {upright_lua}
            primo.position("l_wrist", {{ priority = 3, goal = primo.vec3(-0.15, 0.55, 0.45) }})
            primo.position("r_wrist", {{ priority = 3, goal = primo.vec3(0.15, 0.55, 0.45) }})
            "#
        );
        let r = solve(Language::Rhai, &rhai, &skeleton, Posture::rest(&skeleton));
        let l = solve(Language::Lua, &lua, &skeleton, Posture::rest(&skeleton));
        assert_eq!(r.2, l.2, "Rhai and Lua solve the same recipe the same way");
        r
    };
    let (_, _, free) = reach("", "");
    let (free_tilt, _) = pelvis_tilt_and_heading(&skeleton, &free);
    let (recipe, tasks, held) = reach(
        r#"upright("humanoid_root", #{ name: "upright", priority: 2 });"#,
        r#"primo.upright("humanoid_root", { name = "upright", priority = 2 })"#,
    );
    let (held_tilt, _) = pelvis_tilt_and_heading(&skeleton, &held);
    eprintln!(
        "pelvis tilt reaching low: {:.2} deg free, {:.4} deg upright",
        free_tilt.to_degrees(),
        held_tilt.to_degrees()
    );
    assert!(free_tilt > 0.1, "without the constraint the pelvis leans to reach: {free_tilt} rad");
    let task = tasks.get(recipe.task_handle("upright").expect("named constraint")).expect("task");
    assert!(matches!(task.kind, TaskKind::Upright { effector: 0, .. }));
    // Its default axis is the pelvis's up at rest (+Z on the humanoid), and it is met.
    if let TaskKind::Upright { local_axis, .. } = task.kind {
        assert!((local_axis - DVec3::Z).length() < 1e-12, "{local_axis}");
    }
    assert!(held_tilt < task.tolerance * 1.5, "the pelvis tilts {held_tilt} rad with the constraint");
    // The hands still get there, with the spine and the legs.
    let mut fk = FkBuffer::new(&skeleton);
    forward_kinematics(&skeleton, &held, &mut fk);
    let wrist = skeleton.joint_index("l_wrist").expect("joint");
    assert!((fk.joint_position(wrist) - DVec3::new(-0.15, 0.55, 0.45)).length() < 0.01);
}

/// Alone, from a posture turned to a heading of 1 rad and tilted by 0.3 rad, the constraint stands
/// the given axis up and leaves the heading where it was.
#[test]
fn upright_corrects_the_tilt_and_not_the_heading() {
    let skeleton = humanoid();
    let mut start = Posture::rest(&skeleton);
    start.q[3] = 1.0; // Rz: heading
    start.q[4] = 0.3; // Rx: pitch
    let (tilt0, heading0) = pelvis_tilt_and_heading(&skeleton, &start);
    assert!((tilt0 - 0.3).abs() < 1e-12 && (heading0 - 1.0).abs() < 1e-12);
    for (lang, src) in [
        (Language::Rhai, r#"upright("humanoid_root", #{ axis: vec3(0.0, 0.0, 2.0), recruit: ["humanoid_root"] });"#),
        (
            Language::Lua,
            r#"primo.upright("humanoid_root", { axis = primo.vec3(0.0, 0.0, 2.0), recruit = { "humanoid_root" } })"#,
        ),
    ] {
        let (_, _, p) = solve(lang, src, &skeleton, start.clone());
        let (tilt, heading) = pelvis_tilt_and_heading(&skeleton, &p);
        assert!(tilt < 1e-3, "{lang}: tilt {tilt} rad");
        assert!((heading - heading0).abs() < 1e-2, "{lang}: heading moved from {heading0} to {heading}");
    }
    // A segment whose frame is turned at rest: the default axis is the one that points up there.
    let mut fk = FkBuffer::new(&skeleton);
    forward_kinematics(&skeleton, &Posture::rest(&skeleton), &mut fk);
    let wrist = skeleton.joint_index("l_wrist").expect("joint");
    let axis = primo::tasks::upright::default_local_axis(&skeleton, wrist);
    assert!((fk.joint_rotation(wrist) * axis - DVec3::Z).length() < 1e-12);
}

#[test]
fn upright_takes_no_goal_and_checks_its_axis() {
    let skeleton = humanoid();
    for (src, expected) in [
        (r#"upright("humanoid_root", #{ goal: vec3(0.0, 0.0, 1.0) });"#, "does not apply"),
        (r#"let h = upright("humanoid_root"); set_goal(h, vec3(0.0, 0.0, 1.0));"#, "takes no goal"),
        (r#"upright("humanoid_root", #{ axis: vec3(0.0, 0.0, 0.0) });"#, "zero vector"),
        (r#"upright("humanoid_root", #{ axis: 3.0 });"#, "a vec3"),
        (r#"upright("nope");"#, "nope"),
    ] {
        let e = Recipe::load_str(src, Language::Rhai, &recipe_path(Language::Rhai), &skeleton, &[]);
        let message = match e {
            Err(e) => e.to_string(),
            Ok(_) => panic!("{src}: accepted"),
        };
        assert!(message.contains(expected), "{src}: {message}");
    }
}
