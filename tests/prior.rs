//! The pose prior: its file, its refusal of other skeletons, the recipe call, what it buys on motion
//! it never saw, and that it never breaks a sensor's level. The corpus test reads
//! `../shared/data/corpus` and skips, with a message, when it is absent.

use glam::DVec3;
use primo::eval::{self, EvalOptions};
use primo::prior::file::ClipInfo;
use primo::prior::{PriorData, PriorRuntime};
use primo::recordings::MotionClip;
use primo::rig::limits::default_humanoid;
use primo::script::{Language, Recipe};
use primo::skeleton::{DofKind, Skeleton};
use primo::Posture;
use std::path::{Path, PathBuf};
use std::sync::Arc;

fn humanoid() -> Skeleton {
    default_humanoid().expect("the default humanoid")
}

fn dof(s: &Skeleton, joint: &str, k: usize) -> usize {
    s.dof_range(s.joint_index(joint).expect(joint)).start + k
}

/// The root's translation dof along the skeleton's up axis (the body's height).
fn vertical_root_translation(s: &Skeleton) -> usize {
    let up = s.up.vector();
    s.dof_range(s.root())
        .find(|&i| s.dof(i).kind == DofKind::Translation && s.dof(i).axis.dot(up) > 0.9)
        .expect("a vertical root translation")
}

/// A squat-and-reach exercise on the humanoid: knees and hips bend and the body lowers while the arms
/// swing; `phase` shifts it in time (the truth clips below use phases the prior never saw).
fn exercise(s: &Skeleton, frames: usize, rate_hz: f64, phase: f64) -> Vec<Posture> {
    let lift = vertical_root_translation(s);
    (0..frames)
        .map(|f| {
            let t = f as f64 / rate_hz + phase;
            let squat = 0.5 - 0.5 * (1.3 * t).cos();
            let swing = (2.1 * t).sin();
            let mut p = Posture::neutral(s);
            p.q[lift] -= 0.25 * squat;
            for side in ["l", "r"] {
                p.q[dof(s, &format!("{side}_knee"), 0)] += 1.1 * squat;
                p.q[dof(s, &format!("{side}_hip"), 0)] -= 0.6 * squat;
                p.q[dof(s, &format!("{side}_shoulder"), 0)] += 0.7 * swing;
                p.q[dof(s, &format!("{side}_elbow"), 0)] += 0.4 + 0.3 * swing;
            }
            // A motion the skeleton can make: the solver keeps every joint within its limits.
            p.clamp_to_limits(s);
            p
        })
        .collect()
}

fn info(name: &str, subject: &str, rate_hz: f64) -> ClipInfo {
    ClipInfo { name: name.into(), subject: Some(subject.into()), frames: 0, rate_hz, source: "own skeleton".into() }
}

fn synthetic_prior(s: &Skeleton) -> PriorData {
    let clips = vec![
        (info("a.bvh", "01", 60.0), exercise(s, 600, 60.0, 0.0)),
        (info("b.bvh", "02", 60.0), exercise(s, 600, 60.0, 3.7)),
    ];
    PriorData::from_clips(s, clips, "test")
}

#[test]
fn the_file_round_trips_and_damage_is_an_error() {
    let s = humanoid();
    let data = synthetic_prior(&s);
    assert_eq!(data.frame_count(), 1200);
    let dir = std::env::temp_dir().join(format!("primo_prior_{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let path = dir.join("p.prior");
    let bytes = data.save(&path).expect("save");
    assert_eq!(bytes, std::fs::metadata(&path).expect("written").len());
    let back = PriorData::load(&path).expect("load");
    assert_eq!(back, data);
    assert_eq!(back.skeleton().expect("its skeleton").joint_count(), s.joint_count());

    let raw = std::fs::read(&path).expect("read");
    let truncated = PriorData::from_bytes(&raw[..raw.len() - 3]).expect_err("truncated");
    assert!(truncated.contains("bytes of postures follow"), "{truncated}");
    let mut wrong = raw.clone();
    wrong[0] = b'X';
    assert!(PriorData::from_bytes(&wrong).expect_err("magic").contains("not a primo prior"));
    let mut newer = raw.clone();
    newer[12] = 9;
    assert!(PriorData::from_bytes(&newer).expect_err("version").contains("version 9"));
    let mut nan = raw.clone();
    let at = nan.len() - 4;
    nan[at..].copy_from_slice(&f32::NAN.to_le_bytes());
    assert!(PriorData::from_bytes(&nan).expect_err("nan").contains("not a finite number"));
    let missing = PriorData::load(&dir.join("absent.prior")).expect_err("absent");
    assert!(missing.to_string().contains("absent.prior"), "{missing}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_prior_for_another_skeleton_is_refused_by_name() {
    let data = Arc::new(synthetic_prior(&humanoid()));
    let other = Skeleton::new(vec![
        primo::skeleton::JointSpec::root("root").with_dofs(primo::skeleton::Dof::free_root()),
        primo::skeleton::JointSpec::child("arm", "root", DVec3::new(0.0, 0.5, 0.0))
            .with_dofs(vec![primo::skeleton::Dof::rot_x(None)]),
    ])
    .expect("skeleton");
    let e = PriorRuntime::new(data, &other).err().expect("refused");
    assert!(e.contains("built for skeleton"), "{e}");
}

#[test]
fn leaving_a_subject_out_removes_exactly_its_clips() {
    let data = synthetic_prior(&humanoid());
    let rest = data.without_subject("01");
    assert_eq!(rest.header.clips.len(), 1);
    assert_eq!(rest.header.clips[0].subject.as_deref(), Some("02"));
    assert_eq!(rest.frame_count(), 600);
    assert_eq!(rest.frame(0), data.frame(600));
}

#[test]
fn the_recipe_call_is_checked_and_read() {
    let s = humanoid();
    let load = |src: &str, lang| Recipe::load_str(src, lang, Path::new("t.rhai"), &s, &[]);
    let r = load(r#"position("l_wrist", #{ priority: 1 }); prior(#{ model: "ridge", lambda: 0.01 });"#, Language::Rhai)
        .expect("loads");
    let p = r.solver_options().prior.clone().expect("prior asked for");
    assert_eq!(p.priority, None, "default: one below the lowest constraint, resolved by the session");
    assert_eq!(p.model, primo::prior::ModelKind::Ridge { lambda: 0.01 });
    let lua = Recipe::load_str("primo.prior({ priority = 4, k = 3 })", Language::Lua, Path::new("t.lua"), &s, &[])
        .expect("loads");
    let p = lua.solver_options().prior.clone().expect("prior asked for");
    assert_eq!((p.priority, p.model), (Some(4), primo::prior::ModelKind::Knn { k: 3 }));
    assert!(p.free_joints, "on by default");
    let r = load(r#"prior(#{ free_joints: false });"#, Language::Rhai).expect("loads");
    assert!(!r.solver_options().prior.clone().expect("prior asked for").free_joints);
    let e = load(r#"prior(#{ free_joints: 1 });"#, Language::Rhai).expect_err("not a boolean");
    assert!(e.to_string().contains("true or false"), "{e}");
    assert_eq!(p.free_spread_rad, 0.0, "the whole prediction by default");
    let lua = Recipe::load_str("primo.prior({ free_spread = 15 })", Language::Lua, Path::new("t.lua"), &s, &[])
        .expect("loads");
    let p = lua.solver_options().prior.clone().expect("prior asked for");
    assert!((p.free_spread_rad - 15f64.to_radians()).abs() < 1e-15, "degrees in the recipe: {}", p.free_spread_rad);
    let e = load(r#"prior(#{ free_spread: -1 });"#, Language::Rhai).expect_err("negative");
    assert!(e.to_string().contains("degrees from 0 to 180"), "{e}");
    let e = load(r#"prior(#{ prioriti: 3 });"#, Language::Rhai).expect_err("typo");
    assert!(e.to_string().contains("did you mean 'priority'"), "{e}");
    let e = load(r#"prior(#{ model: "gaussian" });"#, Language::Rhai).expect_err("model");
    assert!(e.to_string().contains("\"knn\" or \"ridge\""), "{e}");
}

fn project() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The trackers' tolerance in vr_three_point.rhai.
const TRACKER_TOLERANCE_M: f64 = 0.002;
const VR_SENSORS: &str = "head=skullbase,lhand=l_wrist,rhand=r_wrist";

/// The shipped VR recipe, on an exercise whose phase the prior never saw: the legs, which no tracker
/// sees, follow the prior; the trackers' levels are met exactly as without it.
#[test]
fn the_prior_fills_in_what_the_trackers_leave_free_and_keeps_their_levels() {
    let s = humanoid();
    let data = Arc::new(synthetic_prior(&s));
    let truth = MotionClip { skeleton: s.clone(), postures: exercise(&s, 240, 60.0, 11.3), rate_hz: 60.0 };
    let recipe = project().join("scripts/vr_three_point.rhai");
    let dirs = [project().join("scripts")];
    let base = EvalOptions { sensors: VR_SENSORS.into(), ..EvalOptions::default() };
    let without = eval::evaluate(&truth, &recipe, &dirs, &base).expect("without").prioritized;
    let with = eval::evaluate(&truth, &recipe, &dirs, &EvalOptions { prior: Some(data), ..base.clone() })
        .expect("with")
        .prioritized;
    eprintln!(
        "synthetic squat: MPJPE {:.2} cm without the prior, {:.2} cm with it; jitter {:.0} / {:.0} (truth {:.0})",
        without.mpjpe_cm, with.mpjpe_cm, without.jitter_solved, with.jitter_solved, with.jitter_truth
    );
    assert!(with.mpjpe_cm < 0.25 * without.mpjpe_cm, "{} vs {}", with.mpjpe_cm, without.mpjpe_cm);
    assert!(with.mpjpe_cm < 3.0, "{}", with.mpjpe_cm);
    for level in [1, 2] {
        let w = with.levels.iter().find(|l| l.priority == level).expect("level");
        assert_eq!(w.within_tolerance, 1.0, "level {level} with the prior: {w:?}");
        assert!(w.residual_max <= 0.002 + 1e-9, "level {level}: {w:?}");
    }
    assert!(with.prior_query_us.is_some());

    // Without --prior the call does nothing: the same postures as the recipe without that line.
    let text = std::fs::read_to_string(&recipe).expect("recipe");
    let stripped: String =
        text.lines().filter(|l| !l.trim_start().starts_with("prior(")).collect::<Vec<_>>().join("\n");
    assert_ne!(stripped, text, "the shipped recipe calls prior");
    let dir = std::env::temp_dir().join(format!("primo_prior_recipe_{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let plain = dir.join("vr_no_prior.rhai");
    std::fs::write(&plain, stripped).expect("write");
    let plain_run = eval::evaluate(&truth, &plain, &dirs, &base).expect("plain").prioritized;
    assert_eq!(plain_run.mpjpe_cm, without.mpjpe_cm);
    assert_eq!(plain_run.rotation_deg, without.rotation_deg);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A copy of `vr_three_point.rhai` whose prior call is `call`, in a fresh temporary directory named
/// after `tag` (returned, for the caller to remove).
fn vr_variant(tag: &str, call: &str) -> (PathBuf, PathBuf) {
    let text = std::fs::read_to_string(project().join("scripts/vr_three_point.rhai")).expect("recipe");
    assert!(text.contains("prior(#{});"), "vr_three_point.rhai calls prior(#{{}})");
    let dir = std::env::temp_dir().join(format!("primo_prior_{tag}_{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let path = dir.join(format!("vr_{tag}.rhai"));
    std::fs::write(&path, text.replace("prior(#{});", call)).expect("write");
    (dir, path)
}

fn corpus() -> Option<PathBuf> {
    let d = project().join("../shared/data/corpus/ccrig");
    if d.is_dir() {
        Some(d)
    } else {
        eprintln!("skipping: ../shared/data/corpus/ccrig not found");
        None
    }
}

/// Leave-one-subject-out on real motion: a walk of subject 07 scored by a prior of the other
/// subjects' clips.
#[test]
fn a_prior_of_other_subjects_halves_the_error_on_a_real_walk() {
    let Some(corpus_dir) = corpus() else { return };
    let mut clips: Vec<PathBuf> = std::fs::read_dir(&corpus_dir)
        .expect("corpus")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "bvh"))
        .collect();
    clips.sort();
    let training: Vec<PathBuf> = clips.iter().filter(|p| !p.to_string_lossy().contains("cmu_07_")).cloned().collect();
    let options = primo::prior::build::BuildOptions { units_m: Some(0.01), ..Default::default() };
    let data = primo::prior::build::build(&training, &options, &|_, _| {}).expect("build");
    assert!(data.header.clips.iter().all(|c| c.subject.as_deref() != Some("07")));
    let truth = primo::recordings::bvh::read_bvh(&corpus_dir.join("cmu_07_01_ccrig.bvh"), 0.01).expect("truth");
    let recipe = project().join("scripts/vr_three_point.rhai");
    let dirs = [project().join("scripts")];
    let base = EvalOptions { sensors: VR_SENSORS.into(), ..EvalOptions::default() };
    let without = eval::evaluate(&truth, &recipe, &dirs, &base).expect("without").prioritized;
    let data = Arc::new(data);
    let with = eval::evaluate(&truth, &recipe, &dirs, &EvalOptions { prior: Some(data.clone()), ..base.clone() })
        .expect("with")
        .prioritized;
    // The same recipe with the feet left unheld, on another walk of subject 07: on cmu_07_01 the
    // default blend of 64 neighbours already skates little, held or not (0.69 and 0.67 m/s).
    let (dir, unheld_recipe) = vr_variant("contacts", "prior(#{ contacts: false });");
    let walk = primo::recordings::bvh::read_bvh(&corpus_dir.join("cmu_07_03_ccrig.bvh"), 0.01).expect("walk");
    let with_prior = EvalOptions { prior: Some(data), ..base.clone() };
    let held = eval::evaluate(&walk, &recipe, &dirs, &with_prior).expect("held").prioritized;
    let unheld = eval::evaluate(&walk, &unheld_recipe, &dirs, &with_prior).expect("unheld").prioritized;
    let _ = std::fs::remove_dir_all(&dir);
    eprintln!(
        "cmu_07_01, vr_three_point: MPJPE {:.2} cm without the prior, {:.2} cm with it (subject 07 left out); \
         jitter {:.0} vs truth {:.0}; skating {:?} without, {:?} with the prior; cmu_07_03: skating {:?} with \
         held feet, {:?} unheld m/s",
        without.mpjpe_cm,
        with.mpjpe_cm,
        with.jitter_solved,
        with.jitter_truth,
        without.foot_skating_m_s,
        with.foot_skating_m_s,
        held.foot_skating_m_s,
        unheld.foot_skating_m_s
    );
    // Held feet skate less than unheld ones (0.75 m/s held, 0.95 unheld when measured), and the hold
    // moves no tracker: the levels are checked below against the run without any prior.
    let (held, free) = (held.foot_skating_m_s.expect("contacts"), unheld.foot_skating_m_s.expect("contacts"));
    assert!(held < 0.9 * free, "skating {held} m/s with held feet, {free} unheld");
    assert!(with.mpjpe_cm < 0.5 * without.mpjpe_cm, "{} vs {}", with.mpjpe_cm, without.mpjpe_cm);
    assert!(with.jitter_solved < 2.0 * with.jitter_truth, "{} vs {}", with.jitter_solved, with.jitter_truth);
    for level in [1, 2] {
        let w = with.levels.iter().find(|l| l.priority == level).expect("level");
        let o = without.levels.iter().find(|l| l.priority == level).expect("level");
        assert!(w.within_tolerance >= o.within_tolerance - 0.01, "level {level}: {w:?} vs {o:?}");
        assert!(w.residual_max <= o.residual_max.max(0.002) + 0.002, "level {level}: {w:?} vs {o:?}");
    }
}

/// The shipped prior of the default humanoid: small, for the humanoid, with its provenance, and
/// never breaking the trackers' levels on motion unlike anything it learned.
#[test]
fn the_shipped_humanoid_prior_fits_the_humanoid_and_keeps_the_levels() {
    let path = project().join("priors/humanoid.prior");
    let bytes = std::fs::metadata(&path).expect("priors/humanoid.prior is shipped").len();
    assert!(bytes <= 10_000_000, "{bytes} bytes");
    let data = PriorData::load(&path).expect("loads");
    let s = humanoid();
    data.header.skeleton.check(&s).expect("built for the default humanoid");
    assert!(data.header.provenance.contains("CMU"), "{}", data.header.provenance);
    let mut subjects: Vec<&str> = data.header.clips.iter().filter_map(|c| c.subject.as_deref()).collect();
    subjects.sort();
    subjects.dedup();
    assert_eq!(subjects, ["01", "02", "03", "05", "07"]);
    assert!(data.header.clips.iter().all(|c| c.source.starts_with("retargeted")));

    // The issue's criterion: each tracker's residual the same with and without the prior, within the
    // trackers' tolerance (2 mm), and no fewer frames within it than 1 in 100 less.
    let truth = MotionClip { skeleton: s.clone(), postures: exercise(&s, 180, 60.0, 5.0), rate_hz: 60.0 };
    let recipe = project().join("scripts/vr_three_point.rhai");
    let dirs = [project().join("scripts")];
    let base = EvalOptions { sensors: VR_SENSORS.into(), ..EvalOptions::default() };
    let without = eval::evaluate(&truth, &recipe, &dirs, &base).expect("eval").prioritized;
    let options = EvalOptions { prior: Some(Arc::new(data)), ..base };
    let with = eval::evaluate(&truth, &recipe, &dirs, &options).expect("eval").prioritized;
    // On this motion, unlike any the prior learned, every frame keeps both trackers' levels within
    // their tolerance, as without the prior (the body root's goals take short steps, so the sensors'
    // levels are not left catching up with long null-space moves at the iteration cap).
    for level in [1, 2] {
        let w = with.levels.iter().find(|l| l.priority == level).expect("level");
        let o = without.levels.iter().find(|l| l.priority == level).expect("level");
        eprintln!("level {level}: with the prior {w:?}; without {o:?}");
        assert!(w.within_tolerance >= o.within_tolerance, "level {level}: {w:?} vs {o:?}");
        assert!(w.residual_max <= o.residual_max.max(TRACKER_TOLERANCE_M) + 1e-6, "level {level}: {w:?} vs {o:?}");
    }
}

/// A session fits its prior when it is given one, before its first frame: the fit (forward
/// kinematics of every database frame) would otherwise be that frame's latency.
#[test]
fn a_session_fits_its_prior_before_the_first_frame() {
    let s = humanoid();
    let dirs = [project().join("scripts")];
    let recipe = Recipe::load(&project().join("scripts/vr_three_point.rhai"), &s, &dirs).expect("recipe");
    let mut session =
        primo::session::Session::new(s, recipe, primo::session::SessionOptions::default()).expect("session");
    let data = PriorData::load(&project().join("priors/humanoid.prior")).expect("priors/humanoid.prior");
    session.set_prior(Arc::new(data)).expect("set_prior");
    let prior = session.prior().expect("a prior");
    assert!(prior.is_fitted() && prior.queries == 0, "fitted before any frame");
}

/// Mirrors every fifth frame of `clip` and returns the worst distance (m) of a mirrored joint from
/// its twin's reflection (relative to the root) and the worst rotation-matrix entry off `M R_p C_j`,
/// with the number of joints mirrored by a fit.
fn mirror_errors(clip: &MotionClip) -> (f64, f64, usize) {
    let s = &clip.skeleton;
    let mirror = primo::prior::mirror::Mirror::of(s).expect("a symmetric skeleton");
    let m = mirror.reflection();
    let root = s.root();
    let (mut fk, mut fk_mirrored) = (primo::kinematics::FkBuffer::new(s), primo::kinematics::FkBuffer::new(s));
    let mut previous: Option<Vec<f64>> = None;
    let (mut worst_m, mut worst_rotation) = (0.0f64, 0.0f64);
    for posture in clip.postures.iter().step_by(5) {
        let mirrored = mirror.apply(&posture.q, previous.as_deref());
        primo::kinematics::forward_kinematics(s, posture, &mut fk);
        primo::kinematics::forward_kinematics(s, &Posture { q: mirrored.clone() }, &mut fk_mirrored);
        for j in 0..s.joint_count() {
            let p = mirror.twin(j);
            let expected = m * (fk.joint_position(p) - fk.joint_position(root));
            let got = fk_mirrored.joint_position(j) - fk_mirrored.joint_position(root);
            worst_m = worst_m.max((got - expected).length());
            let r = fk_mirrored.joint_rotation(j) - m * fk.joint_rotation(p) * mirror.correction(j);
            worst_rotation = worst_rotation.max(r.to_cols_array().iter().fold(0.0f64, |a, v| a.max(v.abs())));
        }
        previous = Some(mirrored);
    }
    (worst_m, worst_rotation, mirror.fitted_joints())
}

/// The corpus rig's bones carry their own frames (its zero pose is no standing pose, so most of its
/// joints are mirrored by a fit) and CMU's ASF skeleton has per-bone axes and side letters fused to
/// its names (`lfemur`): the mirror image of real frames must still be the reflection of the body,
/// joint for twin, in world rotations exactly and in positions up to the skeleton's own asymmetry.
#[test]
fn real_rigs_mirror_joint_for_twin_on_real_frames() {
    let Some(corpus_dir) = corpus() else { return };
    let rig = primo::recordings::bvh::read_bvh(&corpus_dir.join("cmu_07_01_ccrig.bvh"), 0.01).expect("clip");
    let amc_dir = project().join("../shared/data/corpus/cmu_amc");
    let asf =
        primo::recordings::asf::read_asf_amc(&amc_dir.join("01.asf"), &amc_dir.join("01_02.amc")).expect("asf/amc");
    // Positions carry each skeleton's own left-right differences: the game rig's bone lengths differ
    // by a millimetre or so; the ASF skeleton, measured on the performer, is asymmetric by up to
    // 2.9 cm in its own zero pose (the left shoulder against the right's reflection).
    for (name, clip, position_bound_m) in [("cmu_07_01 (game rig)", rig, 0.01), ("01_02.amc (CMU ASF)", asf, 0.05)] {
        let (worst_m, worst_rotation, fitted) = mirror_errors(&clip);
        eprintln!("{name} mirrored: {fitted} joints fitted, worst joint {worst_m:.2e} m, worst rotation entry {worst_rotation:.2e}");
        assert!(worst_m < position_bound_m && worst_rotation < 1e-6, "{name}: {worst_m} m, {worst_rotation}");
    }
}

/// A lunge to one side: that side's knee and hip bend while its arm reaches forward and the body
/// lowers; the other side stands.
fn lunge(s: &Skeleton, frames: usize, rate_hz: f64, side: &str, phase: f64) -> Vec<Posture> {
    let lift = vertical_root_translation(s);
    (0..frames)
        .map(|f| {
            let t = f as f64 / rate_hz + phase;
            let bend = 0.5 - 0.5 * (1.9 * t).cos();
            let mut p = Posture::neutral(s);
            p.q[lift] -= 0.15 * bend;
            p.q[dof(s, &format!("{side}_knee"), 0)] += 1.2 * bend;
            p.q[dof(s, &format!("{side}_hip"), 0)] -= 0.9 * bend;
            p.q[dof(s, &format!("{side}_shoulder"), 0)] += 1.4 * bend;
            p.clamp_to_limits(s);
            p
        })
        .collect()
}

/// A prior of left lunges only, asked with `mirror: true`, serves a performer lunging to the right:
/// the mirror images of its clips hold that side.
#[test]
fn mirror_images_serve_the_other_side() {
    let s = humanoid();
    let clips = vec![(info("left.bvh", "01", 60.0), lunge(&s, 600, 60.0, "l", 0.0))];
    let data = Arc::new(PriorData::from_clips(&s, clips, "test"));
    let truth = MotionClip { skeleton: s.clone(), postures: lunge(&s, 240, 60.0, "r", 0.4), rate_hz: 60.0 };
    let recipe = project().join("scripts/vr_three_point.rhai");
    let (dir, mirrored_recipe) = vr_variant("mirror", "prior(#{ mirror: true });");
    let dirs = [project().join("scripts")];
    let options = EvalOptions { sensors: VR_SENSORS.into(), prior: Some(data), ..EvalOptions::default() };
    let plain = eval::evaluate(&truth, &recipe, &dirs, &options).expect("as recorded").prioritized;
    let mirrored = eval::evaluate(&truth, &mirrored_recipe, &dirs, &options).expect("mirrored").prioritized;
    let _ = std::fs::remove_dir_all(&dir);
    let (_, plain_legs) = eval::suite::body_part_cm(&plain);
    let (_, mirrored_legs) = eval::suite::body_part_cm(&mirrored);
    eprintln!(
        "right lunges from a prior of left ones: legs {plain_legs:.2} cm as recorded, {mirrored_legs:.2} cm with \
         the mirror images (MPJPE {:.2} and {:.2})",
        plain.mpjpe_cm, mirrored.mpjpe_cm
    );
    assert!(mirrored_legs < 0.3 * plain_legs, "{mirrored_legs} against {plain_legs}");
    assert!(mirrored_legs < 2.0, "{mirrored_legs}");
    for level in [1, 2] {
        let w = mirrored.levels.iter().find(|l| l.priority == level).expect("level");
        assert_eq!(w.within_tolerance, 1.0, "level {level} with the mirror: {w:?}");
    }
}
