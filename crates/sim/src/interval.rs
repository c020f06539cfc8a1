//! The 95 % Wilson score interval of a success rate: `successes` of `trials` → `[lo, hi]` in [0, 1].
//!
//! With `p = k/n` and `z = Φ⁻¹(0.975)`:
//! `(p + z²/2n ± z·√(p(1−p)/n + z²/4n²)) / (1 + z²/n)`.
//! Unlike the normal approximation `p ± z·√(p(1−p)/n)`, it stays inside [0, 1] and does not collapse to a
//! point at 0 or n successes, which is where small evaluations (8–20 trials) usually are.
//!
//! ```
//! use bridgevla_sim::interval::wilson_ci95;
//! let [lo, hi] = wilson_ci95(10, 20).unwrap();
//! assert_eq!((format!("{lo:.3}"), format!("{hi:.3}")), ("0.299".into(), "0.701".into()));
//! assert_eq!(wilson_ci95(0, 0).unwrap(), [0.0, 1.0]); // no trials: nothing is known
//! ```

use crate::error::{Result, SimError};

/// Φ⁻¹(0.975), the two-sided 95 % normal quantile (scipy's `norm.ppf(0.975)`), not the rounded 1.96, so
/// that the bounds match statsmodels' and scipy's Wilson intervals to rounding error.
const Z95: f64 = 1.959_963_984_540_054;

/// The 95 % Wilson score interval for `successes` out of `trials`; `[0, 1]` when there are no trials.
/// More successes than trials is a typed error.
pub fn wilson_ci95(successes: usize, trials: usize) -> Result<[f64; 2]> {
    if successes > trials {
        return Err(SimError::Invalid {
            op: "wilson_ci95",
            message: format!("{successes} successes out of {trials} trials"),
        });
    }
    if trials == 0 {
        return Ok([0.0, 1.0]);
    }
    let n = trials as f64;
    let p = successes as f64 / n;
    let z2 = Z95 * Z95;
    let denom = 1.0 + z2 / n;
    let centre = (p + z2 / (2.0 * n)) / denom;
    let half = Z95 * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt() / denom;
    // In exact arithmetic lo ≤ p ≤ hi, with lo = 0 at k = 0 and hi = 1 at k = n; clamping keeps rounding
    // error from putting a bound a hair past p, 0 or 1.
    Ok([(centre - half).clamp(0.0, p), (centre + half).clamp(p, 1.0)])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// (k, n, lo, hi), printed by `tests/fixtures/wilson_reference.py` (statsmodels 0.15.0
    /// `proportion_confint(method="wilson")`, checked there against scipy 1.17.1's `binomtest`).
    const REFERENCE: [(usize, usize, f64, f64); 11] = [
        (0, 20, 0.0000000000, 0.1611251581),
        (10, 20, 0.2992980082, 0.7007019918),
        (20, 20, 0.8388748419, 1.0000000000),
        (1, 29, 0.0061132143, 0.1717552188),
        (15, 148, 0.0623863995, 0.1604872417),
        (81, 263, 0.2552885199, 0.3662095770),
        (3, 8, 0.1368442858, 0.6942576054),
        (7, 8, 0.5291118178, 0.9775825085),
        (0, 1, 0.0000000000, 0.7934506856),
        (1, 1, 0.2065493144, 1.0000000000),
        (45, 60, 0.6276792992, 0.8422347747),
    ];

    #[test]
    fn matches_statsmodels_and_scipy() {
        for (k, n, lo, hi) in REFERENCE {
            let [a, b] = wilson_ci95(k, n).unwrap();
            assert!(
                (a - lo).abs() < 1e-9 && (b - hi).abs() < 1e-9,
                "{k}/{n}: [{a}, {b}] vs [{lo}, {hi}]"
            );
        }
    }

    #[test]
    fn matches_newcombes_textbook_table() {
        // Newcombe (1998), Stat. Med. 17:857, Table I, method 3 (score interval without continuity
        // correction), given to four decimals.
        for (k, n, lo, hi) in [
            (81, 263, 0.2553, 0.3662),
            (15, 148, 0.0624, 0.1605),
            (0, 20, 0.0, 0.1611),
            (1, 29, 0.0061, 0.1718),
        ] {
            let [a, b] = wilson_ci95(k, n).unwrap();
            assert!(
                (a - lo).abs() < 5e-5 && (b - hi).abs() < 5e-5,
                "{k}/{n}: [{a}, {b}]"
            );
        }
    }

    #[test]
    fn is_symmetric_under_swapping_successes_and_failures() {
        for n in 1..40 {
            for k in 0..=n {
                let [a, b] = wilson_ci95(k, n).unwrap();
                let [c, d] = wilson_ci95(n - k, n).unwrap();
                assert!((a - (1.0 - d)).abs() < 1e-12 && (b - (1.0 - c)).abs() < 1e-12);
                let p = k as f64 / n as f64;
                assert!(0.0 <= a && a <= p && p <= b && b <= 1.0, "{k}/{n}: [{a}, {b}]");
            }
        }
    }

    #[test]
    fn more_successes_than_trials_is_an_error() {
        let err = wilson_ci95(3, 2).unwrap_err().to_string();
        assert!(err.contains("3 successes out of 2 trials"), "{err}");
    }
}
