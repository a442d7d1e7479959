//! Integral reinforcement learning (Vrabie and Lewis 2009): the critic learns from what is
//! measured over an interval — the state at both ends and the cost paid over it — through the
//! integral Bellman equation
//!
//!   Wᵀ (σ(x(t)) − σ(x(t+T))) = ∫ₜ^{t+T} xᵀQx + uᵀRu dτ,
//!
//! which holds for the policy applied over the interval whatever f is; the cost integral is the
//! augmented state of that paper. kairos uses its off-policy form ([`Replay`]): with the plant's
//! integrators of ∫x and ∫x xᵀ over each interval (the [`crate::Integrator`]'s moments, the
//! actuator's plant state, read by the sensor with x), every recorded interval is evidence about
//! every policy.
//!
//! [`irl_train`] is the offline method (probed episodes on the world from varied initial
//! states; neither f nor g); [`Replay::improve_given_b`] the online critic's concurrent learning
//! over the intervals it recorded, with g(0) of the model (docs/learning.md).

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
    /// Integration step of the episodes (their input is held, as the loop holds it), s.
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
        replay.record(x, &x1[..n], &u[..m], &mom, steps as f64 * opts.dt_s);
    }
    let mut k = match &policy {
        Policy::Linear(k) => k.clone(),
        Policy::Critic(w) => gain_of(model, basis, w),
    };
    let mut history: Vec<Vec<f64>> = Vec::new();
    let mut converged = false;
    for _ in 0..opts.train.max_iterations {
        let (w, k_next) = replay
            .evaluate(model, basis, &k, MIN_EXCITATION_OFFLINE)
            .map_err(|rank| TrainError::RankDeficient {
                rank,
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

/// κ/(σ√n): intervals starting within this many noise standard deviations of the origin weigh
/// less than the rest in proportion to ‖x₀‖²/κ².
pub const NOISE_FLOOR: f64 = 20.0;

/// The online critic evaluates once it holds this many intervals per weight: with as many as
/// weights, the first evaluation of a periodic run (three 0.05 s intervals) passed the
/// excitation bound but overshot ([4.08, 0.53, 1.43]), and its cost was 4.92 against W0's 2.67;
/// with twice as many, 2.12 (docs/learning.md).
pub const MIN_INTERVALS_PER_TERM: usize = 2;

/// An interval whose residual exceeds this many times the median is dropped from the replay
/// (measured: 20 also dropped informative intervals of the crane, 4.7 % off its CARE instead of
/// 1.6 %; 100 and 1000 give the same runs; docs/learning.md).
pub const OUTLIER: f64 = 100.0;

/// Smallest eigenvalue ratio of the offline trainer's normal matrix (its probed intervals are
/// rich; the bound only catches a truly undetermined term, as policy iteration's SVD does).
pub const MIN_EXCITATION_OFFLINE: f64 = 1e-14;

/// Solve the normal equations (AᵀA) θ = Aᵀb when every eigenvalue of AᵀA is at least
/// `min_excitation` of the largest (the rows determine every unknown) and the solution is
/// finite; otherwise Err with the number of eigenvalues that pass (the unknowns determined).
fn solve_normal(ata: DMatrix<f64>, atb: DVector<f64>, min_excitation: f64) -> Result<DVector<f64>, usize> {
    let eig = crate::linalg::symmetric_eigenvalues(&ata);
    let top = eig.max();
    let rank = eig.iter().filter(|&&e| top > 0.0 && e >= min_excitation * top).count();
    if rank < eig.len() {
        return Err(rank);
    }
    let th = ata.cholesky().ok_or(rank)?.solve(&atb);
    if th.iter().all(|v| v.is_finite()) {
        Ok(th)
    } else {
        Err(0)
    }
}

/// λ_min/λ_max of the symmetric `m`, 0 where it is not finite (a zero matrix).
fn eigen_ratio(m: &DMatrix<f64>) -> f64 {
    let eig = crate::linalg::symmetric_eigenvalues(m);
    let r = eig.min() / eig.max();
    if r.is_finite() {
        r.max(0.0)
    } else {
        0.0
    }
}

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
    /// Its length, s.
    dt: f64,
}

crate::names::named_enum! {
    /// Where the online critic's evaluation and improvement take the input map B = g(0) from
    /// (`--irl-b`).
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
    #[serde(rename_all = "lowercase")]
    pub enum InputMap ("input map") {
        /// The estimate once the held intervals determine it, the model's g(0) until then
        /// (and while they do not: counted in [`Identification::model_b_updates`]).
        #[default]
        Auto = "auto",
        /// Estimated from the held intervals ([`Replay::identify`]); no update while they do
        /// not determine it (counted in [`Identification::updates_refused`]).
        Estimate = "estimate",
        /// The model's g(0).
        Model = "model",
    }
}

/// The world's linearisation at the origin as estimated from the held intervals.
#[derive(Debug, Clone)]
pub struct Identified {
    /// A (n × n).
    pub a: DMatrix<f64>,
    /// B (n × m).
    pub b: DMatrix<f64>,
    /// λ_min/λ_max of the normalised regressor matrix ([`Replay::identify`]).
    pub excitation: f64,
}

/// What online `irl` reports of its input map (the `learning` object of sim and demo).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Identification {
    /// Where B came from.
    pub input_map: InputMap,
    /// λ_min/λ_max of the last identification's normalised regressor matrix (None before
    /// the first, and with the model's B).
    pub excitation: Option<f64>,
    /// Samples at which the intervals did not determine B, so the weights were kept.
    pub updates_refused: u64,
    /// Samples at which the intervals did not determine B and the model's was used (`auto`).
    pub model_b_updates: u64,
    /// Intervals the evaluation needs before it runs ([`MIN_INTERVALS_PER_TERM`] per weight),
    /// and those held at the end.
    pub intervals_needed: u64,
    /// Intervals held at the end.
    pub intervals_held: u64,
    /// Samples at which the held intervals did not determine the value.
    pub evaluations_undetermined: u64,
    /// λ_min/λ_max of the value's normal matrix at the last of them (determined from 10⁻⁶).
    pub value_excitation: Option<f64>,
    /// B of the last update (n × m, row-major), when estimated.
    pub b_estimate: Option<Vec<f64>>,
}

/// Shortest interval, in wall time, the identification of a realtime loop uses, s: the input
/// held over an interval is u_k only once the command has reached the plant, and over a short
/// interval the loop's latency (about 1 ms with a paced external world) is a large part of it
/// (docs/learning.md, "Estimating B"). A simulated or virtual-clock loop holds u_k exactly.
pub const REALTIME_MIN_ID_INTERVAL_WALL_S: f64 = 0.05;

/// Smallest excitation at which the held intervals are taken to determine A and B
/// ([`Replay::identify`]).
pub const MIN_ID_EXCITATION: f64 = 1e-4;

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
    /// κ of [`Replay::scale`]: the noise floor of the intervals' ends.
    floor: f64,
    /// Intervals dropped as outliers ([`Replay::prune`]).
    pub pruned: u64,
    /// Intervals recorded.
    pub recorded: u64,
    /// Policy-iteration sweeps done over the replayed intervals.
    pub sweeps: u64,
    /// The excitation of the last identification ([`Replay::identify`]).
    pub excitation: Option<f64>,
    /// Samples at which the intervals did not determine B, so the weights were not updated.
    pub refused: u64,
    /// Samples at which the intervals did not determine B and the model's stood in (`auto`).
    pub model_b: u64,
    /// Intervals shorter than this (plant time, s) are left out of the identification.
    pub min_id_interval_s: f64,
    /// Samples at which the held intervals did not determine the value (or it was not positive
    /// definite), with the least-squares normal matrix's λ_min/λ_max of the last of them.
    pub undetermined: u64,
    /// That ratio (the value's excitation) at the last undetermined evaluation.
    pub value_excitation: Option<f64>,
    /// The input map of the last update, when it was estimated (n × m).
    pub b_estimate: Option<DMatrix<f64>>,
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
            floor: 0.0,
            pruned: 0,
            recorded: 0,
            sweeps: 0,
            excitation: None,
            refused: 0,
            model_b: 0,
            min_id_interval_s: 0.0,
            undetermined: 0,
            value_excitation: None,
            b_estimate: None,
        }
    }

    /// The same memory with noise floor κ = [`NOISE_FLOOR`]·σ·√n for a sensor of noise σ per
    /// component.
    pub fn with_noise(mut self, sigma: f64, n: usize) -> Replay {
        self.floor = NOISE_FLOOR * sigma * (n as f64).sqrt();
        self
    }

    /// Record the interval of length `dt` from `x0` to `x1` under the held `u`, with `dmom` the
    /// increment of the plant's moments over it. Intervals starting at the origin or not finite
    /// are skipped.
    pub fn record(&mut self, x0: &[f64], x1: &[f64], u: &[f64], dmom: &[f64], dt: f64) {
        let n = x0.len();
        let finite = |v: &[f64]| v.iter().all(|a| a.is_finite());
        let nx: f64 = x0.iter().map(|v| v * v).sum();
        let sized = dmom.len() == crate::integrate::moments_len(n) && dt.is_finite() && dt > 0.0;
        if !(nx > 1e-300 && sized && finite(x1) && finite(u) && finite(dmom)) {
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
            dt,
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

    /// Row scale of an interval starting at `x0`: 1/(‖x₀‖² + κ²), so that intervals weigh
    /// alike whatever their size, except those within the noise floor κ, whose ends are mostly
    /// measurement noise (the integrators are exact; x at the ends is read by the sensor).
    fn scale(&self, x0: &DVector<f64>) -> f64 {
        1.0 / (x0.norm_squared() + self.floor * self.floor)
    }

    /// The equation of interval `iv` for policy K with the input map `b` known, scaled: the
    /// coefficients of W and the right-hand side; with `a_hat`, also the instrument (the
    /// coefficients with x₁x₁ᵀ − x₀x₀ᵀ replaced by what a linear world of A = `a_hat` gives
    /// for it from the exact integrators, Â M + M Âᵀ + B u sᵀ + s uᵀBᵀ).
    fn row_given_b(
        &self,
        iv: &Interval,
        basis: &Basis,
        b: &DMatrix<f64>,
        k: &DMatrix<f64>,
        qk: &DMatrix<f64>,
        a_hat: Option<&DMatrix<f64>>,
    ) -> (DVector<f64>, f64, Option<DVector<f64>>) {
        let bu = b * &iv.u;
        let bkm = b * k * &iv.m;
        let known = (&bu * iv.s.transpose() + &iv.s * bu.transpose()) + (&bkm + bkm.transpose());
        let d = &iv.x1 * iv.x1.transpose() - &iv.x0 * iv.x0.transpose() - &known;
        let sc = self.scale(&iv.x0);
        let instrument = a_hat.map(|a| {
            let am = a * &iv.m;
            let d_hat = &am + am.transpose() + (&bu * iv.s.transpose() + &iv.s * bu.transpose()) - &known;
            DVector::from_vec(basis.trace_coeffs(&d_hat)) * sc
        });
        (
            DVector::from_vec(basis.trace_coeffs(&d)) * sc,
            -(qk * &iv.m).trace() * sc,
            instrument,
        )
    }

    /// Evaluate policy K (μ = −Kx) over every held interval with the input map `b` known: the
    /// least-squares weights, None while the intervals do not determine them all. With
    /// `a_hat`, the instrumental-variable estimate instead ([`Replay::row_given_b`]'s
    /// instrument): the ends are read with noise and enter the coefficients quadratically, so
    /// least squares is an errors-in-variables fit biased by the noise; an instrument
    /// correlated with the coefficients and not with that noise makes it consistent
    /// (Söderström and Stoica 1983).
    fn evaluate_given_b(
        &self,
        plant: &Plant,
        basis: &Basis,
        b: &DMatrix<f64>,
        k: &DMatrix<f64>,
        a_hat: Option<&DMatrix<f64>>,
    ) -> Option<Vec<f64>> {
        let (ata, atb, zz) = self.normal_equations(plant, basis, b, k, a_hat);
        let w = match a_hat {
            None => solve_normal(ata, atb, MIN_EXCITATION).ok()?,
            Some(_) => {
                if eigen_ratio(&zz) < MIN_EXCITATION {
                    return None;
                }
                ata.lu().solve(&atb).filter(|w| w.iter().all(|v| v.is_finite()))?
            }
        };
        Some(w.iter().cloned().collect())
    }

    /// The value's equations of policy K summed over the held intervals: Σ z cᵀ, Σ z·rhs and
    /// Σ z zᵀ, with z the instrument when `a_hat` is given ([`Replay::row_given_b`]), else the
    /// coefficients c themselves (the least-squares normal equations; Σ z zᵀ is then left 0).
    fn normal_equations(
        &self,
        plant: &Plant,
        basis: &Basis,
        b: &DMatrix<f64>,
        k: &DMatrix<f64>,
        a_hat: Option<&DMatrix<f64>>,
    ) -> (DMatrix<f64>, DVector<f64>, DMatrix<f64>) {
        let l = basis.len();
        let qk = &plant.q + k.transpose() * &plant.r * k;
        let mut ata = DMatrix::<f64>::zeros(l, l);
        let mut atb = DVector::<f64>::zeros(l);
        let mut zz = DMatrix::<f64>::zeros(l, l);
        for iv in &self.held {
            let (c, rhs, z) = self.row_given_b(iv, basis, b, k, &qk, a_hat);
            let z = z.unwrap_or_else(|| c.clone());
            ata += &z * c.transpose();
            atb += &z * rhs;
            if a_hat.is_some() {
                zz += &z * z.transpose();
            }
        }
        (ata, atb, zz)
    }

    /// λ_min/λ_max of the least-squares normal matrix of the value of policy K over the held
    /// intervals (below [`MIN_EXCITATION`] they do not determine every weight).
    fn value_excitation_of(&self, plant: &Plant, basis: &Basis, b: &DMatrix<f64>, k: &DMatrix<f64>) -> f64 {
        eigen_ratio(&self.normal_equations(plant, basis, b, k, None).0)
    }

    /// Drop the intervals that no value satisfies: those whose residual under the weights in
    /// force `w` exceeds [`OUTLIER`] times the median (an interval the plant was pushed in, or
    /// one of noise), so that one bad interval cannot hold every later evaluation off.
    fn prune(&mut self, plant: &Plant, basis: &Basis, b: &DMatrix<f64>, w: &[f64]) {
        if self.held.len() < 2 * basis.len() {
            return;
        }
        let k = gain_given_b(plant, basis, b, w);
        let qk = &plant.q + k.transpose() * &plant.r * &k;
        let wv = DVector::from_column_slice(w);
        let res: Vec<f64> = self
            .held
            .iter()
            .map(|iv| {
                let (c, rhs, _) = self.row_given_b(iv, basis, b, &k, &qk, None);
                (c.dot(&wv) - rhs).abs()
            })
            .collect();
        let mut sorted = res.clone();
        sorted.sort_by(f64::total_cmp);
        let bound = OUTLIER * sorted[sorted.len() / 2];
        if bound.is_nan() || bound <= 0.0 {
            return;
        }
        let before = self.held.len();
        let mut it = res.iter();
        self.held.retain(|_| it.next().is_some_and(|r| *r <= bound));
        self.pruned += (before - self.held.len()) as u64;
    }

    /// The online critic's policy iteration over the held intervals from the policy of weights
    /// `w`, with B from `map`, once [`MIN_INTERVALS_PER_TERM`] intervals per weight are held:
    /// prune the intervals no value satisfies, then evaluate, improve (K = R⁻¹BᵀP), until the
    /// weights move by less than 10⁻⁹ of their norm or [`SWEEPS`]. Each evaluation must be
    /// positive definite (the value of a stabilising policy is); the last one that is, is
    /// returned. With noise and B estimated, each sweep evaluates by the instrumental variable
    /// ([`Replay::evaluate_given_b`]), by least squares where that is undetermined or not
    /// positive definite. None while nothing is determined (counted in
    /// [`Replay::undetermined`]); with [`InputMap::Estimate`], also while the intervals do not
    /// determine B ([`Replay::refused`]).
    pub fn improve(&mut self, plant: &Plant, basis: &Basis, w: &[f64], map: InputMap) -> Option<Vec<f64>> {
        if self.held.len() < MIN_INTERVALS_PER_TERM * basis.len() {
            return None;
        }
        let model_b = input_map_at_origin(plant);
        let (b, a_hat, estimated) = match map {
            InputMap::Model => (model_b, None, false),
            InputMap::Estimate | InputMap::Auto => match self.identify(&model_b) {
                Some(id) => (id.b, (self.floor > 0.0).then_some(id.a), true),
                None if map == InputMap::Auto => {
                    self.model_b += 1;
                    (model_b, None, false)
                }
                None => {
                    self.refused += 1;
                    return None;
                }
            },
        };
        self.prune(plant, basis, &b, w);
        let gain = |w: &[f64]| gain_given_b(plant, basis, &b, w);
        let mut cur: Option<Vec<f64>> = None;
        let mut k = gain(w);
        for _ in 0..SWEEPS {
            let pd = |w: &Vec<f64>| crate::linalg::is_spd(&basis.p_of(w));
            let iv = a_hat
                .as_ref()
                .and_then(|a| self.evaluate_given_b(plant, basis, &b, &k, Some(a)))
                .filter(pd);
            let Some(next) = iv.or_else(|| self.evaluate_given_b(plant, basis, &b, &k, None).filter(pd)) else {
                break;
            };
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
        if cur.is_some() {
            self.b_estimate = estimated.then_some(b);
        } else {
            self.undetermined += 1;
            self.value_excitation = Some(self.value_excitation_of(plant, basis, &b, &gain(w)));
        }
        cur
    }

    /// The world's linearisation as the held intervals measure it: over each interval
    /// x₁ − x₀ = ∫ẋ dt = A s + B u Δt for a linear world (s = ∫x dt, u held), so [A B] is the
    /// least-squares fit of the ends' difference on z = [s; u Δt] — the integral form of
    /// concurrent learning's identifier (Parikh, Kamalapurkar and Dixon 2019), whose rank
    /// condition on the recorded regressors replaces persistent excitation. Each interval
    /// weighs 1/(‖x₀‖² + κ²) as in the evaluation. The ends' noise enters only the fitted side,
    /// so the fit is unbiased under it. Records the excitation (λ_min/λ_max of Σ z zᵀ with its
    /// columns scaled to a unit diagonal, so units do not matter); None while it is below
    /// [`MIN_ID_EXCITATION`] (the intervals do not tell B from A) or the fit is not finite.
    pub fn identify(&mut self, b_model: &DMatrix<f64>) -> Option<Identified> {
        let (n, m) = b_model.shape();
        let q = n + m;
        let mut zz = DMatrix::<f64>::zeros(q, q);
        let mut yz = DMatrix::<f64>::zeros(n, q);
        let mut z = DVector::<f64>::zeros(q);
        for iv in self.held.iter().filter(|iv| iv.dt >= self.min_id_interval_s) {
            z.rows_mut(0, n).copy_from(&iv.s);
            z.rows_mut(n, m).copy_from(&(&iv.u * iv.dt));
            let c = self.scale(&iv.x0);
            zz += &z * z.transpose() * c;
            yz += (&iv.x1 - &iv.x0) * z.transpose() * c;
        }
        let top = b_model.amax();
        let (mut a, mut b) = (DMatrix::zeros(n, n), DMatrix::zeros(n, m));
        let mut excitation = f64::INFINITY;
        for i in 0..n {
            // Row i of [A B]: A's row and the entries of B's row the model has (its structure).
            let cols: Vec<usize> = (0..n)
                .chain((0..m).filter(|&j| b_model[(i, j)].abs() > 1e-12 * top).map(|j| n + j))
                .collect();
            let g = zz.select_rows(&cols).select_columns(&cols);
            let d = DMatrix::from_diagonal(&DVector::from_iterator(
                cols.len(),
                cols.iter().map(|&c| 1.0 / zz[(c, c)].max(f64::MIN_POSITIVE).sqrt()),
            ));
            excitation = excitation.min(eigen_ratio(&(&d * &g * &d)));
            let Some(th) = g.try_inverse().map(|gi| yz.row(i).select_columns(&cols) * gi) else {
                self.excitation = Some(0.0);
                return None;
            };
            for (k, &c) in cols.iter().enumerate() {
                if c < n {
                    a[(i, c)] = th[k];
                } else {
                    b[(i, c - n)] = th[k];
                }
            }
        }
        self.excitation = Some(excitation);
        let finite = a.iter().chain(b.iter()).all(|v| v.is_finite());
        (excitation >= MIN_ID_EXCITATION && finite).then_some(Identified { a, b, excitation })
    }

    /// Evaluate policy K (μ = −Kx) over every held interval and improve it in the same solve:
    /// the least-squares (W, K⁺) of the off-policy equation; Err(unknowns determined) while the
    /// intervals do not determine them all.
    pub(crate) fn evaluate(
        &self,
        plant: &Plant,
        basis: &Basis,
        k: &DMatrix<f64>,
        min_excitation: f64,
    ) -> Result<(Vec<f64>, DMatrix<f64>), usize> {
        let (n, m, l) = (plant.n, plant.m, basis.len());
        let q = l + m * n;
        let qk = &plant.q + k.transpose() * &plant.r * k;
        let mut ata = DMatrix::<f64>::zeros(q, q);
        let mut atb = DVector::<f64>::zeros(q);
        let mut row = DVector::<f64>::zeros(q);
        for iv in &self.held {
            let d = &iv.x1 * iv.x1.transpose() - &iv.x0 * iv.x0.transpose();
            let nr = (&iv.s * iv.u.transpose() + &iv.m * k.transpose()) * &plant.r;
            let sc = self.scale(&iv.x0);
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
        let th = solve_normal(ata, atb, min_excitation)?;
        let w = th.rows(0, l).iter().cloned().collect();
        let k_next = DMatrix::from_row_slice(m, n, th.rows(l, m * n).as_slice());
        Ok((w, k_next))
    }
}

/// The linear gain of û = −½R⁻¹g(0)ᵀ∇σᵀW at the origin (μ(x) ≈ −Kx): the policy of weights `w`
/// where the model's g is taken at x = 0.
pub fn gain_of(plant: &Plant, basis: &Basis, w: &[f64]) -> DMatrix<f64> {
    gain_given_b(plant, basis, &input_map_at_origin(plant), w)
}

/// B = g(0) of `plant` (n × m).
pub fn input_map_at_origin(plant: &Plant) -> DMatrix<f64> {
    let n = plant.n;
    let mut g = [0.0; MAX_N * MAX_M];
    plant.g(&vec![0.0; n], &mut g);
    DMatrix::from_row_slice(n, plant.m, &g[..n * plant.m])
}

/// K = R⁻¹BᵀP(W): the improved gain of weights `w` for the input map `b`.
fn gain_given_b(plant: &Plant, basis: &Basis, b: &DMatrix<f64>, w: &[f64]) -> DMatrix<f64> {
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
        let mut r = linear_replay(&a, &bm, |k, x| 0.3 * (k as f64).sin() - 0.8 * x[0]);
        let w = r.improve(&p, &basis, &[0.502, -0.489, 0.012], InputMap::Model).unwrap();
        // The same intervals, model-free: the value and the gain of the CARE, without B.
        let (w_free, k) = r
            .evaluate(&p, &basis, &gain_of(&p, &basis, &w), MIN_EXCITATION)
            .unwrap();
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

    /// Intervals of the linear world ẋ = A x + B u under held inputs `u_of(k, x)`.
    fn linear_replay(a: &DMatrix<f64>, b: &DMatrix<f64>, u_of: impl Fn(usize, &[f64]) -> f64) -> Replay {
        let p = Plant::load("pendulum").unwrap();
        let mut lin = Plant::custom(
            "linear",
            std::sync::Arc::new(crate::plant::Linear {
                a: a.clone(),
                b: b.clone(),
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
            let u = [u_of(k, &x0)];
            integ.advance(&u, 150);
            let dm: Vec<f64> = integ.moments().iter().zip(&m0).map(|(a, b)| a - b).collect();
            r.record(&x0, integ.x(), &u, &dm, 0.15);
        }
        r
    }

    #[test]
    fn the_held_intervals_identify_a_linear_worlds_a_and_b() {
        // x₁ − x₀ = A s + B u Δt holds exactly on a linear world (up to RK4's error): the fit
        // returns its A and B, B on the model's structure (its zero entry stays 0).
        let p = Plant::load("pendulum").unwrap();
        let (a, bm) = p.linearize();
        let b_world = &bm * 1.2;
        let mut r = linear_replay(&a, &b_world, |k, x| 0.3 * (k as f64).sin() - 0.8 * x[0]);
        let id = r.identify(&bm).expect("determined");
        assert!(
            (&id.b - &b_world).norm() < 1e-6 * b_world.norm(),
            "{} vs {b_world}",
            id.b
        );
        assert!((&id.a - &a).norm() < 1e-6 * a.norm(), "{} vs {a}", id.a);
        assert_eq!(id.b[(0, 0)], 0.0);
        assert!(id.excitation >= MIN_ID_EXCITATION && r.excitation == Some(id.excitation));
    }

    #[test]
    fn with_the_world_b_apart_from_the_models_only_the_estimate_reaches_the_worlds_care() {
        // B of the world is 1.2 × the model's: replay with the model's B lands off the world's
        // CARE, with the estimate on it; without any input, B is not determined and `estimate`
        // refuses (counted), `auto` updates with the model's (counted).
        let p = Plant::load("pendulum").unwrap();
        let basis = Basis::quadratic(2);
        let (a, bm) = p.linearize();
        let b_world = &bm * 1.2;
        let care = crate::riccati::care(&a, &b_world, &p.q, &p.r).unwrap();
        let target = basis.weights_of(&care);
        let w0 = [0.502, -0.489, 0.012];
        let u_of = |k: usize, x: &[f64]| 0.3 * (k as f64).sin() - 0.8 * x[0];
        let mut r = linear_replay(&a, &b_world, u_of);
        let est = r.improve(&p, &basis, &w0, InputMap::Estimate).unwrap();
        assert!(crate::linalg::rel_dist(&est, &target) < 1e-4, "{est:?} vs {target:?}");
        let b = r.b_estimate.clone().unwrap();
        assert!((&b - &b_world).norm() < 1e-6 * b_world.norm());
        let model = r.improve(&p, &basis, &w0, InputMap::Model).unwrap();
        assert!(crate::linalg::rel_dist(&model, &target) > 0.01, "{model:?}");
        assert!(r.b_estimate.is_none(), "the model's B is not an estimate");
        let mut silent = linear_replay(&a, &b_world, |_, _| 0.0);
        assert!(silent.improve(&p, &basis, &w0, InputMap::Estimate).is_none());
        assert_eq!((silent.refused, silent.excitation), (1, Some(0.0)));
        assert!(silent.improve(&p, &basis, &w0, InputMap::Auto).is_some());
        assert_eq!((silent.refused, silent.model_b), (1, 1));
    }
}
