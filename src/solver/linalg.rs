//! Small dense kernels for the priority solver.
//!
//! Every matrix here is a row-major `f64` slice with its column count passed alongside; nothing
//! allocates. The blocks the solver works on are tiny (a level has 1 to a few dozen rows, the skeleton
//! some 50 to 60 degrees of freedom) and change shape every iteration, which is the worst case for a
//! general library: nalgebra's fast multiply path needs every dimension above 5 (a 2- or 3-row level
//! falls back to its slow generic loop) and its decompositions allocate their results; per-call
//! overheads dominate at these sizes (the crate notes in the design measured hand-written kernels
//! ahead of preallocated nalgebra and faer for this very step). So the few kernels the solver needs
//! are written out here, shaped
//! for the compiler's auto-vectoriser: contiguous slices, `chunks_exact`, and several independent
//! accumulators (Rust never reassociates floating-point sums on its own, so a single accumulator would
//! serialise every dot product on the add latency).
//!
//! Results are deterministic: the order of every sum depends only on the slice lengths.

/// True when the CPU has AVX2 and FMA (checked once; `is_x86_feature_detected!` caches the answer
/// in an atomic, so the check is one load). The kernels below then use 256-bit fused multiply-adds:
/// the same sums in another rounding (one rounding per multiply-add instead of two), so results differ
/// in the last bits from the SSE2/portable path, while every kernel of one path keeps the bits of the
/// others (a Gram entry equals the `dot` of its rows) and one machine always takes the same path.
#[inline]
pub(super) fn fast_simd() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// `a . b` over the common length, with four interleaved partial sums.
#[inline]
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    let len = a.len().min(b.len());
    let (a, b) = (&a[..len], &b[..len]);
    #[cfg(target_arch = "x86_64")]
    if fast_simd() {
        // SAFETY: the CPU has AVX2 and FMA (checked just above); the slices have equal lengths.
        return unsafe { avx2::dot(a, b) };
    }
    let a_chunks = a.chunks_exact(4);
    let b_chunks = b.chunks_exact(4);
    let mut tail = 0.0;
    for (x, y) in a_chunks.remainder().iter().zip(b_chunks.remainder()) {
        tail += x * y;
    }
    let mut acc = [0.0f64; 4];
    for (x, y) in a_chunks.zip(b_chunks) {
        acc[0] += x[0] * y[0];
        acc[1] += x[1] * y[1];
        acc[2] += x[2] * y[2];
        acc[3] += x[3] * y[3];
    }
    ((acc[0] + acc[2]) + (acc[1] + acc[3])) + tail
}

/// Whether every entry is finite, without a branch per entry: `x * 0` is `0` for a finite `x` and
/// NaN for an infinity or a NaN, and summing those in eight lanes lets the loop vectorise (the
/// solver checks its whole stack, about 1500 entries, on every step).
pub fn all_finite(v: &[f64]) -> bool {
    let mut lanes = [0.0f64; 8];
    let chunks = v.chunks_exact(8);
    let rest = chunks.remainder();
    for chunk in chunks {
        for (lane, x) in lanes.iter_mut().zip(chunk) {
            *lane += x * 0.0;
        }
    }
    let total = rest.iter().fold(lanes.iter().sum::<f64>(), |sum, x| sum + x * 0.0);
    total == 0.0
}

/// Euclidean norm (no scaling against overflow: Jacobian entries are metres and radians).
#[inline]
pub fn norm(a: &[f64]) -> f64 {
    dot(a, a).sqrt()
}

/// `y += alpha * x` over the common length.
#[inline]
pub fn axpy(alpha: f64, x: &[f64], y: &mut [f64]) {
    let len = x.len().min(y.len());
    let (x, y) = (&x[..len], &mut y[..len]);
    #[cfg(target_arch = "x86_64")]
    if fast_simd() {
        // SAFETY: the CPU has AVX2 (checked just above); the slices have equal lengths.
        unsafe { avx2::axpy(alpha, x, y) };
        return;
    }
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += alpha * xi;
    }
}

/// `x *= alpha`.
#[inline]
pub fn scale(alpha: f64, x: &mut [f64]) {
    for xi in x.iter_mut() {
        *xi *= alpha;
    }
}

/// `y = A x` for a row-major `A` with `cols` columns and `y.len()` rows.
pub fn mat_vec(a: &[f64], cols: usize, x: &[f64], y: &mut [f64]) {
    for (yi, row) in y.iter_mut().zip(a.chunks_exact(cols)) {
        *yi = dot(row, x);
    }
}

/// `y += A^T x` for a row-major `A` with `cols` columns and `x.len()` rows, four rows per pass over
/// `y` (so `y` is loaded and stored once per four rows).
pub fn mat_t_vec_add(a: &[f64], cols: usize, x: &[f64], y: &mut [f64]) {
    let rows = x.len();
    let y = &mut y[..cols];
    let blocks = rows / 4;
    for (block, xs) in a[..blocks * 4 * cols].chunks_exact(4 * cols).zip(x.chunks_exact(4)) {
        let (r0, tail) = block.split_at(cols);
        let (r1, tail) = tail.split_at(cols);
        let (r2, r3) = tail.split_at(cols);
        axpy4([xs[0], xs[1], xs[2], xs[3]], r0, r1, r2, r3, y);
    }
    for (xi, row) in x[blocks * 4..].iter().zip(a[blocks * 4 * cols..].chunks_exact(cols)) {
        axpy(*xi, row, y);
    }
}

/// Gram matrix `G = A A^T` (`rows x rows`, full symmetric storage) of a row-major `A`. Four entries
/// of a row are computed per pass over `A`'s row `i`, with the same bits as [`dot`].
pub fn gram(a: &[f64], rows: usize, cols: usize, g: &mut [f64]) {
    let row = |k: usize| &a[k * cols..(k + 1) * cols];
    for i in 0..rows {
        let row_i = row(i);
        let mut j = i;
        while j + 4 <= rows {
            let values = dot4(row_i, row(j), row(j + 1), row(j + 2), row(j + 3));
            for (offset, &value) in values.iter().enumerate() {
                g[i * rows + j + offset] = value;
                g[(j + offset) * rows + i] = value;
            }
            j += 4;
        }
        for j in j..rows {
            let value = dot(row_i, row(j));
            g[i * rows + j] = value;
            g[j * rows + i] = value;
        }
    }
}

/// Four dot products of `v` with `q0..q3` in one pass over `v`, each with four interleaved partial
/// sums (the lanes of [`dot`]): sixteen independent accumulators, so the loop runs at the
/// multiply-add throughput rather than on the latency of the additions. On x86-64 it is written
/// with SSE2 intrinsics (the baseline of that target), because the auto-vectoriser packs these
/// accumulators across rows with shuffles; the portable loop performs the same operations in the
/// same order, so both give the same bits.
#[inline]
fn dot4(v: &[f64], q0: &[f64], q1: &[f64], q2: &[f64], q3: &[f64]) -> [f64; 4] {
    let n = v.len();
    let (q0, q1, q2, q3) = (&q0[..n], &q1[..n], &q2[..n], &q3[..n]);
    #[cfg(target_arch = "x86_64")]
    if fast_simd() {
        // SAFETY: the CPU has AVX2 and FMA; every slice has length n.
        return unsafe { avx2::dot4(v, [q0, q1, q2, q3]) };
    }
    let body = n / 4 * 4;
    let mut out = [0.0f64; 4];
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::*;
        // SAFETY: SSE2 is part of the x86-64 baseline; every load reads j..j + 4 <= body <= n
        // entries of slices of length n.
        unsafe {
            let mut lo = [_mm_setzero_pd(); 4];
            let mut hi = [_mm_setzero_pd(); 4];
            let qs = [q0.as_ptr(), q1.as_ptr(), q2.as_ptr(), q3.as_ptr()];
            let vp = v.as_ptr();
            let mut j = 0;
            while j < body {
                let x_lo = _mm_loadu_pd(vp.add(j));
                let x_hi = _mm_loadu_pd(vp.add(j + 2));
                for k in 0..4 {
                    lo[k] = _mm_add_pd(lo[k], _mm_mul_pd(_mm_loadu_pd(qs[k].add(j)), x_lo));
                    hi[k] = _mm_add_pd(hi[k], _mm_mul_pd(_mm_loadu_pd(qs[k].add(j + 2)), x_hi));
                }
                j += 4;
            }
            for k in 0..4 {
                let pair = _mm_add_pd(lo[k], hi[k]);
                let mut lanes = [0.0f64; 2];
                _mm_storeu_pd(lanes.as_mut_ptr(), pair);
                out[k] = lanes[0] + lanes[1];
            }
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let mut acc = [[0.0f64; 4]; 4];
        for j in (0..body).step_by(4) {
            for lane in 0..4 {
                let x = v[j + lane];
                acc[0][lane] += q0[j + lane] * x;
                acc[1][lane] += q1[j + lane] * x;
                acc[2][lane] += q2[j + lane] * x;
                acc[3][lane] += q3[j + lane] * x;
            }
        }
        for k in 0..4 {
            out[k] = (acc[k][0] + acc[k][2]) + (acc[k][1] + acc[k][3]);
        }
    }
    let mut tail = [0.0f64; 4];
    for j in body..n {
        let x = v[j];
        tail[0] += q0[j] * x;
        tail[1] += q1[j] * x;
        tail[2] += q2[j] * x;
        tail[3] += q3[j] * x;
    }
    for k in 0..4 {
        out[k] += tail[k];
    }
    out
}

/// `y += a[0] x0 + a[1] x1 + a[2] x2 + a[3] x3` in one pass over `y`.
#[inline]
fn axpy4(a: [f64; 4], x0: &[f64], x1: &[f64], x2: &[f64], x3: &[f64], y: &mut [f64]) {
    let n = y.len();
    let (x0, x1, x2, x3) = (&x0[..n], &x1[..n], &x2[..n], &x3[..n]);
    #[cfg(target_arch = "x86_64")]
    if fast_simd() {
        // SAFETY: the CPU has AVX2 and FMA; every slice has length n.
        unsafe { avx2::axpy4(a, [x0, x1, x2, x3], y) };
        return;
    }
    for j in 0..n {
        y[j] += (a[0] * x0[j] + a[1] * x1[j]) + (a[2] * x2[j] + a[3] * x3[j]);
    }
}

/// The AVX2 + FMA kernels (see [`fast_simd`]). Each row's dot product runs on two 4-lane
/// accumulators (elements `j..j+4` and `j+4..j+8` of each 8-element block), reduced in a fixed order,
/// then the scalar tail; [`avx2::dot`] and [`avx2::dot4`] do exactly the same operations per row, so
/// they give the same bits.
#[cfg(target_arch = "x86_64")]
pub(super) mod avx2 {
    use std::arch::x86_64::*;

    /// `y += alpha * x`, four lanes at a time with a separate multiply and add, so its bits are those
    /// of the portable loop. The compiler vectorises that loop sixteen wide, which leaves the solver's
    /// usual lengths (a level's 12 rows, 54 dofs) mostly or wholly to its scalar remainder.
    ///
    /// # Safety
    /// The CPU must have AVX2; `x` and `y` must have the same length.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn axpy(alpha: f64, x: &[f64], y: &mut [f64]) {
        let n = x.len();
        let body = n / 4 * 4;
        let (px, py) = (x.as_ptr(), y.as_mut_ptr());
        let va = _mm256_set1_pd(alpha);
        let mut j = 0;
        while j < body {
            // SAFETY: j + 4 <= body <= n for both slices.
            unsafe {
                let sum = _mm256_add_pd(_mm256_loadu_pd(py.add(j)), _mm256_mul_pd(va, _mm256_loadu_pd(px.add(j))));
                _mm256_storeu_pd(py.add(j), sum);
            }
            j += 4;
        }
        for k in body..n {
            y[k] += alpha * x[k];
        }
    }

    /// The plane rotation of [`super::rotate_rows`], four lanes at a time, with separate multiplies
    /// and adds (no fused multiply-add), so its bits are those of the portable loop.
    ///
    /// # Safety
    /// The CPU must have AVX2; `x` and `y` must have the same length.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn rotate(x: &mut [f64], y: &mut [f64], c: f64, s: f64) {
        let n = x.len();
        let body = n / 4 * 4;
        let (px, py) = (x.as_mut_ptr(), y.as_mut_ptr());
        let (vc, vs) = (_mm256_set1_pd(c), _mm256_set1_pd(s));
        let mut j = 0;
        while j < body {
            // SAFETY: j + 4 <= body <= n for both slices.
            unsafe {
                let u = _mm256_loadu_pd(px.add(j));
                let v = _mm256_loadu_pd(py.add(j));
                _mm256_storeu_pd(px.add(j), _mm256_sub_pd(_mm256_mul_pd(vc, u), _mm256_mul_pd(vs, v)));
                _mm256_storeu_pd(py.add(j), _mm256_add_pd(_mm256_mul_pd(vs, u), _mm256_mul_pd(vc, v)));
            }
            j += 4;
        }
        for k in body..n {
            let (u, v) = (x[k], y[k]);
            x[k] = c * u - s * v;
            y[k] = s * u + c * v;
        }
    }

    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn reduce(lo: __m256d, hi: __m256d) -> f64 {
        let sum = _mm256_add_pd(lo, hi);
        let pair = _mm_add_pd(_mm256_castpd256_pd128(sum), _mm256_extractf128_pd(sum, 1));
        let high = _mm_unpackhi_pd(pair, pair);
        _mm_cvtsd_f64(_mm_add_sd(pair, high))
    }

    /// # Safety
    /// The CPU must have AVX2 and FMA; `a` and `b` must have the same length.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn dot(a: &[f64], b: &[f64]) -> f64 {
        let n = a.len();
        let body = n / 8 * 8;
        let (pa, pb) = (a.as_ptr(), b.as_ptr());
        let mut lo = _mm256_setzero_pd();
        let mut hi = _mm256_setzero_pd();
        let mut j = 0;
        while j < body {
            // SAFETY: j + 8 <= body <= n for both slices.
            unsafe {
                lo = _mm256_fmadd_pd(_mm256_loadu_pd(pa.add(j)), _mm256_loadu_pd(pb.add(j)), lo);
                hi = _mm256_fmadd_pd(_mm256_loadu_pd(pa.add(j + 4)), _mm256_loadu_pd(pb.add(j + 4)), hi);
            }
            j += 8;
        }
        let mut out = reduce(lo, hi);
        for k in body..n {
            out = a[k].mul_add(b[k], out);
        }
        out
    }

    /// # Safety
    /// The CPU must have AVX2 and FMA; every `q` must be as long as `v`.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn dot4(v: &[f64], q: [&[f64]; 4]) -> [f64; 4] {
        let n = v.len();
        let body = n / 8 * 8;
        let vp = v.as_ptr();
        let qp = [q[0].as_ptr(), q[1].as_ptr(), q[2].as_ptr(), q[3].as_ptr()];
        let mut lo = [_mm256_setzero_pd(); 4];
        let mut hi = [_mm256_setzero_pd(); 4];
        let mut j = 0;
        while j < body {
            // SAFETY: j + 8 <= body <= n for v and every q.
            unsafe {
                let x_lo = _mm256_loadu_pd(vp.add(j));
                let x_hi = _mm256_loadu_pd(vp.add(j + 4));
                for k in 0..4 {
                    lo[k] = _mm256_fmadd_pd(_mm256_loadu_pd(qp[k].add(j)), x_lo, lo[k]);
                    hi[k] = _mm256_fmadd_pd(_mm256_loadu_pd(qp[k].add(j + 4)), x_hi, hi[k]);
                }
            }
            j += 8;
        }
        let mut out = [0.0f64; 4];
        for k in 0..4 {
            let mut sum = reduce(lo[k], hi[k]);
            for i in body..n {
                sum = q[k][i].mul_add(v[i], sum);
            }
            out[k] = sum;
        }
        out
    }

    /// `y += a[0] x[0] + a[1] x[1] + a[2] x[2] + a[3] x[3]`.
    ///
    /// # Safety
    /// The CPU must have AVX2 and FMA; every `x` must be as long as `y`.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn axpy4(a: [f64; 4], x: [&[f64]; 4], y: &mut [f64]) {
        let n = y.len();
        let body = n / 4 * 4;
        let yp = y.as_mut_ptr();
        let xp = [x[0].as_ptr(), x[1].as_ptr(), x[2].as_ptr(), x[3].as_ptr()];
        let av = [_mm256_set1_pd(a[0]), _mm256_set1_pd(a[1]), _mm256_set1_pd(a[2]), _mm256_set1_pd(a[3])];
        let mut j = 0;
        while j < body {
            // SAFETY: j + 4 <= body <= n for y and every x.
            unsafe {
                let mut acc = _mm256_loadu_pd(yp.add(j));
                for k in 0..4 {
                    acc = _mm256_fmadd_pd(av[k], _mm256_loadu_pd(xp[k].add(j)), acc);
                }
                _mm256_storeu_pd(yp.add(j), acc);
            }
            j += 4;
        }
        for i in body..n {
            let mut acc = y[i];
            for k in 0..4 {
                acc = a[k].mul_add(x[k][i], acc);
            }
            y[i] = acc;
        }
    }

    /// The four lanes of each of `v0..v3` summed: `[sum v0, sum v1, sum v2, sum v3]`.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn sum4(v: [__m256d; 4]) -> __m256d {
        let t0 = _mm256_hadd_pd(v[0], v[1]);
        let t1 = _mm256_hadd_pd(v[2], v[3]);
        let crossed = _mm256_permute2f128_pd(t0, t1, 0x21);
        let kept = _mm256_blend_pd(t0, t1, 0b1100);
        _mm256_add_pd(crossed, kept)
    }

    /// # Safety
    /// The CPU must have AVX2 and FMA; every slice must have the length of `a[0]`.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn dot2x4(a: [&[f64]; 2], q: [&[f64]; 4]) -> [[f64; 4]; 2] {
        let n = a[0].len();
        let body = n / 4 * 4;
        let ap = [a[0].as_ptr(), a[1].as_ptr()];
        let qp = [q[0].as_ptr(), q[1].as_ptr(), q[2].as_ptr(), q[3].as_ptr()];
        let mut acc = [[_mm256_setzero_pd(); 4]; 2];
        let mut j = 0;
        while j < body {
            // SAFETY: j + 4 <= body <= n for every slice.
            unsafe {
                let x0 = _mm256_loadu_pd(ap[0].add(j));
                let x1 = _mm256_loadu_pd(ap[1].add(j));
                for k in 0..4 {
                    let qk = _mm256_loadu_pd(qp[k].add(j));
                    acc[0][k] = _mm256_fmadd_pd(x0, qk, acc[0][k]);
                    acc[1][k] = _mm256_fmadd_pd(x1, qk, acc[1][k]);
                }
            }
            j += 4;
        }
        let mut out = [[0.0f64; 4]; 2];
        for i in 0..2 {
            // SAFETY: `out[i]` has room for four f64.
            unsafe { _mm256_storeu_pd(out[i].as_mut_ptr(), sum4(acc[i])) };
            for k in 0..4 {
                for t in body..n {
                    out[i][k] = a[i][t].mul_add(q[k][t], out[i][k]);
                }
            }
        }
        out
    }

    /// `y0 += sum_k a[0][k] x[k]`, `y1 += sum_k a[1][k] x[k]`.
    ///
    /// # Safety
    /// The CPU must have AVX2 and FMA; every slice must have the length of `y0`.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn axpy2x4(a: [[f64; 4]; 2], x: [&[f64]; 4], y0: &mut [f64], y1: &mut [f64]) {
        let n = y0.len();
        let body = n / 4 * 4;
        let yp = [y0.as_mut_ptr(), y1.as_mut_ptr()];
        let xp = [x[0].as_ptr(), x[1].as_ptr(), x[2].as_ptr(), x[3].as_ptr()];
        let b0 = [_mm256_set1_pd(a[0][0]), _mm256_set1_pd(a[0][1]), _mm256_set1_pd(a[0][2]), _mm256_set1_pd(a[0][3])];
        let b1 = [_mm256_set1_pd(a[1][0]), _mm256_set1_pd(a[1][1]), _mm256_set1_pd(a[1][2]), _mm256_set1_pd(a[1][3])];
        let mut j = 0;
        while j < body {
            // SAFETY: j + 4 <= body <= n for every slice; y0 and y1 are distinct slices.
            unsafe {
                let mut s0 = _mm256_loadu_pd(yp[0].add(j));
                let mut s1 = _mm256_loadu_pd(yp[1].add(j));
                for k in 0..4 {
                    let xk = _mm256_loadu_pd(xp[k].add(j));
                    s0 = _mm256_fmadd_pd(b0[k], xk, s0);
                    s1 = _mm256_fmadd_pd(b1[k], xk, s1);
                }
                _mm256_storeu_pd(yp[0].add(j), s0);
                _mm256_storeu_pd(yp[1].add(j), s1);
            }
            j += 4;
        }
        for t in body..n {
            let (mut s0, mut s1) = (y0[t], y1[t]);
            for k in 0..4 {
                s0 = a[0][k].mul_add(x[k][t], s0);
                s1 = a[1][k].mul_add(x[k][t], s1);
            }
            y0[t] = s0;
            y1[t] = s1;
        }
    }
}

/// Subtracts from `v` its components along the first `count` rows of `basis` (orthonormal rows of
/// length `v.len()`): `v -= Q^T (Q v)`, classical Gram-Schmidt, one pass. `coeffs` needs `count`
/// entries and receives `Q v`. The basis is walked four rows at a time so that `v` is loaded once
/// per four dot products and stored once per four updates.
pub fn project_out(v: &mut [f64], basis: &[f64], count: usize, coeffs: &mut [f64]) {
    let n = v.len();
    if count == 0 || n == 0 {
        return;
    }
    let basis = &basis[..count * n];
    let coeffs = &mut coeffs[..count];
    let blocks = basis.chunks_exact(4 * n);
    let rest = blocks.remainder();
    for (block, c) in blocks.clone().zip(coeffs.chunks_exact_mut(4)) {
        let (q0, tail) = block.split_at(n);
        let (q1, tail) = tail.split_at(n);
        let (q2, q3) = tail.split_at(n);
        c.copy_from_slice(&dot4(v, q0, q1, q2, q3));
    }
    let done = count / 4 * 4;
    for (c, q) in coeffs[done..].iter_mut().zip(rest.chunks_exact(n)) {
        *c = dot(q, v);
    }
    for (block, c) in blocks.zip(coeffs.chunks_exact(4)) {
        let (q0, tail) = block.split_at(n);
        let (q1, tail) = tail.split_at(n);
        let (q2, q3) = tail.split_at(n);
        axpy4([-c[0], -c[1], -c[2], -c[3]], q0, q1, q2, q3, v);
    }
    for (c, q) in coeffs[done..].iter().zip(rest.chunks_exact(n)) {
        axpy(-c, q, v);
    }
}

/// The four dot products of each of two rows `a0`, `a1` with `q0..q3` in one pass (every `q` row is
/// loaded once for both): `out[i][k] = a_i . q_k`.
#[inline]
fn dot2x4(a0: &[f64], a1: &[f64], q: [&[f64]; 4]) -> [[f64; 4]; 2] {
    let n = a0.len();
    let (a1, q) = (&a1[..n], [&q[0][..n], &q[1][..n], &q[2][..n], &q[3][..n]]);
    #[cfg(target_arch = "x86_64")]
    if fast_simd() {
        // SAFETY: the CPU has AVX2 and FMA; every slice has length n.
        return unsafe { avx2::dot2x4([a0, a1], q) };
    }
    [dot4(a0, q[0], q[1], q[2], q[3]), dot4(a1, q[0], q[1], q[2], q[3])]
}

/// `y0 += sum_k a[0][k] x_k` and `y1 += sum_k a[1][k] x_k` in one pass over `x0..x3`.
#[inline]
fn axpy2x4(a: [[f64; 4]; 2], x: [&[f64]; 4], y0: &mut [f64], y1: &mut [f64]) {
    let n = y0.len();
    let (y1, x) = (&mut y1[..n], [&x[0][..n], &x[1][..n], &x[2][..n], &x[3][..n]]);
    #[cfg(target_arch = "x86_64")]
    if fast_simd() {
        // SAFETY: the CPU has AVX2 and FMA; every slice has length n.
        unsafe { avx2::axpy2x4(a, x, y0, y1) };
        return;
    }
    axpy4(a[0], x[0], x[1], x[2], x[3], y0);
    axpy4(a[1], x[0], x[1], x[2], x[3], y1);
}

/// One classical Gram-Schmidt pass for every row of the row-major `rows` (`m x n`) against the
/// first `count` orthonormal rows of `basis`: `rows -= (rows Q^T) Q`. The rows are taken two at a
/// time, so each basis row is loaded once per pair of rows (the projection of a level's Jacobian is
/// the solver's largest single cost); an odd last row goes through [`project_out`]. `coeffs` needs
/// `2 * count` entries of scratch.
pub fn project_rows_out(rows: &mut [f64], n: usize, basis: &[f64], count: usize, coeffs: &mut [f64]) {
    if count == 0 || n == 0 {
        return;
    }
    let basis = &basis[..count * n];
    let blocks = count / 4;
    let mut pairs = rows.chunks_exact_mut(2 * n);
    for pair in &mut pairs {
        let (r0, r1) = pair.split_at_mut(n);
        let (c0, c1) = coeffs[..2 * count].split_at_mut(count);
        for (b, block) in basis.chunks_exact(4 * n).enumerate() {
            let q = [&block[..n], &block[n..2 * n], &block[2 * n..3 * n], &block[3 * n..]];
            let [d0, d1] = dot2x4(r0, r1, q);
            c0[4 * b..4 * b + 4].copy_from_slice(&d0);
            c1[4 * b..4 * b + 4].copy_from_slice(&d1);
        }
        for (k, q) in basis.chunks_exact(n).enumerate().skip(blocks * 4) {
            c0[k] = dot(q, r0);
            c1[k] = dot(q, r1);
        }
        for (b, block) in basis.chunks_exact(4 * n).enumerate() {
            let q = [&block[..n], &block[n..2 * n], &block[2 * n..3 * n], &block[3 * n..]];
            let negate = |c: &[f64]| [-c[4 * b], -c[4 * b + 1], -c[4 * b + 2], -c[4 * b + 3]];
            axpy2x4([negate(c0), negate(c1)], q, r0, r1);
        }
        for (k, q) in basis.chunks_exact(n).enumerate().skip(blocks * 4) {
            axpy(-c0[k], q, r0);
            axpy(-c1[k], q, r1);
        }
    }
    let last = pairs.into_remainder();
    if last.len() == n {
        project_out(last, basis, count, coeffs);
    }
}

/// Orthogonalises `v` against the first `count` orthonormal rows of `basis`; returns its norm before
/// and after (`v` is left unnormalised) and whether it took a second pass. `coeffs` (`count`
/// entries) receives the total components removed, `second` (`count` entries) is scratch.
///
/// One classical Gram-Schmidt pass leaves components along the basis of about `eps` times the norm
/// before the pass, so `v` is orthogonal to working precision unless the pass cancelled most of it;
/// a second pass then restores orthogonality ("twice is enough"). It runs when the norm dropped below
/// `keep_above` times its value before the pass: the Kahan-Parlett `1/sqrt(2)` keeps `v` orthogonal
/// to working precision, a smaller value accepts a known loss (up to `1 / keep_above` ulps) in
/// exchange for the pass.
pub fn orthogonalize(
    v: &mut [f64],
    basis: &[f64],
    count: usize,
    keep_above: f64,
    coeffs: &mut [f64],
    second: &mut [f64],
) -> (f64, f64, bool) {
    let before = norm(v);
    if count == 0 {
        return (before, before, false);
    }
    project_out(v, basis, count, coeffs);
    let (after, again) = reproject_if_cancelled(v, before, keep_above, basis, count, second);
    if again {
        for (c, d) in coeffs[..count].iter_mut().zip(&second[..count]) {
            *c += d;
        }
    }
    (before, after, again)
}

/// The second half of [`orthogonalize`], for a `v` that has had one pass against the basis: when
/// that pass left less than `keep_above` of `before` (its norm before the pass), projects it once
/// more, with the components of that pass in `second`. Returns the norm of `v` and whether it
/// projected. [`orthogonalize`] uses the Kahan-Parlett `1/sqrt(2)`, which keeps a vector orthogonal
/// to working precision; a caller that tracks the remaining components (about `eps * before` after
/// one pass) can accept more cancellation.
pub fn reproject_if_cancelled(
    v: &mut [f64],
    before: f64,
    keep_above: f64,
    basis: &[f64],
    count: usize,
    second: &mut [f64],
) -> (f64, bool) {
    let after = norm(v);
    if after < keep_above * before {
        project_out(v, basis, count, second);
        (norm(v), true)
    } else {
        (after, false)
    }
}

/// Cholesky factorisation `A + shift I = R^T R` of a symmetric `A` (`m x m`, row-major; only its
/// upper triangle is read), into `r` (`m x m`, row-major, upper triangular, lower part zeroed) **with
/// the reciprocals `1 / r_kk` stored on the diagonal**, so that the factorisation and
/// [`cholesky_solve`] multiply instead of dividing on their dependency chains.
///
/// Right-looking (outer-product) order: after pivot `k`, every later row of the trailing upper
/// triangle is updated with one contiguous `axpy`, which vectorises, where the dot-product form would
/// run `m^2 / 2` short dependent dot products. Returns false, with `r` unspecified, when a pivot is not
/// positive (or not finite): `A + shift I` is then not positive definite, so `shift = -t^2` tests
/// whether every eigenvalue of `A` exceeds `t^2`.
///
/// Up to 16 rows the same arithmetic, in the same order (so the same bits), runs on rows of a
/// fixed width ([`cholesky_small`]).
pub fn cholesky(a: &[f64], m: usize, shift: f64, r: &mut [f64]) -> bool {
    match m {
        0..=4 => cholesky_small::<4>(a, m, shift, r),
        5..=8 => cholesky_small::<8>(a, m, shift, r),
        9..=12 => cholesky_small::<12>(a, m, shift, r),
        13..=16 => cholesky_small::<16>(a, m, shift, r),
        _ => cholesky_general(a, m, shift, r),
    }
}

/// [`cholesky`] for `m <= W`: the factor's rows as `W`-lane arrays, so every update of the trailing
/// rows is one fixed-length vector operation instead of an `axpy` call of length 1 to `m - 1` (the
/// solver factorises every level's shifted Gram matrix each pass, 2 to 12 rows on the bench). Each
/// entry on or above the diagonal receives the same operations in the same order as in
/// [`cholesky_general`]; the updates also write below the diagonal, which is zeroed at the end.
fn cholesky_small<const W: usize>(a: &[f64], m: usize, shift: f64, r: &mut [f64]) -> bool {
    debug_assert!(m <= W);
    let mut rows = [[0.0f64; W]; W];
    for (i, row) in rows.iter_mut().enumerate().take(m) {
        row[i..m].copy_from_slice(&a[i * m + i..(i + 1) * m]);
        row[i] += shift;
    }
    for k in 0..m {
        let pivot = rows[k][k];
        let positive = pivot > 0.0 && pivot.is_finite();
        if !positive {
            return false;
        }
        let inverse = 1.0 / pivot.sqrt();
        let mut row_k = [0.0f64; W];
        for (c, value) in row_k.iter_mut().enumerate() {
            *value = if c > k { rows[k][c] * inverse } else { 0.0 };
        }
        for i in k + 1..m {
            let factor = row_k[i];
            let row_i = &mut rows[i];
            for c in 0..W {
                row_i[c] -= factor * row_k[c];
            }
        }
        row_k[k] = inverse;
        rows[k] = row_k;
    }
    for (i, (target, row)) in r[..m * m].chunks_exact_mut(m).zip(&rows).enumerate() {
        target[..i].fill(0.0);
        target[i..].copy_from_slice(&row[i..m]);
    }
    true
}

/// [`cholesky`] for any size.
fn cholesky_general(a: &[f64], m: usize, shift: f64, r: &mut [f64]) -> bool {
    let r = &mut r[..m * m];
    for i in 0..m {
        let row = &mut r[i * m..(i + 1) * m];
        row[..i].fill(0.0);
        row[i..].copy_from_slice(&a[i * m + i..(i + 1) * m]);
        row[i] += shift;
    }
    for k in 0..m {
        let (done, rest) = r.split_at_mut((k + 1) * m);
        let row_k = &mut done[k * m..];
        let pivot = row_k[k];
        let positive = pivot > 0.0 && pivot.is_finite();
        if !positive {
            return false;
        }
        let inverse = 1.0 / pivot.sqrt();
        row_k[k] = inverse;
        scale(inverse, &mut row_k[k + 1..]);
        let row_k = &row_k[..];
        for (offset, row_i) in rest.chunks_exact_mut(m).enumerate() {
            let i = k + 1 + offset;
            axpy(-row_k[i], &row_k[i..], &mut row_i[i..]);
        }
    }
    true
}

/// Solves `R^T R x = b` in place for the factor of [`cholesky`] (reciprocal diagonal).
pub fn cholesky_solve(r: &[f64], m: usize, b: &mut [f64]) {
    // R^T y = b, column by column of R^T (rows of R, contiguous).
    for k in 0..m {
        let row = &r[k * m..(k + 1) * m];
        let y = b[k] * row[k];
        b[k] = y;
        axpy(-y, &row[k + 1..], &mut b[k + 1..]);
    }
    // R x = y.
    for i in (0..m).rev() {
        let row = &r[i * m..(i + 1) * m];
        let s = b[i] - dot(&row[i + 1..], &b[i + 1..m]);
        b[i] = s * row[i];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The AVX2 `axpy` and plane rotation use separate multiplies and adds, so they must give the
    /// portable loops' bits exactly, at every length (vector body and scalar tail).
    #[test]
    #[cfg(target_arch = "x86_64")]
    fn simd_axpy_and_rotation_keep_the_portable_bits() {
        if !fast_simd() {
            eprintln!("no AVX2 on this CPU: nothing to compare");
            return;
        }
        let value = |i: usize, salt: f64| ((i as f64 + salt) * 0.731).sin() * 10f64.powi((i % 7) as i32 - 3);
        for len in 0..23 {
            let x: Vec<f64> = (0..len).map(|i| value(i, 0.3)).collect();
            let y: Vec<f64> = (0..len).map(|i| value(i, 1.7)).collect();
            let alpha = -0.372_913_5;
            let mut fast = y.clone();
            // SAFETY: AVX2 checked above; equal lengths.
            unsafe { avx2::axpy(alpha, &x, &mut fast) };
            let portable: Vec<f64> = y.iter().zip(&x).map(|(y, x)| y + alpha * x).collect();
            assert!(fast.iter().zip(&portable).all(|(a, b)| a.to_bits() == b.to_bits()), "axpy, length {len}");

            let (c, s) = (0.8f64.cos(), 0.8f64.sin());
            let (mut p, mut q) = (x.clone(), y.clone());
            // SAFETY: as above.
            unsafe { avx2::rotate(&mut p, &mut q, c, s) };
            for k in 0..len {
                assert_eq!(p[k].to_bits(), (c * x[k] - s * y[k]).to_bits(), "rotation, length {len}, entry {k}");
                assert_eq!(q[k].to_bits(), (s * x[k] + c * y[k]).to_bits(), "rotation, length {len}, entry {k}");
            }
        }
    }

    #[test]
    fn all_finite_finds_any_non_finite_entry() {
        for len in [0usize, 1, 7, 8, 9, 23] {
            let v: Vec<f64> = (0..len).map(|i| i as f64 - 3.5).collect();
            assert!(all_finite(&v), "len {len}");
            for k in 0..len {
                for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
                    let mut w = v.clone();
                    w[k] = bad;
                    assert!(!all_finite(&w), "len {len}, entry {k} = {bad}");
                }
            }
        }
        assert!(all_finite(&[f64::MAX, -f64::MAX, f64::MIN_POSITIVE, -0.0]));
    }

    /// The fixed-width factorisation gives the general one's bits, and fails where it fails.
    #[test]
    fn small_cholesky_keeps_the_general_bits() {
        for m in 1..=16 {
            let cols = m + 2;
            let b: Vec<f64> = (0..m * cols).map(|i| ((i * 53 % 97) as f64 / 97.0 - 0.5) * 0.7).collect();
            let mut g = vec![0.0; m * m];
            gram(&b, m, cols, &mut g);
            let trace: f64 = (0..m).map(|i| g[i * m + i]).sum();
            for shift in [0.0, 1e-3, -1e-4 * trace, -0.2 * trace, -trace] {
                let (mut small, mut general) = (vec![7.0; m * m], vec![7.0; m * m]);
                let ok_small = match m {
                    0..=4 => cholesky_small::<4>(&g, m, shift, &mut small),
                    5..=8 => cholesky_small::<8>(&g, m, shift, &mut small),
                    9..=12 => cholesky_small::<12>(&g, m, shift, &mut small),
                    _ => cholesky_small::<16>(&g, m, shift, &mut small),
                };
                let ok_general = cholesky_general(&g, m, shift, &mut general);
                assert_eq!(ok_small, ok_general, "m = {m}, shift {shift}");
                if ok_general {
                    for (x, y) in small.iter().zip(&general) {
                        assert_eq!(x.to_bits(), y.to_bits(), "m = {m}, shift {shift}");
                    }
                }
            }
        }
    }

    #[test]
    fn cholesky_solves_and_detects_the_shift() {
        // A = B B^T + I has every eigenvalue at least 1: the shift -1 + 1e-9 keeps it definite, the
        // shift -trace(A) (at least its largest eigenvalue) does not.
        let m = 4;
        let b: Vec<f64> = (0..16).map(|i| ((i * 7 % 11) as f64 - 5.0) * 0.1).collect();
        let mut a = [0.0; 16];
        for i in 0..m {
            for j in 0..m {
                a[i * m + j] = dot(&b[i * m..(i + 1) * m], &b[j * m..(j + 1) * m]) + if i == j { 1.0 } else { 0.0 };
            }
        }
        let mut r = [0.0; 16];
        assert!(cholesky(&a, m, 0.0, &mut r));
        let x_true = [1.0, -2.0, 0.5, 3.0];
        let mut rhs = [0.0; 4];
        mat_vec(&a, m, &x_true, &mut rhs);
        cholesky_solve(&r, m, &mut rhs);
        for (x, t) in rhs.iter().zip(&x_true) {
            assert!((x - t).abs() < 1e-13);
        }
        assert!(cholesky(&a, m, -1.0 + 1e-9, &mut r));
        let trace: f64 = (0..m).map(|i| a[i * m + i]).sum();
        assert!(!cholesky(&a, m, -trace, &mut r));
    }

    #[test]
    fn kernels_agree_with_naive_loops() {
        let a: Vec<f64> = (0..23).map(|i| (i as f64 * 0.37).sin()).collect();
        let b: Vec<f64> = (0..23).map(|i| (i as f64 * 0.91).cos()).collect();
        let naive: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
        assert!((dot(&a, &b) - naive).abs() < 1e-14);
        // The Gram matrix's four-at-a-time entries are the bits of plain dot products.
        let rows: Vec<f64> = (0..7 * 23).map(|i| (i as f64 * 0.53).sin()).collect();
        let mut g = vec![0.0; 49];
        gram(&rows, 7, 23, &mut g);
        for i in 0..7 {
            for j in 0..7 {
                let expected = dot(&rows[i * 23..(i + 1) * 23], &rows[j * 23..(j + 1) * 23]);
                assert_eq!(g[i * 7 + j].to_bits(), expected.to_bits(), "entry {i},{j}");
            }
        }
        // Orthogonalising against an orthonormal pair leaves nothing along it.
        let mut basis = vec![0.0; 2 * 23];
        basis[0] = 1.0;
        basis[23 + 5] = 1.0;
        let mut v = a.clone();
        let (mut coeffs, mut second) = ([0.0; 2], [0.0; 2]);
        let _ = orthogonalize(&mut v, &basis, 2, std::f64::consts::FRAC_1_SQRT_2, &mut coeffs, &mut second);
        assert_eq!(v[0], 0.0);
        assert_eq!(v[5], 0.0);
        assert_eq!(v[7], a[7]);
    }
}
