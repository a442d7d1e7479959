//! Policy iteration (paper Algorithm 1, steps 2–4) over states drawn from a box.
//!
//! Evaluation: solve U(x_i, u_p(x_i)) + Wᵀ∇σ(x_i)(f(x_i) + g(x_i)u_p(x_i)) = 0 for W in least
//! squares over the states x_i. Improvement: u_{p+1} = −½R⁻¹gᵀ∇σᵀW. Stop when
//! ‖W_{p+1} − W_p‖ ≤ ξ. f and g are known (Assumptions 1–2), so the states are drawn from Ω.

use nalgebra::{DMatrix, DVector};
use serde::Serialize;
use thiserror::Error;

use crate::basis::{Basis, MAX_L};
use crate::linalg::is_hurwitz;
use crate::plant::{Plant, MAX_M, MAX_N};
use crate::riccati::care;
use crate::rng::SplitMix64;

crate::names::named_enum! {
    /// How the first (admissible) policy is chosen.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
    #[serde(rename_all = "lowercase")]
    pub enum InitPolicy ("initial policy") {
        /// LQR of the linearisation at the origin (where it is stabilisable), else zero if the
        /// plant is stable there.
        Auto = "auto",
        /// u = −R⁻¹BᵀPx from the CARE of the linearisation.
        Lqr = "lqr",
        /// u = 0 (only admissible for a stable plant).
        Zero = "zero",
        /// The critic's initial weights W0 (`--init w0`, also spelt `W0`).
        W0 = "w0",
    }
}

/// Options of [`policy_iteration`].
#[derive(Debug, Clone)]
pub struct TrainOptions {
    /// Half-widths of the box Ω the states are drawn from.
    pub half: Vec<f64>,
    /// Number of states.
    pub states: usize,
    /// Iteration limit.
    pub max_iterations: usize,
    /// ξ: stop when ‖W_{p+1} − W_p‖ ≤ ξ, or ≤ ξ‖W_{p+1}‖ once it no longer shrinks.
    pub tolerance: f64,
    /// Seed of the state draw.
    pub seed: u64,
    /// The first policy.
    pub init: InitPolicy,
    /// W0 (for `InitPolicy::W0`).
    pub w0: Vec<f64>,
}

/// Why policy iteration failed.
#[derive(Debug, Clone, Error, PartialEq)]
pub enum TrainError {
    /// No admissible initial policy could be found.
    #[error("--init: no admissible initial policy: {0}")]
    NoAdmissiblePolicy(String),
    /// The evaluation's least-squares problem is rank deficient (too few or degenerate states).
    #[error("--states: policy evaluation is rank deficient ({rank} of {terms} basis terms determined); use more states or a larger --region")]
    RankDeficient {
        /// Numerical rank.
        rank: usize,
        /// Basis terms.
        terms: usize,
    },
    /// The evaluation's least-squares problem has non-finite entries: f, g or the policy
    /// overflow somewhere on the region (nalgebra's SVD would not terminate on it).
    #[error("--region: policy evaluation at iteration {0} is not finite (f, g or the policy overflow on this region); use a smaller --region")]
    NonFinite(usize),
    /// The weights went non-finite.
    #[error("policy iteration diverged at iteration {0} (weights not finite): the initial policy is probably not admissible on this region")]
    Diverged(usize),
}

/// What policy iteration produced.
#[derive(Debug, Clone, Serialize)]
pub struct TrainReport {
    /// Final weights.
    pub weights: Vec<f64>,
    /// Evaluations performed.
    pub iterations: usize,
    /// RMS of the HJB residual H(x, û(x), W) over the states, relative to RMS xᵀQx.
    pub hjb_residual: f64,
    /// Whether ‖ΔW‖ ≤ ξ was reached (or ≤ ξ‖W‖ where it stopped shrinking).
    pub converged: bool,
    /// Which initial policy was used.
    pub init: String,
    /// Whether V̂ = Wᵀσ is positive definite (a value function must be; if it is not, the
    /// basis cannot represent V* over this region).
    pub positive_definite: bool,
    /// The weights after every iteration.
    pub history: Vec<Vec<f64>>,
}

pub(crate) enum Policy {
    Linear(DMatrix<f64>),
    Critic(Vec<f64>),
}

impl Policy {
    pub(crate) fn eval(&self, plant: &Plant, basis: &Basis, x: &[f64], u: &mut [f64]) {
        match self {
            Policy::Linear(k) => {
                for (i, ui) in u.iter_mut().enumerate().take(plant.m) {
                    *ui = -(0..plant.n).map(|j| k[(i, j)] * x[j]).sum::<f64>();
                }
            }
            Policy::Critic(w) => basis.control(plant, w, x, u),
        }
    }
}

/// The LQR gain K = R⁻¹BᵀP of the linearisation at the origin, if stabilisable.
pub fn lqr_gain(plant: &Plant) -> Option<(DMatrix<f64>, DMatrix<f64>)> {
    let (a, b) = plant.linearize();
    let p = care(&a, &b, &plant.q, &plant.r).ok()?;
    let k = &plant.r_inv * b.transpose() * &p;
    Some((k, p))
}

/// The CARE solution of `plant`'s linearisation as weights of `basis` (terms the basis lacks
/// are dropped), if the linearisation is stabilisable.
pub fn care_weights(plant: &Plant, basis: &Basis) -> Option<Vec<f64>> {
    lqr_gain(plant).map(|(_, p)| basis.weights_of(&p))
}

pub(crate) fn initial_policy(plant: &Plant, opts: &TrainOptions) -> Result<(Policy, &'static str), TrainError> {
    let (a, b) = plant.linearize();
    let zero_ok = || is_hurwitz(&a);
    match opts.init {
        InitPolicy::Lqr => lqr_gain(plant).map(|(k, _)| (Policy::Linear(k), "lqr")).ok_or_else(|| {
            TrainError::NoAdmissiblePolicy("the linearisation at the origin is not stabilisable".into())
        }),
        InitPolicy::Zero if zero_ok() => Ok((Policy::Linear(DMatrix::zeros(plant.m, plant.n)), "zero")),
        InitPolicy::Zero => Err(TrainError::NoAdmissiblePolicy(
            "u = 0 does not stabilise the linearisation".into(),
        )),
        InitPolicy::W0 => Ok((Policy::Critic(opts.w0.clone()), "w0")),
        InitPolicy::Auto => match lqr_gain(plant) {
            Some((k, _)) => Ok((Policy::Linear(k), "lqr")),
            None if zero_ok() => Ok((Policy::Linear(DMatrix::zeros(plant.m, b.ncols())), "zero")),
            None => Err(TrainError::NoAdmissiblePolicy(
                "the linearisation is neither stabilisable nor stable; give critic.w0 and --init w0".into(),
            )),
        },
    }
}

/// The relative HJB residual of weights `w` over `states`.
pub fn hjb_residual(plant: &Plant, basis: &Basis, w: &[f64], states: &[Vec<f64>]) -> f64 {
    let (n, l) = (plant.n, basis.len());
    let (mut num, mut den) = (0.0, 0.0);
    let mut u = [0.0; MAX_M];
    let mut xd = [0.0; MAX_N];
    let mut th = [0.0; MAX_L];
    for x in states {
        basis.control(plant, w, x, &mut u);
        plant.xdot(x, &u[..plant.m], &mut xd);
        basis.theta(x, &xd[..n], &mut th[..l]);
        let h = plant.running_cost(x, &u[..plant.m]) + w.iter().zip(&th[..l]).map(|(a, b)| a * b).sum::<f64>();
        num += h * h;
        let xq = crate::plant::quad(&plant.q, x);
        den += xq * xq;
    }
    if den == 0.0 {
        return num.sqrt();
    }
    (num / den).sqrt()
}

/// Least squares for the weights of one policy evaluation, refused when the rows leave a
/// basis term undetermined or the solution is not finite.
///
/// Numerical rank is judged on the singular values relative to the largest. Where a term's
/// column is merely small — a long integrator chain's value weights span six decades (‖W‖ ≈
/// 2·10⁶ at n = 14), and its 16-state evaluation lost one of 136 terms at 10⁻¹⁰ — that
/// misreads scale as rank, so a deficient plain solve is retried on the matrix with unit-norm
/// columns, whose rank is the terms' own. A solve that passes plainly is kept as it was.
pub(crate) fn solve_rows(a: DMatrix<f64>, rhs: &DVector<f64>, l: usize, it: usize) -> Result<Vec<f64>, TrainError> {
    let w = match solve_scaled(a.clone(), rhs, l, it, None) {
        Err(TrainError::RankDeficient { rank, terms }) => {
            let norms: Vec<f64> = a.column_iter().map(|c| c.norm()).collect();
            if norms.contains(&0.0) {
                return Err(TrainError::RankDeficient { rank, terms });
            }
            let mut scaled = a;
            for (mut col, c) in scaled.column_iter_mut().zip(&norms) {
                col /= *c;
            }
            solve_scaled(scaled, rhs, l, it, Some(&norms))?
        }
        other => other?,
    };
    if !w.iter().all(|v| v.is_finite()) {
        return Err(TrainError::Diverged(it));
    }
    Ok(w)
}

/// The SVD solve of [`solve_rows`]; `norms`: the columns were divided by these.
fn solve_scaled(
    a: DMatrix<f64>,
    rhs: &DVector<f64>,
    l: usize,
    it: usize,
    norms: Option<&[f64]>,
) -> Result<Vec<f64>, TrainError> {
    let svd = crate::linalg::svd(a).ok_or(TrainError::RankDeficient { rank: 0, terms: l })?;
    let smax = svd.singular_values.max();
    let rank = svd.singular_values.iter().filter(|&&s| s > 1e-10 * smax).count();
    if rank < l {
        return Err(TrainError::RankDeficient { rank, terms: l });
    }
    let w = svd.solve(rhs, 1e-12 * smax).map_err(|_| TrainError::Diverged(it))?;
    Ok(match norms {
        None => w.iter().cloned().collect(),
        Some(c) => w.iter().zip(c).map(|(v, c)| v / c).collect(),
    })
}

/// Whether policy iteration has converged, given the last two changes ‖ΔW‖ (`prev_change`
/// None at the first): ‖ΔW‖ ≤ ξ, or the weights are at the accuracy of the least squares —
/// ‖ΔW‖ ≤ ξ‖W‖ and no smaller than the change before (the iteration no longer contracts).
/// Weights of 10⁶ are known to about 10⁻¹⁰ of themselves, never to an absolute 10⁻⁹: a
/// 12-state chain ended "not converged" after 50 iterations with its weights at the CARE to
/// 3·10⁻¹¹. A contracting iteration still runs until ‖ΔW‖ ≤ ξ, as it always did.
fn settled(change: f64, prev_change: Option<f64>, w: &[f64], tolerance: f64) -> bool {
    let at_floor = prev_change.is_some_and(|p| change >= p) && change <= tolerance * crate::linalg::vnorm(w);
    change <= tolerance || at_floor
}

/// Draw the training states of `opts`.
pub fn training_states(opts: &TrainOptions) -> Vec<Vec<f64>> {
    SplitMix64::new(opts.seed).box_states(&opts.half, opts.states)
}

/// Run policy iteration.
pub fn policy_iteration(plant: &Plant, basis: &Basis, opts: &TrainOptions) -> Result<TrainReport, TrainError> {
    let (n, m, l) = (plant.n, plant.m, basis.len());
    let states = training_states(opts);
    let (mut policy, init) = initial_policy(plant, opts)?;
    let mut w_prev: Option<Vec<f64>> = None;
    let mut prev_change: Option<f64> = None;
    let mut history = Vec::new();
    let mut u = [0.0; MAX_M];
    let mut xd = [0.0; MAX_N];
    let mut th = [0.0; MAX_L];
    let mut converged = false;
    for it in 1..=opts.max_iterations {
        let mut a = DMatrix::<f64>::zeros(states.len(), l);
        let mut rhs = DVector::<f64>::zeros(states.len());
        for (i, x) in states.iter().enumerate() {
            policy.eval(plant, basis, x, &mut u);
            plant.xdot(x, &u[..m], &mut xd);
            basis.theta(x, &xd[..n], &mut th[..l]);
            // Scale each row by 1/‖x‖² so small and large states weigh alike.
            let s = 1.0 / x.iter().map(|v| v * v).sum::<f64>().max(1e-300);
            for p in 0..l {
                a[(i, p)] = th[p] * s;
            }
            rhs[i] = -plant.running_cost(x, &u[..m]) * s;
        }
        if !(a.iter().all(|v| v.is_finite()) && rhs.iter().all(|v| v.is_finite())) {
            return Err(TrainError::NonFinite(it));
        }
        let w = solve_rows(a, &rhs, l, it)?;
        history.push(w.clone());
        let change = w_prev
            .as_ref()
            .map(|p| p.iter().zip(&w).map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt());
        let done = change.is_some_and(|c| settled(c, prev_change, &w, opts.tolerance));
        prev_change = change;
        w_prev = Some(w.clone());
        policy = Policy::Critic(w);
        if done {
            converged = true;
            break;
        }
    }
    let w = w_prev.unwrap_or_default();
    let positive_definite = crate::linalg::is_spd(&basis.p_of(&w));
    Ok(TrainReport {
        positive_definite,
        hjb_residual: hjb_residual(plant, basis, &w, &states),
        weights: w,
        iterations: history.len(),
        converged,
        init: init.into(),
        history,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_small_column_is_not_a_missing_term() {
        // Full rank, one column 10⁻¹² of the others: the plain singular values put it below
        // the 10⁻¹⁰ threshold; the unit-column solve recovers w = (1, 2·10¹², −3) exactly.
        let a = DMatrix::from_fn(6, 3, |i, j| {
            let v = [1.0, (i as f64).sin(), (i * i) as f64 * 0.1][j];
            if j == 1 {
                v * 1e-12
            } else {
                v
            }
        });
        let w_true = DVector::from_vec(vec![1.0, 2e12, -3.0]);
        let rhs = &a * &w_true;
        let w = solve_rows(a.clone(), &rhs, 3, 1).unwrap();
        for (g, t) in w.iter().zip(w_true.iter()) {
            assert!(((g - t) / t).abs() < 1e-9, "{w:?}");
        }
        // A column that is truly another's multiple is still refused.
        let mut dup = a;
        let c0 = dup.column(0).clone_owned();
        dup.column_mut(1).copy_from(&(c0 * 1e-12));
        assert_eq!(
            solve_rows(dup, &rhs, 3, 1),
            Err(TrainError::RankDeficient { rank: 2, terms: 3 })
        );
    }

    #[test]
    fn convergence_is_absolute_or_at_the_least_squares_floor() {
        let w = [1e6, 0.0];
        // Below ξ: converged whatever came before.
        assert!(settled(5e-10, None, &w, 1e-9));
        // Above ξ but within ξ‖W‖ = 10⁻³: only once the change stops shrinking.
        assert!(!settled(1e-4, None, &w, 1e-9));
        assert!(!settled(1e-4, Some(1e-2), &w, 1e-9));
        assert!(settled(1e-4, Some(5e-5), &w, 1e-9));
        // Beyond ξ‖W‖: not converged.
        assert!(!settled(1e-2, Some(1e-3), &w, 1e-9));
    }
}
