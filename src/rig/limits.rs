//! Anatomical limits for imported skeletons, mapped from the default humanoid.
//!
//! A BVH file has no limits, and without them a solver bends knees backwards whenever that meets a
//! goal sooner. The default humanoid (`skeletons/humanoid.ron`) has the clinical ranges of motion
//! (AAOS, Kapandji), measured from the anatomical standing pose, which is its zero pose. An imported
//! joint has Euler channels about its own local axes, whose anatomical meaning depends on the rig: a
//! knee's flexion may be its `Xrotation` on one rig and its `Zrotation`, negated, on another. So the
//! mapping goes through the world, in the neutral pose ([`super::neutral`]), where both skeletons
//! stand the same way:
//!
//! - each skeleton's body axes (forward, left, up) are found from its hips and head;
//! - every rotation degree of freedom of a mapped joint has a world axis in the neutral pose, written
//!   in those body axes; so has every degree of freedom of the humanoid's joint of the same H-Anim
//!   name, in its zero pose;
//! - an imported degree of freedom takes the range of the humanoid's degree of freedom whose axis is
//!   within about 25 degrees of its own (|cos| >= 0.9), the sign of the cosine saying whether positive
//!   values turn the same way (a knee axis pointing right instead of left flips the range), and the
//!   range is placed around the neutral value: `neutral + sign * (min, max)`. Rotating about parallel
//!   axes through the same joint moves the bone the same way, so a knee whose flexion axis is matched
//!   this way bends its shank backwards for the humanoid's flexion values and cannot hyperextend past
//!   the neutral (straight) leg;
//! - an axis that matches none (an oblique channel, or one the humanoid's joint does not have, such
//!   as a knee's second and third channels) gets a wide range around its neutral value (plus or
//!   minus 45 degrees): the humanoid's joint does not turn that way, and left free such a channel
//!   folds a knee sideways; the range is wide because a rig's flexion axis may be oblique to its
//!   channels. Elbows are the exception: a rig may spread one flexion axis over all three of its
//!   channels (the CMU skeleton's forearms bend up to 157 degrees in their third), so their
//!   channels that match nothing stay unlimited;
//! - the axial rotation of a limb joint (forearm pronation, hip and shoulder rotation about the
//!   bone) is left unlimited: where its zero lies is a matter of rig convention (the CMU skeleton's
//!   forearms turn past the humanoid's 80 degrees of pronation in ordinary motion, and game rigs
//!   carry part of it in twist bones), so a range placed around the neutral value would cut real
//!   motion. A clavicle is not a limb in this sense: it runs across the body, and its turn about
//!   the up axis is protraction, which has a range.
//!
//! Mapped joints: the hips, knees, clavicles (`l_sternoclavicular`), shoulders, elbows, the spine
//! (`vl5`, `vt10`), the neck (`vc7`) and the head (`skullbase`). Joints that already have limits (an ASF file's) are left alone.

use super::neutral::body_axes;
use crate::kinematics::{forward_kinematics, FkBuffer};
use crate::posture::Posture;
use crate::skeleton::file::{parse_skeleton_ron, SkeletonFileError};
use crate::skeleton::{DofKind, LimitSource, Skeleton};
use glam::DVec3;

/// The default humanoid, whose ranges are mapped.
const HUMANOID_RON: &str = include_str!("../../skeletons/humanoid.ron");

/// The H-Anim joints whose ranges are mapped.
pub const MAPPED_JOINTS: &[&str] = &[
    "vl5",
    "vt10",
    "vc7",
    "skullbase",
    "l_hip",
    "r_hip",
    "l_knee",
    "r_knee",
    "l_sternoclavicular",
    "r_sternoclavicular",
    "l_shoulder",
    "r_shoulder",
    "l_elbow",
    "r_elbow",
];

/// The mapped joints of the spine; the others are limb joints.
const SPINE: &[&str] = &["vl5", "vt10", "vc7", "skullbase"];

/// |cos| between two axes above which they are taken for the same axis (about 25 degrees).
const SAME_AXIS_COS: f64 = 0.9;

/// The default humanoid skeleton (the one shipped in `skeletons/humanoid.ron`, built in). It cannot
/// fail unless that file was broken at build time; the error is the parser's, unchanged.
pub fn default_humanoid() -> Result<Skeleton, SkeletonFileError> {
    parse_skeleton_ron(HUMANOID_RON)
}

/// Maps the humanoid's ranges onto `skeleton` (which must carry H-Anim aliases and its neutral pose);
/// returns one note per mapped joint.
pub fn map_humanoid_limits(skeleton: &mut Skeleton) -> Vec<String> {
    let Ok(humanoid) = default_humanoid() else {
        return vec!["the default humanoid could not be read: no limits mapped".into()];
    };
    map_limits_from(&humanoid, skeleton)
}

/// Neutral plus or minus this, for a rotation of a mapped joint about an axis that none of the
/// humanoid joint's degrees of freedom matches (a knee's abduction and spin, a clavicle's third
/// channel): the humanoid's joint does not turn that way, and an unlimited channel there lets the
/// solver fold a knee sideways or spin a clavicle, the arm with it, whenever that meets a goal
/// sooner. The range is wide because a rig's flexion axis may be oblique to its channels: the CMU
/// skeleton's captures hold 6 to 20 degrees in their knees' second and third channels while the
/// knee flexes by up to 88, and ranges of 10 or 20 degrees there sent six_point's solve astray on
/// CMU 01_01 (3 runs of 5).
const UNMATCHED_RANGE_DEG: f64 = 45.0;

/// The play, about neutral, of a hinge's other channels when the rig flexes it about one of its
/// channels: the rig's own small departures from a pure hinge.
const HINGE_MARGIN_DEG: f64 = 5.0;

/// A rig channel within this of the humanoid's flexion axis (in the neutral pose) is taken for the
/// rig's flexion axis: rigs authored with a flexion channel put it along the knee's axis, and what
/// remains is the two conventions' difference, not an oblique flexion. The game rig's knee channels
/// are 1 to 4 degrees off, the CMU skeleton's (frames aligned with the world, not the bones) 19 to 21.
const HINGE_CHANNEL_DEG: f64 = 10.0;

/// The range, about neutral, of a channel that none of the humanoid joint's axes matches. For a
/// humanoid hinge (one rotation, the knee) whose axis a rig channel matches within
/// [`HINGE_CHANNEL_DEG`], that channel is the flexion and the others get [`HINGE_MARGIN_DEG`]. A
/// rig whose flexion axis is oblique to its channels (theta off the nearest) needs what flexion
/// about that axis puts into the others: flexing by phi turns about the perpendicular by about
/// phi sin(theta), so the knee's full range times sin(theta) plus the margin, at most
/// [`UNMATCHED_RANGE_DEG`]: the CMU skeleton's knees (|cos| 0.946 and 0.934, 140 x sin 19 + 5 = 51)
/// keep 45. Other joints get [`UNMATCHED_RANGE_DEG`].
///
/// Measured with `six_point` on the 44 clips of the game-rig corpus (`primo eval --truth CLIP
/// --units cm`): with 45 degrees there a knee folded sideways by 29 degrees in place of 30 of
/// flexion (`cmu_07_05_ccrig.bvh`, frame 40), mean MPJPE 2.37 cm; with 140 x sin(theta) + 5 (15
/// degrees on this rig) 1.58 cm, and the knees' side channels still went to their limits, the
/// ankles turning the other way (the walk's knees 8 cm off); with 5 degrees 1.48 cm (the walk 1.77
/// to 1.39 cm). The corpus's own knees hold less than 3 degrees there except on four dance clips.
fn unmatched_range_rad(hinge: Option<(f64, f64)>) -> f64 {
    let wide = UNMATCHED_RANGE_DEG.to_radians();
    let margin = HINGE_MARGIN_DEG.to_radians();
    match hinge {
        Some((cos, _)) if cos.clamp(-1.0, 1.0).acos() <= HINGE_CHANNEL_DEG.to_radians() => margin,
        Some((cos, flexion_range_rad)) => {
            let sin = (1.0 - cos * cos).max(0.0).sqrt();
            (flexion_range_rad * sin + margin).min(wide)
        }
        None => wide,
    }
}

/// Maps the ranges of `reference` (in its zero pose) onto `skeleton` (in its neutral pose).
pub fn map_limits_from(reference: &Skeleton, skeleton: &mut Skeleton) -> Vec<String> {
    let mut notes = Vec::new();
    let mut ref_fk = FkBuffer::new(reference);
    forward_kinematics(reference, &Posture { q: vec![0.0; reference.dof_count()] }, &mut ref_fk);
    let mut fk = FkBuffer::new(skeleton);
    forward_kinematics(skeleton, &Posture { q: skeleton.neutral() }, &mut fk);
    let (Some(ref_axes), Some(axes)) = (body_axes(reference, &ref_fk), body_axes(skeleton, &fk)) else {
        notes.push("no body axes (pelvis, head, hips): no limits mapped".into());
        return notes;
    };
    let in_body = |(f, l, u): (DVec3, DVec3, DVec3), v: DVec3| DVec3::new(v.dot(f), v.dot(l), v.dot(u));
    for name in MAPPED_JOINTS {
        let (Some(h), Some(j)) = (reference.joint_index(name), skeleton.joint_index(name)) else { continue };
        if j == skeleton.root() {
            continue;
        }
        let joint_name = skeleton.joint(j).name.clone();
        if skeleton.joint(j).dofs.iter().any(|d| d.limits.is_some()) {
            notes.push(format!("{name} ({joint_name}): has limits already, kept"));
            continue;
        }
        let mut parts = Vec::new();
        let mut taken = vec![false; reference.joint(h).dofs.len()];
        // The humanoid's limbs hang along its up axis: a limb joint's rotation about it is the axial
        // rotation (pronation, hip and shoulder rotation).
        // A clavicle runs across the body, not along the up axis: its turn about that axis is
        // protraction, which has a range, not a limb's axial rotation.
        let limb = !SPINE.contains(name) && !name.ends_with("_sternoclavicular");
        let axial = |world_axis: DVec3| world_axis.dot(ref_axes.2).abs() >= SAME_AXIS_COS;
        // A humanoid hinge with a range: how well the rig's nearest channel matches its axis.
        let ref_rotations: Vec<usize> =
            reference.dof_range(h).filter(|&r| reference.dof(r).kind == DofKind::Rotation).collect();
        let hinge = match ref_rotations[..] {
            [r] => reference.dof(r).limits.map(|(lo, hi)| {
                let ref_axis = in_body(ref_axes, ref_fk.dof_axis_world[r]);
                let cos = skeleton
                    .dof_range(j)
                    .filter(|&i| skeleton.dof(i).kind == DofKind::Rotation)
                    .map(|i| in_body(axes, fk.dof_axis_world[i]).dot(ref_axis).abs())
                    .fold(0.0, f64::max);
                (cos, hi - lo)
            }),
            _ => None,
        };
        for i in skeleton.dof_range(j) {
            if skeleton.dof(i).kind != DofKind::Rotation {
                continue;
            }
            let axis = in_body(axes, fk.dof_axis_world[i]);
            let best = reference
                .dof_range(h)
                .enumerate()
                .filter(|(k, r)| !taken[*k] && reference.dof(*r).kind == DofKind::Rotation)
                .map(|(k, r)| (k, r, axis.dot(in_body(ref_axes, ref_fk.dof_axis_world[r]))))
                .max_by(|a, b| a.2.abs().total_cmp(&b.2.abs()));
            let channel = i - skeleton.dof_start(j) + 1;
            match best {
                Some((k, _, cos))
                    if cos.abs() >= SAME_AXIS_COS
                        && limb
                        && axial(ref_fk.dof_axis_world[reference.dof_start(h) + k]) =>
                {
                    taken[k] = true;
                    parts.push(format!("dof {channel}: axial rotation of the limb, unlimited"));
                }
                Some((k, r, cos)) if cos.abs() >= SAME_AXIS_COS => {
                    let Some((lo, hi)) = reference.dof(r).limits else {
                        parts.push(format!("dof {channel}: the humanoid's axis has no limits"));
                        continue;
                    };
                    taken[k] = true;
                    let n = skeleton.dof(i).neutral;
                    let (a, b) = if cos > 0.0 { (n + lo, n + hi) } else { (n - hi, n - lo) };
                    if skeleton.set_dof_limits(i, Some((a, b)), LimitSource::Humanoid).is_ok() {
                        parts.push(format!(
                            "dof {channel}: {}{} of the humanoid's dof {} ({:.0}..{:.0} deg)",
                            if cos > 0.0 { "" } else { "-" },
                            axis_label(reference, r),
                            r - reference.dof_start(h) + 1,
                            a.to_degrees(),
                            b.to_degrees()
                        ));
                    }
                }
                // An elbow's flexion may lie oblique to every channel (the CMU skeleton's forearm
                // channels are one flexion axis spread over all three Euler angles, up to 157
                // degrees in the third): a range on the unmatched channels would stop the elbow.
                _ if name.ends_with("_elbow") => {
                    parts.push(format!("dof {channel}: no axis of the humanoid's elbow within 25 deg, unlimited"))
                }
                _ => {
                    let n = skeleton.dof(i).neutral;
                    let w = unmatched_range_rad(hinge);
                    if skeleton.set_dof_limits(i, Some((n - w, n + w)), LimitSource::Humanoid).is_ok() {
                        parts.push(format!(
                            "dof {channel}: no axis of the humanoid's joint within 25 deg, neutral +- {:.0} \
                             ({:.0}..{:.0} deg)",
                            w.to_degrees(),
                            (n - w).to_degrees(),
                            (n + w).to_degrees()
                        ));
                    }
                }
            }
        }
        notes.push(format!("{name} ({joint_name}): {}", parts.join("; ")));
    }
    notes
}

/// How far into its range a mapped hinge channel starts a solve from the neutral pose (see
/// [`bend_mapped_hinges`]).
const START_BEND_DEG: f64 = 15.0;

/// Bends, in `posture` (a start for the solver, not an attraction target), each channel that the
/// humanoid's ranges were mapped onto ([`LimitSource::Humanoid`]) and that sits on one end of its
/// range, of a joint whose other rotation channels have the play of a hinge that bends about one
/// of its channels ([`HINGE_MARGIN_DEG`] either way), [`START_BEND_DEG`] into the range: a knee
/// straight in the neutral pose, on a rig that gives it three channels.
///
/// A straight hinge is a singular configuration: flexion about any axis across the bone changes
/// the distance from hip to ankle only to second order, so the first step towards a nearer foot
/// bends whichever channel moves the foot towards its goal, and on a rig whose knee has two more
/// channels (each with a range, [`unmatched_range_rad`]) that can be a sideways fold, which later
/// frames keep. Started bent, the flexion channel is the one with a first-order effect, as a
/// "preferred angle" does in DCC tools' IK chains. Measured with `six_point` on the 44 clips of
/// the game-rig corpus (`primo eval --truth CLIP --units cm`): with the knees' side channels at
/// +-15 degrees, mean MPJPE 1.61 to 1.58 cm; at +-5, 1.485 to 1.481 cm (with 5 mm of noise,
/// filtered, 1.78 to 1.77) and on the walk `cmu_02_01_walk_ccrig.bvh` 1.51 to 1.39. The default
/// humanoid's hinges (given limits, one flexion channel at the knee) start straight.
///
/// Only the joints marked in `moved` (by joint index) are bent: those a constraint's solve moves.
/// A hinge no constraint reaches would otherwise stay bent, since nothing asks it to straighten.
pub fn bend_mapped_hinges(skeleton: &Skeleton, posture: &mut Posture, moved: &[bool]) {
    let bend = START_BEND_DEG.to_radians();
    for j in 0..skeleton.joint_count() {
        if !moved.get(j).copied().unwrap_or(false) {
            continue;
        }
        // Only a knee that the mapping took for a hinge on one of its channels ([`unmatched_range_rad`]:
        // its other channels got [`HINGE_MARGIN_DEG`]). Where the flexion axis is oblique to the
        // channels (the CMU skeleton's knees, 20 degrees off) or spread over free ones (elbows),
        // the channel on its limit is not the flexion, and bending it sent the solve astray:
        // six_point on CMU 01_01 with a 5 % smaller avatar, 2.99 against 4.54 cm, an upper arm
        // turned over.
        let hinge_play = 2.0 * HINGE_MARGIN_DEG.to_radians() + 1e-9;
        let rotations: Vec<usize> =
            skeleton.dof_range(j).filter(|&i| skeleton.dof(i).kind == DofKind::Rotation).collect();
        let (flexion, side): (Vec<usize>, Vec<usize>) =
            rotations.iter().partition(|&&i| on_range_end(skeleton, posture, i));
        let is_hinge = !side.is_empty()
            && side.iter().all(|&i| {
                skeleton.dof(i).limit_source == LimitSource::Humanoid
                    && skeleton.dof(i).limits.is_some_and(|(lo, hi)| hi - lo <= hinge_play)
            });
        let ([i], true) = (flexion.as_slice(), is_hinge) else { continue };
        let i = *i;
        let Some((lo, hi)) = skeleton.dof(i).limits.filter(|(lo, hi)| hi - lo > bend) else { continue };
        if let Some(q) = posture.q.get_mut(i) {
            *q = if (*q - hi).abs() <= 1e-9 { hi - bend } else { lo + bend };
        }
    }
}

/// Whether channel `dof` of `posture` sits on one end of its mapped range.
fn on_range_end(skeleton: &Skeleton, posture: &Posture, dof: usize) -> bool {
    let d = skeleton.dof(dof);
    match (d.limits, d.limit_source, posture.q.get(dof)) {
        (Some((lo, hi)), LimitSource::Humanoid, Some(q)) => (q - lo).abs() <= 1e-9 || (q - hi).abs() <= 1e-9,
        _ => false,
    }
}

fn axis_label(skeleton: &Skeleton, dof: usize) -> &'static str {
    let a = skeleton.dof(dof).axis;
    if a == DVec3::X {
        "Rx"
    } else if a == DVec3::Y {
        "Ry"
    } else if a == DVec3::Z {
        "Rz"
    } else {
        "R"
    }
}
