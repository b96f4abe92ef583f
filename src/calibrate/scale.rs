//! Segment scaling: per-segment factors fitted by linear least squares over frames, with the joint
//! rotations of the current posture fit held fixed.
//!
//! With every rotation fixed, a model marker is linear in the segment scales: marker `m` on joint
//! `j` sits at
//!
//! ```text
//! p_m = t_root + sum over the chain a = j, parent(j), ... below the root of  s_parent(a) R_parent(a) offset_a
//!              + s_j R_j o_m
//! ```
//!
//! where `R_k` is joint `k`'s world rotation, `offset_a` the offset of joint `a` in its parent's
//! frame and `o_m` the marker's offset in `j`'s frame (scaled with its segment, as OpenSim scales
//! model markers with their bodies). The unknowns are one factor per scaled segment, a common factor
//! `s_mean` and the root translation of every frame; the rows are the weighted marker residuals and a
//! regulariser `lambda (s_k - s_mean)` that keeps segments the markers barely see near the body's
//! overall scale. The normal equations are small (segments + 1 + 3 x frames unknowns) and solved by
//! Cholesky.

use super::Marker;
use crate::kinematics::FkBuffer;
use crate::skeleton::{JointSpec, Skeleton, SkeletonError};
use crate::solver::linalg::{cholesky, cholesky_solve};
use glam::DVec3;

/// Smallest and largest factor one fit may give a segment (a guard against a wrong marker
/// assignment, not a statement about bodies).
pub const SCALE_BOUNDS: (f64, f64) = (0.6, 1.6);

/// The joints whose segment gets a scale factor: those with a child at a non-zero offset or with a
/// marker on them. `None` for the others.
pub fn scaled_segments(skeleton: &Skeleton, markers: &[Marker]) -> Vec<Option<usize>> {
    let mut index = vec![None; skeleton.joint_count()];
    let mut next = 0;
    for (j, slot) in index.iter_mut().enumerate() {
        let has_child = skeleton.children(j).iter().any(|&c| skeleton.joint(c).offset_m.length() > 1e-9);
        let has_marker = markers.iter().any(|m| m.joint == j);
        if has_child || has_marker {
            *slot = Some(next);
            next += 1;
        }
    }
    index
}

/// One frame of the scale fit: the forward kinematics of its posture and the measured markers.
pub struct ScaleFrame<'a> {
    pub fk: &'a FkBuffer,
    pub measured: &'a [Option<DVec3>],
}

/// Fits a factor per joint (1 for joints without a segment factor). `regularisation_m2` is the weight
/// of `(s_k - s_mean)^2` per frame, in square metres (the squared marker error a unit scale
/// deviation is worth).
pub fn fit_scales(
    skeleton: &Skeleton,
    markers: &[Marker],
    frames: &[ScaleFrame],
    regularisation_m2: f64,
) -> Option<Vec<f64>> {
    let segment = scaled_segments(skeleton, markers);
    let k = segment.iter().flatten().count();
    let f = frames.len();
    if k == 0 || f == 0 {
        return None;
    }
    let mean = k;
    let unknowns = k + 1 + 3 * f;
    let mut normal = NormalEquations::new(unknowns);
    let mut columns: Vec<(usize, DVec3)> = Vec::new();
    for (fi, frame) in frames.iter().enumerate() {
        let t_root = frame.fk.world_from_joint[0].translation;
        for (m, p) in markers.iter().zip(frame.measured) {
            let Some(p) = p else { continue };
            // Column vectors of this marker: (segment, world vector it scales).
            columns.clear();
            if let Some(s) = segment[m.joint] {
                columns.push((s, frame.fk.world_from_joint[m.joint].rotation * m.offset_m));
            }
            let mut a = m.joint;
            while let Some(parent) = skeleton.joint(a).parent {
                let offset = skeleton.joint(a).offset_m;
                if let Some(s) = segment[parent] {
                    columns.push((s, frame.fk.world_from_joint[parent].rotation * offset));
                }
                a = parent;
            }
            // The root's own translation (offset and translation dofs) is the frame's unknown; the
            // fixed part measured from it is what the scaled vectors must explain.
            let rhs = *p - t_root;
            let w = m.weight.max(0.0).sqrt();
            let t = k + 1 + 3 * fi;
            for axis in 0..3 {
                let mut coeffs: Vec<(usize, f64)> = columns.iter().map(|(s, v)| (*s, w * v[axis])).collect();
                coeffs.push((t + axis, w));
                normal.add_row(&coeffs, w * rhs[axis]);
            }
        }
    }
    let lambda = (regularisation_m2 * f as f64).sqrt();
    for s in 0..k {
        normal.add_row(&[(s, lambda), (mean, -lambda)], 0.0);
    }
    // A faint pull of the mean to 1, so a problem without any marker still has one solution.
    let anchor = (1e-6 * f as f64).sqrt();
    normal.add_row(&[(mean, anchor)], anchor);
    let atb = normal.solve()?;
    let mut out = vec![1.0; skeleton.joint_count()];
    for (j, s) in segment.iter().enumerate() {
        if let Some(s) = s {
            let v = atb[*s];
            if !v.is_finite() {
                return None;
            }
            out[j] = v.clamp(SCALE_BOUNDS.0, SCALE_BOUNDS.1);
        }
    }
    Some(out)
}

/// The normal equations `AᵀA x = Aᵀb` of a sparse least-squares problem, accumulated one residual
/// row at a time, shared by both fits of this module.
struct NormalEquations {
    unknowns: usize,
    ata: Vec<f64>,
    atb: Vec<f64>,
}

impl NormalEquations {
    fn new(unknowns: usize) -> Self {
        NormalEquations { unknowns, ata: vec![0.0; unknowns * unknowns], atb: vec![0.0; unknowns] }
    }

    /// One residual row: its nonzero coefficients (index, value) and its right-hand side.
    fn add_row(&mut self, coeffs: &[(usize, f64)], rhs: f64) {
        for &(i, a) in coeffs {
            self.atb[i] += a * rhs;
            for &(j, b) in coeffs {
                self.ata[i * self.unknowns + j] += a * b;
            }
        }
    }

    /// The least-squares solution (with a relative shift of 1e-12 of the mean diagonal against exact
    /// singularity); `None` when the system is not positive definite or the solution is not finite.
    fn solve(mut self) -> Option<Vec<f64>> {
        let n = self.unknowns;
        let mut r = vec![0.0; n * n];
        let trace: f64 = (0..n).map(|i| self.ata[i * n + i]).sum::<f64>() / n as f64;
        if !cholesky(&self.ata, n, 1e-12 * trace.max(1e-12), &mut r) {
            return None;
        }
        cholesky_solve(&r, n, &mut self.atb);
        self.atb.iter().all(|x| x.is_finite()).then_some(self.atb)
    }
}

/// The skeleton with each joint's segment scaled by `scale[j]`: the offsets of `j`'s children and
/// `j`'s centre of mass by `scale[j]`, its mass by `scale[j]^3` (a segment scaled in every direction;
/// OpenSim's Scale tool without `preserve_mass_distribution` scales masses by the product of the
/// three axis factors). With `subject_mass_kg` the masses are then renormalised to that total.
pub fn scale_skeleton(
    skeleton: &Skeleton,
    scale: &[f64],
    subject_mass_kg: Option<f64>,
) -> Result<Skeleton, ScaleError> {
    let joints = skeleton.joints();
    let mut specs: Vec<JointSpec> = joints
        .iter()
        .enumerate()
        .map(|(j, joint)| {
            let s = scale.get(j).copied().unwrap_or(1.0);
            let parent_scale = joint.parent.map_or(1.0, |p| scale.get(p).copied().unwrap_or(1.0));
            JointSpec {
                name: joint.name.clone(),
                parent: joint.parent.map(|p| joints[p].name.clone()),
                aliases: joint.aliases.clone(),
                offset_m: if joint.parent.is_some() { joint.offset_m * parent_scale } else { joint.offset_m },
                rest_rotation: joint.rest_rotation,
                dofs: joint.dofs.clone(),
                mass_kg: joint.mass_kg * s * s * s,
                com_local_m: joint.com_local_m * s,
            }
        })
        .collect();
    if let Some(total) = subject_mass_kg {
        let sum: f64 = specs.iter().map(|s| s.mass_kg).sum();
        if !(total.is_finite() && total > 0.0) {
            return Err(ScaleError::SubjectMass { mass_kg: total });
        }
        if sum > 0.0 {
            for s in &mut specs {
                s.mass_kg *= total / sum;
            }
        }
    }
    Skeleton::with_name(&skeleton.name, skeleton.up, specs)
        .map_err(|source| ScaleError::Skeleton { name: skeleton.name.clone(), source })
}

/// Why [`scale_skeleton`] refused.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ScaleError {
    /// The subject's mass is zero, negative or not a number.
    #[error("subject mass {mass_kg} kg must be a positive number")]
    SubjectMass { mass_kg: f64 },
    /// The scaled joints no longer make a valid skeleton (a non-finite factor gives a non-finite
    /// offset or mass); the skeleton's own check is the cause.
    #[error("scaled skeleton '{name}'")]
    Skeleton {
        name: String,
        #[source]
        source: SkeletonError,
    },
}

/// Segment factors and marker offsets fitted together (the same linear model as [`fit_scales`],
/// with every marker's offset a free unknown instead of a fixed, scaled guess), each offset pulled
/// towards its prior by `offset_prior` times the data weight of the frames that see it. With motion
/// in the frames this separates segment lengths from marker offsets; on a static trial the two
/// priors decide the split. Returns (factor per joint, offset per marker).
pub fn fit_shape(
    skeleton: &Skeleton,
    markers: &[Marker],
    priors: &[Marker],
    frames: &[ScaleFrame],
    regularisation_m2: f64,
    offset_prior: f64,
) -> Option<(Vec<f64>, Vec<DVec3>)> {
    let segment = scaled_segments(skeleton, markers);
    let k = segment.iter().flatten().count();
    let f = frames.len();
    let nm = markers.len();
    if f == 0 || nm == 0 {
        return None;
    }
    let mean = k;
    let o0 = k + 1;
    let t0 = o0 + 3 * nm;
    let unknowns = t0 + 3 * f;
    let mut normal = NormalEquations::new(unknowns);
    let mut seen = vec![0usize; nm];
    let mut columns: Vec<(usize, DVec3)> = Vec::new();
    let mut coeffs: Vec<(usize, f64)> = Vec::new();
    for (fi, frame) in frames.iter().enumerate() {
        let t_root = frame.fk.world_from_joint[0].translation;
        for (mi, (m, p)) in markers.iter().zip(frame.measured).enumerate() {
            let Some(p) = p else { continue };
            seen[mi] += 1;
            columns.clear();
            let mut a = m.joint;
            while let Some(parent) = skeleton.joint(a).parent {
                if let Some(s) = segment[parent] {
                    columns.push((s, frame.fk.world_from_joint[parent].rotation * skeleton.joint(a).offset_m));
                }
                a = parent;
            }
            let r = frame.fk.world_from_joint[m.joint].rotation;
            let rhs = *p - t_root;
            let w = m.weight.max(0.0).sqrt();
            for axis in 0..3 {
                coeffs.clear();
                coeffs.extend(columns.iter().map(|(s, v)| (*s, w * v[axis])));
                for c in 0..3 {
                    coeffs.push((o0 + 3 * mi + c, w * r.col(c)[axis]));
                }
                coeffs.push((t0 + 3 * fi + axis, w));
                normal.add_row(&coeffs, w * rhs[axis]);
            }
        }
    }
    for (mi, prior) in priors.iter().enumerate().take(nm) {
        // Unseen markers keep their prior (a unit weight makes the system definite).
        let weight = if seen[mi] > 0 { offset_prior * markers[mi].weight.max(0.0) * seen[mi] as f64 } else { 1.0 };
        let lam = weight.max(1e-9).sqrt();
        for c in 0..3 {
            normal.add_row(&[(o0 + 3 * mi + c, lam)], lam * prior.offset_m[c]);
        }
    }
    let lambda = (regularisation_m2 * f as f64).sqrt();
    for s in 0..k {
        normal.add_row(&[(s, lambda), (mean, -lambda)], 0.0);
    }
    let anchor = (1e-6 * f as f64).sqrt();
    normal.add_row(&[(mean, anchor)], anchor);
    let atb = normal.solve()?;
    let mut scales = vec![1.0; skeleton.joint_count()];
    for (j, s) in segment.iter().enumerate() {
        if let Some(s) = s {
            scales[j] = atb[*s].clamp(SCALE_BOUNDS.0, SCALE_BOUNDS.1);
        }
    }
    let offsets = (0..nm).map(|mi| DVec3::new(atb[o0 + 3 * mi], atb[o0 + 3 * mi + 1], atb[o0 + 3 * mi + 2])).collect();
    Some((scales, offsets))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::error::Error as _;

    fn two_links() -> Skeleton {
        Skeleton::new(vec![JointSpec::root("hips"), JointSpec::child("knee", "hips", DVec3::new(0.0, 0.0, -0.4))])
            .expect("two joints")
    }

    #[test]
    fn a_bad_subject_mass_is_refused_with_its_value() {
        let e = scale_skeleton(&two_links(), &[1.0, 1.0], Some(-70.0)).expect_err("negative mass");
        assert!(matches!(e, ScaleError::SubjectMass { mass_kg } if mass_kg == -70.0), "{e:?}");
    }

    #[test]
    fn a_non_finite_factor_keeps_the_skeleton_check_as_cause() {
        let e = scale_skeleton(&two_links(), &[f64::NAN, 1.0], None).expect_err("NaN factor");
        let cause = e.source().and_then(|s| s.downcast_ref::<SkeletonError>()).expect("a SkeletonError cause");
        assert!(matches!(cause, SkeletonError::Invalid { joint, .. } if joint == "hips"), "{cause:?}");
        let scaled = scale_skeleton(&two_links(), &[2.0, 1.0], None).expect("finite factors");
        assert!((scaled.joint(1).offset_m.z + 0.8).abs() < 1e-12, "the knee's offset doubles");
    }
}
