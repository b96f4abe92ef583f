//! The import policy of BVH/ASF skeletons: the neutral standing pose, helper locks and anatomical
//! limits mapped from the default humanoid, on a synthetic rig built in code (every bone along +Y in
//! the zero pose, as rigs exported from animation packages are) and on the shared clips of
//! `../shared/data` (skipped, with a message, when the data is absent).

use glam::DVec3;
use primo::eval::{self, parse_sensor_spec};
use primo::frame::SensorFrame;
use primo::kinematics::{forward_kinematics, FkBuffer};
use primo::recordings::bvh::read_bvh;
use primo::rig::{limits, neutral};
use primo::script::{Language, Recipe};
use primo::session::{Mode, Session, SessionOptions};
use primo::skeleton::{aliases::apply_builtin_aliases, file, Dof, JointSpec, LimitSource, NeutralOrigin, Skeleton};
use primo::Posture;
use std::path::{Path, PathBuf};
use std::sync::Arc;

fn data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data")
}

fn shared(file: &str) -> Option<PathBuf> {
    let p = data_dir().join(file);
    if p.exists() {
        Some(p)
    } else {
        eprintln!("skipping: {} is absent", p.display());
        None
    }
}

fn zyx() -> Vec<Dof> {
    vec![Dof::rot_z(None), Dof::rot_y(None), Dof::rot_x(None)]
}

/// A rig in the style of an animation package's export: the root is the pelvis, every joint frame is
/// parallel to the pelvis's in the zero pose and every bone runs along +Y, so in the zero pose the
/// legs and arms point up along the spine. The pelvis's left is +X.
fn dcc_rig() -> Skeleton {
    let y = |l: f64| DVec3::new(0.0, l, 0.0);
    let mut specs = vec![
        JointSpec::root("humanoid_root").with_dofs(Dof::free_root()),
        JointSpec::child("vl5", "humanoid_root", y(0.10)).with_dofs(zyx()),
        JointSpec::child("vt10", "vl5", y(0.22)).with_dofs(zyx()),
        JointSpec::child("vc7", "vt10", y(0.20)).with_dofs(zyx()),
        JointSpec::child("skullbase", "vc7", y(0.10)).with_dofs(zyx()),
        JointSpec::child("skull_tip", "skullbase", y(0.16)),
    ];
    for (side, x) in [("l", 1.0), ("r", -1.0)] {
        let n = |s: &str| format!("{side}_{s}");
        let c =
            |name: &str, parent: &str, offset: DVec3| JointSpec::child(&n(name), &n(parent), offset).with_dofs(zyx());
        specs.push(JointSpec::child(&n("hip"), "humanoid_root", DVec3::new(0.09 * x, -0.02, 0.0)).with_dofs(zyx()));
        specs.push(c("knee", "hip", y(0.42)));
        specs.push(c("ankle", "knee", y(0.44)));
        specs.push(c("metatarsophalangeal", "ankle", y(0.14)));
        specs.push(JointSpec::child(&n("toe_tip"), &n("metatarsophalangeal"), y(0.07)));
        specs.push(JointSpec::child(&n("sternoclavicular"), "vt10", DVec3::new(0.02 * x, 0.18, 0.0)).with_dofs(zyx()));
        specs.push(c("shoulder", "sternoclavicular", y(0.16)));
        specs.push(c("elbow", "shoulder", y(0.28)));
        specs.push(c("wrist", "elbow", y(0.27)));
        specs.push(JointSpec::child(&n("forearm_twist"), &n("elbow"), y(0.13)).with_dofs(zyx()));
        specs.push(c("index1", "wrist", y(0.09)));
        specs.push(JointSpec::child(&n("hand_tip"), &n("index1"), y(0.09)));
    }
    Skeleton::with_name("dcc", primo::skeleton::UpAxis::Y, specs).expect("valid rig")
}

fn positions(skeleton: &Skeleton, q: &[f64]) -> FkBuffer {
    let mut fk = FkBuffer::new(skeleton);
    forward_kinematics(skeleton, &Posture { q: q.to_vec() }, &mut fk);
    fk
}

fn at(skeleton: &Skeleton, fk: &FkBuffer, name: &str) -> DVec3 {
    fk.joint_position(skeleton.joint_index(name).unwrap_or_else(|| panic!("no joint {name}")))
}

fn assert_near(a: DVec3, b: DVec3, tol_m: f64, what: &str) {
    assert!((a - b).length() < tol_m, "{what}: {a} vs {b} ({:.4} m apart)", (a - b).length());
}

#[test]
fn a_rig_with_bones_along_y_is_posed_standing() {
    let mut rig = dcc_rig();
    let summary = neutral::apply_import_policy(&mut rig, &[]);
    assert_eq!(summary.neutral, NeutralOrigin::Posed);
    assert_eq!(rig.up, primo::skeleton::UpAxis::Y);
    let fk = positions(&rig, &rig.neutral());
    let (up, left, forward) = (DVec3::Y, DVec3::X, DVec3::X.cross(DVec3::Y));
    for side in ["l", "r"] {
        let p = |n: &str| at(&rig, &fk, &format!("{side}_{n}"));
        let out = if side == "l" { left } else { -left };
        assert_near(p("knee"), p("hip") - up * 0.42, 1e-4, "knee below the hip");
        assert_near(p("ankle"), p("knee") - up * 0.44, 1e-4, "ankle below the knee");
        let foot = (p("metatarsophalangeal") - p("ankle")) / 0.14;
        assert!(foot.dot(forward) > 0.9 && foot.dot(up) < -0.2, "{side} foot forward and down: {foot}");
        assert_near(p("shoulder"), p("sternoclavicular") + out * 0.16, 1e-4, "clavicle outwards");
        assert_near(p("elbow"), p("shoulder") - up * 0.28, 1e-4, "upper arm hanging");
        assert_near(p("wrist"), p("elbow") - up * 0.27, 1e-4, "forearm hanging");
    }
    // The spine keeps its (straight) shape, the head above the pelvis.
    let head = at(&rig, &fk, "skullbase") - at(&rig, &fk, "humanoid_root");
    assert!(head.normalize().dot(up) > 0.999, "{head}");
    // Digits and twist bones are locked, the limbs are not.
    for locked in ["l_index1", "r_forearm_twist"] {
        assert!(rig.is_locked(rig.joint_index(locked).unwrap_or(0)), "{locked} should be locked");
    }
    for free in ["l_knee", "l_shoulder", "vt10", "r_wrist"] {
        assert!(!rig.is_locked(rig.joint_index(free).unwrap_or(0)), "{free} should be free");
    }
}

/// The knee of the synthetic rig: its mapped flexion range bends the shank backwards (never
/// forwards) and stops at the straight leg; its two other channels, which the humanoid's hinge does
/// not have, cannot fold the knee sideways.
#[test]
fn mapped_knee_limits_bend_the_shank_backwards_only() {
    let mut rig = dcc_rig();
    neutral::apply_import_policy(&mut rig, &[]);
    let forward = DVec3::X.cross(DVec3::Y);
    for side in ["l", "r"] {
        let knee = rig.joint_index(&format!("{side}_knee")).unwrap_or(0);
        let width = |i: usize| rig.dof(i).limits.map_or(f64::INFINITY, |(lo, hi)| hi - lo).to_degrees();
        let flexion: Vec<usize> = rig.dof_range(knee).filter(|&i| width(i) > 100.0).collect();
        assert_eq!(flexion.len(), 1, "one flexion axis on the {side} knee");
        for i in rig.dof_range(knee).filter(|i| !flexion.contains(i)) {
            assert_eq!(rig.dof(i).limit_source, LimitSource::Humanoid);
            assert!(width(i) <= 90.0 + 1e-9, "{side} knee dof {i}: {} deg of play", width(i));
        }
        let i = flexion[0];
        let (lo, hi) = rig.dof(i).limits.unwrap_or_default();
        let n = rig.dof(i).neutral;
        // one end of the range is the straight leg, the other 140 degrees of flexion away
        assert!(((hi - lo).to_degrees() - 140.0).abs() < 1e-6, "{lo} {hi}");
        assert!((n - lo).abs() < 1e-9 || (n - hi).abs() < 1e-9, "the neutral (straight) leg is a limit");
        let flexed = if (n - lo).abs() < 1e-9 { lo + 0.5 } else { hi - 0.5 };
        let mut q = rig.neutral();
        q[i] = flexed;
        let bent = positions(&rig, &q);
        let straight = positions(&rig, &rig.neutral());
        let ankle = format!("{side}_ankle");
        let moved = at(&rig, &bent, &ankle) - at(&rig, &straight, &ankle);
        assert!(moved.dot(forward) < -0.1, "{side} knee flexion must move the ankle backwards: {moved}");
    }
}

/// A clavicle runs across the body: its turn about the up axis is protraction, which has a range,
/// not a limb's free axial rotation, and its third channel (a spin about the bone, which the
/// humanoid's two-dof joint does not have) is limited too. Left free, a hand's goal spun the
/// clavicle and the whole arm with it (six_point on CMU 01_01 on the game rig: the clavicle 155
/// degrees from the truth).
#[test]
fn every_channel_of_a_clavicle_is_limited() {
    let mut rig = dcc_rig();
    let summary = neutral::apply_import_policy(&mut rig, &[]);
    for side in ["l", "r"] {
        let clavicle = rig.joint_index(&format!("{side}_sternoclavicular")).expect("clavicle");
        for i in rig.dof_range(clavicle) {
            let (lo, hi) =
                rig.dof(i).limits.unwrap_or_else(|| panic!("{side} clavicle dof {i} unlimited: {:?}", summary.limits));
            let n = rig.dof(i).neutral;
            assert!(lo <= n && n <= hi, "{side} clavicle dof {i}: neutral {n} outside [{lo}, {hi}]");
            assert!(
                (hi - lo).to_degrees() <= 90.0 + 1e-9,
                "{side} clavicle dof {i}: {:.0} deg",
                (hi - lo).to_degrees()
            );
        }
    }
}

#[test]
fn calibration_poses_are_recognised_and_motion_is_not() {
    let humanoid = limits::default_humanoid().expect("humanoid.ron parses");
    let zero = Posture::rest(&humanoid);
    assert_eq!(neutral::find_calibration_frame(&humanoid, &zero), None, "arms hanging: no calibration pose");
    let arms = |deg_l: f64, deg_r: f64| {
        let mut p = zero.clone();
        for (side, deg) in [("l_shoulder", deg_l), ("r_shoulder", deg_r)] {
            let j = humanoid.joint_index(side).unwrap_or(0);
            p.q[humanoid.dof_start(j) + 1] = deg.to_radians(); // Ry: abduction (+ left, - right)
        }
        p
    };
    assert_eq!(neutral::find_calibration_frame(&humanoid, &arms(90.0, -90.0)), Some("T-pose"));
    assert_eq!(neutral::find_calibration_frame(&humanoid, &arms(45.0, -45.0)), Some("A-pose"));
    assert_eq!(neutral::find_calibration_frame(&humanoid, &arms(90.0, -30.0)), None, "one arm out");
    let mut kneeling = arms(90.0, -90.0);
    let knee = humanoid.joint_index("l_knee").unwrap_or(0);
    kneeling.q[humanoid.dof_start(knee)] = (-60f64).to_radians();
    assert_eq!(neutral::find_calibration_frame(&humanoid, &kneeling), None, "a bent leg");
    let mut bent_elbows = arms(90.0, -90.0);
    for e in ["l_elbow", "r_elbow"] {
        let j = humanoid.joint_index(e).unwrap_or(0);
        bent_elbows.q[humanoid.dof_start(j)] = 70f64.to_radians();
    }
    assert_eq!(neutral::find_calibration_frame(&humanoid, &bent_elbows), None, "a dancer's rounded arms");
}

#[test]
fn neutral_and_locks_survive_a_ron_round_trip() {
    let mut rig = dcc_rig();
    neutral::apply_import_policy(&mut rig, &[]);
    let text = file::skeleton_to_ron(&rig);
    let back = file::parse_skeleton_ron(&text).unwrap_or_else(|e| panic!("{e}\n{text}"));
    assert_eq!(back.neutral_origin, NeutralOrigin::File);
    for (a, b) in rig.neutral().iter().zip(back.neutral()) {
        assert!((a - b).abs() < 1e-9, "{a} vs {b}");
    }
    assert_eq!(rig.locked_joints(), back.locked_joints());
    assert!(!back.locked_joints().is_empty());
    let (lo, hi) = rig.limits();
    let (lo2, hi2) = back.limits();
    for k in 0..lo.len() {
        assert!((lo[k] - lo2[k]).abs() < 1e-9 && (hi[k] - hi2[k]).abs() < 1e-9 || lo[k] == lo2[k]);
    }
    // A neutral with the wrong count is refused, naming the joint.
    let bad = "Skeleton(joints: [(name: \"p\", dofs: [Rx(), Ry()], neutral: [1.0])])";
    let e = file::parse_skeleton_ron(bad).map(|_| ()).unwrap_err();
    assert!(
        matches!(&e, file::SkeletonFileError::Invalid { joint: Some(j), message, .. } if j == "p" && message.contains("neutral")),
        "{e:?}"
    );
    assert!(e.to_string().contains("'p'"), "{e}");
}

/// Runs `recipe` (from scripts/) on virtual sensors of `clip` for `frames` frames; returns the
/// solved postures (on the clip's skeleton with H-Anim aliases).
fn solve_clip(clip: &primo::recordings::MotionClip, recipe: &str, sensors: &str, frames: usize) -> Vec<Posture> {
    let mut skeleton = clip.skeleton.clone();
    apply_builtin_aliases(&mut skeleton);
    let n = frames.min(clip.postures.len());
    let truth = primo::recordings::MotionClip {
        skeleton: skeleton.clone(),
        postures: clip.postures[..n].to_vec(),
        rate_hz: clip.rate_hz,
    };
    let specs = parse_sensor_spec(sensors, &skeleton).unwrap_or_else(|e| panic!("{e}"));
    let up = primo::rig::guess_up_axis(&skeleton, &truth.postures[0]);
    let rec = eval::virtual_sensors(&truth, &specs, up);
    let project = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dirs = vec![project.join("scripts")];
    let recipe =
        Recipe::load(&project.join("scripts").join(recipe), &skeleton, &dirs).unwrap_or_else(|e| panic!("{e}"));
    let options = SessionOptions { mode: Mode::Offline { iterations: 20 }, up, ..SessionOptions::default() };
    let mut session = Session::new(skeleton, recipe, options).unwrap_or_else(|e| panic!("{e}"));
    let names: Arc<[String]> = rec.sensor_names.clone().into();
    let mut out = Vec::new();
    for f in 0..rec.frame_count() {
        let frame = SensorFrame {
            index: f as u64,
            time_s: rec.time_s(f),
            names: names.clone(),
            samples: rec.frame(f).to_vec(),
        };
        session.process(&frame).unwrap_or_else(|e| panic!("frame {f}: {e}"));
        out.push(session.posture.clone());
    }
    out
}

/// Every knee and elbow degree of freedom that has limits, by H-Anim name.
fn hinge_dofs(skeleton: &Skeleton) -> Vec<(String, usize)> {
    let mut named = skeleton.clone();
    apply_builtin_aliases(&mut named);
    let mut out = Vec::new();
    for name in ["l_knee", "r_knee", "l_elbow", "r_elbow"] {
        if let Some(j) = named.joint_index(name) {
            for i in named.dof_range(j).filter(|&i| named.dof(i).limits.is_some()) {
                out.push((name.to_string(), i));
            }
        }
    }
    out
}

const SIX: &str = "head=skullbase,lhand=l_wrist,rhand=r_wrist,pelvis=humanoid_root,lfoot=l_ankle,rfoot=r_ankle";
const THREE: &str = "head=skullbase,lhand=l_wrist,rhand=r_wrist";

/// On the game rig: the pelvis duplicate and the face, twist and finger bones are locked, the body
/// is not; knees and elbows get mapped limits whose sign is right, which the real capture shows: its
/// knees and elbows stay inside them on every frame (within 5 degrees); and solving six_point and
/// vr_three_point never takes a knee or an elbow past a limit.
#[test]
fn the_game_rig_gets_locks_and_limits_that_fit_its_motion() {
    let Some(path) = shared("bvh/cmu_02_01_walk_ccrig.bvh") else { return };
    let clip = read_bvh(&path, 0.01).unwrap_or_else(|e| panic!("{e}"));
    let s = &clip.skeleton;
    for locked in ["CC_Base_Pelvis", "CC_Base_JawRoot", "CC_Base_L_Eye", "CC_Base_L_ForearmTwist01", "CC_Base_R_Index2"]
    {
        assert!(s.is_locked(s.joint_index(locked).unwrap_or(0)), "{locked} should be locked");
    }
    for free in ["CC_Base_Hip", "CC_Base_L_Thigh", "CC_Base_L_Calf", "CC_Base_NeckTwist01", "CC_Base_R_Hand"] {
        assert!(!s.is_locked(s.joint_index(free).unwrap_or(0)), "{free} should be free");
    }
    // Standing: in the neutral pose the ankles are about a leg's length below the hips.
    let fk = positions(s, &s.neutral());
    let up = s.up.vector();
    for side in ["L", "R"] {
        let drop = (at(s, &fk, &format!("CC_Base_{side}_Thigh")) - at(s, &fk, &format!("CC_Base_{side}_Foot"))).dot(up);
        assert!(drop > 0.9, "{side} leg: ankle {drop} m below the hip in the neutral pose");
    }
    let hinges = hinge_dofs(s);
    assert!(hinges.len() >= 4, "knee and elbow flexion limits: {hinges:?}");
    let slack = 5f64.to_radians();
    for (name, i) in &hinges {
        let (lo, hi) = s.dof(*i).limits.unwrap_or_default();
        for (f, p) in clip.postures.iter().enumerate() {
            assert!(
                p.q[*i] >= lo - slack && p.q[*i] <= hi + slack,
                "truth {name} dof {i} frame {f}: {} not in [{lo}, {hi}]",
                p.q[*i]
            );
        }
    }
    for (recipe, sensors) in [("six_point.rhai", SIX), ("vr_three_point.rhai", THREE)] {
        for (f, p) in solve_clip(&clip, recipe, sensors, 40).iter().enumerate() {
            for (name, i) in &hinges {
                let (lo, hi) = s.dof(*i).limits.unwrap_or_default();
                assert!(p.q[*i] >= lo - 1e-9 && p.q[*i] <= hi + 1e-9, "{recipe}: {name} past its limit on frame {f}");
            }
        }
    }
}

/// The same on the CMU skeleton, whose zero pose is a T-pose with its frames along the world. Its
/// lumbar joint `LowerBack` starts at the hips' centre like a duplicate pelvis, but it carries the
/// spine, not the legs: it stays free (locked, six_point's head met its tolerance on a third of the
/// frames of this clip).
#[test]
fn the_cmu_skeleton_gets_limits_that_fit_its_motion() {
    let Some(path) = shared("bvh/cmu_01_01.bvh") else { return };
    let clip = read_bvh(&path, 0.0254 / 0.45).unwrap_or_else(|e| panic!("{e}"));
    let s = &clip.skeleton;
    let lower_back = s.joint_index("LowerBack").expect("LowerBack");
    assert!(s.joint(lower_back).offset_m.length() < 0.01 && !s.is_locked(lower_back), "LowerBack should be free");
    let hinges = hinge_dofs(s);
    assert!(hinges.len() >= 4, "{hinges:?}");
    let slack = 5f64.to_radians();
    for (name, i) in &hinges {
        let (lo, hi) = s.dof(*i).limits.unwrap_or_default();
        let outside = clip.postures.iter().filter(|p| p.q[*i] < lo - slack || p.q[*i] > hi + slack).count();
        assert_eq!(outside, 0, "truth {name} dof {i} outside [{lo}, {hi}] on {outside} frames");
    }
    for (recipe, sensors) in [("six_point.rhai", SIX), ("vr_three_point.rhai", THREE)] {
        for (f, p) in solve_clip(&clip, recipe, sensors, 40).iter().enumerate() {
            for (name, i) in &hinges {
                let (lo, hi) = s.dof(*i).limits.unwrap_or_default();
                assert!(p.q[*i] >= lo - 1e-9 && p.q[*i] <= hi + 1e-9, "{recipe}: {name} past its limit on frame {f}");
            }
        }
    }
}

/// Widths, in degrees, of a clip's knee channels that are not the flexion axis.
fn knee_side_play_deg(skeleton: &Skeleton) -> Vec<f64> {
    hinge_dofs(skeleton)
        .iter()
        .filter(|(name, _)| name.ends_with("_knee"))
        .filter_map(|(_, i)| skeleton.dof(*i).limits.map(|(lo, hi)| (hi - lo).to_degrees()))
        .filter(|w| *w < 100.0)
        .collect()
}

/// A knee's channels other than its flexion get the play that the rig's own flexion axis leaves
/// them: the game rig's knee channels lie 1 to 4 degrees off the humanoid's flexion axis, so they
/// are its flexion and the other two get +-5 degrees; the CMU skeleton's lie about 20 degrees off
/// (its frames follow the world, not the bones) and keep +-45. The game-rig corpus keeps those
/// channels within 5 degrees of zero except on four of subject 5's dance clips (up to 70 degrees
/// on some frames): 0.3 % of its samples leave the ranges (1 % is allowed). With them `six_point`
/// bends the knees forwards where +-45 let it fold them sideways: `cmu_07_05_ccrig.bvh` knees 6.6
/// and 6.2 cm off on average, now under 1; the walk `cmu_02_01_walk_ccrig.bvh` 15.0 and 4.7, now
/// 3.4 and 3.7.
#[test]
fn a_knee_gets_the_sideways_play_of_its_own_flexion_axis() {
    if let Some(path) = shared("bvh/cmu_01_01.bvh") {
        let clip = read_bvh(&path, 0.0254 / 0.45).unwrap_or_else(|e| panic!("{e}"));
        let play = knee_side_play_deg(&clip.skeleton);
        assert_eq!(play.len(), 4, "{play:?}");
        assert!(play.iter().all(|w| (w - 90.0).abs() < 1e-6), "CMU knees: {play:?}");
    }
    let Some(corpus) = shared("corpus/ccrig") else { return };
    let mut clips: Vec<PathBuf> = std::fs::read_dir(&corpus)
        .unwrap_or_else(|e| panic!("{}: {e}", corpus.display()))
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "bvh"))
        .collect();
    clips.sort();
    assert!(!clips.is_empty(), "no clips in {}", corpus.display());
    let slack = 1f64.to_radians();
    let (mut samples, mut outside) = (0usize, 0usize);
    for path in &clips {
        let clip = read_bvh(path, 0.01).unwrap_or_else(|e| panic!("{e}"));
        let s = &clip.skeleton;
        let play = knee_side_play_deg(s);
        assert_eq!(play.len(), 4, "{}: {play:?}", path.display());
        assert!(play.iter().all(|w| (9.0..=11.0).contains(w)), "{}: game-rig knees {play:?}", path.display());
        for (_, i) in hinge_dofs(s).iter().filter(|(name, _)| name.ends_with("_knee")) {
            let (lo, hi) = s.dof(*i).limits.unwrap_or_default();
            if (hi - lo).to_degrees() >= 100.0 {
                continue; // the flexion channel
            }
            samples += clip.postures.len();
            outside += clip.postures.iter().filter(|p| p.q[*i] < lo - slack || p.q[*i] > hi + slack).count();
        }
    }
    let share = outside as f64 / samples as f64;
    eprintln!("knee side channels outside their ranges: {outside} of {samples} samples ({:.2} %)", 100.0 * share);
    assert!(share < 0.01, "{outside} of {samples} knee side-channel samples outside their ranges");
    // six_point's mean knee error on a game-rig clip must stay under `limit_cm`.
    let knees_within = |path: &Path, limit_cm: f64| {
        let clip = read_bvh(path, 0.01).unwrap_or_else(|e| panic!("{e}"));
        let project = Path::new(env!("CARGO_MANIFEST_DIR"));
        let options = eval::EvalOptions { sensors: SIX.into(), ..Default::default() };
        let m = eval::evaluate(&clip, &project.join("scripts/six_point.rhai"), &[project.join("scripts")], &options)
            .unwrap_or_else(|e| panic!("{e}"))
            .prioritized;
        for knee in ["CC_Base_L_Calf", "CC_Base_R_Calf"] {
            let e = m.per_joint.iter().find(|j| j.name == knee).unwrap_or_else(|| panic!("no {knee}"));
            assert!(e.position_cm < limit_cm, "{}: {knee} {:.2} cm off on average", path.display(), e.position_cm);
        }
    };
    knees_within(&corpus.join("cmu_07_05_ccrig.bvh"), 2.0);
    if let Some(walk) = shared("bvh/cmu_02_01_walk_ccrig.bvh") {
        knees_within(&walk, 5.0);
    }
}

/// `lock(joint)` freezes a joint at its neutral value, `unlock(joint)` frees a default lock.
#[test]
fn recipes_lock_and_unlock_joints() {
    let mut rig = dcc_rig();
    neutral::apply_import_policy(&mut rig, &[]);
    let twist = rig.joint_index("l_forearm_twist").unwrap_or(0);
    let elbow = rig.joint_index("l_elbow").unwrap_or(0);
    // Reach the left wrist to a point that needs the elbow bent; the twist bone is a child of the elbow.
    let fk = positions(&rig, &rig.neutral());
    let goal = at(&rig, &fk, "l_shoulder") + DVec3::new(0.0, -0.2, 0.3);
    let run = |text: &str| -> Posture {
        let recipe = Recipe::load_str(text, Language::Rhai, Path::new("locks.rhai"), &rig, &[])
            .unwrap_or_else(|e| panic!("{e}"));
        let mut session = Session::new(
            rig.clone(),
            recipe,
            SessionOptions { up: primo::skeleton::UpAxis::Y, ..SessionOptions::default() },
        )
        .unwrap_or_else(|e| panic!("{e}"));
        let frame = SensorFrame { index: 0, time_s: 0.0, names: Arc::from(Vec::<String>::new()), samples: Vec::new() };
        session.process(&frame).unwrap_or_else(|e| panic!("{e}"));
        session.posture.clone()
    };
    let g = format!("vec3({}, {}, {})", goal.x, goal.y, goal.z);
    let reach =
        format!("position(\"l_wrist\", #{{ priority: 1, goal: {g}, recruit: 2 }}); posture(\"neutral\", 0.05);");
    let free = run(&reach);
    let moved =
        |p: &Posture, j: usize| rig.dof_range(j).map(|i| (p.q[i] - rig.dof(i).neutral).abs()).fold(0.0, f64::max);
    assert!(moved(&free, elbow) > 0.1, "the elbow bends to reach");
    assert_eq!(moved(&free, twist), 0.0, "a locked helper stays at its neutral value");
    let locked = run(&format!("lock(\"l_elbow\"); {reach}"));
    assert_eq!(moved(&locked, elbow), 0.0, "lock(l_elbow) freezes the elbow");
    let unlocked = run(&format!("unlock(\"l_forearm_twist\"); lock(\"l_elbow\"); {reach}"));
    assert_eq!(moved(&unlocked, elbow), 0.0);
    // A constraint on a fingertip senses the finger it hangs from: that digit is freed without an
    // unlock (recruiting only the finger joint, so nothing else can reach), unless the recipe locks it.
    let finger = rig.joint_index("l_index1").unwrap_or(0);
    let (knuckle, tip) = (at(&rig, &fk, "l_index1"), at(&rig, &fk, "l_hand_tip"));
    let bent = knuckle + glam::DQuat::from_axis_angle(DVec3::X, 0.5) * (tip - knuckle);
    let t = format!("vec3({}, {}, {})", bent.x, bent.y, bent.z);
    let touch = format!("position(\"l_hand_tip\", #{{ priority: 1, goal: {t}, recruit: 1 }});");
    let sensed = run(&touch);
    assert!(moved(&sensed, finger) > 0.2, "a sensed finger bends: {}", moved(&sensed, finger));
    let reached = at(&rig, &positions(&rig, &sensed.q), "l_hand_tip");
    assert!((reached - bent).length() < 2e-3, "the fingertip reaches its goal: {reached} vs {bent}");
    assert_eq!(moved(&run(&format!("lock(\"l_index1\"); {touch}")), finger), 0.0, "lock wins");
    assert_eq!(moved(&free, finger), 0.0, "an unsensed finger stays locked");
    let e = Recipe::load_str("lock(\"l_elbw\");", Language::Rhai, Path::new("bad.rhai"), &rig, &[])
        .map(|_| ())
        .unwrap_err();
    assert!(e.to_string().contains("l_elbw"), "{e}");
}

/// The game rig's walk has a floor-level reference root (`RL_BoneRoot`, the pelvis 1.05 m above it)
/// that the capture never tilts. Solved as a free ball joint it leaned the body about a point on the
/// floor: vr_three_point 21.7 cm MPJPE (its feet 0.9 m off on `cmu_02_02`), six_point left it 9
/// degrees tilted and 15 cm off. Held upright, it turns and moves with the body on every frame,
/// and `unlock` on it frees its tilt again.
#[test]
fn a_floor_level_root_turns_and_moves_but_never_tilts() {
    let Some(path) = shared("bvh/cmu_02_01_walk_ccrig.bvh") else { return };
    let clip = read_bvh(&path, 0.01).unwrap_or_else(|e| panic!("{e}"));
    let mut named = clip.skeleton.clone();
    apply_builtin_aliases(&mut named);
    let floor = primo::rig::floor_root::floor_root(&named).expect("RL_BoneRoot is a floor-level root");
    assert_eq!(named.joint(floor.joint).name, "RL_BoneRoot");
    let axis_local = named.dof(floor.heading_dof).axis;
    let up = primo::rig::guess_up_axis(&named, &clip.postures[0]).vector();
    let tilt_deg = |p: &Posture| {
        let fk = positions(&named, &p.q);
        let axis = fk.world_from_joint[floor.joint].quat() * axis_local;
        axis.cross(up).length().clamp(0.0, 1.0).asin().to_degrees()
    };
    let truth_tilt = clip.postures.iter().map(&tilt_deg).fold(0.0, f64::max);
    assert!(truth_tilt < 1e-3, "the capture tilts its floor root by {truth_tilt} degrees");
    for (recipe, sensors) in [("six_point.rhai", SIX), ("vr_three_point.rhai", THREE)] {
        let solved = solve_clip(&clip, recipe, sensors, usize::MAX);
        let tilt = solved.iter().map(&tilt_deg).fold(0.0, f64::max);
        let first = positions(&named, &solved[0].q);
        let (mut walked_m, mut turned_deg) = (0.0f64, 0.0f64);
        for p in &solved {
            let fk = positions(&named, &p.q);
            walked_m = walked_m.max((fk.joint_position(floor.joint) - first.joint_position(floor.joint)).length());
            let turn =
                fk.world_from_joint[floor.joint].quat().angle_between(first.world_from_joint[floor.joint].quat());
            turned_deg = turned_deg.max(turn.to_degrees());
        }
        eprintln!(
            "{recipe}: floor root tilted at most {tilt:.2e} degrees, walked {walked_m:.2} m, turned {turned_deg:.1}"
        );
        assert!(tilt < 1e-5, "{recipe}: the floor root tilted by {tilt} degrees");
        assert!(walked_m > 1.0, "{recipe}: the floor root stayed behind ({walked_m} m)");
        assert!(turned_deg > 1.0, "{recipe}: the floor root never turned");
    }
    // unlock(root) hands the tilt back to the solver: six_point's pelvis tracker then tilts it.
    let text = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/six_point.rhai"))
        .expect("six_point.rhai");
    let dir = std::env::temp_dir().join(format!("primo_floor_root_{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let unlocked = dir.join("six_point_unlocked.rhai");
    std::fs::write(&unlocked, format!("unlock(\"RL_BoneRoot\");\n{text}")).expect("write");
    let options = eval::EvalOptions { sensors: SIX.into(), frames: Some(40), ..eval::EvalOptions::default() };
    let scripts = [Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts")];
    let held = eval::evaluate(
        &clip,
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/six_point.rhai"),
        &scripts,
        &options,
    )
    .expect("held");
    let free = eval::evaluate(&clip, &unlocked, &scripts, &options).expect("unlocked");
    let _ = std::fs::remove_dir_all(&dir);
    let root_error = |m: &eval::Metrics| m.per_joint.iter().find(|j| j.name == "RL_BoneRoot").map(|j| j.position_cm);
    eprintln!(
        "six_point, 40 frames: RL_BoneRoot {:?} cm off held, {:?} cm unlocked",
        root_error(&held.prioritized),
        root_error(&free.prioritized)
    );
    assert!(root_error(&held.prioritized).expect("root row") < 0.1);
    assert!(root_error(&free.prioritized).expect("root row") > 1.0);
}

/// `Solver::set_scope` holding two dofs of a synthetic floor-level root: a head goal 30 cm forward of a body
/// standing 1.6 m tall needs the body to lean. With the root's tilt increments held (what the
/// session does for such a root) the lean goes into the hips and the root keeps its rotation axis
/// along the world's up; without the hold the same solve tilts the root as well.
#[test]
fn held_dofs_keep_a_floor_root_upright_in_the_solver() {
    use primo::solver::{Solver, SolverParams};
    use primo::tasks::{Task, TaskKind, TaskSet};
    let mut root = Dof::free_root();
    root.truncate(3);
    root.extend(zyx());
    let z = |l: f64| DVec3::new(0.0, 0.0, l);
    let rig = Skeleton::with_name(
        "floor",
        primo::skeleton::UpAxis::Z,
        vec![
            JointSpec::root("reference").with_dofs(root),
            JointSpec::child("hips", "reference", z(1.0)).with_dofs(zyx()).with_aliases(&["humanoid_root"]),
            JointSpec::child("head", "hips", z(0.6)).with_dofs(zyx()),
            JointSpec::child("head_tip", "head", z(0.1)),
        ],
    )
    .expect("valid rig");
    let floor = primo::rig::floor_root::floor_root(&rig).expect("a floor-level root");
    assert_eq!(floor.tilt_dofs, [4, 5], "the Y and X increments tilt it; Z, along the bone, turns it");
    let head = rig.joint_index("head").unwrap_or(0);
    let solve = |held: Vec<usize>| -> Posture {
        let mut tasks = TaskSet::new();
        tasks.insert(Task::new(TaskKind::position(head, DVec3::ZERO, DVec3::new(0.0, 0.3, 1.55))).with_tolerance(1e-6));
        let mut posture = Posture::neutral(&rig);
        let mut solver = Solver::new();
        solver.set_scope(Some((0..rig.dof_count()).filter(|i| !held.contains(i)).collect()));
        let report = solver.solve(
            &rig,
            &mut tasks,
            &mut posture,
            &SolverParams { max_iterations: 100, ..SolverParams::default() },
        );
        let fk = positions(&rig, &posture.q);
        let reached = fk.joint_position(head).distance(DVec3::new(0.0, 0.3, 1.55));
        assert!(reached < 1e-4, "the head is {reached} m from its goal ({:?})", report.status);
        posture
    };
    let tilt_deg = |p: &Posture| {
        let fk = positions(&rig, &p.q);
        (fk.world_from_joint[floor.joint].quat() * DVec3::Z).angle_between(DVec3::Z).to_degrees()
    };
    let held = solve(floor.tilt_dofs.to_vec());
    let free = solve(Vec::new());
    eprintln!("root tilt: {:.2e} degrees held, {:.2} free", tilt_deg(&held), tilt_deg(&free));
    assert!(tilt_deg(&held) < 1e-9, "the held root tilted {} degrees", tilt_deg(&held));
    assert!(tilt_deg(&free) > 1.0, "without the hold the root tilts: {} degrees", tilt_deg(&free));
}
