//! Re-entry of returning sensors: a constraint whose sensor comes back ramps in over its ramp time in
//! the offline mode too (which iterates to convergence), and a goal the recipe computes from a
//! returning marker (the clarinet's hands) slides in instead of jumping.
//!
//! The yardstick is the run without the gap: when a sensor comes back, no joint may move further in
//! one frame than the 99.9th percentile of the frame-to-frame joint steps of the uninterrupted run.

use primo::eval::world_joints;
use primo::frame::SensorFrame;
use primo::recordings::{Recording, Sample};
use primo::sample::generate_clarinet;
use primo::script::Recipe;
use primo::session::{Mode, Session, SessionOptions};
use primo::{Posture, Skeleton};
use std::path::PathBuf;
use std::sync::Arc;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn humanoid() -> Skeleton {
    primo::skeleton::file::load_skeleton_ron(&root().join("skeletons/humanoid.ron")).expect("humanoid loads")
}

/// The clarinet recipe, offline, on every frame of `rec`.
fn solve(skeleton: &Skeleton, rec: &Recording, mode: Mode) -> Vec<Posture> {
    let recipe = Recipe::load(&root().join("scripts/clarinet.rhai"), skeleton, &[root().join("scripts")])
        .unwrap_or_else(|e| panic!("{e}"));
    let options = SessionOptions { mode, up: rec.up, ..SessionOptions::default() };
    let mut session = Session::new(skeleton.clone(), recipe, options).expect("session starts");
    let names: Arc<[String]> = rec.sensor_names.clone().into();
    (0..rec.frame_count())
        .map(|f| {
            session.process(&SensorFrame::from_recording(rec, &names, f)).expect("frame");
            session.posture.clone()
        })
        .collect()
}

/// Largest frame-to-frame step of any joint in each frame (metres); frame 0 has none.
fn steps(skeleton: &Skeleton, postures: &[Posture]) -> Vec<f64> {
    let (pos, _) = world_joints(skeleton, postures);
    (0..pos.len())
        .map(|f| {
            if f == 0 {
                return 0.0;
            }
            pos[f].iter().zip(&pos[f - 1]).map(|(a, b)| a.distance(*b)).fold(0.0, f64::max)
        })
        .collect()
}

/// The 99.9th percentile of every joint's frame-to-frame step (metres), frames 1.. .
fn p999_joint_step(skeleton: &Skeleton, postures: &[Posture]) -> f64 {
    let (pos, _) = world_joints(skeleton, postures);
    let mut all: Vec<f64> = (1..pos.len())
        .flat_map(|f| pos[f].iter().zip(&pos[f - 1]).map(|(a, b)| a.distance(*b)).collect::<Vec<_>>())
        .collect();
    all.sort_by(f64::total_cmp);
    all[((all.len() as f64 * 0.999) as usize).min(all.len() - 1)]
}

fn cut(rec: &mut Recording, sensor: &str, frames: std::ops::Range<usize>) {
    let s = rec.sensor_index(sensor).expect("sensor");
    for f in frames {
        rec.set_sample(f, s, Sample::MISSING);
    }
}

/// A body marker (RKNE, 0.2 s ramp) and an instrument marker (CLAR_TOP, whose loss freezes the
/// computed hand and head goals, 0.2 s goal_ramp) are occluded for 0.5 s and 0.4 s; when each
/// returns, no joint steps further than the uninterrupted run's 99.9th percentile, in the offline and
/// in the online mode.
#[test]
fn returning_sensors_ramp_in_without_a_jump() {
    let skeleton = humanoid();
    let rate = 100.0;
    let sample = generate_clarinet(&skeleton, 4.0, rate, 5).expect("sample");
    let clean = sample.recording;
    assert_eq!(clean.total_gaps(), 0, "the first 4 s of the sample have no occlusion");
    let mut gapped = clean.clone();
    let knee_back = 200;
    let top_back = 330;
    cut(&mut gapped, "RKNE", 150..knee_back);
    cut(&mut gapped, "CLAR_TOP", 290..top_back);
    for mode in [Mode::Offline { iterations: 20 }, Mode::Online { iterations: 1, budget_us: None }] {
        let reference = solve(&skeleton, &clean, mode);
        let limit = p999_joint_step(&skeleton, &reference);
        let with_gaps = solve(&skeleton, &gapped, mode);
        let step = steps(&skeleton, &with_gaps);
        for back in [knee_back, top_back] {
            // The return frame and the ramp after it (0.2 s), with a few frames of margin.
            let worst = step[back..back + 30].iter().copied().fold(0.0, f64::max);
            eprintln!(
                "{mode:?}: sensor back at frame {back}: largest joint step {:.2} mm over the next 30 frames; \
                 99.9th percentile of the uninterrupted run {:.2} mm",
                worst * 1e3,
                limit * 1e3
            );
            assert!(worst <= limit, "{mode:?}: a joint jumped {:.2} mm (limit {:.2} mm)", worst * 1e3, limit * 1e3);
        }
    }
}

/// The fade-in fades in the offline mode: on the frame the knee marker returns, the knee closes only
/// about one ramp step (10 ms / 0.2 s = 5 %) of its distance to the marker, not most of it.
#[test]
fn offline_reentry_closes_the_gap_gradually() {
    let skeleton = humanoid();
    let rate = 100.0;
    let clean = generate_clarinet(&skeleton, 3.0, rate, 6).expect("sample").recording;
    let mut gapped = clean.clone();
    let back = 200;
    cut(&mut gapped, "RKNE", 120..back);
    let postures = solve(&skeleton, &gapped, Mode::Offline { iterations: 20 });
    let recipe = Recipe::load(&root().join("scripts/clarinet.rhai"), &skeleton, &[root().join("scripts")])
        .unwrap_or_else(|e| panic!("{e}"));
    let mut tasks = primo::tasks::TaskSet::new();
    let mut recipe = recipe;
    recipe.install(&mut tasks, &skeleton);
    let knee = recipe.task_handle("knee").expect("knee constraint");
    let Some(primo::tasks::TaskKind::Position { effector, local_offset_m, .. }) =
        tasks.get(knee).map(|t| t.kind.clone())
    else {
        panic!("the knee constraint is a position");
    };
    let mut fk = primo::kinematics::FkBuffer::new(&skeleton);
    let mut marker_point = |p: &Posture| {
        primo::kinematics::forward_kinematics(&skeleton, p, &mut fk);
        fk.point_world(effector, local_offset_m)
    };
    let s = gapped.sensor_index("RKNE").expect("RKNE");
    let gap_before = marker_point(&postures[back - 1]).distance(gapped.sample(back, s).position);
    let gap_after = marker_point(&postures[back]).distance(gapped.sample(back, s).position);
    let closed = 1.0 - gap_after / gap_before;
    // After the ramp (0.2 s = 20 frames, and a few more) the knee is on its marker again, within the
    // constraint's 2 mm tolerance and the marker's noise.
    let settled = back + 25;
    let gap_settled = marker_point(&postures[settled]).distance(gapped.sample(settled, s).position);
    eprintln!(
        "knee marker back: {:.1} mm from its goal before, {:.1} mm after the first frame ({:.0} % closed), \
         {:.1} mm after 25 frames",
        gap_before * 1e3,
        gap_after * 1e3,
        closed * 100.0,
        gap_settled * 1e3
    );
    assert!(gap_before > 0.005, "the gap must have let the knee drift (it drifted {:.1} mm)", gap_before * 1e3);
    assert!(closed < 0.2, "{:.0} % of the gap closed in one frame", closed * 100.0);
    assert!(gap_settled < 0.003, "the knee is still {:.1} mm off its marker after the ramp", gap_settled * 1e3);
}
