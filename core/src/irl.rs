//! Integral reinforcement learning (Vrabie and Lewis 2009): the critic learns from what is
//! measured over an interval — the state at both ends and the cost paid over it — through the
//! integral Bellman equation
//!
//!   Wᵀ (σ(x(t)) − σ(x(t+T))) = ∫ₜ^{t+T} xᵀQx + uᵀRu dτ,
//!
//! which holds for the policy applied over the interval whatever f is. Policy improvement,
//! u = −½R⁻¹g(x)ᵀ∇σ(x)ᵀW, needs the input map g (of the model) and nothing else. The cost
//! integral is the augmented state of that paper: the plant side integrates its running cost
//! (the [`crate::Integrator`], the actuator's plant state), the sensor reads it with x.
//!
//! [`irl_train`] is the offline method (episodes on the world from varied initial states);
//! [`Replay`] is the online critic's concurrent learning over the intervals it recorded
//! (docs/learning.md).

use std::collections::VecDeque;

use nalgebra::{DMatrix, DVector};

use crate::basis::{Basis, MAX_L};
use crate::integrate::{rk4_step_cost, Rk4Scratch};
use crate::plant::{Plant, MAX_M, MAX_N};
use crate::train::{
    hjb_residual, initial_policy, solve_rows, training_states, Policy, TrainError, TrainOptions, TrainReport,
};

/// Options of [`irl_train`] beyond policy iteration's.
#[derive(Debug, Clone)]
pub struct IrlOptions {
    /// The box, the number of episodes (one per initial state), the iteration limit, ξ, the seed
    /// and the initial policy, as for policy iteration.
    pub train: TrainOptions,
    /// Length T of each episode's reinforcement interval, s.
    pub interval_s: f64,
    /// Integration step of the episodes (the policy is applied at every step), s.
    pub dt_s: f64,
}

/// One episode: from `x0`, apply `policy` (evaluated at every step) on `world` for `steps`;
/// the state at the end and the cost paid. None when the state leaves every bound.
fn episode(
    world: &Plant,
    model: &Plant,
    basis: &Basis,
    policy: &Policy,
    x0: &[f64],
    steps: usize,
    dt: f64,
) -> Option<([f64; MAX_N], f64)> {
    let n = world.n;
    let mut x = [0.0; MAX_N];
    x[..n].copy_from_slice(x0);
    let mut u = [0.0; MAX_M];
    let mut s = Rk4Scratch::default();
    let mut cost = 0.0;
    for _ in 0..steps {
        policy.eval(model, basis, &x[..n], &mut u[..model.m]);
        cost += rk4_step_cost(world, &mut x[..n], &u[..model.m], dt, &mut s);
    }
    (x[..n].iter().all(|v| v.is_finite()) && cost.is_finite()).then_some((x, cost))
}

/// Offline IRL on `world`: policy iteration whose evaluation solves the integral Bellman
/// equation over one reinforcement interval from each initial state of the box (least
/// squares, rows scaled by 1/‖x‖² as in [`crate::train::policy_iteration`]), and whose
/// improvement uses the `model`'s g. f is never evaluated; the world is only integrated.
/// The HJB residual is reported on the world (a diagnostic the learner cannot compute).
pub fn irl_train(world: &Plant, model: &Plant, basis: &Basis, opts: &IrlOptions) -> Result<TrainReport, TrainError> {
    let l = basis.len();
    let states = training_states(&opts.train);
    let (mut policy, init) = initial_policy(model, &opts.train)?;
    let steps = ((opts.interval_s / opts.dt_s).round() as usize).max(1);
    let mut history: Vec<Vec<f64>> = Vec::new();
    let mut converged = false;
    let (mut s0, mut s1) = ([0.0; MAX_L], [0.0; MAX_L]);
    for it in 1..=opts.train.max_iterations {
        let mut a = DMatrix::<f64>::zeros(states.len(), l);
        let mut rhs = DVector::<f64>::zeros(states.len());
        for (i, x) in states.iter().enumerate() {
            let (x1, cost) =
                episode(world, model, basis, &policy, x, steps, opts.dt_s).ok_or(TrainError::NonFinite(it))?;
            basis.sigma(x, &mut s0[..l]);
            basis.sigma(&x1[..world.n], &mut s1[..l]);
            let sc = 1.0 / x.iter().map(|v| v * v).sum::<f64>().max(1e-300);
            for p in 0..l {
                a[(i, p)] = (s0[p] - s1[p]) * sc;
            }
            rhs[i] = cost * sc;
        }
        let w = solve_rows(a, &rhs, l, it)?;
        let done = history.last().is_some_and(|p: &Vec<f64>| {
            p.iter().zip(&w).map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt() <= opts.train.tolerance
        });
        history.push(w.clone());
        policy = Policy::Critic(w);
        if done {
            converged = true;
            break;
        }
    }
    let w = history.last().cloned().unwrap_or_default();
    Ok(TrainReport {
        positive_definite: crate::linalg::is_spd(&basis.p_of(&w)),
        hjb_residual: hjb_residual(world, basis, &w, &states),
        weights: w,
        iterations: history.len(),
        converged,
        init: init.into(),
        history,
    })
}

/// Most intervals the online critic keeps for replay (the oldest go first).
pub const REPLAY_CAP: usize = 256;

/// Smallest ratio of the least to the largest eigenvalue of ΦᵀΦ over the held intervals at
/// which they are taken to determine every weight.
pub const MIN_EXCITATION: f64 = 1e-6;

/// Most policy-iteration sweeps over the replayed intervals at one sample.
pub const SWEEPS: usize = 30;

/// What the plant's integrators read at a sample, since t = 0: the cost ∫U dt and the moments
/// ∫x dt, ∫x_i x_j dt (crate::integrate::moments_len).
#[derive(Debug, Clone, PartialEq)]
pub struct Reading {
    /// ∫ xᵀQx + uᵀRu dt.
    pub cost: f64,
    /// ∫x dt then ∫x_i x_j dt (i ≤ j).
    pub moments: Vec<f64>,
}

/// Smallest increment of ∫‖x‖² dt over an interval, relative to its value since t = 0, for
/// which the difference of two readings still carries its digits (below it, an interval near
/// the origin is mostly rounding of the cumulative integrators and is not recorded).
pub const MIN_INCREMENT: f64 = 1e-8;

impl Reading {
    /// The increments of the moments from `earlier` to this reading, None when they are lost in
    /// the rounding of the cumulative values ([`MIN_INCREMENT`]) or the readings do not match.
    pub fn moments_since(&self, earlier: &Reading, n: usize) -> Option<Vec<f64>> {
        if self.moments.len() != crate::integrate::moments_len(n) || earlier.moments.len() != self.moments.len() {
            return None;
        }
        let d: Vec<f64> = self.moments.iter().zip(&earlier.moments).map(|(a, b)| a - b).collect();
        let trace = |m: &[f64]| {
            let (mut t, mut p) = (0.0, n);
            for i in 0..n {
                t += m[p];
                p += n - i;
            }
            t
        };
        (trace(&d) >= MIN_INCREMENT * trace(&self.moments)).then_some(d)
    }
}

/// One recorded interval [t_k, t_{k+1}): its ends, the input held over it and the increments
/// of the plant's moments over it.
#[derive(Debug, Clone)]
struct Interval {
    x0: DVector<f64>,
    x1: DVector<f64>,
    u: DVector<f64>,
    /// ∫x dt over the interval.
    s: DVector<f64>,
    /// ∫x xᵀ dt over the interval.
    m: DMatrix<f64>,
}

/// The online IRL critic's memory and its off-policy evaluation.
///
/// With V = xᵀPx and the input u_k held, d/dt xᵀPx = 2xᵀP(f + Bμ) + 2xᵀPB(u_k − μ), and the
/// first term is −xᵀQx − μᵀRμ for the value P of the policy μ = −Kx. Over an interval:
///
///   tr(P D) = −tr((Q + KᵀRK) M),  D = x₁x₁ᵀ − x₀x₀ᵀ − (B u_k sᵀ + s u_kᵀBᵀ) − (BKM + MKᵀBᵀ),
///
/// with s = ∫x dt and M = ∫x xᵀ dt measured: it holds for every policy K whatever input was
/// applied, so every recorded interval is evidence about every policy, and the critic replays
/// all of them at every sample (concurrent learning) — it keeps improving after the state has
/// settled and the new intervals excite nothing. B = g(0) of the model, f is never used; the
/// equation is exact for a linear world and a least-squares fit of the quadratic basis
/// otherwise (docs/learning.md).
#[derive(Debug, Clone, Default)]
pub struct Replay {
    held: VecDeque<Interval>,
    /// Intervals recorded.
    pub recorded: u64,
    /// Policy-iteration sweeps done over the replayed intervals.
    pub sweeps: u64,
}

fn dvec(x: &[f64]) -> DVector<f64> {
    DVector::from_column_slice(x)
}

impl Replay {
    /// Record the interval from `x0` to `x1` under the held `u`, with `dmom` the increment of
    /// the plant's moments over it. Intervals starting at the origin or not finite are skipped.
    pub fn record(&mut self, x0: &[f64], x1: &[f64], u: &[f64], dmom: &[f64]) {
        let n = x0.len();
        let finite = |v: &[f64]| v.iter().all(|a| a.is_finite());
        let nx: f64 = x0.iter().map(|v| v * v).sum();
        if !(nx > 1e-300 && dmom.len() == crate::integrate::moments_len(n) && finite(x1) && finite(u) && finite(dmom)) {
            return;
        }
        let mut m = DMatrix::zeros(n, n);
        let mut p = n;
        for i in 0..n {
            for j in i..n {
                m[(i, j)] = dmom[p];
                m[(j, i)] = dmom[p];
                p += 1;
            }
        }
        if self.held.len() == REPLAY_CAP {
            self.held.pop_front();
        }
        self.held.push_back(Interval {
            x0: dvec(x0),
            x1: dvec(x1),
            u: dvec(u),
            s: dvec(&dmom[..n]),
            m,
        });
        self.recorded += 1;
    }

    /// Intervals held for replay.
    pub fn len(&self) -> usize {
        self.held.len()
    }

    /// Whether nothing is held.
    pub fn is_empty(&self) -> bool {
        self.held.is_empty()
    }

    /// Evaluate policy K (μ = −Kx) over every held interval: the least-squares weights, None
    /// while the intervals do not determine them all.
    fn evaluate(&self, plant: &Plant, basis: &Basis, b: &DMatrix<f64>, k: &DMatrix<f64>) -> Option<Vec<f64>> {
        let l = basis.len();
        let qk = &plant.q + k.transpose() * &plant.r * k;
        let mut ata = DMatrix::<f64>::zeros(l, l);
        let mut atb = DVector::<f64>::zeros(l);
        for iv in &self.held {
            let bu = b * &iv.u;
            let bkm = b * k * &iv.m;
            let d = &iv.x1 * iv.x1.transpose()
                - &iv.x0 * iv.x0.transpose()
                - (&bu * iv.s.transpose() + &iv.s * bu.transpose())
                - (&bkm + bkm.transpose());
            let sc = 1.0 / iv.x0.norm_squared();
            let c = DVector::from_vec(basis.trace_coeffs(&d)) * sc;
            let rhs = -(&qk * &iv.m).trace() * sc;
            ata += &c * c.transpose();
            atb += &c * rhs;
        }
        let eig = ata.clone().symmetric_eigenvalues();
        if !(eig.max() > 0.0 && eig.min() >= MIN_EXCITATION * eig.max()) {
            return None;
        }
        let w = ata.cholesky()?.solve(&atb);
        w.iter().all(|v| v.is_finite()).then(|| w.iter().cloned().collect())
    }

    /// Policy iteration over the held intervals from the policy of weights `w`: evaluate,
    /// improve (K = R⁻¹BᵀP), until the weights move by less than 10⁻⁹ of their norm or
    /// [`SWEEPS`]. Each evaluation must be positive definite (the value of a stabilising
    /// policy is); the last one that is, is returned. None while nothing is determined.
    pub fn improve(&mut self, plant: &Plant, basis: &Basis, w: &[f64]) -> Option<Vec<f64>> {
        let n = plant.n;
        let mut g = [0.0; MAX_N * MAX_M];
        plant.g(&vec![0.0; n], &mut g);
        let b = DMatrix::from_row_slice(n, plant.m, &g[..n * plant.m]);
        let gain = |w: &[f64]| &plant.r_inv * b.transpose() * basis.p_of(w);
        let mut cur: Option<Vec<f64>> = None;
        let mut k = gain(w);
        for _ in 0..SWEEPS {
            let Some(next) = self.evaluate(plant, basis, &b, &k) else {
                break;
            };
            if !crate::linalg::is_spd(&basis.p_of(&next)) {
                break;
            }
            self.sweeps += 1;
            let moved = cur.as_ref().map_or(f64::INFINITY, |c| {
                c.iter().zip(&next).map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt()
            });
            let norm = next.iter().map(|v| v * v).sum::<f64>().sqrt();
            k = gain(&next);
            cur = Some(next);
            if moved <= 1e-9 * norm {
                break;
            }
        }
        cur
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::InitPolicy;

    fn opts(half: f64) -> IrlOptions {
        IrlOptions {
            train: TrainOptions {
                half: vec![half; 2],
                states: 200,
                max_iterations: 30,
                tolerance: 1e-9,
                seed: 1,
                init: InitPolicy::Auto,
                w0: vec![],
            },
            interval_s: 0.05,
            dt_s: 1e-3,
        }
    }

    #[test]
    fn irl_on_the_model_is_policy_iteration() {
        // On the model itself IRL evaluates the same policies from measured intervals instead
        // of f: both must land on the same weights.
        let p = Plant::load("pendulum").unwrap();
        let b = Basis::quadratic(2);
        let o = opts(0.5);
        let irl = irl_train(&p, &p, &b, &o).unwrap();
        let pi = crate::train::policy_iteration(&p, &b, &o.train).unwrap();
        assert!(irl.converged);
        let rel = crate::linalg::vnorm(
            &irl.weights
                .iter()
                .zip(&pi.weights)
                .map(|(a, b)| a - b)
                .collect::<Vec<_>>(),
        ) / crate::linalg::vnorm(&pi.weights);
        assert!(rel < 1e-3, "irl {:?} pi {:?} ({rel:.2e})", irl.weights, pi.weights);
    }

    #[test]
    fn replay_on_a_linear_world_reaches_its_care() {
        // Intervals of a linear plant under an arbitrary held input: off-policy replay must land
        // on the CARE whatever policy produced the data.
        let p = Plant::load("pendulum").unwrap();
        let (a, bm) = p.linearize();
        let care = crate::riccati::care(&a, &bm, &p.q, &p.r).unwrap();
        let basis = Basis::quadratic(2);
        let mut lin = Plant::custom(
            "linear",
            std::sync::Arc::new(crate::plant::Linear {
                a: a.clone(),
                b: bm.clone(),
            }),
            p.x0.clone(),
        )
        .unwrap();
        (lin.q, lin.r, lin.r_inv) = (p.q.clone(), p.r.clone(), p.r_inv.clone());
        let mut integ = crate::Integrator::new(std::sync::Arc::new(lin), 1e-3).with_moments();
        let mut r = Replay::default();
        for k in 0..12 {
            let x0 = integ.x().to_vec();
            let m0 = integ.moments().to_vec();
            let u = [0.3 * (k as f64).sin() - 0.8 * x0[0]];
            integ.advance(&u, 150);
            let dm: Vec<f64> = integ.moments().iter().zip(&m0).map(|(a, b)| a - b).collect();
            r.record(&x0, integ.x(), &u, &dm);
        }
        let w = r.improve(&p, &basis, &[0.502, -0.489, 0.012]).unwrap();
        let target = basis.weights_of(&care);
        let rel = crate::linalg::vnorm(&w.iter().zip(&target).map(|(a, b)| a - b).collect::<Vec<_>>())
            / crate::linalg::vnorm(&target);
        assert!(rel < 1e-4, "{w:?} vs {target:?} ({rel:.2e})");
    }
}
