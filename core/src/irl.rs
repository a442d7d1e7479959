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

use crate::basis::Basis;
use crate::integrate::{moments_len, rk4_step_moments, Rk4Scratch};
use crate::plant::{Plant, MAX_M, MAX_N};
use crate::rng::SplitMix64;
use crate::train::{hjb_residual, initial_policy, training_states, Policy, TrainError, TrainOptions, TrainReport};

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

/// One episode: from `x0`, hold `u` on `world` for `steps`; the state at the end and the
/// moments over the episode. None when the state leaves every bound.
fn episode(world: &Plant, x0: &[f64], u: &[f64], steps: usize, dt: f64) -> Option<([f64; MAX_N], Vec<f64>)> {
    let n = world.n;
    let mut x = [0.0; MAX_N];
    x[..n].copy_from_slice(x0);
    let mut s = Rk4Scratch::default();
    let mut mom = vec![0.0; moments_len(n)];
    for _ in 0..steps {
        rk4_step_moments(world, &mut x[..n], u, dt, &mut s, &mut mom);
    }
    (x[..n].iter().all(|v| v.is_finite()) && mom.iter().all(|v| v.is_finite())).then_some((x, mom))
}

/// Offline IRL on `world`, off-policy and model-free: one episode from each initial state of
/// the box, holding the initial policy's input plus a probing term (uniform in ±‖u‖, what
/// identifies the gain), gives one interval each; policy iteration then runs over all of
/// them — each sweep solves for the value and the improved gain together — from the initial
/// policy (the model's LQR by default). Neither f nor g is evaluated, the world is only
/// integrated. The HJB residual is reported on the world (a diagnostic the learner cannot
/// compute). Returns the report and the learned gain K (μ = −Kx).
pub fn irl_train(
    world: &Plant,
    model: &Plant,
    basis: &Basis,
    opts: &IrlOptions,
) -> Result<(TrainReport, DMatrix<f64>), TrainError> {
    let (n, m) = (model.n, model.m);
    let states = training_states(&opts.train);
    let (policy, init) = initial_policy(model, &opts.train)?;
    let steps = ((opts.interval_s / opts.dt_s).round() as usize).max(1);
    let mut replay = Replay::with_cap(states.len());
    let mut rng = SplitMix64::new(opts.train.seed.wrapping_add(0x5eed));
    let mut u = [0.0; MAX_M];
    for x in &states {
        policy.eval(model, basis, x, &mut u[..m]);
        let a = crate::linalg::vnorm(&u[..m]).max(1e-3 * crate::linalg::vnorm(x));
        for ui in &mut u[..m] {
            *ui += rng.uniform(-a, a);
        }
        let (x1, mom) = episode(world, x, &u[..m], steps, opts.dt_s).ok_or(TrainError::NonFinite(0))?;
        replay.record(x, &x1[..n], &u[..m], &mom);
    }
    let mut k = match &policy {
        Policy::Linear(k) => k.clone(),
        Policy::Critic(w) => gain_of(model, basis, w),
    };
    let mut history: Vec<Vec<f64>> = Vec::new();
    let mut converged = false;
    for it in 1..=opts.train.max_iterations {
        let (w, k_next) = replay.evaluate(model, basis, &k).ok_or(TrainError::RankDeficient {
            rank: 0,
            terms: basis.len() + m * n,
        })?;
        let done = history.last().is_some_and(|p: &Vec<f64>| {
            p.iter().zip(&w).map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt() <= opts.train.tolerance
        });
        history.push(w);
        k = k_next;
        if done {
            converged = true;
            break;
        }
        if it == opts.train.max_iterations {
            break;
        }
    }
    let w = history.last().cloned().unwrap_or_default();
    let report = TrainReport {
        positive_definite: crate::linalg::is_spd(&basis.p_of(&w)),
        hjb_residual: hjb_residual(world, basis, &w, &states),
        weights: w,
        iterations: history.len(),
        converged,
        init: init.into(),
        history,
    };
    Ok((report, k))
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

/// The online IRL critic's memory and its off-policy evaluation (Jiang and Jiang 2012, in the
/// integral form of Vrabie and Lewis).
///
/// With V = xᵀPx, policy μ = −Kx and the input u_k held, d/dt xᵀPx = 2xᵀP(f − BKx) +
/// 2(u_k + Kx)ᵀBᵀPx; the first term is −xᵀ(Q + KᵀRK)x for the value P of μ, and BᵀP = RK⁺ is the
/// improved gain. Over an interval, with s = ∫x dt and M = ∫x xᵀ dt measured:
///
///   x₁ᵀPx₁ − x₀ᵀPx₀ − 2 tr(R K⁺ (s u_kᵀ + M Kᵀ)) = −tr((Q + KᵀRK) M),
///
/// linear in (P, K⁺), and neither f nor B appears. It holds for every policy K whatever input
/// was held, so every recorded interval is evidence about every policy: the critic replays all
/// of them at every sample (concurrent learning), and keeps improving after the state has
/// settled and new intervals excite nothing. The held input's difference from each policy is
/// what identifies K⁺ (a loop that applied μ exactly and continuously could not). Exact for a
/// linear world; a least-squares fit of the quadratic basis and a linear policy otherwise
/// (docs/learning.md).
#[derive(Debug, Clone)]
pub struct Replay {
    held: VecDeque<Interval>,
    cap: usize,
    /// Intervals recorded.
    pub recorded: u64,
    /// Policy-iteration sweeps done over the replayed intervals.
    pub sweeps: u64,
}

impl Default for Replay {
    fn default() -> Replay {
        Replay::with_cap(REPLAY_CAP)
    }
}

fn dvec(x: &[f64]) -> DVector<f64> {
    DVector::from_column_slice(x)
}

impl Replay {
    /// An empty memory of at most `cap` intervals.
    pub fn with_cap(cap: usize) -> Replay {
        Replay {
            held: VecDeque::new(),
            cap: cap.max(1),
            recorded: 0,
            sweeps: 0,
        }
    }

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
        if self.held.len() == self.cap {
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

    /// Evaluate policy K (μ = −Kx) over every held interval with the input map `b` known: the
    /// least-squares weights, None while the intervals do not determine them all.
    fn evaluate_given_b(&self, plant: &Plant, basis: &Basis, b: &DMatrix<f64>, k: &DMatrix<f64>) -> Option<Vec<f64>> {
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

    /// The online critic's policy iteration over the held intervals from the policy of weights
    /// `w`, with B = g(0) of the model: evaluate, improve (K = R⁻¹BᵀP), until the weights move by less than 10⁻⁹ of their norm or
    /// [`SWEEPS`]. Each evaluation must be positive definite (the value of a stabilising
    /// policy is); the last one that is, is returned. None while nothing is determined.
    pub fn improve_given_b(&mut self, plant: &Plant, basis: &Basis, w: &[f64]) -> Option<Vec<f64>> {
        let n = plant.n;
        let mut g = [0.0; MAX_N * MAX_M];
        plant.g(&vec![0.0; n], &mut g);
        let b = DMatrix::from_row_slice(n, plant.m, &g[..n * plant.m]);
        let gain = |w: &[f64]| &plant.r_inv * b.transpose() * basis.p_of(w);
        let mut cur: Option<Vec<f64>> = None;
        let mut k = gain(w);
        for _ in 0..SWEEPS {
            let Some(next) = self.evaluate_given_b(plant, basis, &b, &k) else {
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

    /// Evaluate policy K (μ = −Kx) over every held interval and improve it in the same solve:
    /// the least-squares (W, K⁺) of the off-policy equation, None while the intervals do not
    /// determine them all.
    pub(crate) fn evaluate(&self, plant: &Plant, basis: &Basis, k: &DMatrix<f64>) -> Option<(Vec<f64>, DMatrix<f64>)> {
        let (n, m, l) = (plant.n, plant.m, basis.len());
        let q = l + m * n;
        let qk = &plant.q + k.transpose() * &plant.r * k;
        let mut ata = DMatrix::<f64>::zeros(q, q);
        let mut atb = DVector::<f64>::zeros(q);
        let mut row = DVector::<f64>::zeros(q);
        for iv in &self.held {
            let d = &iv.x1 * iv.x1.transpose() - &iv.x0 * iv.x0.transpose();
            let nr = (&iv.s * iv.u.transpose() + &iv.m * k.transpose()) * &plant.r;
            let sc = 1.0 / iv.x0.norm_squared();
            for (p, c) in basis.trace_coeffs(&d).into_iter().enumerate() {
                row[p] = c * sc;
            }
            for a in 0..m {
                for b in 0..n {
                    row[l + a * n + b] = -2.0 * nr[(b, a)] * sc;
                }
            }
            let rhs = -(&qk * &iv.m).trace() * sc;
            ata += &row * row.transpose();
            atb += &row * rhs;
        }
        let eig = ata.clone().symmetric_eigenvalues();
        if !(eig.max() > 0.0 && eig.min() >= MIN_EXCITATION * eig.max()) {
            return None;
        }
        let th = ata.cholesky()?.solve(&atb);
        if !th.iter().all(|v| v.is_finite()) {
            return None;
        }
        let w = th.rows(0, l).iter().cloned().collect();
        let k_next = DMatrix::from_row_slice(m, n, th.rows(l, m * n).as_slice());
        Some((w, k_next))
    }
}

/// The linear gain of û = −½R⁻¹g(0)ᵀ∇σᵀW at the origin (μ(x) ≈ −Kx): the policy of weights `w`
/// where the model's g is taken at x = 0.
pub fn gain_of(plant: &Plant, basis: &Basis, w: &[f64]) -> DMatrix<f64> {
    let n = plant.n;
    let mut g = [0.0; MAX_N * MAX_M];
    plant.g(&vec![0.0; n], &mut g);
    let b = DMatrix::from_row_slice(n, plant.m, &g[..n * plant.m]);
    &plant.r_inv * b.transpose() * basis.p_of(w)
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
    fn offline_irl_on_the_model_is_policy_iteration_without_f_or_g() {
        // On the model itself IRL evaluates and improves from measured intervals instead of f
        // and g: it must land on the weights policy iteration finds with them, and near the
        // origin (linear to 10⁻⁵) on the LQR gain.
        let p = Plant::load("pendulum").unwrap();
        let b = Basis::quadratic(2);
        let o = opts(0.5);
        let (irl, _) = irl_train(&p, &p, &b, &o).unwrap();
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
        let (_, k) = irl_train(&p, &p, &b, &opts(0.01)).unwrap();
        let (k_lqr, _) = crate::train::lqr_gain(&p).unwrap();
        assert!((&k - &k_lqr).norm() < 1e-3 * k_lqr.norm(), "{k} vs {k_lqr}");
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
        let w = r.improve_given_b(&p, &basis, &[0.502, -0.489, 0.012]).unwrap();
        // The same intervals, model-free: the value and the gain of the CARE, without B.
        let (w_free, k) = r.evaluate(&p, &basis, &gain_of(&p, &basis, &w)).unwrap();
        let k_care = &p.r_inv * bm.transpose() * &care;
        assert!((&k - &k_care).norm() < 1e-4 * k_care.norm(), "{k} vs {k_care}");
        assert!(
            crate::linalg::rel_dist(&w_free, &basis.weights_of(&care)) < 1e-4,
            "{w_free:?}"
        );
        let target = basis.weights_of(&care);
        let rel = crate::linalg::vnorm(&w.iter().zip(&target).map(|(a, b)| a - b).collect::<Vec<_>>())
            / crate::linalg::vnorm(&target);
        assert!(rel < 1e-4, "{w:?} vs {target:?} ({rel:.2e})");
    }
}
