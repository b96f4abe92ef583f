//! Ball joints: three rotation dofs about mutually orthogonal axes, solved in local rotation
//! increments instead of Euler-angle increments.
//!
//! A posture stores every rotation as Euler angles (the BVH channels, the RON limits and every
//! writer keep that form). A chain of three one-axis rotations `R = R(a1, t1) R(a2, t2) R(a3, t3)`
//! has a singular configuration where `t2 = +-90 deg` about mutually orthogonal axes: there the first
//! and last axes coincide, the Jacobian columns of `t1` and `t3` are parallel and the joint cannot
//! turn about the missing direction at all, so a solver working on Euler increments locks (a root
//! whose yaw passes -90 deg in a `Z Y X` clip does so on its first frame). The solver therefore moves
//! a ball joint by a rotation vector `w = sum dq_k a_k` about the joint's own axes *after* all three
//! rotations: `R_new = R(q) exp(w)`. Those three columns are orthonormal in every orientation, and
//! the new Euler angles are read back from `R_new` after each step ([`integrate_ball`]), choosing the
//! equivalent solution nearest the previous values so that a posture stays continuous.
//!
//! Which joints: exactly three consecutive rotation dofs (translations may come before or after, as
//! on a free root), mutually orthogonal axes, and **no limits** on them. Limits are Euler ranges and
//! the clamping loop of the solver clamps each coordinate of its step, which for local increments is
//! not an Euler angle; a limited joint keeps Euler increments, which is sound where the limits keep
//! the middle angle away from +-90 deg (the humanoid's orders put the singularity outside the
//! anatomical ranges). So the free root is always a ball joint, and so is every joint of a skeleton
//! imported without limits.

use crate::posture::Posture;
use crate::skeleton::{DofKind, Joint, Skeleton};
use glam::{DMat3, DQuat, DVec3};
use std::f64::consts::{PI, TAU};

/// Largest `|a_i . a_j|` for which two axes count as orthogonal (the axes are unit vectors; files
/// give them exactly or to a few ulps).
const ORTHOGONAL_DOT: f64 = 1e-9;

/// Below this `|cos t2|` the first and last angles are read as one (their sum or difference), with the
/// first kept at its previous value. `atan2` of the two small entries loses about `eps / |cos t2|` of
/// accuracy and this shortcut about `|cos t2|`: `sqrt(eps)` balances the two near 1.5e-8 rad.
const SINGULAR_COS: f64 = 1.5e-8;

/// The index, in `joint.dofs`, of the first of the three rotation dofs of a ball joint (see the
/// module docs for what counts as one), or `None`.
#[inline]
pub fn ball_first_dof(joint: &Joint) -> Option<usize> {
    let dofs = &joint.dofs;
    if dofs.len() < 3 {
        return None;
    }
    let first = dofs.iter().position(|d| d.kind == DofKind::Rotation)?;
    let rotations = dofs.get(first..first + 3)?;
    if rotations.iter().any(|d| d.kind != DofKind::Rotation || d.limits.is_some())
        || dofs[first + 3..].iter().any(|d| d.kind == DofKind::Rotation)
    {
        return None;
    }
    let [a, b, c] = [rotations[0].axis, rotations[1].axis, rotations[2].axis];
    let orthogonal =
        a.dot(b).abs() <= ORTHOGONAL_DOT && a.dot(c).abs() <= ORTHOGONAL_DOT && b.dot(c).abs() <= ORTHOGONAL_DOT;
    orthogonal.then_some(first)
}

/// The three rotation axes (joint frame) of a ball joint.
#[inline]
pub fn ball_axes(joint: &Joint, first: usize) -> [DVec3; 3] {
    [joint.dofs[first].axis, joint.dofs[first + 1].axis, joint.dofs[first + 2].axis]
}

/// One ball joint of a skeleton: where its three rotation dofs sit in a posture vector, and their axes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BallDofs {
    /// Posture index of the first rotation dof; the other two follow it.
    pub start: usize,
    pub axes: [DVec3; 3],
}

/// Every ball joint of `skeleton`, in joint order.
pub fn ball_joints(skeleton: &Skeleton) -> Vec<BallDofs> {
    ball_joints_iter(skeleton).collect()
}

fn ball_joints_iter(skeleton: &Skeleton) -> impl Iterator<Item = BallDofs> + '_ {
    skeleton.joints().iter().enumerate().filter_map(|(j, joint)| {
        ball_first_dof(joint)
            .map(|first| BallDofs { start: skeleton.dof_start(j) + first, axes: ball_axes(joint, first) })
    })
}

/// `R(a1, t1) R(a2, t2) R(a3, t3)`.
pub fn euler_rotation(axes: &[DVec3; 3], angles: [f64; 3]) -> DQuat {
    DQuat::from_axis_angle(axes[0], angles[0])
        * DQuat::from_axis_angle(axes[1], angles[1])
        * DQuat::from_axis_angle(axes[2], angles[2])
}

/// The Euler angles `t` with `R(a1, t1) R(a2, t2) R(a3, t3) = rotation` for any ordered orthonormal
/// triple of axes (right- or left-handed), choosing among the equivalent solutions (each angle plus a
/// multiple of 2 pi, and the other branch `(t1 + pi, pi - t2, t3 + pi)`) the one nearest `previous`.
/// At the singularity (`cos t2 = 0`, where only `t1 + t3` or `t1 - t3` is defined) `t1` keeps its
/// previous value.
///
/// Method: with `M = [a1 a2 s a3]` (`s = +-1` makes it a proper rotation), `R(a_k, t) = M R(e_k, t) M^T`,
/// so `M^T R M = Rx(t1) Ry(t2) Rz(s t3)`, whose angles are read off the usual way:
/// `sin t2 = r02`, `t1 = atan2(-r12, r22)`, `t3 = atan2(-r01, r00)`.
pub fn euler_angles(axes: &[DVec3; 3], rotation: DQuat, previous: [f64; 3]) -> [f64; 3] {
    let s = if axes[0].dot(axes[1].cross(axes[2])) < 0.0 { -1.0 } else { 1.0 };
    let m = DMat3::from_cols(axes[0], axes[1], axes[2] * s);
    let r = m.transpose() * DMat3::from_quat(rotation.normalize()) * m;
    // r[row][col] = r.col(col)[row].
    let (r00, r01, r02) = (r.x_axis.x, r.y_axis.x, r.z_axis.x);
    let (r10, r11) = (r.x_axis.y, r.y_axis.y);
    let (r12, r22) = (r.z_axis.y, r.z_axis.z);
    let cos2 = r00.hypot(r01);
    let t2 = r02.atan2(cos2);
    let previous_t3 = s * previous[2];
    let (t1, t3) = if cos2 >= SINGULAR_COS {
        ((-r12).atan2(r22), (-r01).atan2(r00))
    } else {
        // r10 = sin(t3 + t1), r11 = cos(t3 + t1) when sin t2 = 1; sin and cos of t3 - t1 when -1.
        let combined = r10.atan2(r11);
        let t1 = previous[0];
        (t1, if r02 > 0.0 { combined - t1 } else { combined + t1 })
    };
    let candidates = [[t1, t2, t3], [t1 + PI, PI - t2, t3 + PI]];
    let mut best = [0.0; 3];
    let mut best_distance = f64::INFINITY;
    for c in candidates {
        let near = [nearest_turn(c[0], previous[0]), nearest_turn(c[1], previous[1]), nearest_turn(c[2], previous_t3)];
        let distance: f64 =
            (near[0] - previous[0]).powi(2) + (near[1] - previous[1]).powi(2) + (near[2] - previous_t3).powi(2);
        if distance < best_distance {
            best_distance = distance;
            best = near;
        }
    }
    [best[0], best[1], s * best[2]]
}

/// `angle + 2 pi k` nearest `reference`.
#[inline]
fn nearest_turn(angle: f64, reference: f64) -> f64 {
    let turns = ((reference - angle) / TAU).round();
    if turns.is_finite() {
        angle + TAU * turns
    } else {
        angle
    }
}

/// The Euler angles after the local increment `dq`: `R(q) exp(dq_1 a1 + dq_2 a2 + dq_3 a3)`, read back
/// nearest `q`.
pub fn integrate_ball(axes: &[DVec3; 3], q: [f64; 3], dq: [f64; 3]) -> [f64; 3] {
    let w = axes[0] * dq[0] + axes[1] * dq[1] + axes[2] * dq[2];
    if w == DVec3::ZERO {
        return q;
    }
    euler_angles(axes, euler_rotation(axes, q) * DQuat::from_scaled_axis(w), q)
}

/// The local increment that turns the Euler angles `from` into `to`: the components along the
/// joint's axes of the rotation vector of `R(from)^T R(to)`, the short way round. This is the
/// difference a posture attraction or a joint target asks a ball joint to move by.
pub fn ball_difference(axes: &[DVec3; 3], from: [f64; 3], to: [f64; 3]) -> [f64; 3] {
    let mut d = euler_rotation(axes, from).conjugate() * euler_rotation(axes, to);
    if d.w < 0.0 {
        d = -d;
    }
    let w = d.normalize().to_scaled_axis();
    [w.dot(axes[0]), w.dot(axes[1]), w.dot(axes[2])]
}

/// Overwrites the ball-joint entries of `q_out` with the integration of `dq` from `q` (the other
/// entries, where `q + dq` is right, are left as they are).
pub fn integrate_ball_dofs(balls: &[BallDofs], q: &[f64], dq: &[f64], q_out: &mut [f64]) {
    for b in balls {
        let i = b.start;
        let v = integrate_ball(&b.axes, [q[i], q[i + 1], q[i + 2]], [dq[i], dq[i + 1], dq[i + 2]]);
        q_out[i..i + 3].copy_from_slice(&v);
    }
}

/// `q + dq` on every dof, with ball joints integrated as local rotation increments (the step that
/// matches the solver's Jacobian columns, see [`super::Coordinates::Increments`]).
pub fn integrate(skeleton: &Skeleton, q: &mut [f64], dq: &[f64]) {
    for (j, joint) in skeleton.joints().iter().enumerate() {
        let range = skeleton.dof_range(j);
        let ball = ball_first_dof(joint);
        for (k, i) in range.clone().enumerate() {
            if ball.is_none_or(|f| k < f || k >= f + 3) {
                if let (Some(v), Some(d)) = (q.get_mut(i), dq.get(i)) {
                    *v += d;
                }
            }
        }
        if let Some(first) = ball {
            let i = range.start + first;
            if i + 3 <= q.len().min(dq.len()) {
                let v =
                    integrate_ball(&ball_axes(joint, first), [q[i], q[i + 1], q[i + 2]], [dq[i], dq[i + 1], dq[i + 2]]);
                q[i..i + 3].copy_from_slice(&v);
            }
        }
    }
}

/// Stepping a posture is defined by the ball joints, so the method lives here: [`crate::posture`]
/// sits below the kinematics and knows no joint structure.
impl Posture {
    /// Applies a step in the solver's increments
    /// ([`crate::kinematics::Coordinates::Increments`]): `q + dq` on every dof except the rotations
    /// of ball joints, which turn by the local rotation vector `dq` and are read back as the Euler
    /// angles nearest their previous values (see [`crate::kinematics::ball`]).
    pub fn integrate_on(&mut self, skeleton: &Skeleton, dq: &[f64]) {
        integrate(skeleton, &mut self.q, dq);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::skeleton::{Dof, JointSpec};

    fn angle_between(a: DQuat, b: DQuat) -> f64 {
        let d = (a.conjugate() * b).normalize();
        2.0 * d.w.abs().min(1.0).acos()
    }

    /// Every ordered triple of signed coordinate axes that is orthonormal, right- and left-handed,
    /// plus one general orthonormal triple.
    fn triples() -> Vec<[DVec3; 3]> {
        let basis = [DVec3::X, DVec3::Y, DVec3::Z];
        let mut out = Vec::new();
        for i in 0..3 {
            for j in 0..3 {
                for k in 0..3 {
                    if i != j && j != k && i != k {
                        out.push([basis[i], basis[j], basis[k]]);
                        out.push([basis[i], -basis[j], basis[k]]);
                    }
                }
            }
        }
        let q = DQuat::from_euler(glam::EulerRot::XYZ, 0.3, -0.7, 1.1);
        out.push([q * DVec3::X, q * DVec3::Y, q * DVec3::Z]);
        out.push([q * DVec3::Z, q * DVec3::Y, q * DVec3::X]);
        out
    }

    #[test]
    fn extraction_round_trips_for_every_axis_order() {
        let halfpi = std::f64::consts::FRAC_PI_2;
        let middles = [-1.4, -0.5, 0.0, 0.9, 1.5, halfpi - 1e-4, halfpi - 1e-7, halfpi, -halfpi + 1e-9, -halfpi];
        for axes in triples() {
            for &t2 in &middles {
                for (t1, t3) in [(0.4, -2.2), (-3.0, 0.1), (2.9, 3.1)] {
                    let angles = [t1, t2, t3];
                    let r = euler_rotation(&axes, angles);
                    // From the exact angles as the previous ones: the same angles back away from the
                    // singularity, the same rotation always.
                    let back = euler_angles(&axes, r, angles);
                    assert!(angle_between(euler_rotation(&axes, back), r) < 1e-7, "{axes:?} {angles:?} -> {back:?}");
                    if (t2.abs() - halfpi).abs() > 1e-3 {
                        for k in 0..3 {
                            assert!((back[k] - angles[k]).abs() < 1e-9, "{axes:?} {angles:?} -> {back:?}");
                        }
                    }
                    // From unrelated previous values: the rotation is still exact.
                    let other = euler_angles(&axes, r, [1.0, 2.5, -1.0]);
                    assert!(angle_between(euler_rotation(&axes, other), r) < 1e-7, "{axes:?} {angles:?} -> {other:?}");
                }
            }
        }
    }

    /// Along a smooth path whose middle angle runs from 69 to 155 degrees (through the singularity at
    /// 90) or from -69 to -155, stepping by the local increment between consecutive rotations gives
    /// back the path itself: no jump of 2 pi, no switch to the other branch, q stays continuous.
    #[test]
    fn angles_stay_continuous_through_the_singularity() {
        for axes in triples() {
            for sign in [1.0, -1.0] {
                let path = |k: usize| {
                    let k = k as f64;
                    [0.3 + 0.003 * k, sign * (1.2 + 0.01 * k), -0.4 - 0.005 * k]
                };
                let mut q = path(0);
                for k in 1..150 {
                    let target = path(k);
                    let dq = ball_difference(&axes, q, target);
                    q = integrate_ball(&axes, q, dq);
                    for i in 0..3 {
                        assert!((q[i] - target[i]).abs() < 1e-6, "{axes:?} step {k}: {q:?} for {target:?}");
                    }
                }
                assert!(q[1].abs() > 2.6, "the path went past 90 degrees");
            }
        }
    }

    #[test]
    fn difference_is_the_increment_that_integrates_to_the_target() {
        for axes in triples() {
            let from = [0.5, -1.3, 2.0];
            let to = [0.9, -1.5, 1.2];
            let d = ball_difference(&axes, from, to);
            let reached = integrate_ball(&axes, from, d);
            assert!(angle_between(euler_rotation(&axes, reached), euler_rotation(&axes, to)) < 1e-12);
            assert_eq!(ball_difference(&axes, from, from), [0.0; 3]);
        }
    }

    #[test]
    fn which_joints_are_ball_joints() {
        let skeleton = crate::skeleton::Skeleton::new(vec![
            JointSpec::root("root").with_dofs(Dof::free_root()),
            JointSpec::child("limited", "root", DVec3::Z).with_dofs(vec![
                Dof::rot_z(Some((-1.0, 1.0))),
                Dof::rot_x(None),
                Dof::rot_y(None),
            ]),
            JointSpec::child("oblique", "root", DVec3::Z).with_dofs(vec![
                Dof::rot_z(None),
                Dof::rotation(DVec3::new(1.0, 0.0, 0.1), None),
                Dof::rot_y(None),
            ]),
            JointSpec::child("proper", "root", DVec3::Z).with_dofs(vec![
                Dof::rot_z(None),
                Dof::rot_x(None),
                Dof::rot_z(None),
            ]),
            JointSpec::child("two", "root", DVec3::Z).with_dofs(vec![Dof::rot_z(None), Dof::rot_x(None)]),
            JointSpec::child("bvh", "root", DVec3::Z).with_dofs(vec![
                Dof::rot_y(None),
                Dof::rot_x(None),
                Dof::rot_z(None),
            ]),
        ])
        .expect("valid skeleton");
        let balls = ball_joints(&skeleton);
        let starts: Vec<usize> = balls.iter().map(|b| b.start).collect();
        let bvh = skeleton.joint_index("bvh").expect("joint");
        assert_eq!(starts, vec![3, skeleton.dof_start(bvh)]);
    }
}
