//! Matrix-level properties of the strict-priority step (`primo::solver::priority`).
//!
//! Random stacks come from a seeded SplitMix64 generator (every run sees the same cases): 7 to 60
//! degrees of freedom, 1 to 5 levels of 1 to 6 rows, entries uniform in [-1, 1], so that levels with
//! more rows than the freedom left to them (n = 7, 30 rows) occur as well as wide open ones.
//!
//! The oracle is independent of the solver's method: it keeps an explicit orthonormal null-space basis
//! `N` (from nalgebra's SVD), solves each level in the reduced coordinates `z` with `J N`, and shrinks
//! `N` by the null space of `J N`, thresholded like the solver. It shares nothing with the solver but
//! the damping law and the rank threshold, which are the specification.
//!
//! Table of contents (numbers as in the design brief):
//! 1. `lower_levels_never_change_what_higher_levels_achieve`
//! 2. `step_matches_explicit_null_space_oracle` (plus `level_rank_and_sigma_min_match_oracle`)
//! 3. `projectors_are_symmetric_idempotent_and_annihilate_higher_levels`
//! 4. `conflicting_lower_level_leaves_higher_level_alone_and_gets_least_residual`
//! 5. `algorithmic_singularity_keeps_step_bounded`
//! 6. `joint_limits_hold_exactly_and_nonbinding_limits_change_nothing`
//! 7. `posture_term_moves_no_task_to_first_order`
//! 8. `identical_inputs_give_bit_identical_outputs`
//! 9. `immovable_dofs_never_move`
//! 10. `non_finite_input_gives_zero_step_and_flag`
//! - `step_does_not_allocate_after_warm_up` (scratch contract)
//! - `timing_n54_levels_6_9_2_12` (ignored; run with `--release -- --ignored --nocapture`)

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use nalgebra::{DMatrix, DVector};
use primo::solver::priority::{Damping, PrioritySolver, StepInfo, StepParams};
use primo::solver::TaskStack;

// ---------------------------------------------------------------------------------------------
// Allocation counting (per thread, so parallel tests do not disturb each other).

struct CountingAllocator;

thread_local! {
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

fn count_allocation() {
    let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
}

// SAFETY: every call is forwarded unchanged to the system allocator; the counter is a const-initialised
// thread local without destructor, so touching it never allocates.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count_allocation();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count_allocation();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count_allocation();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn allocations() -> usize {
    ALLOCATIONS.with(|c| c.get())
}

// ---------------------------------------------------------------------------------------------
// Random cases.

#[path = "common/rng.rs"]
mod rng;
use rng::Rng;

#[derive(Clone)]
struct Level {
    jacobian: DMatrix<f64>,
    error: DVector<f64>,
}

#[derive(Clone)]
struct Case {
    n: usize,
    levels: Vec<Level>,
}

fn random_level(rng: &mut Rng, n: usize, m: usize) -> Level {
    Level {
        jacobian: DMatrix::from_fn(m, n, |_, _| rng.uniform(-1.0, 1.0)),
        error: DVector::from_fn(m, |_, _| rng.uniform(-0.1, 0.1)),
    }
}

fn random_case(rng: &mut Rng) -> Case {
    let n = rng.range(7, 60);
    let level_count = rng.range(1, 5);
    let levels = (0..level_count)
        .map(|_| {
            let m = rng.range(1, 6);
            random_level(rng, n, m)
        })
        .collect();
    Case { n, levels }
}

/// A random case with near-dependent rows. In some levels below the first, either
/// - row 0 becomes a combination of the first level's rows plus a perturbation of 1e-8 (a restricted
///   singular value near 1e-8, below the rank threshold: the direction is left to the lower levels)
///   or of 1e-3 (above it: kept and damped), or
/// - row 1 becomes row 0 plus `within` (a small singular value from cancellation inside the level:
///   its basis vector inherits the rounding of the large rows and needs re-orthogonalisation; at
///   `within = 1e-4` skipping that loses about 1e-11 of orthogonality).
///
/// Returns the case and whether a sub-threshold row was made. Combinations use the well-conditioned
/// first level only, and the comparisons of steps use `within = 1e-3`: a near-dependence built on
/// another, or a 1e-4 one followed by weakly restricted levels, is conditioned beyond what any
/// implementation (the oracle included) resolves to 1e-9.
fn near_dependent_case(rng: &mut Rng, within: f64) -> (Case, bool) {
    let mut case = random_case(rng);
    let mut below_threshold = false;
    let n = case.n;
    for i in 1..case.levels.len() {
        let kind = rng.range(0, 5);
        if kind >= 3 {
            continue;
        }
        let mut row = DVector::<f64>::zeros(n);
        let delta = match kind {
            0 | 1 => {
                let first = &case.levels[0].jacobian;
                for r in 0..first.nrows() {
                    row += first.row(r).transpose() * rng.uniform(-1.0, 1.0);
                }
                if kind == 0 {
                    below_threshold = true;
                    1e-8
                } else {
                    1e-3
                }
            }
            _ => {
                if case.levels[i].jacobian.nrows() < 2 {
                    continue;
                }
                row = case.levels[i].jacobian.row(0).transpose();
                within
            }
        };
        for c in 0..n {
            row[c] += delta * rng.uniform(-1.0, 1.0);
        }
        let target = if kind == 2 { 1 } else { 0 };
        case.levels[i].jacobian.set_row(target, &row.transpose());
    }
    (case, below_threshold)
}

/// Even cases plain random, odd ones near-dependent.
fn mixed_case(rng: &mut Rng, index: usize, within: f64) -> (Case, bool) {
    if index % 2 == 0 {
        (random_case(rng), false)
    } else {
        near_dependent_case(rng, within)
    }
}

fn stack_of(case: &Case, levels: usize) -> TaskStack {
    let mut stack = TaskStack::new(case.n);
    for (p, level) in case.levels[..levels].iter().enumerate() {
        stack.begin_level(p as u32 + 1);
        let m = level.jacobian.nrows();
        let (j, e) = stack.push_rows(m);
        for r in 0..m {
            for c in 0..case.n {
                j[r * case.n + c] = level.jacobian[(r, c)];
            }
            e[r] = level.error[r];
        }
    }
    stack
}

/// Inputs of one step besides the stack.
struct Joints {
    q: Vec<f64>,
    lo: Vec<f64>,
    hi: Vec<f64>,
    movable: Vec<bool>,
    posture: Option<Vec<f64>>,
}

impl Joints {
    /// Values uniform in [-1, 1], each inside limits a uniform `[near, far)` below and above it.
    fn boxed(rng: &mut Rng, n: usize, near: f64, far: f64) -> Self {
        let mut joints = Joints::free(n);
        joints.q = (0..n).map(|_| rng.uniform(-1.0, 1.0)).collect();
        joints.lo = joints.q.iter().map(|q| q - rng.uniform(near, far)).collect();
        joints.hi = joints.q.iter().map(|q| q + rng.uniform(near, far)).collect();
        joints
    }

    fn free(n: usize) -> Self {
        Joints {
            q: vec![0.0; n],
            lo: vec![f64::NEG_INFINITY; n],
            hi: vec![f64::INFINITY; n],
            movable: vec![true; n],
            posture: None,
        }
    }
}

struct Outcome {
    dq: Vec<f64>,
    q_out: Vec<f64>,
    info: StepInfo,
}

fn run(solver: &mut PrioritySolver, stack: &TaskStack, joints: &Joints, params: &StepParams) -> Outcome {
    let n = stack.n();
    let mut dq = vec![f64::NAN; n];
    let mut q_out = vec![f64::NAN; n];
    let info = solver.step(
        stack,
        &joints.q,
        &joints.lo,
        &joints.hi,
        &joints.movable,
        joints.posture.as_deref(),
        params,
        &mut dq,
        &mut q_out,
    );
    Outcome { dq, q_out, info }
}

fn solve(case: &Case, levels: usize, joints: &Joints, params: &StepParams) -> Outcome {
    run(&mut PrioritySolver::new(), &stack_of(case, levels), joints, params)
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

fn distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt()
}

fn times(jacobian: &DMatrix<f64>, v: &[f64]) -> Vec<f64> {
    (jacobian * DVector::from_column_slice(v)).as_slice().to_vec()
}

// ---------------------------------------------------------------------------------------------
// The oracle: explicit null-space basis from nalgebra's SVD.

/// The damping law of the specification, written out again here on purpose.
fn oracle_lambda_squared(damping: Damping, sigma: f64) -> f64 {
    match damping {
        Damping::Continuous { max, region } => {
            if sigma < region {
                max * max * (1.0 - (sigma / region).powi(2))
            } else {
                0.0
            }
        }
        Damping::Constant(lambda) => lambda * lambda,
    }
}

struct OracleResult {
    dq: DVector<f64>,
    /// Orthonormal basis (n x d, zero rows on non-free dofs) of the null space left after each level.
    null_after: Vec<DMatrix<f64>>,
    rank: Vec<usize>,
    /// Smallest singular value of each level's restricted Jacobian (0 when it has more rows than the
    /// freedom left).
    sigma_min: Vec<f64>,
}

/// Orthonormal rows spanning the complement of the orthonormal rows of `range` in R^d: the
/// eigenvectors of the projector `I - R^T R` with eigenvalue 1 (eigenvalues are 0 or 1, so the
/// symmetric eigen-solver separates them cleanly).
fn complement(range: &DMatrix<f64>, d: usize) -> DMatrix<f64> {
    let projector = DMatrix::<f64>::identity(d, d) - range.transpose() * range;
    let eigen = projector.symmetric_eigen();
    let keep: Vec<usize> = (0..d).filter(|&k| eigen.eigenvalues[k] > 0.5).collect();
    DMatrix::from_fn(keep.len(), d, |r, c| eigen.eigenvectors[(c, keep[r])])
}

/// Thin SVD `M = U diag(sigma) V^T` (`U`: m x k, `V^T`: k x d, `k = min(m, d)`), accurate for every
/// singular value to about `eps * sigma_max`.
///
/// nalgebra's `svd` gives the start, but it is not trusted as the answer: 0.35 returns wrong singular
/// values now and then (dimforge/nalgebra issue 1172; seen here on rank-deficient reduced Jacobians,
/// with errors near 1e-2), and its vectors are good to about 1e-12, which leaves a 1e-8 singular
/// value correct to only 1e-9. So the row space is taken from a Householder QR of `M^T`
/// (`M = (M Q) Q^T`), nalgebra's right vectors of the small `M Q` start one-sided (Hestenes) Jacobi
/// sweeps on the columns of `M Q V` until they are orthogonal to working precision, and then
/// `sigma_k = |M v_k|`, `u_k = M v_k / sigma_k`. None of it shares code or method with the solver
/// (which runs two-sided Jacobi on the Gram matrix `Jt Jt^T`, or a Cholesky factorisation).
fn checked_svd(matrix: &DMatrix<f64>) -> (DMatrix<f64>, DVector<f64>, DMatrix<f64>) {
    let (m, _) = matrix.shape();
    let q = matrix.transpose().qr().q(); // d x k, spans the row space
    let small = matrix * &q; // m x k
    let k = small.ncols();
    let mut v = small.clone().svd(false, true).v_t.expect("v_t").transpose(); // k x k
    let mut w = &small * &v; // m x k
    for _sweep in 0..60 {
        let mut rotated = false;
        for p in 0..k {
            for r in p + 1..k {
                let alpha = w.column(p).norm_squared();
                let beta = w.column(r).norm_squared();
                let gamma = w.column(p).dot(&w.column(r));
                if gamma == 0.0 || gamma.abs() <= 1e-16 * (alpha * beta).sqrt() {
                    continue;
                }
                rotated = true;
                let zeta = (beta - alpha) / (2.0 * gamma);
                let t = zeta.signum() / (zeta.abs() + (1.0 + zeta * zeta).sqrt());
                let c = 1.0 / (1.0 + t * t).sqrt();
                let s = c * t;
                for row in 0..m {
                    let (x, y) = (w[(row, p)], w[(row, r)]);
                    w[(row, p)] = c * x - s * y;
                    w[(row, r)] = s * x + c * y;
                }
                for row in 0..k {
                    let (x, y) = (v[(row, p)], v[(row, r)]);
                    v[(row, p)] = c * x - s * y;
                    v[(row, r)] = s * x + c * y;
                }
            }
        }
        if !rotated {
            break;
        }
    }
    let sigma = DVector::from_fn(k, |j, _| w.column(j).norm());
    let u = DMatrix::from_fn(m, k, |row, j| if sigma[j] > 0.0 { w[(row, j)] / sigma[j] } else { 0.0 });
    let v_t = (q * v).transpose();
    let rebuilt = (&u * DMatrix::from_diagonal(&sigma) * &v_t - matrix).norm();
    assert!(rebuilt <= 1e-13 * matrix.norm().max(1e-300), "oracle SVD does not rebuild M ({rebuilt:e})");
    (u, sigma, v_t)
}

/// The prioritized step with `free` dofs, the non-free ones moving by `fixed` (clamped motion, zero
/// for immovable dofs), and the posture term.
fn oracle(
    case: &Case,
    levels: usize,
    free: &[bool],
    fixed: &[f64],
    posture: Option<&[f64]>,
    params: &StepParams,
) -> OracleResult {
    let n = case.n;
    let free_dofs: Vec<usize> = (0..n).filter(|&j| free[j]).collect();
    let mut null = DMatrix::from_fn(n, free_dofs.len(), |r, c| if free_dofs[c] == r { 1.0 } else { 0.0 });
    let mut dq = DVector::from_column_slice(fixed);
    let mut result = OracleResult { dq: dq.clone(), null_after: Vec::new(), rank: Vec::new(), sigma_min: Vec::new() };
    for level in &case.levels[..levels] {
        let m = level.jacobian.nrows();
        let d = null.ncols();
        let compensated = &level.error - &level.jacobian * &dq;
        if d == 0 {
            result.rank.push(0);
            result.sigma_min.push(0.0);
            result.null_after.push(null.clone());
            continue;
        }
        let reduced = &level.jacobian * &null; // m x d
        let (u, sigma, v_t) = checked_svd(&reduced);
        let sigma_max = sigma.iter().cloned().fold(0.0, f64::max);
        let threshold = params.rank_abs.max(params.rank_rel * sigma_max);
        let mut z = DVector::zeros(d);
        let mut range_rows = Vec::new();
        for k in 0..sigma.len() {
            let s = sigma[k];
            let lambda_squared = oracle_lambda_squared(params.damping, s);
            if s >= threshold {
                range_rows.push(k);
            }
            if (lambda_squared > 0.0 || s >= threshold) && s > 0.0 {
                let gain = s / (s * s + lambda_squared);
                let along = u.column(k).dot(&compensated);
                z += v_t.row(k).transpose() * (gain * along);
            }
        }
        dq += &null * z;
        let range = DMatrix::from_fn(range_rows.len(), d, |r, c| v_t[(range_rows[r], c)]);
        result.rank.push(range_rows.len());
        result.sigma_min.push(if m > d { 0.0 } else { sigma.iter().cloned().fold(f64::INFINITY, f64::min) });
        let kept = complement(&range, d);
        null = &null * kept.transpose();
        result.null_after.push(null.clone());
    }
    if let Some(p) = posture {
        let p = DVector::from_fn(n, |j, _| if free[j] { p[j] } else { 0.0 });
        dq += &null * (null.transpose() * p);
    }
    result.dq = dq;
    result
}

fn oracle_free(case: &Case, levels: usize, posture: Option<&[f64]>, params: &StepParams) -> OracleResult {
    oracle(case, levels, &vec![true; case.n], &vec![0.0; case.n], posture, params)
}

// ---------------------------------------------------------------------------------------------
// 1.

/// Strict priority: for every level i, the task motion `J_i dq` is the same whether or not the
/// levels below i are in the stack (relative 1e-9, continuous damping on). A solver that mixed the
/// levels (a weighted least squares, or a damped projector leaking into the row space of a higher
/// level) changes `J_i dq` by the order of the lower levels' errors and fails. The one allowed
/// exception is by design: a direction whose restricted singular value is below the rank threshold
/// is left to the lower levels, which may then move `J_i dq` by at most that singular value times
/// their step (the near-dependent cases have such rows, at 1e-8).
#[test]
fn lower_levels_never_change_what_higher_levels_achieve() {
    let mut rng = Rng(1);
    let params = StepParams::default();
    for case_index in 0..200 {
        let (case, below_threshold) = mixed_case(&mut rng, case_index, 1e-3);
        let joints = Joints::free(case.n);
        let full = solve(&case, case.levels.len(), &joints, &params);
        assert!(full.info.finite);
        for (i, level) in case.levels.iter().enumerate() {
            let alone = solve(&case, i + 1, &joints, &params);
            let with_lower = times(&level.jacobian, &full.dq);
            let without_lower = times(&level.jacobian, &alone.dq);
            let scale = norm(&without_lower) + level.error.norm();
            let dropped = if below_threshold { params.rank_abs * distance(&full.dq, &alone.dq) } else { 0.0 };
            assert!(
                distance(&with_lower, &without_lower) <= 1e-9 * scale + dropped,
                "case {case_index}, level {i}: J_i dq moved by {:e} (scale {scale:e})",
                distance(&with_lower, &without_lower)
            );
        }
    }
}

// 2.

/// The step equals that of an independent implementation with an explicit null-space basis from
/// nalgebra's SVD (relative 1e-9), with continuous damping, constant damping and none. Since
/// `(J N)(J N)^T = Jt Jt^T`, the damped singular values are the same in both, so the damped
/// solutions must agree to rounding; any error in the compensation, the restriction, the damping
/// law or the rank handling shows (half the cases have near-dependent rows on both sides of the rank
/// threshold).
#[test]
fn step_matches_explicit_null_space_oracle() {
    let mut rng = Rng(2);
    let damping_laws = [
        StepParams::default(),
        StepParams { damping: Damping::Continuous { max: 0.2, region: 1.5 }, ..StepParams::default() },
        StepParams { damping: Damping::Constant(0.1), ..StepParams::default() },
        StepParams { damping: Damping::Constant(0.0), ..StepParams::default() },
    ];
    for case_index in 0..300 {
        let (case, _) = mixed_case(&mut rng, case_index / damping_laws.len(), 1e-3);
        let params = damping_laws[case_index % damping_laws.len()];
        let got = solve(&case, case.levels.len(), &Joints::free(case.n), &params);
        let expected = oracle_free(&case, case.levels.len(), None, &params);
        let scale = expected.dq.norm().max(1e-3);
        assert!(
            distance(&got.dq, expected.dq.as_slice()) <= 1e-9 * scale,
            "case {case_index} (n {}, {:?}): |dq - oracle| = {:e}, |oracle| = {:e}",
            case.n,
            params.damping,
            distance(&got.dq, expected.dq.as_slice()),
            expected.dq.norm()
        );
    }
}

/// `level_rank` equals the oracle's count of singular values of `J_i N_(i-1)` above the threshold,
/// and `level_sigma_min` its smallest singular value (relative 1e-9 plus 1e-12 absolute, the rounding
/// of forming a restricted row; below 1e-10 when the level has more rows than freedom left), on both of the solver's paths (the well-conditioned Cholesky path
/// computes the value on request, the eigen path during the step).
#[test]
fn level_rank_and_sigma_min_match_oracle() {
    let mut rng = Rng(12);
    for case_index in 0..200 {
        let (case, _) = mixed_case(&mut rng, case_index / 2, 1e-3);
        // Alternate a small damping region (most levels on the Cholesky path) and a huge one (all on
        // the eigen path).
        let region = if case_index % 2 == 0 { 0.05 } else { 100.0 };
        let params = StepParams { damping: Damping::Continuous { max: 0.05, region }, ..StepParams::default() };
        let mut solver = PrioritySolver::new();
        let stack = stack_of(&case, case.levels.len());
        let _ = run(&mut solver, &stack, &Joints::free(case.n), &params);
        let expected = oracle_free(&case, case.levels.len(), None, &params);
        assert_eq!(solver.level_count(), case.levels.len());
        for i in 0..case.levels.len() {
            assert_eq!(solver.level_rank(i), expected.rank[i], "case {case_index}, level {i}: rank");
            let got = solver.level_sigma_min(i);
            let want = expected.sigma_min[i];
            if want == 0.0 {
                assert!(got <= 1e-10, "case {case_index}, level {i}: sigma_min {got:e}, expected 0");
            } else {
                assert!(
                    (got - want).abs() <= 1e-9 * want + 1e-12,
                    "case {case_index}, level {i}: sigma_min {got:e} vs {want:e}"
                );
            }
        }
    }
}

// 3.

/// The explicit projectors of `projector()` are symmetric and idempotent (1e-12), annihilate every
/// level up to theirs (`J_k P_i = 0` for k <= i, 1e-10), and equal the oracle's `N_i N_i^T` (1e-10),
/// so they are the right projectors and not merely some projectors. A basis that lost orthogonality
/// breaks idempotency; a missing or extra direction breaks the other two. In near-dependent cases a
/// row whose restricted singular value is below the rank threshold is, by design, not annihilated:
/// there `J_k P_i` may reach that threshold.
#[test]
fn projectors_are_symmetric_idempotent_and_annihilate_higher_levels() {
    let mut rng = Rng(3);
    let params = StepParams::default();
    for case_index in 0..120 {
        let (case, below_threshold) = mixed_case(&mut rng, case_index, 1e-4);
        let n = case.n;
        let mut solver = PrioritySolver::new();
        let _ = run(&mut solver, &stack_of(&case, case.levels.len()), &Joints::free(n), &params);
        let expected = oracle_free(&case, case.levels.len(), None, &params);
        let mut buffer = vec![0.0; n * n];
        for i in 0..case.levels.len() {
            solver.projector(i, &mut buffer);
            let p = DMatrix::from_row_slice(n, n, &buffer);
            let asymmetry = (&p - p.transpose()).abs().max();
            let idempotency = (&p * &p - &p).abs().max();
            assert!(asymmetry <= 1e-12, "case {case_index}, P_{i}: asymmetry {asymmetry:e}");
            assert!(idempotency <= 1e-12, "case {case_index}, P_{i}: |P^2 - P| = {idempotency:e}");
            for k in 0..=i {
                let leak = (&case.levels[k].jacobian * &p).abs().max();
                let allowed = 1e-10 + if below_threshold { params.rank_abs } else { 0.0 };
                assert!(leak <= allowed, "case {case_index}: |J_{k} P_{i}| = {leak:e}");
            }
            let null = &expected.null_after[i];
            let difference = (&p - null * null.transpose()).abs().max();
            assert!(difference <= 1e-10, "case {case_index}: |P_{i} - N N^T| = {difference:e}");
        }
    }
}

// 4.

/// Conflict: level 2 asks for the same rows as level 1 (or combinations of them) with another goal,
/// plus rows of its own.
/// Level 1's achieved motion `J_1 dq` is unchanged by level 2 (1e-12), with damping on, barely on
/// (constant 1e-5) and off; the repeated rows add nothing at all (the step equals that of a level 2
/// made of its own rows only, relative 1e-9: their restriction is rounding, which must not be
/// inverted as signal even by a tiny damping); and
/// level 2's residual `|J_2 dq - dx_2|` is the least possible given level 1 (undamped: equal to the
/// oracle's least-squares minimum over the null space of level 1, relative 1e-9). A solver that
/// averaged the two goals would move `J_1 dq` by about half their difference.
#[test]
fn conflicting_lower_level_leaves_higher_level_alone_and_gets_least_residual() {
    let mut rng = Rng(4);
    let undamped = StepParams { damping: Damping::Constant(0.0), ..StepParams::default() };
    for case_index in 0..100 {
        let n = rng.range(8, 40);
        let shared_rows = rng.range(1, 4);
        let own_rows = rng.range(1, 4);
        let first = random_level(&mut rng, n, shared_rows);
        let own = random_level(&mut rng, n, own_rows);
        let mut jacobian = DMatrix::zeros(shared_rows + own_rows, n);
        let mut error = DVector::zeros(shared_rows + own_rows);
        // The same task space as level 1: its rows themselves, or (odd cases) combinations of them,
        // whose restriction is rounding rather than exact zeros.
        let mix = DMatrix::from_fn(shared_rows, shared_rows, |r, c| {
            if case_index % 2 == 0 {
                if r == c {
                    1.0
                } else {
                    0.0
                }
            } else {
                rng.uniform(-1.0, 1.0)
            }
        });
        let shared = &mix * &first.jacobian;
        for r in 0..shared_rows {
            jacobian.set_row(r, &shared.row(r));
            error[r] = first.error[r] + rng.uniform(0.05, 0.2); // another goal for the same task space
        }
        for r in 0..own_rows {
            jacobian.set_row(shared_rows + r, &own.jacobian.row(r));
            error[shared_rows + r] = own.error[r];
        }
        let case = Case { n, levels: vec![first.clone(), Level { jacobian, error }] };
        // A tiny constant damping multiplies rounding-level singular values by 1 / lambda^2 = 1e10
        // unless they are recognised as noise.
        let barely_damped = StepParams { damping: Damping::Constant(1e-5), ..StepParams::default() };
        let own_only = Case { n, levels: vec![first.clone(), own.clone()] };
        for params in [StepParams::default(), barely_damped, undamped] {
            let alone = solve(&case, 1, &Joints::free(n), &params);
            let both = solve(&case, 2, &Joints::free(n), &params);
            let change = distance(&times(&first.jacobian, &alone.dq), &times(&first.jacobian, &both.dq));
            assert!(change <= 1e-12, "case {case_index} ({:?}): J_1 dq moved by {change:e}", params.damping);
            // The shared rows restrict to zero, so they add nothing to the step: it is the step of a
            // level 2 made of its own rows only.
            let reference = solve(&own_only, 2, &Joints::free(n), &params);
            let extra = distance(&both.dq, &reference.dq);
            assert!(
                extra <= 1e-9 * norm(&reference.dq).max(1e-3),
                "case {case_index} ({:?}): the repeated rows moved dq by {extra:e}",
                params.damping
            );
        }
        let both = solve(&case, 2, &Joints::free(n), &undamped);
        let second = &case.levels[1];
        let residual = distance(&times(&second.jacobian, &both.dq), second.error.as_slice());
        let expected = oracle_free(&case, 2, None, &undamped);
        let least = (&second.jacobian * &expected.dq - &second.error).norm();
        assert!(
            (residual - least).abs() <= 1e-9 * least.max(1e-6),
            "case {case_index}: residual {residual:e}, least possible {least:e}"
        );
    }
}

// 5.

/// Algorithmic singularity: J_1 = [1 0 0], J_2 = [1 e e], dx = (0.1, 0.2). Level 2 can only act
/// along (0, 1, 1) with singular value `sqrt(2) e`, and undamped it would need a step of
/// `0.1 / (sqrt(2) e)`. With damping, one unit of error never moves the joints by more than
/// `g = max_gain()` (20 for the default), so
/// `|dq| <= |dx_1| / sigma_1 + g (|dx_2| + |J_2| |dx_1| / sigma_1)` with `sigma_1 = 1`, for every e
/// from 1e-1 down to 1e-8. The undamped solver breaks the bound (checked, so the bound is not vacuous),
/// and level 1 stays exact throughout.
#[test]
fn algorithmic_singularity_keeps_step_bounded() {
    let params = StepParams::default();
    let gain = params.damping.max_gain();
    assert!(gain.is_finite());
    let undamped = StepParams { damping: Damping::Constant(0.0), rank_abs: 1e-12, rank_rel: 1e-12 };
    let mut undamped_exceeded = false;
    for exponent in 1..=8 {
        let e = 10f64.powi(-exponent);
        let first =
            Level { jacobian: DMatrix::from_row_slice(1, 3, &[1.0, 0.0, 0.0]), error: DVector::from_element(1, 0.1) };
        let second =
            Level { jacobian: DMatrix::from_row_slice(1, 3, &[1.0, e, e]), error: DVector::from_element(1, 0.2) };
        let case = Case { n: 3, levels: vec![first, second] };
        let j2_norm = (1.0 + 2.0 * e * e).sqrt();
        let bound = 0.1 + gain * (0.2 + j2_norm * 0.1);
        let damped = solve(&case, 2, &Joints::free(3), &params);
        assert!(norm(&damped.dq) <= bound, "e = {e:e}: |dq| = {} > {bound}", norm(&damped.dq));
        assert!((damped.dq[0] - 0.1).abs() <= 1e-12, "e = {e:e}: level 1 not exact");
        let free = solve(&case, 2, &Joints::free(3), &undamped);
        undamped_exceeded |= norm(&free.dq) > bound;
    }
    assert!(undamped_exceeded, "the undamped step never exceeded the bound: the test could not fail");
    // The bound itself: sampled gains never exceed max_gain, and the gain is continuous at the region.
    for damping in [params.damping, Damping::Continuous { max: 0.01, region: 0.1 }, Damping::Constant(0.03)] {
        let g = damping.max_gain();
        for k in 1..20000 {
            let sigma = k as f64 * 1e-5;
            assert!(damping.gain(sigma) <= g * (1.0 + 1e-12), "{damping:?} at {sigma}");
        }
    }
    let edge = Damping::Continuous { max: 0.05, region: 0.05 };
    assert!((edge.gain(0.05 - 1e-12) - edge.gain(0.05)).abs() < 1e-8);
}

// 6.

/// Joint limits: after the clamping loop every `q_out` is inside `[lo, hi]` with no tolerance,
/// clamped dofs sit exactly on a limit with `dq = limit - q`, the loop takes at most n + 1 passes,
/// and the result is the oracle's prioritized step with the clamped dofs removed and their motion
/// subtracted (relative 1e-9), also when the loop stopped a clamped dof by a motion in the null space
/// of every level instead of another pass (which must happen in some cases). With finite limits that
/// do not bind, the result is bit-identical to the step with infinite limits (same code path).
#[test]
fn joint_limits_hold_exactly_and_nonbinding_limits_change_nothing() {
    let mut rng = Rng(6);
    let params = StepParams::default();
    let mut total_clamped = 0;
    let mut most_passes = 0;
    let mut clamped_in_null_space = 0;
    for case_index in 0..150 {
        let mut case = random_case(&mut rng);
        for level in &mut case.levels {
            level.error *= 10.0; // steps big enough for limits to bind
        }
        let n = case.n;
        let stack = stack_of(&case, case.levels.len());
        let mut joints = Joints::free(n);
        // Values over four decades, so that `q + (limit - q)` often differs from `limit`.
        joints.q = (0..n).map(|_| rng.uniform(-1.0, 1.0) * 10f64.powf(rng.uniform(-3.0, 1.0))).collect();
        let unlimited = run(&mut PrioritySolver::new(), &stack, &joints, &params);

        // Limits that do not bind, at a margin around the unlimited result.
        let mut loose = Joints::free(n);
        loose.q = joints.q.clone();
        loose.lo = (0..n).map(|j| joints.q[j].min(unlimited.q_out[j]) - 1e-3).collect();
        loose.hi = (0..n).map(|j| joints.q[j].max(unlimited.q_out[j]) + 1e-3).collect();
        let same = run(&mut PrioritySolver::new(), &stack, &loose, &params);
        assert_eq!(same.info.passes, 1);
        assert_eq!(same.info.clamped, 0);
        for j in 0..n {
            assert_eq!(same.dq[j].to_bits(), unlimited.dq[j].to_bits(), "case {case_index}: dq[{j}] changed");
            assert_eq!(same.q_out[j].to_bits(), unlimited.q_out[j].to_bits());
        }

        // Limits that bind.
        // Widened by a relative 1e-7 so that a limit is not `fl(q - a)`, for which `q + (limit - q)`
        // happens to round back to `limit` exactly and would hide an inexact clamp.
        let widen = |x: f64, up: bool| if (x > 0.0) == up { x * (1.0 + 1e-7) } else { x * (1.0 - 1e-7) };
        joints.lo = (0..n).map(|j| widen(joints.q[j] - rng.uniform(0.0, 0.05), false)).collect();
        joints.hi = (0..n).map(|j| widen(joints.q[j] + rng.uniform(0.0, 0.05), true)).collect();
        if case_index % 5 == 0 {
            joints.hi[0] = f64::INFINITY;
        }
        let limited = run(&mut PrioritySolver::new(), &stack, &joints, &params);
        assert!(limited.info.finite);
        assert!(limited.info.passes <= n + 1, "case {case_index}: {} passes", limited.info.passes);
        let mut free = vec![true; n];
        let mut fixed = vec![0.0; n];
        let mut at_limit = 0;
        for j in 0..n {
            let value = limited.q_out[j];
            assert!(joints.lo[j] <= value && value <= joints.hi[j], "case {case_index}: q_out[{j}] = {value} outside");
            if value == joints.lo[j] || value == joints.hi[j] {
                at_limit += 1;
                assert_eq!(limited.dq[j], value - joints.q[j], "case {case_index}: dq[{j}] of a clamped dof");
                free[j] = false;
                fixed[j] = value - joints.q[j];
            }
        }
        assert!(at_limit >= limited.info.clamped, "case {case_index}: clamped dofs not on a limit");
        total_clamped += limited.info.clamped;
        most_passes = most_passes.max(limited.info.passes);
        clamped_in_null_space += limited.info.clamped_in_null_space;
        let expected = oracle(&case, case.levels.len(), &free, &fixed, None, &params);
        let scale = expected.dq.norm().max(1e-3);
        assert!(
            distance(&limited.dq, expected.dq.as_slice()) <= 1e-9 * scale,
            "case {case_index}: clamped step differs from the oracle by {:e}",
            distance(&limited.dq, expected.dq.as_slice())
        );
    }
    assert!(total_clamped > 100, "limits rarely bound ({total_clamped}): the test is too weak");
    assert!(most_passes >= 3, "the clamping loop never needed a third pass");
    assert!(clamped_in_null_space > 10, "clamps were rarely solved in the null space ({clamped_in_null_space})");
}

// 7.

/// The posture term lives in the null space of every level: `J_k (dq_with - dq_without) = 0`
/// (1e-10) for every level k, while it does move the joints when freedom is left, and the whole step
/// matches the oracle's `dq + N_p N_p^T posture` (relative 1e-9).
#[test]
fn posture_term_moves_no_task_to_first_order() {
    let mut rng = Rng(7);
    let params = StepParams::default();
    let mut moved = 0;
    for case_index in 0..120 {
        let case = random_case(&mut rng);
        let n = case.n;
        let without = solve(&case, case.levels.len(), &Joints::free(n), &params);
        let mut joints = Joints::free(n);
        let posture: Vec<f64> = (0..n).map(|_| rng.uniform(-0.5, 0.5)).collect();
        joints.posture = Some(posture.clone());
        let with = solve(&case, case.levels.len(), &joints, &params);
        let difference: Vec<f64> = with.dq.iter().zip(&without.dq).map(|(a, b)| a - b).collect();
        for (k, level) in case.levels.iter().enumerate() {
            let task_motion = norm(&times(&level.jacobian, &difference));
            assert!(task_motion <= 1e-10, "case {case_index}: posture moved level {k} by {task_motion:e}");
        }
        let rows: usize = case.levels.iter().map(|l| l.jacobian.nrows()).sum();
        if rows < n {
            assert!(norm(&difference) > 1e-3 * norm(&posture), "case {case_index}: posture did nothing");
            moved += 1;
        }
        let expected = oracle_free(&case, case.levels.len(), Some(&posture), &params);
        assert!(distance(&with.dq, expected.dq.as_slice()) <= 1e-9 * expected.dq.norm().max(1e-3));
    }
    assert!(moved > 50);
}

// 8.

/// Determinism: identical inputs give bit-identical outputs, over repeated calls on one solver (also
/// after it solved a different, larger stack in between) and on a fresh solver, with limits binding
/// and a posture term.
#[test]
fn identical_inputs_give_bit_identical_outputs() {
    let mut rng = Rng(8);
    let params = StepParams::default();
    let mut solver = PrioritySolver::new();
    for case_index in 0..40 {
        let case = random_case(&mut rng);
        let other = random_case(&mut rng);
        let n = case.n;
        let stack = stack_of(&case, case.levels.len());
        let mut joints = Joints::boxed(&mut rng, n, 0.0, 0.02);
        joints.posture = Some((0..n).map(|_| rng.uniform(-0.1, 0.1)).collect());
        let first = run(&mut solver, &stack, &joints, &params);
        let _ = run(&mut solver, &stack_of(&other, other.levels.len()), &Joints::free(other.n), &params);
        let again = run(&mut solver, &stack, &joints, &params);
        let fresh = run(&mut PrioritySolver::new(), &stack, &joints, &params);
        for other in [&again, &fresh] {
            assert_eq!(first.info, other.info, "case {case_index}");
            for j in 0..n {
                assert_eq!(first.dq[j].to_bits(), other.dq[j].to_bits(), "case {case_index}: dq[{j}]");
                assert_eq!(first.q_out[j].to_bits(), other.q_out[j].to_bits(), "case {case_index}: q_out[{j}]");
            }
        }
    }
}

// 9.

/// Immovable dofs (outside the solve scope) get `dq` exactly `+0.0` and `q_out == q`, whatever the
/// tasks, the posture term or the limits ask; the free dofs get the oracle's step with those columns
/// removed (relative 1e-9).
#[test]
fn immovable_dofs_never_move() {
    let mut rng = Rng(9);
    let params = StepParams::default();
    for case_index in 0..100 {
        let case = random_case(&mut rng);
        let n = case.n;
        let mut joints = Joints::free(n);
        joints.q = (0..n).map(|_| rng.uniform(-1.0, 1.0)).collect();
        joints.movable = (0..n).map(|_| rng.unit() > 0.3).collect();
        let posture: Vec<f64> = (0..n).map(|_| rng.uniform(-0.5, 0.5)).collect();
        joints.posture = Some(posture.clone());
        let got = solve(&case, case.levels.len(), &joints, &params);
        for j in 0..n {
            if !joints.movable[j] {
                assert_eq!(got.dq[j].to_bits(), 0.0f64.to_bits(), "case {case_index}: immovable dof {j} moved");
                assert_eq!(got.q_out[j].to_bits(), joints.q[j].to_bits());
            }
        }
        let expected = oracle(&case, case.levels.len(), &joints.movable, &vec![0.0; n], Some(&posture), &params);
        assert!(
            distance(&got.dq, expected.dq.as_slice()) <= 1e-9 * expected.dq.norm().max(1e-3),
            "case {case_index}: differs from the oracle by {:e}",
            distance(&got.dq, expected.dq.as_slice())
        );
    }
}

// 10.

/// Non-finite input (NaN or infinity in a Jacobian, an error, the posture or q) gives a zero step,
/// `q_out = q`, and `finite: false`; the same solver then solves a finite stack normally.
#[test]
fn non_finite_input_gives_zero_step_and_flag() {
    let mut rng = Rng(10);
    let params = StepParams::default();
    let case = random_case(&mut rng);
    let n = case.n;
    let good = solve(&case, case.levels.len(), &Joints::free(n), &params);
    assert!(good.info.finite);
    let mut solver = PrioritySolver::new();
    for poison in 0..4 {
        let mut bad = case.clone();
        let mut joints = Joints::free(n);
        joints.q = (0..n).map(|_| rng.uniform(-1.0, 1.0)).collect();
        match poison {
            0 => bad.levels[0].jacobian[(0, n - 1)] = f64::NAN,
            1 => bad.levels.last_mut().expect("a level").error[0] = f64::INFINITY,
            2 => joints.posture = Some((0..n).map(|j| if j == 3 { f64::NAN } else { 0.1 }).collect()),
            _ => joints.q[2] = f64::NEG_INFINITY,
        }
        let out = run(&mut solver, &stack_of(&bad, bad.levels.len()), &joints, &params);
        assert!(!out.info.finite, "poison {poison} not flagged");
        assert!(out.dq.iter().all(|&d| d == 0.0), "poison {poison}: step not zero");
        for j in 0..n {
            assert_eq!(out.q_out[j].to_bits(), joints.q[j].to_bits(), "poison {poison}: q_out[{j}] changed");
        }
    }
    let recovered = run(&mut solver, &stack_of(&case, case.levels.len()), &Joints::free(n), &params);
    assert!(recovered.info.finite);
    assert_eq!(recovered.dq, good.dq);
}

// Scratch contract.

/// After one step on the largest stack, further steps (smaller stacks, binding limits, posture,
/// immovable dofs, both solver paths) and the reports (`level_rank`, `level_sigma_min` up to 24 rows,
/// `projector`) make no heap allocation at all.
#[test]
fn step_does_not_allocate_after_warm_up() {
    let mut rng = Rng(11);
    let n = 54;
    let big = Case { n, levels: [6, 9, 2, 12, 24].iter().map(|&m| random_level(&mut rng, n, m)).collect() };
    let small = Case { n, levels: [3, 3, 3].iter().map(|&m| random_level(&mut rng, n, m)).collect() };
    let stacks = [stack_of(&big, 5), stack_of(&small, 3)];
    let mut joints = Joints::free(n);
    joints.q = (0..n).map(|_| rng.uniform(-1.0, 1.0)).collect();
    joints.lo = joints.q.iter().map(|q| q - 0.01).collect();
    joints.hi = joints.q.iter().map(|q| q + 0.01).collect();
    joints.movable[5] = false;
    joints.posture = Some(vec![0.05; n]);
    let eigen_path = StepParams { damping: Damping::Continuous { max: 0.1, region: 100.0 }, ..StepParams::default() };
    let all_params = [StepParams::default(), eigen_path];
    let (mut dq, mut q_out, mut projector) = (vec![0.0; n], vec![0.0; n], vec![0.0; n * n]);
    let mut solver = PrioritySolver::new();
    let mut step = |solver: &mut PrioritySolver, stack: &TaskStack, params: &StepParams| {
        solver.step(
            stack,
            &joints.q,
            &joints.lo,
            &joints.hi,
            &joints.movable,
            joints.posture.as_deref(),
            params,
            &mut dq,
            &mut q_out,
        )
    };
    let warm = step(&mut solver, &stacks[0], &all_params[0]);
    assert!(warm.clamped > 0, "limits should bind in this test");
    let before = allocations();
    let mut sigma_sum = 0.0f64;
    for round in 0..4 {
        for stack in &stacks {
            let info = step(&mut solver, stack, &all_params[round % 2]);
            assert!(info.finite);
            for level in 0..solver.level_count() {
                sigma_sum += solver.level_sigma_min(level) + solver.level_rank(level) as f64;
            }
            solver.projector(solver.level_count() - 1, &mut projector);
        }
    }
    let after = allocations();
    assert!(sigma_sum.is_finite());
    assert_eq!(after - before, 0, "the solver allocated after warm-up");
}

/// Timing of one step for n = 54 and levels of 6, 9, 2 and 12 rows (dense uniform entries, posture
/// on, no limit binding). Not a test: run with
/// `cargo test --release --test solver_properties -- --ignored --nocapture timing`.
#[test]
#[ignore]
fn timing_n54_levels_6_9_2_12() {
    let mut rng = Rng(54);
    let n = 54;
    let case = Case { n, levels: [6, 9, 2, 12].iter().map(|&m| random_level(&mut rng, n, m)).collect() };
    let stack = stack_of(&case, 4);
    let mut joints = Joints::free(n);
    joints.posture = Some((0..n).map(|_| rng.uniform(-0.01, 0.01)).collect());
    let eigen_path = StepParams { damping: Damping::Continuous { max: 0.05, region: 100.0 }, ..StepParams::default() };
    for (name, params) in
        [("default (Cholesky path)", StepParams::default()), ("all levels on the eigen path", eigen_path)]
    {
        let mut solver = PrioritySolver::new();
        for _ in 0..500 {
            let _ = run(&mut solver, &stack, &joints, &params);
        }
        let (mut dq, mut q_out) = (vec![0.0; n], vec![0.0; n]);
        let iterations = 5000;
        let mut best = f64::INFINITY;
        for _ in 0..5 {
            let start = std::time::Instant::now();
            for _ in 0..iterations {
                let info = solver.step(
                    std::hint::black_box(&stack),
                    &joints.q,
                    &joints.lo,
                    &joints.hi,
                    &joints.movable,
                    joints.posture.as_deref(),
                    &params,
                    &mut dq,
                    &mut q_out,
                );
                let _ = std::hint::black_box(info);
            }
            best = best.min(start.elapsed().as_secs_f64() * 1e6 / iterations as f64);
        }
        println!("{name}: {best:.2} us per step (best of 5 x {iterations})");
    }
}

/// Levels with more rows than degrees of freedom (a full marker set on one level) take the solver's
/// `Jt^T Jt` path; the step, the ranks and the priorities still match the null-space oracle (the
/// same 1e-9 relative tolerance), for every damping law, with a tall level first, in the middle or
/// last.
#[test]
fn tall_levels_match_the_oracle() {
    let mut rng = Rng(41);
    let damping_laws = [
        StepParams::default(),
        StepParams { damping: Damping::Continuous { max: 0.2, region: 1.5 }, ..StepParams::default() },
        StepParams { damping: Damping::Constant(0.1), ..StepParams::default() },
        StepParams { damping: Damping::Constant(0.0), ..StepParams::default() },
    ];
    for case_index in 0..120 {
        let n = rng.range(4, 14);
        let level_count = rng.range(1, 4);
        let tall = case_index % level_count.max(1);
        let levels = (0..level_count)
            .map(|i| {
                let m = if i == tall { rng.range(n + 1, 2 * n + 4) } else { rng.range(1, 4) };
                random_level(&mut rng, n, m)
            })
            .collect();
        let case = Case { n, levels };
        let params = damping_laws[case_index % damping_laws.len()];
        let mut solver = PrioritySolver::new();
        let stack = stack_of(&case, case.levels.len());
        let got = run(&mut solver, &stack, &Joints::free(case.n), &params);
        let expected = oracle_free(&case, case.levels.len(), None, &params);
        let scale = expected.dq.norm().max(1e-3);
        assert!(
            distance(&got.dq, expected.dq.as_slice()) <= 1e-9 * scale,
            "case {case_index} (n {n}, tall level {tall}, {:?}): |dq - oracle| = {:e}, |oracle| = {:e}",
            params.damping,
            distance(&got.dq, expected.dq.as_slice()),
            expected.dq.norm()
        );
        for i in 0..case.levels.len() {
            assert_eq!(solver.level_rank(i), expected.rank[i], "case {case_index}, level {i}: rank");
        }
    }
}
