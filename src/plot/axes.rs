//! Axis numbers: tick labels, round limits, the extent of the data and its padding.

/// Tick labels: short, no float noise (0.30000000000000004 → 0.3).
pub(super) fn tick(v: f64) -> String {
    let a = v.abs();
    if a < 1e-12 {
        return "0".into();
    }
    if !(1e-3..1e5).contains(&a) {
        return format!("{v:.1e}");
    }
    let s = format!("{v:.4}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".into()
    } else {
        s.to_string()
    }
}

/// The smallest of 1, 2, 5 × 10^k that is ≥ v.
pub(super) fn nice_ceil(v: f64) -> f64 {
    if v <= 0.0 || !v.is_finite() {
        return 1.0;
    }
    let e = 10f64.powf(v.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * e)
        .find(|&c| c >= v * (1.0 - 1e-12))
        .unwrap_or(10.0 * e)
}

/// Both coordinates finite.
pub(super) fn finite(p: &(f64, f64)) -> bool {
    p.0.is_finite() && p.1.is_finite()
}

/// The smallest and largest finite value, if there is one.
pub(super) fn extent(vals: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    vals.filter(|v| v.is_finite()).fold(None, |acc, v| match acc {
        None => Some((v, v)),
        Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
    })
}

/// The largest magnitude an axis reaches: the drawing computes the span hi − lo and steps
/// through it, so a range of ±1e308 (whose span overflows to ∞) would never end.
pub(super) const AXIS_LIMIT: f64 = 1e300;

/// The range widened by `frac` of its span on each side (a point range by 10 % of its value),
/// within ±[`AXIS_LIMIT`].
pub(super) fn padded((lo, hi): (f64, f64), frac: f64) -> (f64, f64) {
    let (lo, hi) = (lo.clamp(-AXIS_LIMIT, AXIS_LIMIT), hi.clamp(-AXIS_LIMIT, AXIS_LIMIT));
    let (lo, hi) = if hi - lo < 1e-12 * (1.0 + lo.abs().max(hi.abs())) {
        let d = (lo.abs() * 0.1).max(1e-3);
        (lo - d, hi + d)
    } else {
        let d = (hi - lo) * frac;
        (lo - d, hi + d)
    };
    (lo.max(-AXIS_LIMIT), hi.min(AXIS_LIMIT))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn padded_range_of_huge_values_has_a_finite_span() {
        for (lo, hi) in [(-1e308, 1e308), (-f64::MAX, f64::MAX), (1e308, 1e308), (-1e308, -1e308)] {
            let (a, b) = padded((lo, hi), 0.05);
            assert!(a < b && (b - a).is_finite(), "{lo}..{hi} gave {a}..{b}");
        }
        assert_eq!(padded((0.0, 10.0), 0.05), (-0.5, 10.5));
    }

    #[test]
    fn tick_labels_have_no_float_noise() {
        assert_eq!(tick(0.1 + 0.2), "0.3");
        assert_eq!(tick(-0.0), "0");
        assert_eq!(tick(50.0), "50");
        assert_eq!(tick(2.5e-5), "2.5e-5");
    }

    #[test]
    fn nice_ceil_picks_1_2_5() {
        assert_eq!(nice_ceil(6.3), 10.0);
        assert_eq!(nice_ceil(14.0), 20.0);
        assert_eq!(nice_ceil(0.3), 0.5);
    }
}
