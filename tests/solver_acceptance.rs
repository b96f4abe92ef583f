//! Step acceptance in the real-time mode: one iteration per frame (Peinado et al.'s online
//! setting), on the bundled clarinet sample.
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
