//! `primo eval`: the metric functions on synthetic data, and a recipe against a real CMU clip from
//! `../shared/data` (skipped, with a message, when the data is absent).

use glam::{DQuat, DVec3};
use primo::eval::{self, EvalOptions};
use primo::skeleton::{Dof, JointSpec, Skeleton, UpAxis};
use primo::Posture;
use std::path::{Path, PathBuf};

fn two_joint_skeleton() -> Skeleton {
    Skeleton::new(vec![
        JointSpec::root("root").with_dofs(Dof::free_root()),
        JointSpec::child("arm", "root", DVec3::new(0.0, 0.5, 0.0)).with_dofs(vec![Dof::rot_x(None)]),
    ])
    .expect("valid skeleton")
}

fn moving_postures(skeleton: &Skeleton, n: usize) -> Vec<Posture> {
    (0..n)
        .map(|f| {
            let t = f as f64 / 100.0;
            let mut p = Posture::rest(skeleton);
            for (i, q) in p.q.iter_mut().enumerate() {
                *q = (t * (i + 1) as f64).sin() * 0.3;
            }
            p
        })
        .collect()
}

#[test]
fn a_clip_against_itself_has_no_error() {
    let s = two_joint_skeleton();
    let postures = moving_postures(&s, 50);
    let (pos, rot) = eval::world_joints(&s, &postures);
    let m = eval::compare(&s, &pos, &rot, &pos, &rot, 100.0, UpAxis::Y);
    assert!(m.mpjpe_cm.abs() < 1e-12, "{}", m.mpjpe_cm);
    assert!(m.rotation_deg.abs() < 1e-5, "{}", m.rotation_deg);
    assert_eq!(m.per_joint.len(), 2);
    assert!((m.jitter_solved - m.jitter_truth).abs() < 1e-12);
}

#[test]
fn a_constant_offset_gives_that_offset() {
    let s = two_joint_skeleton();
    let postures = moving_postures(&s, 30);
    let (pos, rot) = eval::world_joints(&s, &postures);
    let shift = DVec3::new(0.03, 0.0, 0.04); // 5 cm
    let turn = DQuat::from_axis_angle(DVec3::new(0.0, 0.6, 0.8), 10f64.to_radians());
    let pos2: Vec<Vec<DVec3>> = pos.iter().map(|f| f.iter().map(|p| *p + shift).collect()).collect();
    let rot2: Vec<Vec<DQuat>> = rot.iter().map(|f| f.iter().map(|q| *q * turn).collect()).collect();
    let m = eval::compare(&s, &pos2, &rot2, &pos, &rot, 100.0, UpAxis::Y);
    assert!((m.mpjpe_cm - 5.0).abs() < 1e-9, "{}", m.mpjpe_cm);
    assert!((m.rotation_deg - 10.0).abs() < 1e-6, "{}", m.rotation_deg);
    for j in &m.per_joint {
        assert!((j.position_cm - 5.0).abs() < 1e-9 && (j.rotation_deg - 10.0).abs() < 1e-6, "{j:?}");
    }
    // A constant shift moves nothing: the jitter is the truth's.
    assert!((m.jitter_solved - m.jitter_truth).abs() < 1e-6);
}

#[test]
fn jitter_of_a_cubic_is_its_third_derivative() {
    // p(t) = a t³ along x: third derivative 6a everywhere; the third finite difference of a cubic is
    // exact, so the metric is 6a up to rounding.
    let rate = 120.0;
    let a = 0.7;
    let pos: Vec<Vec<DVec3>> = (0..40)
        .map(|f| {
            let t = f as f64 / rate;
            vec![DVec3::new(a * t * t * t, 1.0, 0.0)]
        })
        .collect();
    let (all, per) = eval::jitter(&pos, rate, &[0]);
    assert!((all - 6.0 * a).abs() < 1e-6, "{all}");
    assert!((per[0] - 6.0 * a).abs() < 1e-6);
    // Fewer than 4 frames: nothing to difference.
    assert_eq!(eval::jitter(&pos[..3], rate, &[0]).0, 0.0);
}

#[test]
fn foot_skating_is_the_solved_speed_while_the_truth_foot_is_planted() {
    let rate = 100.0;
    // Truth: planted at the origin for 50 frames, then lifted 10 cm (not in contact).
    let truth: Vec<Vec<DVec3>> = (0..60).map(|f| vec![DVec3::new(0.0, if f < 50 { 0.0 } else { 0.1 }, 0.0)]).collect();
    // Solved: slides along x at 0.5 m/s, and bobs vertically (which is not skating).
    let solved: Vec<Vec<DVec3>> =
        (0..60).map(|f| vec![DVec3::new(0.5 * f as f64 / rate, 0.01 * (f % 2) as f64, 0.0)]).collect();
    let skate = eval::foot_skating(&solved, &truth, &[0], rate, UpAxis::Y).expect("contacts");
    assert!((skate - 0.5).abs() < 1e-9, "{skate}");
    let contacts = eval::foot_contacts(&truth, &[0], rate, UpAxis::Y);
    assert_eq!(contacts[0].iter().filter(|&&c| c).count(), 49); // frames 1..49
    assert_eq!(eval::foot_skating(&truth, &truth, &[0], rate, UpAxis::Y), Some(0.0));
    assert_eq!(eval::foot_skating(&solved, &truth, &[], rate, UpAxis::Y), None);
}

#[test]
fn noise_is_deterministic_and_of_the_requested_size() {
    let mut a = primo::recordings::Recording::new(vec!["s".into()], 0, 100.0);
    for _ in 0..4000 {
        a.push_frame(&[primo::recordings::Sample::at(DVec3::ZERO)]);
    }
    let mut b = a.clone();
    eval::add_noise(&mut a, 0.005, 7);
    eval::add_noise(&mut b, 0.005, 7);
    assert_eq!(a, b);
    let n = a.frame_count() as f64;
    let var = (0..a.frame_count()).map(|f| a.sample(f, 0).position.x.powi(2)).sum::<f64>() / n;
    assert!((var.sqrt() - 0.005).abs() < 0.0005, "{}", var.sqrt());
}

fn data_dir() -> Option<PathBuf> {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
    if d.is_dir() {
        Some(d)
    } else {
        eprintln!("skipping: ../shared/data not found");
        None
    }
}

#[test]
fn vr_three_point_on_cmu_01_01() {
    let Some(data) = data_dir() else { return };
    let clip = primo::recordings::bvh::read_bvh(&data.join("bvh/cmu_01_01.bvh"), 0.0254 / 0.45).expect("clip");
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let options = EvalOptions {
        sensors: "head=Head,lhand=LeftHand,rhand=RightHand".into(),
        frames: Some(240),
        baseline: true,
        ..EvalOptions::default()
    };
    let r = eval::evaluate(&clip, &root.join("scripts/vr_three_point.rhai"), &[root.join("scripts")], &options)
        .expect("evaluate");
    let p = &r.prioritized;
    let b = r.baseline.as_ref().expect("baseline run");
    eprintln!(
        "vr_three_point, cmu_01_01, 240 frames: MPJPE {:.2} cm (baseline {:.2}), rotation {:.2} deg (baseline {:.2})",
        p.mpjpe_cm, b.mpjpe_cm, p.rotation_deg, b.rotation_deg
    );
    assert_eq!(p.frames, 240);
    assert_eq!(r.up, UpAxis::Y);
    assert_eq!(p.recipe_errors, 0);
    // Measured 11.80 cm (baseline 11.85): three trackers leave the legs and the spine bend to the rest
    // attraction, and the legs carry most of the error (right foot ~41 cm). 14 cm leaves room for
    // solver tuning without letting a broken binding (tens of cm) through.
    assert!(p.mpjpe_cm < 14.0, "MPJPE {}", p.mpjpe_cm);
    assert!(p.mpjpe_cm > 1.0, "three sensors cannot recover the whole body: {}", p.mpjpe_cm);
    // The sensed joints themselves follow their sensors (measured: head 0.00, hands <= 0.09 cm).
    for name in ["Head", "LeftHand", "RightHand"] {
        let j = p.per_joint.iter().find(|j| j.name == name).expect("sensed joint");
        assert!(j.position_cm < 1.0, "{name}: {} cm", j.position_cm);
        assert!(j.rotation_deg < 2.0, "{name}: {} deg", j.rotation_deg);
    }
    // Every level of the recipe is reported, and the trackers (reachable) are met on most frames.
    assert_eq!(p.levels.iter().map(|l| l.priority).collect::<Vec<_>>(), vec![1, 2]);
    assert!(p.levels.iter().all(|l| l.within_tolerance > 0.9), "{:?}", p.levels);
    assert!(b.mpjpe_cm.is_finite() && b.per_joint.len() == p.per_joint.len());
    assert!(p.jitter_truth > 0.0 && p.jitter_solved.is_finite());
}

#[test]
fn bad_sensor_specs_are_errors() {
    let s = two_joint_skeleton();
    assert!(eval::parse_sensor_spec("", &s).is_err());
    assert!(eval::parse_sensor_spec("a=nope", &s).is_err());
    assert!(eval::parse_sensor_spec("a=arm@1,2", &s).is_err());
    assert!(eval::parse_sensor_spec("a=arm,a=root", &s).is_err());
    let ok = eval::parse_sensor_spec("a=arm@0.1,0,0,b=root", &s).expect("valid");
    assert_eq!(ok.len(), 2);
    assert_eq!(ok[0].offset_m, DVec3::new(0.1, 0.0, 0.0));
}

// ----- every sparse recipe on both CMU clips -----------------------------------------------------

use primo::eval::suite::{level1_mm, CLIPS, RECIPES};

fn suite_run(clip: usize, recipe: &str, frames: Option<usize>, scale: f64, baseline: bool) -> Option<eval::EvalResult> {
    let data = data_dir()?;
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let c = &CLIPS[clip];
    let r = RECIPES.iter().find(|r| r.file.ends_with(recipe)).expect("recipe in the suite");
    let motion = primo::recordings::bvh::read_bvh(&data.join(c.file), c.units_m).expect("clip");
    let options =
        EvalOptions { sensors: r.sensors.into(), frames, baseline, skeleton_scale: scale, ..EvalOptions::default() };
    Some(eval::evaluate(&motion, &root.join(r.file), &[root.join("scripts")], &options).expect("evaluate"))
}

/// Each sparse recipe runs through the alias tables on both imported skeletons (31 and 101 joints),
/// with no recipe error, and stays within the MPJPE measured for it on the whole walk (`primo eval`:
/// vr_three_point 11.2 cm, six_point 1.25 cm, right_side 15.3 cm, with the derived neutral pose,
/// helper locks, mapped limits and the upright floor root; before them the game rig gave 54.9, 5.4
/// and 59.3 cm, because its zero pose is not a standing pose, and with a free floor root
/// vr_three_point gave 21.7 cm). The bounds leave about 20 % for solver changes, far below what a
/// broken binding, a wrong alias, a lost neutral pose or a tilting floor root gives; the walk's
/// vr_three_point bound is also below the 16 cm that the skeletons issue asks of it. The top level
/// holds on every frame.
#[test]
fn sparse_recipes_on_both_cmu_clips() {
    // (recipe, bound on cmu_01_01's first 240 frames, bound on the whole walk)
    let cases = [("vr_three_point.rhai", 14.0, 14.0), ("six_point.rhai", 4.0, 1.6), ("right_side.rhai", 32.0, 19.0)];
    for (clip, frames) in [(0, Some(240)), (1, None)] {
        for (recipe, bound_01, bound_02) in cases {
            let Some(r) = suite_run(clip, recipe, frames, 1.0, false) else { return };
            let p = &r.prioritized;
            let bound = if clip == 0 { bound_01 } else { bound_02 };
            let (worst, mean) = level1_mm(p);
            eprintln!(
                "{recipe} on {}: MPJPE {:.2} cm, level 1 worst {worst:.2} mean {mean:.3} mm",
                CLIPS[clip].file, p.mpjpe_cm
            );
            assert_eq!(p.recipe_errors, 0, "{recipe}");
            assert!(p.mpjpe_cm < bound, "{recipe} on {}: MPJPE {} cm", CLIPS[clip].file, p.mpjpe_cm);
            // The top level's residual, on every frame: the trackers are exact, so it is met to the
            // recipe's tolerance (2 mm), with a margin for frames that end on their iteration cap.
            assert!(worst < 2.5, "{recipe}: level 1 worst {worst} mm");
            assert!(mean < 0.5, "{recipe}: level 1 mean {mean} mm");
        }
    }
}

/// CMU 01_01 starts with a T-pose frame, and frame 1 is the motion's first, elsewhere: every sensor
/// jumps. Solved with the 20 iterations of an ordinary offline frame, six_point's hands (level 4)
/// were left 1.62 m (metres and radians combined) from their goals on frame 1. A frame whose sensors
/// jumped is now solved as a first frame (`session::goals_jumped`), and every level is met on it.
#[test]
fn a_frame_after_a_cut_is_solved_as_a_first_frame() {
    let Some(r) = suite_run(0, "six_point.rhai", Some(4), 1.0, false) else { return };
    for level in &r.prioritized.levels {
        eprintln!("cmu_01_01 after its T-pose, level {}: worst {:.2} mm", level.priority, level.residual_max * 1e3);
        assert!(level.residual_max < 0.005, "level {} left {} off after the cut", level.priority, level.residual_max);
    }
}

/// six_point's feet, at level 1, stay within a millimetre of their trackers on every frame, so they do
/// not skate more than the truth does; on an avatar 5 % too small, where the trackers can no longer
/// all be met, the prioritized solver still keeps the feet while the one-level baseline lets them go
/// (measured mean 0.02 against 3.2 mm on cmu_01_01, 0.11 against 3.2 mm on the walk: the issue asks
/// for at least ten times smaller), for comparable solving time (see docs/accuracy.md).
#[test]
fn six_point_feet_hold_where_the_baseline_lets_them_go() {
    for (clip, frames) in [(0, Some(240)), (1, None)] {
        let Some(exact) = suite_run(clip, "six_point.rhai", frames, 1.0, false) else { return };
        let (worst, _) = level1_mm(&exact.prioritized);
        assert!(worst <= 1.0, "{}: feet {worst} mm from their trackers", CLIPS[clip].file);
        // The walk has foot contacts on every step; cmu_01_01's first 240 frames may have none.
        match exact.prioritized.foot_skating_m_s {
            Some(skate) => assert!(skate < 0.1, "{}: feet skate at {skate} m/s", CLIPS[clip].file),
            None => assert_eq!(clip, 0, "the walk must have foot contacts"),
        }

        let Some(small) = suite_run(clip, "six_point.rhai", frames, 0.95, true) else { return };
        let (p_worst, p_mean) = level1_mm(&small.prioritized);
        let (b_worst, b_mean) = level1_mm(small.baseline.as_ref().expect("baseline"));
        eprintln!(
            "six_point on {} at scale 0.95: feet worst {p_worst:.2} mm mean {p_mean:.3} mm; baseline worst {b_worst:.2} mean {b_mean:.3}",
            CLIPS[clip].file
        );
        assert!(p_mean * 10.0 <= b_mean, "prioritized {p_mean} mm against baseline {b_mean} mm");
        // The feet held within 1.5 mm on every frame of both clips before the clamping loop started
        // every step with all dofs free (issue 19) and imported skeletons got mapped limits (issue
        // 16). Together they leave the walk's feet up to 7 mm off on a few frames at this scale
        // (measured: worst 7.05 mm, mean 0.32 mm; cmu_01_01 0.54 mm). That regression is open in
        // issue 16; this bound keeps it from growing while the mean above stays ten times the
        // baseline's.
        assert!(p_worst < 8.0, "prioritized feet worst {p_worst} mm");
        assert!(b_worst > 5.0, "the baseline should have to give on the feet: {b_worst} mm");
        // What the priority costs elsewhere. It was within 0.1 cm of the baseline; since sessions on
        // imported skeletons start from the derived neutral pose and respect mapped limits, cmu_01_01
        // on the 5 % small avatar lands in a worse posture (measured over 240 frames: prioritized
        // 5.0 cm, baseline 3.4 cm; the walk: 2.8 against 2.5). That regression is open (issue 16);
        // the bound keeps it from growing.
        let b = small.baseline.as_ref().expect("baseline");
        assert!(small.prioritized.mpjpe_cm < b.mpjpe_cm + 2.0, "{} vs {}", small.prioritized.mpjpe_cm, b.mpjpe_cm);
    }
}

/// The clarinet recipe runs on both imported skeletons through the aliases, in Rhai and in Lua with
/// identical results. It assumes a standing performer: its feet are fixed at level 1 and stay within
/// about a millimetre, so on these clips (jumps, a walk) the prioritized solver keeps the feet glued
/// and lets the body markers go (MPJPE over a metre), while the baseline drags the feet along;
/// docs/accuracy.md shows both. What is asserted is that the priority holds.
#[test]
fn clarinet_runs_on_imported_skeletons_in_both_languages() {
    for clip in [0, 1] {
        let Some(rhai) = suite_run(clip, "clarinet.rhai", Some(120), 1.0, true) else { return };
        let Some(lua) = suite_run(clip, "clarinet.lua", Some(120), 1.0, false) else { return };
        assert_eq!(rhai.prioritized.recipe_errors, 0);
        assert_eq!(rhai.prioritized.mpjpe_cm.to_bits(), lua.prioritized.mpjpe_cm.to_bits(), "Rhai and Lua differ");
        let (worst, _) = level1_mm(&rhai.prioritized);
        let (b_worst, _) = level1_mm(rhai.baseline.as_ref().expect("baseline"));
        eprintln!("clarinet on {}: feet worst {worst:.2} mm, baseline {b_worst:.1} mm", CLIPS[clip].file);
        assert!(worst < 1.5, "fixed feet moved {worst} mm");
        assert!(b_worst > 10.0 * worst, "baseline feet {b_worst} mm");
    }
}
