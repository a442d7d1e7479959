//! The critic V̂(x) = Ŵᵀσ(x) and its update laws (paper eqs. 16–17, optionally with
//! Bellman-error extrapolation), integral reinforcement learning (crate::irl), plus fixed
//! weights from policy iteration (Algorithm 1).

use serde::{Deserialize, Serialize};

use crate::basis::{Basis, MAX_L};
use crate::extrapolate::Extrapolation;
use crate::irl::{InputMap, Replay};
use crate::plant::{Plant, MAX_M, MAX_N};

crate::names::named_enum! {
    /// Which critic runs in the loop (docs/method.md, "Critic laws").
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
    #[serde(rename_all = "lowercase")]
    pub enum CriticLaw ("critic") {
        /// The nested law with the usual normalisation θ/(1+θᵀθ)² (default of the online laws).
        Nested = "nested",
        /// The nested law exactly as printed (eqs. 16–17), no normalisation.
        Faithful = "faithful",
        /// Policy iteration offline (Algorithm 1), then fixed weights in the loop.
        Pi = "pi",
        /// W0 held fixed: no learning (isolates the trigger).
        Fixed = "fixed",
        /// Integral reinforcement learning from the measured intervals, replayed (crate::irl):
        /// needs g, not f.
        Irl = "irl",
        /// A given linear gain u = K x (the plant file's `[gain] k`, `--gain`, or the CARE's
        /// gain of the linearisation): no critic, nothing learned (docs/method.md, "A given gain").
        Gain = "gain",
    }
}

/// Gains of the online laws.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CriticGains {
    /// Learning rate l_c, 1/s.
    pub l_c: f64,
    /// Learning rate l_ε of ε̂_M, 1/s.
    pub l_eps: f64,
    /// Robust gain Γ (≥ 2 ε_M in Theorem 1).
    pub gamma: f64,
    /// Largest step of the critic's own Euler integration, s (default 1 ms).
    pub dt_s: f64,
}

/// Weights above this norm count as exploding.
pub const EXPLODE_NORM: f64 = 1e6;

/// One interval's critic update, computed ahead ([`Critic::learned`]).
#[derive(Debug, Clone, Copy)]
pub struct Learned {
    w: [f64; MAX_L],
    eps_m: f64,
}

/// The critic: weights, ε̂_M, and what happened to them.
#[derive(Debug, Clone)]
pub struct Critic {
    /// The basis σ.
    pub basis: Basis,
    law: CriticLaw,
    gains: CriticGains,
    w: Vec<f64>,
    eps_m: f64,
    diverged: bool,
    /// Bellman-error extrapolation of the model-based laws (`--extrapolate`).
    extrapolation: Option<Extrapolation>,
    /// The recorded intervals of `irl`.
    replay: Replay,
    /// Updates that changed the weights.
    updates: u64,
    /// `gain`: K (m × n, row-major).
    gain: Option<Vec<f64>>,
    /// `irl`: where its B comes from.
    input_map: InputMap,
    /// `irl` with an estimated B: B̂ − g(0) of the model (n × m, row-major), added to the
    /// model's g(x) in the policy.
    g_offset: Option<Vec<f64>>,
}

/// One interval `irl` learns from: its ends, the input held, the plant's moments' increments
/// over it and its length.
#[derive(Debug, Clone, Copy)]
pub struct IntervalData<'a> {
    /// x at its start (t_k).
    pub x_k: &'a [f64],
    /// x at its end (t_{k+1}).
    pub x_next: &'a [f64],
    /// The input held over it.
    pub u: &'a [f64],
    /// The increments of ∫x dt and ∫x xᵀ dt over it (crate::integrate::moments_len).
    pub dmom: &'a [f64],
    /// Its length, s.
    pub dt_s: f64,
}

impl Critic {
    /// A critic starting from `w0`.
    pub fn new(basis: Basis, law: CriticLaw, gains: CriticGains, w0: Vec<f64>) -> Critic {
        Critic {
            basis,
            law,
            gains,
            w: w0,
            eps_m: 0.0,
            diverged: false,
            extrapolation: None,
            replay: Replay::default(),
            updates: 0,
            gain: None,
            input_map: InputMap::default(),
            g_offset: None,
        }
    }

    /// The same critic taking `irl`'s B from `map`.
    pub fn with_input_map(mut self, map: InputMap) -> Critic {
        self.input_map = map;
        self
    }

    /// `irl`: leave intervals shorter than `s` (plant time) out of the identification of B
    /// (a realtime loop: crate::irl::REALTIME_MIN_ID_INTERVAL_WALL_S).
    pub fn set_min_id_interval(&mut self, s: f64) {
        self.replay.min_id_interval_s = s;
    }

    /// Where `irl`'s B comes from.
    pub fn input_map(&self) -> InputMap {
        self.input_map
    }

    /// The same critic computing u = K x (`--critic gain`; K m × n, row-major).
    pub fn with_gain(mut self, k: Option<Vec<f64>>) -> Critic {
        self.gain = k;
        self
    }

    /// K of `--critic gain` (m × n, row-major).
    pub fn gain(&self) -> Option<&[f64]> {
        self.gain.as_deref()
    }

    /// The same critic with Bellman-error extrapolation over `e`'s points (the online
    /// model-based laws only; `irl` replays its intervals instead).
    pub fn with_extrapolation(mut self, e: Option<Extrapolation>) -> Critic {
        self.extrapolation = e;
        self
    }

    /// The same critic told the sensor's noise σ per component (`irl` weighs the intervals
    /// that start within its noise floor less: crate::irl::Replay::with_noise).
    pub fn with_sensor_noise(mut self, sigma: f64) -> Critic {
        self.replay = Replay::default().with_noise(sigma, self.basis.n());
        self
    }

    /// `irl`'s input map: where it came from, the excitation of its last identification, the
    /// samples it refused and the B of its last update (None for the other laws).
    pub fn identification(&self) -> Option<crate::irl::Identification> {
        let r = &self.replay;
        (self.law == CriticLaw::Irl).then(|| crate::irl::Identification {
            input_map: self.input_map,
            excitation: r.excitation,
            updates_refused: r.refused,
            model_b_updates: r.model_b,
            intervals_needed: (crate::irl::MIN_INTERVALS_PER_TERM * self.basis.len()) as u64,
            intervals_held: r.len() as u64,
            evaluations_undetermined: r.undetermined,
            value_excitation: r.value_excitation,
            b_estimate: r.b_estimate.as_ref().map(|b| b.transpose().as_slice().to_vec()),
        })
    }

    /// The extrapolation, if any.
    pub fn extrapolation(&self) -> Option<&Extrapolation> {
        self.extrapolation.as_ref()
    }

    /// Updates that changed the weights so far.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// `irl`'s intervals recorded so far.
    pub fn intervals_recorded(&self) -> u64 {
        self.replay.recorded
    }

    /// `irl`: record the interval from `x_k` to `x_next` under the held `u` (`dmom`: the
    /// plant's moments over it) and run policy iteration over every interval held. False
    /// (weights kept) when the result diverged.
    pub fn learn_interval(&mut self, plant: &Plant, iv: IntervalData<'_>) -> bool {
        if self.law != CriticLaw::Irl || self.diverged {
            return !self.diverged;
        }
        self.replay.record(iv.x_k, iv.x_next, iv.u, iv.dmom, iv.dt_s);
        let Some(w) = self.replay.improve(plant, &self.basis, &self.w, self.input_map) else {
            return true;
        };
        // The policy's g(x) follows the estimate: g(x) − g(0) of the model + B̂.
        let g0 = crate::irl::input_map_at_origin(plant);
        self.g_offset = self
            .replay
            .b_estimate
            .as_ref()
            .map(|b| (b - &g0).transpose().as_slice().to_vec());
        let mut r = Learned {
            w: [0.0; MAX_L],
            eps_m: self.eps_m,
        };
        r.w[..w.len()].copy_from_slice(&w);
        self.commit(Some(r))
    }

    /// The current (last good) weights.
    pub fn weights(&self) -> &[f64] {
        &self.w
    }

    /// Restart from weights `w` (ε̂_M 0, not diverged), keeping the law, gains, extrapolation
    /// and replay.
    pub fn reset_weights(&mut self, w: &[f64]) {
        self.w = w.to_vec();
        self.eps_m = 0.0;
        self.diverged = false;
    }

    /// The robust term's estimate ε̂_M (a restarted controller reloads it with the weights).
    pub fn eps_m(&self) -> f64 {
        self.eps_m
    }

    /// Resume ε̂_M (see [`Critic::eps_m`]).
    pub fn set_eps_m(&mut self, eps_m: f64) {
        self.eps_m = eps_m;
    }

    /// The gains.
    pub fn gains(&self) -> CriticGains {
        self.gains
    }

    /// The law.
    pub fn law(&self) -> CriticLaw {
        self.law
    }

    /// Whether the weights diverged (learning is then frozen at the last good weights).
    pub fn diverged(&self) -> bool {
        self.diverged
    }

    /// û(x) from the current weights.
    pub fn control(&self, plant: &Plant, x: &[f64], u: &mut [f64]) {
        match &self.gain {
            Some(k) => {
                let n = plant.n;
                for (a, ua) in u.iter_mut().enumerate().take(plant.m) {
                    *ua = k[a * n..(a + 1) * n].iter().zip(x).map(|(kij, xj)| kij * xj).sum();
                }
            }
            None => self
                .basis
                .control_offset(plant, &self.w, x, self.g_offset.as_deref(), u),
        }
    }

    /// Learn for `duration_s` on held data (x, u): the event-sampled critic sees the plant
    /// only at samples, so between samples its data is held, like the input.
    ///
    /// Ŵ̇ = −l_c (e_c − ε̂_M − Γ sgn(W̃ᵀθ)) θ̄,  ε̂̇_M = −l_ε Ŵᵀθ, with e_c = U(x,u) + Ŵᵀθ,
    /// θ = ∇σ(x) ẋ. W̃ = W − Ŵ is unknown, so sgn(W̃ᵀθ) is replaced by −sgn(e_c)
    /// (e_c = ε − W̃ᵀθ with ε small). θ̄ = θ (faithful) or θ/(1+θᵀθ)² (nested).
    /// Returns false (and keeps the last good weights) if the weights diverged.
    pub fn learn(&mut self, plant: &Plant, x: &[f64], u: &[f64], duration_s: f64) -> bool {
        let r = self.learned(plant, x, u, duration_s);
        self.commit(r)
    }

    /// What [`Critic::learn`] would do, without doing it: the update over an interval depends
    /// only on the data held over it and its length, all known when the interval starts — so a
    /// controller that knows t_{k+1} can compute it before the sample arrives. `None`: this law
    /// does not learn (or learning is frozen).
    pub fn learned(&self, plant: &Plant, x: &[f64], u: &[f64], duration_s: f64) -> Option<Learned> {
        if matches!(
            self.law,
            CriticLaw::Pi | CriticLaw::Fixed | CriticLaw::Irl | CriticLaw::Gain
        ) || self.diverged
            || duration_s <= 0.0
        {
            return None;
        }
        let l = self.basis.len();
        let mut xd = [0.0; MAX_N];
        plant.xdot(x, u, &mut xd);
        let mut theta = [0.0; MAX_L];
        self.basis.theta(x, &xd[..plant.n], &mut theta[..l]);
        let theta = &theta[..l];
        let tt: f64 = theta.iter().map(|t| t * t).sum();
        let norm = match self.law {
            CriticLaw::Nested => 1.0 / ((1.0 + tt) * (1.0 + tt)),
            _ => 1.0,
        };
        let cost = plant.running_cost(x, &u[..plant.m.min(MAX_M)]);
        let steps = (duration_s / self.gains.dt_s).ceil().max(1.0) as usize;
        let h = duration_s / steps as f64;
        let mut w = [0.0; MAX_L];
        w[..l].copy_from_slice(&self.w);
        let mut eps_m = self.eps_m;
        for _ in 0..steps {
            let wt: f64 = w[..l].iter().zip(theta).map(|(a, b)| a * b).sum();
            let e_c = cost + wt;
            let sgn = if e_c > 0.0 {
                1.0
            } else if e_c < 0.0 {
                -1.0
            } else {
                0.0
            };
            let gain = -self.gains.l_c * (e_c - eps_m + self.gains.gamma * sgn) * norm;
            let mut dw = [0.0; MAX_L];
            for (d, tp) in dw[..l].iter_mut().zip(theta) {
                *d = gain * tp;
            }
            if let Some(e) = &self.extrapolation {
                e.add_descent(plant, &self.basis, &w[..l], &mut dw[..l]);
            }
            for (wp, d) in w[..l].iter_mut().zip(&dw[..l]) {
                *wp += h * d;
            }
            eps_m += -h * self.gains.l_eps * wt;
        }
        Some(Learned { w, eps_m })
    }

    /// Take a result of [`Critic::learned`] (computed from the current weights): the new
    /// weights, or — if they diverged — freeze at the last good ones and return false.
    pub fn commit(&mut self, r: Option<Learned>) -> bool {
        let Some(r) = r else {
            return !self.diverged;
        };
        let l = self.basis.len();
        let wn = r.w[..l].iter().map(|v| v * v).sum::<f64>().sqrt();
        if !wn.is_finite() || wn > EXPLODE_NORM || !r.eps_m.is_finite() {
            self.diverged = true;
            return false;
        }
        self.w.copy_from_slice(&r.w[..l]);
        self.eps_m = r.eps_m;
        self.updates += 1;
        true
    }
}
