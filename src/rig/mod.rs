//! How a skeleton read from a file (BVH, ASF) becomes a rig the solver can drive: the policy the
//! readers share, kept out of [`crate::skeleton`] because it poses the skeleton (forward
//! kinematics), and out of [`crate::recordings`] because the readers, the evaluation and the command
//! line all apply it.
//!
//! - [`guess_up_axis`]: which axis is up, from where the head lies from the root in a posture.
//! - [`assign_length_masses`] with [`DEFAULT_BODY_MASS_KG`]: segment masses and centres of mass for
//!   formats that carry none.
//! - [`neutral`]: the neutral standing pose ([`neutral::apply_import_policy`] runs the whole policy),
//!   [`helpers`]: helper bones locked by default, [`limits`]: the humanoid's ranges mapped through the
//!   neutral pose, [`floor_root`]: a floor-level reference bone above the pelvis, kept upright.

pub mod floor_root;
pub mod helpers;
pub mod limits;
pub mod neutral;

use crate::kinematics::{forward_kinematics, FkBuffer};
use crate::posture::Posture;
use crate::skeleton::{JointSpec, Skeleton, UpAxis};
use glam::DVec3;

/// Body mass shared among the segments of an imported skeleton: an approximation for the
/// centre-of-mass task, not anthropometry (see [`assign_length_masses`]).
pub const DEFAULT_BODY_MASS_KG: f64 = 75.0;

/// Guesses the up axis of a skeleton in one posture (the readers use the rest pose, all values zero):
/// the axis along which the first joint whose name contains `head` (else `neck`, `skull`, `spine`,
/// `chest`) lies from the root; Y when there is no such joint or it sits at the root. Only the axis is
/// returned, never its sign.
pub fn guess_up_axis(skeleton: &Skeleton, posture: &Posture) -> UpAxis {
    let mut fk = FkBuffer::new(skeleton);
    forward_kinematics(skeleton, posture, &mut fk);
    let root = fk.joint_position(0);
    for key in ["head", "neck", "skull", "spine", "chest"] {
        let found = skeleton.joints().iter().position(|j| j.name.to_lowercase().contains(key));
        if let Some(j) = found {
            let d = fk.joint_position(j) - root;
            let a = d.abs();
            if !a.is_finite() || a.max_element() < 1e-9 {
                continue;
            }
            return if a.x >= a.y && a.x >= a.z {
                UpAxis::X
            } else if a.y >= a.z {
                UpAxis::Y
            } else {
                UpAxis::Z
            };
        }
    }
    UpAxis::Y
}

/// Gives every joint a share of `body_mass_kg` proportional to the length of its segment (its farthest
/// child's offset) and puts the segment's centre of mass at the length-weighted mean of its children's
/// midpoints. `parents[k]` is the index (into `specs`) of the parent of `specs[k]`.
pub fn assign_length_masses(specs: &mut [JointSpec], parents: &[Option<usize>], body_mass_kg: f64) {
    let n = specs.len();
    let mut reach = vec![0.0f64; n];
    let mut moment = vec![DVec3::ZERO; n];
    let mut weight = vec![0.0f64; n];
    for (k, spec) in specs.iter().enumerate() {
        if let Some(p) = parents.get(k).copied().flatten().filter(|&p| p < n) {
            let o = spec.offset_m;
            let len = o.length();
            reach[p] = reach[p].max(len);
            moment[p] += o * 0.5 * len;
            weight[p] += len;
        }
    }
    let total: f64 = reach.iter().sum();
    for k in 0..n {
        let (mass, com) = if total > 0.0 && weight[k] > 0.0 {
            (body_mass_kg * reach[k] / total, moment[k] / weight[k])
        } else {
            (0.0, DVec3::ZERO)
        };
        specs[k].mass_kg = mass;
        specs[k].com_local_m = com;
    }
}
