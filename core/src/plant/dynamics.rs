//! The [`Dynamics`] trait: ẋ = f(x) + g(x) u, and the linear plant ẋ = A x + B u.

use nalgebra::DMatrix;

/// Control-affine dynamics ẋ = f(x) + g(x) u with x ∈ Rⁿ, u ∈ Rᵐ.
///
/// Implement it to plug Rust dynamics into kairos ([`crate::Plant::custom`]); the presets,
/// linear plants and expression plants of a plant file implement it too. `f` and `g` are
/// called with slices of length n and must fill `out` completely; they are on the hot path
/// (every RK4 stage), so they should not allocate.
pub trait Dynamics: std::fmt::Debug + Send + Sync {
    /// State dimension n (1..=[`crate::MAX_N`]).
    fn n(&self) -> usize;
    /// Input dimension m (1..=[`crate::MAX_M`]).
    fn m(&self) -> usize;
    /// The drift f(x) into `out` (length n).
    fn f(&self, x: &[f64], out: &mut [f64]);
    /// The input matrix g(x) into `out`, row-major n × m.
    fn g(&self, x: &[f64], out: &mut [f64]);
    /// ẋ = f(x) + g(x) u into `out` (length n).
    fn xdot(&self, x: &[f64], u: &[f64], out: &mut [f64]) {
        let (n, m) = (self.n(), self.m());
        let mut g = [0.0; crate::plant::MAX_N * crate::plant::MAX_M];
        self.f(x, out);
        self.g(x, &mut g[..n * m]);
        for (i, o) in out.iter_mut().enumerate().take(n) {
            *o += (0..m).map(|j| g[i * m + j] * u[j]).sum::<f64>();
        }
    }
    /// The exact linearisation (A, B) at the origin, if the dynamics know it (a linear
    /// plant does). `None`: kairos differentiates f numerically and takes B = g(0).
    fn linearization(&self) -> Option<(DMatrix<f64>, DMatrix<f64>)> {
        None
    }
}

/// ẋ = A x + B u.
#[derive(Debug, Clone)]
pub struct Linear {
    /// n × n.
    pub a: DMatrix<f64>,
    /// n × m.
    pub b: DMatrix<f64>,
}

impl Dynamics for Linear {
    fn n(&self) -> usize {
        self.a.nrows()
    }
    fn m(&self) -> usize {
        self.b.ncols()
    }
    #[inline(always)]
    fn f(&self, x: &[f64], out: &mut [f64]) {
        let n = self.a.nrows();
        for (i, o) in out.iter_mut().enumerate().take(n) {
            let mut acc = 0.0;
            for (j, xj) in x.iter().enumerate().take(n) {
                acc += self.a[(i, j)] * xj;
            }
            *o = acc;
        }
    }
    #[inline(always)]
    fn g(&self, _x: &[f64], out: &mut [f64]) {
        let (n, m) = (self.b.nrows(), self.b.ncols());
        for i in 0..n {
            for j in 0..m {
                out[i * m + j] = self.b[(i, j)];
            }
        }
    }
    fn linearization(&self) -> Option<(DMatrix<f64>, DMatrix<f64>)> {
        Some((self.a.clone(), self.b.clone()))
    }
}
