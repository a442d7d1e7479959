//! The critic's basis: quadratic monomials x_i x_j (i ≤ j) in lexicographic order.

use nalgebra::DMatrix;

use crate::plant::{Plant, MAX_M, MAX_N};

/// Largest basis length (all quadratic monomials of MAX_N states).
pub const MAX_L: usize = MAX_N * (MAX_N + 1) / 2;

/// A set of quadratic monomials; V̂(x) = Σ_p W_p x_{i_p} x_{j_p}.
#[derive(Debug, Clone, PartialEq)]
pub struct Basis {
    n: usize,
    pairs: Vec<(usize, usize)>,
}

impl Basis {
    /// All n(n+1)/2 monomials x_i x_j, i ≤ j, lexicographic.
    pub fn quadratic(n: usize) -> Basis {
        let pairs = (0..n).flat_map(|i| (i..n).map(move |j| (i, j))).collect();
        Basis { n, pairs }
    }

    /// The paper's 9-term crane basis: the quadratic basis of 4 states without x3².
    pub fn paper_crane() -> Basis {
        let mut b = Basis::quadratic(4);
        b.pairs.retain(|&p| p != (2, 2));
        b
    }

    /// Number of terms l.
    pub fn len(&self) -> usize {
        self.pairs.len()
    }

    /// Whether the basis is empty.
    pub fn is_empty(&self) -> bool {
        self.pairs.is_empty()
    }

    /// State dimension.
    pub fn n(&self) -> usize {
        self.n
    }

    /// Term names, e.g. `x1^2`, `x1*x2`.
    pub fn names(&self) -> Vec<String> {
        self.pairs
            .iter()
            .map(|&(i, j)| {
                if i == j {
                    format!("x{}^2", i + 1)
                } else {
                    format!("x{}*x{}", i + 1, j + 1)
                }
            })
            .collect()
    }

    /// σ(x).
    pub fn sigma(&self, x: &[f64], out: &mut [f64]) {
        for (o, &(i, j)) in out.iter_mut().zip(&self.pairs) {
            *o = x[i] * x[j];
        }
    }

    /// θ = ∇σ(x) v for a direction v (v = ẋ gives the paper's θ).
    pub fn theta(&self, x: &[f64], v: &[f64], out: &mut [f64]) {
        for (o, &(i, j)) in out.iter_mut().zip(&self.pairs) {
            *o = if i == j {
                2.0 * x[i] * v[i]
            } else {
                x[j] * v[i] + x[i] * v[j]
            };
        }
    }

    /// ∇V̂(x) = ∇σ(x)ᵀ W (length n).
    pub fn grad_v(&self, w: &[f64], x: &[f64], out: &mut [f64]) {
        out[..self.n].iter_mut().for_each(|o| *o = 0.0);
        for (&wp, &(i, j)) in w.iter().zip(&self.pairs) {
            if i == j {
                out[i] += 2.0 * wp * x[i];
            } else {
                out[i] += wp * x[j];
                out[j] += wp * x[i];
            }
        }
    }

    /// û(x) = −½ R⁻¹ g(x)ᵀ ∇σ(x)ᵀ W (eq. 23), into `u` (length m).
    pub fn control(&self, plant: &Plant, w: &[f64], x: &[f64], u: &mut [f64]) {
        self.control_offset(plant, w, x, None, u)
    }

    /// [`Basis::control`] with `dg` (n × m, row-major) added to the model's g(x).
    pub fn control_offset(&self, plant: &Plant, w: &[f64], x: &[f64], dg: Option<&[f64]>, u: &mut [f64]) {
        let (n, m) = (plant.n, plant.m);
        let mut dv = [0.0; MAX_N];
        let mut g = [0.0; MAX_N * MAX_M];
        self.grad_v(w, x, &mut dv);
        plant.g(x, &mut g);
        if let Some(dg) = dg {
            for (gi, d) in g.iter_mut().zip(dg) {
                *gi += d;
            }
        }
        let mut gt_dv = [0.0; MAX_M];
        for (j, acc) in gt_dv.iter_mut().enumerate().take(m) {
            *acc = (0..n).map(|i| g[i * m + j] * dv[i]).sum();
        }
        for (a, ua) in u.iter_mut().enumerate().take(m) {
            *ua = -0.5 * (0..m).map(|b| plant.r_inv[(a, b)] * gt_dv[b]).sum::<f64>();
        }
    }

    /// The weights of xᵀPx in this basis: P_ii on x_i², 2 P_ij on x_i x_j.
    pub fn weights_of(&self, p: &DMatrix<f64>) -> Vec<f64> {
        self.pairs
            .iter()
            .map(|&(i, j)| if i == j { p[(i, i)] } else { p[(i, j)] + p[(j, i)] })
            .collect()
    }

    /// The symmetric P with V̂(x) = xᵀPx for weights `w` (terms missing from the basis are 0).
    pub fn p_of(&self, w: &[f64]) -> DMatrix<f64> {
        let mut p = DMatrix::zeros(self.n, self.n);
        for (&wp, &(i, j)) in w.iter().zip(&self.pairs) {
            if i == j {
                p[(i, i)] = wp;
            } else {
                p[(i, j)] = wp / 2.0;
                p[(j, i)] = wp / 2.0;
            }
        }
        p
    }

    /// The coefficients c with Σ_p W_p c_p = tr(P(W) D) for any square D (P(W) = [`Basis::p_of`]):
    /// D_ii on x_i², (D_ij + D_ji)/2 on x_i x_j.
    pub fn trace_coeffs(&self, d: &DMatrix<f64>) -> Vec<f64> {
        self.pairs
            .iter()
            .map(|&(i, j)| {
                if i == j {
                    d[(i, i)]
                } else {
                    0.5 * (d[(i, j)] + d[(j, i)])
                }
            })
            .collect()
    }

    /// Map weights of another basis over the same states into this one (missing terms 0).
    pub fn embed(&self, other: &Basis, w: &[f64]) -> Vec<f64> {
        self.pairs
            .iter()
            .map(|p| other.pairs.iter().position(|q| q == p).map_or(0.0, |k| w[k]))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn order_is_lexicographic() {
        assert_eq!(
            Basis::quadratic(3).names(),
            ["x1^2", "x1*x2", "x1*x3", "x2^2", "x2*x3", "x3^2"]
        );
        assert_eq!(Basis::paper_crane().len(), 9);
        assert!(!Basis::paper_crane().names().contains(&"x3^2".to_string()));
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let b = Basis::quadratic(3);
        let w = [1.0, -2.0, 0.5, 3.0, 0.25, -1.0];
        let x = [0.3, -0.2, 0.9];
        let v = |x: &[f64]| {
            let mut s = [0.0; 6];
            b.sigma(x, &mut s);
            s.iter().zip(&w).map(|(a, b)| a * b).sum::<f64>()
        };
        let mut g = [0.0; 3];
        b.grad_v(&w, &x, &mut g);
        for k in 0..3 {
            let (mut xp, mut xm) = (x, x);
            xp[k] += 1e-6;
            xm[k] -= 1e-6;
            assert!((g[k] - (v(&xp) - v(&xm)) / 2e-6).abs() < 1e-8);
        }
    }
}
