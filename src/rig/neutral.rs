//! The neutral standing pose of an imported skeleton, and the import policy that goes with it.
//!
//! A posture attraction needs a pose to pull towards that a body actually takes. On the default
//! humanoid that is the zero pose (every local frame parallel to the world, standing in the
//! anatomical position). On rigs exported from animation packages it is not: their joint frames lie
//! along the bones, the zero pose has the legs and arms pointing wherever the bind frames point, and
//! the standing pose lives in the channel values. So a BVH or ASF skeleton gets a neutral pose on
//! import ([`apply_import_policy`]):
//!
//! 1. **Base.** If the clip's first frame is a calibration pose (a T-pose or an A-pose, see
//!    [`find_calibration_frame`]), it is the base: it holds the rig's own twists, feet, fingers and
//!    helper bones as the performer stood. Otherwise the base is the zero pose. Only the first frame
//!    is looked at, and it must pass every test of a calibration pose: taking a pose from the motion
//!    itself (the clip's mean, say) would put the answer of an evaluation into its question.
//! 2. **Root.** The root's values are set to zero: a neutral pose says how the body stands, not
//!    where or which way it faces.
//! 3. **Posing.** The body's up `U` is the world axis nearest to the pelvis-to-head direction of the
//!    base (or, on rigs whose root is a floor-level reference bone, to the pelvis's offset from it;
//!    the pelvis is then turned to stand the spine along `U`), left `L` the pelvis's left-right axis
//!    (from the hips, else the shoulders) made horizontal, forward `F = L x U`. Then, parents first,
//!    each limb bone of the alias-mapped chains is turned to its standing direction: thighs and
//!    shanks along `-U`, feet forward and about 18 degrees down (the default humanoid's ankle-to-ball
//!    line), toes forward, clavicles outwards along `±L`, upper arms, forearms and hands hanging
//!    along `-U`; the spine keeps the base's curvature. Turning a bone means
//!    solving, for its joint alone, the channel values that point it (joint to next mapped joint)
//!    along the direction: a damped Gauss-Newton on the joint's rotation degrees of freedom that
//!    moves the bone perpendicularly to itself only, so the twist about the bone stays the base's.
//!    This works for any channel order and for one-, two- or three-axis joints.
//!
//! Helper bones are then locked ([`super::helpers`]) and anatomical limits mapped
//! ([`super::limits`]), both in terms of this neutral pose.

use super::{helpers, limits};
use crate::kinematics::{forward_kinematics, FkBuffer};
use crate::posture::Posture;
use crate::skeleton::{aliases, DofKind, NeutralOrigin, Skeleton, UpAxis};
use glam::{DMat3, DVec3};

/// What [`apply_import_policy`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct ImportSummary {
    pub neutral: NeutralOrigin,
    /// Joints locked by default, with the reason.
    pub locked: Vec<(usize, String)>,
    /// Notes of the limit mapping (one per mapped joint).
    pub limits: Vec<String>,
}

/// Gives an imported skeleton its neutral pose, default locks and mapped limits. `frames` are the
/// clip's postures (only the first is looked at, as a possible calibration pose); the skeleton's own
/// names are kept: H-Anim names are resolved on a copy through [`aliases::apply_builtin_aliases`].
pub fn apply_import_policy(skeleton: &mut Skeleton, frames: &[Posture]) -> ImportSummary {
    let mut named = skeleton.clone();
    aliases::apply_builtin_aliases(&mut named);
    let (q, origin, up) = derive_neutral(&named, frames.first());
    if named.set_neutral(&q, origin.clone()).is_err() {
        return ImportSummary { neutral: NeutralOrigin::Zero, locked: Vec::new(), limits: Vec::new() };
    }
    if let Some(up) = up {
        named.up = up;
    }
    let locked = helpers::lock_helpers(&mut named);
    // Locked joints keep the values the file gives them in its first frame, when it has one: bones
    // that the motion does not drive (face, twist and share bones, fingers a body capture never
    // recorded) hold the rig's own constant orientation in their channels, and that is the only
    // place a BVH file says what it is. Body joints never take values from a frame that is not a
    // calibration pose.
    if let Some(first) = frames.first().filter(|p| p.q.len() == named.dof_count() && p.is_finite()) {
        let mut q = named.neutral();
        for (j, _) in &locked {
            for i in named.dof_range(*j) {
                q[i] = first.q[i];
            }
        }
        let _ = named.set_neutral(&q, origin.clone());
    }
    let notes = limits::map_humanoid_limits(&mut named);
    // Copy what the policy decided back onto the skeleton (same joints and dofs, own names).
    for d in 0..skeleton.dof_count() {
        let from = named.dof(d).clone();
        let to = skeleton.dof_mut(d);
        to.neutral = from.neutral;
        to.locked = from.locked;
        to.limits = from.limits;
        to.limit_source = from.limit_source;
    }
    skeleton.up = named.up;
    skeleton.neutral_origin = origin.clone();
    ImportSummary { neutral: origin, locked, limits: notes }
}

/// The H-Anim chains that are posed: each joint, the joint its bone runs to, the standing direction
/// of that bone in body axes (forward, left, up; `#` is the side, which flips left), and the body
/// axis to swing about when the bone has to turn by more than 120 degrees (a zero pose with the limbs
/// pointing up): the shortest arc is then ill-defined or nearly so. Limbs swing about the forward
/// axis, in the frontal plane (an arm through the T-pose): in a zero pose whose joint frames are all
/// parallel to the pelvis's, that keeps the front of every segment facing the body's front, where a
/// swing about the left-right axis would turn it backwards.
///
/// The spine is not posed bone by bone: the rig's own curvature (lumbar lordosis, the neck's forward
/// lean) is closer to a standing body than a straight line. The spine as a whole stands along the up
/// axis by construction: the up axis is taken from it, or the pelvis is turned to put the head above
/// it (see [`derive_neutral`]).
const STANDING: &[(&str, &str, [f64; 3], Swing)] = &[
    ("#_hip", "#_knee", [0.0, 0.0, -1.0], Swing::Forward),
    ("#_knee", "#_ankle", [0.0, 0.0, -1.0], Swing::Forward),
    // the default humanoid's ankle-to-ball offset (0.1344 forward, 0.0432 down)
    ("#_ankle", "#_metatarsophalangeal", [0.952, 0.0, -0.306], Swing::Left),
    ("#_metatarsophalangeal", "#_toe_tip", [1.0, 0.0, 0.0], Swing::Left),
    ("#_sternoclavicular", "#_shoulder", [0.0, 1.0, 0.0], Swing::Forward),
    ("#_shoulder", "#_elbow", [0.0, 0.0, -1.0], Swing::Forward),
    ("#_elbow", "#_wrist", [0.0, 0.0, -1.0], Swing::Forward),
    ("#_wrist", "#_hand_tip", [0.0, 0.0, -1.0], Swing::Forward),
];

/// A body axis to swing a bone about (see [`STANDING`]).
#[derive(Debug, Clone, Copy)]
enum Swing {
    Forward,
    Left,
}

/// The body axes (forward, left, up) of a posture, from the alias-mapped joints; `None` without a
/// pelvis and a head, or without hips or shoulders.
pub fn body_axes(skeleton: &Skeleton, fk: &FkBuffer) -> Option<(DVec3, DVec3, DVec3)> {
    let pos = |n: &str| skeleton.joint_index(n).map(|j| fk.joint_position(j));
    let pelvis = pos("humanoid_root")?;
    let head = pos("skullbase").or_else(|| pos("vc7"))?;
    let up = (head - pelvis).try_normalize()?;
    let across = match (pos("l_hip"), pos("r_hip")) {
        (Some(l), Some(r)) if (l - r).length() > 1e-6 => l - r,
        _ => pos("l_shoulder")? - pos("r_shoulder")?,
    };
    let left = (across - up * across.dot(up)).try_normalize()?;
    Some((left.cross(up), left, up))
}

/// The world axis nearest to `v`, and whether `v` points along it (true) or against it.
fn nearest_axis(v: DVec3) -> (UpAxis, bool) {
    let a = v.abs();
    if a.x >= a.y && a.x >= a.z {
        (UpAxis::X, v.x >= 0.0)
    } else if a.y >= a.z {
        (UpAxis::Y, v.y >= 0.0)
    } else {
        (UpAxis::Z, v.z >= 0.0)
    }
}

/// The neutral pose of a skeleton with H-Anim aliases, where it comes from and its up axis (`None`
/// when the body's axes cannot be found or the body stands along a negative axis: then `up` is left
/// as it is).
///
/// The up axis is the world axis nearest to the pelvis's offset from the root when the root is a
/// separate, floor-level reference bone (game rigs: `RL_BoneRoot` under the feet, the pelvis above
/// it), else the axis nearest to the pelvis-to-head direction. In the first case the pelvis itself is
/// turned first, so that the spine stands along that axis above the reference bone.
pub fn derive_neutral(skeleton: &Skeleton, first: Option<&Posture>) -> (Vec<f64>, NeutralOrigin, Option<UpAxis>) {
    let n = skeleton.dof_count();
    let (mut q, mut origin) = match first.and_then(|p| find_calibration_frame(skeleton, p).map(|k| (p, k))) {
        Some((p, kind)) if p.q.len() == n => (p.q.clone(), NeutralOrigin::CalibrationFrame { frame: 0, kind }),
        _ => (vec![0.0; n], NeutralOrigin::Posed),
    };
    let root = skeleton.root();
    for i in skeleton.dof_range(root) {
        q[i] = 0.0;
    }
    let mut fk = FkBuffer::new(skeleton);
    forward_kinematics(skeleton, &Posture { q: q.clone() }, &mut fk);
    let Some((_, left0, up0)) = body_axes(skeleton, &fk) else {
        if origin == NeutralOrigin::Posed {
            origin = NeutralOrigin::Zero;
        }
        return (q, origin, None);
    };
    let pelvis = skeleton.joint_index("humanoid_root").unwrap_or(root);
    let reference_bone = fk.joint_position(pelvis) - fk.joint_position(root);
    let floor_root = pelvis != root && reference_bone.length() > super::floor_root::REFERENCE_BONE_MIN_M;
    let (axis, positive) = nearest_axis(if floor_root { reference_bone } else { up0 });
    let up = if positive { axis.vector() } else { -axis.vector() };
    let mut posture = Posture { q };
    if floor_root {
        let head = skeleton.joint_index("skullbase").or_else(|| skeleton.joint_index("vc7"));
        if let Some(head) = head.filter(|&h| skeleton.is_ancestor_or_self(pelvis, h)) {
            let swing = (left0 - up * left0.dot(up)).try_normalize().unwrap_or(left0);
            point_bone(skeleton, &mut posture, &mut fk, pelvis, head, up, swing);
        }
        forward_kinematics(skeleton, &posture, &mut fk);
    }
    let left1 = body_axes(skeleton, &fk).map_or(left0, |a| a.1);
    let left = (left1 - up * left1.dot(up)).try_normalize().unwrap_or(left1);
    let forward = left.cross(up);
    // (joint, bone end, world direction, swing axis), parents first.
    let mut bones: Vec<(usize, usize, DVec3, DVec3)> = Vec::new();
    for &(from, to, [f, l, u], swing) in STANDING {
        for side in ["l", "r"] {
            if side == "r" && !from.contains('#') {
                continue;
            }
            let sign = if side == "l" { 1.0 } else { -1.0 };
            let (a, b) = (from.replace('#', side), to.replace('#', side));
            let (Some(ja), Some(jb)) = (skeleton.joint_index(&a), skeleton.joint_index(&b)) else { continue };
            if ja == jb || !skeleton.is_ancestor_or_self(ja, jb) || ja == root {
                continue;
            }
            let swing = match swing {
                Swing::Forward => forward,
                Swing::Left => left,
            };
            bones.push((ja, jb, forward * f + left * (l * sign) + up * u, swing));
        }
    }
    bones.sort_by_key(|b| b.0);
    for (joint, end, dir, swing) in bones {
        point_bone(skeleton, &mut posture, &mut fk, joint, end, dir.normalize(), swing);
    }
    (posture.q, origin, positive.then_some(axis))
}

/// Turns `joint`'s rotation degrees of freedom (the first three) so that the bone from `joint` to
/// `end` points along `dir` (world, unit), moving it only perpendicularly to itself; about `swing`
/// (world, unit) while the bone is more than 120 degrees away.
fn point_bone(
    skeleton: &Skeleton,
    posture: &mut Posture,
    fk: &mut FkBuffer,
    joint: usize,
    end: usize,
    dir: DVec3,
    swing: DVec3,
) {
    let dofs: Vec<usize> =
        skeleton.dof_range(joint).filter(|&i| skeleton.dof(i).kind == DofKind::Rotation).take(3).collect();
    if dofs.is_empty() {
        return;
    }
    for _ in 0..50 {
        forward_kinematics(skeleton, posture, fk);
        let Some(bone) = (fk.joint_position(end) - fk.joint_position(joint)).try_normalize() else { return };
        let angle = bone.dot(dir).clamp(-1.0, 1.0).acos();
        if angle < 1e-9 {
            return;
        }
        // Wanted angular velocity: about bone x dir (any axis perpendicular to the bone when they are
        // opposite), by the whole angle, capped per step.
        let shortest = bone.cross(dir).try_normalize();
        let about_swing = (swing - bone * swing.dot(bone)).try_normalize().map(|a| {
            // the sense of the swing that brings the bone towards dir
            if a.cross(bone).dot(dir) >= 0.0 {
                a
            } else {
                -a
            }
        });
        let axis = match (shortest, about_swing) {
            (_, Some(a)) if angle > 120f64.to_radians() => a,
            (Some(a), _) => a,
            (None, Some(a)) => a,
            (None, None) => bone.any_orthonormal_vector(),
        };
        let omega = axis * angle.min(0.5);
        // Only the bone's swing matters: project out the component along the bone.
        let perp = |v: DVec3| v - bone * v.dot(bone);
        let cols: Vec<DVec3> = dofs.iter().map(|&i| perp(fk.dof_axis_world[i])).collect();
        let b = perp(omega);
        // (A^T A + lambda^2 I) dq = A^T b, at most 3 x 3 (padded with the identity).
        let lambda2 = 1e-6;
        let mut m = DMat3::IDENTITY;
        let mut rhs = DVec3::ZERO;
        for r in 0..cols.len() {
            for c in 0..cols.len() {
                m.col_mut(c)[r] = cols[r].dot(cols[c]) + if r == c { lambda2 } else { 0.0 };
            }
            rhs[r] = cols[r].dot(b);
        }
        if m.determinant().abs() < 1e-18 {
            return;
        }
        let dq = m.inverse() * rhs;
        for (k, &i) in dofs.iter().enumerate() {
            posture.q[i] += dq[k];
        }
    }
}

/// Whether a posture is a calibration pose: "T-pose" (arms horizontal) or "A-pose" (arms 20 to 65
/// degrees below horizontal), with, in both, straight legs along the body's up axis, ankles level,
/// straight elbows, arms out to the sides in the body's frontal plane and both sides mirrored. All
/// of it must hold: a frame of motion that happens to have the arms out (a dancer's second position)
/// fails on the elbows, the symmetry or the legs. Needs the H-Anim aliases of the limbs.
pub fn find_calibration_frame(skeleton: &Skeleton, posture: &Posture) -> Option<&'static str> {
    if posture.q.len() != skeleton.dof_count() || !posture.is_finite() {
        return None;
    }
    let mut fk = FkBuffer::new(skeleton);
    forward_kinematics(skeleton, posture, &mut fk);
    let pos = |n: &str| skeleton.joint_index(n).map(|j| fk.joint_position(j));
    let dir = |a: &str, b: &str| -> Option<DVec3> { (pos(b)? - pos(a)?).try_normalize() };
    let up = (pos("skullbase").or_else(|| pos("vc7"))? - pos("humanoid_root")?).try_normalize()?;
    let across = pos("l_shoulder")? - pos("r_shoulder")?;
    let left = (across - up * across.dot(up)).try_normalize()?;
    let forward = left.cross(up);
    let cos = |deg: f64| deg.to_radians().cos();
    let mut elevation = [0.0; 2];
    for (k, side) in ["l", "r"].into_iter().enumerate() {
        let s = |n: &str| format!("{side}_{n}");
        let thigh = dir(&s("hip"), &s("knee"))?;
        let shank = dir(&s("knee"), &s("ankle"))?;
        if thigh.dot(-up) < cos(15.0) || shank.dot(-up) < cos(15.0) {
            return None;
        }
        let upper = dir(&s("shoulder"), &s("elbow"))?;
        let fore = dir(&s("elbow"), &s("wrist"))?;
        let outwards = if side == "l" { left } else { -left };
        if upper.dot(fore) < cos(20.0) || upper.dot(outwards) < cos(70.0) || upper.dot(forward).abs() > 0.35 {
            return None;
        }
        elevation[k] = upper.dot(up).clamp(-1.0, 1.0).asin().to_degrees();
    }
    let leg = (pos("l_hip")? - pos("l_ankle")?).length();
    if ((pos("l_ankle")? - pos("r_ankle")?).dot(up)).abs() > 0.1 * leg || (elevation[0] - elevation[1]).abs() > 10.0 {
        return None;
    }
    let e = 0.5 * (elevation[0] + elevation[1]);
    if e.abs() <= 20.0 {
        Some("T-pose")
    } else if (-65.0..-20.0).contains(&e) {
        Some("A-pose")
    } else {
        None
    }
}
