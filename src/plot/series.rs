//! Series from the traces: zero-order holds, clipping to the time window, cumulative counts.

/// A zero-order hold: value v_k from t_k to t_{k+1}, the last one to `t_end`.
pub(super) fn step(t: &[f64], v: &[f64], t_end: f64) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(2 * t.len() + 1);
    for k in 0..t.len().min(v.len()) {
        let t_next = t.get(k + 1).copied().unwrap_or(t_end.max(t[k]));
        out.push((t[k], v[k]));
        out.push((t_next, v[k]));
    }
    out
}

/// Points with x ≤ `x_max`, the last segment cut at `x_max`.
pub(super) fn clip_x(pts: Vec<(f64, f64)>, x_max: f64) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(pts.len());
    for (i, &(x, y)) in pts.iter().enumerate() {
        if x <= x_max {
            out.push((x, y));
            continue;
        }
        if i > 0 {
            let (xa, ya) = pts[i - 1];
            if xa < x_max {
                out.push((x_max, ya + (y - ya) * (x_max - xa) / (x - xa)));
            }
        }
        break;
    }
    out
}

/// (t_k, v_k) pairs.
pub(super) fn zip(t: &[f64], v: &[f64]) -> Vec<(f64, f64)> {
    t.iter().copied().zip(v.iter().copied()).collect()
}

/// The cumulative sample count, a step from 1 at t_0 to N at the run's end.
pub(super) fn cumulative(t: &[f64], t_end: f64) -> Vec<(f64, f64)> {
    let n: Vec<f64> = (1..=t.len()).map(|k| k as f64).collect();
    let mut pts = vec![(0.0, 0.0)];
    pts.extend(step(t, &n, t_end));
    pts
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_holds_each_value_until_the_next_sample() {
        let s = step(&[0.0, 0.4, 0.9], &[1.0, 2.0, 3.0], 1.0);
        assert_eq!(
            s,
            vec![(0.0, 1.0), (0.4, 1.0), (0.4, 2.0), (0.9, 2.0), (0.9, 3.0), (1.0, 3.0)]
        );
        assert_eq!(clip_x(s, 0.6), vec![(0.0, 1.0), (0.4, 1.0), (0.4, 2.0), (0.6, 2.0)]);
    }
}
