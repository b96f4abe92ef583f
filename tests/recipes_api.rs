//! The recipe API, tested from the script languages themselves: every test runs the same recipe
//! written in Rhai and in Lua (side by side), feeds the same sensor frames, solves after every
//! `on_frame`, and checks that both languages give the same postures bit for bit, plus the effect
//! the API promises (priorities, goals followed, ramps, sensor bindings, callbacks, imports).
//!
//! Contents:
//! - helpers: a small H-Anim-named skeleton built in code, frames, a runner;
//! - creation and options; goals from sensors, from expressions and from `on_frame`; named constraints;
//! - ramps; missing sensors; `on_sensor_lost` / `on_sensor_found`;
//! - imports of `scripts/lib/`; solver options; math helpers; declarations; `describe`;
//! - hot reload; the generated editor definitions; the per-frame cost.

use glam::{DQuat, DVec3};
use primo::frame::SensorFrame;
use primo::kinematics::{forward_kinematics, FkBuffer};
use primo::recordings::Sample;
use primo::script::{Language, LiveRecipe, Recipe, RecipeError, ReloadOutcome};
use primo::skeleton::{Dof, JointSpec, Skeleton};
use primo::solver::{Solver, SolverMode, SolverParams};
use primo::tasks::{ComTarget, Recruiting, TaskKind, TaskSet};
use primo::Posture;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

// ----- helpers ---------------------------------------------------------------------------------

/// A 19-joint body with H-Anim names, masses and a free root; rest pose standing, +Z up.
fn skeleton() -> Skeleton {
    let rot3 = || vec![Dof::rot_x(None), Dof::rot_y(None), Dof::rot_z(None)];
    let mut specs = vec![
        JointSpec::root("humanoid_root").with_dofs(Dof::free_root()).with_mass(10.0, DVec3::ZERO),
        JointSpec::child("sacroiliac", "humanoid_root", DVec3::new(0.0, 0.0, 0.1))
            .with_dofs(rot3())
            .with_mass(15.0, DVec3::new(0.0, 0.0, 0.25)),
        JointSpec::child("skullbase", "sacroiliac", DVec3::new(0.0, 0.0, 0.55))
            .with_dofs(vec![Dof::rot_x(Some((-1.0, 1.0))), Dof::rot_z(Some((-1.2, 1.2)))])
            .with_mass(5.0, DVec3::new(0.0, 0.0, 0.1)),
    ];
    for (side, x) in [("l", -1.0), ("r", 1.0)] {
        let n = |s: &str| format!("{side}_{s}");
        specs.push(
            JointSpec::child(&n("shoulder"), "sacroiliac", DVec3::new(0.2 * x, 0.0, 0.45))
                .with_dofs(rot3())
                .with_mass(2.0, DVec3::new(0.0, 0.0, -0.15)),
        );
        specs.push(
            JointSpec::child(&n("elbow"), &n("shoulder"), DVec3::new(0.0, 0.0, -0.3))
                .with_dofs(vec![Dof::rot_x(Some((-2.5, 0.0)))])
                .with_mass(1.5, DVec3::new(0.0, 0.0, -0.12)),
        );
        specs.push(
            JointSpec::child(&n("wrist"), &n("elbow"), DVec3::new(0.0, 0.0, -0.25))
                .with_dofs(vec![Dof::rot_x(None), Dof::rot_y(None)])
                .with_mass(0.5, DVec3::new(0.0, 0.0, -0.05)),
        );
        specs.push(JointSpec::child(&n("hand_tip"), &n("wrist"), DVec3::new(0.0, 0.0, -0.1)));
        specs.push(
            JointSpec::child(&n("hip"), "humanoid_root", DVec3::new(0.1 * x, 0.0, -0.05))
                .with_dofs(rot3())
                .with_mass(7.0, DVec3::new(0.0, 0.0, -0.2)),
        );
        specs.push(
            JointSpec::child(&n("knee"), &n("hip"), DVec3::new(0.0, 0.0, -0.45))
                .with_dofs(vec![Dof::rot_x(Some((0.0, 2.5)))])
                .with_mass(3.0, DVec3::new(0.0, 0.0, -0.2)),
        );
        specs.push(
            JointSpec::child(&n("ankle"), &n("knee"), DVec3::new(0.0, 0.0, -0.45))
                .with_dofs(vec![Dof::rot_x(None), Dof::rot_y(None)])
                .with_mass(1.0, DVec3::new(0.0, 0.05, -0.03)),
        );
    }
    let mut s = Skeleton::new(specs).unwrap();
    s.add_aliases(&[("LHAND".to_string(), "l_wrist".to_string())]).unwrap();
    s
}

fn scripts_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scripts")
}

/// Where a test recipe "lives" (its folder decides relative imports; the file need not exist).
fn recipe_path(lang: Language) -> PathBuf {
    scripts_dir().join(format!("test_recipe.{}", lang.extension()))
}

const SENSORS: [&str; 4] = ["LHAND", "RHAND", "HEAD", "LFIN"];

/// A frame at 100 Hz; `None` for a missing sample.
fn frame(index: u64, samples: [Option<DVec3>; 4]) -> SensorFrame {
    thread_local! {
        static NAMES: Arc<[String]> = SENSORS.iter().map(|s| s.to_string()).collect::<Vec<_>>().into();
    }
    SensorFrame {
        index,
        time_s: index as f64 * 0.01,
        names: NAMES.with(|n| n.clone()),
        samples: samples
            .iter()
            .map(|s| match s {
                Some(p) => Sample { position: *p, orientation: Some(DQuat::from_rotation_z(0.3)), valid: true },
                None => Sample::MISSING,
            })
            .collect(),
    }
}

/// Sensor positions drifting slowly: a left hand in front of the body, a right hand, a head.
fn moving_frames(n: u64) -> Vec<SensorFrame> {
    (0..n)
        .map(|i| {
            let t = i as f64 * 0.01;
            frame(
                i,
                [
                    Some(DVec3::new(-0.25, 0.25 + 0.2 * t, 0.1 + 0.1 * t)),
                    Some(DVec3::new(0.25, 0.2, 0.05)),
                    Some(DVec3::new(0.0, 0.1, 0.75)),
                    Some(DVec3::new(-0.3, 0.2, 0.0)),
                ],
            )
        })
        .collect()
}

/// Everything one run produced.
struct Run {
    recipe: Recipe,
    tasks: TaskSet,
    postures: Vec<Vec<f64>>,
    errors: Vec<Option<RecipeError>>,
    logs: Vec<String>,
    /// `(activation, goal_missing)` of the constraint named "probe" after every frame, if any.
    probe: Vec<(f64, bool)>,
}

fn params_for(recipe: &Recipe) -> SolverParams {
    let o = recipe.solver_options();
    let mut p = SolverParams { max_iterations: 60, ..SolverParams::default() };
    if let Some(m) = o.mode {
        p.mode = m;
    }
    if let Some(i) = o.iterations {
        p.max_iterations = i;
    }
    p
}

fn run(lang: Language, src: &str, frames: &[SensorFrame]) -> Run {
    let skel = skeleton();
    let mut recipe = Recipe::load_str(src, lang, &recipe_path(lang), &skel, &[scripts_dir()])
        .unwrap_or_else(|e| panic!("{lang} recipe failed to load: {e}"));
    let mut tasks = TaskSet::new();
    recipe.install(&mut tasks, &skel);
    let mut posture = Posture::rest(&skel);
    let mut solver = Solver::new();
    let params = params_for(&recipe);
    let mut out = Run { recipe, tasks, postures: Vec::new(), errors: Vec::new(), logs: Vec::new(), probe: Vec::new() };
    let mut last_time: Option<f64> = None;
    for f in frames {
        let r = out.recipe.on_frame(f, &mut out.tasks, &skel);
        out.errors.push(r.err());
        let dt = last_time.map_or(0.0, |t| f.time_s - t);
        last_time = Some(f.time_s);
        out.tasks.advance_ramps(dt);
        let report = solver.solve(&skel, &mut out.tasks, &mut posture, &params);
        assert!(posture.is_finite(), "{lang}: {:?}", report.status);
        out.postures.push(posture.q.clone());
        if let Some(h) = out.recipe.task_handle("probe") {
            let t = out.tasks.get(h).unwrap();
            out.probe.push((t.activation, t.goal_missing));
        }
    }
    out.logs = out.recipe.take_logs();
    out
}

/// Runs the pair and checks that both languages did exactly the same thing.
fn both(rhai: &str, lua: &str, frames: &[SensorFrame]) -> (Run, Run) {
    let r = run(Language::Rhai, rhai, frames);
    let l = run(Language::Lua, lua, frames);
    assert_eq!(r.postures.len(), l.postures.len());
    for (i, (a, b)) in r.postures.iter().zip(&l.postures).enumerate() {
        let same = a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits());
        assert!(same, "frame {i}: Rhai and Lua postures differ\n{a:?}\n{b:?}");
    }
    let re: Vec<Option<String>> = r.errors.iter().map(|e| e.as_ref().map(|e| e.message.clone())).collect();
    let le: Vec<Option<String>> = l.errors.iter().map(|e| e.as_ref().map(|e| e.message.clone())).collect();
    assert_eq!(re, le, "errors differ between the languages");
    assert!(r.errors.iter().all(Option::is_none), "Rhai errors: {:?}", r.errors);
    assert_eq!(r.logs, l.logs, "logs differ between the languages");
    assert_eq!(r.probe, l.probe);
    assert_eq!(r.recipe.constraint_names(), l.recipe.constraint_names());
    (r, l)
}

fn joint_position(skel: &Skeleton, q: &[f64], joint: &str) -> DVec3 {
    let mut fk = FkBuffer::new(skel);
    forward_kinematics(skel, &Posture { q: q.to_vec() }, &mut fk);
    fk.joint_position(skel.joint_index(joint).unwrap())
}

fn task<'a>(run: &'a Run, name: &str) -> &'a primo::tasks::Task {
    run.tasks.get(run.recipe.task_handle(name).unwrap_or_else(|| panic!("no constraint {name}"))).unwrap()
}

// ----- creation, priorities, goals -------------------------------------------------------------

#[test]
fn priorities_recruiting_and_sensor_goals() {
    let rhai = r#"
        fix_position("l_ankle", #{ name: "lfoot", priority: 1 });
        fix_position("r_ankle", #{ name: "rfoot", priority: 1 });
        let h = position("l_wrist", #{ name: "lhand", priority: 2, recruit: 4, goal: sensor("LHAND") });
        set_weight(h, 2.0);
        let head = position("skullbase", #{ name: "head", priority: 3, goal: sensor("HEAD"), tolerance: 0.002 });
        set_recruiting(head, ["skullbase", "sacroiliac"]);
    "#;
    let lua = r#"
        primo.fix_position("l_ankle", { name = "lfoot", priority = 1 })
        primo.fix_position("r_ankle", { name = "rfoot", priority = 1 })
        local h = primo.position("l_wrist", { name = "lhand", priority = 2, recruit = 4, goal = primo.sensor("LHAND") })
        primo.set_weight(h, 2.0)
        local head = primo.position("skullbase", { name = "head", priority = 3, goal = primo.sensor("HEAD"), tolerance = 0.002 })
        primo.set_recruiting(head, { "skullbase", "sacroiliac" })
    "#;
    let frames = moving_frames(12);
    let (r, _) = both(rhai, lua, &frames);
    let skel = skeleton();
    assert_eq!(task(&r, "lfoot").priority, 1);
    assert_eq!(task(&r, "lhand").priority, 2);
    assert_eq!(task(&r, "lhand").weight, 2.0);
    assert_eq!(task(&r, "lhand").recruiting, Recruiting::Chain(4));
    let wanted =
        Recruiting::Joints(vec![skel.joint_index("skullbase").unwrap(), skel.joint_index("sacroiliac").unwrap()]);
    assert_eq!(task(&r, "head").recruiting, wanted);
    assert_eq!(task(&r, "head").tolerance, 0.002);
    // The hand follows its sensor (reachable) to within a millimetre; the feet do not move.
    let last = r.postures.last().unwrap();
    let goal = frames.last().unwrap().samples[0].position;
    let hand = joint_position(&skel, last, "l_wrist");
    assert!(hand.distance(goal) < 1e-3, "hand {hand} goal {goal}");
    let rest = Posture::rest(&skel).q;
    for foot in ["l_ankle", "r_ankle"] {
        let moved = joint_position(&skel, last, foot).distance(joint_position(&skel, &rest, foot));
        assert!(moved < 1e-6, "{foot} moved {moved}");
    }
}

#[test]
fn named_constraints_are_reached_from_on_frame() {
    // The documented idiom: Rhai functions cannot see top-level `let`s, so name and look up.
    let rhai = r#"
        position("l_wrist", #{ name: "lhand", priority: 2 });
        fn on_frame(frame) {
            let h = constraint("lhand");
            let p = frame.sensor("LHAND");
            if p != () {
                set_goal(h, p + vec3(0.0, 0.0, 0.01));
            }
            h.set_priority(3);
        }
    "#;
    let lua = r#"
        primo.position("l_wrist", { name = "lhand", priority = 2 })
        function on_frame(frame)
          local h = primo.constraint("lhand")
          local p = frame.sensor("LHAND")
          if p ~= nil then
            primo.set_goal(h, p + primo.vec3(0.0, 0.0, 0.01))
          end
          h:set_priority(3)
        end
    "#;
    let frames = moving_frames(6);
    let (r, _) = both(rhai, lua, &frames);
    let t = task(&r, "lhand");
    assert_eq!(t.priority, 3);
    let TaskKind::Position { goal_m, .. } = &t.kind else { panic!() };
    assert_eq!(*goal_m, frames[5].samples[0].position + DVec3::new(0.0, 0.0, 0.01));
    let hand = joint_position(&skeleton(), r.postures.last().unwrap(), "l_wrist");
    assert!(hand.distance(*goal_m) < 1e-3);
}

#[test]
fn every_constraint_kind_can_be_created() {
    let rhai = r#"
        let q = quat_axis_angle(vec3(0.0, 0.0, 1.0), rad(20.0));
        orientation("skullbase", #{ name: "gaze", priority: 2, goal: q });
        pose("r_wrist", #{ name: "rpose", priority: 3, goal: vec3(0.25, 0.15, 0.05), offset: vec3(0.0, 0.0, -0.05) });
        set_goal(constraint("rpose"), quat(1.0, 0.0, 0.0, 0.0));
        look_at("skullbase", vec3(0.0, 1.0, 0.0), #{ name: "look", priority: 4, goal: vec3(0.5, 2.0, 0.7) });
        joint_target("l_elbow", [-0.5], #{ name: "elbow", priority: 5 });
        center_of_mass(["l_ankle", "r_ankle"], #{ name: "balance", priority: 1, margin: 0.03 });
        center_of_mass(vec3(0.0, 0.0, 0.2), #{ name: "com", priority: 6, horizontal: true });
        posture(#{ l_knee: [0.2], r_knee: 0.2 }, 0.05, #{ name: "rest" });
    "#;
    let lua = r#"
        local q = primo.quat_axis_angle(primo.vec3(0.0, 0.0, 1.0), primo.rad(20.0))
        primo.orientation("skullbase", { name = "gaze", priority = 2, goal = q })
        primo.pose("r_wrist", { name = "rpose", priority = 3, goal = primo.vec3(0.25, 0.15, 0.05), offset = primo.vec3(0.0, 0.0, -0.05) })
        primo.set_goal(primo.constraint("rpose"), primo.quat(1.0, 0.0, 0.0, 0.0))
        primo.look_at("skullbase", primo.vec3(0.0, 1.0, 0.0), { name = "look", priority = 4, goal = primo.vec3(0.5, 2.0, 0.7) })
        primo.joint_target("l_elbow", { -0.5 }, { name = "elbow", priority = 5 })
        primo.center_of_mass({ "l_ankle", "r_ankle" }, { name = "balance", priority = 1, margin = 0.03 })
        primo.center_of_mass(primo.vec3(0.0, 0.0, 0.2), { name = "com", priority = 6, horizontal = true })
        primo.posture({ l_knee = { 0.2 }, r_knee = 0.2 }, 0.05, { name = "rest" })
    "#;
    let (r, _) = both(rhai, lua, &moving_frames(4));
    let skel = skeleton();
    let TaskKind::Orientation { goal, .. } = task(&r, "gaze").kind else { panic!() };
    assert!((goal.dot(DQuat::from_rotation_z(20f64.to_radians()))).abs() > 1.0 - 1e-12);
    let TaskKind::Pose { goal_m, goal, local_offset_m, .. } = task(&r, "rpose").kind else { panic!() };
    assert_eq!(
        (goal_m, goal, local_offset_m),
        (DVec3::new(0.25, 0.15, 0.05), DQuat::IDENTITY, DVec3::new(0.0, 0.0, -0.05))
    );
    assert!(!task(&r, "rpose").goal_missing, "both parts of the pose goal were given");
    let TaskKind::LookAt { local_axis, target_m, .. } = task(&r, "look").kind else { panic!() };
    assert_eq!((local_axis, target_m), (DVec3::Y, DVec3::new(0.5, 2.0, 0.7)));
    assert_eq!(
        task(&r, "elbow").kind,
        TaskKind::JointTarget { joint: skel.joint_index("l_elbow").unwrap(), values: vec![-0.5] }
    );
    let TaskKind::CenterOfMass(ComTarget::Support { joints, margin_m }) = &task(&r, "balance").kind else { panic!() };
    assert_eq!((joints.len(), *margin_m), (2, 0.03));
    let TaskKind::CenterOfMass(ComTarget::Point { horizontal_only, .. }) = task(&r, "com").kind else { panic!() };
    assert!(horizontal_only);
    let TaskKind::Posture { reference, gain } = &task(&r, "rest").kind else { panic!() };
    assert_eq!(*gain, 0.05);
    assert_eq!(reference[skel.dof_range(skel.joint_index("l_knee").unwrap())], [0.2]);
    assert_eq!(reference.iter().filter(|v| **v != 0.0).count(), 2);
}

#[test]
fn joint_targets_and_look_at_are_met() {
    let rhai = r#"
        joint_target("l_elbow", [-0.5], #{ priority: 1 });
        joint_target("r_wrist", [0.2, -0.1], #{ priority: 1 });
        look_at("skullbase", vec3(0.0, 1.0, 0.0), #{ priority: 2, goal: vec3(1.0, 2.0, 0.7), recruit: ["skullbase"] });
    "#;
    let lua = r#"
        primo.joint_target("l_elbow", { -0.5 }, { priority = 1 })
        primo.joint_target("r_wrist", { 0.2, -0.1 }, { priority = 1 })
        primo.look_at("skullbase", primo.vec3(0.0, 1.0, 0.0), { priority = 2, goal = primo.vec3(1.0, 2.0, 0.7), recruit = { "skullbase" } })
    "#;
    let (r, _) = both(rhai, lua, &moving_frames(3));
    let skel = skeleton();
    let q = r.postures.last().unwrap();
    let e = skel.dof_start(skel.joint_index("l_elbow").unwrap());
    let w = skel.dof_start(skel.joint_index("r_wrist").unwrap());
    assert!((q[e] + 0.5).abs() < 1e-3 && (q[w] - 0.2).abs() < 1e-3 && (q[w + 1] + 0.1).abs() < 1e-3, "{q:?}");
    // The head's +Y axis points at the target, to the right (+X): a negative turn about +Z.
    let s = skel.dof_start(skel.joint_index("skullbase").unwrap());
    assert!(q[s + 1] < -0.1, "head turn {}", q[s + 1]);
}

#[test]
fn offsets_removal_and_reactivation_at_the_frame_boundary() {
    let rhai = r#"
        position("l_wrist", #{ name: "lhand", goal: vec3(-0.2, 0.2, 0.1) });
        position("r_wrist", #{ name: "rhand", goal: vec3(0.2, 0.2, 0.1) });
        fn on_frame(frame) {
            if frame.index == 1 { set_offset(constraint("lhand"), vec3(0.0, 0.0, -0.1)); }
            if frame.index == 2 { remove(constraint("rhand")); }
            if frame.index == 3 { position("r_wrist", #{ name: "rhand", goal: vec3(0.2, 0.3, 0.0) }); }
        }
    "#;
    let lua = r#"
        primo.position("l_wrist", { name = "lhand", goal = primo.vec3(-0.2, 0.2, 0.1) })
        primo.position("r_wrist", { name = "rhand", goal = primo.vec3(0.2, 0.2, 0.1) })
        function on_frame(frame)
          if frame.index == 1 then primo.set_offset(primo.constraint("lhand"), primo.vec3(0.0, 0.0, -0.1)) end
          if frame.index == 2 then primo.remove(primo.constraint("rhand")) end
          if frame.index == 3 then primo.position("r_wrist", { name = "rhand", goal = primo.vec3(0.2, 0.3, 0.0) }) end
        end
    "#;
    let (r, _) = both(rhai, lua, &moving_frames(5));
    assert_eq!(r.tasks.len(), 2);
    let TaskKind::Position { local_offset_m, .. } = task(&r, "lhand").kind else { panic!() };
    assert_eq!(local_offset_m, DVec3::new(0.0, 0.0, -0.1));
    let TaskKind::Position { goal_m, .. } = task(&r, "rhand").kind else { panic!() };
    assert_eq!(goal_m, DVec3::new(0.2, 0.3, 0.0));
    assert_eq!(r.recipe.constraint_names(), vec!["lhand".to_string(), "rhand".to_string()]);
}

// ----- ramps and missing sensors -----------------------------------------------------------------

#[test]
fn deactivation_and_activation_ramp() {
    // Ramp 0.04 s at 100 Hz: the activation moves by 0.25 per frame.
    let rhai = r#"
        position("l_wrist", #{ name: "probe", goal: vec3(-0.2, 0.2, 0.1), ramp: 0.04 });
        fn on_frame(frame) {
            if frame.index == 2 { deactivate(constraint("probe")); }
            if frame.index == 8 { constraint("probe").activate(); }
        }
    "#;
    let lua = r#"
        primo.position("l_wrist", { name = "probe", goal = primo.vec3(-0.2, 0.2, 0.1), ramp = 0.04 })
        function on_frame(frame)
          if frame.index == 2 then primo.deactivate(primo.constraint("probe")) end
          if frame.index == 8 then primo.constraint("probe"):activate() end
        end
    "#;
    let (r, _) = both(rhai, lua, &moving_frames(12));
    let act: Vec<f64> = r.probe.iter().map(|(a, _)| (a * 1e9).round() / 1e9).collect();
    assert_eq!(act, vec![1.0, 1.0, 0.75, 0.5, 0.25, 0.0, 0.0, 0.0, 0.25, 0.5, 0.75, 1.0]);
    // While ramping out the hand moves less and less towards the goal; when off, not at all.
    assert_eq!(r.postures[6], r.postures[7]);
}

#[test]
fn sensor_bound_goal_is_inactive_while_missing_and_counted() {
    let rhai = r#"
        position("l_wrist", #{ name: "probe", goal: sensor("LHAND") });
        fn on_sensor_lost(name) { log(`lost ${name}`); }
        fn on_sensor_found(name) { log(`found ${name}`); }
    "#;
    let lua = r#"
        primo.position("l_wrist", { name = "probe", goal = primo.sensor("LHAND") })
        function on_sensor_lost(name) primo.log("lost " .. name) end
        function on_sensor_found(name) primo.log("found " .. name) end
    "#;
    let p = |i: u64| Some(DVec3::new(-0.25, 0.25, 0.1 + 0.01 * i as f64));
    let other = Some(DVec3::new(0.2, 0.2, 0.0));
    let frames: Vec<SensorFrame> =
        (0..8).map(|i| frame(i, [if (3..6).contains(&i) { None } else { p(i) }, other, other, other])).collect();
    let (r, _) = both(rhai, lua, &frames);
    assert_eq!(r.logs, vec!["lost LHAND".to_string(), "found LHAND".to_string()]);
    let missing: Vec<bool> = r.probe.iter().map(|(_, m)| *m).collect();
    assert_eq!(missing, vec![false, false, false, true, true, true, false, false]);
    let active: Vec<bool> = r.probe.iter().map(|(a, _)| *a > 0.0).collect();
    assert_eq!(active, vec![true, true, true, false, false, false, true, true]);
    // While missing, nothing pulls the hand: the posture stays.
    assert_eq!(r.postures[3], r.postures[5]);
    let counts = r.recipe.missing_frames();
    assert_eq!(counts.len(), 1);
    assert_eq!((counts[0].name.as_deref(), counts[0].sensor.as_str(), counts[0].frames), (Some("probe"), "LHAND", 3));
    // The goal is the last seen sample while missing, then follows again.
    let TaskKind::Position { goal_m, .. } = task(&r, "probe").kind else { panic!() };
    assert_eq!(Some(goal_m), p(7));
}

#[test]
fn frame_fields_orientation_and_aliases() {
    let rhai = r#"
        device("replay:walk.c3d");
        sensor_alias("lfinger", "LFIN");
        orientation("skullbase", #{ name: "head", goal: sensor("HEAD") });
        fn on_frame(frame) {
            if frame.index == 1 {
                log(frame.index, frame.time, frame.has("lfinger"), frame.has("NOPE"), frame.sensor("lfinger"));
                log(frame.orientation("HEAD"), frame.sensor("NOPE") == ());
                let v = frame.sensor("lfinger");
                let q = frame.orientation("HEAD");
                log(v == (), v != (), () == v, () != v, q == (), q != (), () == q, () != q);
            }
        }
    "#;
    let lua = r#"
        primo.device("replay:walk.c3d")
        primo.sensor_alias("lfinger", "LFIN")
        primo.orientation("skullbase", { name = "head", goal = primo.sensor("HEAD") })
        function on_frame(frame)
          if frame.index == 1 then
            primo.log(frame.index, frame.time, frame.has("lfinger"), frame:has("NOPE"), frame.sensor("lfinger"))
            primo.log(frame:orientation("HEAD"), frame.sensor("NOPE") == nil)
            local v = frame.sensor("lfinger")
            local q = frame:orientation("HEAD")
            primo.log(v == nil, v ~= nil, nil == v, nil ~= v, q == nil, q ~= nil, nil == q, nil ~= q)
          end
        end
    "#;
    let (r, _) = both(rhai, lua, &moving_frames(3));
    assert_eq!(r.logs[0], "1 0.01 true false vec3(-0.3, 0.2, 0)");
    let q = DQuat::from_rotation_z(0.3);
    assert_eq!(r.logs[1], format!("quat({}, {}, {}, {}) true", q.w, q.x, q.y, q.z));
    // A present sensor's vec3 or quat compares unequal to unit (nil in Lua), either way round.
    assert_eq!(r.logs[2], "false true false true false true false true");
    assert_eq!(r.recipe.declared_devices(), ["replay:walk.c3d".to_string()]);
    assert_eq!(r.recipe.sensor_aliases(), [("lfinger".to_string(), "LFIN".to_string())]);
    let TaskKind::Orientation { goal, .. } = task(&r, "head").kind else { panic!() };
    assert!(goal.abs_diff_eq(q, 1e-15));
}

// ----- goals as expressions --------------------------------------------------------------------

/// The same three goals, declared as expressions over sensors (`declared`) and computed in
/// `on_frame` (`callback`), in both languages.
const DECLARED_RHAI: &str = r#"
    let a = sensor("LHAND");
    let b = sensor("RHAND");
    let d = b - a;
    let yaw = atan(-d.x, d.y);
    let turn = quat_axis_angle(vec3(0.0, 0.0, 1.0), yaw);
    position("l_wrist", #{ name: "probe", goal: lerp(a, b, 0.25) + rotate(turn, vec3(0.0, -0.05, 0.0)), goal_ramp: 0.05 });
    position("r_wrist", #{ name: "r", goal: b + normalize(cross(d, vec3(0.0, 0.0, 1.0))) * (0.1 * sqrt(dot(d, d))) });
    orientation("skullbase", #{ name: "head", goal: turn * sensor("HEAD").orientation * quat_axis_angle(vec3(1.0, 0.0, 0.0), rad(10.0) - d.z) });
    log(d);
"#;
const DECLARED_LUA: &str = r#"
    local p = primo
    local a, b = p.sensor("LHAND"), p.sensor("RHAND")
    local d = b - a
    local yaw = math.atan(-d.x, d.y)
    local turn = p.quat_axis_angle(p.vec3(0.0, 0.0, 1.0), yaw)
    p.position("l_wrist", { name = "probe", goal = p.lerp(a, b, 0.25) + p.rotate(turn, p.vec3(0.0, -0.05, 0.0)), goal_ramp = 0.05 })
    p.position("r_wrist", { name = "r", goal = b + p.normalize(p.cross(d, p.vec3(0.0, 0.0, 1.0))) * (0.1 * math.sqrt(p.dot(d, d))) })
    p.orientation("skullbase", { name = "head", goal = turn * p.sensor("HEAD").orientation * p.quat_axis_angle(p.vec3(1.0, 0.0, 0.0), p.rad(10.0) - d.z) })
    p.log(d)
"#;
const CALLBACK_RHAI: &str = r#"
    position("l_wrist", #{ name: "probe", goal_ramp: 0.05 });
    position("r_wrist", #{ name: "r" });
    orientation("skullbase", #{ name: "head" });
    fn on_frame(frame) {
        let a = frame.sensor("LHAND");
        let b = frame.sensor("RHAND");
        let h = frame.orientation("HEAD");
        if a == () || b == () || h == () { return; }
        let d = b - a;
        let yaw = atan(-d.x, d.y);
        let turn = quat_axis_angle(vec3(0.0, 0.0, 1.0), yaw);
        set_goal(constraint("probe"), lerp(a, b, 0.25) + rotate(turn, vec3(0.0, -0.05, 0.0)));
        set_goal(constraint("r"), b + normalize(cross(d, vec3(0.0, 0.0, 1.0))) * (0.1 * sqrt(dot(d, d))));
        set_goal(constraint("head"), turn * h * quat_axis_angle(vec3(1.0, 0.0, 0.0), rad(10.0) - d.z));
    }
"#;
const CALLBACK_LUA: &str = r#"
    local p = primo
    p.position("l_wrist", { name = "probe", goal_ramp = 0.05 })
    p.position("r_wrist", { name = "r" })
    p.orientation("skullbase", { name = "head" })
    function on_frame(frame)
      local a, b, h = frame.sensor("LHAND"), frame.sensor("RHAND"), frame.orientation("HEAD")
      if a == nil or b == nil or h == nil then return end
      local d = b - a
      local yaw = math.atan(-d.x, d.y)
      local turn = p.quat_axis_angle(p.vec3(0.0, 0.0, 1.0), yaw)
      p.set_goal(p.constraint("probe"), p.lerp(a, b, 0.25) + p.rotate(turn, p.vec3(0.0, -0.05, 0.0)))
      p.set_goal(p.constraint("r"), b + p.normalize(p.cross(d, p.vec3(0.0, 0.0, 1.0))) * (0.1 * math.sqrt(p.dot(d, d))))
      p.set_goal(p.constraint("head"), turn * h * p.quat_axis_angle(p.vec3(1.0, 0.0, 0.0), p.rad(10.0) - d.z))
    end
"#;

#[test]
fn goal_expressions_give_the_bits_of_the_callback_that_computes_them() {
    // LHAND is occluded on frames 4 to 6: every goal reads it, so every goal is held there, and
    // the held probe blends back in over its goal_ramp when the sensor returns.
    let mut frames = moving_frames(12);
    for f in &mut frames[4..7] {
        f.samples[0] = Sample::MISSING;
    }
    let (declared, _) = both(DECLARED_RHAI, DECLARED_LUA, &frames);
    let (callback, _) = both(CALLBACK_RHAI, CALLBACK_LUA, &frames);
    for (i, (a, b)) in declared.postures.iter().zip(&callback.postures).enumerate() {
        let same = a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits());
        assert!(same, "frame {i}: the declared goals and the callback's give different postures");
    }
    assert_eq!(declared.probe, callback.probe);
    // `both` checked that Lua prints the expression as Rhai does.
    assert_eq!(declared.logs, ["(sensor(\"RHAND\") - sensor(\"LHAND\"))".to_string()]);
    // Held, not released: the goal stays active while its sensor is missing (a sensor(name) goal
    // would ramp out, see the test above), and the frames are counted.
    assert!(declared.probe.iter().all(|&(activation, missing)| activation == 1.0 && !missing), "{:?}", declared.probe);
    assert_eq!(declared.postures[4], declared.postures[6], "nothing moves while every goal is held");
    let counts = declared.recipe.missing_frames();
    let probe = counts.iter().find(|c| c.name.as_deref() == Some("probe")).expect("counted");
    assert_eq!((probe.sensor.as_str(), probe.frames), ("LHAND or RHAND", 3));
    // The goal itself, computed here from the last frame's samples.
    let (a, b) = (frames[11].samples[0].position, frames[11].samples[1].position);
    let d = b - a;
    let turn = DQuat::from_axis_angle(DVec3::Z, (-d.x).atan2(d.y));
    let TaskKind::Position { goal_m, .. } = task(&declared, "probe").kind else { panic!() };
    assert_eq!(goal_m, a.lerp(b, 0.25) + turn * DVec3::new(0.0, -0.05, 0.0));
    let text = declared.recipe.describe(&declared.tasks, &skeleton());
    assert!(text.contains("goal <- (lerp(sensor(\"LHAND\"), sensor(\"RHAND\"), 0.25) + rotate("), "{text}");
}

#[test]
fn goal_expressions_are_checked_where_they_are_written() {
    let cases = [
        (
            "let d = sensor(\"LHAND\") - sensor(\"RHAND\");\nposition(\"l_wrist\", #{ goal: d - 1.0 });",
            "local d = primo.sensor(\"LHAND\") - primo.sensor(\"RHAND\")\nprimo.position(\"l_wrist\", { goal = d - 1.0 })",
            "cannot subtract a vec3 and a number in an expression",
        ),
        (
            "let d = sensor(\"LHAND\") * 2.0;\norientation(\"skullbase\", #{ goal: d });",
            "local d = primo.sensor(\"LHAND\") * 2.0\nprimo.orientation(\"skullbase\", { goal = d })",
            "orientation: the goal of a orientation constraint must be a quaternion, sensor(name) or a quaternion expression, got an expression (a vec3)",
        ),
        (
            "let d = sensor(\"LHAND\");\nposition(\"l_wrist\", #{ goal: quat_axis_angle(d, sqrt(d.x)) });",
            "local d = primo.sensor(\"LHAND\")\nprimo.position(\"l_wrist\", { goal = primo.quat_axis_angle(d, math.sqrt(d.x)) })",
            "position: the goal of a position constraint must be a vec3, sensor(name) or a vec3 expression, got an expression (a quaternion)",
        ),
    ];
    let skel = skeleton();
    for (rhai, lua, message) in cases {
        for (lang, src) in [(Language::Rhai, rhai), (Language::Lua, lua)] {
            let err = Recipe::load_str(src, lang, &recipe_path(lang), &skel, &[]).expect_err("a wrong expression");
            assert!(err.message.contains(message), "{lang}: {}", err.message);
            assert_eq!(err.line, Some(2), "{lang}: {err}");
        }
    }
}

// ----- imports, solver options, math, describe -------------------------------------------------

#[test]
fn shared_library_is_imported() {
    let rhai = r#"
        import "lib/feet" as feet;
        feet::fix_feet(1);
        position("l_wrist", #{ name: "lhand", priority: 2, goal: sensor("LHAND") });
        fn on_frame(frame) {
            // Modules imported by the top level stay visible in callbacks.
            if frame.index == 0 { feet::fix_feet(5); }
        }
    "#;
    let lua = r#"
        local feet = require("lib/feet")
        feet.fix_feet(1)
        primo.position("l_wrist", { name = "lhand", priority = 2, goal = primo.sensor("LHAND") })
        function on_frame(frame)
          if frame.index == 0 then
            local ok, err = pcall(feet.fix_feet, 5)
            assert(not ok)
            error(err, 0)
          end
        end
    "#;
    // Frame 0 fails in both languages the same way: names must be unique.
    let skel = skeleton();
    for (lang, src) in [(Language::Rhai, rhai), (Language::Lua, lua)] {
        let mut recipe = Recipe::load_str(src, lang, &recipe_path(lang), &skel, &[scripts_dir()]).unwrap();
        let lib = scripts_dir().join(format!("lib/feet.{}", lang.extension())).canonicalize().unwrap();
        assert!(recipe.files().contains(&lib), "{lang}: {:?}", recipe.files());
        assert_eq!(recipe.constraint_names(), vec!["lfoot", "rfoot", "lhand"]);
        let mut tasks = TaskSet::new();
        recipe.install(&mut tasks, &skel);
        let err = recipe.on_frame(&moving_frames(1)[0], &mut tasks, &skel).unwrap_err();
        assert!(err.message.contains("a constraint named 'lfoot' already exists"), "{lang}: {err}");
        assert_eq!(err.file, lib, "{lang}: the error is in the library: {err}");
        assert_eq!(err.line, Some(if lang == Language::Rhai { 4 } else { 6 }), "{lang}: {err}");
        assert_eq!(tasks.len(), 3, "the failed frame created nothing");
    }
}

#[test]
fn solver_options_are_recorded() {
    let rhai = r#"solver(#{ mode: "baseline", iterations: 7, tolerance: 0.0005, damping: 0.1, budget_us: 800 });"#;
    let lua =
        r#"primo.solver({ mode = "baseline", iterations = 7, tolerance = 0.0005, damping = 0.1, budget_us = 800 })"#;
    let (r, l) = both(rhai, lua, &[]);
    for o in [r.recipe.solver_options(), l.recipe.solver_options()] {
        assert_eq!(o.mode, Some(SolverMode::Baseline));
        assert_eq!((o.iterations, o.tolerance, o.damping, o.budget_us), (Some(7), Some(0.0005), Some(0.1), Some(800)));
    }
}

#[test]
fn math_helpers_agree_between_languages() {
    let rhai = r#"
        let a = vec3(1.0, 2.0, 3.0);
        let b = vec3(-0.5, 0.25, 2.0);
        let q = quat_axis_angle(vec3(0.0, 1.0, 0.0), rad(30.0));
        log(dot(a, b), cross(a, b), length(a), distance(a, b));
        log(normalize(b), rotate(q, a), q * a, lerp(a, b, 0.25), lerp(2.0, 4.0, 0.5));
        log(deg(1.0), rad(90.0), a * 2.0, 2.0 * a, a / 4.0, -a, a - b, a + b);
        log(q, q * q, inverse(q), lerp(q, quat(1.0, 0.0, 0.0, 0.0), 0.5), normalize(quat(2.0, 0.0, 0.0, 0.0)));
        log(a.x + a.y * a.z, q.w);
    "#;
    let lua = r#"
        local a = primo.vec3(1.0, 2.0, 3.0)
        local b = primo.vec3(-0.5, 0.25, 2.0)
        local q = primo.quat_axis_angle(primo.vec3(0.0, 1.0, 0.0), primo.rad(30.0))
        primo.log(primo.dot(a, b), primo.cross(a, b), primo.length(a), primo.distance(a, b))
        primo.log(primo.normalize(b), primo.rotate(q, a), q * a, primo.lerp(a, b, 0.25), primo.lerp(2.0, 4.0, 0.5))
        primo.log(primo.deg(1.0), primo.rad(90.0), a * 2.0, 2.0 * a, a / 4.0, -a, a - b, a + b)
        primo.log(q, q * q, primo.inverse(q), primo.lerp(q, primo.quat(1.0, 0.0, 0.0, 0.0), 0.5), primo.normalize(primo.quat(2.0, 0.0, 0.0, 0.0)))
        primo.log(a.x + a.y * a.z, q.w)
    "#;
    let (r, _) = both(rhai, lua, &[]);
    assert_eq!(r.logs.len(), 5);
    assert!(r.logs[0].starts_with("6 vec3(3.25, -3.5, 1.25) 3.7416573867739413 "), "{}", r.logs[0]);
    assert!(
        r.logs[2].starts_with("57.29577951308232 1.5707963267948966 vec3(2, 4, 6) vec3(2, 4, 6) vec3(0.25, 0.5, 0.75)")
    );
    assert_eq!(r.logs[4], format!("7 {}", (15f64.to_radians()).cos()));
}

#[test]
fn describe_lists_constraints_by_level() {
    let rhai = r#"
        import "lib/feet" as feet;
        feet::fix_feet(1);
        position("l_wrist", #{ name: "lhand", priority: 2, goal: sensor("LHAND") });
        posture("rest", 0.1);
        solver(#{ iterations: 5 });
    "#;
    let skel = skeleton();
    let recipe = Recipe::load_str(rhai, Language::Rhai, &recipe_path(Language::Rhai), &skel, &[scripts_dir()]).unwrap();
    let text = recipe.describe(&TaskSet::new(), &skel);
    let l1 = text.find("level 1:").unwrap();
    let l2 = text.find("level 2:").unwrap();
    let post = text.find("posture (below every level):").unwrap();
    assert!(l1 < text.find("lfoot").unwrap() && text.find("rfoot").unwrap() < l2, "{text}");
    assert!(l2 < text.find("lhand").unwrap() && text.find("goal <- sensor LHAND").unwrap() < post, "{text}");
    assert!(text.contains("solver: iterations 5") && text.contains("imports: "), "{text}");
}

// ----- hot reload ------------------------------------------------------------------------------

fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("primo-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Saves like an editor does: write a temporary file, rename it over the original.
fn editor_save(path: &Path, text: &str) {
    let tmp = path.with_extension("swp~");
    std::fs::write(&tmp, text).unwrap();
    std::fs::rename(&tmp, path).unwrap();
}

fn wait_reload(live: &mut LiveRecipe, tasks: &mut TaskSet, skel: &Skeleton) -> ReloadOutcome {
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(5) {
        match live.maybe_reload(tasks, skel) {
            ReloadOutcome::None => std::thread::sleep(Duration::from_millis(20)),
            other => return other,
        }
    }
    ReloadOutcome::None
}

#[test]
fn hot_reload_survives_editor_saves_and_keeps_the_last_good_recipe() {
    for lang in [Language::Rhai, Language::Lua] {
        let dir = temp_dir(&format!("reload-{}", lang.extension()));
        let path = dir.join(format!("recipe.{}", lang.extension()));
        let (one, two, broken) = match lang {
            Language::Rhai => (
                r#"position("l_wrist", #{ name: "a" });"#,
                r#"position("l_wrist", #{ name: "a" }); position("r_wrist", #{ name: "b", priority: 2 });"#,
                "position(\"l_wrist\", #{ name: \"a\" });\nlet x = ;",
            ),
            Language::Lua => (
                r#"primo.position("l_wrist", { name = "a" })"#,
                r#"primo.position("l_wrist", { name = "a" }) primo.position("r_wrist", { name = "b", priority = 2 })"#,
                "primo.position(\"l_wrist\", { name = \"a\" })\nlocal x = = 1",
            ),
        };
        std::fs::write(&path, one).unwrap();
        let skel = skeleton();
        let recipe = Recipe::load(&path, &skel, &[]).unwrap();
        let mut live = LiveRecipe::new(recipe, true).unwrap();
        let mut tasks = TaskSet::new();
        live.current_mut().install(&mut tasks, &skel);
        assert_eq!((tasks.len(), live.generation()), (1, 0));
        std::thread::sleep(Duration::from_millis(150));
        editor_save(&path, two);
        assert_eq!(wait_reload(&mut live, &mut tasks, &skel), ReloadOutcome::Reloaded(1), "{lang}");
        assert_eq!(tasks.len(), 2);
        assert_eq!(live.current().constraint_names(), vec!["a", "b"]);
        // A second editor save still reaches us (the folder is watched, not the file).
        std::thread::sleep(Duration::from_millis(150));
        editor_save(&path, broken);
        match wait_reload(&mut live, &mut tasks, &skel) {
            ReloadOutcome::Failed(e) => {
                assert_eq!((e.file.file_name(), e.line), (path.file_name(), Some(2)), "{lang}: {e}");
            }
            other => panic!("{lang}: expected a failed reload, got {other:?}"),
        }
        assert_eq!((tasks.len(), live.generation()), (2, 1), "{lang}: the last good recipe stays");
        assert!(live.last_error().is_some());
        std::thread::sleep(Duration::from_millis(150));
        editor_save(&path, one);
        assert_eq!(wait_reload(&mut live, &mut tasks, &skel), ReloadOutcome::Reloaded(2), "{lang}");
        assert_eq!(tasks.len(), 1);
        assert!(live.last_error().is_none());
        // Unrelated files in the folder do not trigger a reload.
        std::thread::sleep(Duration::from_millis(150));
        std::fs::write(dir.join("notes.txt"), "x").unwrap();
        std::thread::sleep(Duration::from_millis(300));
        assert_eq!(live.maybe_reload(&mut tasks, &skel), ReloadOutcome::None);
        let _ = std::fs::remove_dir_all(&dir);
    }
}

// ----- generated definitions -------------------------------------------------------------------

#[test]
fn editor_definitions_are_current() {
    let dir = scripts_dir().join("defs");
    let files = [
        ("primo.d.rhai", primo::script::defs::rhai_definitions()),
        ("primo.lua", primo::script::defs::lua_definitions()),
    ];
    let bless = std::env::var_os("PRIMO_BLESS").is_some();
    for (name, text) in files {
        let path = dir.join(name);
        if bless {
            std::fs::create_dir_all(&dir).unwrap();
            std::fs::write(&path, &text).unwrap();
            continue;
        }
        let on_disk = std::fs::read_to_string(&path).unwrap_or_default();
        assert!(
            on_disk == text,
            "{} is stale: regenerate with PRIMO_BLESS=1 cargo test --test recipes_api",
            path.display()
        );
    }
}

#[test]
fn example_recipes_in_scripts_load() {
    // Every recipe in scripts/ (not the libraries) loads on the test skeleton or fails only on joint
    // names this small skeleton lacks.
    let skel = skeleton();
    let Ok(entries) = std::fs::read_dir(scripts_dir()) else { return };
    for entry in entries.flatten() {
        let path = entry.path();
        if Language::from_path(&path).is_none() {
            continue;
        }
        if let Err(e) = Recipe::load(&path, &skel, &[scripts_dir()]) {
            assert!(e.message.contains("unknown joint"), "{e}");
        }
    }
}

// ----- cost ------------------------------------------------------------------------------------

/// The per-frame cost of the recipe layer for an `on_frame` that sets 9 goals from sensors
/// (printed; run with `--nocapture`). The solver is not included.
#[test]
fn per_frame_cost_of_nine_goals() {
    let joints = ["l_wrist", "r_wrist", "skullbase", "l_elbow", "r_elbow", "l_knee", "r_knee", "l_ankle", "r_ankle"];
    let mut rhai = String::new();
    let mut lua = String::new();
    for (i, j) in joints.iter().enumerate() {
        rhai.push_str(&format!("position(\"{j}\", #{{ name: \"c{i}\" }});\n"));
        lua.push_str(&format!("primo.position(\"{j}\", {{ name = \"c{i}\" }})\n"));
    }
    rhai.push_str(
        "const NAMES = [\"c0\", \"c1\", \"c2\", \"c3\", \"c4\", \"c5\", \"c6\", \"c7\", \"c8\"];\n\
         fn on_frame(frame) {\n  let p = frame.sensor(\"LHAND\");\n  let i = 0;\n  for n in global::NAMES {\n    set_goal(constraint(n), p + vec3(0.0, 0.0, 0.01 * i));\n    i += 1;\n  }\n}\n",
    );
    lua.push_str(
        "local names = { \"c0\", \"c1\", \"c2\", \"c3\", \"c4\", \"c5\", \"c6\", \"c7\", \"c8\" }\n\
         local handles = {}\nfor i, n in ipairs(names) do handles[i] = primo.constraint(n) end\n\
         local set_goal, vec3 = primo.set_goal, primo.vec3\n\
         function on_frame(frame)\n  local p = frame.sensor(\"LHAND\")\n  for i = 1, 9 do\n    set_goal(handles[i], p + vec3(0.0, 0.0, 0.01 * (i - 1)))\n  end\nend\n",
    );
    let skel = skeleton();
    let frames = moving_frames(100);
    let mut goals = Vec::new();
    for (lang, src) in [(Language::Rhai, rhai.as_str()), (Language::Lua, lua.as_str())] {
        let mut recipe = Recipe::load_str(src, lang, &recipe_path(lang), &skel, &[]).unwrap();
        let mut tasks = TaskSet::new();
        recipe.install(&mut tasks, &skel);
        // The best of 30 rounds of 100 frames: the machine is shared, and interference only adds.
        let mut best = f64::INFINITY;
        for _ in 0..30 {
            let start = Instant::now();
            for f in &frames {
                recipe.on_frame(f, &mut tasks, &skel).unwrap();
            }
            best = best.min(start.elapsed().as_secs_f64() * 1e6 / frames.len() as f64);
        }
        println!("{lang}: on_frame setting 9 goals: {best:.2} us per frame (best of 30 rounds of 100 frames)");
        let TaskKind::Position { goal_m, .. } = tasks.get(recipe.task_handle("c8").unwrap()).unwrap().kind else {
            panic!()
        };
        goals.push(goal_m);
    }
    assert_eq!(goals[0], goals[1]);
}

/// `osc_send` queues flattened messages in both languages, in call order, and a frame that queues
/// too many keeps the first ones and counts the rest.
#[test]
fn osc_send_queues_flattened_messages() {
    use primo::script::{OscOutgoing, OscValue};
    for (lang, src) in [
        (
            Language::Rhai,
            "fn on_frame(frame) {\n  osc_send(\"/a\", [frame.index, 0.5, vec3(1.0, 2.0, 3.0), \"x\", true]);\n  osc_send(\"/b/q\", quat_axis_angle(vec3(0.0, 0.0, 1.0), 0.0));\n  for i in 0..300 { osc_send(\"/c\", i); }\n}\n",
        ),
        (
            Language::Lua,
            "function on_frame(frame)\n  primo.osc_send(\"/a\", { frame.index, 0.5, primo.vec3(1, 2, 3), \"x\", true })\n  primo.osc_send(\"/b/q\", primo.quat_axis_angle(primo.vec3(0, 0, 1), 0))\n  for i = 0, 299 do primo.osc_send(\"/c\", i) end\nend\n",
        ),
    ] {
        let skel = skeleton();
        let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scripts").join(format!("osc.{}", lang.extension()));
        let mut recipe = Recipe::load_str(src, lang, &path, &skel, &[]).unwrap_or_else(|e| panic!("{lang}: {e}"));
        let mut tasks = TaskSet::new();
        recipe.install(&mut tasks, &skel);
        let frame = SensorFrame { index: 7, time_s: 0.07, names: Arc::from(Vec::<String>::new()), samples: vec![] };
        recipe.on_frame(&frame, &mut tasks, &skel).unwrap_or_else(|e| panic!("{lang}: {e}"));
        let out: Vec<OscOutgoing> = recipe.take_osc();
        assert_eq!(out.len(), primo::script::MAX_OSC_PER_FRAME, "{lang}");
        assert_eq!(out[0].address, "/a");
        assert_eq!(
            out[0].values,
            vec![
                OscValue::Int(7),
                OscValue::Float(0.5),
                OscValue::Float(1.0),
                OscValue::Float(2.0),
                OscValue::Float(3.0),
                OscValue::Str("x".into()),
                OscValue::Bool(true)
            ],
            "{lang}"
        );
        assert_eq!(out[1].values, vec![OscValue::Float(1.0), OscValue::Float(0.0), OscValue::Float(0.0), OscValue::Float(0.0)]);
        assert_eq!(out[2].values, vec![OscValue::Int(0)], "{lang}");
        assert!(recipe.take_osc().is_empty(), "{lang}: taking empties the queue");
    }
}
