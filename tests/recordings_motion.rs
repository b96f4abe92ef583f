//! Motion clips (BVH, ASF/AMC) against the real third-party files in `../shared/data` (see its
//! SOURCES.md): the CMU skeleton and trial 01_01 in BVH and in ASF/AMC, and a 101-joint game rig.
//!
//! - reading: joint, channel and frame counts, rates, units and up axes of both BVH files;
//! - the ASF/AMC reader against the CMU BVH conversion of the same trial, joint by joint;
//! - BVH round trips (write, read back, compare world joint positions) for imported skeletons, the
//!   ASF skeleton (rest rotations) and a hand-built skeleton with rest rotations and oblique axes;
//! - crash safety of the streaming writer;
//! - the built-in alias tables on all three skeletons;
//! - a bounded fuzz harness: garbled BVH, ASF and AMC text gives `Ok` or `Err`, never a panic.

use glam::{DQuat, DVec3};
use primo::kinematics::{forward_kinematics, FkBuffer};
use primo::recordings::asf::{self, AsfSkeleton};
use primo::recordings::bvh::{self, BvhOptions, BvhWriter};
use primo::recordings::MotionClip;
use primo::skeleton::aliases::{apply_builtin_aliases, load_alias_file};
use primo::skeleton::{Dof, JointSpec, Skeleton, UpAxis};
use primo::Posture;
use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

/// CMU length unit: `:units length 0.45` means one unit is 1/0.45 inches.
const CMU_UNIT_M: f64 = 0.0254 / 0.45;

fn data_dir() -> Option<PathBuf> {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
    if d.is_dir() {
        Some(d)
    } else {
        eprintln!("skipping: ../shared/data not found");
        None
    }
}

macro_rules! data_or_skip {
    () => {
        match data_dir() {
            Some(d) => d,
            None => return,
        }
    };
}

fn temp_path(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("primo_motion_{}_{name}", std::process::id()))
}

fn fk_of(s: &Skeleton, p: &Posture) -> FkBuffer {
    let mut fk = FkBuffer::new(s);
    forward_kinematics(s, p, &mut fk);
    fk
}

/// Deterministic xorshift generator for the random postures.
struct Rng(u64);
impl Rng {
    fn unit(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }
}

/// Rotations uniform in ±π/2, translations in ±1 m.
fn random_postures(s: &Skeleton, n: usize, seed: u64) -> Vec<Posture> {
    let mut rng = Rng(seed | 1);
    (0..n)
        .map(|_| Posture {
            q: (0..s.dof_count())
                .map(|i| match s.dof(i).kind {
                    primo::skeleton::DofKind::Rotation => rng.unit() * std::f64::consts::FRAC_PI_2,
                    primo::skeleton::DofKind::Translation => rng.unit(),
                })
                .collect(),
        })
        .collect()
}

fn names_with_dofs(s: &Skeleton) -> usize {
    s.joints().iter().filter(|j| !j.dofs.is_empty()).count()
}

// ---------------------------------------------------------------------------------------------
// Reading the real files
// ---------------------------------------------------------------------------------------------

#[test]
fn cmu_bvh_has_the_cmu_skeleton_and_motion() {
    let data = data_or_skip!();
    let path = data.join("bvh/cmu_01_01.bvh");
    let t0 = Instant::now();
    let clip = bvh::read_bvh(&path, CMU_UNIT_M).unwrap();
    let read_s = t0.elapsed().as_secs_f64();
    let s = &clip.skeleton;
    eprintln!("read cmu_01_01.bvh (2752 frames x 96 channels) in {:.1} ms", read_s * 1e3);
    assert_eq!(names_with_dofs(s), 31);
    assert_eq!(s.joint_count(), 31 + 7, "31 joints and 7 End Sites");
    assert_eq!(s.dof_count(), 96);
    assert_eq!(clip.postures.len(), 2752);
    assert_eq!(clip.rate_hz, 120.0);
    assert_eq!(s.up, UpAxis::Y);
    for end in
        ["LeftToeBase_end", "RightToeBase_end", "Head_end", "LFingers_end", "LThumb_end", "RFingers_end", "RThumb_end"]
    {
        let j = s.joint_index(end).unwrap_or_else(|| panic!("no {end}"));
        assert!(s.joint(j).dofs.is_empty() && s.children(j).is_empty());
    }
    // Root channels Xposition Yposition Zposition Zrotation Yrotation Xrotation: frame 1 of the file
    // starts "9.3722 17.8693 -17.3198 0 0 0", frame 2 "... -3.2316 -7.5970 -2.0168".
    let q = &clip.postures[1].q;
    assert!((q[0] - 9.3722 * CMU_UNIT_M).abs() < 1e-12 && (q[1] - 17.8693 * CMU_UNIT_M).abs() < 1e-12);
    assert!((q[3] - (-3.2316f64).to_radians()).abs() < 1e-12 && (q[5] - (-2.0168f64).to_radians()).abs() < 1e-12);
    let hips = s.joint(0);
    assert_eq!(hips.dofs[3].axis, DVec3::Z);
    assert_eq!(hips.dofs[4].axis, DVec3::Y);
    // CMU units: the left femur is 7.1578 units = 0.404 m; the hip height about 1 m.
    let knee = s.joint_index("LeftLeg").unwrap();
    assert!((s.joint(knee).offset_m.length() - 7.1578 * CMU_UNIT_M).abs() < 1e-4);
    assert!((q[1] - 1.008).abs() < 0.01);
    assert!((s.total_mass_kg() - primo::rig::DEFAULT_BODY_MASS_KG).abs() < 1e-9);
    assert!(read_s < 5.0, "reading took {read_s} s");
}

#[test]
fn game_rig_bvh_is_z_up_in_centimetres() {
    let data = data_or_skip!();
    let clip = bvh::read_bvh(&data.join("bvh/cmu_02_01_walk_ccrig.bvh"), 0.01).unwrap();
    let s = &clip.skeleton;
    assert_eq!(names_with_dofs(s), 101);
    assert_eq!(s.dof_count(), 306);
    assert_eq!(clip.postures.len(), 171);
    assert_eq!(clip.rate_hz, 60.0);
    // The rest pose (every channel zero) is Z up: the hip sits 105 cm above the root along Z.
    assert_eq!(s.up, UpAxis::Z);
    assert_eq!(s.joint(0).name, "RL_BoneRoot");
    let hip = s.joint_index("CC_Base_Hip").unwrap();
    assert!((s.joint(hip).offset_m - DVec3::new(0.0, 0.0, 1.05214241)).length() < 1e-9);
    // The motion is not: the root's channels hold Xrotation -90 degrees in every frame, which stands
    // the rig up along Y (hips at y = 1.05 m) walking along +Z, the usual BVH world.
    assert_eq!(primo::rig::guess_up_axis(s, &clip.postures[0]), UpAxis::Y);
    let head = s.joint_index("CC_Base_Head").unwrap();
    let foot = s.joint_index("CC_Base_L_Foot").unwrap();
    let walked = fk_of(s, &clip.postures[170]).joint_position(hip) - fk_of(s, &clip.postures[0]).joint_position(hip);
    assert!(walked.z > 3.5 && walked.x.abs() < 0.1 && walked.y.abs() < 0.05, "{walked}");
    for p in &clip.postures {
        let fk = fk_of(s, p);
        let d = fk.joint_position(head) - fk.joint_position(foot);
        assert!(d.y > 1.2 && d.y > 2.0 * d.x.abs().max(d.z.abs()), "{d}");
        assert!((p.q[5] + std::f64::consts::FRAC_PI_2).abs() < 1e-5, "root Xrotation {}", p.q[5]);
    }
    // End Sites of zero length are kept, with unique names.
    assert!(s.joint_index("CC_Base_L_Mid3_end").is_some());
}

// ---------------------------------------------------------------------------------------------
// ASF/AMC against the BVH conversion of the same trial
// ---------------------------------------------------------------------------------------------

/// ASF joint name -> CMU BVH joint name (the BVH names its joints after the ASF bones they rotate).
const ASF_TO_BVH: [(&str, &str); 38] = [
    ("root", "Hips"),
    ("lhipjoint", "LHipJoint"),
    ("lfemur", "LeftUpLeg"),
    ("ltibia", "LeftLeg"),
    ("lfoot", "LeftFoot"),
    ("ltoes", "LeftToeBase"),
    ("ltoes_end", "LeftToeBase_end"),
    ("rhipjoint", "RHipJoint"),
    ("rfemur", "RightUpLeg"),
    ("rtibia", "RightLeg"),
    ("rfoot", "RightFoot"),
    ("rtoes", "RightToeBase"),
    ("rtoes_end", "RightToeBase_end"),
    ("lowerback", "LowerBack"),
    ("upperback", "Spine"),
    ("thorax", "Spine1"),
    ("lowerneck", "Neck"),
    ("upperneck", "Neck1"),
    ("head", "Head"),
    ("head_end", "Head_end"),
    ("lclavicle", "LeftShoulder"),
    ("lhumerus", "LeftArm"),
    ("lradius", "LeftForeArm"),
    ("lwrist", "LeftHand"),
    ("lhand", "LeftFingerBase"),
    ("lfingers", "LFingers"),
    ("lfingers_end", "LFingers_end"),
    ("lthumb", "LThumb"),
    ("lthumb_end", "LThumb_end"),
    ("rclavicle", "RightShoulder"),
    ("rhumerus", "RightArm"),
    ("rradius", "RightForeArm"),
    ("rwrist", "RightHand"),
    ("rhand", "RightFingerBase"),
    ("rfingers", "RFingers"),
    ("rfingers_end", "RFingers_end"),
    ("rthumb", "RThumb"),
    ("rthumb_end", "RThumb_end"),
];

/// The ASF with the `length` of the named bones set to 0.
fn asf_with_zero_lengths(text: &str, bones: &[&str]) -> String {
    let mut out = String::with_capacity(text.len());
    let mut current = String::new();
    for line in text.lines() {
        let t: Vec<&str> = line.split_whitespace().collect();
        match t.first().copied() {
            Some("name") => current = t.get(1).unwrap_or(&"").to_string(),
            Some("begin") | Some("end") => current.clear(),
            _ => {}
        }
        if t.first() == Some(&"length") && bones.contains(&current.as_str()) {
            out.push_str("     length 0\n");
        } else {
            out.push_str(line);
            out.push('\n');
        }
    }
    out
}

struct Stats {
    max: f64,
    sum: f64,
    n: usize,
    worst: String,
}
impl Stats {
    fn new() -> Self {
        Stats { max: 0.0, sum: 0.0, n: 0, worst: String::new() }
    }
    fn add(&mut self, v: f64, what: impl FnOnce() -> String) {
        if v > self.max {
            self.max = v;
            self.worst = what();
        }
        self.sum += v;
        self.n += 1;
    }
    fn mean(&self) -> f64 {
        self.sum / self.n.max(1) as f64
    }
}

/// Compares FK of every AMC frame k with BVH frame k + 1 (the BVH starts with an extra reference
/// frame). Returns position statistics (metres) over `joints` and rotation statistics (radians)
/// over the joints with degrees of freedom.
fn compare_amc_bvh(asf: &AsfSkeleton, amc: &[Posture], clip: &MotionClip, joints: &[(&str, &str)]) -> (Stats, Stats) {
    let sa = &asf.skeleton;
    let sb = &clip.skeleton;
    let pairs: Vec<(usize, usize)> = joints
        .iter()
        .map(|(a, b)| {
            (sa.joint_index(a).unwrap_or_else(|| panic!("{a}")), sb.joint_index(b).unwrap_or_else(|| panic!("{b}")))
        })
        .collect();
    // C_b: the ASF bone frame in the rest pose (world from bone); the BVH frames are world-aligned at rest.
    let rest = fk_of(sa, &Posture { q: vec![0.0; sa.dof_count()] });
    let (mut pos, mut rot) = (Stats::new(), Stats::new());
    let mut fa = FkBuffer::new(sa);
    let mut fb = FkBuffer::new(sb);
    for (k, q) in amc.iter().enumerate() {
        forward_kinematics(sa, q, &mut fa);
        forward_kinematics(sb, &clip.postures[k + 1], &mut fb);
        for &(ja, jb) in &pairs {
            let e = (fa.joint_position(ja) - fb.joint_position(jb)).length();
            pos.add(e, || format!("frame {k}, {} / {}", sa.joint(ja).name, sb.joint(jb).name));
            if !sa.joint(ja).dofs.is_empty() {
                let w_asf = fa.joint_rotation(ja) * rest.joint_rotation(ja).transpose();
                let d = DQuat::from_mat3(&(w_asf * fb.joint_rotation(jb).transpose())).normalize();
                let angle = 2.0 * d.xyz().length().atan2(d.w.abs());
                rot.add(angle, || format!("frame {k}, {}", sa.joint(ja).name));
            }
        }
    }
    (pos, rot)
}

/// The BVH is the CMU conversion of the same capture, written with 4 decimals (1e-4 degree, 1e-4
/// units) and offsets with 5. It is not a re-parameterisation of the ASF in every detail: it drops
/// the length of three bones, `thorax`, `lwrist` and `rwrist` (in the BVH, `Neck` and both shoulders
/// sit at `Spine1` with offset 0, `LeftFingerBase` and `LThumb` at `LeftHand`). So:
/// - with those three lengths zeroed in the ASF text, every one of the 38 joints must match. Measured
///   over 2751 frames: max 5.3e-6 m, mean 1.8e-6 m. The rounding of the BVH alone allows up to about
///   2e-5 m at a toe or finger tip (5e-5 degree = 8.7e-7 rad on each of the ~18 channels of a chain,
///   over a lever of about 1 m, plus 2.8e-6 m for the root position's 1e-4 unit); the bound, 5e-5 m,
///   is 2.5x that worst case and 10x the measured maximum;
/// - with the ASF as it is, the joints before the dropped bones (lower body, root, lowerback,
///   upperback, thorax) match to the same bound, while the others are off by up to a bone length
///   (thorax 2.06 units = 0.117 m, plus a wrist 1.74 units = 0.098 m);
/// - the world rotation of every joint (ASF frame times its rest frame inverse, against the BVH's
///   world-aligned frame) matches whatever the lengths: measured max 5.8e-6 rad, mean 1.6e-6 rad;
///   bound 1e-4 rad (the same rounding, summed over up to ~30 channels, allows 2.6e-5 rad).
#[test]
fn amc_forward_kinematics_matches_the_cmu_bvh_conversion() {
    let data = data_or_skip!();
    let clip = bvh::read_bvh(&data.join("bvh/cmu_01_01.bvh"), CMU_UNIT_M).unwrap();
    let asf_text = std::fs::read_to_string(data.join("amc/01.asf")).unwrap();
    let amc_text = std::fs::read_to_string(data.join("amc/01_01.amc")).unwrap();
    let asf_path = data.join("amc/01.asf");
    let amc_path = data.join("amc/01_01.amc");

    let exact = asf::parse_asf(&asf_text, Some(CMU_UNIT_M), &asf_path).unwrap();
    assert!((exact.units_m - CMU_UNIT_M).abs() < 1e-15);
    let by_units = asf::parse_asf(&asf_text, None, &asf_path).unwrap();
    assert!((by_units.units_m - CMU_UNIT_M).abs() < 1e-15, "':units length 0.45' means 0.0254/0.45 m");
    assert_eq!(exact.skeleton.joint_count(), 38);
    // root 6, legs 2 x 7, spine and head 6 x 3, arms 2 x 12: the 62 values of an AMC frame
    assert_eq!(exact.skeleton.dof_count(), 62);
    let amc = exact.read_amc_str(&amc_text, &amc_path).unwrap();
    assert_eq!(amc.len(), 2751);
    assert_eq!(clip.postures.len(), amc.len() + 1);
    // read_asf_amc and the bare-skeleton reader give the same postures
    let clip_amc = asf::read_asf_amc(&asf_path, &amc_path).unwrap();
    assert_eq!(clip_amc.rate_hz, 120.0);
    assert_eq!(clip_amc.postures, amc);
    assert_eq!(asf::read_amc(&amc_path, &exact.skeleton, CMU_UNIT_M).unwrap(), amc);

    let bvh_like_text = asf_with_zero_lengths(&asf_text, &["thorax", "lwrist", "rwrist"]);
    let bvh_like = asf::parse_asf(&bvh_like_text, Some(CMU_UNIT_M), &asf_path).unwrap();
    let amc_like = bvh_like.read_amc_str(&amc_text, &amc_path).unwrap();
    let (pos, rot) = compare_amc_bvh(&bvh_like, &amc_like, &clip, &ASF_TO_BVH);
    eprintln!(
        "AMC vs BVH, 38 joints x {} frames, thorax/wrist lengths zeroed: position max {:.2e} m mean {:.2e} m \
         (worst {}); rotation max {:.2e} rad mean {:.2e} rad (worst {})",
        amc.len(),
        pos.max,
        pos.mean(),
        pos.worst,
        rot.max,
        rot.mean(),
        rot.worst
    );
    assert!(pos.max < 5e-5, "position error {} m at {}", pos.max, pos.worst);
    assert!(rot.max < 1e-4, "rotation error {} rad at {}", rot.max, rot.worst);

    let before_dropped: Vec<(&str, &str)> = ASF_TO_BVH[..16].to_vec(); // root .. thorax
    assert_eq!(before_dropped.last().map(|p| p.0), Some("thorax"));
    let (pos, rot) = compare_amc_bvh(&exact, &amc, &clip, &before_dropped);
    eprintln!(
        "AMC vs BVH, exact ASF, 16 joints up to the thorax: position max {:.2e} m mean {:.2e} m; rotation max {:.2e} rad",
        pos.max,
        pos.mean(),
        rot.max
    );
    assert!(pos.max < 5e-5, "position error {} m at {}", pos.max, pos.worst);
    let (pos_all, rot_all) = compare_amc_bvh(&exact, &amc, &clip, &ASF_TO_BVH);
    eprintln!(
        "AMC vs BVH, exact ASF, all 38 joints: position max {:.3} m mean {:.3} m (the dropped bones); rotation max {:.2e} rad",
        pos_all.max,
        pos_all.mean(),
        rot_all.max
    );
    assert!(rot_all.max < 1e-4);
    assert!(pos_all.max > 0.1 && pos_all.max < (2.06488 + 1.74178) * CMU_UNIT_M + 1e-3);
}

// ---------------------------------------------------------------------------------------------
// Round trips
// ---------------------------------------------------------------------------------------------

/// Writes `postures` as BVH, reads the file back and compares every joint's world position; returns
/// the largest error in metres. The tolerance is 1e-6 of the skeleton's size.
fn round_trip(name: &str, s: &Skeleton, postures: &[Posture], units_m: f64) -> f64 {
    let path = temp_path(name);
    bvh::write_bvh_with(&path, s, postures, 60.0, &BvhOptions { units_m }).unwrap();
    let back = bvh::read_bvh(&path, units_m).unwrap();
    std::fs::remove_file(&path).ok();
    let order = bvh::bvh_joint_order(s);
    assert_eq!(back.skeleton.joint_count(), s.joint_count());
    assert_eq!(back.postures.len(), postures.len());
    assert_eq!(back.rate_hz, 60.0);
    let rest = fk_of(s, &Posture::rest(s));
    let scale =
        (0..s.joint_count()).map(|j| (rest.joint_position(j) - rest.joint_position(0)).length()).fold(0.0, f64::max);
    let mut worst: f64 = 0.0;
    for (p, pb) in postures.iter().zip(&back.postures) {
        let fa = fk_of(s, p);
        let fb = fk_of(&back.skeleton, pb);
        for (k, &j) in order.iter().enumerate() {
            worst = worst.max((fa.joint_position(j) - fb.joint_position(k)).length());
        }
    }
    eprintln!("round trip {name}: {} frames, max position error {worst:.2e} m (size {scale:.2} m)", postures.len());
    assert!(worst <= 1e-6 * scale.max(0.1), "{name}: {worst} m");
    worst
}

#[test]
fn bvh_round_trip_cmu_skeleton() {
    let data = data_or_skip!();
    let clip = bvh::read_bvh(&data.join("bvh/cmu_01_01.bvh"), CMU_UNIT_M).unwrap();
    round_trip("cmu_random.bvh", &clip.skeleton, &random_postures(&clip.skeleton, 50, 7), 1.0);
    // The real motion, written in CMU units, comes back with the same values (direct channels).
    let path = temp_path("cmu_real.bvh");
    let frames = &clip.postures[..300];
    bvh::write_bvh_with(&path, &clip.skeleton, frames, clip.rate_hz, &BvhOptions { units_m: CMU_UNIT_M }).unwrap();
    let back = bvh::read_bvh(&path, CMU_UNIT_M).unwrap();
    std::fs::remove_file(&path).ok();
    assert_eq!(back.rate_hz, 120.0);
    let names: Vec<_> = back.skeleton.joints().iter().map(|j| &j.name).collect();
    let orig: Vec<_> = clip.skeleton.joints().iter().map(|j| &j.name).collect();
    assert_eq!(names, orig);
    for (a, b) in frames.iter().zip(&back.postures) {
        for (x, y) in a.q.iter().zip(&b.q) {
            assert!((x - y).abs() < 1e-8, "{x} {y}");
        }
    }
}

#[test]
fn bvh_round_trip_game_rig_in_centimetres() {
    let data = data_or_skip!();
    let clip = bvh::read_bvh(&data.join("bvh/cmu_02_01_walk_ccrig.bvh"), 0.01).unwrap();
    round_trip("rig_random.bvh", &clip.skeleton, &random_postures(&clip.skeleton, 30, 11), 0.01);
    round_trip("rig_real.bvh", &clip.skeleton, &clip.postures, 1.0);
}

#[test]
fn bvh_round_trip_asf_skeleton_with_rest_rotations() {
    let data = data_or_skip!();
    let parsed =
        asf::parse_asf(&std::fs::read_to_string(data.join("amc/01.asf")).unwrap(), None, Path::new("01.asf")).unwrap();
    let s = &parsed.skeleton;
    // lfemur, lfoot, lhumerus, lwrist, lthumb and their right twins have a frame turned from their parent's
    assert_eq!(s.joints().iter().filter(|j| j.rest_rotation.xyz().length() > 1e-6).count(), 10);
    round_trip("asf_random.bvh", s, &random_postures(s, 50, 5), 1.0);
    let amc = parsed.read_amc(&data.join("amc/01_01.amc")).unwrap();
    round_trip("asf_real.bvh", s, &amc[..400], CMU_UNIT_M);
}

/// A skeleton that exercises every conversion of the writer: a root with an offset (folded into
/// its position channels), rest rotations, an oblique hinge, a negative axis, a translation after a
/// rotation, a zero-dof joint with a rest rotation in the middle of a chain, and End Sites.
fn hand_built() -> Skeleton {
    let tilt = DQuat::from_axis_angle(DVec3::new(1.0, 2.0, -0.5).normalize(), 0.7);
    Skeleton::with_name(
        "hand-built",
        UpAxis::Z,
        vec![
            JointSpec::root("pelvis").with_dofs(Dof::free_root()),
            JointSpec::child("spine", "pelvis", DVec3::new(0.0, 0.02, 0.1)).with_rest_rotation(tilt).with_dofs(vec![
                Dof::rot_x(None),
                Dof::rot_y(None),
                Dof::rot_z(None),
            ]),
            JointSpec::child("neck", "spine", DVec3::new(0.0, 0.0, 0.4))
                .with_rest_rotation(DQuat::from_rotation_z(0.3))
                .with_dofs(vec![Dof::rotation(DVec3::new(1.0, 1.0, 0.0), None)]),
            JointSpec::child("head", "neck", DVec3::new(0.0, 0.0, 0.1))
                .with_rest_rotation(DQuat::from_rotation_y(-0.4)),
            JointSpec::child("head_tip", "head", DVec3::new(0.0, 0.0, 0.2)),
            JointSpec::child("hip", "pelvis", DVec3::new(0.1, 0.0, -0.05))
                .with_dofs(vec![Dof::rotation(-DVec3::X, None), Dof::rot_z(None)]),
            JointSpec::child("knee", "hip", DVec3::new(0.0, 0.0, -0.45))
                .with_dofs(vec![Dof::rot_x(None), Dof::translation(DVec3::Z, None)]),
            JointSpec::child("toe", "knee", DVec3::new(0.0, 0.1, -0.42)),
        ],
    )
    .unwrap()
}

#[test]
fn bvh_round_trip_hand_built_skeleton_with_rest_rotation() {
    let s = hand_built();
    let mut postures = random_postures(&s, 200, 3);
    postures[0] = Posture::rest(&s);
    round_trip("hand_built.bvh", &s, &postures, 1.0);
    round_trip("hand_built_mm.bvh", &s, &postures, 0.001);
    // The file: ROOT with 6 channels and OFFSET 0 (the offset folded in), every other joint with three
    // rotations in ZYX (a translation adds three positions), End Sites for the leaves, 6 decimals for
    // angles.
    let path = temp_path("hand_built_text.bvh");
    bvh::write_bvh(&path, &s, &postures[..2], 30.0).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    std::fs::remove_file(&path).ok();
    assert!(text.starts_with("HIERARCHY\nROOT pelvis\n{\n\tOFFSET 0.00000000 0.00000000 0.00000000\n"));
    assert!(text.contains("\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation\n"));
    assert!(text.contains(
        "JOINT spine\n\t{\n\t\tOFFSET 0.00000000 0.02000000 0.10000000\n\t\tCHANNELS 3 Zrotation Yrotation Xrotation\n"
    ));
    assert!(text.contains(
        "JOINT hip\n\t{\n\t\tOFFSET 0.10000000 0.00000000 -0.05000000\n\t\tCHANNELS 3 Zrotation Yrotation Xrotation\n"
    ));
    assert!(text.contains("CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation\n\t\t\tEnd Site"));
    assert_eq!(text.matches("End Site").count(), 2);
    assert!(text.contains("MOTION\nFrames: 2         \nFrame Time: 0.0333333333\n"));
    let first_row = text.lines().find(|l| l.starts_with(|c: char| c.is_ascii_digit() || c == '-')).unwrap();
    // 8 decimals for lengths, 6 for angles
    assert!(
        first_row.split(' ').all(|v| matches!(v.split('.').nth(1).map(str::len), Some(6) | Some(8))),
        "{first_row}"
    );
}

// ---------------------------------------------------------------------------------------------
// Crash safety
// ---------------------------------------------------------------------------------------------

#[test]
fn bvh_writer_dropped_without_finish_leaves_a_readable_file() {
    let s = hand_built();
    let postures = random_postures(&s, 25, 9);
    // 10 Hz: the count is patched at least every 10 frames (and every 0.1 s of wall time, which a
    // slow machine may reach in between). A writer that vanishes (mem::forget: no Drop, as when the
    // process is killed) after 25 frames leaves at least the 20 committed frames, and their count.
    let path = temp_path("crash.bvh");
    let mut w = BvhWriter::create(&path, &s, 10.0).unwrap();
    for p in &postures {
        w.write_frame(p).unwrap();
    }
    std::mem::forget(w);
    let text = std::fs::read_to_string(&path).unwrap();
    let back = bvh::read_bvh(&path, 1.0).unwrap();
    let committed = back.postures.len();
    assert!((20..=25).contains(&committed), "{committed} frames");
    assert!(text.contains(&format!("Frames: {committed:<10}\n")));
    assert_eq!(text.lines().filter(|l| l.starts_with(|c: char| c.is_ascii_digit() || c == '-')).count(), committed);
    // a torn row after the committed ones (a crash in the middle of a write) is ignored
    std::fs::write(&path, format!("{text}0.1 0.2 0.")).unwrap();
    assert_eq!(bvh::read_bvh(&path, 1.0).unwrap().postures.len(), committed);
    // a writer dropped without finish (an early return, a panic) commits everything it has
    let mut w = BvhWriter::create(&path, &s, 10.0).unwrap();
    for p in &postures {
        w.write_frame(p).unwrap();
    }
    assert_eq!(w.frames_written(), 25);
    drop(w);
    assert_eq!(bvh::read_bvh(&path, 1.0).unwrap().postures.len(), 25);
    // wrong posture sizes and non-finite values are errors, not rows
    let mut w = BvhWriter::create(&path, &s, 10.0).unwrap();
    assert!(w.write_frame(&Posture { q: vec![0.0; 3] }).is_err());
    let mut bad = Posture::rest(&s);
    bad.q[4] = f64::NAN;
    assert!(w.write_frame(&bad).is_err());
    w.finish().unwrap();
    assert_eq!(bvh::read_bvh(&path, 1.0).unwrap().postures.len(), 0);
    std::fs::remove_file(&path).ok();
}

// ---------------------------------------------------------------------------------------------
// Aliases
// ---------------------------------------------------------------------------------------------

fn resolves(s: &Skeleton, alias: &str) -> String {
    s.joint_index(alias).map(|j| s.joint(j).name.clone()).unwrap_or_else(|| panic!("'{alias}' does not resolve"))
}

#[test]
fn builtin_aliases_resolve_on_cmu_bvh_asf_and_game_rig() {
    let data = data_or_skip!();
    let mut cmu = bvh::read_bvh(&data.join("bvh/cmu_01_01.bvh"), CMU_UNIT_M).unwrap().skeleton;
    let mut asf_s = asf::read_asf(&data.join("amc/01.asf"), None).unwrap();
    let mut rig = bvh::read_bvh(&data.join("bvh/cmu_02_01_walk_ccrig.bvh"), 0.01).unwrap().skeleton;
    let n_cmu = apply_builtin_aliases(&mut cmu);
    let n_asf = apply_builtin_aliases(&mut asf_s);
    let n_rig = apply_builtin_aliases(&mut rig);
    eprintln!("aliases added: CMU BVH {n_cmu}, CMU ASF {n_asf}, game rig {n_rig}");
    assert_eq!((n_cmu, n_asf, n_rig), (32, 32, 24));
    let expect = [
        ("l_wrist", ["LeftHand", "lwrist", "CC_Base_L_Hand"]),
        ("skullbase", ["Head", "head", "CC_Base_Head"]),
        ("r_knee", ["RightLeg", "rtibia", "CC_Base_R_Calf"]),
        ("humanoid_root", ["Hips", "root", "CC_Base_Hip"]),
        ("l_shoulder", ["LeftArm", "lhumerus", "CC_Base_L_Upperarm"]),
        ("l_elbow", ["LeftForeArm", "lradius", "CC_Base_L_Forearm"]),
        ("r_hip", ["RightUpLeg", "rfemur", "CC_Base_R_Thigh"]),
        ("l_ankle", ["LeftFoot", "lfoot", "CC_Base_L_Foot"]),
        ("vl5", ["LowerBack", "lowerback", "CC_Base_Waist"]),
        ("vc7", ["Neck", "lowerneck", "CC_Base_NeckTwist01"]),
        ("l_metatarsophalangeal", ["LeftToeBase", "ltoes", "CC_Base_L_ToeBase"]),
    ];
    for (alias, targets) in expect {
        assert_eq!(resolves(&cmu, alias), targets[0], "{alias}");
        assert_eq!(resolves(&asf_s, alias), targets[1], "{alias}");
        assert_eq!(resolves(&rig, alias), targets[2], "{alias}");
    }
    assert_eq!(resolves(&cmu, "skull_tip"), "Head_end");
    assert_eq!(resolves(&asf_s, "l_toe_tip"), "ltoes_end");
    assert_eq!(resolves(&cmu, "r_hand_tip"), "RFingers_end");
    // the shoulder joint is where the upper arm starts: at the end of the clavicle
    let fk = fk_of(&cmu, &Posture::rest(&cmu));
    let sc = cmu.joint_index("l_sternoclavicular").unwrap();
    let sh = cmu.joint_index("l_shoulder").unwrap();
    assert!(((fk.joint_position(sh) - fk.joint_position(sc)).length() - 3.58396 * CMU_UNIT_M).abs() < 1e-4);
}

#[test]
fn alias_file_loads_and_applies() {
    let path = temp_path("aliases.txt");
    std::fs::write(&path, "# my rig\r\n\r\nl_wrist = CC_Base_L_Hand  # the hand\r\nnose=CC_Base_Head\n").unwrap();
    let pairs = load_alias_file(&path).unwrap();
    assert_eq!(pairs.len(), 2);
    std::fs::write(&path, "l_wrist CC_Base_L_Hand\n").unwrap();
    let e = load_alias_file(&path).unwrap_err().to_string();
    assert!(e.contains("line 1") && e.contains("aliases.txt"), "{e}");
    std::fs::remove_file(&path).ok();
    assert!(load_alias_file(&path).is_err());
    let s = hand_built();
    let mut s2 = s.clone();
    let unknown = s2.add_aliases(&[("nose".into(), "head".into()), ("x".into(), "missing".into())]).unwrap();
    assert_eq!(unknown, vec!["missing".to_string()]);
    assert_eq!(s2.joint_index("nose"), s.joint_index("head"));
}

// ---------------------------------------------------------------------------------------------
// Robustness
// ---------------------------------------------------------------------------------------------

const SMALL_BVH: &str = "HIERARCHY\nROOT Hips\n{\n\tOFFSET 0 0 0\n\tCHANNELS 6 Xposition Yposition Zposition Zrotation \
    Yrotation Xrotation\n\tJOINT Leg\n\t{\n\t\tOFFSET 1 -2 0\n\t\tCHANNELS 3 Zrotation Yrotation Xrotation\n\t\tEnd Site\n\
    \t\t{\n\t\t\tOFFSET 0 -3 0\n\t\t}\n\t}\n}\nMOTION\nFrames: 2\nFrame Time: 0.0083333\n1 2 3 4 5 6 7 8 9\n1 2 3 4 5 6 7 8 9\n";
const SMALL_ASF: &str = ":version 1.10\n:name VICON\n:units\n  mass 1.0\n  length 0.45\n  angle deg\n:documentation\n  x\n\
    :root\n   order TX TY TZ RX RY RZ\n   axis XYZ\n   position 0 0 0\n   orientation 0 0 0\n:bonedata\n  begin\n     id 1\n\
    name lfemur\n     direction 0.34202 -0.939693 0\n     length 7.1578\n     axis 0 0 20  XYZ\n    dof rx ry rz\n\
    limits (-160.0 20.0)\n           (-70.0 70.0)\n           (-60.0 70.0)\n  end\n:hierarchy\n  begin\n    root lfemur\n  end\n";
const SMALL_AMC: &str =
    ":FULLY-SPECIFIED\n:DEGREES\n1\nroot 9.37 17.86 -17.31 -2.01 -7.59 -3.23\nlfemur 4.0 1.2 -13.8\n2\n\
    root 9.37 17.86 -17.31 -2.06 -7.58 -3.10\nlfemur 4.1 1.3 -13.9\n";

const VOCABULARY: &[&str] = &[
    "{",
    "}",
    "ROOT x",
    "JOINT j",
    "End Site",
    "OFFSET",
    "CHANNELS",
    "CHANNELS 3",
    "CHANNELS 99999999999",
    "Xrotation",
    "Yposition",
    "MOTION",
    "Frames:",
    "Frames: 99999999999999999999",
    "Frames: 1000000000",
    "Frame Time:",
    "Frame Time: 0",
    "-1e309",
    "nan",
    "inf",
    "-inf",
    "1e308",
    "0",
    "-0",
    ".5",
    "\n",
    "\r\n",
    "\t",
    " ",
    "é",
    "😀",
    ":root",
    ":bonedata",
    ":hierarchy",
    "begin",
    "end",
    "name",
    "dof rx ry rz l",
    "limits (",
    ")",
    "(-inf inf)",
    "axis 0 0 0 XYZ",
    "axis 1 2 3 XXY",
    "order TX RX",
    "direction 1 0 0",
    "length -1",
    "root lfemur",
    "lfemur root",
    "1",
    "2",
    "3",
    ":DEGREES",
    ":RADIANS",
    "lfemur 1 2",
    "root",
    "#",
    ",",
];

#[derive(Debug, Clone)]
enum Edit {
    Truncate(usize),
    Delete(usize, usize),
    Insert(usize, usize),
    Duplicate(usize, usize),
    Swap(usize, usize),
}

fn edit_strategy() -> impl Strategy<Value = Edit> {
    prop_oneof![
        any::<usize>().prop_map(Edit::Truncate),
        (any::<usize>(), 0usize..40).prop_map(|(a, n)| Edit::Delete(a, n)),
        (any::<usize>(), 0..VOCABULARY.len()).prop_map(|(a, w)| Edit::Insert(a, w)),
        (any::<usize>(), 0usize..200).prop_map(|(a, n)| Edit::Duplicate(a, n)),
        (any::<usize>(), any::<usize>()).prop_map(|(a, b)| Edit::Swap(a, b)),
    ]
}

fn char_floor(s: &str, i: usize) -> usize {
    let mut i = i.min(s.len());
    while !s.is_char_boundary(i) {
        i -= 1;
    }
    i
}

fn apply_edits(seed: &str, edits: &[Edit]) -> String {
    let mut s = seed.to_string();
    for e in edits {
        let len = s.len().max(1);
        match *e {
            Edit::Truncate(a) => {
                let a = char_floor(&s, a % len);
                s.truncate(a);
            }
            Edit::Delete(a, n) => {
                let a = char_floor(&s, a % len);
                let b = char_floor(&s, a + n);
                s.replace_range(a..b, "");
            }
            Edit::Insert(a, w) => {
                let a = char_floor(&s, a % len);
                s.insert_str(a, VOCABULARY[w]);
            }
            Edit::Duplicate(a, n) => {
                let a = char_floor(&s, a % len);
                let b = char_floor(&s, a + n);
                let piece = s[a..b].to_string();
                s.insert_str(b, &piece);
            }
            Edit::Swap(a, b) => {
                // swap two lines
                let mut lines: Vec<&str> = s.split('\n').collect();
                let n = lines.len();
                lines.swap(a % n, b % n);
                s = lines.join("\n");
            }
        }
    }
    s
}

#[test]
fn garbled_bvh_asf_amc_never_panic() {
    let t0 = Instant::now();
    let mut bvh_seeds = vec![SMALL_BVH.to_string()];
    let mut asf_seeds = vec![SMALL_ASF.to_string()];
    let mut amc_seeds = vec![SMALL_AMC.to_string()];
    if let Some(data) = data_dir() {
        // real files, cut to a few frames so that a case stays fast
        let cut = |text: String, keep_after_motion: usize, frames: Option<&str>| -> String {
            let mut out = Vec::new();
            let mut after = None;
            for l in text.lines() {
                if after.is_some_and(|a: usize| a >= keep_after_motion) {
                    break;
                }
                match (&mut after, frames) {
                    (Some(a), _) => {
                        *a += 1;
                        if l.starts_with("Frames") {
                            out.push(frames.unwrap_or(l).to_string());
                            continue;
                        }
                    }
                    (None, _) if l.trim() == "MOTION" => after = Some(0),
                    _ => {}
                }
                out.push(l.to_string());
            }
            out.join("\n")
        };
        let read = |p: &str| String::from_utf8_lossy(&std::fs::read(data.join(p)).unwrap()).into_owned();
        bvh_seeds.push(cut(read("bvh/cmu_01_01.bvh"), 8, Some("Frames: 5")));
        bvh_seeds.push(cut(read("bvh/cmu_02_01_walk_ccrig.bvh"), 6, Some("Frames: 3")));
        asf_seeds.push(read("amc/01.asf"));
        amc_seeds.push(read("amc/01_01.amc").lines().take(100).collect::<Vec<_>>().join("\r\n"));
    }
    let asf_for_amc: Vec<AsfSkeleton> =
        asf_seeds.iter().map(|t| asf::parse_asf(t, None, Path::new("seed.asf")).unwrap()).collect();
    for t in &bvh_seeds {
        bvh::read_bvh_str(t, 1.0, Path::new("seed.bvh")).unwrap();
    }
    for (k, t) in amc_seeds.iter().enumerate() {
        asf_for_amc[k].read_amc_str(t, Path::new("seed.amc")).unwrap();
    }

    let cases = AtomicUsize::new(0);
    let oks = AtomicUsize::new(0);
    let config = Config { cases: 6000, failure_persistence: None, ..Config::default() };
    let mut runner = TestRunner::new_with_rng(config, TestRng::deterministic_rng(RngAlgorithm::ChaCha));
    let strategy = (0usize..3, 0usize..16, proptest::collection::vec(edit_strategy(), 1..5));
    runner
        .run(&strategy, |(kind, seed, edits)| {
            cases.fetch_add(1, Ordering::Relaxed);
            let ok = match kind {
                0 => {
                    let text = apply_edits(&bvh_seeds[seed % bvh_seeds.len()], &edits);
                    let r = bvh::read_bvh_str(&text, 0.01, Path::new("fuzz.bvh"));
                    if let Ok(clip) = &r {
                        // whatever was read can be written back
                        let path = temp_path(&format!("fuzz_{}.bvh", cases.load(Ordering::Relaxed) % 4));
                        if clip.postures.iter().all(|p| p.is_finite()) {
                            bvh::write_bvh(&path, &clip.skeleton, &clip.postures, clip.rate_hz).unwrap();
                            std::fs::remove_file(&path).ok();
                        }
                    }
                    r.is_ok()
                }
                1 => {
                    let text = apply_edits(&asf_seeds[seed % asf_seeds.len()], &edits);
                    let r = asf::parse_asf(&text, None, Path::new("fuzz.asf"));
                    if let Ok(parsed) = &r {
                        let _ = parsed.read_amc_str(&amc_seeds[seed % amc_seeds.len()], Path::new("fuzz.amc"));
                    }
                    r.is_ok()
                }
                _ => {
                    let k = seed % amc_seeds.len();
                    let text = apply_edits(&amc_seeds[k], &edits);
                    let a = asf_for_amc[k].read_amc_str(&text, Path::new("fuzz.amc")).is_ok();
                    let b =
                        asf::read_amc_str(&text, &asf_for_amc[k].skeleton, CMU_UNIT_M, Path::new("fuzz.amc")).is_ok();
                    a && b
                }
            };
            if ok {
                oks.fetch_add(1, Ordering::Relaxed);
            }
            Ok(())
        })
        .unwrap();
    let elapsed = t0.elapsed().as_secs_f64();
    eprintln!(
        "fuzz: {} garbled BVH/ASF/AMC cases ({} parsed, the rest rejected with an error), no panic, {elapsed:.2} s",
        cases.load(Ordering::Relaxed),
        oks.load(Ordering::Relaxed)
    );
    assert!(cases.load(Ordering::Relaxed) >= 6000);
    assert!(elapsed < 20.0, "the harness took {elapsed} s");
}

#[test]
fn bvh_rejects_rows_of_the_wrong_length_naming_the_line() {
    let text = SMALL_BVH.replace("1 2 3 4 5 6 7 8 9\n1 2 3", "1 2 3 4 5 6 7 8 9\n1 2");
    let e = bvh::read_bvh_str(&text, 1.0, Path::new("short.bvh")).unwrap_err().to_string();
    assert!(e.contains("short.bvh") && e.contains("line 20") && e.contains("8 values"), "{e}");
    let e = bvh::read_bvh_str(&SMALL_BVH.replace("Frames: 2", "Frames: 3"), 1.0, Path::new("t.bvh")).unwrap_err();
    assert!(e.to_string().contains("2 of 3 frames"), "{e}");
    // tabs, CRLF, spaces: all the same
    let crlf = SMALL_BVH.replace('\n', "\r\n").replace('\t', "    ");
    let a = bvh::read_bvh_str(SMALL_BVH, 1.0, Path::new("a.bvh")).unwrap();
    let b = bvh::read_bvh_str(&crlf, 1.0, Path::new("b.bvh")).unwrap();
    assert_eq!(a.postures, b.postures);
}

#[test]
fn deeply_nested_bvh_is_read_and_written_without_recursion() {
    // 20 000 nested joints: the parser, the skeleton and the writer walk the tree with explicit stacks.
    let depth = 20_000;
    let mut text = String::from("HIERARCHY\nROOT j0\n{\nOFFSET 0 0 0\nCHANNELS 1 Zrotation\n");
    for k in 1..depth {
        text.push_str(&format!("JOINT j{k}\n{{\nOFFSET 0 0.001 0\nCHANNELS 1 Zrotation\n"));
    }
    text.push_str(&"}\n".repeat(depth));
    text.push_str("MOTION\nFrames: 1\nFrame Time: 0.01\n");
    text.push_str(&"0 ".repeat(depth));
    text.push('\n');
    let clip = bvh::read_bvh_str(&text, 1.0, Path::new("deep.bvh")).unwrap();
    assert_eq!(clip.skeleton.joint_count(), depth);
    let path = temp_path("deep.bvh");
    bvh::write_bvh(&path, &clip.skeleton, &clip.postures, 100.0).unwrap();
    assert_eq!(bvh::read_bvh(&path, 1.0).unwrap().skeleton.joint_count(), depth);
    std::fs::remove_file(&path).ok();
}
