//! A run's configuration (what the CLI flags say) and its resolution into a ready
//! controller: defaults from the plant preset, validation, PI training, trigger constants.

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::basis::Basis;
use crate::controller::Controller;
use crate::critic::{Critic, CriticGains, CriticLaw};
use crate::error::{shown, ConfigError};
use crate::extrapolate::{Extrapolation, DEFAULT_POINTS, EXTRAPOLATION_GAIN};
use crate::plant::{Plant, PlantDefaults, MAX_STATE};
use crate::sim::SimOptions;
use crate::train::{policy_iteration, training_states, InitPolicy, TrainOptions, TrainReport};
use crate::trigger::{noise_bands, PaperConstants, Trigger, TriggerConfig, TriggerKind};
pub use crate::world::WORLD_EXTERNAL;
use crate::world::{check_pushes, Noise, Push, World};

/// Everything `kairos sim` (and every loop process) is configured by. `None` means: the
/// plant's default (for presets, the paper's own value).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// Preset name or plant-file path.
    pub plant: String,
    /// Trigger (default: `paper` for presets, `predictive` for plant files).
    pub trigger: Option<TriggerKind>,
    /// δ of eq. 35 (preset default: 0.7).
    pub delta: Option<f64>,
    /// λ of eq. 35 (pendulum 0.1, crane 0.4).
    pub lambda: Option<f64>,
    /// Periodic period and grid step, s (default 0.05).
    pub period_s: Option<f64>,
    /// σ of the threshold rules (presets: 0.4; plant files: chosen, as `sigma_auto`).
    pub sigma: Option<f64>,
    /// `--sigma auto`: choose σ by simulation on the model (crate::choose).
    #[serde(default)]
    pub sigma_auto: bool,
    /// What `--sigma auto` allows: its run's cost at most this × periodic's (default 1.05).
    #[serde(default)]
    pub cost_budget: Option<f64>,
    /// ε of event/predictive (default 1e-3).
    pub epsilon: f64,
    /// Heartbeat Δ_max of event/predictive, s (default 2).
    pub max_interval_s: f64,
    /// Δ_min of predictive, s (default: one integration step).
    pub min_interval_s: Option<f64>,
    /// Check period of the event-triggered sensor, s (default 1 ms).
    pub event_check_s: f64,
    /// Critic law (default: nested for presets, pi for plant files).
    pub critic: Option<CriticLaw>,
    /// Run length, s (pendulum 50, crane 40).
    pub t_end_s: Option<f64>,
    /// Round eq. 35 intervals to the period (default on, as the paper did).
    pub grid: bool,
    /// Integration step, s (default 1 ms).
    pub dt_s: f64,
    /// Input saturation |u_i| ≤ u_max (default none).
    pub u_max: Option<f64>,
    /// Use the paper's 9-term crane basis.
    pub paper_basis: bool,
    /// Half-width of the box Ω for training and constants (default: |x0|).
    pub region: Option<f64>,
    /// Training states (default 1000).
    pub states: usize,
    /// Initial policy of `pi`.
    pub init: InitPolicy,
    /// The world: the plant the actuator integrates (default: `plant`, the model).
    pub world: Option<String>,
    /// Measurement noise σ_n per state component (default 0).
    pub noise: f64,
    /// Seed of the noise.
    pub seed: u64,
    /// Pushes the world receives.
    pub pushes: Vec<Push>,
    /// Guard period of `guarded`, s (default 0.05).
    pub guard_period_s: f64,
    /// Bellman-error extrapolation over points of Ω for the online model-based laws.
    pub extrapolate: bool,
    /// Where online `irl` takes B from (core/src/irl.rs `InputMap`; None: the default).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub irl_b: Option<crate::irl::InputMap>,
    /// The world's initial state (default: the plant's x0). Boxes and constants stay the
    /// plant's: a loop started elsewhere runs the same controller.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub x0: Option<Vec<f64>>,
    /// The run is `kairos train`: irl learns offline from the policy of `--init`, so W0 need
    /// not be admissible (an online run's must: `check_admissible`).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub offline: bool,
    /// `relative`, `petc`, `dynamic` in their self-triggered form (`--predict`).
    #[serde(default)]
    pub predict: bool,
    /// `petc`'s check period h, s (default: the period).
    #[serde(default)]
    pub check_period_s: Option<f64>,
    /// β of `dynamic`, 1/s (default 1).
    #[serde(default = "one")]
    pub beta: f64,
    /// θ of `dynamic` (default 1).
    #[serde(default = "one")]
    pub theta: f64,
    /// A `--gain` file (`k = [[…]]`, m × n) for `--critic gain` (default: the plant file's
    /// `[gain] k`, else the CARE's gain).
    #[serde(default)]
    pub gain: Option<String>,
}

fn one() -> f64 {
    1.0
}

/// σ of a preset's threshold rules.
pub const DEFAULT_SIGMA: f64 = 0.4;
/// The default `--cost-budget` of `--sigma auto`.
pub const DEFAULT_COST_BUDGET: f64 = 1.05;

/// The default `--seed`.
pub const DEFAULT_SEED: u64 = 1;

impl RunConfig {
    /// `--world external`: the plant lives in a world process (docs/world.md).
    pub fn world_is_external(&self) -> bool {
        self.world.as_deref() == Some(WORLD_EXTERNAL)
    }

    /// Commands that integrate the world themselves (sim, sweep, robust, train, fleet) refuse
    /// `--world external`, naming `what` they are.
    pub fn refuse_external_world(&self, what: &str) -> Result<(), ConfigError> {
        match self.world_is_external() {
            true => Err(ConfigError::invalid(
                "--world",
                format!(
                    "external: {what} integrates its world itself; a world process serves a loop of processes (kairos demo, or kairos actuator with the world started by hand)"
                ),
            )),
            false => Ok(()),
        }
    }

    /// The periodic baseline of this run: the same run at `--trigger periodic`, with no rule's
    /// self-triggered form and no σ to choose.
    pub fn periodic_baseline(&self) -> RunConfig {
        let mut c = self.clone();
        c.trigger = Some(TriggerKind::Periodic);
        c.predict = false;
        c.sigma_auto = false;
        c.cost_budget = None;
        c
    }

    /// The defaults for a plant.
    pub fn new(plant: impl Into<String>) -> RunConfig {
        RunConfig {
            plant: plant.into(),
            trigger: None,
            delta: None,
            lambda: None,
            period_s: None,
            sigma: None,
            sigma_auto: false,
            cost_budget: None,
            epsilon: 1e-3,
            max_interval_s: 2.0,
            min_interval_s: None,
            event_check_s: DEFAULT_EVENT_CHECK_S,
            critic: None,
            t_end_s: None,
            grid: true,
            dt_s: 1e-3,
            u_max: None,
            paper_basis: false,
            region: None,
            states: 1000,
            init: InitPolicy::Auto,
            world: None,
            noise: 0.0,
            seed: DEFAULT_SEED,
            pushes: Vec::new(),
            guard_period_s: DEFAULT_GUARD_PERIOD_S,
            extrapolate: false,
            irl_b: None,
            x0: None,
            offline: false,
            predict: false,
            check_period_s: None,
            beta: 1.0,
            theta: 1.0,
            gain: None,
        }
    }
}

/// A resolved run: the plant, the controller and how to simulate it.
#[derive(Debug, Clone)]
pub struct Setup {
    /// The plant (model and, in the loop, the simulated physical plant).
    pub plant: Arc<Plant>,
    /// The controller, at W0 (or the PI weights).
    pub controller: Controller,
    /// Simulation length and step.
    pub sim: SimOptions,
    /// The resolved trigger configuration.
    pub trigger: TriggerConfig,
    /// The critic law.
    pub critic: CriticLaw,
    /// The basis.
    pub basis: Basis,
    /// The policy iteration result when the critic is `pi`.
    pub train: Option<TrainReport>,
    /// The box Ω used for training and constants.
    pub region: Vec<f64>,
    /// Input saturation, applied by the controller and again by the actuator.
    pub u_max: Option<f64>,
    /// The world the actuator (and the simulator's physical side) integrates, the sensor's
    /// noise and the pushes: the model itself, read exactly, unless `--world`, `--noise`,
    /// `--push` say otherwise (the cost is the model's Q and R on the world's trajectory).
    pub world: World,
    /// What `--sigma auto` (a plant file's default) chose, and why.
    pub sigma_choice: Option<crate::choose::SigmaChoice>,
    /// Why a plant file's σ was not chosen, when the choice could not be made.
    pub sigma_note: Option<String>,
    /// The default training box did not train and a smaller one did: which, and why.
    pub region_note: Option<String>,
}

/// Most integration steps in a run, and in any one interval (`--t-end`, `--period`,
/// `--max-interval`, … divided by `--dt`).
pub const MAX_STEPS: f64 = 1e9;

/// Most training states accepted (`--states`): policy iteration holds a states × basis-terms
/// matrix and its SVD (about 0.9 GB at the bound for n = 8).
pub const MAX_STATES: usize = 1_000_000;

fn check(field: &str, v: f64, ok: bool, want: &str) -> Result<f64, ConfigError> {
    if v.is_finite() && ok {
        Ok(v)
    } else {
        Err(ConfigError::invalid(field, format!("must be {want}, got {}", shown(v))))
    }
}

/// The scalar settings of a run, validated, with the plant's defaults filled in.
struct Numbers {
    dt: f64,
    delta: f64,
    lambda: f64,
    period: f64,
    min_interval: f64,
    t_end: f64,
    event_check: f64,
    guard_period: f64,
    check_period: f64,
    sigma: f64,
}

/// The default `--event-check`, s (or --dt when that is coarser).
pub const DEFAULT_EVENT_CHECK_S: f64 = 1e-3;
/// The default `--guard-period`, s (or --dt when that is coarser).
pub const DEFAULT_GUARD_PERIOD_S: f64 = 0.05;

/// Every interval is counted in whole steps of --dt (u64): bound them so that no count
/// saturates and t_k + Δ_k never overflows (docs/method.md, "Input bounds").
fn check_steps(dt: f64, durations: &[(&str, f64)]) -> Result<(), ConfigError> {
    for &(field, v) in durations {
        if v / dt > MAX_STEPS {
            return Err(ConfigError::invalid(
                field,
                format!(
                    "must be at most {MAX_STEPS:e} integration steps of --dt = {} s, got {} s",
                    shown(dt),
                    shown(v)
                ),
            ));
        }
    }
    Ok(())
}

impl Numbers {
    fn resolve(cfg: &RunConfig, d: &PlantDefaults) -> Result<Numbers, ConfigError> {
        let dt = check("--dt", cfg.dt_s, cfg.dt_s > 0.0 && cfg.dt_s <= 0.1, "in (0, 0.1] s")?;
        let delta = cfg.delta.unwrap_or(d.delta);
        check("--delta", delta, delta > 0.0 && delta <= 1.0, "in (0, 1]")?;
        let lambda = cfg.lambda.unwrap_or(d.lambda);
        check("--lambda", lambda, lambda > 0.0, "> 0")?;
        // As the event check's default, the plant's default period follows a coarser --dt (train has
        // no --period to name).
        let period = cfg.period_s.unwrap_or(d.period_s.max(dt));
        check("--period", period, period >= dt, "≥ the integration step --dt")?;
        let sigma = cfg.sigma.unwrap_or(DEFAULT_SIGMA);
        check("--sigma", sigma, sigma >= 0.0, "≥ 0")?;
        check("--epsilon", cfg.epsilon, cfg.epsilon >= 0.0, "≥ 0")?;
        if let Some(b) = cfg.cost_budget {
            check("--cost-budget", b, b > 0.0, "a finite number > 0")?;
        }
        if sigma == 0.0 && cfg.epsilon == 0.0 {
            return Err(ConfigError::invalid(
                "--epsilon",
                "σ = ε = 0 would sample at every step; give σ > 0 or ε > 0",
            ));
        }
        check("--max-interval", cfg.max_interval_s, cfg.max_interval_s >= dt, "≥ --dt")?;
        let min_interval = cfg.min_interval_s.unwrap_or(dt);
        check(
            "--min-interval",
            min_interval,
            min_interval >= dt && min_interval <= cfg.max_interval_s,
            "in [--dt, --max-interval]",
        )?;
        // The defaults (1 ms, 50 ms) follow a coarser --dt; a value given is checked as given.
        let defaulted = |v: f64, default: f64| if v == default { v.max(dt) } else { v };
        let event_check = defaulted(cfg.event_check_s, DEFAULT_EVENT_CHECK_S);
        let guard_period = defaulted(cfg.guard_period_s, DEFAULT_GUARD_PERIOD_S);
        check("--event-check", event_check, event_check >= dt, "≥ --dt")?;
        check("--guard-period", guard_period, guard_period >= dt, "≥ --dt")?;
        check(
            "--noise",
            cfg.noise,
            (0.0..=MAX_STATE).contains(&cfg.noise),
            "in [0, 1e6]",
        )?;
        let t_end = cfg.t_end_s.unwrap_or(d.t_end_s);
        // At least one integration step: a shorter run has no sample to report.
        check("--t-end", t_end, t_end >= dt && t_end <= 1e6, "in [--dt, 1e6] s")?;
        if let Some(u) = cfg.u_max {
            check("--u-max", u, u > 0.0, "> 0")?;
        }
        if let Some(r) = cfg.region {
            check("--region", r, r > 0.0 && r <= MAX_STATE, "in (0, 1e6]")?;
        }
        let check_period = cfg.check_period_s.unwrap_or(period);
        check("--check-period", check_period, check_period >= dt, "≥ --dt")?;
        check("--beta", cfg.beta, cfg.beta > 0.0, "> 0")?;
        check("--theta", cfg.theta, cfg.theta > 0.0, "> 0")?;
        check_steps(
            dt,
            &[
                ("--t-end", t_end),
                ("--period", period),
                ("--max-interval", cfg.max_interval_s),
                ("--min-interval", min_interval),
                ("--event-check", event_check),
                ("--guard-period", guard_period),
                ("--check-period", check_period),
            ],
        )?;
        Ok(Numbers {
            dt,
            delta,
            lambda,
            period,
            min_interval,
            t_end,
            event_check,
            guard_period,
            check_period,
            sigma,
        })
    }
}

/// Whether `a` is a whole multiple of `b` (to a relative 1e-9).
fn multiple_of(a: f64, b: f64) -> bool {
    let k = (a / b).round();
    k >= 1.0 && (a - k * b).abs() <= 1e-9 * a.abs().max(b)
}

/// The literature rules' own settings: `--predict` only with them, `petc`'s h on the
/// integration grid and its heartbeat a whole number of checks, its Q 2n × 2n.
fn check_rule(cfg: &RunConfig, num: &Numbers, kind: TriggerKind) -> Result<(), ConfigError> {
    if cfg.predict && !crate::trigger::RULES.contains(&kind) {
        return Err(ConfigError::invalid(
            "--predict",
            format!(
                "gives the self-triggered form of relative, petc and dynamic, not of --trigger {}",
                kind.name()
            ),
        ));
    }
    if matches!(kind, TriggerKind::Relative | TriggerKind::Dynamic) && num.sigma == 0.0 {
        return Err(ConfigError::invalid(
            "--sigma",
            format!(
                "must be > 0 for --trigger {} (σ = 0 transmits at every check)",
                kind.name()
            ),
        ));
    }
    if kind != TriggerKind::Petc {
        return Ok(());
    }
    if !multiple_of(num.check_period, num.dt) {
        return Err(ConfigError::invalid(
            "--check-period",
            format!(
                "must be a whole multiple of --dt = {} s (petc checks on the integration grid), got {} s",
                shown(num.dt),
                shown(num.check_period)
            ),
        ));
    }
    if !multiple_of(cfg.max_interval_s, num.check_period) {
        return Err(ConfigError::invalid(
            "--max-interval",
            format!(
                "must be a whole multiple of --check-period = {} s for petc (its heartbeat is a check), got {} s",
                shown(num.check_period),
                shown(cfg.max_interval_s)
            ),
        ));
    }
    Ok(())
}

impl Numbers {
    /// The trigger configuration of `cfg` with these numbers, for n states.
    fn trigger(&self, cfg: &RunConfig, kind: TriggerKind, n: usize) -> TriggerConfig {
        let (noise_band, sensor_noise_band) = noise_bands(cfg.noise, n);
        TriggerConfig {
            kind,
            period_s: self.period,
            delta: self.delta,
            lambda: self.lambda,
            grid: cfg.grid,
            sigma: self.sigma,
            epsilon: cfg.epsilon,
            max_interval_s: cfg.max_interval_s,
            min_interval_s: self.min_interval,
            event_check_s: self.event_check,
            dt_s: self.dt,
            guard_period_s: self.guard_period,
            noise_band,
            sensor_noise_band,
            predict: cfg.predict,
            check_period_s: self.check_period,
            q: None,
            beta: cfg.beta,
            theta: cfg.theta,
        }
    }
}

/// The critic's basis, and a `--states` that can determine it.
fn basis_of(cfg: &RunConfig, plant: &Plant) -> Result<Basis, ConfigError> {
    let basis = if cfg.paper_basis || plant.defaults.paper_basis {
        if !matches!(plant.dynamics, crate::plant::Model::Crane(_)) {
            return Err(ConfigError::invalid(
                "--basis",
                "the paper basis exists only for the crane",
            ));
        }
        Basis::paper_crane()
    } else {
        Basis::quadratic(plant.n)
    };
    if cfg.states < basis.len() {
        return Err(ConfigError::invalid(
            "--states",
            format!(
                "needs at least {} states (basis terms), got {}",
                basis.len(),
                cfg.states
            ),
        ));
    }
    if cfg.states > MAX_STATES {
        return Err(ConfigError::invalid(
            "--states",
            format!(
                "must be ≤ {MAX_STATES} (policy iteration holds a states × basis-terms matrix), got {}",
                cfg.states
            ),
        ));
    }
    Ok(basis)
}

/// Policy iteration for `pi` (None for the other laws), refused when it ends on a value
/// function that is not positive definite.
fn train(
    cfg: &RunConfig,
    plant: &Plant,
    basis: &Basis,
    region: &[f64],
    w0: &[f64],
) -> Result<TrainReport, ConfigError> {
    let opts = TrainOptions {
        half: region.to_vec(),
        states: cfg.states,
        max_iterations: 50,
        tolerance: 1e-9,
        seed: 1,
        init: cfg.init,
        w0: w0.to_vec(),
    };
    plant.check_at(
        &training_states(&opts),
        &format!("a training state in Ω = ±{:.3e} (--region)", region[0]),
    )?;
    let t = policy_iteration(plant, basis, &opts).map_err(|e| {
        let s = e.to_string();
        match s.split_once(": ") {
            Some((field, rest)) if field.starts_with("--") => ConfigError::invalid(field, rest),
            _ => ConfigError::invalid("--critic pi", s),
        }
    })?;
    if !t.positive_definite && cfg.init != InitPolicy::W0 {
        return Err(ConfigError::invalid(
            "--region",
            format!(
                "policy iteration over {} ended on a value function that is not positive definite \
                 (the basis cannot represent V* there, HJB residual {:.2e}); use a smaller --region",
                show_box(region),
                t.hjb_residual
            ),
        ));
    }
    Ok(t)
}

/// A training box: ±0.050 when all its half-widths are one, else ±[0.050, 0.200, …].
fn show_box(r: &[f64]) -> String {
    match r.iter().all(|v| *v == r[0]) {
        true => format!("±{:.3}", r[0]),
        false => format!(
            "±[{}]",
            r.iter().map(|v| format!("{v:.3}")).collect::<Vec<_>>().join(", ")
        ),
    }
}

/// How many times the default training box is halved before giving up.
const SHRINKS: u32 = 5;

/// `pi` over the default box Ω (no `--region`): where the basis cannot represent V* over it,
/// the largest of Ω/2, Ω/4, … Ω/2⁵ where policy iteration ends positive definite, with a
/// note saying so; the error of the last names the whole box and the region to give.
fn train_shrinking(
    cfg: &RunConfig,
    plant: &Plant,
    basis: &Basis,
    region: &[f64],
    w0: &[f64],
) -> Result<(TrainReport, Vec<f64>, Option<String>), ConfigError> {
    let first = match train(cfg, plant, basis, region, w0) {
        Ok(t) => return Ok((t, region.to_vec(), None)),
        Err(e) if e.to_string().contains("not positive definite") => e,
        Err(e) => return Err(e),
    };
    let show = show_box;
    for k in 1..=SHRINKS {
        let smaller: Vec<f64> = region.iter().map(|v| v / f64::from(1u32 << k)).collect();
        if let Ok(t) = train(cfg, plant, basis, &smaller, w0) {
            let note = format!(
                "policy iteration over the default box {} ended on a value function that is not positive definite; trained over {} (--region sets it)",
                show(region),
                show(&smaller)
            );
            return Ok((t, smaller, Some(note)));
        }
    }
    let _ = first;
    Err(ConfigError::invalid(
        "--region",
        format!(
            "policy iteration over the default box {} and over it halved {SHRINKS} times ended on a value function that is not positive definite (the basis cannot represent V* there); give a --region, or --critic gain",
            show(region)
        ),
    ))
}

impl Setup {
    /// Resolve and validate a configuration.
    pub fn build(cfg: &RunConfig) -> Result<Setup, ConfigError> {
        let plant = Plant::load(&cfg.plant)?;
        Setup::build_with(cfg, plant)
    }

    /// Resolve a configuration against an already loaded plant; σ chosen by simulation when
    /// `--sigma auto` says so, or by default for a plant file whose rule has one (crate::choose).
    pub fn build_with(cfg: &RunConfig, plant: Plant) -> Result<Setup, ConfigError> {
        let preset = plant.preset;
        let setup = Setup::resolve(cfg, plant)?;
        let has = crate::choose::has_sigma(&setup);
        if cfg.sigma_auto && !has {
            return Err(ConfigError::invalid(
                "--sigma",
                format!(
                    "auto chooses the σ of a threshold rule; --trigger {} has none{}",
                    setup.trigger.kind.name(),
                    if setup.trigger.kind == TriggerKind::Petc {
                        " (the plant file's [trigger] q is its condition)"
                    } else {
                        ""
                    }
                ),
            ));
        }
        if !(cfg.sigma_auto || (cfg.sigma.is_none() && !preset && has)) {
            if cfg.cost_budget.is_some() {
                return Err(ConfigError::invalid(
                    "--cost-budget",
                    "is what --sigma auto allows (a plant file's default); here σ is not chosen (give --sigma auto, or leave --sigma out on a plant file)",
                ));
            }
            return Ok(setup);
        }
        match crate::choose::choose_sigma(&setup, cfg.cost_budget.unwrap_or(DEFAULT_COST_BUDGET)) {
            Ok(choice) => {
                let mut chosen = setup.with_sigma(choice.sigma);
                chosen.sigma_choice = Some(choice);
                Ok(chosen)
            }
            // Asked for, a choice that cannot be made is refused; by default the run keeps
            // σ = 0.4 and says why (a van der Pol whose periodic baseline is not ok).
            Err(e) if cfg.sigma_auto => Err(e),
            Err(e) => {
                let mut kept = setup;
                kept.sigma_note = Some(format!("σ = {DEFAULT_SIGMA} (not chosen: {e})"));
                Ok(kept)
            }
        }
    }

    /// The same setup with its trigger configuration changed by `f` (the controller at its
    /// start, rebuilt around the new configuration; the constants kept).
    pub fn with_trigger(&self, f: impl FnOnce(&mut TriggerConfig)) -> Setup {
        let mut s = self.clone();
        f(&mut s.trigger);
        let trigger = Trigger {
            config: s.trigger.clone(),
            constants: self.controller.trigger().constants.clone(),
            eta: 0.0,
        };
        s.controller = Controller::new(Arc::clone(&s.plant), self.controller.critic().clone(), trigger, s.u_max)
            .with_end(s.sim.t_end_s);
        s
    }

    /// The same setup at threshold σ (`petc`'s default Q follows it).
    pub fn with_sigma(&self, sigma: f64) -> Setup {
        let n = self.plant.n;
        let own_q = self.plant.defaults.trigger_q.is_some();
        self.with_trigger(|t| {
            t.sigma = sigma;
            if t.kind == TriggerKind::Petc && !own_q {
                t.q = Some(crate::rule::relative_q(n, sigma));
            }
        })
    }

    fn resolve(cfg: &RunConfig, plant: Plant) -> Result<Setup, ConfigError> {
        let d = plant.defaults.clone();
        let num = Numbers::resolve(cfg, &d)?;
        let world = world_of(cfg, &plant)?;
        check_x0(cfg.x0.as_deref(), world.as_ref().unwrap_or(&plant))?;
        check_pushes(&cfg.pushes, plant.n, num.t_end, num.dt)?;
        let basis = basis_of(cfg, &plant)?;
        let w0 = if basis.len() == d.w0.len() {
            d.w0.clone()
        } else {
            // The crane's full-basis W0 with x3² dropped gives the paper's 9-term W0.
            basis.embed(&Basis::quadratic(plant.n), &d.w0)
        };
        let (law, kind) = law_and_trigger(cfg, &plant)?;
        check_rule(cfg, &num, kind)?;
        let gain = match law {
            CriticLaw::Gain => Some(gain_of(cfg, &plant)?),
            _ => None,
        };
        let given = cfg.region.or(d.train_region);
        let mut region = match given {
            Some(r) => vec![r; plant.n],
            None => plant.default_region(),
        };
        // D_f, D_g, D_u are estimated over the box spanned by |x0| (docs/method.md,
        // "Input bounds"): f and g must be defined at every state the estimate visits.
        let x0_box = plant.default_region();
        plant.check_at(
            &PaperConstants::states(plant.n, &x0_box),
            "a state of the box spanned by |x0| (where D_f, D_g, D_u are estimated)",
        )?;
        let mut region_note = None;
        let train = match (law, given) {
            (CriticLaw::Pi, Some(_)) => Some(train(cfg, &plant, &basis, &region, &w0)?),
            (CriticLaw::Pi, None) => {
                let (t, used, note) = train_shrinking(cfg, &plant, &basis, &region, &w0)?;
                region = used;
                region_note = note;
                Some(t)
            }
            _ => None,
        };
        let w_start = train.as_ref().map_or(w0, |t| t.weights.clone());
        if law == CriticLaw::Irl && !cfg.offline {
            check_admissible(&plant, &basis, &w_start)?;
        }
        let mut tcfg = num.trigger(cfg, kind, plant.n);
        if kind == TriggerKind::Petc {
            tcfg.q = Some(match &d.trigger_q {
                Some(q) => crate::linalg::row_major(q),
                None => crate::rule::relative_q(plant.n, num.sigma),
            });
        }
        let gains = CriticGains {
            l_c: d.l_c,
            l_eps: d.l_eps,
            gamma: d.gamma,
            dt_s: num.dt,
        };
        let plant = Arc::new(plant);
        let world = world.map_or_else(|| Arc::clone(&plant), Arc::new);
        let critic = Critic::new(basis.clone(), law, gains, w_start)
            .with_extrapolation(extrapolation_of(cfg, law, &region)?)
            .with_sensor_noise(cfg.noise)
            .with_input_map(input_map_of(cfg, law)?)
            .with_gain(gain.as_ref().map(crate::linalg::row_major));
        let constants = PaperConstants::estimate(&plant, &critic, &x0_box, &d.n_band);
        let trigger = Trigger {
            config: tcfg.clone(),
            constants,
            eta: 0.0,
        };
        let controller = Controller::new(Arc::clone(&plant), critic, trigger, cfg.u_max).with_end(num.t_end);
        Ok(Setup {
            plant,
            controller,
            sim: SimOptions {
                t_end_s: num.t_end,
                dt_s: num.dt,
                trace_every_steps: None,
            },
            trigger: tcfg,
            critic: law,
            basis,
            train,
            region,
            u_max: cfg.u_max,
            world: World {
                plant: world,
                noise: Noise {
                    sigma: cfg.noise,
                    seed: cfg.seed,
                },
                pushes: cfg.pushes.clone(),
                x0: cfg.x0.clone(),
                external: cfg.world_is_external(),
            },
            sigma_choice: None,
            sigma_note: None,
            region_note,
        })
    }

    /// Whether the world is the model itself.
    pub fn world_is_model(&self) -> bool {
        !self.world.external && Arc::ptr_eq(&self.world.plant, &self.plant)
    }
}

/// Online `irl` improves the policy it starts from, so that policy must stabilise the plant
/// (policy iteration's admissibility; docs/learning.md): the policy of W0 on the linearisation
/// at the origin, A − B·K(W0), must be Hurwitz. W0 = 0 (a plant file without `[critic] w0`) on
/// an unstable plant is u = 0, nothing to improve: the run would learn nothing while the plant
/// falls.
fn check_admissible(plant: &Plant, basis: &Basis, w0: &[f64]) -> Result<(), ConfigError> {
    let n = plant.n;
    let a = plant.jacobian_f(&vec![0.0; n]);
    let k = crate::irl::gain_of(plant, basis, w0);
    let mut g = [0.0; crate::plant::MAX_N * crate::plant::MAX_M];
    plant.g(&vec![0.0; n], &mut g);
    let b = nalgebra::DMatrix::from_row_slice(n, plant.m, &g[..n * plant.m]);
    let closed = &a - &b * &k;
    if crate::linalg::is_hurwitz(&closed) {
        return Ok(());
    }
    Err(ConfigError::invalid(
        "critic.w0",
        format!(
            "online --critic irl needs an initial policy that stabilises the plant, and W0 = {:?} does not (the closed loop's linearisation at the origin has an eigenvalue with real part {:.3e} >= 0): give [critic] w0 in the plant file, e.g. the weights of `kairos train --critic pi --init lqr --json`, or learn offline with `kairos train --critic irl --init lqr`",
            w0.iter().map(|v| (v * 1e6).round() / 1e6).collect::<Vec<_>>(),
            crate::linalg::spectral_abscissa(&closed)
        ),
    ))
}

/// The critic law and the trigger: the flags', else the plant's defaults (a preset's trigger is
/// the paper's, but not for irl), refusing irl with the paper's trigger.
fn law_and_trigger(cfg: &RunConfig, plant: &Plant) -> Result<(CriticLaw, TriggerKind), ConfigError> {
    // A --gain file is the gain law's.
    let law = match (cfg.critic, &cfg.gain) {
        (None, Some(_)) => CriticLaw::Gain,
        (Some(l), Some(_)) if l != CriticLaw::Gain => {
            return Err(ConfigError::invalid(
                "--gain",
                format!("is the gain of --critic gain, not of --critic {}", l.name()),
            ))
        }
        (c, _) => c.unwrap_or(if plant.preset { CriticLaw::Nested } else { CriticLaw::Pi }),
    };
    // A preset's default trigger is the paper's, but not for irl or an extrapolated critic
    // (both refused with it below).
    let kind = cfg
        .trigger
        .unwrap_or(if plant.preset && law != CriticLaw::Irl && !cfg.extrapolate {
            TriggerKind::Paper
        } else {
            TriggerKind::Predictive
        });
    if cfg.extrapolate && kind == TriggerKind::Paper {
        // Measured: `sim --extrapolate` with the paper's trigger diverged at 17.3 s on the
        // pendulum and on every ±20 % world of `kairos robust` (docs/learning.md).
        return Err(ConfigError::invalid(
            "--extrapolate",
            "does not run with --trigger paper (eq. 35 sizes its intervals for the nested law as the paper trains it, and with the extrapolated weights they lose the pendulum); use --trigger predictive, guarded, event or periodic",
        ));
    }
    if law == CriticLaw::Irl && kind == TriggerKind::Paper {
        // Eq. 35's intervals are sized for the paper's own critic: measured with irl's
        // learned gain they hold u for 0.6 s and the pendulum diverges (docs/learning.md).
        return Err(ConfigError::invalid(
            "--critic irl",
            "does not run with --trigger paper (eq. 35 sizes its intervals for the nested law, and with irl's learned gain they are long enough to lose the pendulum); use --trigger predictive, guarded, event or periodic",
        ));
    }
    Ok((law, kind))
}

/// K of `--critic gain` (m × n): the `--gain` file's, else the plant file's `[gain] k`, else the
/// CARE's gain of the linearisation at the origin, K = −R⁻¹BᵀP (the LQR gain; docs/method.md,
/// "A given gain").
fn gain_of(cfg: &RunConfig, plant: &Plant) -> Result<nalgebra::DMatrix<f64>, ConfigError> {
    if let Some(path) = &cfg.gain {
        return crate::plant::file::gain_from_file(path, plant.n, plant.m);
    }
    if let Some(k) = &plant.defaults.gain {
        return Ok(k.clone());
    }
    let (a, b) = plant.linearize();
    let p = crate::riccati::care(&a, &b, &plant.q, &plant.r).map_err(|e| {
        ConfigError::invalid(
            "--critic gain",
            format!("the plant has no [gain] k and the CARE of its linearisation has no solution ({e}); give [gain] k in the plant file or --gain FILE"),
        )
    })?;
    Ok(-(&plant.r_inv * b.transpose() * p))
}

/// The extrapolation points of `--extrapolate`: [`DEFAULT_POINTS`] of the box Ω, at
/// [`EXTRAPOLATION_GAIN`]. Refused for the laws that do not learn online from the model.
/// `--irl-b`: only for online `irl`.
fn input_map_of(cfg: &RunConfig, law: CriticLaw) -> Result<crate::irl::InputMap, ConfigError> {
    match cfg.irl_b {
        Some(_) if law != CriticLaw::Irl || cfg.offline => Err(ConfigError::invalid(
            "--irl-b",
            format!("applies to the online irl critic, not --critic {}", law.name()),
        )),
        m => Ok(m.unwrap_or_default()),
    }
}

fn extrapolation_of(cfg: &RunConfig, law: CriticLaw, region: &[f64]) -> Result<Option<Extrapolation>, ConfigError> {
    if !cfg.extrapolate {
        return Ok(None);
    }
    if !matches!(law, CriticLaw::Nested | CriticLaw::Faithful) {
        return Err(ConfigError::invalid(
            "--extrapolate",
            format!(
                "applies to the online model-based critics (nested, faithful), not --critic {}",
                law.name()
            ),
        ));
    }
    Ok(Some(Extrapolation::new(region, DEFAULT_POINTS, 1, EXTRAPOLATION_GAIN)))
}

/// `--x0`: one finite value per state, where the world's f and g are defined.
fn check_x0(x0: Option<&[f64]>, world: &Plant) -> Result<(), ConfigError> {
    let Some(x0) = x0 else { return Ok(()) };
    if x0.len() != world.n {
        return Err(ConfigError::invalid(
            "--x0",
            format!("has {} values, the plant '{}' {} states", x0.len(), world.name, world.n),
        ));
    }
    if let Some(v) = x0.iter().find(|v| !v.is_finite()) {
        return Err(ConfigError::invalid("--x0", format!("{v} is not a finite number")));
    }
    if x0.iter().map(|v| v * v).sum::<f64>().sqrt() > 1e6 {
        return Err(ConfigError::invalid("--x0", "must be within 1e6 of the origin"));
    }
    world.check_at(&[x0.to_vec()], "at --x0")
}

/// The world of `cfg` for the model `model`: None for the model itself, or the plant `--world` names, of the model's dimensions, with the model's Q and R.
fn world_of(cfg: &RunConfig, model: &Plant) -> Result<Option<Plant>, ConfigError> {
    if cfg.world_is_external() {
        // The world's own state at step 0 is x0, and only it moves its state.
        if cfg.x0.is_some() {
            return Err(ConfigError::invalid(
                "--x0",
                "not with --world external (the world process's state at step 0 is its own)",
            ));
        }
        if !cfg.pushes.is_empty() {
            return Err(ConfigError::invalid(
                "--push",
                "not with --world external (kairos cannot move another world's state)",
            ));
        }
        return Ok(None);
    }
    let Some(spec) = cfg.world.as_deref().filter(|w| *w != cfg.plant) else {
        return Ok(None);
    };
    let mut w = Plant::load_as(spec, "--world")?;
    if (w.n, w.m) != (model.n, model.m) {
        return Err(ConfigError::invalid(
            "--world",
            format!(
                "'{}' has {} states and {} inputs, the model '{}' (--plant) {} and {}",
                w.name, w.n, w.m, model.name, model.n, model.m
            ),
        ));
    }
    w.check_at(&[vec![0.0; w.n], w.x0.clone()], "at the origin or at x0 (--world)")?;
    w.q = model.q.clone();
    w.r = model.r.clone();
    w.r_inv = model.r_inv.clone();
    Ok(Some(w))
}
