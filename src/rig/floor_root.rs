//! A floor-level reference bone above the pelvis keeps upright.
//!
//! Game and DCC rigs often put a reference bone at the floor as the skeleton's root (Reallusion's
//! `RL_BoneRoot`, Unreal's `root`), with the pelvis a metre above it as its child. The exporters
//! move that bone along the floor and turn it about the vertical (the character's placement and
//! heading, what engines read as root motion) and never tilt it: every clip of the shared game rig
//! that has one holds its tilt channels constant to 1e-4 degrees. Solved as a free ball joint it
//! is a lever one leg long: a sensor set that does not pin the pelvis (head and hands) leans the
//! whole body about a point on the floor at no cost to the posture attraction, and one that does
//! (six_point's pelvis tracker) puts the pelvis's own tilt into it, so the bone rocks under the
//! body. So the session holds the two rotation increments of such a root that tilt it and solves
//! its heading and translation; the pelvis joint carries the pelvis's tilt, as in the capture.

use crate::kinematics::{ball, forward_kinematics, FkBuffer};
use crate::posture::Posture;
use crate::skeleton::{DofKind, Skeleton};

/// Shortest pelvis offset from the root, in metres, that makes the root a floor-level reference
/// bone (the neutral pose's rule, see [`super::neutral::derive_neutral`]); a root a few centimetres
/// from the pelvis is a duplicate pelvis, not a reference bone.
pub const REFERENCE_BONE_MIN_M: f64 = 0.1;

/// Largest angle, in degrees, between the reference bone and the root's rotation axis that turns the
/// body about it (exporters put that axis exactly along the bone).
const HEADING_AXIS_MAX_DEG: f64 = 2.0;

/// The floor-level reference root of a skeleton and the dofs that tilt it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FloorRoot {
    /// The root joint.
    pub joint: usize,
    /// Posture index of the rotation dof whose increments turn the body about the vertical.
    pub heading_dof: usize,
    /// Posture indices of the other two rotation dofs, whose increments would tilt it.
    pub tilt_dofs: [usize; 2],
    /// Length of the bone from the root to the pelvis in the neutral pose, metres.
    pub reference_bone_m: f64,
}

/// The skeleton's floor-level reference root, when it has one: a root with three orthogonal,
/// unlimited rotation dofs (a ball joint, solved in local increments) whose H-Anim pelvis
/// (`humanoid_root`) is a separate joint at least [`REFERENCE_BONE_MIN_M`] away, with one rotation
/// axis within 2 degrees of the bone to the pelvis, and three rotation dofs on the pelvis or a
/// joint between it and the root to tilt the pelvis instead. `None` for the default humanoid (its
/// root is the pelvis), for a CMU skeleton (likewise), for a root that could not turn about the
/// vertical without tilting and for a pelvis that only its root can tilt.
///
/// The axes are those of the root's increments, `R_new = R exp(w)`: in the root's own frame, so
/// the heading axis stays along the world's up as long as the root starts upright (the session's
/// start pose does) and only turns about it.
///
/// ```
/// use glam::DVec3;
/// use primo::rig::floor_root::floor_root;
/// use primo::skeleton::{Dof, JointSpec, Skeleton, UpAxis};
///
/// let zyx = || vec![Dof::rot_z(None), Dof::rot_y(None), Dof::rot_x(None)];
/// let mut root = Dof::free_root();
/// root.truncate(3);
/// root.extend(zyx());
/// let rig = Skeleton::with_name(
///     "floor",
///     UpAxis::Z,
///     vec![
///         JointSpec::root("reference").with_dofs(root),
///         JointSpec::child("hips", "reference", DVec3::new(0.0, 0.0, 1.0)).with_dofs(zyx()).with_aliases(&["humanoid_root"]),
///     ],
/// )
/// .unwrap();
/// let found = floor_root(&rig).unwrap();
/// assert_eq!(found.heading_dof, 3); // the Z rotation: Z is along the bone to the hips
/// assert_eq!(found.tilt_dofs, [4, 5]);
/// assert!(floor_root(&primo::rig::limits::default_humanoid().unwrap()).is_none());
///
/// // Hips without rotations of their own: only the root can tilt the pelvis, so it stays free.
/// let stiff = Skeleton::with_name(
///     "stiff",
///     UpAxis::Z,
///     vec![
///         JointSpec::root("reference").with_dofs(rig.joint(0).dofs.clone()),
///         JointSpec::child("hips", "reference", DVec3::new(0.0, 0.0, 1.0)).with_aliases(&["humanoid_root"]),
///     ],
/// )
/// .unwrap();
/// assert!(floor_root(&stiff).is_none());
/// ```
pub fn floor_root(skeleton: &Skeleton) -> Option<FloorRoot> {
    let root = skeleton.root();
    let pelvis = skeleton.joint_index("humanoid_root")?;
    if pelvis == root || !skeleton.is_ancestor_or_self(root, pelvis) {
        return None;
    }
    // Something below the root must be able to tilt the pelvis in its place.
    let mut joint = Some(pelvis);
    let mut tilts_below = false;
    while let Some(j) = joint.filter(|&j| j != root) {
        tilts_below |= skeleton.joint(j).dofs.iter().filter(|d| d.kind == DofKind::Rotation).count() >= 3;
        joint = skeleton.joint(j).parent;
    }
    if !tilts_below {
        return None;
    }
    let first = ball::ball_first_dof(skeleton.joint(root))?;
    let mut q = skeleton.neutral();
    for i in skeleton.dof_range(root) {
        q[i] = 0.0;
    }
    let mut fk = FkBuffer::new(skeleton);
    forward_kinematics(skeleton, &Posture { q }, &mut fk);
    let bone_world = fk.joint_position(pelvis) - fk.joint_position(root);
    if bone_world.length() <= REFERENCE_BONE_MIN_M {
        return None;
    }
    let bone = (fk.world_from_joint[root].quat().inverse() * bone_world).normalize();
    let axes = ball::ball_axes(skeleton.joint(root), first);
    let min_cos = HEADING_AXIS_MAX_DEG.to_radians().cos();
    let k = (0..3).find(|&k| axes[k].dot(bone).abs() >= min_cos)?;
    let start = skeleton.dof_start(root) + first;
    let mut tilt = (0..3).filter(|&i| i != k).map(|i| start + i);
    Some(FloorRoot {
        joint: root,
        heading_dof: start + k,
        tilt_dofs: [tilt.next()?, tilt.next()?],
        reference_bone_m: bone_world.length(),
    })
}
