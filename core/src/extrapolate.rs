//! Bellman-error extrapolation (Kamalapurkar, Walters and Dixon 2016): the model-based critic
//! also learns from the HJB error at fixed points of Ω, where the model gives it without
//! visiting them, so learning does not stop once the state has settled near 0 (a
//! self-triggered run samples little and excites less; docs/learning.md).

use crate::basis::{Basis, MAX_L};
use crate::plant::{Plant, MAX_M, MAX_N};
use crate::rng::SplitMix64;

/// Default number of extrapolation points.
pub const DEFAULT_POINTS: usize = 32;

/// Gain of the extrapolated term, 1/s: measured on the pendulum from the paper's W0 (50 s,
/// predictive), 2 ends 61 % off the CARE, 10 at 36 %, 50 at 3.9 %, 100 at 1.6 %, 200 at
/// 1.5 % (docs/learning.md).
pub const EXTRAPOLATION_GAIN: f64 = 100.0;

/// The points of Ω and what they add to Ŵ̇.
#[derive(Debug, Clone, PartialEq)]
pub struct Extrapolation {
    points: Vec<[f64; MAX_N]>,
    /// Gain of the extrapolated term, 1/s.
    pub gain: f64,
}

impl Extrapolation {
    /// `count` points drawn uniformly from the box ±`half` (seeded, so every process draws the
    /// same), with gain `gain`.
    pub fn new(half: &[f64], count: usize, seed: u64, gain: f64) -> Extrapolation {
        let n = half.len().min(MAX_N);
        let points = SplitMix64::new(seed)
            .box_states(&half[..n], count)
            .into_iter()
            .map(|x| {
                let mut p = [0.0; MAX_N];
                p[..n].copy_from_slice(&x);
                p
            })
            .collect();
        Extrapolation { points, gain }
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Add to `dw` the extrapolated descent direction at weights `w`:
    /// −(gain/N) Σᵢ δᵢ ωᵢ/(1 + ωᵢᵀωᵢ)², with ωᵢ = ∇σ(xᵢ)(f(xᵢ) + g(xᵢ)û(xᵢ)) and
    /// δᵢ = U(xᵢ, û(xᵢ)) + Wᵀωᵢ the HJB error at xᵢ under the critic's own policy û.
    pub fn add_descent(&self, plant: &Plant, basis: &Basis, w: &[f64], dw: &mut [f64]) {
        let (n, m, l) = (plant.n, plant.m, basis.len());
        let (mut u, mut xd, mut om) = ([0.0; MAX_M], [0.0; MAX_N], [0.0; MAX_L]);
        let k = self.gain / self.points.len().max(1) as f64;
        for x in &self.points {
            let x = &x[..n];
            basis.control(plant, w, x, &mut u[..m]);
            plant.xdot(x, &u[..m], &mut xd[..n]);
            basis.theta(x, &xd[..n], &mut om[..l]);
            let oo: f64 = om[..l].iter().map(|v| v * v).sum();
            let delta = plant.running_cost(x, &u[..m]) + w.iter().zip(&om[..l]).map(|(a, b)| a * b).sum::<f64>();
            let s = -k * delta / ((1.0 + oo) * (1.0 + oo));
            for (d, o) in dw.iter_mut().zip(&om[..l]) {
                *d += s * o;
            }
        }
    }
}
