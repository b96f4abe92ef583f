//! Fixed-decimal number text for the row writers (BVH motion, positions CSV, TRC).
//!
//! The writers print every value with a fixed number of decimals, and millions of values per run:
//! through `write!("{:.6}")` the standard library's exact float-to-decimal conversion was a large
//! share of the main job. [`push_fixed`] gives the same text, byte for byte, without it: it scales
//! the value by `10^decimals` in floating point, rounds to an integer and prints that integer with a
//! decimal point inserted.
//!
//! Why this is exact: the scaled product `v * 10^d` is computed with one rounding, so it is within
//! half an ulp of the true product. The true product of a binary float and `10^d` (d >= 1) is never
//! exactly halfway between two integers (that would need `v = (2k+1) / (2 * 10^d)`, which has a
//! factor 5 in its denominator and so is no binary float), so the standard library's rounding of the
//! exact value is the nearest integer to it. The nearest integer to the computed product is the same
//! one unless the computed product lies within an ulp of a half-integer; those rare values, values
//! too large for the integer path, and non-finite values go through `write!` instead. No crate was
//! used: the ones at hand (`ryu`, `zmij`, `itoa`) print shortest round-trip floats or integers, not
//! a fixed number of decimals with the standard library's rounding.

use std::fmt::Write as _;

/// Most decimals the fast path handles (`10^MAX_DECIMALS` must be exact in an `f64`).
pub const MAX_DECIMALS: usize = 15;

/// Appends `v` with `decimals` digits after the point, exactly as `format!("{v:.decimals$}")`
/// writes it (a minus sign for every negative value, `-0.0` included; `NaN`, `inf`).
pub fn push_fixed(out: &mut String, v: f64, decimals: usize) {
    if let Some((negative, scaled)) = scaled_integer(v, decimals) {
        let mut digits = itoa::Buffer::new();
        let text = digits.format(scaled);
        if negative {
            out.push('-');
        }
        if text.len() > decimals {
            let (whole, fraction) = text.split_at(text.len() - decimals);
            out.push_str(whole);
            out.push('.');
            out.push_str(fraction);
        } else {
            // Below 1: a zero before the point and the fraction padded with leading zeros.
            out.push_str("0.");
            out.extend(std::iter::repeat_n('0', decimals - text.len()));
            out.push_str(text);
        }
    } else {
        let _ = write!(out, "{v:.decimals$}");
    }
}

/// The sign and `round(|v| * 10^decimals)` when that integer is certainly the one the standard
/// library's exact conversion rounds to (see the module docs); `None` when the slow path must decide.
fn scaled_integer(v: f64, decimals: usize) -> Option<(bool, u64)> {
    if !v.is_finite() || decimals == 0 || decimals > MAX_DECIMALS {
        return None;
    }
    let scale = 10f64.powi(decimals as i32);
    let x = v.abs() * scale;
    // Below 2^52 every half-integer is representable and the integer fits a u64 exactly.
    if x >= 4_503_599_627_370_496.0 {
        return None;
    }
    let floor = x.floor();
    let fraction = x - floor;
    // One ulp of x is at most |x| * 2^-52; four of them keep clear of any doubt about the rounding
    // of the product (and of the tiny subnormal range, where the margin is floored).
    let margin = (x * (4.0 / 4_503_599_627_370_496.0)).max(f64::MIN_POSITIVE);
    if (fraction - 0.5).abs() <= margin {
        return None;
    }
    let rounded = if fraction > 0.5 { floor + 1.0 } else { floor };
    Some((v.is_sign_negative(), rounded as u64))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(v: f64, decimals: usize) {
        let mut fast = String::new();
        push_fixed(&mut fast, v, decimals);
        assert_eq!(fast, format!("{v:.decimals$}"), "value {v:e} ({:#x}) with {decimals} decimals", v.to_bits());
    }

    #[test]
    fn same_text_as_the_standard_library_on_edge_values() {
        let edges = [
            0.0,
            -0.0,
            1e-9,
            -1e-9,
            0.5,
            -0.5,
            0.0000005,
            0.00000049999999999,
            0.0000015,
            1.0000005,
            0.1234565,
            0.9999995,
            -0.9999995,
            9.9999999,
            123_456_789.123_456_78,
            4.5e9,
            4.5e15,
            1e300,
            -1e300,
            f64::MIN_POSITIVE,
            5e-324,
            f64::MAX,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ];
        for v in edges {
            for d in [1, 2, 6, 8, 10, 15] {
                check(v, d);
            }
        }
    }

    #[test]
    fn same_text_as_the_standard_library_on_random_values() {
        // A fixed xorshift sequence: random bit patterns (every exponent) and values near the
        // rounding boundaries of 6 and 8 decimals, where a naive scale-and-round goes wrong.
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        for _ in 0..200_000 {
            let bits = next();
            let any = f64::from_bits(bits);
            check(any, 6);
            check(any, 8);
            let metres = (bits >> 11) as f64 / (1u64 << 53) as f64 * 20.0 - 10.0;
            check(metres, 6);
            check(metres, 8);
            let k = (next() % 20_000_000) as f64 - 10_000_000.0;
            let near_half = (k + 0.5) / 1e6;
            check(near_half, 6);
            check(f64::from_bits(near_half.to_bits() + 1), 6);
            check(f64::from_bits(near_half.to_bits().wrapping_sub(1)), 6);
            let near_half_8 = (k + 0.5) / 1e8;
            check(near_half_8, 8);
        }
    }
}
