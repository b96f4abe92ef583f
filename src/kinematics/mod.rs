//! Forward kinematics and Jacobians: free functions over `(Skeleton, Posture)`.
//!
//! [`forward_kinematics`] fills a reusable [`FkBuffer`] (no allocation once it is sized) with every
//! joint's world transform, every degree of freedom's world axis and origin, and the segment and
//! whole-body centres of mass. The Jacobian functions then fill dense row-major rows from that buffer:
//! for a revolute degree of freedom with world axis `a` through origin `o`, a world point `p` moves by
//! `a x (p - o)` per radian; for a prismatic one, by `a` per metre. The whole-body centre-of-mass
//! Jacobian is the mass-weighted sum of the segment centre-of-mass Jacobians, computed in one pass from
//! subtree sums (`sum m_s (a x (c_s - o)) = a x (sum m_s c_s - (sum m_s) o)`).
//!
//! Jacobians come in two [`Coordinates`]: with respect to the posture values themselves (step with
//! `q + dq`), or with respect to the solver's increments, where the three rotation dofs of a ball
//! joint are a rotation vector about the joint's axes after all three rotations (step with
//! [`ball::integrate`]): those columns never become parallel, so the solver has no gimbal lock (see
//! [`ball`]).
//!
//! ```
//! use primo::{skeleton::{Skeleton, JointSpec, Dof}, Posture, kinematics::{FkBuffer, forward_kinematics}};
//! use glam::DVec3;
//! let skeleton = Skeleton::new(vec![
//!     JointSpec::root("shoulder").with_dofs(vec![Dof::rot_z(None)]),
//!     JointSpec::child("hand", "shoulder", DVec3::new(1.0, 0.0, 0.0)),
//! ]).unwrap();
//! let mut posture = Posture::rest(&skeleton);
//! posture.q[0] = std::f64::consts::FRAC_PI_2;
//! let mut fk = FkBuffer::new(&skeleton);
//! forward_kinematics(&skeleton, &posture, &mut fk);
//! assert!((fk.joint_position(1) - DVec3::Y).length() < 1e-12);
//! ```

pub mod ball;
pub mod trig;

use crate::posture::Posture;
use crate::skeleton::{DofKind, Skeleton};
use glam::{DMat3, DQuat, DVec3};

/// A rigid transform `x -> rotation * x + translation`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transform {
    pub rotation: DMat3,
    pub translation: DVec3,
}

impl Transform {
    pub const IDENTITY: Transform = Transform { rotation: DMat3::IDENTITY, translation: DVec3::ZERO };
    pub fn transform_point(&self, p: DVec3) -> DVec3 {
        self.rotation * p + self.translation
    }
    pub fn transform_vector(&self, v: DVec3) -> DVec3 {
        self.rotation * v
    }
    pub fn quat(&self) -> DQuat {
        DQuat::from_mat3(&self.rotation).normalize()
    }
}

/// Results of forward kinematics, reused from frame to frame.
#[derive(Debug, Clone)]
pub struct FkBuffer {
    pub world_from_joint: Vec<Transform>,
    /// World axis of each degree of freedom (unit).
    pub dof_axis_world: Vec<DVec3>,
    /// World axis of each degree of freedom's solver increment (unit): the same as `dof_axis_world`
    /// except on ball joints, where it is the joint's axis after all three rotations (see [`ball`]).
    pub increment_axis_world: Vec<DVec3>,
    /// World point each rotation acts about (the joint frame origin when the dof acts).
    pub dof_origin_world: Vec<DVec3>,
    /// World centre of mass of each joint's segment.
    pub segment_com_world: Vec<DVec3>,
    /// Mass of each joint's subtree (the joint's segment and everything below it).
    pub subtree_mass_kg: Vec<f64>,
    /// Mass-weighted sum of the subtree's segment centres of mass (kg m).
    pub subtree_mass_moment: Vec<DVec3>,
    /// Whole-body centre of mass (the root's subtree), world, metres.
    pub com_world: DVec3,
    /// Sine and cosine of every degree of freedom's value, computed in one pass before the joints.
    dof_sin: Vec<f64>,
    dof_cos: Vec<f64>,
}

impl FkBuffer {
    pub fn new(skeleton: &Skeleton) -> Self {
        let nj = skeleton.joint_count();
        let nd = skeleton.dof_count();
        FkBuffer {
            world_from_joint: vec![Transform::IDENTITY; nj],
            dof_axis_world: vec![DVec3::ZERO; nd],
            increment_axis_world: vec![DVec3::ZERO; nd],
            dof_origin_world: vec![DVec3::ZERO; nd],
            segment_com_world: vec![DVec3::ZERO; nj],
            subtree_mass_kg: vec![0.0; nj],
            subtree_mass_moment: vec![DVec3::ZERO; nj],
            com_world: DVec3::ZERO,
            dof_sin: vec![0.0; nd],
            dof_cos: vec![1.0; nd],
        }
    }
    pub fn joint_position(&self, joint: usize) -> DVec3 {
        self.world_from_joint[joint].translation
    }
    pub fn joint_rotation(&self, joint: usize) -> DMat3 {
        self.world_from_joint[joint].rotation
    }
    /// World position of a point given in a joint's local frame.
    pub fn point_world(&self, joint: usize, local_m: DVec3) -> DVec3 {
        self.world_from_joint[joint].transform_point(local_m)
    }
    fn fits(&self, skeleton: &Skeleton) -> bool {
        self.world_from_joint.len() == skeleton.joint_count() && self.dof_axis_world.len() == skeleton.dof_count()
    }
}

/// Computes every joint's world transform for `posture` into `fk` (resized if it was made for another
/// skeleton; no allocation otherwise).
pub fn forward_kinematics(skeleton: &Skeleton, posture: &Posture, fk: &mut FkBuffer) {
    if !fk.fits(skeleton) {
        *fk = FkBuffer::new(skeleton);
    }
    let q = &posture.q;
    let given = q.len().min(fk.dof_sin.len());
    trig::sin_cos_into(&q[..given], &mut fk.dof_sin[..given], &mut fk.dof_cos[..given]);
    fk.dof_sin[given..].fill(0.0);
    fk.dof_cos[given..].fill(1.0);
    for (j, joint) in skeleton.joints().iter().enumerate() {
        let parent = match joint.parent {
            Some(p) => fk.world_from_joint[p],
            None => Transform::IDENTITY,
        };
        let rotation = if joint.rest_rotation == DQuat::IDENTITY {
            parent.rotation
        } else {
            parent.rotation * DMat3::from_quat(joint.rest_rotation)
        };
        let mut t = Transform { rotation, translation: parent.transform_point(joint.offset_m) };
        let start = skeleton.dof_start(j);
        for (k, dof) in joint.dofs.iter().enumerate() {
            let i = start + k;
            let axis_world = t.rotation * dof.axis;
            fk.dof_axis_world[i] = axis_world;
            fk.increment_axis_world[i] = axis_world;
            fk.dof_origin_world[i] = t.translation;
            let value = q.get(i).copied().unwrap_or(0.0);
            match dof.kind {
                DofKind::Rotation => {
                    t.rotation = rotate_about_local_axis(t.rotation, dof.axis, value, fk.dof_sin[i], fk.dof_cos[i])
                }
                DofKind::Translation => t.translation += axis_world * value,
            }
        }
        if let Some(first) = ball::ball_first_dof(joint) {
            // Translations after the rotations leave the rotation as it was after the third one.
            for k in first..first + 3 {
                fk.increment_axis_world[start + k] = t.rotation * joint.dofs[k].axis;
            }
        }
        fk.world_from_joint[j] = t;
        fk.segment_com_world[j] = t.transform_point(joint.com_local_m);
    }
    // Subtree mass sums, children before parents.
    for j in (0..skeleton.joint_count()).rev() {
        let m = skeleton.joint(j).mass_kg;
        fk.subtree_mass_kg[j] = m;
        fk.subtree_mass_moment[j] = fk.segment_com_world[j] * m;
    }
    for j in (1..skeleton.joint_count()).rev() {
        if let Some(p) = skeleton.joint(j).parent {
            let (m, mc) = (fk.subtree_mass_kg[j], fk.subtree_mass_moment[j]);
            fk.subtree_mass_kg[p] += m;
            fk.subtree_mass_moment[p] += mc;
        }
    }
    let total = fk.subtree_mass_kg[0];
    fk.com_world = if total > 0.0 { fk.subtree_mass_moment[0] / total } else { fk.world_from_joint[0].translation };
}

/// `rotation * R(axis, angle)`. The humanoid's and most files' degrees of freedom turn about a
/// local coordinate axis, for which the product only mixes two columns (12 flops, against a general
/// axis-angle matrix and a 3 x 3 product); other axes take the general path.
/// `s` and `c` are the sine and cosine of `angle`.
#[inline]
fn rotate_about_local_axis(rotation: DMat3, axis: DVec3, angle: f64, s: f64, c: f64) -> DMat3 {
    let [c0, c1, c2] = [rotation.x_axis, rotation.y_axis, rotation.z_axis];
    if axis == DVec3::X {
        DMat3::from_cols(c0, c1 * c + c2 * s, c2 * c - c1 * s)
    } else if axis == DVec3::Y {
        DMat3::from_cols(c0 * c - c2 * s, c1, c0 * s + c2 * c)
    } else if axis == DVec3::Z {
        DMat3::from_cols(c0 * c + c1 * s, c1 * c - c0 * s, c2)
    } else {
        rotation * DMat3::from_axis_angle(axis, angle)
    }
}

/// Which degrees of freedom a Jacobian may use. `None` means all.
pub type DofMask<'a> = Option<&'a [bool]>;

#[inline]
fn allowed(mask: DofMask, i: usize) -> bool {
    match mask {
        None => true,
        Some(m) => m[i],
    }
}

/// What a Jacobian's columns differentiate with respect to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Coordinates {
    /// The posture values: a step `dq` is applied as `q + dq`.
    Values,
    /// The solver's increments: ball joints' rotation dofs are a local rotation vector (see
    /// [`ball`]); a step is applied with [`ball::integrate`] (`Posture::integrate_on`).
    Increments,
}

impl Coordinates {
    #[inline]
    fn rotation_axes(self, fk: &FkBuffer) -> &[DVec3] {
        match self {
            Coordinates::Values => &fk.dof_axis_world,
            Coordinates::Increments => &fk.increment_axis_world,
        }
    }
}

/// Fills `rows` (3 rows of `n = skeleton.dof_count()` values, row-major) with the Jacobian of the
/// world point `point_world`, rigidly attached to `joint`, with respect to every posture value.
pub fn point_jacobian(
    skeleton: &Skeleton,
    fk: &FkBuffer,
    joint: usize,
    point_world: DVec3,
    mask: DofMask,
    rows: &mut [f64],
) {
    point_jacobian_in(Coordinates::Values, skeleton, fk, joint, point_world, mask, rows);
}

/// [`point_jacobian`] in the given coordinates.
pub fn point_jacobian_in(
    coordinates: Coordinates,
    skeleton: &Skeleton,
    fk: &FkBuffer,
    joint: usize,
    point_world: DVec3,
    mask: DofMask,
    rows: &mut [f64],
) {
    let axes = coordinates.rotation_axes(fk);
    let chain = std::iter::successors(Some(joint), |&k| skeleton.joint(k).parent);
    write_columns(skeleton, chain, mask, rows, |_, i, dof| match dof.kind {
        DofKind::Rotation => Some(axes[i].cross(point_world - fk.dof_origin_world[i])),
        DofKind::Translation => Some(fk.dof_axis_world[i]),
    });
}

/// Fills 3 rows with the angular-velocity Jacobian of `joint`'s frame (world axes): the frame turns by
/// `J dq` (a rotation vector, radians) for a small step `dq` of the posture values.
pub fn orientation_jacobian(skeleton: &Skeleton, fk: &FkBuffer, joint: usize, mask: DofMask, rows: &mut [f64]) {
    orientation_jacobian_in(Coordinates::Values, skeleton, fk, joint, mask, rows);
}

/// [`orientation_jacobian`] in the given coordinates.
pub fn orientation_jacobian_in(
    coordinates: Coordinates,
    skeleton: &Skeleton,
    fk: &FkBuffer,
    joint: usize,
    mask: DofMask,
    rows: &mut [f64],
) {
    let axes = coordinates.rotation_axes(fk);
    let chain = std::iter::successors(Some(joint), |&k| skeleton.joint(k).parent);
    write_columns(skeleton, chain, mask, rows, |_, i, dof| (dof.kind == DofKind::Rotation).then(|| axes[i]));
}

/// Fills 3 rows with the Jacobian of the whole-body centre of mass (world, metres per unit of q).
pub fn com_jacobian(skeleton: &Skeleton, fk: &FkBuffer, mask: DofMask, rows: &mut [f64]) {
    com_jacobian_in(Coordinates::Values, skeleton, fk, mask, rows);
}

/// [`com_jacobian`] in the given coordinates.
pub fn com_jacobian_in(coordinates: Coordinates, skeleton: &Skeleton, fk: &FkBuffer, mask: DofMask, rows: &mut [f64]) {
    let total = fk.subtree_mass_kg.first().copied().unwrap_or(0.0);
    if total <= 0.0 {
        rows[..3 * skeleton.dof_count()].fill(0.0);
        return;
    }
    let axes = coordinates.rotation_axes(fk);
    write_columns(skeleton, 0..skeleton.joint_count(), mask, rows, |j, i, dof| {
        let a = match dof.kind {
            DofKind::Rotation => axes[i],
            DofKind::Translation => fk.dof_axis_world[i],
        };
        let m = fk.subtree_mass_kg[j];
        Some(match dof.kind {
            DofKind::Rotation => a.cross(fk.subtree_mass_moment[j] - fk.dof_origin_world[i] * m) / total,
            DofKind::Translation => a * (m / total),
        })
    });
}

/// The walk the three Jacobians share: zeroes the 3 rows of `rows` (`n = skeleton.dof_count()`
/// values each) and writes `column(joint, i, dof)`, when it gives one, into column `i` for every degree
/// of freedom of `joints` that `mask` allows, taking each joint's degrees of freedom straight from
/// the joint (no per-dof lookup through the skeleton).
fn write_columns(
    skeleton: &Skeleton,
    joints: impl Iterator<Item = usize>,
    mask: DofMask,
    rows: &mut [f64],
    mut column: impl FnMut(usize, usize, &crate::skeleton::Dof) -> Option<DVec3>,
) {
    let n = skeleton.dof_count();
    let (x_row, rest) = rows[..3 * n].split_at_mut(n);
    let (y_row, z_row) = rest.split_at_mut(n);
    x_row.fill(0.0);
    y_row.fill(0.0);
    z_row.fill(0.0);
    for k in joints {
        let start = skeleton.dof_start(k);
        for (offset, dof) in skeleton.joint(k).dofs.iter().enumerate() {
            let i = start + offset;
            if !allowed(mask, i) {
                continue;
            }
            if let Some(col) = column(k, i, dof) {
                x_row[i] = col.x;
                y_row[i] = col.y;
                z_row[i] = col.z;
            }
        }
    }
}

/// Rotation vector (axis times angle, radians, world axes) that turns `from` into `to`, taking the
/// short way round.
pub fn rotation_error(from: DQuat, to: DQuat) -> DVec3 {
    let mut d = to * from.conjugate();
    if d.w < 0.0 {
        d = -d;
    }
    let (axis, angle) = d.normalize().to_axis_angle();
    if angle.abs() < 1e-15 {
        DVec3::ZERO
    } else {
        axis * angle
    }
}

/// Maps an angle into [-pi, pi) (0 for a non-finite angle): the shorter way between two joint
/// values, and the range of an Euler angle sent to a device.
pub fn wrap_angle(a: f64) -> f64 {
    let pi = std::f64::consts::PI;
    let w = (a + pi).rem_euclid(2.0 * pi) - pi;
    if w.is_finite() {
        w
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::skeleton::{Dof, JointSpec};

    /// The two-column products for the coordinate axes equal the general axis-angle product.
    #[test]
    fn rotation_about_a_coordinate_axis_matches_the_general_formula() {
        let parent = DMat3::from_quat(DQuat::from_euler(glam::EulerRot::ZXY, 0.7, -1.2, 2.1));
        let general_axis = DVec3::new(0.3, -0.5, 0.8).normalize();
        for axis in [DVec3::X, DVec3::Y, DVec3::Z, general_axis] {
            for angle in [-2.5f64, -0.3, 0.0, 1e-9, 0.8, 3.1] {
                let (sin, cos) = angle.sin_cos();
                let fast = rotate_about_local_axis(parent, axis, angle, sin, cos);
                let general = parent * DMat3::from_axis_angle(axis, angle);
                let difference = (fast - general).to_cols_array().iter().fold(0.0f64, |m, d| m.max(d.abs()));
                assert!(difference <= 1e-15, "axis {axis}, angle {angle}: {difference:e}");
            }
        }
    }

    /// A small branching skeleton with every kind of degree of freedom and a rest rotation.
    pub(crate) fn test_skeleton() -> Skeleton {
        Skeleton::new(vec![
            JointSpec::root("root").with_dofs(Dof::free_root()).with_mass(10.0, DVec3::new(0.0, 0.0, 0.1)),
            JointSpec::child("spine", "root", DVec3::new(0.0, 0.0, 0.2))
                .with_dofs(vec![Dof::rot_x(None), Dof::rot_y(None)])
                .with_mass(20.0, DVec3::new(0.0, 0.0, 0.2)),
            JointSpec::child("arm", "spine", DVec3::new(0.2, 0.0, 0.4))
                .with_rest_rotation(DQuat::from_rotation_y(0.3))
                .with_dofs(vec![Dof::rot_z(None), Dof::rotation(DVec3::new(1.0, 1.0, 0.0), None), Dof::rot_y(None)])
                .with_mass(3.0, DVec3::new(0.15, 0.0, 0.0)),
            JointSpec::child("hand", "arm", DVec3::new(0.3, 0.0, 0.0)).with_mass(0.5, DVec3::new(0.05, 0.0, 0.0)),
            JointSpec::child("leg", "root", DVec3::new(0.1, 0.0, -0.1))
                .with_dofs(vec![Dof::rot_x(None), Dof::translation(DVec3::Z, None)])
                .with_mass(8.0, DVec3::new(0.0, 0.0, -0.2)),
            // A ball joint with a left-handed triple of general axes, a rest rotation and a
            // translation after its rotations.
            JointSpec::child("head", "spine", DVec3::new(0.0, 0.05, 0.5))
                .with_rest_rotation(DQuat::from_rotation_x(-0.4))
                .with_dofs({
                    let turn = DQuat::from_euler(glam::EulerRot::ZXY, 0.2, 0.5, -0.3);
                    vec![
                        Dof::rotation(turn * DVec3::Y, None),
                        Dof::rotation(turn * DVec3::X, None),
                        Dof::rotation(turn * DVec3::Z, None),
                        Dof::translation(DVec3::Z, None),
                    ]
                })
                .with_mass(4.0, DVec3::new(0.0, 0.02, 0.1)),
        ])
        .unwrap()
    }

    fn random_posture(n: usize, seed: u64) -> Posture {
        let mut s = seed;
        let q = (0..n)
            .map(|_| {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((s >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 3.0
            })
            .collect();
        Posture { q }
    }

    /// The posture `p` moved by `h` along coordinate `i`: `q + h e_i` for posture values, the
    /// integration of the increment for the solver's increments.
    fn perturbed(skel: &Skeleton, p: &Posture, coordinates: Coordinates, i: usize, h: f64) -> Posture {
        let mut out = p.clone();
        let mut dq = vec![0.0; p.q.len()];
        dq[i] = h;
        match coordinates {
            Coordinates::Values => out.q[i] += h,
            Coordinates::Increments => ball::integrate(skel, &mut out.q, &dq),
        }
        out
    }

    fn fd_check(
        f: impl Fn(&Posture, &FkBuffer) -> DVec3,
        jac: impl Fn(&FkBuffer, &mut [f64]),
        skel: &Skeleton,
        seed: u64,
        coordinates: Coordinates,
    ) {
        let n = skel.dof_count();
        let p = random_posture(n, seed);
        let mut fk = FkBuffer::new(skel);
        forward_kinematics(skel, &p, &mut fk);
        let mut rows = vec![0.0; 3 * n];
        jac(&fk, &mut rows);
        let h = 1e-6;
        for i in 0..n {
            let pp = perturbed(skel, &p, coordinates, i, h);
            let mut fkp = FkBuffer::new(skel);
            forward_kinematics(skel, &pp, &mut fkp);
            let pm = perturbed(skel, &p, coordinates, i, -h);
            let mut fkm = FkBuffer::new(skel);
            forward_kinematics(skel, &pm, &mut fkm);
            let d = (f(&pp, &fkp) - f(&pm, &fkm)) / (2.0 * h);
            for r in 0..3 {
                let err = (d[r] - rows[r * n + i]).abs();
                assert!(err < 1e-7, "dof {i} row {r}: fd {} analytic {} (seed {seed})", d[r], rows[r * n + i]);
            }
        }
    }

    const BOTH: [Coordinates; 2] = [Coordinates::Values, Coordinates::Increments];

    #[test]
    fn point_jacobian_matches_finite_differences() {
        let skel = test_skeleton();
        let local = DVec3::new(0.03, -0.02, 0.01);
        for coordinates in BOTH {
            for seed in 0..20 {
                for joint in 0..skel.joint_count() {
                    fd_check(
                        |_, fk| fk.point_world(joint, local),
                        |fk, rows| {
                            point_jacobian_in(coordinates, &skel, fk, joint, fk.point_world(joint, local), None, rows)
                        },
                        &skel,
                        seed,
                        coordinates,
                    );
                }
            }
        }
    }

    #[test]
    fn com_jacobian_matches_finite_differences() {
        let skel = test_skeleton();
        for coordinates in BOTH {
            for seed in 0..20 {
                fd_check(
                    |_, fk| fk.com_world,
                    |fk, rows| com_jacobian_in(coordinates, &skel, fk, None, rows),
                    &skel,
                    seed,
                    coordinates,
                );
            }
        }
    }

    /// The increment columns of a ball joint are orthonormal in every posture, including the Euler
    /// singularity, where two of the value columns coincide.
    #[test]
    fn ball_joint_increment_columns_are_orthonormal_at_the_singularity() {
        let skel = test_skeleton();
        let mut p = random_posture(skel.dof_count(), 4);
        p.q[4] = std::f64::consts::FRAC_PI_2; // the root's middle rotation (Rx of Rz Rx Ry)
        let mut fk = FkBuffer::new(&skel);
        forward_kinematics(&skel, &p, &mut fk);
        let value = [fk.dof_axis_world[3], fk.dof_axis_world[5]];
        assert!(value[0].cross(value[1]).length() < 1e-12, "the Euler columns are parallel here");
        let a = &fk.increment_axis_world[3..6];
        for i in 0..3 {
            for k in 0..3 {
                let expected = if i == k { 1.0 } else { 0.0 };
                assert!((a[i].dot(a[k]) - expected).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn orientation_jacobian_matches_finite_differences() {
        let skel = test_skeleton();
        for (coordinates, seed) in BOTH.into_iter().flat_map(|c| (0..20).map(move |s| (c, s))) {
            let n = skel.dof_count();
            let p = random_posture(n, seed);
            let mut fk = FkBuffer::new(&skel);
            forward_kinematics(&skel, &p, &mut fk);
            for joint in 0..skel.joint_count() {
                let mut rows = vec![0.0; 3 * n];
                orientation_jacobian_in(coordinates, &skel, &fk, joint, None, &mut rows);
                let r0 = fk.world_from_joint[joint].quat();
                for i in 0..n {
                    let pp = perturbed(&skel, &p, coordinates, i, 1e-6);
                    let mut fkp = FkBuffer::new(&skel);
                    forward_kinematics(&skel, &pp, &mut fkp);
                    let w = rotation_error(r0, fkp.world_from_joint[joint].quat()) / 1e-6;
                    for r in 0..3 {
                        assert!((w[r] - rows[r * n + i]).abs() < 1e-6, "joint {joint} dof {i}");
                    }
                }
            }
        }
    }

    #[test]
    fn mask_zeroes_columns() {
        let skel = test_skeleton();
        let n = skel.dof_count();
        let p = random_posture(n, 3);
        let mut fk = FkBuffer::new(&skel);
        forward_kinematics(&skel, &p, &mut fk);
        let mut mask = vec![true; n];
        mask[0] = false;
        mask[7] = false;
        let mut rows = vec![1.0; 3 * n];
        point_jacobian(&skel, &fk, 3, fk.joint_position(3), Some(&mask), &mut rows);
        for r in 0..3 {
            assert_eq!(rows[r * n], 0.0);
            assert_eq!(rows[r * n + 7], 0.0);
            assert_ne!(rows[r * n + 6], 0.0);
        }
    }

    #[test]
    fn com_is_mass_weighted_mean() {
        let skel = test_skeleton();
        let p = random_posture(skel.dof_count(), 9);
        let mut fk = FkBuffer::new(&skel);
        forward_kinematics(&skel, &p, &mut fk);
        let mut sum = DVec3::ZERO;
        for j in 0..skel.joint_count() {
            sum += fk.segment_com_world[j] * skel.joint(j).mass_kg;
        }
        assert!((sum / skel.total_mass_kg() - fk.com_world).length() < 1e-12);
    }
}
