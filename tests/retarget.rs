//! Retargeting real clips onto the default humanoid (`primo prior build --skeleton humanoid`), on
//! the corpus in `../shared/data/corpus`; skips, with a message, when it is absent.

use primo::prior::build::{read_clip, retarget};
use std::path::PathBuf;

fn corpus_clip(name: &str) -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/corpus/ccrig").join(name);
    if p.is_file() {
        Some(p)
    } else {
        eprintln!("skipping: {} not found", p.display());
        None
    }
}

/// A corpus clip retargeted onto the default humanoid, as a truth clip to evaluate recipes on.
fn retargeted_truth(name: &str) -> Option<primo::recordings::MotionClip> {
    let path = corpus_clip(name)?;
    let mut humanoid = primo::rig::limits::default_humanoid().expect("humanoid");
    primo::skeleton::aliases::apply_builtin_aliases(&mut humanoid);
    let clip = read_clip(&path, Some(0.01), None).expect("clip reads");
    let (postures, _, _) = retarget(&clip, &humanoid).expect("retargets");
    Some(primo::recordings::MotionClip { skeleton: humanoid, postures, rate_hz: clip.rate_hz })
}

/// The sensors of six_point.rhai (`eval::suite::RECIPES`).
const SIX_POINT: &str = "head=skullbase,lhand=l_wrist,rhand=r_wrist,pelvis=humanoid_root,lfoot=l_ankle,rfoot=r_ankle";

/// six_point's feet (level 1) within tolerance on every frame, and within a millimetre.
fn assert_feet_met(m: &primo::eval::Metrics) {
    let feet = m.levels.iter().find(|l| l.priority == 1).expect("level 1");
    assert_eq!(feet.within_tolerance, 1.0, "the feet missed their goals on some frames: {feet:?}");
    assert!(feet.residual_max < 1e-3, "feet {} off", feet.residual_max);
}

/// `six_point` on corpus clip `clip` retargeted onto the humanoid, with its feet (level 1) asserted
/// met on every frame; `None` (the test skips) when the clip is absent.
fn six_point_retargeted(clip: &str, what: &str) -> Option<primo::eval::Metrics> {
    let truth = retargeted_truth(clip)?;
    let options = primo::eval::EvalOptions { sensors: SIX_POINT.into(), ..Default::default() };
    let m = evaluate(&truth, "six_point.rhai", options);
    eprintln!("six_point on the retargeted {what}: MPJPE {:.2} cm, levels {:?}", m.mpjpe_cm, m.levels);
    assert_feet_met(&m);
    Some(m)
}

/// `recipe` from scripts/ on virtual sensors of `truth`.
fn evaluate(
    truth: &primo::recordings::MotionClip,
    recipe: &str,
    options: primo::eval::EvalOptions,
) -> primo::eval::Metrics {
    let project = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let recipe = project.join("scripts").join(recipe);
    primo::eval::evaluate(truth, &recipe, &[project.join("scripts")], &options).expect("evaluates").prioritized
}

/// Two exports of the same rig (one with a floor-level root bone, one with the hips as root and a
/// bind-pose first frame two metres from the walk that follows, facing away from the humanoid's
/// front): on both, every frame's worst matched joint stays within a few centimetres of its goal
/// (bodies of other proportions cannot do better), and a joint the rigs place differently is left
/// out rather than bending the spine of every frame (before, it pulled every frame about 20 cm).
#[test]
fn corpus_clips_retarget_onto_the_humanoid_within_centimetres() {
    let mut humanoid = primo::rig::limits::default_humanoid().expect("humanoid");
    primo::skeleton::aliases::apply_builtin_aliases(&mut humanoid);
    for name in ["cmu_07_01_ccrig.bvh", "cmu_07_03_ccrig.bvh"] {
        let Some(path) = corpus_clip(name) else { return };
        let clip = read_clip(&path, Some(0.01), None).expect("clip reads");
        let (postures, matched, fit) = retarget(&clip, &humanoid).expect("retargets");
        eprintln!("{name}: {matched} joints, fit {fit:?}");
        assert_eq!(postures.len(), clip.postures.len());
        assert!(matched >= 15, "{name}: {matched} joints matched");
        assert!(fit.mean_worst_m < 0.07, "{name}: worst joint {:.3} m on average", fit.mean_worst_m);
        assert!(fit.max_worst_m < 0.12, "{name}: worst joint {:.3} m on some frame", fit.max_worst_m);
        assert!(fit.left_out.len() <= 2, "{name}: left out {:?}", fit.left_out);
    }
}

/// The same bind-pose-first clip retargeted onto the humanoid and solved by `six_point` from the
/// truth's sensors. The humanoid faces +Y; the performer faces half round from it. The first frame
/// turns the body to the sensors before it solves (`solver::align::face_goals`); without that, the
/// solve from the neutral pose settled in a twisted body with the feet (level 1) about a metre off,
/// on every frame (MPJPE 70 to 90 cm on this clip).
#[test]
fn a_performer_facing_away_from_the_humanoid_is_solved_from_the_first_frame() {
    let Some(m) = six_point_retargeted("cmu_07_03_ccrig.bvh", "clip") else { return };
    assert!(m.mpjpe_cm < 3.0, "MPJPE {} cm", m.mpjpe_cm);
}

/// A climbing clip (hands raised) retargeted onto the humanoid, solved by `vr_three_point`: the
/// first frame turns the body half round to the head tracker, which leaves each hand's goal
/// orientation about half a turn from the neutral pose's. Solving the pose goals as positions
/// first (`session::positions_first`) reaches them; before, the hands' level was met on no frame
/// (MPJPE about 50 cm over these frames).
#[test]
fn raised_hands_are_reached_after_the_first_frame_turns_the_body() {
    let Some(truth) = retargeted_truth("cmu_01_01_ccrig.bvh") else { return };
    let options = primo::eval::EvalOptions {
        sensors: "head=skullbase,lhand=l_wrist,rhand=r_wrist".into(),
        frames: Some(60),
        ..Default::default()
    };
    let m = &evaluate(&truth, "vr_three_point.rhai", options);
    eprintln!("vr_three_point on the retargeted climb: MPJPE {:.2} cm, levels {:?}", m.mpjpe_cm, m.levels);
    for level in &m.levels {
        assert_eq!(level.within_tolerance, 1.0, "level {} missed on some frames", level.priority);
    }
    assert!(m.mpjpe_cm < 12.0, "MPJPE {} cm", m.mpjpe_cm);
}

/// A dance clip retargeted onto the humanoid, solved by `six_point`: on some frames the spine and
/// the legs are at their limits, and the lower levels' share of each step drove joints into their
/// limits, the clamping loop took them from every level, and the next step freed them again; the
/// feet (level 1) stood still up to 12.7 mm off until the solve stopped as stable. After such a
/// stall the solver solves the levels down to the unmet one alone (`solver::solve`), and the feet
/// are met on every frame.
#[test]
fn a_stall_at_the_limits_does_not_leave_the_feet_off() {
    // (skips inside when the clip is absent)
    six_point_retargeted("cmu_05_16_ccrig.bvh", "dance");
}

/// A wide lunge retargeted onto the humanoid (`cmu_05_06`, frame 234: the ankles 1.34 m apart, the
/// root at the straight leg's reach from one of them), solved by `six_point`: warm-started from the
/// frame before, the body stood in a basin where a knee on its extension limit clamped away every
/// step towards the feet's goals, which stayed 42.5 mm off. Offline, such a frame is solved again
/// from the neutral pose and the better solve kept (`session::restart_from_neutral`); the feet are
/// then met on every frame.
#[test]
fn a_lunge_the_warm_start_cannot_reach_is_solved_from_the_neutral_pose() {
    let Some(m) = six_point_retargeted("cmu_05_06_ccrig.bvh", "lunge") else { return };
    assert!(m.mpjpe_cm < 3.0, "MPJPE {} cm", m.mpjpe_cm);
}
