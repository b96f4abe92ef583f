//! Step acceptance in the real-time mode: one iteration per frame (Peinado et al.'s online
//! setting), on the bundled clarinet sample.
//!
//! And a goal whose distance overflows a sum of squares is still pursued and reported.
//!
//! The first frame is solved to convergence; every later frame takes a single step from the last
//! posture. The final guard of `Solver::solve_into` undoes a step that makes the lexicographic order
//! of the level errors worse, so level 1 (both feet fixed where they stand) stays within its
//! tolerance on every frame (as a level: the guard compares level errors), although the lower
//! levels chase moving markers.

use primo::frame::SensorFrame;
use primo::script::Recipe;
use primo::session::{Mode, Session, SessionOptions};
use primo::Skeleton;
use std::path::PathBuf;
use std::sync::Arc;

/// The tolerance of each fixed foot in `scripts/lib/feet.rhai` (the task default).
const FOOT_TOLERANCE_M: f64 = 1e-3;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn one_iteration_online_mode_keeps_level_one_within_tolerance() {
    let skeleton: Skeleton = primo::skeleton::file::load_skeleton_ron(&root().join("skeletons/humanoid.ron"))
        .expect("the humanoid skeleton loads");
    let recording = primo::recordings::read_markers(&root().join("recordings/clarinet_synthetic.c3d"), None)
        .expect("the bundled sample reads");
    let recipe = Recipe::load(&root().join("scripts/clarinet.rhai"), &skeleton, &[root().join("scripts")])
        .unwrap_or_else(|e| panic!("{e}"));
    let options = SessionOptions { mode: Mode::Online { iterations: 1, budget_us: None }, ..SessionOptions::default() };
    let mut session = Session::new(skeleton, recipe, options).expect("session starts");
    let names: Arc<[String]> = recording.sensor_names.clone().into();
    let frames = recording.frame_count().min(600);
    let mut one_step_frames = 0;
    for f in 0..frames {
        let frame = SensorFrame::from_recording(&recording, &names, f);
        let report = session.process(&frame).expect("frame solves").clone();
        if f > 0 {
            assert!(report.iterations <= 1, "frame {f}: {} iterations in the 1-iteration mode", report.iterations);
            one_step_frames += usize::from(report.iterations == 1);
        }
        // The guard keeps the level's error within the level's tolerance (the root of the sum of
        // its tasks' squared tolerances; both feet keep the default 1 mm at unit weight), not each
        // task within its own: one foot may take up slack the other leaves.
        let level_one = report.level(1).unwrap_or_else(|| panic!("frame {f}: no level 1 in the report"));
        assert!(level_one.tasks == 2, "frame {f}: {} active level-1 tasks, expected both feet", level_one.tasks);
        let tolerance = (level_one.tasks as f64).sqrt() * FOOT_TOLERANCE_M;
        assert!(
            level_one.residual <= tolerance * (1.0 + 1e-9),
            "frame {f}: level 1 is {} m off, beyond its tolerance {tolerance} m",
            level_one.residual
        );
    }
    assert!(one_step_frames > frames / 2, "only {one_step_frames} of {frames} frames took a step");
}

/// A goal far beyond any reach (1e200 m: its squared distance overflows) is pursued and reported, not
/// dropped: the wrist reaches out towards it as it does towards a goal 10 km away, its residual is
/// finite in the report, and the level below is still solved in what is left.
#[test]
fn a_goal_beyond_overflow_is_pursued_and_reported() {
    use primo::script::Language;
    let skeleton: Skeleton = primo::skeleton::file::load_skeleton_ron(&root().join("skeletons/humanoid.ron"))
        .expect("the humanoid skeleton loads");
    let wrist = skeleton.joint_index("r_wrist").expect("r_wrist");
    let solve = |distance_m: &str| {
        let source = format!(
            "position(\"r_wrist\", #{{ name: \"far\", goal: vec3({distance_m}, 0.0, 1.0), priority: 1 }});\n\
             position(\"l_wrist\", #{{ name: \"near\", goal: vec3(0.1, 0.3, 1.2), priority: 2 }});"
        );
        let recipe = Recipe::load_str(&source, Language::Rhai, std::path::Path::new("far.rhai"), &skeleton, &[])
            .unwrap_or_else(|e| panic!("{e}"));
        let mut session = Session::new(skeleton.clone(), recipe, SessionOptions::default()).expect("session starts");
        let frame = SensorFrame { index: 0, time_s: 0.0, names: Vec::<String>::new().into(), samples: Vec::new() };
        let report = session.process(&frame).expect("frame solves").clone();
        let mut fk = primo::kinematics::FkBuffer::new(&skeleton);
        primo::kinematics::forward_kinematics(&skeleton, &session.posture, &mut fk);
        (report, fk.joint_position(wrist))
    };
    let (far, far_wrist_m) = solve("1e200");
    let (reachable, reachable_wrist_m) = solve("1e4");
    let level = |r: &primo::solver::SolveReport, p: u32| r.level(p).map(|l| l.residual).expect("level reported");
    assert!(level(&far, 1).is_finite() && (level(&far, 1) / 1e200 - 1.0).abs() < 1e-9, "{}", level(&far, 1));
    assert!(!far.tasks[0].within_tolerance);
    // Reached out along +x as towards the 10 km goal (the two differ by where each solve stopped on
    // its iteration cap; a dropped task would leave the wrist by the body, x below 0.3 m).
    assert!(far_wrist_m.x > 0.9 && reachable_wrist_m.x > 0.9, "{far_wrist_m} vs {reachable_wrist_m}");
    assert!((far_wrist_m - reachable_wrist_m).length() < 0.1, "{far_wrist_m} vs {reachable_wrist_m}");
    assert!(level(&far, 2) < 0.01, "level 2 left at {} m", level(&far, 2));
    assert!(level(&reachable, 2) < 0.01, "level 2 left at {} m", level(&reachable, 2));
}
