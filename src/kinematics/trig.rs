//! Sines and cosines of every joint angle at once, for forward kinematics.
//!
//! Forward kinematics needs `sin` and `cos` of each rotational degree of freedom, about fifty per
//! call on the default humanoid and two or three calls per solver iteration. The C library computes
//! them one at a time (about 40 cycles each, a tenth of the forward kinematics), while all the
//! angles are known before the joint loop starts, so [`sin_cos_into`] computes them in one
//! branch-free loop that the compiler vectorises.
//!
//! The method is the classic one (Cody & Waite range reduction, a polynomial on the reduced
//! argument): `x = r + k pi/2` with `k` the nearest integer to `x 2/pi` and `|r| <= pi/4`; `pi/2` is
//! split into three parts (the fdlibm values, 33 + 33 + 53 bits) so that `k` times each of the first
//! two is exact for `|k| < 2^20`; then `sin r` and `cos r` are their Taylor polynomials to degree 17
//! and 16, whose truncation error on `|r| <= pi/4` is below `1e-18`, so the result is within about
//! one ulp of the exact value (the test compares it with the C library on a million angles). The
//! quadrant `k mod 4` swaps and negates the pair. Angles beyond [`REDUCED_EXACTLY_BELOW`] in
//! magnitude, and non-finite ones, go to [`f64::sin_cos`].

/// `pi/2` in three parts: the first two have 33 significant bits, so `k * PI_2_HI` and
/// `k * PI_2_MID` are exact for `|k| < 2^20`; their sum with `PI_2_LO` is `pi/2` to about 120 bits.
const PI_2_HI: f64 = 1.570_796_326_734_125_6;
const PI_2_MID: f64 = 6.077_100_506_303_966e-11;
const PI_2_LO: f64 = 2.022_266_248_795_950_6e-21;
const TWO_OVER_PI: f64 = std::f64::consts::FRAC_2_PI;
/// Largest `|x|` reduced with the three-part constant: `|k| <= 2^17` keeps every product exact.
pub const REDUCED_EXACTLY_BELOW: f64 = 2e5;
/// `1.5 * 2^52`: adding it rounds a value below `2^51` in magnitude to an integer, held in the low
/// bits of the sum's mantissa (so the quadrant is read without a float-to-integer conversion, which
/// AVX2 lacks for 64-bit lanes).
const ROUNDER: f64 = 6_755_399_441_055_744.0;

/// Taylor coefficients of `(sin r - r) / (-r^3)` in `z = r^2`, highest first:
/// `1/3! - z/5! + ... - z^7/17!`.
const SIN_TAYLOR: [f64; 8] = [
    -1.0 / 355_687_428_096_000.0, // -1/17!
    1.0 / 1_307_674_368_000.0,    // 1/15!
    -1.0 / 6_227_020_800.0,       // -1/13!
    1.0 / 39_916_800.0,           // 1/11!
    -1.0 / 362_880.0,             // -1/9!
    1.0 / 5_040.0,                // 1/7!
    -1.0 / 120.0,                 // -1/5!
    1.0 / 6.0,                    // 1/3!
];
/// Taylor coefficients of `(cos r - 1 + r^2/2) / r^4` in `z = r^2`, highest first:
/// `1/4! - z/6! + ... + z^6/16!`.
const COS_TAYLOR: [f64; 7] = [
    1.0 / 20_922_789_888_000.0, // 1/16!
    -1.0 / 87_178_291_200.0,    // -1/14!
    1.0 / 479_001_600.0,        // 1/12!
    -1.0 / 3_628_800.0,         // -1/10!
    1.0 / 40_320.0,             // 1/8!
    -1.0 / 720.0,               // -1/6!
    1.0 / 24.0,                 // 1/4!
];

/// `sum_k c_k z^(len - 1 - k)` by Horner's rule.
#[inline(always)]
fn horner(z: f64, coefficients: &[f64]) -> f64 {
    coefficients.iter().fold(0.0, |p, c| p * z + c)
}

/// `sin r` for `|r| <= pi/4`, to degree 17.
#[inline(always)]
fn sin_reduced(r: f64) -> f64 {
    let z = r * r;
    r - r * z * horner(z, &SIN_TAYLOR)
}

/// `cos r` for `|r| <= pi/4`, to degree 16: `1 - z/2 + z^2 p`, with the large terms added last.
#[inline(always)]
fn cos_reduced(r: f64) -> f64 {
    let z = r * r;
    let half = 0.5 * z;
    let w = 1.0 - half;
    w + (((1.0 - w) - half) + z * z * horner(z, &COS_TAYLOR))
}

/// `(sin x, cos x)`, within about one ulp, branch-free for `|x| < REDUCED_EXACTLY_BELOW` (the
/// caller sends the rest to [`f64::sin_cos`]).
#[inline(always)]
fn sin_cos_reduced(x: f64) -> (f64, f64) {
    let shifted = x * TWO_OVER_PI + ROUNDER;
    let quadrant = shifted.to_bits();
    let k = shifted - ROUNDER;
    let r = ((x - k * PI_2_HI) - k * PI_2_MID) - k * PI_2_LO;
    let (s, c) = (sin_reduced(r), cos_reduced(r));
    // x = r + k pi/2: an odd k swaps the pair; sin changes sign for k = 2, 3 and cos for k = 1, 2
    // (mod 4). The low bits of the rounded sum are those of k in two's complement.
    let odd = quadrant & 1 != 0;
    let (s, c) = if odd { (c, s) } else { (s, c) };
    let sin_negative = quadrant & 2 != 0;
    let cos_negative = quadrant.wrapping_add(1) & 2 != 0;
    (if sin_negative { -s } else { s }, if cos_negative { -c } else { c })
}

/// `sin` and `cos` of every entry of `angles`, into `sin` and `cos` (same length, or the shortest of
/// the three).
///
/// ```
/// let angles = [0.0, 0.5, -2.0, 1e6];
/// let (mut sin, mut cos) = ([0.0; 4], [0.0; 4]);
/// primo::kinematics::trig::sin_cos_into(&angles, &mut sin, &mut cos);
/// for (i, x) in angles.iter().enumerate() {
///     assert!((sin[i] - x.sin()).abs() < 1e-15 && (cos[i] - x.cos()).abs() < 1e-15);
/// }
/// ```
pub fn sin_cos_into(angles: &[f64], sin: &mut [f64], cos: &mut [f64]) {
    // Also true for NaN, whose comparisons are all false.
    let outside = |x: f64| x.abs().partial_cmp(&REDUCED_EXACTLY_BELOW) != Some(std::cmp::Ordering::Less);
    let mut any_outside = false;
    for ((x, s), c) in angles.iter().zip(sin.iter_mut()).zip(cos.iter_mut()) {
        let (a, b) = sin_cos_reduced(*x);
        *s = a;
        *c = b;
        any_outside |= outside(*x);
    }
    if any_outside {
        for ((x, s), c) in angles.iter().zip(sin.iter_mut()).zip(cos.iter_mut()) {
            if outside(*x) {
                (*s, *c) = x.sin_cos();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Distance in units in the last place between two finite doubles of the same sign region.
    fn ulps(a: f64, b: f64) -> f64 {
        let scale = f64::EPSILON * a.abs().max(b.abs()).max(f64::MIN_POSITIVE);
        (a - b).abs() / scale
    }

    #[test]
    fn agrees_with_the_c_library_to_about_one_ulp() {
        // Angles of every size a skeleton produces (and far beyond), deterministic.
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let count = 1 << 20;
        let angles: Vec<f64> = (0..count)
            .map(|i| {
                let span = [1e-8, 0.1, 1.0, std::f64::consts::PI, 10.0, 1e3, 1.9e5][i % 7];
                (2.0 * next() - 1.0) * span
            })
            .collect();
        let (mut sin, mut cos) = (vec![0.0; count], vec![0.0; count]);
        sin_cos_into(&angles, &mut sin, &mut cos);
        let mut worst = 0.0f64;
        for ((x, s), c) in angles.iter().zip(&sin).zip(&cos) {
            let (es, ec) = x.sin_cos();
            // Absolute error in units of eps: near a zero of sin or cos the relative error of any
            // method is dominated by the reduction, so this is the meaningful bound there.
            assert!((s - es).abs() <= 2.0 * f64::EPSILON, "sin({x}) = {s}, expected {es}");
            assert!((c - ec).abs() <= 2.0 * f64::EPSILON, "cos({x}) = {c}, expected {ec}");
            if es.abs() > 0.5 {
                worst = worst.max(ulps(*s, es));
            }
            if ec.abs() > 0.5 {
                worst = worst.max(ulps(*c, ec));
            }
        }
        assert!(worst <= 2.0, "worst relative error {worst} ulps away from the zeros");
    }

    #[test]
    fn exact_values_signs_and_the_fallback() {
        let angles =
            [0.0, -0.0, std::f64::consts::FRAC_PI_2, -std::f64::consts::PI, 3e5, -1e300, f64::NAN, f64::INFINITY];
        let (mut sin, mut cos) = ([9.0; 8], [9.0; 8]);
        sin_cos_into(&angles, &mut sin, &mut cos);
        assert_eq!((sin[0], cos[0]), (0.0, 1.0));
        assert!(sin[1] == 0.0 && cos[1] == 1.0);
        assert!((sin[2] - 1.0).abs() < 1e-16 && cos[2].abs() < 1e-16);
        assert!(sin[3].abs() < 1e-15 && (cos[3] + 1.0).abs() < 1e-16);
        for i in 4..6 {
            assert_eq!((sin[i], cos[i]), angles[i].sin_cos(), "beyond the reduced range: the C library");
        }
        assert!(sin[6].is_nan() && cos[6].is_nan() && sin[7].is_nan() && cos[7].is_nan());
    }
}
