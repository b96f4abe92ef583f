//! The strict-priority step against Baerlocher & Boulic's answer itself.
//!
//! `reference_step` is their joint-limit clamping loop written out again against nalgebra: every dof
//! starts free, each pass solves the levels in explicit null-space coordinates (`J N`, singular
//! values from one-sided Jacobi rotations on its columns, not the solver's Gram eigen-decomposition),
//! damps each singular value with the same law and thresholds the projector with the same rule, and
//! every free dof that the pass takes past a limit is clamped there for the next pass, until none
//! is. It shares with the solver only the specification: the damping law, the rank threshold and
//! the rounding floor below which a singular value carries no information.
//!
//! Random cases are small (3 to 8 dofs, levels of 1 to 3 rows), with entries scaled so that
//! restricted singular values fall inside the damping region as often as above it, near-dependent
//! rows, binding limits and a posture term; they come from a seeded SplitMix64 generator, so every
//! run sees the same cases.

use nalgebra::{DMatrix, DVector};
use primo::solver::priority::{Damping, PrioritySolver, StepInfo, StepParams};
use primo::solver::TaskStack;

#[path = "common/rng.rs"]
mod rng;
use rng::Rng;

#[derive(Clone, Debug)]
struct Level {
    jacobian: DMatrix<f64>,
    error: DVector<f64>,
}

/// One step's inputs.
#[derive(Clone, Debug)]
struct Problem {
    n: usize,
    levels: Vec<Level>,
    q: Vec<f64>,
    lo: Vec<f64>,
    hi: Vec<f64>,
    movable: Vec<bool>,
    posture: Option<Vec<f64>>,
    /// Whether some level has a near-dependent row (see `random_level`).
    near_dependent: bool,
}

impl Problem {
    fn unlimited(levels: Vec<Level>) -> Self {
        let n = levels[0].jacobian.ncols();
        Problem {
            n,
            levels,
            q: vec![0.0; n],
            lo: vec![f64::NEG_INFINITY; n],
            hi: vec![f64::INFINITY; n],
            movable: vec![true; n],
            posture: None,
            near_dependent: false,
        }
    }

    fn stack(&self) -> TaskStack {
        let mut stack = TaskStack::new(self.n);
        for (p, level) in self.levels.iter().enumerate() {
            stack.begin_level(p as u32 + 1);
            let m = level.jacobian.nrows();
            let (j, e) = stack.push_rows(m);
            for r in 0..m {
                for c in 0..self.n {
                    j[r * self.n + c] = level.jacobian[(r, c)];
                }
                e[r] = level.error[r];
            }
        }
        stack
    }
}

fn level(rows: usize, n: usize, entries: &[f64], error: &[f64]) -> Level {
    Level { jacobian: DMatrix::from_row_slice(rows, n, entries), error: DVector::from_column_slice(error) }
}

struct Solved {
    dq: Vec<f64>,
    info: StepInfo,
}

fn solve(problem: &Problem, params: &StepParams) -> Solved {
    let n = problem.n;
    let (mut dq, mut q_out) = (vec![f64::NAN; n], vec![f64::NAN; n]);
    let info = PrioritySolver::new().step(
        &problem.stack(),
        &problem.q,
        &problem.lo,
        &problem.hi,
        &problem.movable,
        problem.posture.as_deref(),
        params,
        &mut dq,
        &mut q_out,
    );
    Solved { dq, info }
}

fn distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt()
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

// ---------------------------------------------------------------------------------------------
// The reference.

/// The damping law of the specification, written out again here on purpose.
fn lambda_squared(damping: Damping, sigma: f64) -> f64 {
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

/// `M V = W` with `V` orthogonal and the columns of `W` mutually orthogonal (one-sided Jacobi
/// rotations until every pair's cosine is below 1e-15): the singular values are the column norms
/// of `W`, the right singular vectors the columns of `V`.
fn one_sided_jacobi(matrix: &DMatrix<f64>) -> (DMatrix<f64>, DMatrix<f64>) {
    let (m, d) = matrix.shape();
    let mut w = matrix.clone();
    let mut v = DMatrix::<f64>::identity(d, d);
    for _sweep in 0..100 {
        let mut rotated = false;
        for p in 0..d {
            for r in p + 1..d {
                let alpha = w.column(p).norm_squared();
                let beta = w.column(r).norm_squared();
                let gamma = w.column(p).dot(&w.column(r));
                if gamma == 0.0 || gamma.abs() <= 1e-15 * (alpha * beta).sqrt() {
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
                for row in 0..d {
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
    (w, v)
}

/// One solve of the hierarchy with the dofs of `free` free and the others moving by `fixed`:
/// Baerlocher & Boulic's recursion in null-space coordinates.
fn reference_pass(problem: &Problem, free: &[bool], fixed: &[f64], params: &StepParams) -> DVector<f64> {
    let n = problem.n;
    let free_dofs: Vec<usize> = (0..n).filter(|&j| free[j]).collect();
    let mut null = DMatrix::from_fn(n, free_dofs.len(), |r, c| if free_dofs[c] == r { 1.0 } else { 0.0 });
    let mut dq = DVector::from_column_slice(fixed);
    for level in &problem.levels {
        let d = null.ncols();
        if d == 0 {
            break;
        }
        let compensated = &level.error - &level.jacobian * &dq;
        let masked =
            DMatrix::from_fn(level.jacobian.nrows(), n, |r, c| if free[c] { level.jacobian[(r, c)] } else { 0.0 });
        // Singular values at or below this carry only rounding (the specification's floor).
        let noise = f64::EPSILON * n as f64 * masked.norm();
        let reduced = &level.jacobian * &null;
        let (w, v) = one_sided_jacobi(&reduced);
        let sigma: Vec<f64> = (0..d).map(|k| w.column(k).norm()).collect();
        let sigma_max = sigma.iter().cloned().fold(0.0, f64::max);
        let threshold = params.rank_abs.max(params.rank_rel * sigma_max);
        let mut z = DVector::zeros(d);
        let mut kept = Vec::new();
        for (k, &s) in sigma.iter().enumerate() {
            let lambda2 = lambda_squared(params.damping, s);
            let informative = s > noise;
            if informative && s >= threshold {
                // Part of the level's row space: removed from the null space below.
            } else {
                kept.push(k);
            }
            if informative && (lambda2 > 0.0 || s >= threshold) {
                // u_k = w_k / s, and the damped inverse s / (s^2 + lambda^2).
                let along = w.column(k).dot(&compensated) / s;
                z += v.column(k) * (along * s / (s * s + lambda2));
            }
        }
        dq += &null * z;
        let kept_vectors = DMatrix::from_fn(d, kept.len(), |r, c| v[(r, kept[c])]);
        null = &null * kept_vectors;
    }
    if let Some(target) = &problem.posture {
        let target = DVector::from_fn(n, |j, _| if free[j] { target[j] } else { 0.0 });
        dq += &null * (null.transpose() * target);
    }
    dq
}

/// Baerlocher & Boulic's clamping loop: all movable dofs free, then every free dof that the pass
/// takes past a limit is clamped there, until a pass violates none. Returns the step and the passes.
fn reference_step(problem: &Problem, params: &StepParams) -> (Vec<f64>, usize) {
    let n = problem.n;
    let mut free = problem.movable.clone();
    let mut fixed = vec![0.0; n];
    let mut passes = 0;
    loop {
        passes += 1;
        let dq = reference_pass(problem, &free, &fixed, params);
        let mut violated = false;
        for j in 0..n {
            if !free[j] {
                continue;
            }
            let value = problem.q[j] + dq[j];
            let limit = if value < problem.lo[j] {
                problem.lo[j]
            } else if value > problem.hi[j] {
                problem.hi[j]
            } else {
                continue;
            };
            free[j] = false;
            fixed[j] = limit - problem.q[j];
            violated = true;
        }
        if !violated {
            return (dq.as_slice().to_vec(), passes);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Random problems.

/// A level of `m` rows whose entries are uniform in `[-scale, scale]`; in some, one row is a
/// combination of the others (or of the first level's rows) plus a perturbation of `1e-2` to
/// `1e-7` of the scale, which puts a restricted singular value near it.
fn random_level(rng: &mut Rng, n: usize, m: usize, scale: f64, above: Option<&Level>) -> (Level, bool) {
    let mut jacobian = DMatrix::from_fn(m, n, |_, _| rng.uniform(-scale, scale));
    let error = DVector::from_fn(m, |_, _| rng.uniform(-0.05, 0.05));
    let near_dependent = rng.unit() < 0.4;
    if near_dependent {
        let source = match above {
            Some(level) if rng.unit() < 0.5 => level.jacobian.clone(),
            _ => jacobian.rows(0, m.saturating_sub(1).max(1)).into_owned(),
        };
        let perturbation = scale * 10f64.powf(rng.uniform(-7.0, -2.0));
        let mut row = DVector::zeros(n).transpose();
        for r in 0..source.nrows() {
            row += source.row(r) * rng.uniform(-1.0, 1.0);
        }
        for c in 0..n {
            row[c] += perturbation * rng.uniform(-1.0, 1.0);
        }
        jacobian.set_row(m - 1, &row);
    }
    (Level { jacobian, error }, near_dependent)
}

/// A random problem: 3 to 8 dofs, 1 to 3 levels of 1 to 3 rows. One in four is roomy (one or two
/// levels of one row each, entries above the damping region, so that the null space left can stop
/// clamped dofs); the others scale their levels from well inside the default damping region (0.05)
/// to well above it.
fn random_problem(rng: &mut Rng) -> Problem {
    let n = rng.range(3, 8);
    let roomy = rng.unit() < 0.25;
    let level_count = if roomy { rng.range(1, 2) } else { rng.range(1, 3) };
    let mut levels: Vec<Level> = Vec::new();
    let mut near_dependent = false;
    for _ in 0..level_count {
        let (m, scale) = if roomy {
            (1, 10f64.powf(rng.uniform(0.0, 0.5)))
        } else {
            (rng.range(1, 3), 10f64.powf(rng.uniform(-2.0, 0.5)))
        };
        let (next, near) = random_level(rng, n, m, scale, levels.first());
        near_dependent |= near;
        levels.push(next);
    }
    let mut problem = Problem::unlimited(levels);
    problem.near_dependent = near_dependent;
    problem.q = (0..n).map(|_| rng.uniform(-1.0, 1.0)).collect();
    for j in 0..n {
        match rng.range(0, 3) {
            0 => {}
            1 => {
                problem.lo[j] = problem.q[j] - rng.uniform(0.0, 0.1);
                problem.hi[j] = problem.q[j] + rng.uniform(0.0, 0.1);
            }
            _ => {
                // A dof resting on a limit, as the previous clamped step leaves it.
                problem.lo[j] = problem.q[j] - rng.uniform(0.0, 0.1) * f64::from(u8::from(rng.unit() < 0.5));
                problem.hi[j] = problem.lo[j] + rng.uniform(0.0, 0.2);
                problem.q[j] = if rng.unit() < 0.5 { problem.lo[j] } else { problem.hi[j] };
            }
        }
    }
    if rng.unit() < 0.2 {
        problem.movable[rng.range(0, n - 1)] = false;
    }
    if rng.unit() < 0.5 {
        problem.posture = Some((0..n).map(|_| rng.uniform(-0.3, 0.3)).collect());
    }
    problem
}

const DAMPING_LAWS: [StepParams; 4] = [
    StepParams { damping: Damping::Continuous { max: 0.05, region: 0.05 }, rank_abs: 1e-6, rank_rel: 1e-7 },
    StepParams { damping: Damping::Continuous { max: 0.2, region: 0.5 }, rank_abs: 1e-6, rank_rel: 1e-7 },
    StepParams { damping: Damping::Constant(0.03), rank_abs: 1e-6, rank_rel: 1e-7 },
    StepParams { damping: Damping::Constant(0.0), rank_abs: 1e-6, rank_rel: 1e-7 },
];

/// Whether some free dof of the reference's answer ends within `margin` of a limit it did not
/// clamp: there the clamping loop's decision is a matter of rounding, and two correct
/// implementations may take different branches.
fn on_a_knife_edge(problem: &Problem, dq: &[f64], margin: f64) -> bool {
    (0..problem.n).any(|j| {
        let value = problem.q[j] + dq[j];
        let near_lo = (value - problem.lo[j]).abs() <= margin && value != problem.lo[j];
        let near_hi = (value - problem.hi[j]).abs() <= margin && value != problem.hi[j];
        near_lo || near_hi
    })
}

// ---------------------------------------------------------------------------------------------
// The two constructed cases of issue 19.

/// One level `J = [0.024, 0.018, 0]` (singular value 0.03, inside the default damping region),
/// `dx = 0.01`, upper limit 0.05 on dof 0. Baerlocher & Boulic's loop clamps dof 0 and solves again,
/// damped: `dq = [0.05, 0.0634..., 0]`. A null-space clamp would keep the first pass's motion of the
/// level and give 2.1 times that along the near-singular direction (`[0.05, 0.1333, 0]`).
#[test]
fn damped_level_clamp_takes_the_full_pass() {
    let mut problem = Problem::unlimited(vec![level(1, 3, &[0.024, 0.018, 0.0], &[0.01])]);
    problem.hi[0] = 0.05;
    let params = StepParams::default();
    let got = solve(&problem, &params);
    let (expected, passes) = reference_step(&problem, &params);
    // The closed form of the second pass: J' = [0, 0.018, 0], sigma = 0.018, damped gain
    // sigma / region^2, task left 0.01 - 0.024 * 0.05.
    let sigma = 0.018;
    let gain = sigma / (sigma * sigma + lambda_squared(params.damping, sigma));
    let closed_form = [0.05, gain * (0.01 - 0.024 * 0.05), 0.0];
    assert_eq!(passes, 2);
    assert!(distance(&expected, &closed_form) <= 1e-15, "reference {expected:?} vs {closed_form:?}");
    assert!(
        distance(&got.dq, &closed_form) <= 1e-12,
        "dq = {:?}, Baerlocher & Boulic give {closed_form:?} (null-space clamps: {})",
        got.dq,
        got.info.clamped_in_null_space
    );
    assert!((got.dq[1] - 0.0634).abs() < 1e-4);
}

/// `J = [1, 1]`, `dx = 0.1`, lower limit 0 on dof 0. The free pass's answer, the minimum-norm
/// `[0.05, 0.05]`, respects the limit, so it is the step whether dof 0 sits exactly on its limit
/// or a hair above it (a start that held dofs resting on a limit gave `[0, 0.1]` at `q0 = 0`).
#[test]
fn dof_resting_on_a_limit_gets_the_minimum_norm_step() {
    let params = StepParams::default();
    for q0 in [0.0, 1e-300, 1e-12, 1e-3] {
        let mut problem = Problem::unlimited(vec![level(1, 2, &[1.0, 1.0], &[0.1])]);
        problem.lo[0] = 0.0;
        problem.q[0] = q0;
        let got = solve(&problem, &params);
        assert!(distance(&got.dq, &[0.05, 0.05]) <= 1e-15, "q0 = {q0:e}: dq = {:?}", got.dq);
        assert_eq!(got.info.clamped, 0, "q0 = {q0:e}");
    }
}

// ---------------------------------------------------------------------------------------------
// Properties.

/// The step equals Baerlocher & Boulic's own loop (`reference_step`, all dofs free at the start) to
/// 1e-9 relative, over random small problems with damped levels, near-dependent rows, binding limits
/// (a third of the limited dofs resting on one), immovable dofs and a posture term, under continuous
/// damping (two laws), constant damping and none. Cases where a dof of the answer ends within 1e-9
/// of a limit it was not clamped to are skipped (the branch there is rounding) and counted; the test
/// also checks that clamps, extra passes and null-space clamps all occurred, so it covers the loop.
#[test]
fn step_equals_baerlocher_boulic_clamping_loop() {
    let mut rng = Rng(1901);
    let (mut compared, mut skipped, mut clamped, mut extra_passes, mut in_null_space) = (0, 0, 0, 0, 0);
    let mut ill_conditioned = 0;
    let mut worst = 0.0f64;
    for case_index in 0..4000 {
        let problem = random_problem(&mut rng);
        let params = DAMPING_LAWS[case_index % DAMPING_LAWS.len()];
        let (expected, passes) = reference_step(&problem, &params);
        if on_a_knife_edge(&problem, &expected, 1e-9) {
            skipped += 1;
            continue;
        }
        // Undamped, a restricted singular value just above the rank threshold gives a step of
        // about |dx| / sigma_min, and both implementations solve it to only about
        // `eps * condition^2`: such steps are conditioned beyond 1e-9 and are counted, not compared.
        if params.damping == Damping::Constant(0.0) && norm(&expected) > 1.0 {
            ill_conditioned += 1;
            continue;
        }
        let got = solve(&problem, &params);
        assert!(got.info.finite, "case {case_index}");
        let scale = norm(&expected).max(1e-3);
        let difference = distance(&got.dq, &expected);
        worst = worst.max(difference / scale);
        assert!(
            difference <= 1e-9 * scale,
            "case {case_index} ({:?}): |dq - reference| = {difference:e} (|reference| {scale:e}, {passes} \
             reference passes, solver {:?})\n dq = {:?}\n reference = {expected:?}\n{problem:?}",
            params.damping,
            got.info,
            got.dq
        );
        compared += 1;
        clamped += usize::from(got.info.clamped > 0);
        extra_passes += usize::from(passes > 1);
        in_null_space += usize::from(got.info.clamped_in_null_space > 0);
    }
    eprintln!(
        "compared {compared}, skipped {skipped} on a knife edge and {ill_conditioned} undamped ill-conditioned, \
         {clamped} with clamps, {extra_passes} with more than one reference pass, {in_null_space} with \
         null-space clamps; worst relative difference {worst:e}"
    );
    assert!(ill_conditioned * 10 < compared, "too many ill-conditioned cases ({ill_conditioned})");
    assert!(skipped * 50 < compared, "too many knife-edge cases ({skipped})");
    assert!(clamped > 800 && extra_passes > 800, "limits rarely bound ({clamped}, {extra_passes})");
    assert!(in_null_space > 20, "null-space clamps rarely taken ({in_null_space}): the shortcut is untested");
}

/// Permuting the tasks (rows) within a level changes the step by at most 1e-12 relative (1e-9 when a
/// row is near-dependent): a level is one least-squares problem, whatever order its rows come in.
/// Random problems as above, limits included, every damping law.
#[test]
fn order_of_tasks_within_a_level_does_not_matter() {
    let mut rng = Rng(1902);
    let mut permuted_levels = 0;
    for case_index in 0..1500 {
        let problem = random_problem(&mut rng);
        let params = DAMPING_LAWS[case_index % DAMPING_LAWS.len()];
        let base = solve(&problem, &params);
        let mut shuffled = problem.clone();
        for level in &mut shuffled.levels {
            let m = level.jacobian.nrows();
            if m < 2 {
                continue;
            }
            // A random rotation of the rows (every permutation of up to 3 rows is reachable with the
            // reversal below).
            let shift = rng.range(1, m - 1);
            let reverse = rng.unit() < 0.5;
            let order: Vec<usize> = (0..m).map(|r| (r + shift) % m).collect();
            let order: Vec<usize> = if reverse { order.into_iter().rev().collect() } else { order };
            let jacobian = DMatrix::from_fn(m, problem.n, |r, c| level.jacobian[(order[r], c)]);
            let error = DVector::from_fn(m, |r, _| level.error[order[r]]);
            *level = Level { jacobian, error };
            permuted_levels += 1;
        }
        let (expected, _) = reference_step(&problem, &params);
        if on_a_knife_edge(&problem, &expected, 1e-9) {
            continue;
        }
        let other = solve(&shuffled, &params);
        let difference = distance(&base.dq, &other.dq);
        // A near-dependent row puts a restricted singular value near the rank threshold, whose
        // basis direction (and so every lower level) carries rounding of `eps * sigma_max / sigma`.
        let tolerance = if problem.near_dependent { 1e-9 } else { 1e-12 };
        assert!(
            difference <= tolerance * norm(&base.dq).max(1e-3),
            "case {case_index} ({:?}): permuting rows moved dq by {difference:e}",
            params.damping
        );
    }
    assert!(permuted_levels > 1000);
}

/// A single level is damped least squares in closed form: `dq = J^T (J J^T + lambda^2 I)^-1 dx`
/// under constant damping, and `dq = J^+ dx` under continuous damping when every singular value is
/// above the region (both to 1e-12 relative), for random full-row-rank `J` (1 to 4 rows, 4 to 9
/// dofs).
#[test]
fn single_level_matches_damped_least_squares_closed_form() {
    let mut rng = Rng(1903);
    let mut continuous_cases = 0;
    for case_index in 0..600 {
        let n = rng.range(4, 9);
        let m = rng.range(1, 4);
        let scale = 10f64.powf(rng.uniform(-1.0, 0.5));
        let jacobian = DMatrix::from_fn(m, n, |_, _| rng.uniform(-scale, scale));
        let error = DVector::from_fn(m, |_, _| rng.uniform(-0.1, 0.1));
        let problem = Problem::unlimited(vec![Level { jacobian: jacobian.clone(), error: error.clone() }]);
        let gram = &jacobian * jacobian.transpose();
        let (params, expected) = if case_index % 2 == 0 {
            let lambda = 10f64.powf(rng.uniform(-3.0, 0.0));
            let shifted = &gram + DMatrix::<f64>::identity(m, m) * (lambda * lambda);
            let dual = shifted.cholesky().expect("positive definite").solve(&error);
            (StepParams { damping: Damping::Constant(lambda), ..StepParams::default() }, jacobian.transpose() * dual)
        } else {
            let sigma_min = gram.clone().symmetric_eigen().eigenvalues.min().max(0.0).sqrt();
            if sigma_min < 0.06 {
                continue;
            }
            continuous_cases += 1;
            let dual = gram.cholesky().expect("positive definite").solve(&error);
            (StepParams::default(), jacobian.transpose() * dual)
        };
        let got = solve(&problem, &params);
        let difference = distance(&got.dq, expected.as_slice());
        assert!(
            difference <= 1e-12 * expected.norm().max(1e-6),
            "case {case_index} ({:?}): |dq - closed form| = {difference:e}",
            params.damping
        );
    }
    assert!(continuous_cases > 100, "too few undamped continuous cases ({continuous_cases})");
}

/// A sweep of one restricted singular value from 1 down to 1e-9, through the damping region (0.05)
/// and the rank threshold (1e-6). Level 1 is `[[1, 0, 0], [0, s, s]]` (singular values 1 and
/// `sigma = sqrt(2) s`, the weak one along `v = (0, 1, 1) / sqrt(2)`), level 2 is `[0, 1, 0]`, all
/// errors 0.01.
///
/// - Above the threshold level 1 moves by `g(sigma) dx` along `v` (`g` the damped gain) and level 2,
///   restricted to `(0, 1, -1)`, compensates its share of that, so `dq = (dx, dx, sqrt(2) g dx - dx)`:
///   `g` is Lipschitz with constant `1 / region^2` under the default law (`sigma / region^2` inside
///   the region, `1 / sigma` outside), so between neighbouring samples `dq` may change by at most
///   `2 dx |delta s| / region^2`, and level 1's achieved motion `sigma g dx` by
///   `2 sqrt(2) dx |delta s| / region`.
/// - Below the threshold level 1 leaves `v` to level 2: that one jump is by design (strict priority
///   with a rank threshold), and bounded by the damping: one unit of level-2 error moves the joints
///   by at most `max_gain` (20), and level 1's achieved motion by `sigma` times that.
///
/// Every sample also equals the reference loop.
#[test]
fn sweeping_a_singular_value_through_the_damping_region_and_rank_threshold() {
    let params = StepParams::default();
    let Damping::Continuous { region, .. } = params.damping else { unreachable!("default is continuous") };
    let dx = 0.01;
    let steps = 4000;
    let mut previous: Option<(f64, Vec<f64>)> = None;
    let mut crossings = 0;
    let mut largest_jump = 0.0f64;
    for k in 0..=steps {
        let s = 10f64.powf(-9.0 * k as f64 / steps as f64);
        let problem = Problem::unlimited(vec![
            level(2, 3, &[1.0, 0.0, 0.0, 0.0, s, s], &[dx, dx]),
            level(1, 3, &[0.0, 1.0, 0.0], &[dx]),
        ]);
        let got = solve(&problem, &params);
        let (expected, _) = reference_step(&problem, &params);
        assert!(distance(&got.dq, &expected) <= 1e-9 * norm(&expected), "s = {s:e}: differs from the reference");
        if let Some((s_before, dq_before)) = &previous {
            let change = distance(&got.dq, dq_before);
            let delta = s_before - s;
            let sigma = |s: f64| 2f64.sqrt() * s;
            let crossed = (sigma(*s_before) >= params.rank_abs) != (sigma(s) >= params.rank_abs);
            crossings += usize::from(crossed);
            let jump = if crossed { params.damping.max_gain() * dx } else { 0.0 };
            if crossed {
                largest_jump = largest_jump.max(change);
            }
            let allowed = 2.0 * dx * delta / (region * region) * (1.0 + 1e-9) + jump + 1e-15;
            assert!(change <= allowed, "s {s_before:e} -> {s:e}: dq changed by {change:e}, allowed {allowed:e}");
            let level1_before = [dq_before[0], s_before * (dq_before[1] + dq_before[2])];
            let level1_now = [got.dq[0], s * (got.dq[1] + got.dq[2])];
            let achieved = distance(&level1_before, &level1_now);
            let allowed = 2.0 * 2f64.sqrt() * dx * delta / region * (1.0 + 1e-9) + sigma(*s_before) * jump + 1e-15;
            assert!(achieved <= allowed, "s {s_before:e} -> {s:e}: level 1's motion changed by {achieved:e}");
        }
        previous = Some((s, got.dq));
    }
    assert_eq!(crossings, 1);
    // The jump at the threshold is real (level 2 takes the direction over), so the allowance is needed.
    assert!(largest_jump > 1e-3, "no jump at the rank threshold ({largest_jump:e})");
}

/// Sweeping `q` across a limit: wherever the free pass respects the limits the step is that pass's,
/// so it is continuous as `q` arrives on the limit. Random problems with every dof on a limit
/// (exactly, then `1e-300` and `1e-13` inside it): the three steps agree to 1e-9 relative whenever
/// the reference's clamped set is the same for all three.
#[test]
fn step_is_continuous_as_q_arrives_on_a_limit() {
    let mut rng = Rng(1904);
    let params = StepParams::default();
    let mut compared = 0;
    for case_index in 0..1500 {
        let mut problem = random_problem(&mut rng);
        for j in 0..problem.n {
            problem.lo[j] = problem.q[j] - if rng.unit() < 0.5 { 0.0 } else { 0.1 };
            problem.hi[j] = problem.lo[j] + 0.1;
        }
        let variants: Vec<Problem> = [0.0, 1e-300, 1e-13]
            .iter()
            .map(|&inside| {
                let mut variant = problem.clone();
                for j in 0..variant.n {
                    variant.q[j] =
                        if variant.q[j] == variant.lo[j] { variant.lo[j] + inside } else { variant.hi[j] - inside };
                }
                variant
            })
            .collect();
        let references: Vec<(Vec<f64>, usize)> = variants.iter().map(|v| reference_step(v, &params)).collect();
        if references.iter().zip(&variants).any(|((dq, _), v)| on_a_knife_edge(v, dq, 1e-9)) {
            continue;
        }
        let steps: Vec<Vec<f64>> = variants.iter().map(|v| solve(v, &params).dq).collect();
        let scale = norm(&steps[0]).max(1e-3);
        for (variant, step) in steps.iter().enumerate().skip(1) {
            let difference = distance(step, &steps[0]);
            assert!(
                difference <= 1e-9 * scale + 1e-12,
                "case {case_index}: q on the limit vs variant {variant}: dq differs by {difference:e}"
            );
        }
        compared += 1;
    }
    assert!(compared > 1000, "too few comparable cases ({compared})");
}

/// Tall levels, more rows than dofs as a full marker set on one level makes them: 123 x 50
/// Jacobians whose columns are scaled from 1 down to about 3e-3 (so that several singular values
/// fall inside the damping region) with every ninth column zero (a dof no marker moves), alone or
/// below a 3-row level, with binding limits on a third of the dofs and a posture term in half the
/// cases, under both continuous laws and constant damping. The solver takes these levels to its
/// normal-matrix path; the step equals the reference loop's to 1e-9 relative.
#[test]
fn tall_levels_match_the_reference() {
    let mut rng = Rng(1905);
    let laws = [DAMPING_LAWS[0], DAMPING_LAWS[1], DAMPING_LAWS[2]];
    let (mut compared, mut damped, mut clamped, mut below_a_level) = (0, 0, 0, 0);
    let mut worst = 0.0f64;
    for case_index in 0..18 {
        let (n, m) = (50, 123);
        let params = laws[case_index % laws.len()];
        let column_scale: Vec<f64> =
            (0..n).map(|c| if c % 9 == 4 { 0.0 } else { 10f64.powf(rng.uniform(-2.5, 0.0)) }).collect();
        let tall = Level {
            jacobian: DMatrix::from_fn(m, n, |_, c| rng.uniform(-0.3, 0.3) * column_scale[c]),
            error: DVector::from_fn(m, |_, _| rng.uniform(-0.05, 0.05)),
        };
        let region = match params.damping {
            Damping::Continuous { region, .. } => region,
            Damping::Constant(_) => f64::INFINITY,
        };
        let singular_values = tall.jacobian.clone().svd(false, false).singular_values;
        damped += usize::from(singular_values.iter().any(|&s| s > 1e-12 && s < region));
        let levels = if case_index % 2 == 1 {
            below_a_level += 1;
            let top = Level {
                jacobian: DMatrix::from_fn(3, n, |_, _| rng.uniform(-1.0, 1.0)),
                error: DVector::from_fn(3, |_, _| rng.uniform(-0.05, 0.05)),
            };
            vec![top, tall]
        } else {
            vec![tall]
        };
        let mut problem = Problem::unlimited(levels);
        for j in 0..n {
            if rng.unit() < 0.33 {
                problem.lo[j] = -rng.uniform(0.002, 0.05);
                problem.hi[j] = rng.uniform(0.002, 0.05);
            }
        }
        if case_index % 4 < 2 {
            problem.posture = Some((0..n).map(|_| rng.uniform(-0.3, 0.3)).collect());
        }
        let (expected, passes) = reference_step(&problem, &params);
        if on_a_knife_edge(&problem, &expected, 1e-9) {
            continue;
        }
        let got = solve(&problem, &params);
        assert!(got.info.finite, "case {case_index}");
        let scale = norm(&expected).max(1e-3);
        let difference = distance(&got.dq, &expected);
        worst = worst.max(difference / scale);
        assert!(
            difference <= 1e-9 * scale,
            "case {case_index} ({:?}, {} levels): |dq - reference| = {difference:e} (|reference| {scale:e}, \
             {passes} reference passes, solver {:?})",
            params.damping,
            problem.levels.len(),
            got.info
        );
        compared += 1;
        clamped += usize::from(got.info.clamped > 0);
    }
    eprintln!(
        "tall levels: compared {compared}, {damped} with damped singular values, {clamped} with clamps, \
         {below_a_level} below another level; worst relative difference {worst:e}"
    );
    assert!(compared >= 16, "too many knife-edge cases ({compared} compared)");
    assert!(damped >= 10 && clamped >= 8, "damping ({damped}) or limits ({clamped}) rarely acted");
}

/// A clamping pass resumes at the first level that moves a dof clamped just before it, keeping the
/// levels above from the previous pass. Random problems whose first level leaves some dofs out
/// (zero columns) and whose limits are only on those dofs, so that every clamp is taken below the
/// first level: the step equals the reference loop's to 1e-9 relative.
#[test]
fn clamping_passes_resumed_below_the_first_level_match_the_reference() {
    let mut rng = Rng(1906);
    let (mut compared, mut resumed) = (0, 0);
    for case_index in 0..1500 {
        let n = rng.range(4, 8);
        let support = rng.range(1, n - 2);
        let params = DAMPING_LAWS[case_index % DAMPING_LAWS.len()];
        let top_rows = rng.range(1, support.min(2));
        let top_scale = 10f64.powf(rng.uniform(-1.0, 0.5));
        let top =
            Level {
                jacobian: DMatrix::from_fn(top_rows, n, |_, c| {
                    if c < support {
                        rng.uniform(-top_scale, top_scale)
                    } else {
                        0.0
                    }
                }),
                error: DVector::from_fn(top_rows, |_, _| rng.uniform(-0.05, 0.05)),
            };
        let mut levels = vec![top];
        for _ in 0..rng.range(1, 2) {
            let (rows, scale) = (rng.range(1, 3), 10f64.powf(rng.uniform(-2.0, 0.5)));
            let (next, _) = random_level(&mut rng, n, rows, scale, None);
            levels.push(next);
        }
        let mut problem = Problem::unlimited(levels);
        problem.q = (0..n).map(|_| rng.uniform(-1.0, 1.0)).collect();
        for j in support..n {
            problem.lo[j] = problem.q[j] - rng.uniform(0.0, 0.05);
            problem.hi[j] = problem.q[j] + rng.uniform(0.0, 0.05);
        }
        if rng.unit() < 0.5 {
            problem.posture = Some((0..n).map(|_| rng.uniform(-0.3, 0.3)).collect());
        }
        let (expected, passes) = reference_step(&problem, &params);
        if on_a_knife_edge(&problem, &expected, 1e-9)
            || (params.damping == Damping::Constant(0.0) && norm(&expected) > 1.0)
        {
            continue;
        }
        let got = solve(&problem, &params);
        let scale = norm(&expected).max(1e-3);
        let difference = distance(&got.dq, &expected);
        assert!(
            difference <= 1e-9 * scale,
            "case {case_index} ({:?}): |dq - reference| = {difference:e} ({passes} reference passes, solver {:?})",
            params.damping,
            got.info
        );
        compared += 1;
        resumed += usize::from(got.info.passes > 1);
    }
    eprintln!("compared {compared}, {resumed} with a resumed pass");
    assert!(compared > 1200 && resumed > 300, "compared {compared}, resumed {resumed}");
}
