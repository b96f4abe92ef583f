//! The posture fit of calibration: the weighted least-squares marker fit of OpenSim's inverse
//! kinematics, `min_q sum_m w_m |p_m - x_m(q)|^2`, by Levenberg-Marquardt on the normal equations
//! (`n x n`, `n` = degrees of freedom), with joint limits by projection; and a rigid initial alignment
//! of the root (Horn 1987), so that a subject facing any direction is found without a local minimum
//! at the first frame.
//!
//! Why not the session's solver: calibration wants exactly one weighted level, and with forty markers
//! that level has 120 rows; the prioritized step decomposes a level through its `m x m` Gram matrix,
//! which costs `O(m^3)` per iteration, while the normal equations here cost `O(m n^2)` plus a
//! `50 x 50` Cholesky.

use super::Marker;
use crate::kinematics::{forward_kinematics, point_jacobian, FkBuffer};
use crate::posture::Posture;
use crate::skeleton::{Skeleton, UpAxis};
use crate::solver::eigen::symmetric_eigen;
use crate::solver::linalg::{cholesky, cholesky_solve};
use crate::solver::{Solver, SolverParams};
use crate::tasks::{Recruiting, Task, TaskKind, TaskSet};
use glam::{DQuat, DVec3};

/// Weight of the attraction to the rest posture, m^2 per rad^2 (or per m^2 for translations): it
/// fixes the motions no marker sees (toe hinges, wrist deviation, the twist of a segment whose
/// markers are nearly on its axis) and is worth a 1 mm marker error for a 0.1 rad deviation.
const REST_WEIGHT: f64 = 1e-4;
/// Largest change of one degree of freedom per iteration (radians or metres).
const MAX_DOF_STEP: f64 = 0.2;

/// A reusable marker fit; see the module docs.
pub struct PoseFit {
    markers: Vec<Marker>,
    rest: Vec<f64>,
    lo: Vec<f64>,
    hi: Vec<f64>,
    iterations: usize,
    fk: FkBuffer,
    rows: Vec<f64>,
    h: Vec<f64>,
    g: Vec<f64>,
    r: Vec<f64>,
    trial: Posture,
}

impl PoseFit {
    pub fn new(markers: &[Marker], skeleton: &Skeleton, _up: UpAxis, iterations: usize) -> Self {
        let n = skeleton.dof_count();
        let (lo, hi) = skeleton.limits();
        PoseFit {
            markers: markers.to_vec(),
            rest: Posture::rest(skeleton).q,
            lo,
            hi,
            iterations: iterations.max(1),
            fk: FkBuffer::new(skeleton),
            rows: vec![0.0; 3 * n],
            h: vec![0.0; n * n],
            g: vec![0.0; n],
            r: vec![0.0; n * n],
            trial: Posture { q: vec![0.0; n] },
        }
    }

    /// Puts new marker offsets on the fit (after an offset or scale step).
    pub fn set_offsets(&mut self, markers: &[Marker]) {
        self.markers = markers.to_vec();
    }

    /// The weighted cost at `q`, with the forward kinematics left in `self.fk`.
    fn cost(&mut self, skeleton: &Skeleton, posture: &Posture, measured: &[Option<DVec3>]) -> f64 {
        forward_kinematics(skeleton, posture, &mut self.fk);
        let mut c = 0.0;
        for (m, p) in self.markers.iter().zip(measured) {
            if let Some(p) = p {
                c += m.weight * (*p - self.fk.point_world(m.joint, m.offset_m)).length_squared();
            }
        }
        let rest: f64 = posture.q.iter().zip(&self.rest).map(|(q, r)| (q - r) * (q - r)).sum();
        c + REST_WEIGHT * rest
    }

    /// The damped Gauss-Newton step from `self.h`, `self.g`, with the degrees of freedom at a limit
    /// that the step would push further out held fixed (a projected Newton step: clamping them after
    /// an unconstrained step can make every trial step worse and stall the fit).
    fn damped_step(&mut self, skeleton: &Skeleton, posture: &Posture, lambda: f64) -> Option<Vec<f64>> {
        let n = skeleton.dof_count();
        let mut fixed = vec![false; n];
        let mut dq = vec![0.0; n];
        for _ in 0..4 {
            let mut damped = self.h.clone();
            let mut rhs = self.g.clone();
            for i in 0..n {
                damped[i * n + i] += lambda * (self.h[i * n + i] + 1e-9);
                if fixed[i] {
                    for k in 0..n {
                        damped[i * n + k] = 0.0;
                        damped[k * n + i] = 0.0;
                    }
                    damped[i * n + i] = 1.0;
                    rhs[i] = 0.0;
                }
            }
            if !cholesky(&damped, n, 0.0, &mut self.r) {
                return None;
            }
            cholesky_solve(&self.r, n, &mut rhs);
            dq = rhs;
            let mut more = false;
            for i in 0..n {
                let out = (posture.q[i] <= self.lo[i] && dq[i] < 0.0) || (posture.q[i] >= self.hi[i] && dq[i] > 0.0);
                if out && !fixed[i] {
                    fixed[i] = true;
                    more = true;
                }
            }
            if !more {
                break;
            }
        }
        Some(dq)
    }

    /// Solves `posture` in place (warm start) towards the measured marker positions (`None`: marker
    /// absent in this frame).
    pub fn solve(&mut self, skeleton: &Skeleton, posture: &mut Posture, measured: &[Option<DVec3>]) {
        let n = skeleton.dof_count();
        if posture.q.len() != n || self.g.len() != n {
            return;
        }
        let mut cost = self.cost(skeleton, posture, measured);
        let mut lambda = 1e-3;
        for _ in 0..self.iterations {
            // Normal equations at the current posture (self.fk holds its kinematics).
            self.h.fill(0.0);
            self.g.fill(0.0);
            for (m, p) in self.markers.iter().zip(measured) {
                let Some(p) = p else { continue };
                let x = self.fk.point_world(m.joint, m.offset_m);
                let e = *p - x;
                point_jacobian(skeleton, &self.fk, m.joint, x, None, &mut self.rows);
                let w = m.weight;
                // Only the columns of the marker's chain are non-zero.
                let cols: Vec<usize> =
                    skeleton.chain_to_root(m.joint).iter().flat_map(|&j| skeleton.dof_range(j)).collect();
                for &i in &cols {
                    let ji = [self.rows[i], self.rows[n + i], self.rows[2 * n + i]];
                    self.g[i] += w * (ji[0] * e.x + ji[1] * e.y + ji[2] * e.z);
                    for &k in &cols {
                        self.h[i * n + k] +=
                            w * (ji[0] * self.rows[k] + ji[1] * self.rows[n + k] + ji[2] * self.rows[2 * n + k]);
                    }
                }
            }
            for i in 0..n {
                self.h[i * n + i] += REST_WEIGHT;
                self.g[i] += REST_WEIGHT * (self.rest[i] - posture.q[i]);
            }
            let mut accepted = false;
            for _ in 0..30 {
                let Some(dq) = self.damped_step(skeleton, posture, lambda) else {
                    lambda *= 10.0;
                    continue;
                };
                let largest = dq.iter().fold(0.0f64, |a, d| a.max(d.abs()));
                let shrink = if largest > MAX_DOF_STEP { MAX_DOF_STEP / largest } else { 1.0 };
                for (i, d) in dq.iter().enumerate() {
                    self.trial.q[i] = (posture.q[i] + shrink * d).clamp(self.lo[i], self.hi[i]);
                }
                let trial = std::mem::replace(&mut self.trial, Posture { q: Vec::new() });
                let c = self.cost(skeleton, &trial, measured);
                self.trial = trial;
                if c.is_finite() && c <= cost {
                    let gain = cost - c;
                    posture.q.copy_from_slice(&self.trial.q);
                    lambda = (lambda / 3.0).max(1e-7);
                    accepted = gain > 1e-10 * cost.max(1e-12);
                    cost = c;
                    break;
                }
                // Leave self.fk at the current posture for the next attempt's bound check.
                self.cost(skeleton, posture, measured);
                lambda *= 4.0;
            }
            if !accepted {
                break;
            }
        }
    }
}

/// Moves the root so that the model markers at `posture` best match the measured ones in the
/// weighted least-squares sense (rotation by Horn's quaternion method, then translation), leaving
/// every other degree of freedom as it is. Works for any order of the root's degrees of freedom: the
/// new root transform is reached by a pose task on the root alone. Needs three markers or more that
/// are present; returns false (posture unchanged) otherwise.
///
/// Horn B.K.P. (1987), Closed-form solution of absolute orientation using unit quaternions, J. Opt.
/// Soc. Am. A 4(4):629-642.
pub fn fit_root(skeleton: &Skeleton, posture: &mut Posture, markers: &[Marker], measured: &[Option<DVec3>]) -> bool {
    let mut fk = FkBuffer::new(skeleton);
    forward_kinematics(skeleton, posture, &mut fk);
    let pairs: Vec<(DVec3, DVec3, f64)> = markers
        .iter()
        .zip(measured)
        .filter_map(|(m, p)| p.map(|p| (fk.point_world(m.joint, m.offset_m), p, m.weight.max(1e-6))))
        .collect();
    if pairs.len() < 3 {
        return false;
    }
    let w_sum: f64 = pairs.iter().map(|(_, _, w)| w).sum();
    let model_c = pairs.iter().map(|(a, _, w)| *a * *w).sum::<DVec3>() / w_sum;
    let meas_c = pairs.iter().map(|(_, b, w)| *b * *w).sum::<DVec3>() / w_sum;
    // s[i][j] = sum w a_i b_j over the centred points.
    let mut s = [[0.0f64; 3]; 3];
    for (a, b, w) in &pairs {
        let (a, b) = ((*a - model_c).to_array(), (*b - meas_c).to_array());
        for i in 0..3 {
            for j in 0..3 {
                s[i][j] += w * a[i] * b[j];
            }
        }
    }
    let (sxx, sxy, sxz) = (s[0][0], s[0][1], s[0][2]);
    let (syx, syy, syz) = (s[1][0], s[1][1], s[1][2]);
    let (szx, szy, szz) = (s[2][0], s[2][1], s[2][2]);
    let mut n = [
        sxx + syy + szz,
        syz - szy,
        szx - sxz,
        sxy - syx,
        syz - szy,
        sxx - syy - szz,
        sxy + syx,
        szx + sxz,
        szx - sxz,
        sxy + syx,
        -sxx + syy - szz,
        syz + szy,
        sxy - syx,
        szx + sxz,
        syz + szy,
        -sxx - syy + szz,
    ];
    let mut vectors = [0.0f64; 16];
    let mut values = [0.0f64; 4];
    symmetric_eigen(&mut n, 4, Some(&mut vectors), &mut values);
    let q = DQuat::from_xyzw(vectors[1], vectors[2], vectors[3], vectors[0]);
    if !q.is_finite() || q.length() < 0.5 {
        return false;
    }
    let rotation = q.normalize();
    let root = fk.world_from_joint[0];
    let goal_rotation = rotation * DQuat::from_mat3(&root.rotation).normalize();
    let goal_position = rotation * (root.translation - model_c) + meas_c;
    let mut tasks = TaskSet::new();
    tasks.insert(
        Task::new(TaskKind::Pose {
            effector: 0,
            local_offset_m: DVec3::ZERO,
            goal_m: goal_position,
            goal: goal_rotation,
        })
        .with_recruiting(Recruiting::Joints(vec![0]))
        .with_tolerance(1e-9)
        .with_max_step(0.5),
    );
    let params = SolverParams { max_iterations: 200, ..SolverParams::default() };
    Solver::new().solve(skeleton, &mut tasks, posture, &params);
    posture.is_finite()
}
