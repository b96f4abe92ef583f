//! The state of a skeleton: one value per degree of freedom.
//!
//! A [`Posture`] is a plain vector `q` (radians for rotations, metres for translations) in the order
//! of [`Skeleton::dof_range`]. It never holds structure; the same posture type serves the solver, the
//! recordings (motion clips) and the sinks.

use crate::skeleton::Skeleton;

#[derive(Debug, Clone, PartialEq)]
pub struct Posture {
    pub q: Vec<f64>,
}

impl Posture {
    /// The zero pose ("rest"): every degree of freedom at zero, moved inside its limits. On rigs whose
    /// joint frames lie along the bones this is no standing pose: see [`Posture::neutral`].
    pub fn rest(skeleton: &Skeleton) -> Self {
        let mut p = Posture { q: vec![0.0; skeleton.dof_count()] };
        p.clamp_to_limits(skeleton);
        p
    }
    /// The skeleton's neutral standing pose ([`Skeleton::neutral`]), moved inside its limits. For
    /// the default humanoid it is the zero pose; for imported rigs it is derived on import.
    pub fn neutral(skeleton: &Skeleton) -> Self {
        let mut p = Posture { q: skeleton.neutral() };
        p.clamp_to_limits(skeleton);
        p
    }
    pub fn len(&self) -> usize {
        self.q.len()
    }
    pub fn is_empty(&self) -> bool {
        self.q.is_empty()
    }
    /// Values of one joint's degrees of freedom.
    pub fn joint_values<'a>(&'a self, skeleton: &Skeleton, joint: usize) -> &'a [f64] {
        &self.q[skeleton.dof_range(joint)]
    }
    /// `q += dq`, a step in posture values (the coordinates of
    /// [`crate::kinematics::Coordinates::Values`]).
    pub fn integrate(&mut self, dq: &[f64]) {
        for (q, d) in self.q.iter_mut().zip(dq) {
            *q += d;
        }
    }
    /// Moves every value inside its limits; returns how many were moved.
    pub fn clamp_to_limits(&mut self, skeleton: &Skeleton) -> usize {
        let mut n = 0;
        for (i, q) in self.q.iter_mut().enumerate() {
            if let Some((lo, hi)) = skeleton.dof(i).limits {
                let c = q.clamp(lo, hi);
                if c != *q {
                    *q = c;
                    n += 1;
                }
            }
        }
        n
    }
    pub fn is_finite(&self) -> bool {
        self.q.iter().all(|v| v.is_finite())
    }
}
