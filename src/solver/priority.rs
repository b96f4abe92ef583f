//! One linearised step of the strict-priority solver, with the joint-limit clamping loop.
//!
//! The method is Baerlocher & Boulic, "An inverse kinematics architecture enforcing an arbitrary
//! number of strict priority levels" (The Visual Computer 20, 2004). For levels `i = 1..p`, highest
//! first, with `dq_0 = 0` and `P_0 = S` (the diagonal selection of the free degrees of freedom):
//!
//! ```text
//! dx_hat_i = dx_i - J_i dq_(i-1)                     compensated task (what is left to do)
//! Jt_i     = J_i P_(i-1)                             restricted Jacobian
//! dq_i     = dq_(i-1) + pinv_damped(Jt_i) dx_hat_i
//! P_i      = P_(i-1) - pinv(Jt_i) Jt_i               undamped, rank-thresholded
//! dq       = dq_p + P_p S posture_dq                  lowest-priority posture attraction
//! ```
//!
//! The projector must use the undamped pseudo-inverse: `pinv_damped(Jt) Jt` is not a projector, and
//! `P - pinv_damped(Jt) Jt` would leave part of the row space of `Jt` open to the lower levels, which
//! is exactly the leak that strict priority forbids. Damping belongs only in the solution.
//!
//! # No n x n projectors
//!
//! `P_i` is never formed. The solver keeps an orthonormal basis `Q` (`r` rows of length `n`) of the
//! row space of every previous restricted Jacobian, so `P = S - Q^T Q` (here `Q` holds the basis
//! vectors as rows). Per level of `m` rows:
//!
//! 1. `Jt = J S - ((J S) Q^T) Q`, `2 m r n` multiply-adds (non-free columns are zeroed first, so the
//!    basis is zero on them too); a row that loses most of its norm here is projected a second time;
//! 2. `G = Jt Jt^T` (`m x m`);
//! 3. when a Cholesky factorisation of `G - tau^2 I` succeeds, every singular value exceeds `tau`, the
//!    largest value at which damping or the rank threshold could act (and at least `sqrt(trace G) /
//!    100`, which keeps the squared condition harmless): the level is solved exactly with
//!    a Cholesky factor of `G` (`pinv(Jt) = Jt^T G^-1`, or `Jt^T (G + lambda^2 I)^-1` for constant
//!    damping) and its basis vectors are the rows of `Jt`, orthonormalised (the coefficients of that
//!    Gram-Schmidt are the Cholesky factor of `G`, so `G` itself is factorised only under constant
//!    damping);
//! 4. otherwise the eigen-decomposition `G = U diag(sigma^2) U^T` (Householder tridiagonalisation
//!    and implicit QL, [`eigen::symmetric_eigen`]) gives the singular directions `w_k = Jt^T u_k`,
//!    with `sigma_k = |w_k|` (more accurate for small singular values than the square root of an
//!    eigenvalue of `G`, which squares the condition), the damped solution
//!    `pinv_damped(Jt) dx_hat = sum_k w_k (u_k . dx_hat) / (sigma_k^2 + lambda_k^2)` (that is
//!    `V diag(sigma / (sigma^2 + lambda^2)) U^T dx_hat` with `V = Jt^T U diag(1 / sigma)`), and the
//!    basis vectors `w_k / sigma_k` for the `sigma_k` above the rank threshold.
//!
//! A level with more rows than `Jt` can have rank (the free dofs less the basis so far; a full
//! marker set on one level, say) has a singular `G`, so step 3 could only fail: such a level skips
//! it, and when fewer of `Jt`'s columns than its rows are nonzero it is solved on the `k x k`
//! normal matrix `Jt^T Jt` of those `k` columns instead of the `m x m` Gram matrix (same singular
//! values and right singular vectors; see `PrioritySolver::solve_level_normal`).
//!
//! Both paths compute the same step in exact arithmetic; the Cholesky path only skips the eigen-solver
//! (the most expensive part by far) for levels that are not near a singularity. New basis vectors are
//! orthogonalised against the level's earlier ones (Gram-Schmidt, repeated on cancellation), and
//! against the previous levels' basis too when a running bound of their rounding says it is needed
//! (see [`REORTHOGONALIZE_ABOVE`]).
//!
//! # Joint limits
//!
//! After a full pass, every free degree of freedom whose `q + dq` leaves `[lo, hi]` is clamped: its
//! step becomes `limit - q`, it leaves `S` (its column is zeroed on every level), its motion is
//! subtracted from every task (through `dx_hat`, which is computed with the whole `dq`), and the
//! hierarchy is solved again; until no new violation. A step in which no limit binds runs exactly
//! one pass of the same code, so it is bit-identical to a step without limits.
//!
//! As in Baerlocher & Boulic, every step's loop starts with every dof free, including those that
//! rest on a limit: the step is then a function of the levels and the limits only, and continuous
//! in `q` wherever the free pass respects the limits. (Holding the dofs that rest exactly on a limit
//! saved passes but made the step jump between `q = limit` and `q = limit + 1e-300`, and it left
//! redundant joints stuck on their limits when nothing pulled them off.)
//!
//! One shortcut remains. When a pass takes dofs past a limit and the null space `N` left below
//! every level moves each of them freely enough, stopping them at their limits costs no level
//! anything, and the next pass's answer is this pass's step plus the least motion in `N` that stops
//! them (see `PrioritySolver::clamp_in_null_space`). That holds when the levels are solved without
//! damping, so under continuous damping the shortcut is taken only when a bound proves that no
//! level is damped before or after the clamp (`PrioritySolver::clamp_leaves_levels_undamped`:
//! each level's smallest informative singular value, minus the most that removing the clamped
//! dofs' directions can lower it, stays above the damping region and the rank threshold); every
//! other clamp costs a pass. Under constant damping (the one-level baseline), which damps every
//! direction, the shortcut is never taken. So the step is Baerlocher & Boulic's loop, to rounding.
//!
//! The loop only adds clamps, so it ends within `n + 1` passes. Every pass is an exact solve of the
//! hierarchy with its clamped set. A pass after a clamp starts at the first level whose Jacobian
//! moves a dof clamped just then: the levels above it are unchanged by the clamp (their restricted
//! Jacobians are zero on those dofs), so their solutions and basis are kept from the pass before.

use super::{eigen, linalg};
use crate::tasks::TaskStack;

/// How a level's pseudo-inverse is damped near singularities.
///
/// Each singular value `sigma` of a restricted Jacobian is inverted as `sigma / (sigma^2 + lambda^2)`
/// instead of `1 / sigma`, which bounds the step in directions the level can barely move.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Damping {
    /// Damping per singular value, continuous in `sigma`: for `sigma < region`,
    /// `lambda(sigma)^2 = max^2 * (1 - (sigma / region)^2)`, else 0. Well-conditioned directions are
    /// solved exactly and the damping fades in as a direction approaches a singularity, with no
    /// on/off switch (Maciejewski & Klein style numerical filtering, per singular value).
    Continuous { max: f64, region: f64 },
    /// Classic damped least squares: the same `lambda` for every singular value (0 gives the plain
    /// rank-thresholded pseudo-inverse).
    Constant(f64),
}

impl Damping {
    /// `lambda^2` applied to a singular value.
    pub fn lambda_squared(&self, sigma: f64) -> f64 {
        match *self {
            Damping::Continuous { max, region } => {
                if sigma < region {
                    let ratio = sigma / region;
                    max * max * (1.0 - ratio * ratio)
                } else {
                    0.0
                }
            }
            Damping::Constant(lambda) => lambda * lambda,
        }
    }

    /// The damped inverse `sigma / (sigma^2 + lambda^2)` of a singular value (0 for `sigma = 0`).
    pub fn gain(&self, sigma: f64) -> f64 {
        let denominator = sigma * sigma + self.lambda_squared(sigma);
        if denominator > 0.0 {
            sigma / denominator
        } else {
            0.0
        }
    }

    /// An upper bound of [`Damping::gain`] over all `sigma > 0`: how far (in joint space) one unit of
    /// task error can move the joints along one singular direction. Infinite when undamped.
    ///
    /// For `Constant(l)`, `sigma / (sigma^2 + l^2) <= 1 / (2 l)`. For `Continuous { max: m, region: r }`
    /// the gain is `1 / sigma <= 1 / r` above the region and `sigma / (m^2 + sigma^2 (1 - m^2 / r^2))`
    /// below it, which is at most `1 / (2 m sqrt(1 - m^2 / r^2))` when `m < r / sqrt(2)` and otherwise
    /// increases up to `1 / r` at the region's edge.
    pub fn max_gain(&self) -> f64 {
        match *self {
            Damping::Continuous { max, region } => {
                let (m, r) = (max.abs(), region);
                let damped = r > 0.0 && m != 0.0;
                if !damped {
                    f64::INFINITY
                } else if m < r * std::f64::consts::FRAC_1_SQRT_2 {
                    1.0 / (2.0 * m * (1.0 - (m / r) * (m / r)).sqrt())
                } else {
                    1.0 / r
                }
            }
            Damping::Constant(lambda) => {
                if lambda == 0.0 {
                    f64::INFINITY
                } else {
                    1.0 / (2.0 * lambda.abs())
                }
            }
        }
    }
}

/// Parameters of one prioritized step.
///
/// ```
/// use primo::solver::priority::{Damping, StepParams};
///
/// let params = StepParams::default();
/// assert_eq!(params.damping, Damping::Continuous { max: 0.05, region: 0.05 });
/// assert_eq!(params.rank_abs, 1e-6);
/// assert_eq!(params.rank_rel, 1e-7);
/// // The default damping never turns one unit of task error into more than 20 units of joint motion.
/// assert!((params.damping.max_gain() - 20.0).abs() < 1e-12);
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepParams {
    /// Damping of each level's solution. The default, `Continuous { max: 0.05, region: 0.05 }`, leaves
    /// directions that move a task by more than 5 cm per radian undamped and, with `max = region`,
    /// makes the gain `sigma / region^2` below the region: it falls linearly to zero at a
    /// singularity, meets `1 / sigma` continuously at the edge, and never exceeds `1 / region`
    /// (20 rad per metre of error; with errors norm-clamped to a few centimetres, a fraction of a
    /// radian per iteration).
    pub damping: Damping,
    /// Singular values below `max(rank_abs, rank_rel * sigma_max)` of a level count as zero in its
    /// projector: such a direction is left to the lower levels. Default `1e-6`: a direction that moves
    /// a task by less than a micrometre per radian is not controllable in practice, and it is far
    /// above the rounding noise of a restricted Jacobian (about `n * eps * |J|`).
    pub rank_abs: f64,
    /// Relative part of the rank threshold. Default `1e-7`: the singular values come from
    /// `|Jt^T u_k|`, whose noise for a direction that is really null is about `eps * kappa^2 *
    /// sigma_max`; `1e-7` stays above it for conditions up to about `10^4` and only matters for
    /// heavily weighted levels, where `sigma_max` is large.
    pub rank_rel: f64,
}

impl Default for StepParams {
    fn default() -> Self {
        StepParams { damping: Damping::Continuous { max: 0.05, region: 0.05 }, rank_abs: 1e-6, rank_rel: 1e-7 }
    }
}

/// What a step did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[must_use]
pub struct StepInfo {
    /// Solves of the hierarchy: 1 when no limit bound (or a null-space clamp settled the first
    /// pass's violations), one more per round of clamping (each from the first level it changes).
    pub passes: usize,
    /// Degrees of freedom clamped on a limit in the final pass.
    pub clamped: usize,
    /// Dofs clamped by a motion in the null space of every level instead of another pass (see the
    /// module docs, "Joint limits").
    pub clamped_in_null_space: usize,
    /// False when the input (or the computed step) was not finite; the step is then zero and
    /// `q_out = q`, so the caller keeps its last posture.
    pub finite: bool,
}

/// Bound, in units of the relative rounding of a row of `Jt`, on how far from orthogonal to the
/// previous levels' basis a new basis vector may be before it is orthogonalised against that basis.
///
/// One projection pass leaves a row of `Jt` with components along the basis of about `eps` times its
/// norm before the pass, so a row that lost most of its norm is relatively less orthogonal; a row
/// left with less than `1 / REORTHOGONALIZE_ABOVE` of its norm is projected a second time. A new
/// basis vector is a combination `sum_i a_i Jt_i / nu` of the rows, and its components along the old
/// basis can grow like `sum_i |a_i| e_i / nu` (`e_i` the rows' error bounds): about a condition
/// number, `|Jt|_F / sigma_k`. The solver carries that factor through its Gram-Schmidt coefficients
/// and, above this bound, spends a pass against the whole basis (`2 r n` multiply-adds) on the
/// vector. The bound trades accuracy for work: it must stay small enough that the loss of
/// orthogonality remains within a few hundred ulps, well inside the `|P^2 - P| <= 1e-12` that the
/// projector tests demand, and large enough that the eigen path's small-singular-value directions
/// (common on the clarinet set) rarely pay for a full pass. The figures behind 256 are in
/// `docs/solver.md`.
pub const REORTHOGONALIZE_ABOVE: f64 = 256.0;

/// Rounding noise of a restricted Jacobian, relative to `n * |J S|_F`: singular values at or below it
/// carry no information and are left out of the damped solution too (with damping on they would
/// otherwise be inverted as `sigma / lambda^2`, a pure-noise contribution). The jump this makes is
/// below `noise / lambda^2`, around `1e-10` for the default damping.
const NOISE: f64 = f64::EPSILON;

/// Largest condition number `sigma_max / sigma_min` (bounded through `sqrt(trace G) >= sigma_max`) of a
/// level solved on the Cholesky path. That path solves with the Gram matrix, whose condition is the
/// square, so its relative error grows like `eps * kappa^2` (about 2e-12 here); the eigen path's
/// grows only like `eps * kappa` and takes the worse-conditioned levels. With the default damping
/// and Jacobian entries below a metre, the damping region is the stricter bound anyway.
const CHOLESKY_MAX_CONDITION: f64 = 100.0;

/// A singular direction of an eigen-path level whose singular value is within this factor of the
/// level's largest is taken as orthogonal to the level's earlier directions (see
/// `PrioritySolver::solve_level_eigen`).
const LEVEL_ORTHOGONAL_WITHIN: f64 = 4.0;

/// Largest level (in rows) whose on-request smallest singular value is computed in a stack buffer;
/// larger levels allocate for that report.
const STACK_GRAM: usize = 24;

/// The orthonormal basis `Q` of the row space of the restricted Jacobians solved so far (rows of
/// length `n`), with its Gram-Schmidt scratch.
#[derive(Debug, Clone, Default)]
struct Basis {
    /// Length of a row: the degrees of freedom of the current step.
    n: usize,
    /// `len` rows of length `n` (capacity `n x n`).
    rows: Vec<f64>,
    len: usize,
    /// Error-growth factor of each row added by the current level, indexed from the level's first
    /// row (see [`REORTHOGONALIZE_ABOVE`]).
    growth: Vec<f64>,
    coeffs: Vec<f64>,
    second: Vec<f64>,
}

impl Basis {
    /// Sizes the scratch for steps of `n` dofs and levels of up to `max_rows` rows.
    fn reserve(&mut self, n: usize, max_rows: usize) {
        self.n = n;
        grow(&mut self.rows, n * n, 0.0);
        grow(&mut self.coeffs, 2 * n, 0.0);
        grow(&mut self.second, n, 0.0);
        grow(&mut self.growth, max_rows.min(n), 0.0);
    }

    /// `v -= Q^T Q v`, one pass.
    fn project_out(&mut self, v: &mut [f64]) {
        linalg::project_out(v, &self.rows, self.len, &mut self.coeffs);
    }

    /// Appends `source * scale` as a new unit row, after orthogonalising it against the rows added
    /// since `level_start` (and against the whole basis when its error bound says so). `source_error`
    /// bounds the components of `source * scale` along the rows before `level_start`, in units of the
    /// relative rounding of a row of `Jt`. The vector is dropped when less than `min_fraction` of its
    /// norm survives. Returns whether it was appended. `Orthogonality::Known` skips the pass against
    /// the level's rows, for a vector that is orthogonal to them to working precision by
    /// construction. `level_coefficients` (at least as many entries as rows added since
    /// `level_start`), when given, receives the components of `source * scale` along those rows that
    /// the orthogonalisation removed, so that `source * scale = sum_j c_j q_j + norm q_new` to
    /// rounding (a row of the level's triangular factor). Returns that norm when the vector was
    /// appended.
    #[allow(clippy::too_many_arguments)]
    fn append(
        &mut self,
        level_start: usize,
        source: &[f64],
        scale: f64,
        source_error: f64,
        min_fraction: f64,
        to_level: Orthogonality,
        mut level_coefficients: Option<&mut [f64]>,
    ) -> Option<f64> {
        let n = self.n;
        if self.len >= n {
            return None;
        }
        let (done, rest) = self.rows.split_at_mut(self.len * n);
        let v = &mut rest[..n];
        for (vi, si) in v.iter_mut().zip(source) {
            *vi = si * scale;
        }
        let level_rows = &done[level_start * n..];
        let added = self.len - level_start;
        let mut error = source_error;
        let (initial, mut remaining) = if to_level == Orthogonality::Unknown && added > 0 {
            // One pass against the level's rows leaves components along them of about `eps`
            // times the vector's norm before it, which then counts in the error bound like the
            // rows' own rounding; a second pass is taken only on heavy cancellation.
            let (before, after, again) = linalg::orthogonalize(
                v,
                level_rows,
                added,
                1.0 / REORTHOGONALIZE_ABOVE,
                &mut self.coeffs,
                &mut self.second,
            );
            for (c, g) in self.coeffs[..added].iter().zip(&self.growth[..added]) {
                error += c.abs() * g;
            }
            error += if again { after } else { before };
            if let Some(out) = level_coefficients.as_deref_mut() {
                out[..added].copy_from_slice(&self.coeffs[..added]);
            }
            (before, after)
        } else {
            if let Some(out) = level_coefficients.as_deref_mut() {
                out[..added].fill(0.0);
            }
            let norm = linalg::norm(v);
            (norm, norm)
        };
        let mut growth = error / remaining;
        // NaN growth (a vector that vanished) counts as untrusted too.
        let trusted = growth <= REORTHOGONALIZE_ABOVE;
        if !trusted {
            (_, remaining, _) = linalg::orthogonalize(
                v,
                done,
                self.len,
                std::f64::consts::FRAC_1_SQRT_2,
                &mut self.coeffs,
                &mut self.second,
            );
            if let Some(out) = level_coefficients {
                for (o, c) in out[..added].iter_mut().zip(&self.coeffs[level_start..self.len]) {
                    *o += c;
                }
            }
            growth = 1.0;
        }
        if !(remaining > min_fraction * initial && remaining > 0.0) {
            return None;
        }
        linalg::scale(1.0 / remaining, v);
        self.growth[added] = growth;
        self.len += 1;
        Some(remaining)
    }
}

/// What is known of a new basis vector's orthogonality to the level's earlier ones.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Orthogonality {
    /// Orthogonalise it (Gram-Schmidt).
    Unknown,
    /// Orthogonal to working precision by construction.
    Known,
}

/// Most dofs [`PrioritySolver::clamp_in_null_space`] clamps at once; more go to a full pass.
const ARRIVAL_MAX: usize = 8;
/// Smallest eigenvalue of `E^T P_N E` (each clamped dof's freedom left by the levels, 1 for a dof
/// that no level uses) at which a clamp is solved in the null space.
const ARRIVAL_FREEDOM: f64 = 1.0 / 16.0;

/// Clamps every dof `j` with `candidates[j]`, not clamped yet, that `q + step` takes past a limit:
/// marks it clamped at that limit and appends it to `set`; returns how many. A NaN limit never
/// binds.
#[allow(clippy::too_many_arguments)]
fn clamp_past_limits(
    q: &[f64],
    lo: &[f64],
    hi: &[f64],
    step: &[f64],
    candidates: &[bool],
    clamped: &mut [bool],
    clamp_value: &mut [f64],
    set: &mut Vec<usize>,
) -> usize {
    let mut added = 0;
    for (j, (&candidate, &dq)) in candidates.iter().zip(step).enumerate() {
        if !candidate || clamped[j] {
            continue;
        }
        let value = q[j] + dq;
        let limit = if value < lo[j] {
            lo[j]
        } else if value > hi[j] {
            hi[j]
        } else {
            continue;
        };
        clamped[j] = true;
        clamp_value[j] = limit;
        set.push(j);
        added += 1;
    }
    added
}

/// For a level solved on the Cholesky path, whose Gram matrix `gram` (`m x m`) is kept, a lower
/// bound of its smallest singular value sharper than the shift `tau` that the path proved:
/// `sigma_min^2 = 1 / |G^-1|_2 >= 1 / trace(G^-1)`, from a factorisation of `G` (`O(m^3)`, in
/// scratch of at least `m^2` and `m` entries). `-inf` when `G` does not factorise.
fn cholesky_level_floor(gram: &[f64], m: usize, factor: &mut [f64], scratch: &mut [f64]) -> f64 {
    let factor = &mut factor[..m * m];
    if !linalg::cholesky(gram, m, 0.0, factor) {
        return f64::NEG_INFINITY;
    }
    let unit = &mut scratch[..m];
    let mut trace = 0.0;
    for k in 0..m {
        unit.fill(0.0);
        unit[k] = 1.0;
        linalg::cholesky_solve(factor, m, unit);
        trace += unit[k];
    }
    if trace > 0.0 {
        1.0 / trace.sqrt()
    } else {
        f64::NEG_INFINITY
    }
}

/// Grows `v` to at least `len` entries (never shrinks, never reallocates once large enough).
fn grow<T: Clone>(v: &mut Vec<T>, len: usize, value: T) {
    if v.len() < len {
        v.resize(len, value);
    }
}

/// The prioritized solver. It owns scratch memory only: it can be dropped and rebuilt at any time,
/// and after the largest stack has been seen once, [`PrioritySolver::step`] does not allocate.
#[derive(Debug, Clone, Default)]
pub struct PrioritySolver {
    /// Degrees of freedom of the last step.
    n: usize,
    /// Levels solved by the last step (0 before any step or after a non-finite one).
    solved_levels: usize,
    /// `free[j]`: movable and not clamped (the diagonal of `S`).
    free: Vec<bool>,
    /// `1.0` for a free dof, else `0.0`: multiplies a Jacobian row to zero its non-free columns.
    free_mask: Vec<f64>,
    /// Free dofs of the current pass: `free_count - basis.len` bounds a level's rank.
    free_count: usize,
    clamped: Vec<bool>,
    /// The limit a clamped dof sits at.
    clamp_value: Vec<f64>,
    /// The step of the current pass, including the fixed motion of the clamped dofs.
    dq: Vec<f64>,
    basis: Basis,
    /// Basis rows after each level: `P_i = S - sum_{k < basis_end[i]} q_k q_k^T`.
    basis_end: Vec<usize>,
    /// The step after each level of the last pass (`levels x n`), where a clamping pass resumes.
    dq_after_level: Vec<f64>,
    rank: Vec<usize>,
    /// Rows of each level.
    level_rows: Vec<usize>,
    /// Smallest singular value per level; NaN for a level solved on the Cholesky path (then computed
    /// on request from `level_gram`).
    sigma_min: Vec<f64>,
    /// The Gram matrix of each level (kept for the Cholesky-path levels), `sum m_i^2`.
    level_gram: Vec<f64>,
    /// Offset of each level's block in `level_gram` (`levels + 1`).
    gram_offset: Vec<usize>,
    /// The current level's restricted Jacobian `Jt` (`m x n`).
    restricted_jacobian: Vec<f64>,
    /// Bound on the components of each row of `Jt` along the previous levels' basis, in units of
    /// the rounding of one pass (`m`): the row's norm before its last projection pass.
    row_error: Vec<f64>,
    /// `Jt Jt^T` (`m x m`), destroyed by the eigen-solver.
    gram: Vec<f64>,
    /// Cholesky factor (`m x m`).
    factor: Vec<f64>,
    /// Eigenvectors `u_k` of the Gram matrix as rows (`m x m`).
    eigenvectors: Vec<f64>,
    eigenvalues: Vec<f64>,
    /// Singular directions `w_k = Jt^T u_k` as rows (`m x n`).
    directions: Vec<f64>,
    sigma: Vec<f64>,
    /// Compensated task `dx_hat` (`m`).
    compensated: Vec<f64>,
    /// Solution of the Cholesky system (`m`).
    solution: Vec<f64>,
    /// The projected posture term (`n`).
    posture: Vec<f64>,
    /// For a level with more rows than its rank can reach (see `solve_level_normal`): the columns
    /// of `Jt` that are not identically zero (`n`), those columns as rows (`n x max_rows`),
    /// `Jt^T Jt` on them (`n x n`, destroyed by the eigen-solver), its eigenvectors as rows
    /// (`n x n`) and eigenvalues (`n`), and one eigenvector spread back over all `n` dofs.
    active_columns: Vec<usize>,
    columns: Vec<f64>,
    normal: Vec<f64>,
    normal_vectors: Vec<f64>,
    normal_values: Vec<f64>,
    spread: Vec<f64>,
    /// `Jt^T dx_hat` on the active columns (`n`).
    gradient: Vec<f64>,
    /// A row's Gram-Schmidt coefficients against its level's earlier basis vectors (`max_rows`).
    gs_coefficients: Vec<f64>,
    /// A left singular vector `Jt v / sigma` (`m`).
    left: Vec<f64>,
    /// Per level: a lower bound of its smallest singular value above the noise (the Cholesky path's
    /// shift `tau`, or the smallest informative value of the eigen and normal paths; infinite for a
    /// level without rows) and its rank threshold, for the damping gate of
    /// [`PrioritySolver::clamp_in_null_space`].
    sigma_floor: Vec<f64>,
    level_threshold: Vec<f64>,
    /// Scratch of a clamp solved in the null space (see [`PrioritySolver::clamp_in_null_space`]).
    arrival: Arrival,
}

/// Scratch of [`PrioritySolver::clamp_in_null_space`], sized on first use.
#[derive(Debug, Clone, Default)]
struct Arrival {
    /// The dofs clamped this pass, then those the null-space motion would take past a limit.
    set: Vec<usize>,
    /// `P_N e_k` for each dof of `set` (`ARRIVAL_MAX x n`).
    columns: Vec<f64>,
    /// `E^T P_N E`, its factor, and the right side (`ARRIVAL_MAX^2`, `ARRIVAL_MAX^2`, `ARRIVAL_MAX`).
    normal: Vec<f64>,
    factor: Vec<f64>,
    right_side: Vec<f64>,
    candidate: Vec<f64>,
}

impl PrioritySolver {
    /// An empty solver; its scratch grows on the first step.
    pub fn new() -> Self {
        Self::default()
    }

    /// Grows the scratch buffers for `stack` (only ever grows, with `Vec::resize`).
    fn reserve(&mut self, stack: &TaskStack) {
        let n = stack.n();
        let levels = stack.levels().len();
        let max_rows = stack.levels().iter().map(|l| l.row_count).max().unwrap_or(0);
        let gram_total: usize = stack.levels().iter().map(|l| l.row_count * l.row_count).sum();
        grow(&mut self.free, n, false);
        grow(&mut self.free_mask, n, 0.0);
        grow(&mut self.clamped, n, false);
        grow(&mut self.clamp_value, n, 0.0);
        grow(&mut self.dq, n, 0.0);
        grow(&mut self.posture, n, 0.0);
        self.basis.reserve(n, max_rows);
        grow(&mut self.basis_end, levels, 0);
        grow(&mut self.dq_after_level, levels * n, 0.0);
        grow(&mut self.rank, levels, 0);
        grow(&mut self.level_rows, levels, 0);
        grow(&mut self.sigma_min, levels, 0.0);
        grow(&mut self.level_gram, gram_total, 0.0);
        grow(&mut self.gram_offset, levels + 1, 0);
        grow(&mut self.restricted_jacobian, max_rows * n, 0.0);
        grow(&mut self.directions, max_rows * n, 0.0);
        grow(&mut self.row_error, max_rows, 0.0);
        grow(&mut self.gram, max_rows * max_rows, 0.0);
        grow(&mut self.factor, max_rows * max_rows, 0.0);
        grow(&mut self.eigenvectors, max_rows * max_rows, 0.0);
        grow(&mut self.eigenvalues, max_rows, 0.0);
        grow(&mut self.sigma, max_rows, 0.0);
        grow(&mut self.compensated, max_rows, 0.0);
        grow(&mut self.solution, max_rows, 0.0);
        grow(&mut self.gs_coefficients, max_rows, 0.0);
        grow(&mut self.arrival.columns, ARRIVAL_MAX * n, 0.0);
        grow(&mut self.arrival.normal, ARRIVAL_MAX * ARRIVAL_MAX, 0.0);
        grow(&mut self.arrival.factor, ARRIVAL_MAX * ARRIVAL_MAX, 0.0);
        grow(&mut self.arrival.right_side, ARRIVAL_MAX, 0.0);
        grow(&mut self.arrival.candidate, n, 0.0);
        // A pass clamps at most n dofs, and the null-space motion at most n more.
        self.arrival.set.clear();
        self.arrival.set.reserve(2 * n);
        grow(&mut self.sigma_floor, levels, 0.0);
        grow(&mut self.level_threshold, levels, 0.0);
        // The normal-matrix path takes levels with fewer active columns than rows.
        let active_max = n.min(max_rows);
        self.active_columns.clear();
        self.active_columns.reserve(n);
        grow(&mut self.columns, active_max * max_rows, 0.0);
        grow(&mut self.normal, active_max * active_max, 0.0);
        grow(&mut self.normal_vectors, active_max * active_max, 0.0);
        grow(&mut self.normal_values, active_max, 0.0);
        grow(&mut self.gradient, active_max, 0.0);
        grow(&mut self.spread, n, 0.0);
        grow(&mut self.left, max_rows, 0.0);
    }

    /// One linearised step.
    ///
    /// - `stack`: the levels, highest priority first (rows already weighted by `sqrt(weight)`, errors
    ///   already norm-clamped).
    /// - `q`: current values; `lo`, `hi`: limits (may be infinite; a NaN limit never binds).
    /// - `movable[j] == false`: dof `j` is outside the solve scope and does not move (`dq_j = 0.0`).
    /// - `posture_dq`: the desired joint step of the posture attraction (already gain-scaled),
    ///   applied in the null space of every level; ignored on clamped and immovable dofs.
    ///
    /// Writes the step to `dq_out` and the new values to `q_out`. A clamped dof gets `q_out` exactly
    /// at its limit (and `dq_out = limit - q`); every movable dof ends in `[lo, hi]` (when `lo <= hi`;
    /// an inverted pair clamps to `lo`), so every `q_out` is inside its limits when `q` was. A dof
    /// resting exactly on a limit starts free like every other (see the module docs, "Joint limits").
    /// Non-finite `q`, Jacobian, error or posture (or a step that overflows) gives `dq = 0`,
    /// `q_out = q` and `finite: false`.
    ///
    /// # Panics
    /// When a slice is shorter than `stack.n()`.
    #[allow(clippy::too_many_arguments)]
    pub fn step(
        &mut self,
        stack: &TaskStack,
        q: &[f64],
        lo: &[f64],
        hi: &[f64],
        movable: &[bool],
        posture_dq: Option<&[f64]>,
        params: &StepParams,
        dq_out: &mut [f64],
        q_out: &mut [f64],
    ) -> StepInfo {
        let n = stack.n();
        assert!(
            q.len() >= n
                && lo.len() >= n
                && hi.len() >= n
                && movable.len() >= n
                && dq_out.len() >= n
                && q_out.len() >= n,
            "PrioritySolver::step: every joint slice needs at least n = {n} entries"
        );
        if let Some(p) = posture_dq {
            assert!(p.len() >= n, "PrioritySolver::step: posture_dq needs at least n = {n} entries");
        }
        let (q, lo, hi, movable) = (&q[..n], &lo[..n], &hi[..n], &movable[..n]);
        let (dq_out, q_out) = (&mut dq_out[..n], &mut q_out[..n]);
        let posture_dq = posture_dq.map(|p| &p[..n]);
        self.reserve(stack);
        self.n = n;

        let finite_input = linalg::all_finite(q)
            && linalg::all_finite(stack.jacobian())
            && linalg::all_finite(stack.error())
            && posture_dq.is_none_or(linalg::all_finite);
        if !finite_input {
            return self.reject(q, dq_out, q_out);
        }

        // Every dof starts free, as in Baerlocher & Boulic: the step is then a function of the
        // levels and the limits alone, continuous in `q` wherever the free pass respects the limits
        // (a start that held the dofs resting on a limit made it depend on whether `q` sat exactly
        // there).
        self.clamped[..n].fill(false);
        // The null-space clamp gives the next pass's answer when no level is damped, before or after
        // the clamp; constant damping, the classical baseline, damps every direction, so it keeps
        // Baerlocher & Boulic's passes, and continuous damping is checked level by level.
        let shortcuts = match params.damping {
            Damping::Continuous { .. } => true,
            Damping::Constant(lambda) => lambda == 0.0,
        };
        let mut passes = 0;
        let mut clamped_in_null_space = 0;
        let mut resume = 0;
        loop {
            passes += 1;
            self.solve_pass(stack, q, movable, posture_dq, params, resume);
            if !self.dq[..n].iter().all(|v| v.is_finite()) {
                return self.reject(q, dq_out, q_out);
            }
            self.arrival.set.clear();
            let violations = clamp_past_limits(
                q,
                lo,
                hi,
                &self.dq[..n],
                &self.free[..n],
                &mut self.clamped,
                &mut self.clamp_value,
                &mut self.arrival.set,
            );
            if violations == 0 {
                break;
            }
            if shortcuts && self.clamp_in_null_space(stack, q, lo, hi, movable, params) {
                clamped_in_null_space += self.arrival.set.len();
                break;
            }
            // The next pass starts at the first level that moves a dof clamped just now: the
            // levels above it do not change (see `solve_pass`).
            resume = stack
                .levels()
                .iter()
                .enumerate()
                .position(|(level, _)| {
                    stack
                        .level_jacobian(level)
                        .chunks_exact(n)
                        .any(|row| self.arrival.set.iter().any(|&j| row[j] != 0.0))
                })
                .unwrap_or(stack.levels().len());
            // Every round clamps at least one more of the n dofs, so this ends within n + 1 passes.
        }
        let clamped_count = self.clamped[..n].iter().filter(|&&c| c).count();

        for j in 0..n {
            if self.clamped[j] {
                q_out[j] = self.clamp_value[j];
                dq_out[j] = self.clamp_value[j] - q[j];
            } else if movable[j] {
                dq_out[j] = self.dq[j];
                q_out[j] = q[j] + self.dq[j];
            } else {
                dq_out[j] = 0.0;
                q_out[j] = q[j];
            }
        }
        StepInfo { passes, clamped: clamped_count, clamped_in_null_space, finite: true }
    }

    /// The answer to non-finite input or output: no motion.
    fn reject(&mut self, q: &[f64], dq_out: &mut [f64], q_out: &mut [f64]) -> StepInfo {
        self.solved_levels = 0;
        dq_out.fill(0.0);
        q_out.copy_from_slice(q);
        StepInfo { passes: 0, clamped: 0, clamped_in_null_space: 0, finite: false }
    }

    /// One solve of the whole hierarchy with the current clamped set; leaves the step in `self.dq`.
    ///
    /// `resume > 0` keeps the previous pass's levels `0..resume` (their basis, step and reports)
    /// and solves from level `resume` on: the caller guarantees that no level above it has a
    /// nonzero entry in the columns of the dofs clamped since that pass. Those levels' restricted
    /// Jacobians are then zero in those columns (by induction, so is their basis), so their
    /// masked rows, restricted Jacobians, solutions and basis vectors are what a full pass would
    /// compute, and their step is zero on the newly clamped dofs, which only take their clamped
    /// motion.
    #[allow(clippy::too_many_arguments)]
    fn solve_pass(
        &mut self,
        stack: &TaskStack,
        q: &[f64],
        movable: &[bool],
        posture_dq: Option<&[f64]>,
        params: &StepParams,
        resume: usize,
    ) {
        let n = stack.n();
        if resume == 0 {
            self.basis.len = 0;
            self.gram_offset[0] = 0;
        } else {
            self.dq[..n].copy_from_slice(&self.dq_after_level[(resume - 1) * n..resume * n]);
            self.basis.len = self.basis_end[resume - 1];
        }
        for j in 0..n {
            let free = movable[j] && !self.clamped[j];
            self.free[j] = free;
            self.free_mask[j] = if free { 1.0 } else { 0.0 };
            if resume == 0 || self.clamped[j] {
                self.dq[j] = if self.clamped[j] { self.clamp_value[j] - q[j] } else { 0.0 };
            }
        }
        self.free_count = self.free[..n].iter().filter(|&&f| f).count();

        for (level, rows) in stack.levels().iter().enumerate().skip(resume) {
            let m = rows.row_count;
            self.gram_offset[level + 1] = self.gram_offset[level] + m * m;
            let (rank, sigma_min) = if m == 0 || n == 0 {
                self.sigma_floor[level] = f64::INFINITY;
                self.level_threshold[level] = 0.0;
                (0, f64::INFINITY)
            } else {
                self.solve_level(level, stack.level_jacobian(level), stack.level_error(level), m, n, params)
            };
            self.rank[level] = rank;
            self.level_rows[level] = m;
            self.sigma_min[level] = sigma_min;
            self.basis_end[level] = self.basis.len;
            self.dq_after_level[level * n..(level + 1) * n].copy_from_slice(&self.dq[..n]);
        }
        self.solved_levels = stack.levels().len();

        if let Some(target) = posture_dq {
            let posture = &mut self.posture[..n];
            for ((p, t), mask) in posture.iter_mut().zip(target).zip(&self.free_mask[..n]) {
                *p = t * mask;
            }
            self.basis.project_out(posture);
            linalg::axpy(1.0, posture, &mut self.dq[..n]);
        }
    }

    /// Solves one level of `m > 0` rows into `self.dq` and extends the basis; returns the level's
    /// rank and its smallest singular value (NaN: left to [`PrioritySolver::level_sigma_min`]), and
    /// records its `sigma_floor` and `level_threshold`.
    fn solve_level(
        &mut self,
        level: usize,
        jacobian: &[f64],
        error: &[f64],
        m: usize,
        n: usize,
        params: &StepParams,
    ) -> (usize, f64) {
        // What is left to do after the levels above (and the clamped dofs) moved: dx - J dq.
        let compensated = &mut self.compensated[..m];
        linalg::mat_vec(jacobian, n, &self.dq[..n], compensated);
        for (c, e) in compensated.iter_mut().zip(error) {
            *c = e - *c;
        }

        // Jt = J S - (J S Q^T) Q. Every row gets one pass against the basis (two rows at a time),
        // which leaves components along it of the order of `eps` times the row's norm before the
        // pass; that norm is the row's error bound, which the basis vectors made from the row carry
        // (see [`REORTHOGONALIZE_ABOVE`]). A row that lost more than all but `1 / 32` of its norm gets
        // a second pass, so no row's components along the basis exceed 32 units of its own rounding.
        let restricted = &mut self.restricted_jacobian[..m * n];
        let mask = &self.free_mask[..n];
        let mut masked_norm_squared = 0.0;
        for ((row, source), row_error) in
            restricted.chunks_exact_mut(n).zip(jacobian.chunks_exact(n)).zip(self.row_error[..m].iter_mut())
        {
            for ((d, s), w) in row.iter_mut().zip(source).zip(mask) {
                *d = s * w;
            }
            let before = linalg::dot(row, row);
            masked_norm_squared += before;
            *row_error = before.sqrt();
        }
        let basis = &mut self.basis;
        if basis.len > 0 {
            linalg::project_rows_out(restricted, n, &basis.rows, basis.len, &mut basis.coeffs);
            for (row, row_error) in restricted.chunks_exact_mut(n).zip(self.row_error[..m].iter_mut()) {
                let (after, again) = linalg::reproject_if_cancelled(
                    row,
                    *row_error,
                    1.0 / REORTHOGONALIZE_ABOVE,
                    &basis.rows,
                    basis.len,
                    &mut basis.second,
                );
                if again {
                    *row_error = after;
                }
            }
        }
        let noise = NOISE * n as f64 * masked_norm_squared.sqrt();

        // Jt = J P_(i-1) has rank at most `reachable`, the rank of P_(i-1). A level with more rows
        // has a singular m x m Gram matrix, whose shifted Cholesky factorisation can only fail: it
        // is solved on its n x n normal matrix when fewer columns than rows are nonzero, else by the
        // eigen path directly.
        let reachable = self.free_count.saturating_sub(self.basis.len);
        let overdetermined = m > reachable;
        if overdetermined {
            self.active_columns.clear();
            self.active_columns.extend((0..n).filter(|&c| restricted.chunks_exact(n).any(|row| row[c] != 0.0)));
            if self.active_columns.len() < m {
                let (rank, floor, threshold) = self.solve_level_normal(m, n, params, noise);
                self.sigma_floor[level] = floor;
                self.level_threshold[level] = threshold;
                // Rank below m: the level's smallest singular value is 0.
                return (rank, 0.0);
            }
        }

        let restricted = &self.restricted_jacobian[..m * n];
        let gram = &mut self.gram[..m * m];
        linalg::gram(restricted, m, n, gram);
        // sigma_max^2 <= trace(G), so this bounds the rank threshold from above.
        let trace: f64 = (0..m).map(|i| gram[i * m + i]).sum();
        let threshold_bound = params.rank_abs.max(params.rank_rel * trace.sqrt());
        let (damped_below, constant_lambda_squared) = match params.damping {
            Damping::Continuous { max, region } => (if max != 0.0 && region > 0.0 { region } else { 0.0 }, 0.0),
            Damping::Constant(lambda) => (0.0, lambda * lambda),
        };
        let tau = damped_below.max(threshold_bound).max(noise).max(trace.sqrt() / CHOLESKY_MAX_CONDITION);
        let factor = &mut self.factor[..m * m];
        // G - tau^2 I positive definite: every singular value is above tau (then G + lambda^2 I is
        // positive definite too).
        // A row shorter than tau already puts a singular value below it (sigma_min^2 <= G_ii): such a
        // level, typically one that asks for more than the freedom left to it, skips the
        // factorisation that could only fail (at or before that row's pivot).
        let short_row = (0..m).any(|i| gram[i * m + i] <= tau * tau);
        let cholesky_path = !overdetermined && !short_row && linalg::cholesky(gram, m, -(tau * tau), factor);
        if cholesky_path {
            self.level_gram[self.gram_offset[level]..self.gram_offset[level + 1]].copy_from_slice(gram);
            // Every singular value exceeds tau, which bounds the rank threshold from above.
            self.sigma_floor[level] = tau;
            self.level_threshold[level] = threshold_bound;
            (self.solve_level_cholesky(m, n, constant_lambda_squared), f64::NAN)
        } else {
            let (rank, sigma_min, floor, threshold) = self.solve_level_eigen(m, n, params, noise);
            self.sigma_floor[level] = floor;
            self.level_threshold[level] = threshold;
            (rank, sigma_min)
        }
    }

    /// After a pass that clamped the dofs of `self.arrival.set`: stops them at their limits by a
    /// motion in the null space `N` of every level instead of another pass, when `N` can absorb it
    /// and no level is damped before or after the clamp; returns whether it did (else the clamped
    /// set is as the pass left it and the loop solves the hierarchy again).
    ///
    /// The pass's step `x` is the optimum of every level nearest to the posture target (or of least
    /// norm), and every optimum is `x + v` with `v` in `N`. Holding the set `E` at its limits (motion
    /// `delta` left to make on them) keeps the levels' optima whenever some `v` in `N` has
    /// `E^T v = delta`, and the hierarchy's answer with `E` clamped is then the nearest such optimum:
    /// `v = P_N E beta` with `(E^T P_N E) beta = delta` (`x - target` is orthogonal to `N`). That
    /// is the next pass's result when the levels are solved without damping, for `2 r n`
    /// multiply-adds per clamped dof (`P_N e_k = e_k - Q^T Q e_k`). It is used only while
    /// `E^T P_N E` keeps its eigenvalues above [`ARRIVAL_FREEDOM`] (the null space moves each clamped
    /// dof at least that well, so `|v|` stays within a few `|delta|`); a dof that the levels hold
    /// more firmly goes to the full pass. When `v` takes other dofs past a limit, they join `E`.
    /// [`Self::clamp_leaves_levels_undamped`] must also prove that neither the damping nor the rank
    /// threshold acts on a level of either hierarchy: a damped level's answer is not an optimum of
    /// that level, and a direction that the clamp takes below the threshold changes the optima, so
    /// the argument above holds for neither.
    fn clamp_in_null_space(
        &mut self,
        stack: &TaskStack,
        q: &[f64],
        lo: &[f64],
        hi: &[f64],
        movable: &[bool],
        params: &StepParams,
    ) -> bool {
        let n = self.n;
        let arrivals = self.arrival.set.len();
        let basis = &self.basis.rows[..self.basis.len * n];
        let mut computed = 0;
        let mut accepted = loop {
            let count = self.arrival.set.len();
            if count > ARRIVAL_MAX {
                break false;
            }
            let arrival = &mut self.arrival;
            for (a, &k) in arrival.set.iter().enumerate().skip(computed) {
                let column = &mut arrival.columns[a * n..(a + 1) * n];
                column.fill(0.0);
                // P_N e_k; every dof of the set was free in the pass.
                column[k] = 1.0;
                for v in basis.chunks_exact(n) {
                    linalg::axpy(-v[k], v, column);
                }
            }
            computed = count;
            let normal = &mut arrival.normal[..count * count];
            let right_side = &mut arrival.right_side[..count];
            for (a, &ka) in arrival.set.iter().enumerate() {
                right_side[a] = (self.clamp_value[ka] - q[ka]) - self.dq[ka];
                for b in 0..count {
                    normal[a * count + b] = arrival.columns[b * n + ka];
                }
            }
            let factor = &mut arrival.factor[..count * count];
            if !linalg::cholesky(normal, count, -ARRIVAL_FREEDOM, factor) {
                break false;
            }
            linalg::cholesky(normal, count, 0.0, factor);
            linalg::cholesky_solve(factor, count, right_side);
            let candidate = &mut arrival.candidate[..n];
            candidate.copy_from_slice(&self.dq[..n]);
            for (column, &beta) in arrival.columns.chunks_exact(n).zip(right_side.iter()) {
                linalg::axpy(beta, column, candidate);
            }
            let more = clamp_past_limits(
                q,
                lo,
                hi,
                candidate,
                movable,
                &mut self.clamped,
                &mut self.clamp_value,
                &mut arrival.set,
            );
            if more == 0 {
                break candidate.iter().all(|v| v.is_finite());
            }
        };
        accepted = accepted && self.clamp_leaves_levels_undamped(stack, params);
        if accepted {
            self.dq[..n].copy_from_slice(&self.arrival.candidate[..n]);
        } else {
            // Back to the pass's own clamps.
            for &j in &self.arrival.set[arrivals..] {
                self.clamped[j] = false;
            }
            self.arrival.set.truncate(arrivals);
        }
        accepted
    }

    /// Whether clamping the set `E` (`self.arrival.set`, dofs free in the last pass) provably leaves
    /// every level's informative singular values above the damping region and the rank threshold,
    /// as they must be in the pass too. Overwrites `self.arrival.columns`.
    ///
    /// With `E` clamped, level `i` is restricted to `V' = V ∩ E^perp` instead of `V` (the range of
    /// `P_(i-1)`), whose orthogonal complement in `V` is `W = span(P_(i-1) E)`. So its restricted
    /// Jacobian becomes `Jt_i - Jt_i P_W` and, by Weyl's inequality, each singular value falls by at
    /// most `delta_i = |Jt_i P_W|_2 <= |Jt_i P_W|_F`, with
    /// `|Jt_i P_W|_F^2 = sum_r c_r^T (E^T P_(i-1) E)^-1 c_r` for the rows `c_r` of
    /// `J_i P_(i-1) E` (the restricted Jacobian's columns at `E`). Singular values cannot rise
    /// (`V'` is a subspace of `V`), so those at rounding stay there. If the smallest informative
    /// singular value of every level, minus its `delta_i`, is still at least the damping region
    /// and the rank threshold, both hierarchies are solved undamped with the same ranks, and
    /// [`Self::clamp_in_null_space`]'s answer is the full pass's. (A value at rounding, below the
    /// pass's noise floor but above the clamped pass's, would be inverted with damping there: a
    /// motion below `noise / lambda^2`, about `1e-10`.)
    fn clamp_leaves_levels_undamped(&mut self, stack: &TaskStack, params: &StepParams) -> bool {
        // Without damping the rank threshold still acts: a singular value that the clamp takes
        // below it would leave its direction to the lower levels.
        let region = match params.damping {
            Damping::Continuous { max, region } if max != 0.0 && region > 0.0 => region,
            _ => 0.0,
        };
        let n = self.n;
        let count = self.arrival.set.len();
        let columns = &mut self.arrival.columns[..count * n];
        // P_0 E = S E = E.
        columns.fill(0.0);
        for (a, &k) in self.arrival.set.iter().enumerate() {
            columns[a * n + k] = 1.0;
        }
        let mut basis_start = 0;
        for (level, rows) in stack.levels().iter().enumerate() {
            let m = rows.row_count;
            let basis_end = self.basis_end[level];
            if m > 0 {
                let normal = &mut self.arrival.normal[..count * count];
                for (a, &ka) in self.arrival.set.iter().enumerate() {
                    for b in 0..count {
                        normal[a * count + b] = columns[b * n + ka];
                    }
                }
                let factor = &mut self.arrival.factor[..count * count];
                if !linalg::cholesky(normal, count, 0.0, factor) {
                    return false;
                }
                let mut shift_squared = 0.0;
                let mut row_columns = [0.0; ARRIVAL_MAX];
                for row in stack.level_jacobian(level).chunks_exact(n) {
                    let c = &mut row_columns[..count];
                    for (ca, column) in c.iter_mut().zip(columns.chunks_exact(n)) {
                        *ca = linalg::dot(row, column);
                    }
                    let solved = &mut self.arrival.right_side[..count];
                    solved.copy_from_slice(c);
                    linalg::cholesky_solve(factor, count, solved);
                    shift_squared += linalg::dot(c, solved);
                }
                let bound = region.max(self.level_threshold[level]);
                let shift = shift_squared.max(0.0).sqrt();
                let mut cholesky_floor = || {
                    if !self.sigma_min[level].is_nan() {
                        return f64::NEG_INFINITY;
                    }
                    let gram = &self.level_gram[self.gram_offset[level]..self.gram_offset[level + 1]];
                    cholesky_level_floor(gram, m, &mut self.factor, &mut self.solution)
                };
                // A NaN anywhere counts as not clear.
                let clear = |floor: f64| floor - shift >= bound;
                if !clear(self.sigma_floor[level]) && !clear(cholesky_floor()) {
                    return false;
                }
            }
            // P_i e_k = P_(i-1) e_k - sum over the level's basis vectors v of v v_k.
            for v in self.basis.rows[basis_start * n..basis_end * n].chunks_exact(n) {
                for (a, &k) in self.arrival.set.iter().enumerate() {
                    linalg::axpy(-v[k], v, &mut columns[a * n..(a + 1) * n]);
                }
            }
            basis_start = basis_end;
        }
        true
    }

    /// The level's solution and basis when every singular value is above the damping region and the
    /// rank threshold; `lambda_squared` is the constant damping (0 for continuous damping, which does
    /// not act on such a level). Leaves the Cholesky factor of `G + lambda^2 I` in `self.factor`.
    ///
    /// `Jt` has full row rank, so its rows, orthonormalised in order, span its row space, and the
    /// Gram-Schmidt coefficients are its LQ factorisation `Jt = L Q`: `G = L L^T`, so `L^T` is the
    /// Cholesky factor of `G` (to rounding, and better conditioned than a factorisation of `G`
    /// itself). Without constant damping it is the factor the solve uses, which saves factorising
    /// `G` a second time; with it, or when a row did not survive the orthogonalisation (not expected
    /// at a condition number below [`CHOLESKY_MAX_CONDITION`]), `G + lambda^2 I` is factorised.
    fn solve_level_cholesky(&mut self, m: usize, n: usize, lambda_squared: f64) -> usize {
        let restricted = &self.restricted_jacobian[..m * n];
        let factor = &mut self.factor[..m * m];
        // Each row's components along the old basis are bounded by its `row_error`.
        let start = self.basis.len;
        let mut factored = lambda_squared == 0.0;
        for (k, (row, &row_error)) in restricted.chunks_exact(n).zip(&self.row_error[..m]).enumerate() {
            let coefficients = factored.then(|| &mut self.gs_coefficients[..k]);
            let norm = self.basis.append(start, row, 1.0, row_error, 0.0, Orthogonality::Unknown, coefficients);
            match norm {
                Some(norm) if factored => {
                    // Column k of L^T: the row's components along the level's earlier vectors, and
                    // the reciprocal of its own (the layout of `linalg::cholesky`).
                    for (j, &c) in self.gs_coefficients[..k].iter().enumerate() {
                        factor[j * m + k] = c;
                    }
                    factor[k * m + k] = 1.0 / norm;
                }
                _ => factored = false,
            }
        }
        if !factored {
            // Positive definite: the shifted factorisation of G succeeded.
            linalg::cholesky(&self.gram[..m * m], m, lambda_squared, factor);
        }
        let solution = &mut self.solution[..m];
        solution.copy_from_slice(&self.compensated[..m]);
        linalg::cholesky_solve(factor, m, solution);
        linalg::mat_t_vec_add(restricted, n, solution, &mut self.dq[..n]);
        self.basis.len - start
    }

    /// The level's solution and basis from the eigen-decomposition of its Gram matrix (`m <= n`);
    /// returns its rank, smallest singular value, smallest singular value above `noise` (infinite
    /// when none) and rank threshold.
    fn solve_level_eigen(&mut self, m: usize, n: usize, params: &StepParams, noise: f64) -> (usize, f64, f64, f64) {
        let restricted = &self.restricted_jacobian[..m * n];
        let eigenvectors = &mut self.eigenvectors[..m * m];
        eigen::symmetric_eigen(&mut self.gram[..m * m], m, Some(&mut *eigenvectors), &mut self.eigenvalues[..m]);

        // Singular directions w_k = Jt^T u_k and values sigma_k = |w_k|.
        let directions = &mut self.directions[..m * n];
        let sigma = &mut self.sigma[..m];
        let mut sigma_max = 0.0f64;
        let mut sigma_min = f64::INFINITY;
        let mut floor = f64::INFINITY;
        for ((w, u), s) in directions.chunks_exact_mut(n).zip(eigenvectors.chunks_exact(m)).zip(sigma.iter_mut()) {
            w.fill(0.0);
            linalg::mat_t_vec_add(restricted, n, u, w);
            *s = linalg::norm(w);
            sigma_max = sigma_max.max(*s);
            sigma_min = sigma_min.min(*s);
            if *s > noise {
                floor = floor.min(*s);
            }
        }
        let threshold = params.rank_abs.max(params.rank_rel * sigma_max);

        // Damped solution: dq += sum_k w_k (u_k . dx_hat) / (sigma_k^2 + lambda_k^2), that is
        // `Jt^T lambda` with the dual `lambda = sum_k u_k (u_k . dx_hat) / (sigma_k^2 + lambda_k^2)`
        // (kept in `self.solution` for [`Self::predict_level`]).
        let dq = &mut self.dq[..n];
        let compensated = &self.compensated[..m];
        let dual = &mut self.solution[..m];
        dual.fill(0.0);
        for ((w, u), &s) in directions.chunks_exact(n).zip(eigenvectors.chunks_exact(m)).zip(sigma.iter()) {
            let informative = s > noise;
            if !informative {
                continue;
            }
            let lambda_squared = params.damping.lambda_squared(s);
            let damped = lambda_squared > 0.0;
            if !damped && s < threshold {
                continue;
            }
            let coefficient = linalg::dot(u, compensated) / (s * s + lambda_squared);
            linalg::axpy(coefficient, w, dq);
            linalg::axpy(coefficient, u, dual);
        }

        // Basis: the unit directions w_k / sigma_k above the rank threshold (undamped projector). The
        // rounding of w_k along the old basis is at most sum_i |u_ki| |Jt_i| (relative units).
        //
        // The directions are orthogonal in exact arithmetic (`w_i . w_k = u_i^T G u_k = 0`); with a
        // backward-stable eigen-solver (`G + E = U diag(sigma^2) U^T`, `|E|` a few `m eps |G|`)
        // the cosine between two of them is about `m eps sigma_max^2 / (sigma_i sigma_k)`. The
        // directions come in decreasing order, so one within a factor `LEVEL_ORTHOGONAL_WITHIN` of
        // `sigma_max` is orthogonal to the earlier ones to within `16 m eps` and skips Gram-Schmidt
        // against them; the smaller ones, whose cosines can reach the rank threshold's reciprocal,
        // go through it.
        let start = self.basis.len;
        let mut rank = 0;
        for ((w, u), &s) in directions.chunks_exact(n).zip(eigenvectors.chunks_exact(m)).zip(sigma.iter()) {
            if !(s >= threshold && s > noise) {
                continue;
            }
            let inherited: f64 = u.iter().zip(&self.row_error[..m]).map(|(a, b)| a.abs() * b).sum();
            let to_level =
                if s * LEVEL_ORTHOGONAL_WITHIN >= sigma_max { Orthogonality::Known } else { Orthogonality::Unknown };
            if self.basis.append(start, w, 1.0 / s, inherited / s, 0.5, to_level, None).is_some() {
                rank += 1;
            }
        }
        (rank, sigma_min, floor, threshold)
    }

    /// A level with more rows than its rank can reach (every marker of a full marker set on one
    /// level, say) and fewer active columns `A` (those of `Jt` not identically zero) than rows: the
    /// same damped solution and basis from the eigen-decomposition of the `k x k` normal matrix
    /// `N = Jt_A^T Jt_A` instead of the `m x m` Gram matrix, `O(m k^2 + k^3)` instead of
    /// `O(m^2 n + m^3)`. A zero column only adds a zero row and column to `Jt^T Jt`, that is a zero
    /// eigenvalue (no information, no basis vector), so leaving it out changes nothing but the
    /// work. The eigenvalues of `N` are the squared singular values and its eigenvectors the right
    /// singular vectors `v_k`, so `w_k = Jt^T u_k = sigma_k v_k` and
    /// `u_k . dx_hat = v_k . (Jt^T dx_hat) / sigma_k`: the step
    /// `sum_k w_k (u_k . dx_hat) / (sigma_k^2 + lambda_k^2)` becomes
    /// `sum_k v_k (v_k . g) / (sigma_k^2 + lambda_k^2)` with `g = Jt^T dx_hat`, and the basis gets the
    /// `v_k` above the rank threshold, orthonormal as the eigen-solver returns them (so without
    /// Gram-Schmidt among them).
    ///
    /// `N` squares the condition: its eigenvalues come out within about `k eps |N|` of the exact
    /// ones, so a singular value below `sqrt(k eps) sigma_max` (about `1e-7 sigma_max` for 50 dofs)
    /// cannot be told from zero, and the directions the level does not move at all (those the
    /// levels above took, for one) come out there rather than at `eps |Jt|`. Such values count as
    /// noise on this path: left out of the solution and the basis, like the singular values at
    /// rounding of the Gram path, instead of being inverted with damping as if they were real.
    /// Returns the rank, the smallest singular value above the noise (infinite when none) and the
    /// rank threshold.
    fn solve_level_normal(&mut self, m: usize, n: usize, params: &StepParams, noise: f64) -> (usize, f64, f64) {
        let k = self.active_columns.len();
        if k == 0 {
            // Jt = 0: nothing to solve and nothing taken from the levels below.
            return (0, f64::INFINITY, params.rank_abs);
        }
        // The active columns as rows, so that N is the Gram matrix of rows of length m (long dot
        // products, the fast kernel) and g is a matrix-vector product.
        let restricted = &self.restricted_jacobian[..m * n];
        let columns = &mut self.columns[..k * m];
        for (i, row) in restricted.chunks_exact(n).enumerate() {
            for (a, &c) in self.active_columns.iter().enumerate() {
                columns[a * m + i] = row[c];
            }
        }
        let normal = &mut self.normal[..k * k];
        linalg::gram(columns, k, m, normal);
        let vectors = &mut self.normal_vectors[..k * k];
        let values = &mut self.normal_values[..k];
        eigen::symmetric_eigen(normal, k, Some(&mut *vectors), values);
        let gradient = &mut self.gradient[..k];
        linalg::mat_vec(columns, m, &self.compensated[..m], gradient);
        let sigma_max = values.first().map_or(0.0, |v| v.max(0.0).sqrt());
        let threshold = params.rank_abs.max(params.rank_rel * sigma_max);
        let noise = noise.max((NOISE * k as f64).sqrt() * sigma_max);

        let start = self.basis.len;
        let mut rank = 0;
        let mut floor = f64::INFINITY;
        for (v, &value) in vectors.chunks_exact(k).zip(values.iter()) {
            let s = value.max(0.0).sqrt();
            if s.is_nan() || s <= noise {
                continue;
            }
            floor = floor.min(s);
            let lambda_squared = params.damping.lambda_squared(s);
            if lambda_squared > 0.0 || s >= threshold {
                let coefficient = linalg::dot(v, gradient) / (s * s + lambda_squared);
                for (&c, &vc) in self.active_columns.iter().zip(v) {
                    self.dq[c] += coefficient * vc;
                }
            }
            if s >= threshold {
                // The rounding of v along the old basis is bounded through u = Jt v / sigma, as on
                // the Gram path; with no old basis there is nothing to bound.
                let inherited = if start == 0 {
                    0.0
                } else {
                    let left = &mut self.left[..m];
                    left.fill(0.0);
                    linalg::mat_t_vec_add(columns, m, v, left);
                    left.iter().zip(&self.row_error[..m]).map(|(u, r)| (u / s).abs() * r).sum()
                };
                let spread = &mut self.spread[..n];
                spread.fill(0.0);
                for (&c, &vc) in self.active_columns.iter().zip(v) {
                    spread[c] = vc;
                }
                if self.basis.append(start, spread, 1.0, inherited / s, 0.5, Orthogonality::Known, None).is_some() {
                    rank += 1;
                }
            }
        }
        (rank, floor, threshold)
    }

    /// Number of levels solved by the last step (0 before any, or after a non-finite one).
    pub fn level_count(&self) -> usize {
        self.solved_levels
    }

    /// After a step: the explicit `n x n` projector `P_i` after level `level` (0-based; the last level
    /// gives `P_p`, the null space left to the posture term), row-major into `out`, for the free dofs
    /// of the last pass. For tests and reports; the solver itself never forms it.
    ///
    /// # Panics
    /// When `level` was not solved by the last step or `out` is shorter than `n * n`.
    pub fn projector(&self, level: usize, out: &mut [f64]) {
        assert!(level < self.solved_levels, "projector: level {level} not solved by the last step");
        let n = self.n;
        let out = &mut out[..n * n];
        let basis = &self.basis.rows[..self.basis_end[level] * n];
        for i in 0..n {
            for j in 0..n {
                let mut value = if i == j && self.free[i] { 1.0 } else { 0.0 };
                for v in basis.chunks_exact(n) {
                    value -= v[i] * v[j];
                }
                out[i * n + j] = value;
            }
        }
    }

    /// After a step: numerical rank of level `level`'s restricted Jacobian (last pass), i.e. how many
    /// directions it took from the levels below.
    ///
    /// # Panics
    /// When `level` was not solved by the last step.
    pub fn level_rank(&self, level: usize) -> usize {
        assert!(level < self.solved_levels, "level_rank: level {level} not solved by the last step");
        self.rank[level]
    }

    /// After a step: smallest singular value of level `level`'s restricted Jacobian (last pass);
    /// infinite for a level without rows. Values near rounding (around `1e-15`) mean the level has
    /// more rows than free directions left to it.
    ///
    /// For a level solved on the Cholesky path (well away from any singularity) the step does not
    /// need this value, so it is computed here, from the level's Gram matrix, on request: an
    /// eigenvalue solve costing about as much as the level did (no allocation up to 24 rows).
    ///
    /// # Panics
    /// When `level` was not solved by the last step.
    pub fn level_sigma_min(&self, level: usize) -> f64 {
        assert!(level < self.solved_levels, "level_sigma_min: level {level} not solved by the last step");
        let stored = self.sigma_min[level];
        if !stored.is_nan() {
            return stored;
        }
        let gram = &self.level_gram[self.gram_offset[level]..self.gram_offset[level + 1]];
        let m = self.level_rows[level];
        let smallest = if m <= STACK_GRAM {
            let mut matrix = [0.0; STACK_GRAM * STACK_GRAM];
            let mut values = [0.0; STACK_GRAM];
            matrix[..m * m].copy_from_slice(gram);
            eigen::symmetric_eigen(&mut matrix, m, None, &mut values);
            values[m - 1]
        } else {
            let mut matrix = gram.to_vec();
            let mut values = vec![0.0; m];
            eigen::symmetric_eigen(&mut matrix, m, None, &mut values);
            values[m - 1]
        };
        smallest.max(0.0).sqrt()
    }
}
