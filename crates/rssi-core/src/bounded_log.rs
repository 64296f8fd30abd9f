//! A base-10 logarithm with a proven error bound, for screening exact grid scans.
//!
//! A grid scan's cost is the `log10` of every node-to-sample distance (with
//! the square root before it). A scan that must return the node its
//! exhaustive evaluation returns, bit for bit, can first bound every node's
//! cost with this cheaper logarithm and then evaluate exactly only the nodes
//! the bound cannot rule out ([`crate::baselines::grid_fit`]).
//!
//! [`log10_of_root`] takes the *squared* distance, so the square root goes
//! too, and is built from arithmetic and bit operations alone (no table, no
//! branch), which the compiler packs into SIMD lanes.

use crate::geometry::Point3;

/// `|log10_of_root(x) − log10(√x)|` is at most this for every `x` it accepts.
///
/// The series below is cut after its `t¹³` term, whose remainder is below
/// 5·10⁻¹³ in `ln m`; the rounding of the dozen operations on numbers up to
/// `|e·ln 2| ≤ 710` adds at most about 10⁻¹³. Half of that, divided by
/// `ln 10`, is under 2·10⁻¹³ in `log10 √x`; the bound allows fifty times as
/// much (test `the_error_stays_within_the_bound`).
pub const LOG10_OF_ROOT_ERROR_BOUND: f64 = 1e-11;

/// `log10(√x)` within [`LOG10_OF_ROOT_ERROR_BOUND`], for every positive,
/// normal, finite `x`; `NaN` for anything else (zero, subnormal, infinite,
/// negative or `NaN`), so a caller can count such a value as unknown.
///
/// `x = m·2^e` with `m` in `[√½, √2)`, and `ln m = 2·atanh t` with
/// `t = (m − 1)/(m + 1)`, `|t| ≤ 0.1716`, summed to its `t¹³` term.
#[inline(always)]
pub fn log10_of_root(x: f64) -> f64 {
    const MANTISSA: u64 = 0x000F_FFFF_FFFF_FFFF;
    const ONE_EXPONENT: u64 = 0x3FF0_0000_0000_0000;
    // `2⁵² + k` for the 11-bit biased exponent `k`, read as a float: `k` exactly.
    const TWO_52: u64 = 0x4330_0000_0000_0000;
    const TWO_52_PLUS_BIAS: f64 = 4_503_599_627_371_519.0; // 2⁵² + 1023
    let bits = x.to_bits();
    let mut exponent = f64::from_bits(TWO_52 | (bits >> 52)) - TWO_52_PLUS_BIAS;
    let mut mantissa = f64::from_bits((bits & MANTISSA) | ONE_EXPONENT);
    let halve = mantissa >= std::f64::consts::SQRT_2;
    mantissa = if halve { 0.5 * mantissa } else { mantissa };
    exponent = if halve { exponent + 1.0 } else { exponent };
    let t = (mantissa - 1.0) / (mantissa + 1.0);
    let u = t * t;
    let series = 1.0
        + u * (1.0 / 3.0
            + u * (1.0 / 5.0
                + u * (1.0 / 7.0 + u * (1.0 / 9.0 + u * (1.0 / 11.0 + u * (1.0 / 13.0))))));
    let ln_x = exponent * std::f64::consts::LN_2 + 2.0 * t * series;
    let value = ln_x * (0.5 / std::f64::consts::LN_10);
    if (f64::MIN_POSITIVE..=f64::MAX).contains(&x) {
        value
    } else {
        f64::NAN
    }
}

/// The largest `|log10 d|` a screen can meet between `point` and a point
/// of the box `[lower, upper]` (per axis; an axis the box does not have
/// lies at `fixed_m`), with `d` floored at `floor_m` as the scans floor it,
/// plus one: the size a screen's rounding allowance is taken on.
pub fn max_abs_log10_distance(
    point: &Point3,
    lower: &[f64],
    upper: &[f64],
    fixed_m: f64,
    floor_m: f64,
) -> f64 {
    let farthest_sq: f64 = [point.x_m, point.y_m, point.z_m]
        .iter()
        .enumerate()
        .map(|(axis, v)| {
            let (lo, hi) = match (lower.get(axis), upper.get(axis)) {
                (Some(lo), Some(hi)) => (*lo, *hi),
                _ => (fixed_m, fixed_m),
            };
            (v - lo).abs().max((v - hi).abs()).powi(2)
        })
        .sum();
    floor_m
        .log10()
        .abs()
        .max(farthest_sq.sqrt().max(1.0).log10())
        + 1.0
}

/// Bounds on the exact value of a cost `½‖v‖²` from a screened one: the
/// screened cost `cost` lies within `rounding` of its own exact value, and
/// its vector within `root_error` (in norm) of the exact cost's vector, so
/// the exact cost lies in `[½(max(0, √(2(c − r)) − e))², ½(√(2(c + r)) + e)²]`.
#[inline]
pub fn half_squared_norm_bounds(cost: f64, rounding: f64, root_error: f64) -> (f64, f64) {
    let root = |c: f64| (2.0 * c.max(0.0)).sqrt();
    let lower = 0.5 * (root(cost - rounding) - root_error).max(0.0).powi(2);
    let upper = 0.5 * (root(cost + rounding) + root_error).powi(2);
    (lower, upper)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SeededRng;

    fn error(x: f64) -> f64 {
        (log10_of_root(x) - x.sqrt().log10()).abs()
    }

    #[test]
    fn the_error_stays_within_the_bound() {
        // Log-uniform over the whole normal range, and densely over the
        // squared distances of a grid scan (10⁻¹² to 10¹² m²).
        let mut rng = SeededRng::from_seed(77);
        let mut worst: f64 = 0.0;
        for _ in 0..400_000 {
            let wide = 10f64.powf(rng.uniform_in(-307.0, 308.0));
            let scan = 10f64.powf(rng.uniform_in(-12.0, 12.0));
            worst = worst.max(error(wide)).max(error(scan));
        }
        // Where the reduction switches (√2, 1, 2) and the ends of the range.
        let sqrt_2 = std::f64::consts::SQRT_2;
        for x in [
            1.0,
            2.0,
            0.5,
            sqrt_2,
            sqrt_2.next_down(),
            sqrt_2.next_up(),
            2.0 * sqrt_2,
            (2.0 * sqrt_2).next_down(),
            1.0f64.next_down(),
            1.0f64.next_up(),
            f64::MIN_POSITIVE,
            f64::MAX,
            1e-12,
            1e12,
        ] {
            worst = worst.max(error(x));
        }
        // The observed error is far inside the bound the screens rely on.
        assert!(worst < LOG10_OF_ROOT_ERROR_BOUND / 20.0, "worst {worst:e}");
        assert!(worst > 0.0, "the series is not exact; a zero means no test");
    }

    #[test]
    fn exact_powers_of_ten_come_out_exactly_or_nearly() {
        for k in -30..=30 {
            let x = 10f64.powi(2 * k);
            assert!((log10_of_root(x) - k as f64).abs() < 1e-12, "{k}");
        }
    }

    #[test]
    fn no_point_of_the_box_lies_farther_in_log_distance() {
        let mut rng = SeededRng::from_seed(91);
        for _ in 0..200 {
            let (lower, upper) = ([-300.0, -200.0], [400.0, 250.0]);
            let fixed_m = rng.uniform_in(0.0, 50.0);
            let point = Point3::new(
                rng.uniform_in(-2_000.0, 2_000.0),
                rng.uniform_in(-2_000.0, 2_000.0),
                rng.uniform_in(0.0, 150.0),
            );
            let bound = max_abs_log10_distance(&point, &lower, &upper, fixed_m, 1e-6);
            for _ in 0..50 {
                let q = Point3::new(
                    rng.uniform_in(lower[0], upper[0]),
                    rng.uniform_in(lower[1], upper[1]),
                    fixed_m,
                );
                let log = point.distance_m(&q).max(1e-6).log10().abs();
                assert!(log + 1.0 <= bound, "{log} {bound}");
            }
            // Its own corner is as far as it goes, and no farther than one more decade.
            let corner = Point3::new(
                if point.x_m > 50.0 { lower[0] } else { upper[0] },
                if point.y_m > 25.0 { lower[1] } else { upper[1] },
                fixed_m,
            );
            assert!(
                bound <= point.distance_m(&corner).max(1e-6).log10().abs().max(6.0) + 1.0 + 1e-12
            );
        }
    }

    #[test]
    fn values_outside_the_normal_range_are_nan() {
        for x in [
            0.0,
            -0.0,
            -1.0,
            f64::MIN_POSITIVE / 2.0,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
        ] {
            assert!(log10_of_root(x).is_nan(), "{x}");
        }
    }
}
