//! How thick the viewer draws each segment of a skeleton, from its bone lengths alone.
//!
//! The page draws every bone as a capsule, so that a capture is judged by a body and not by a stick
//! figure. Skeletons come from anywhere (the default humanoid, BVH and ASF imports with or without
//! fingers, any joint names), so the radii cannot come from names or from masses: an imported rig's
//! masses are shared out by bone length (see `crate::rig::assign_length_masses`), which would make
//! every limb equally thick. What every skeleton has is its tree and its bone lengths, and two rules
//! of thumb turn those into a plausible body:
//!
//! - **Leonardo's rule of trees** (a branch's cross-section is the sum of the cross-sections of the
//!   branches it carries): a bone's area is the area its own length would give, plus that of each
//!   limb that hangs below it. A thigh carries the shank and foot, so it is thicker than the shank;
//!   the spine carries two arms and the head, so it is the thickest; a finger carries nothing.
//! - **Geometric similarity**: a limb on its own is drawn with a radius proportional to its length
//!   ([`RADIUS_PER_LIMB_LENGTH`]), so radii scale with the skeleton and any unit works.
//!
//! Two parts of a body break those rules, and are found by geometry, not by name: the head, a short
//! end bone on a wide skull (the highest end of the standing pose gets at least
//! [`HEAD_RADIUS_PER_HEIGHT`] of the height), and the "root at the floor" of game rigs, a positioning
//! node whose bone up to the hips is no body part (drawn at the thinnest radius). An *end* is a joint
//! with no bone of nonzero length below it: imported rigs often close each chain with an end site at
//! the joint itself.
//!
//! Every radius is finally kept between [`MIN_RADIUS_PER_HEIGHT`] (fingers and toes stay visible)
//! and [`MAX_RADIUS_PER_HEIGHT`] of the skeleton's height. These rules look at the skeleton's neutral
//! pose ([`Posture::neutral`]): the standing pose, in which [`Skeleton::up`] is defined (an imported
//! rig's zero pose may point its limbs anywhere).

use crate::kinematics::{forward_kinematics, FkBuffer};
use crate::posture::Posture;
use crate::skeleton::Skeleton;

/// Radius of a limb drawn on its own, per unit of its length. Chosen so that the default humanoid
/// (de Leva's proportions) gets a thigh of 0.086 m and a forearm of 0.036 m, near an adult man's
/// thigh and forearm girths divided by 2π.
pub const RADIUS_PER_LIMB_LENGTH: f64 = 0.11;
/// The thinnest segment, per unit of the skeleton's height (about 9 mm for 1.75 m: a finger).
pub const MIN_RADIUS_PER_HEIGHT: f64 = 0.005;
/// The thickest segment, per unit of height (about 0.15 m for 1.75 m: a chest's half-width, more
/// than its half-depth, which a round capsule cannot tell apart).
pub const MAX_RADIUS_PER_HEIGHT: f64 = 0.085;
/// The head's radius at least, per unit of height (about 0.097 m for 1.75 m: half a head's width
/// is 0.075 to 0.08 m, its height 0.23 m; a capsule a little wider reads as a head).
pub const HEAD_RADIUS_PER_HEIGHT: f64 = 1.0 / 18.0;
/// A root closer than this (per unit of height) to the lowest other joint of the standing pose is a
/// node on the floor, not a body part.
const GROUND_ROOT_PER_HEIGHT: f64 = 0.05;

/// The skeleton's size: the extent of its neutral pose along its up axis (its stature), or the
/// longest side of the box around its joints for a skeleton that is flat along that axis. Zero for
/// a skeleton whose joints all coincide.
pub fn skeleton_size_m(skeleton: &Skeleton) -> f64 {
    size_of(skeleton, &neutral_positions(skeleton))
}

fn size_of(skeleton: &Skeleton, positions: &[glam::DVec3]) -> f64 {
    let up = skeleton.up.vector();
    let mut lo = glam::DVec3::splat(f64::INFINITY);
    let mut hi = glam::DVec3::splat(f64::NEG_INFINITY);
    let (mut lo_up, mut hi_up) = (f64::INFINITY, f64::NEG_INFINITY);
    for p in positions {
        lo = lo.min(*p);
        hi = hi.max(*p);
        lo_up = lo_up.min(p.dot(up));
        hi_up = hi_up.max(p.dot(up));
    }
    let (extent, stature) = (hi - lo, hi_up - lo_up);
    if !extent.is_finite() || !stature.is_finite() {
        0.0
    } else if stature > 0.0 {
        stature
    } else {
        extent.max_element()
    }
}

fn neutral_positions(skeleton: &Skeleton) -> Vec<glam::DVec3> {
    let mut fk = FkBuffer::new(skeleton);
    forward_kinematics(skeleton, &Posture::neutral(skeleton), &mut fk);
    (0..skeleton.joint_count()).map(|j| fk.joint_position(j)).collect()
}

/// The radius of the capsule drawn from each joint's parent to the joint, metres, in joint order
/// (0 for the root, which has no bone). See the module docs for the rules.
pub fn segment_radii_m(skeleton: &Skeleton) -> Vec<f64> {
    let n = skeleton.joint_count();
    let bone_m = bone_lengths_m(skeleton);
    let reach_m = reach_m(skeleton, &bone_m);
    let positions = neutral_positions(skeleton);
    let height_m = size_of(skeleton, &positions);
    let (min_m, max_m) = if height_m > 0.0 {
        (MIN_RADIUS_PER_HEIGHT * height_m, MAX_RADIUS_PER_HEIGHT * height_m)
    } else {
        (0.0, f64::INFINITY)
    };
    let mut radii: Vec<f64> = (0..n)
        .map(|j| {
            if skeleton.joint(j).parent.is_none() {
                return 0.0;
            }
            let carried: f64 = skeleton.children(j).iter().map(|&c| (bone_m[c] + reach_m[c]).powi(2)).sum();
            (RADIUS_PER_LIMB_LENGTH * (bone_m[j].powi(2) + carried).sqrt()).clamp(min_m, max_m)
        })
        .collect();
    if height_m <= 0.0 {
        return radii;
    }
    let up = skeleton.up.vector();
    let height_of = |j: usize| positions[j].dot(up);
    let root = skeleton.root();
    let lowest_other = (0..n).filter(|&j| j != root).map(height_of).fold(f64::INFINITY, f64::min);
    if lowest_other.is_finite() && height_of(root) - lowest_other < GROUND_ROOT_PER_HEIGHT * height_m {
        for &c in skeleton.children(root) {
            radii[c] = min_m;
        }
    }
    let head = (0..n)
        .filter(|&j| j != root && reach_m[j] == 0.0 && bone_m[j] > 0.0)
        .max_by(|&a, &b| height_of(a).total_cmp(&height_of(b)));
    if let Some(h) = head {
        radii[h] = radii[h].max(HEAD_RADIUS_PER_HEIGHT * height_m).min(max_m);
    }
    radii
}

/// The length of the bone from each joint's parent to the joint (0 for the root).
fn bone_lengths_m(skeleton: &Skeleton) -> Vec<f64> {
    (0..skeleton.joint_count())
        .map(|j| if skeleton.joint(j).parent.is_some() { skeleton.joint(j).offset_m.length() } else { 0.0 })
        .collect()
}

/// The longest chain of bones below each joint. Parents come before children in a skeleton, so a
/// reverse pass sees every child before its parent.
fn reach_m(skeleton: &Skeleton, bone_m: &[f64]) -> Vec<f64> {
    let mut reach_m = vec![0.0f64; bone_m.len()];
    for j in (0..bone_m.len()).rev() {
        reach_m[j] = skeleton.children(j).iter().map(|&c| bone_m[c] + reach_m[c]).fold(0.0, f64::max);
    }
    reach_m
}

/// Whether each joint is an end of the body: no bone of nonzero length below it. The page ends such
/// a bone's capsule at the joint (a fingertip, the top of the head) instead of letting its cap bulge
/// past it.
pub fn body_ends(skeleton: &Skeleton) -> Vec<bool> {
    reach_m(skeleton, &bone_lengths_m(skeleton)).iter().map(|&r| r == 0.0).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::skeleton::{Dof, JointSpec, UpAxis};
    use glam::DVec3;

    /// A stick person, +Z up, lengths scaled by `s`: root at the hips, a spine with a head and two
    /// arms (one with two fingers), two legs.
    fn person(s: f64) -> Skeleton {
        let v = |x: f64, y: f64, z: f64| DVec3::new(x, y, z) * s;
        let specs = vec![
            JointSpec::root("hips").with_dofs(Dof::free_root()),
            JointSpec::child("chest", "hips", v(0.0, 0.0, 0.5)),
            JointSpec::child("neck", "chest", v(0.0, 0.0, 0.1)),
            JointSpec::child("head_top", "neck", v(0.0, 0.0, 0.2)),
            // An end site at the joint itself, as imported rigs have: the head still ends there.
            JointSpec::child("head_top_end", "head_top", DVec3::ZERO),
            JointSpec::child("l_shoulder", "chest", v(-0.2, 0.0, 0.0)),
            JointSpec::child("l_elbow", "l_shoulder", v(0.0, 0.0, -0.3)),
            JointSpec::child("l_wrist", "l_elbow", v(0.0, 0.0, -0.27)),
            JointSpec::child("l_finger_a", "l_wrist", v(0.0, 0.0, -0.1)),
            JointSpec::child("l_finger_a_tip", "l_finger_a", v(0.0, 0.0, -0.03)),
            JointSpec::child("l_finger_b", "l_wrist", v(0.0, 0.01, -0.1)),
            JointSpec::child("r_shoulder", "chest", v(0.2, 0.0, 0.0)),
            JointSpec::child("r_elbow", "r_shoulder", v(0.0, 0.0, -0.3)),
            JointSpec::child("r_wrist", "r_elbow", v(0.0, 0.0, -0.27)),
            JointSpec::child("l_hip", "hips", v(-0.1, 0.0, 0.0)),
            JointSpec::child("l_knee", "l_hip", v(0.0, 0.0, -0.43)),
            JointSpec::child("l_ankle", "l_knee", v(0.0, 0.0, -0.43)),
            JointSpec::child("r_hip", "hips", v(0.1, 0.0, 0.0)),
            JointSpec::child("r_knee", "r_hip", v(0.0, 0.0, -0.43)),
            JointSpec::child("r_ankle", "r_knee", v(0.0, 0.0, -0.43)),
        ];
        Skeleton::with_name("person", UpAxis::Z, specs).expect("a valid skeleton")
    }

    fn radius(sk: &Skeleton, radii: &[f64], name: &str) -> f64 {
        radii[sk.joint_index(name).expect("joint")]
    }

    #[test]
    fn trunk_thighs_thick_forearms_and_fingers_thin() {
        let sk = person(1.0);
        let r = segment_radii_m(&sk);
        let height = skeleton_size_m(&sk);
        assert!((height - 1.66).abs() < 1e-9, "size {height} m: ankles to the head's top");
        let chest = radius(&sk, &r, "chest");
        let thigh = radius(&sk, &r, "l_knee");
        let shank = radius(&sk, &r, "l_ankle");
        let upper_arm = radius(&sk, &r, "l_elbow");
        let forearm = radius(&sk, &r, "l_wrist");
        let finger = radius(&sk, &r, "l_finger_a_tip");
        assert!(chest > thigh && thigh > shank && shank > forearm, "{chest} {thigh} {shank} {forearm}");
        assert!(upper_arm > forearm && forearm > finger, "{upper_arm} {forearm} {finger}");
        // Plausible adult sizes in metres for a 1.66 m person.
        assert!((0.06..0.1).contains(&thigh), "thigh {thigh} m");
        assert!((0.025..0.045).contains(&forearm), "forearm {forearm} m");
        assert!((0.1..=0.15).contains(&chest), "chest {chest} m");
        assert!((finger - MIN_RADIUS_PER_HEIGHT * height).abs() < 1e-12, "finger {finger} m: the thinnest");
        // The head is the highest end: wider than its short bone alone would make it.
        let head = radius(&sk, &r, "head_top");
        assert!((head - HEAD_RADIUS_PER_HEIGHT * height).abs() < 1e-12, "head {head} m");
        assert_eq!(r[sk.root()], 0.0, "the root has no bone");
        let ends = body_ends(&sk);
        let is_end = |name: &str| ends[sk.joint_index(name).expect("joint")];
        assert!(is_end("head_top") && is_end("head_top_end") && is_end("l_finger_b") && is_end("r_wrist"));
        assert!(!is_end("neck") && !is_end("l_wrist") && !is_end("hips"));
    }

    #[test]
    fn radii_scale_with_the_units() {
        let m = segment_radii_m(&person(1.0));
        let cm = segment_radii_m(&person(100.0));
        for (a, b) in m.iter().zip(&cm) {
            assert!((a * 100.0 - b).abs() < 1e-9 * b.max(1.0), "{a} m vs {b} cm");
        }
    }

    #[test]
    fn a_root_on_the_floor_is_no_body_part() {
        // A game rig's root sits on the floor with one long bone up to the hips.
        let mut specs = vec![
            JointSpec::root("rig_root").with_dofs(Dof::free_root()),
            JointSpec::child("hips", "rig_root", DVec3::new(0.0, 0.0, 0.9)),
            JointSpec::child("chest", "hips", DVec3::new(0.0, 0.0, 0.5)),
            JointSpec::child("head_top", "chest", DVec3::new(0.0, 0.0, 0.3)),
        ];
        for side in [-1.0, 1.0] {
            let hip = if side < 0.0 { "l_hip" } else { "r_hip" };
            let knee = if side < 0.0 { "l_knee" } else { "r_knee" };
            let ankle = if side < 0.0 { "l_ankle" } else { "r_ankle" };
            specs.push(JointSpec::child(hip, "hips", DVec3::new(0.1 * side, 0.0, 0.0)));
            specs.push(JointSpec::child(knee, hip, DVec3::new(0.0, 0.0, -0.45)));
            specs.push(JointSpec::child(ankle, knee, DVec3::new(0.0, 0.0, -0.45)));
        }
        let sk = Skeleton::with_name("rig", UpAxis::Z, specs).expect("a valid skeleton");
        let r = segment_radii_m(&sk);
        let height = skeleton_size_m(&sk);
        let hips = radius(&sk, &r, "hips");
        assert!((hips - MIN_RADIUS_PER_HEIGHT * height).abs() < 1e-12, "the floor-to-hips bone: {hips}");
        assert!(radius(&sk, &r, "l_knee") > 5.0 * hips);
    }
}
