//! When to sample next: periodic, the paper's self-triggering rule (eq. 35), event-triggered
//! monitoring and the model-predictive self-trigger. All intervals are whole integration
//! steps, so every sampling instant lies on the simulator's grid.

use serde::{Deserialize, Serialize};

use crate::basis::Basis;
use crate::linalg::vnorm;
use crate::plant::{Plant, MAX_M, MAX_N};

crate::names::named_enum! {
    /// Which rule picks t_{k+1}.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
    #[serde(rename_all = "lowercase")]
    pub enum TriggerKind ("trigger") {
        /// Every `period_s`.
        Periodic = "periodic",
        /// Eq. 35 with the constants of [`PaperConstants`].
        Paper = "paper",
        /// The sensor checks ‖x − x_k‖ > σ‖x‖ + ε every `event_check_s` and transmits.
        Event = "event",
        /// The controller integrates the model from x_k under u_k to the first violation.
        Predictive = "predictive",
    }
}

/// The constants of eq. 35 and how they were obtained.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PaperConstants {
    /// ‖f(x)‖ ≤ D_f ‖x‖ on Ω.
    pub d_f: f64,
    /// ‖g(x)‖_F ≤ D_g on Ω.
    pub d_g: f64,
    /// Lipschitz constant of û on Ω.
    pub d_u: f64,
    /// λ_max(M), M = (D_g D_u² + ½‖2R − D_g I‖_F²) I.
    pub lambda_max_m: f64,
    /// ρ(x)/xᵀx = (2D_f² + D_g² D_u²) λ_max(M).
    pub rho_coef: f64,
    /// Diagonal of N.
    pub n_diag: Vec<f64>,
}

impl PaperConstants {
    /// The states the estimate visits in the box [−half, half]: a grid of 41 points a side
    /// for n ≤ 2, else 20 000 deterministic random states.
    pub fn states(n: usize, half: &[f64]) -> Vec<Vec<f64>> {
        if n <= 2 {
            let k = 41;
            let axis = |h: f64, i: usize| -h + 2.0 * h * i as f64 / (k - 1) as f64;
            if n == 1 {
                (0..k).map(|i| vec![axis(half[0], i)]).collect()
            } else {
                (0..k * k)
                    .map(|i| vec![axis(half[0], i / k), axis(half[1], i % k)])
                    .collect()
            }
        } else {
            crate::rng::SplitMix64::new(0x6b61_6972_6f73).box_states(half, 20_000)
        }
    }

    /// Estimate D_f, D_g, D_u over the box Ω = [−half, half] (at [`PaperConstants::states`])
    /// and calibrate N so that c(x) = xᵀNx/ρ(x) equals `band[i]` along the i-th axis
    /// (docs/method.md, "Calibrating N").
    pub fn estimate(plant: &Plant, basis: &Basis, w: &[f64], half: &[f64], band: &[f64]) -> PaperConstants {
        let n = plant.n;
        let states = PaperConstants::states(n, half);
        let (mut d_f, mut d_g, mut d_u) = (0.0f64, 0.0f64, 0.0f64);
        let mut fx = [0.0; MAX_N];
        let mut g = [0.0; MAX_N * MAX_M];
        let (mut up, mut um) = ([0.0; MAX_M], [0.0; MAX_M]);
        for x in &states {
            let nx = vnorm(x);
            plant.f(x, &mut fx);
            if nx > 1e-9 {
                d_f = d_f.max(vnorm(&fx[..n]) / nx);
            }
            plant.g(x, &mut g);
            d_g = d_g.max(vnorm(&g[..n * plant.m]));
            // ‖∂û/∂x‖₂ by central differences.
            let mut jac = nalgebra::DMatrix::<f64>::zeros(plant.m, n);
            let mut xp = x.clone();
            for j in 0..n {
                let h = 1e-6;
                xp[j] = x[j] + h;
                basis.control(plant, w, &xp, &mut up);
                xp[j] = x[j] - h;
                basis.control(plant, w, &xp, &mut um);
                xp[j] = x[j];
                for i in 0..plant.m {
                    jac[(i, j)] = (up[i] - um[i]) / (2.0 * h);
                }
            }
            d_u = d_u.max(crate::linalg::norm2(&jac));
        }
        let eye = nalgebra::DMatrix::<f64>::identity(plant.m, plant.m);
        let two_r = &plant.r * 2.0 - eye * d_g;
        let lambda_max_m = d_g * d_u * d_u + 0.5 * two_r.norm_squared();
        let rho_coef = (2.0 * d_f * d_f + d_g * d_g * d_u * d_u) * lambda_max_m;
        PaperConstants {
            d_f,
            d_g,
            d_u,
            lambda_max_m,
            rho_coef,
            n_diag: band.iter().map(|c| c * rho_coef).collect(),
        }
    }

    /// c(x) = xᵀNx / ρ(x).
    pub fn c(&self, x: &[f64]) -> f64 {
        let xx: f64 = x.iter().map(|v| v * v).sum();
        if xx == 0.0 || self.rho_coef == 0.0 {
            return self.n_diag.iter().cloned().fold(0.0, f64::max) / self.rho_coef.max(f64::MIN_POSITIVE);
        }
        let xnx: f64 = x.iter().zip(&self.n_diag).map(|(v, n)| n * v * v).sum();
        xnx / (self.rho_coef * xx)
    }
}

/// Everything a trigger needs; plain data, the same in every process.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TriggerConfig {
    /// The rule.
    pub kind: TriggerKind,
    /// Periodic period, s (default 0.05 = the paper's h).
    pub period_s: f64,
    /// δ ∈ (0, 1] of eq. 35.
    pub delta: f64,
    /// λ > 0 of eq. 35.
    pub lambda: f64,
    /// Round eq. 35's intervals to the nearest multiple of `period_s` (≥ one), as the paper did.
    pub grid: bool,
    /// Relative threshold σ of event/predictive.
    pub sigma: f64,
    /// Absolute dead band ε of event/predictive.
    pub epsilon: f64,
    /// Longest interval (heartbeat) of event/predictive, s.
    pub max_interval_s: f64,
    /// Shortest interval of predictive, s (default one integration step).
    pub min_interval_s: f64,
    /// How often the event-triggered sensor checks the state, s (default 1 ms).
    pub event_check_s: f64,
    /// Integration step of the model, s (1 ms).
    pub dt_s: f64,
}

/// The mixed threshold of event/predictive: true when ‖x − x_k‖ > σ‖x‖ + ε.
#[inline]
pub fn threshold_violated(sigma: f64, epsilon: f64, x: &[f64], x_k: &[f64]) -> bool {
    let mut e2 = 0.0;
    let mut x2 = 0.0;
    for (a, b) in x.iter().zip(x_k) {
        e2 += (a - b) * (a - b);
        x2 += a * a;
    }
    e2.sqrt() > sigma * x2.sqrt() + epsilon
}

/// The check an event-triggered sensor runs on its own: every `every_steps` integration steps
/// it reads x and transmits when ‖x − x_k‖ > σ‖x‖ + ε. Only the `event` rule has one; the
/// scheduled rules leave the sensor asleep between the instants the controller names.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorCheck {
    /// Steps between two looks at the plant.
    pub every_steps: u64,
    /// Relative threshold σ.
    pub sigma: f64,
    /// Absolute dead band ε.
    pub epsilon: f64,
}

impl SensorCheck {
    /// Whether x has left the band around the last transmitted x_k.
    #[inline]
    pub fn violated(&self, x: &[f64], x_k: &[f64]) -> bool {
        threshold_violated(self.sigma, self.epsilon, x, x_k)
    }
}

impl TriggerConfig {
    /// The sensor-side check of this rule, if it has one (`event`): see [`SensorCheck`].
    pub fn sensor_check(&self) -> Option<SensorCheck> {
        (self.kind == TriggerKind::Event).then(|| SensorCheck {
            every_steps: steps(self.event_check_s, self.dt_s),
            sigma: self.sigma,
            epsilon: self.epsilon,
        })
    }

    /// Whether every t_{k+1} is fixed when u_k goes out (all rules but `event`, whose sensor
    /// may transmit earlier than the heartbeat).
    pub fn schedule_known(&self) -> bool {
        self.sensor_check().is_none()
    }
}

/// A trigger ready to run: config, constants, scratch space.
#[derive(Debug, Clone)]
pub struct Trigger {
    /// Its configuration.
    pub config: TriggerConfig,
    /// Eq. 35's constants (estimated for every trigger so they can be printed).
    pub constants: PaperConstants,
}

fn steps(interval_s: f64, dt_s: f64) -> u64 {
    ((interval_s / dt_s).round() as u64).max(1)
}

impl Trigger {
    /// Eq. 36: Δ_k = (1/λ) ln(λ δ xᵀNx/ρ(x) + 1), s (before rounding).
    pub fn paper_interval_s(&self, x: &[f64]) -> f64 {
        let c = &self.config;
        (c.lambda * c.delta * self.constants.c(x)).ln_1p() / c.lambda
    }

    /// The band [Δ_lo, Δ_hi] eq. 35 can produce (after rounding), s: c(x) is extreme along
    /// the axes of the diagonal N.
    pub fn paper_band_s(&self) -> (f64, f64) {
        let k = &self.constants;
        let lo = k.n_diag.iter().cloned().fold(f64::INFINITY, f64::min);
        let hi = k.n_diag.iter().cloned().fold(0.0, f64::max);
        let axis = |nd: f64| {
            let mut x = vec![0.0; k.n_diag.len()];
            let i = k.n_diag.iter().position(|&v| v == nd).unwrap_or(0);
            x[i] = 1.0;
            self.round_paper(self.paper_interval_s(&x)) as f64 * self.config.dt_s
        };
        (axis(lo), axis(hi))
    }

    fn round_paper(&self, d: f64) -> u64 {
        let c = &self.config;
        if !d.is_finite() {
            return steps(c.period_s, c.dt_s);
        }
        if c.grid {
            ((d / c.period_s).round() as u64).max(1) * steps(c.period_s, c.dt_s)
        } else {
            steps(d, c.dt_s)
        }
    }

    /// The next interval in integration steps, decided at the sample (x_k, u_k).
    /// `event` returns its heartbeat: the sensor itself may transmit earlier.
    pub fn next_interval_steps(&self, plant: &Plant, x_k: &[f64], u_k: &[f64]) -> u64 {
        let c = &self.config;
        match c.kind {
            TriggerKind::Periodic => steps(c.period_s, c.dt_s),
            TriggerKind::Paper => self.round_paper(self.paper_interval_s(x_k)),
            TriggerKind::Event => steps(c.max_interval_s, c.dt_s),
            TriggerKind::Predictive => self.predict_steps(plant, x_k, u_k),
        }
    }

    /// Integrate the model from x_k under u_k (RK4, dt) to the first step at which the
    /// threshold fails, clamped to [min_interval, max_interval].
    fn predict_steps(&self, plant: &Plant, x_k: &[f64], u_k: &[f64]) -> u64 {
        let c = &self.config;
        let lo = steps(c.min_interval_s, c.dt_s);
        let hi = steps(c.max_interval_s, c.dt_s).max(lo);
        let n = plant.n;
        let mut x = [0.0; MAX_N];
        x[..n].copy_from_slice(&x_k[..n]);
        let mut s = crate::integrate::Rk4Scratch::default();
        for k in 1..=hi {
            crate::integrate::rk4_step(plant, &mut x[..n], u_k, c.dt_s, &mut s);
            if !x[..n].iter().all(|v| v.is_finite()) {
                return k.max(lo);
            }
            if threshold_violated(c.sigma, c.epsilon, &x[..n], &x_k[..n]) {
                return k.max(lo);
            }
        }
        hi
    }
}
