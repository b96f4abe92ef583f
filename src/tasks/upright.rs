//! The upright constraint: a unit axis of a segment along the world up, its heading left free.
//!
//! A setup with no sensor on the torso (hands and feet only, a headset alone) leaves the pelvis and
//! the spine to the posture attraction, which knows nothing of gravity: the solved trunk can lean
//! to reach a hand. An orientation task would fix the heading too, which nothing measures. This
//! task constrains only the tilt: with `u` the segment's axis in world coordinates and `up` the world
//! up, the error is the rotation vector that turns `u` onto `up` the short way,
//! `w = theta n` with `theta = atan2(|u x up|, u . up)` and `n = (u x up) / |u x up|`. `w` is
//! perpendicular to `up`, so its two components on the floor axes are the task's two rows; a turn
//! about `up` (the heading) changes neither.
//!
//! The rows are the exact derivative of `-w`: for a frame turning by the rotation vector `g` (a
//! column of the orientation Jacobian), `du = g x u`, `dc = du x up` with `c = u x up`, and
//! `dw = n dtheta + (theta / |c|) (dc - n (n . dc))`, `dtheta = (u . up) (n . dc) - |c| (du . up)`.
//! At the goal (`|c| = 0`) this is `dw = dc`, and there it equals the projected orientation
//! Jacobian that a look-at task uses; away from it the azimuthal part shrinks by
//! `theta cot theta`, which the plain projection would overstate.

use crate::kinematics::{forward_kinematics, FkBuffer};
use crate::posture::Posture;
use crate::skeleton::{Skeleton, UpAxis};
use glam::DVec3;

/// Below this `|u x up|` the axis counts as exactly up (or exactly down), where `n` is undefined.
const ALIGNED: f64 = 1e-12;

/// The axis of `joint`'s frame that points along the skeleton's up in its neutral standing pose: the
/// default axis of an upright constraint, the one a standing subject keeps vertical. The neutral
/// pose, not the zero pose, because on rigs exported from animation tools the zero pose may have the
/// limbs, or the whole body, pointing elsewhere (see `rig::neutral`).
pub fn default_local_axis(skeleton: &Skeleton, joint: usize) -> DVec3 {
    let mut fk = FkBuffer::new(skeleton);
    forward_kinematics(skeleton, &Posture::neutral(skeleton), &mut fk);
    (fk.joint_rotation(joint).transpose() * skeleton.up.vector()).normalize()
}

/// The tilt error of the world axis `axis_world` (unit) against `up`, on the floor axes
/// [`super::floor_basis`]: the rotation that would stand it up.
pub fn tilt_error(axis_world: DVec3, up: UpAxis) -> [f64; 2] {
    let up_v = up.vector();
    let (a, b) = super::floor_basis(up);
    let c = axis_world.cross(up_v);
    let s = c.length();
    let cos = axis_world.dot(up_v);
    let w = if s > ALIGNED {
        c * (s.atan2(cos) / s)
    } else if cos < 0.0 {
        // Upside down: every horizontal axis stands it up; take the first floor axis.
        a * std::f64::consts::PI
    } else {
        DVec3::ZERO
    };
    [w.dot(a), w.dot(b)]
}

/// Writes the two rows (`2 x n`, row-major) of the upright task into `out` from the orientation
/// Jacobian `rows3` (`3 x n`) of the segment whose world axis is `axis_world`.
pub fn tilt_rows(axis_world: DVec3, up: UpAxis, rows3: &[f64], n: usize, out: &mut [f64]) {
    let up_v = up.vector();
    let (a, b) = super::floor_basis(up);
    let u = axis_world;
    let c = u.cross(up_v);
    let s = c.length();
    let cos = u.dot(up_v);
    let (row_a, row_b) = out[..2 * n].split_at_mut(n);
    for i in 0..n {
        let g = DVec3::new(rows3[i], rows3[n + i], rows3[2 * n + i]);
        if g == DVec3::ZERO {
            row_a[i] = 0.0;
            row_b[i] = 0.0;
            continue;
        }
        let du = g.cross(u);
        let dc = du.cross(up_v);
        let dw = if s > ALIGNED {
            let n_dir = c / s;
            let theta = s.atan2(cos);
            let along = n_dir.dot(dc);
            let dtheta = cos * along - s * du.dot(up_v);
            n_dir * dtheta + (dc - n_dir * along) * (theta / s)
        } else if cos >= 0.0 {
            dc
        } else {
            // Upside down the error is not differentiable; turning about the floor axes is what
            // stands the axis up, so ask for that (the look-at task's rows).
            -g
        };
        // The rows move the task's value, which is minus its error.
        row_a[i] = -dw.dot(a);
        row_b[i] = -dw.dot(b);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::{ball, orientation_jacobian_in, Coordinates};
    use crate::skeleton::{Dof, JointSpec};
    use glam::DQuat;

    fn skeleton() -> Skeleton {
        Skeleton::with_name(
            "upright test",
            UpAxis::Z,
            vec![
                JointSpec::root("pelvis").with_dofs(Dof::free_root()),
                JointSpec::child("chest", "pelvis", DVec3::new(0.0, 0.0, 0.3))
                    .with_rest_rotation(DQuat::from_rotation_y(0.4))
                    .with_dofs(vec![Dof::rot_x(None), Dof::rot_y(Some((-1.0, 1.0)))]),
            ],
        )
        .expect("valid skeleton")
    }

    fn axis_world(skel: &Skeleton, q: &[f64], joint: usize, local: DVec3) -> DVec3 {
        let mut fk = FkBuffer::new(skel);
        forward_kinematics(skel, &Posture { q: q.to_vec() }, &mut fk);
        fk.joint_rotation(joint) * local
    }

    #[test]
    fn default_axis_points_up_at_zero() {
        let skel = skeleton();
        let chest = skel.joint_index("chest").expect("joint");
        let local = default_local_axis(&skel, chest);
        let q = Posture::rest(&skel).q;
        assert!((axis_world(&skel, &q, chest, local) - DVec3::Z).length() < 1e-12);
        // The rest rotation tilts the chest frame, so its local axis is not its own z.
        assert!((local - DVec3::Z).length() > 0.1);
        assert_eq!(tilt_error(DVec3::Z, UpAxis::Z), [0.0, 0.0]);
    }

    /// The error is the tilt only: a turn about the world up leaves its size unchanged, and a tilt
    /// by an angle about a floor axis gives that angle.
    #[test]
    fn error_is_the_tilt_and_ignores_the_heading() {
        for up in [UpAxis::X, UpAxis::Y, UpAxis::Z] {
            let (a, _) = crate::tasks::floor_basis(up);
            let tilted = DQuat::from_axis_angle(a, 0.3) * up.vector();
            let e = tilt_error(tilted, up);
            // Standing it up is a turn of -0.3 about `a`.
            assert!((e[0] + 0.3).abs() < 1e-12 && e[1].abs() < 1e-12, "{up:?}: {e:?}");
            for heading in [0.5, 2.0, -2.9] {
                let turned = DQuat::from_axis_angle(up.vector(), heading) * tilted;
                let e = tilt_error(turned, up);
                assert!(((e[0] * e[0] + e[1] * e[1]).sqrt() - 0.3).abs() < 1e-12);
            }
            let down = tilt_error(-up.vector(), up);
            assert!((down[0] - std::f64::consts::PI).abs() < 1e-12 && down[1] == 0.0);
        }
    }

    /// The rows are the derivative of minus the error, through the solver's integration, at
    /// tilts from nearly upright to nearly upside down.
    #[test]
    fn rows_match_finite_differences() {
        let skel = skeleton();
        let chest = skel.joint_index("chest").expect("joint");
        let local = DVec3::new(0.2, -0.3, 0.9).normalize();
        let n = skel.dof_count();
        for (k, root) in [[0.0, 1e-4, 0.0], [0.4, -0.7, 0.2], [2.0, 1.3, -0.6], [-1.0, 2.8, 0.3]].iter().enumerate() {
            for up in [UpAxis::Y, UpAxis::Z] {
                let mut q = vec![0.1, -0.2, 0.3, root[0], root[1], root[2], 0.25 * k as f64, -0.15];
                q.truncate(n);
                let mut fk = FkBuffer::new(&skel);
                forward_kinematics(&skel, &Posture { q: q.clone() }, &mut fk);
                let mut rows3 = vec![0.0; 3 * n];
                orientation_jacobian_in(Coordinates::Increments, &skel, &fk, chest, None, &mut rows3);
                let u = fk.joint_rotation(chest) * local;
                let mut rows = vec![0.0; 2 * n];
                tilt_rows(u, up, &rows3, n, &mut rows);
                let h = 1e-6;
                for i in 0..n {
                    let mut dq = vec![0.0; n];
                    dq[i] = h;
                    let mut plus = q.clone();
                    ball::integrate(&skel, &mut plus, &dq);
                    dq[i] = -h;
                    let mut minus = q.clone();
                    ball::integrate(&skel, &mut minus, &dq);
                    let ep = tilt_error(axis_world(&skel, &plus, chest, local), up);
                    let em = tilt_error(axis_world(&skel, &minus, chest, local), up);
                    for r in 0..2 {
                        let fd = -(ep[r] - em[r]) / (2.0 * h);
                        assert!(
                            (fd - rows[r * n + i]).abs() < 1e-6,
                            "pose {k} {up:?} dof {i} row {r}: fd {fd} rows {}",
                            rows[r * n + i]
                        );
                    }
                }
            }
        }
    }
}
