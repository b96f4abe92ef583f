//! The symmetric eigen-decomposition of the priority solver's small Gram matrices: Householder
//! tridiagonal reduction and the implicit QL method, with cyclic Jacobi above [`QL_MAX`] rows and as
//! the tests' independent reference. Like the kernels of [`super::linalg`], it works on row-major
//! `f64` slices, allocates nothing and keeps the order of every sum fixed by the sizes alone.

#[cfg(target_arch = "x86_64")]
use super::linalg::avx2;
use super::linalg::{all_finite, dot, fast_simd, norm, scale};

/// Machine epsilon of `f64`, the unit in the tolerances below.
const EPS: f64 = f64::EPSILON;

/// Sweeps of the Jacobi eigen-solver before it gives up. Cyclic Jacobi converges quadratically; a
/// 64 x 64 matrix needs about 10 sweeps, so this cap only stops pathological (non-finite) input.
const MAX_JACOBI_SWEEPS: usize = 40;

/// Largest matrix [`symmetric_eigen`] decomposes with the tridiagonal QL method (its scratch lives
/// on the stack); larger ones go to the cyclic Jacobi method.
const QL_MAX: usize = 512;

/// Eigen-decomposition of a small symmetric matrix.
///
/// `a` is `m x m`, row-major, full symmetric storage; it is destroyed. On return `values[..m]` holds
/// the eigenvalues in decreasing order and, when `vectors` is given, its row `k` (`m x m`, row-major)
/// the unit eigenvector of `values[k]`, so `A = sum_k values[k] v_k v_k^T`. Returns the number of
/// QL iterations (Jacobi sweeps above 64 rows).
///
/// Householder reduction to tridiagonal form (EISPACK `tred2`, or for up to 16 rows the same
/// reduction on fixed-width rows, [`tridiagonalize_small`]), then the implicit QL method with
/// Wilkinson-type shifts (EISPACK `tql2`, as in JAMA): about `9 m^3` flops with the vectors, several
/// times fewer than the five to eight cyclic Jacobi sweeps a near-singular Gram matrix needs. Both
/// are backward stable (every eigenvalue within about `eps |A|` of the exact one) and return vectors
/// orthonormal to working precision, clustered and zero eigenvalues included. The vectors are
/// accumulated as rows, so every plane rotation updates two contiguous rows.
///
/// A matrix whose largest entry is outside `[1e-100, 1e100]` is decomposed scaled by a power of
/// two (exact), since the QL iteration forms products of two off-diagonal entries that would
/// underflow (a Gram matrix with entries around `1e-200` came out with eigenvalues wrong in the
/// second digit) or overflow.
pub fn symmetric_eigen(a: &mut [f64], m: usize, vectors: Option<&mut [f64]>, values: &mut [f64]) -> usize {
    let matrix = &mut a[..m * m];
    let finite = all_finite(matrix);
    let largest = matrix.iter().fold(0.0f64, |l, v| l.max(v.abs()));
    if finite && largest > 0.0 && !(1e-100..=1e100).contains(&largest) {
        let exponent = largest.log2().round() as i32;
        let (down, up) = (2f64.powi(-exponent), 2f64.powi(exponent));
        scale(down, matrix);
        let iterations = symmetric_eigen(matrix, m, vectors, values);
        scale(up, &mut values[..m]);
        return iterations;
    }
    if m > QL_MAX {
        return jacobi_eigen(a, m, vectors, values);
    }
    // The subdiagonal's scratch: a small array for the usual level sizes, so that the common call
    // does not clear 4 KiB of stack, a cost comparable to the decomposition of a small level.
    if m <= QL_SMALL {
        let mut e_store = [0.0f64; QL_SMALL];
        symmetric_eigen_ql(a, m, vectors, values, &mut e_store[..m], finite)
    } else {
        let mut e_store = [0.0f64; QL_MAX];
        symmetric_eigen_ql(a, m, vectors, values, &mut e_store[..m], finite)
    }
}

/// Levels up to this many rows take [`symmetric_eigen`]'s small scratch.
const QL_SMALL: usize = 32;

fn symmetric_eigen_ql(
    a: &mut [f64],
    m: usize,
    vectors: Option<&mut [f64]>,
    values: &mut [f64],
    e: &mut [f64],
    finite: bool,
) -> usize {
    let a = &mut a[..m * m];
    let d = &mut values[..m];
    if m == 0 {
        return 0;
    }
    // a then holds the transformation of the tridiagonal reduction, its basis vectors as rows.
    // Finite and (after symmetric_eigen's scaling) with its largest entry within [1e-100, 1e100]
    // or zero, so the small reduction's unscaled sums of squares neither overflow nor underflow.
    if m <= SMALL_TRIDIAGONAL && finite {
        match m {
            0..=8 => tridiagonalize_small::<8>(a, m, d, e),
            9..=12 => tridiagonalize_small::<12>(a, m, d, e),
            _ => tridiagonalize_small::<16>(a, m, d, e),
        }
    } else if finite {
        tridiagonalize_rows(a, m, d, e);
    } else {
        tridiagonalize(a, m, d, e);
    }
    let want = vectors.is_some();
    let iterations = tridiagonal_ql(a, m, d, e, want);
    // Selection sort, decreasing; ties keep index order. m is small and the sort is deterministic.
    for i in 0..m {
        let mut best = i;
        for j in i + 1..m {
            if d[j] > d[best] {
                best = j;
            }
        }
        if best != i {
            d.swap(i, best);
            if want {
                let (head, tail) = a.split_at_mut(best * m);
                head[i * m..(i + 1) * m].swap_with_slice(&mut tail[..m]);
            }
        }
    }
    if let Some(v) = vectors {
        v[..m * m].copy_from_slice(a);
    }
    iterations
}

/// Largest matrix that [`tridiagonalize_small`] reduces (above it, [`tridiagonalize`]).
const SMALL_TRIDIAGONAL: usize = 16;

/// `a . b` over `W` lanes with four partial sums (one four-lane accumulator), in a fixed order.
/// [`dot`] computes the same sum for slices, but through its run-time SIMD dispatch and remainder
/// loop; with the lane count a compile-time constant the compiler unrolls this one completely, which
/// matters inside the small eigen solver's inner loops (see `docs/solver.md`).
#[inline(always)]
fn dot_lanes<const W: usize>(a: &[f64; W], b: &[f64; W]) -> f64 {
    let mut s = [0.0f64; 4];
    for c in (0..W).step_by(4) {
        for (l, sl) in s.iter_mut().enumerate() {
            *sl += a[c + l] * b[c + l];
        }
    }
    (s[0] + s[2]) + (s[1] + s[3])
}

/// [`tridiagonalize`]'s contract for `m <= W` (`W` a multiple of four): the same reduction order
/// (last row first, so the tridiagonal form has the structure the QL iteration expects), by
/// Householder reflections on rows of `W` lanes.
///
/// EISPACK's `tred2` walks triangular rows of every length from 1 to `m - 1`, one scalar chain
/// each. Here every row operation runs over all `W` lanes (entries outside the active block are
/// zero, or masked), so the compiler vectorises it with a fixed trip count and no remainder, which
/// outweighs the wasted lanes at the sizes of a level (see `docs/solver.md`). Row `k`'s reflection
/// `H = I - beta v v^T` takes `x = A[k][..k]` to `alpha e_(k-1)` (`alpha = -sign(x_(k-1)) |x|`,
/// `v = x - alpha e_(k-1)`, `beta = 1 / (|x|^2 + |x_(k-1)| |x|)`), and the active block becomes
/// `A - v q^T - q v^T` with `p = beta A v` and `q = p - (beta / 2) (p . v) v` (Golub & Van Loan,
/// Matrix Computations, section 8.3.1). The sums of squares are not scaled: the caller passes only
/// finite matrices whose largest entry is within `[1e-100, 1e100]`.
fn tridiagonalize_small<const W: usize>(v: &mut [f64], m: usize, d: &mut [f64], e: &mut [f64]) {
    debug_assert!(m <= W && W % 4 == 0 && m > 0);
    let mut a = [[0.0f64; W]; W];
    for (row, source) in a.iter_mut().zip(v.chunks_exact(m)) {
        row[..m].copy_from_slice(source);
    }
    let mut reflectors = [[0.0f64; W]; W];
    let mut betas = [0.0f64; W];
    for k in (2..m).rev() {
        d[k] = a[k][k];
        let mut x = [0.0f64; W];
        for (c, xc) in x.iter_mut().enumerate() {
            *xc = if c < k { a[k][c] } else { 0.0 };
        }
        let pivot = x[k - 1];
        if x[..k - 1].iter().all(|&t| t == 0.0) {
            // Already tridiagonal in this row: no reflection.
            e[k] = pivot;
            continue;
        }
        let xx = dot_lanes(&x, &x);
        let norm = xx.sqrt();
        let alpha = if pivot > 0.0 { -norm } else { norm };
        x[k - 1] = pivot - alpha;
        let beta = 1.0 / (xx + pivot.abs() * norm);
        e[k] = alpha;
        // p = beta A v over the active rows, two rows at a time (two accumulators).
        let (mut p0, mut p1) = ([0.0f64; W], [0.0f64; W]);
        let mut j = 0;
        while j + 1 < k {
            let (v0, v1) = (x[j], x[j + 1]);
            let (r0, r1) = (&a[j], &a[j + 1]);
            for c in 0..W {
                p0[c] += v0 * r0[c];
                p1[c] += v1 * r1[c];
            }
            j += 2;
        }
        if j < k {
            let (v0, r0) = (x[j], &a[j]);
            for c in 0..W {
                p0[c] += v0 * r0[c];
            }
        }
        let mut p = [0.0f64; W];
        for c in 0..W {
            p[c] = if c < k { (p0[c] + p1[c]) * beta } else { 0.0 };
        }
        let half = 0.5 * beta * dot_lanes(&p, &x);
        let mut q = [0.0f64; W];
        for c in 0..W {
            q[c] = p[c] - half * x[c];
        }
        for (row, (&vj, &qj)) in a.iter_mut().zip(x.iter().zip(&q)).take(k) {
            for c in 0..W {
                row[c] -= vj * q[c] + qj * x[c];
            }
        }
        reflectors[k] = x;
        betas[k] = beta;
    }
    d[0] = a[0][0];
    if m >= 2 {
        d[1] = a[1][1];
        e[1] = a[1][0];
    }
    e[0] = 0.0;
    // The transformation's basis vectors as rows: Q^T = H_2 H_3 ... H_(m-1) (each H symmetric),
    // applied to the identity from the left, last reflection first.
    let mut w = [[0.0f64; W]; W];
    for (i, row) in w.iter_mut().enumerate().take(m) {
        row[i] = 1.0;
    }
    for k in (2..m).rev() {
        let beta = betas[k];
        if beta == 0.0 {
            continue;
        }
        let x = &reflectors[k];
        let mut y = [0.0f64; W];
        for (&vj, row) in x.iter().zip(&w).take(k) {
            for c in 0..W {
                y[c] += vj * row[c];
            }
        }
        for yc in &mut y {
            *yc *= beta;
        }
        for (&vj, row) in x.iter().zip(w.iter_mut()).take(k) {
            for c in 0..W {
                row[c] -= vj * y[c];
            }
        }
    }
    for (target, row) in v.chunks_exact_mut(m).zip(&w) {
        target.copy_from_slice(&row[..m]);
    }
}

/// [`tridiagonalize`]'s contract for a finite `v` of any size (its largest entry within `[1e-100,
/// 1e100]`, as [`symmetric_eigen`] scales it), with the reflections of [`tridiagonalize_small`]
/// on contiguous rows of length `m`.
///
/// EISPACK's `tred2` accumulates each entry of `A v` and of the transformation as one sum along a
/// row, a chain of dependent additions (about `2 m^3 / 3` of them, at the add latency each); for a
/// 50 x 50 matrix that was nine tenths of [`symmetric_eigen`]. Here `p = beta A v` is built as a
/// sum of rows of `A` scaled by `v_j` (`A` is symmetric), and the rank-two update and the
/// accumulation are row updates: every inner loop is elementwise over a contiguous row, which the
/// compiler vectorises, and the only dot products left (one per row of the transformation and
/// reflection) go through [`dot`]'s independent accumulators. It does `m^3` multiply-adds for the
/// reduction (the full square, not the triangle `tred2` walks) and `2 m^3 / 3` for the
/// transformation.
///
/// Each reflector is kept in the row it reduced (row `k`, columns `0..k`) with its `beta` on the
/// diagonal, and the transformation `H_2 H_3 ... H_(m-1)` is then built in place from the top-left
/// corner, whose block `[0, k)^2` is the only part of `H_2 ... H_(k-1)` that differs from the
/// identity and never reaches a reflector not yet applied.
fn tridiagonalize_rows(v: &mut [f64], m: usize, d: &mut [f64], e: &mut [f64]) {
    if m == 0 {
        return;
    }
    let v = &mut v[..m * m];
    let mut p_store = [0.0f64; QL_MAX];
    let mut q_store = [0.0f64; QL_MAX];
    for k in (2..m).rev() {
        d[k] = v[k * m + k];
        let (head, tail) = v.split_at_mut(k * m);
        let x = &mut tail[..k];
        let pivot = x[k - 1];
        if x[..k - 1].iter().all(|&t| t == 0.0) {
            // Already tridiagonal in this row: no reflection (beta 0).
            e[k] = pivot;
            tail[k] = 0.0;
            continue;
        }
        let xx = dot(x, x);
        let norm = xx.sqrt();
        let alpha = if pivot > 0.0 { -norm } else { norm };
        x[k - 1] = pivot - alpha;
        let beta = 1.0 / (xx + pivot.abs() * norm);
        e[k] = alpha;
        let x = &tail[..k];
        // p = beta A v, as the sum of the rows of the active block scaled by v_j.
        let p = &mut p_store[..k];
        p.fill(0.0);
        for (row, &vj) in head.chunks_exact(m).zip(x) {
            for (pc, &a) in p.iter_mut().zip(&row[..k]) {
                *pc += vj * a;
            }
        }
        for pc in p.iter_mut() {
            *pc *= beta;
        }
        let half = 0.5 * beta * dot(p, x);
        let q = &mut q_store[..k];
        for ((qc, &pc), &xc) in q.iter_mut().zip(p.iter()).zip(x) {
            *qc = pc - half * xc;
        }
        // A <- A - v q^T - q v^T on the active block.
        for ((row, &vj), &qj) in head.chunks_exact_mut(m).zip(x).zip(q.iter()) {
            for ((a, &qc), &xc) in row[..k].iter_mut().zip(q.iter()).zip(x) {
                *a -= vj * qc + qj * xc;
            }
        }
        tail[k] = beta;
    }
    d[0] = v[0];
    if m >= 2 {
        d[1] = v[m + 1];
        e[1] = v[m];
    }
    e[0] = 0.0;
    // The transformation W = H_2 H_3 ... H_(m-1), as rows, applied from the left to right: W <- W H_k
    // touches only the block [0, k)^2, where row k - 1 joins as the identity's row.
    v[0] = 1.0;
    for k in 1..=m {
        // Index k - 1 joins the block (for k = 1, row 0 is already set).
        if k >= 2 {
            for i in 0..k - 1 {
                v[i * m + k - 1] = 0.0;
            }
            let row = &mut v[(k - 1) * m..(k - 1) * m + k];
            row.fill(0.0);
            row[k - 1] = 1.0;
        }
        if k == m || k < 2 {
            continue;
        }
        let (head, tail) = v.split_at_mut(k * m);
        let beta = tail[k];
        if beta == 0.0 {
            continue;
        }
        let x = &tail[..k];
        for row in head.chunks_exact_mut(m) {
            let row = &mut row[..k];
            let y = beta * dot(row, x);
            for (a, &xc) in row.iter_mut().zip(x) {
                *a -= y * xc;
            }
        }
    }
}

/// Householder reduction of the symmetric `v` (`m x m`, row-major) to tridiagonal form (EISPACK
/// `tred2`): on return `d` holds the diagonal, `e[1..]` the subdiagonal (`e[0] = 0`) and `v` the
/// orthogonal transformation, its rows the basis of the tridiagonal form.
///
/// EISPACK walks the columns of the lower triangle. Since `v` is symmetric, this runs the same
/// arithmetic, in the same order, on the transpose: every column walk becomes a walk along a
/// contiguous row (no stride, no per-element bounds check), and the transformation comes out with
/// its basis vectors as rows, which is the layout [`symmetric_eigen`] returns.
fn tridiagonalize(v: &mut [f64], m: usize, d: &mut [f64], e: &mut [f64]) {
    let n = m;
    for (j, dj) in d.iter_mut().enumerate() {
        *dj = v[j * n + n - 1];
    }
    for i in (1..n).rev() {
        let mut scale = 0.0;
        let mut h = 0.0;
        for dk in &d[..i] {
            scale += dk.abs();
        }
        if scale == 0.0 {
            e[i] = d[i - 1];
            for j in 0..i {
                d[j] = v[j * n + i - 1];
                v[j * n + i] = 0.0;
                v[i * n + j] = 0.0;
            }
        } else {
            let inverse_scale = 1.0 / scale;
            for dk in &mut d[..i] {
                *dk *= inverse_scale;
                h += *dk * *dk;
            }
            let mut f = d[i - 1];
            let mut g = h.sqrt();
            if f > 0.0 {
                g = -g;
            }
            e[i] = scale * g;
            h -= f * g;
            d[i - 1] = f - g;
            e[..i].fill(0.0);
            for j in 0..i {
                f = d[j];
                v[i * n + j] = f;
                let row = &v[j * n..j * n + i];
                g = e[j] + row[j] * f;
                for ((vk, dk), ek) in row[j + 1..].iter().zip(&d[j + 1..i]).zip(&mut e[j + 1..i]) {
                    g += vk * dk;
                    *ek += vk * f;
                }
                e[j] = g;
            }
            f = 0.0;
            let inverse_h = 1.0 / h;
            for j in 0..i {
                e[j] *= inverse_h;
                f += e[j] * d[j];
            }
            let hh = f / (h + h);
            for j in 0..i {
                e[j] -= hh * d[j];
            }
            for j in 0..i {
                f = d[j];
                g = e[j];
                let row = &mut v[j * n + j..j * n + i];
                for ((vk, ek), dk) in row.iter_mut().zip(&e[j..i]).zip(&d[j..i]) {
                    *vk -= f * ek + g * dk;
                }
                d[j] = v[j * n + i - 1];
                v[j * n + i] = 0.0;
            }
        }
        d[i] = h;
    }
    // Accumulate the transformations.
    for i in 0..n - 1 {
        v[i * n + n - 1] = v[i * n + i];
        v[i * n + i] = 1.0;
        let h = d[i + 1];
        if h != 0.0 {
            let (head, tail) = v.split_at_mut((i + 1) * n);
            let next = &tail[..=i];
            let inverse_h = 1.0 / h;
            for (dk, vk) in d[..=i].iter_mut().zip(next) {
                *dk = vk * inverse_h;
            }
            for j in 0..=i {
                let row = &mut head[j * n..j * n + i + 1];
                let mut g = 0.0;
                for (a, b) in next.iter().zip(row.iter()) {
                    g += a * b;
                }
                for (vk, dk) in row.iter_mut().zip(&d[..=i]) {
                    *vk -= g * dk;
                }
            }
        }
        v[(i + 1) * n..(i + 1) * n + i + 1].fill(0.0);
    }
    for j in 0..n {
        d[j] = v[j * n + n - 1];
        v[j * n + n - 1] = 0.0;
    }
    v[(n - 1) * n + n - 1] = 1.0;
    e[0] = 0.0;
}

/// Implicit QL iterations on the tridiagonal `(d, e)` of [`tridiagonalize`] (EISPACK `tql2`): on
/// return `d` holds the eigenvalues (unsorted) and, when `want_vectors`, row `k` of `w` (the
/// transformation as rows) the eigenvector of `d[k]`. Returns the number of iterations.
fn tridiagonal_ql(w: &mut [f64], m: usize, d: &mut [f64], e: &mut [f64], want_vectors: bool) -> usize {
    let n = m;
    for i in 1..n {
        e[i - 1] = e[i];
    }
    e[n - 1] = 0.0;
    let mut f = 0.0;
    let mut tst1 = 0.0f64;
    let mut iterations = 0;
    // A cap against non-finite input only: QL needs one or two iterations per eigenvalue.
    let cap = 30 * n + 30;
    for l in 0..n {
        tst1 = tst1.max(d[l].abs() + e[l].abs());
        let mut mm = l;
        while mm < n {
            // "Not above", so that a NaN ends the search instead of iterating on it.
            let significant = e[mm].abs() > EPS * tst1;
            if !significant {
                break;
            }
            mm += 1;
        }
        if mm == n {
            // Only reachable with non-finite entries (e[n - 1] = 0): stop.
            mm = n - 1;
        }
        if mm > l {
            loop {
                iterations += 1;
                let mut g = d[l];
                let mut p = (d[l + 1] - g) / (2.0 * e[l]);
                let mut r = hypot(p, 1.0);
                if p < 0.0 {
                    r = -r;
                }
                d[l] = e[l] / (p + r);
                d[l + 1] = e[l] * (p + r);
                let dl1 = d[l + 1];
                let mut h = g - d[l];
                for di in &mut d[l + 2..n] {
                    *di -= h;
                }
                f += h;
                p = d[mm];
                let (mut c, mut c2, mut c3) = (1.0, 1.0, 1.0);
                let el1 = e[l + 1];
                let (mut s, mut s2) = (0.0, 0.0);
                for i in (l..mm).rev() {
                    c3 = c2;
                    c2 = c;
                    s2 = s;
                    let (ei, di) = (e[i], d[i]);
                    g = c * ei;
                    h = c * p;
                    // The loop is one dependency chain through p, so it is written for latency:
                    // with t = 1 / r, c = p t and s = e t, and the new p, c d - s g, is
                    // t (p d - e g), whose bracket is computed while the square root and the
                    // division run (EISPACK divides twice and forms c and s first).
                    r = hypot(p, ei);
                    let t = 1.0 / r;
                    let bracket = p * di - ei * g;
                    e[i + 1] = s * r;
                    s = ei * t;
                    c = p * t;
                    p = t * bracket;
                    d[i + 1] = h + s * (c * g + s * di);
                    if want_vectors {
                        rotate_rows(w, n, i, i + 1, c, s);
                    }
                }
                p = -s * s2 * c3 * el1 * e[l] / dl1;
                e[l] = s * p;
                d[l] = c * p;
                let significant = e[l].abs() > EPS * tst1;
                if !significant || iterations >= cap {
                    break;
                }
            }
        }
        d[l] += f;
        e[l] = 0.0;
    }
    iterations
}

/// `sqrt(a^2 + b^2)`: the plain formula where it neither overflows nor underflows (the usual case
/// here, and several times cheaper than the libm call), else [`f64::hypot`].
#[inline]
fn hypot(a: f64, b: f64) -> f64 {
    // With FMA, `b * b` runs beside the chain through `a` (the QL loop's).
    #[cfg(target_feature = "fma")]
    let sum = a.mul_add(a, b * b);
    #[cfg(not(target_feature = "fma"))]
    let sum = a * a + b * b;
    if sum.is_finite() && sum > 1e-290 {
        sum.sqrt()
    } else {
        a.hypot(b)
    }
}

/// Eigen-decomposition of a symmetric matrix by the cyclic Jacobi method, with the contract of
/// [`symmetric_eigen`] (which uses it above [`QL_MAX`] rows); returns the number of sweeps.
///
/// A rotation is skipped when its off-diagonal entry is at or below `eps * |A|_F`, the rounding
/// error already made in forming `A`, so the sweeps stop once nothing above rounding is left.
fn jacobi_eigen(a: &mut [f64], m: usize, mut vectors: Option<&mut [f64]>, values: &mut [f64]) -> usize {
    let a = &mut a[..m * m];
    let values = &mut values[..m];
    if let Some(v) = vectors.as_deref_mut() {
        let v = &mut v[..m * m];
        v.fill(0.0);
        for k in 0..m {
            v[k * m + k] = 1.0;
        }
    }
    let tolerance = EPS * norm(a);
    let mut sweeps = 0;
    while sweeps < MAX_JACOBI_SWEEPS && m > 1 {
        sweeps += 1;
        let mut rotated = false;
        for p in 0..m - 1 {
            for q in p + 1..m {
                let apq = a[p * m + q];
                // Tested as "above" rather than "not below", so that a NaN skips the rotation and
                // ends the sweeps instead of spinning on them.
                let significant = apq.abs() > tolerance;
                if !significant {
                    continue;
                }
                rotated = true;
                let app = a[p * m + p];
                let aqq = a[q * m + q];
                // The rotation angle phi zeroes a_pq: cot(2 phi) = (a_qq - a_pp) / (2 a_pq); t = tan(phi)
                // is the smaller root of t^2 + 2 t cot(2 phi) - 1 = 0 (|phi| <= pi/4).
                let theta = (aqq - app) / (2.0 * apq);
                let t = if theta.abs() > 1e150 {
                    0.5 / theta
                } else {
                    theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt())
                };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                rotate_rows(a, m, p, q, c, s);
                for k in 0..m {
                    if k != p && k != q {
                        a[k * m + p] = a[p * m + k];
                        a[k * m + q] = a[q * m + k];
                    }
                }
                a[p * m + p] = app - t * apq;
                a[q * m + q] = aqq + t * apq;
                a[p * m + q] = 0.0;
                a[q * m + p] = 0.0;
                if let Some(v) = vectors.as_deref_mut() {
                    rotate_rows(v, m, p, q, c, s);
                }
            }
        }
        if !rotated {
            break;
        }
    }
    for k in 0..m {
        values[k] = a[k * m + k];
    }
    // Selection sort, decreasing; ties keep index order. m is small and the sort is deterministic.
    for i in 0..m {
        let mut best = i;
        for j in i + 1..m {
            if values[j] > values[best] {
                best = j;
            }
        }
        if best != i {
            values.swap(i, best);
            if let Some(v) = vectors.as_deref_mut() {
                let (head, tail) = v.split_at_mut(best * m);
                head[i * m..(i + 1) * m].swap_with_slice(&mut tail[..m]);
            }
        }
    }
    sweeps
}

/// Plane rotation of rows `p < q` of a row-major matrix with `m` columns:
/// `row_p <- c row_p - s row_q`, `row_q <- s row_p + c row_q`.
#[inline]
fn rotate_rows(a: &mut [f64], m: usize, p: usize, q: usize, c: f64, s: f64) {
    let (head, tail) = a.split_at_mut(q * m);
    let row_p = &mut head[p * m..(p + 1) * m];
    let row_q = &mut tail[..m];
    #[cfg(target_arch = "x86_64")]
    if fast_simd() {
        // SAFETY: the CPU has AVX2 (checked just above); both rows have m entries.
        unsafe { avx2::rotate(row_p, row_q, c, s) };
        return;
    }
    for (x, y) in row_p.iter_mut().zip(row_q.iter_mut()) {
        let (u, v) = (*x, *y);
        *x = c * u - s * v;
        *y = s * u + c * v;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::solver::linalg::gram;

    #[test]
    fn jacobi_reconstructs_a_symmetric_matrix() {
        let m = 5;
        let mut a = [0.0; 25];
        for i in 0..m {
            for j in 0..m {
                a[i * m + j] = 1.0 / (1.0 + i as f64 + j as f64) + if i == j { 0.5 } else { 0.0 };
            }
        }
        let original = a;
        let mut vectors = [0.0; 25];
        let mut values = [0.0; 5];
        symmetric_eigen(&mut a, m, Some(&mut vectors), &mut values);
        for k in 1..m {
            assert!(values[k - 1] >= values[k]);
        }
        for i in 0..m {
            for j in 0..m {
                let rebuilt: f64 = (0..m).map(|k| values[k] * vectors[k * m + i] * vectors[k * m + j]).sum();
                assert!((rebuilt - original[i * m + j]).abs() < 1e-14, "entry {i},{j}");
                let inner = dot(&vectors[i * m..(i + 1) * m], &vectors[j * m..(j + 1) * m]);
                let expected = if i == j { 1.0 } else { 0.0 };
                assert!((inner - expected).abs() < 1e-14);
            }
        }
    }

    #[test]
    fn jacobi_handles_zero_and_rank_one() {
        let m = 3;
        let u = [1.0, 2.0, -2.0];
        let mut a = [0.0; 9];
        for i in 0..m {
            for j in 0..m {
                a[i * m + j] = u[i] * u[j];
            }
        }
        let mut vectors = [0.0; 9];
        let mut values = [0.0; 3];
        symmetric_eigen(&mut a, m, Some(&mut vectors), &mut values);
        assert!((values[0] - 9.0).abs() < 1e-14);
        assert!(values[1].abs() < 1e-14 && values[2].abs() < 1e-14);
        let mut zero = [0.0; 9];
        assert_eq!(symmetric_eigen(&mut zero, m, None, &mut values), 0);
        assert_eq!(values, [0.0; 3]);
    }

    /// `A = Z T Z^T` with `Z` orthonormal (its rows returned in `v`), to `1e-14 |A|`.
    fn check_tridiagonal(original: &[f64], v: &[f64], d: &[f64], e: &[f64], m: usize, what: &str) {
        let scale = original.iter().map(|x| x * x).sum::<f64>().sqrt().max(f64::MIN_POSITIVE);
        for i in 0..m {
            for j in 0..m {
                // (Z T Z^T)_ij = sum_k Z_ik (T Z^T)_kj, with row k of v the column k of Z.
                let rebuilt: f64 = (0..m)
                    .map(|k| {
                        let mut t = d[k] * v[k * m + j];
                        if k > 0 {
                            t += e[k] * v[(k - 1) * m + j];
                        }
                        if k + 1 < m {
                            t += e[k + 1] * v[(k + 1) * m + j];
                        }
                        v[k * m + i] * t
                    })
                    .sum();
                assert!((rebuilt - original[i * m + j]).abs() <= 1e-14 * scale, "{what}, m = {m}: entry {i},{j}");
                let inner = dot(&v[i * m..(i + 1) * m], &v[j * m..(j + 1) * m]);
                let expected = if i == j { 1.0 } else { 0.0 };
                assert!((inner - expected).abs() <= 1e-14, "{what}, m = {m}: rows {i}, {j} not orthonormal");
            }
        }
        assert_eq!(e[0], 0.0);
    }

    /// Both tridiagonal reductions meet the contract at every size the small one takes (and a few
    /// above), on full-rank, rank-deficient and already tridiagonal (or diagonal) matrices, and
    /// symmetric_eigen then agrees with the Jacobi method. Entries around 1e-200 take the scaled
    /// reduction and still give the eigenvalues to relative 1e-14.
    #[test]
    fn small_and_general_tridiagonal_reductions_agree() {
        for m in 1..=20 {
            for kind in 0..3 {
                let cols = m + 3;
                let mut b: Vec<f64> = (0..m * cols).map(|i| ((i * 37 % 101) as f64 / 101.0 - 0.5) * 0.3).collect();
                if kind == 1 && m > 2 {
                    // Rank m - 2: the last two rows are combinations of the first.
                    for r in m - 2..m {
                        for c in 0..cols {
                            b[r * cols + c] = 0.5 * b[c] - 0.25 * b[cols + c];
                        }
                    }
                }
                let mut g = vec![0.0; m * m];
                gram(&b, m, cols, &mut g);
                if kind == 2 {
                    // Tridiagonal already (and diagonal for m <= 2 rows of zeros off it).
                    for i in 0..m {
                        for j in 0..m {
                            if i.abs_diff(j) > 1 {
                                g[i * m + j] = 0.0;
                            }
                        }
                    }
                }
                let (mut d, mut e) = (vec![0.0; m], vec![0.0; m]);
                let mut small = g.clone();
                match m {
                    0..=8 => tridiagonalize_small::<8>(&mut small, m, &mut d, &mut e),
                    9..=12 => tridiagonalize_small::<12>(&mut small, m, &mut d, &mut e),
                    _ => tridiagonalize_small::<20>(&mut small, m, &mut d, &mut e),
                }
                check_tridiagonal(&g, &small, &d, &e, m, "small");
                let mut general = g.clone();
                tridiagonalize(&mut general, m, &mut d, &mut e);
                check_tridiagonal(&g, &general, &d, &e, m, "tred2");
                let mut rows = g.clone();
                tridiagonalize_rows(&mut rows, m, &mut d, &mut e);
                check_tridiagonal(&g, &rows, &d, &e, m, "rows");

                let (mut vectors, mut values) = (vec![0.0; m * m], vec![0.0; m]);
                symmetric_eigen(&mut g.clone(), m, Some(&mut vectors), &mut values);
                let (mut jacobi_vectors, mut jacobi_values) = (vec![0.0; m * m], vec![0.0; m]);
                jacobi_eigen(&mut g.clone(), m, Some(&mut jacobi_vectors), &mut jacobi_values);
                for k in 0..m {
                    assert!(
                        (values[k] - jacobi_values[k]).abs() <= 1e-14 * jacobi_values[0],
                        "m = {m}: eigenvalue {k}"
                    );
                }
                let tiny: Vec<f64> = g.iter().map(|x| x * 1e-200).collect();
                let mut tiny_values = vec![0.0; m];
                symmetric_eigen(&mut tiny.clone(), m, None, &mut tiny_values);
                for k in 0..m {
                    let expected = values[k] * 1e-200;
                    assert!(
                        (tiny_values[k] - expected).abs() <= 1e-14 * values[0] * 1e-200,
                        "m = {m}: scaled eigenvalue {k}: {tiny_values:?} against {values:?}"
                    );
                }
            }
        }
    }

    /// The row-wise reduction of the larger matrices meets the same contract, and symmetric_eigen
    /// built on it agrees with the Jacobi method, on full-rank and rank-deficient Gram matrices and
    /// on one with exactly zero rows and columns (a dof that no row of a level moves).
    #[test]
    fn row_wise_tridiagonal_reduction_of_larger_matrices() {
        for m in [17usize, 23, 31, 44, 50, 64] {
            for kind in 0..3 {
                let cols = m + 5;
                let mut b: Vec<f64> = (0..m * cols).map(|i| ((i * 37 % 101) as f64 / 101.0 - 0.5) * 0.3).collect();
                if kind == 1 {
                    for r in m - 5..m {
                        for c in 0..cols {
                            b[r * cols + c] = 0.5 * b[c] - 0.25 * b[cols + c];
                        }
                    }
                }
                let mut g = vec![0.0; m * m];
                gram(&b, m, cols, &mut g);
                if kind == 2 {
                    for zero in [0, m / 2, m - 1] {
                        for i in 0..m {
                            g[zero * m + i] = 0.0;
                            g[i * m + zero] = 0.0;
                        }
                    }
                }
                let (mut d, mut e) = (vec![0.0; m], vec![0.0; m]);
                let mut rows = g.clone();
                tridiagonalize_rows(&mut rows, m, &mut d, &mut e);
                check_tridiagonal(&g, &rows, &d, &e, m, "rows");
                let (mut vectors, mut values) = (vec![0.0; m * m], vec![0.0; m]);
                symmetric_eigen(&mut g.clone(), m, Some(&mut vectors), &mut values);
                let (mut jacobi_vectors, mut jacobi_values) = (vec![0.0; m * m], vec![0.0; m]);
                jacobi_eigen(&mut g.clone(), m, Some(&mut jacobi_vectors), &mut jacobi_values);
                for k in 0..m {
                    assert!(
                        (values[k] - jacobi_values[k]).abs() <= 1e-13 * jacobi_values[0],
                        "m = {m}, kind {kind}: eigenvalue {k}: {} against {}",
                        values[k],
                        jacobi_values[k]
                    );
                    let v = &vectors[k * m..(k + 1) * m];
                    // A v = lambda v, to rounding.
                    for i in 0..m {
                        let av = dot(&g[i * m..(i + 1) * m], v);
                        assert!((av - values[k] * v[i]).abs() <= 1e-13 * jacobi_values[0], "m = {m}: A v_{k}");
                    }
                }
            }
        }
    }

    #[test]
    fn ql_and_jacobi_agree_on_a_rank_deficient_gram_matrix() {
        // G = B B^T for a 12 x 20 B of rank 8 (four rows are combinations of the others).
        let (m, cols) = (12, 20);
        let mut b: Vec<f64> = (0..m * cols).map(|i| ((i * 37 % 101) as f64 / 101.0 - 0.5) * 0.3).collect();
        for r in 8..m {
            for c in 0..cols {
                b[r * cols + c] = 0.5 * b[(r - 8) * cols + c] - 0.25 * b[(r - 7) * cols + c];
            }
        }
        let mut g = vec![0.0; m * m];
        gram(&b, m, cols, &mut g);
        let original = g.clone();
        let (mut ql, mut jacobi) = (g.clone(), g);
        let (mut v_ql, mut v_jacobi) = (vec![0.0; m * m], vec![0.0; m * m]);
        let (mut d_ql, mut d_jacobi) = (vec![0.0; m], vec![0.0; m]);
        symmetric_eigen(&mut ql, m, Some(&mut v_ql), &mut d_ql);
        jacobi_eigen(&mut jacobi, m, Some(&mut v_jacobi), &mut d_jacobi);
        let scale = d_jacobi[0];
        for k in 0..m {
            assert!((d_ql[k] - d_jacobi[k]).abs() < 1e-14 * scale, "eigenvalue {k}");
        }
        for i in 0..m {
            for j in 0..m {
                let rebuilt: f64 = (0..m).map(|k| d_ql[k] * v_ql[k * m + i] * v_ql[k * m + j]).sum();
                assert!((rebuilt - original[i * m + j]).abs() < 1e-14 * scale, "entry {i},{j}");
                let inner = dot(&v_ql[i * m..(i + 1) * m], &v_ql[j * m..(j + 1) * m]);
                let expected = if i == j { 1.0 } else { 0.0 };
                assert!((inner - expected).abs() < 1e-14);
            }
        }
        let mut values_only = vec![0.0; m];
        symmetric_eigen(&mut original.clone(), m, None, &mut values_only);
        assert_eq!(values_only, d_ql);
    }
}
