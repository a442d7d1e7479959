//! Command-line flags shared by `sim`, `sweep`, `robust`, `demo` and the three loop processes
//! ([`RunArgs`], [`LoopArgs`]), and those of `train` ([`TrainArgs`]), which shares only the
//! plant and its critic's training box ([`ModelArgs`]), and those of `plant` ([`PlantGenArgs`]).

use clap::Args;
use kairos_core::critic::CriticLaw;
use kairos_core::train::InitPolicy;
use kairos_core::trigger::TriggerKind;
use kairos_core::RunConfig;

/// Flags of a loop process (and of `demo`, which passes them on).
#[derive(Debug, Clone, Args)]
pub struct LoopArgs {
    /// Run id: names the run's iceoryx2 files (kairos_<ID>.… in /dev/shm). Processes of one
    /// loop share it; different runs must not.
    #[arg(long)]
    pub run_id: Option<String>,
    /// Root path of the run's iceoryx2 files (default /tmp/kairos-<uid>; runs may share it, each in a directory of its own).
    #[arg(long)]
    pub root: Option<std::path::PathBuf>,
    /// realtime (plant time follows CLOCK_MONOTONIC × speed) | virtual (lockstep).
    #[arg(long, default_value = "realtime")]
    pub clock: kairos_link::ClockMode,
    /// Plant seconds per wall second (realtime) [default: 2·t_end/14, at least 1 — a demo's two
    /// runs in about 15 s: pendulum 7.14, crane 5.71; the same for a role started by hand].
    #[arg(long, allow_negative_numbers = true)]
    pub speed: Option<f64>,
    /// Seconds to wait for the other processes to connect.
    #[arg(long, allow_negative_numbers = true, default_value_t = 10.0)]
    pub startup_timeout: f64,
    /// Seconds (wall) a process waits for an expected message before it gives up.
    #[arg(long, allow_negative_numbers = true, default_value_t = 10.0)]
    pub peer_timeout: f64,
    /// How late (wall ms) a due command, sample or schedule may be before its absence counts
    /// as a fault (the actuator then goes safe).
    #[arg(long, allow_negative_numbers = true, default_value_t = 50.0)]
    pub margin_ms: f64,
    /// What the actuator applies when commands stop: zero | hold.
    #[arg(long, default_value = "zero")]
    pub safe: kairos_link::SafeMode,
    /// Write checkpoints so that a restarted process can resume (the demo sets it when it
    /// may restart or kill processes).
    #[arg(long)]
    pub checkpoint: bool,
    /// Resume from the checkpoint of a process of this run that died.
    #[arg(long)]
    pub resume: bool,
    /// A supervisor restarts dead processes of this run: a peer leaving is not the end.
    #[arg(long)]
    pub supervised: bool,
    /// Schedule-aware wake-up: controller and actuator sleep to just before the next message
    /// is due (they know t_{k+1}) and spin briefly for it; the sensor wakes ahead of t_k and
    /// spins to it (realtime, scheduled triggers).
    #[arg(long)]
    pub prewake: bool,
    /// The pre-wake's CPU budget per process, % of each interval: the wake-ahead margin is
    /// capped at it (default 2; at 1 ms intervals the margin the wake-ups need is more than
    /// that: docs/tails.md).
    #[arg(long, value_name = "PCT", allow_negative_numbers = true, requires = "prewake")]
    pub prewake_budget: Option<f64>,
    /// The run's configuration as one JSON `RunConfig` (set by a supervisor for its
    /// children; replaces the run flags).
    #[arg(long, hide = true)]
    pub run_config: Option<String>,
    /// The loop options as one JSON object (set by a supervisor for its children; replaces
    /// the loop flags).
    #[arg(long, hide = true)]
    pub loop_options: Option<String>,
    /// Real-time scheduling: each role's loop thread at SCHED_FIFO PRIO (default 80), its
    /// memory locked (mlockall), timer slack 1 ns; the supervisor and the world stay normal.
    /// Refused (exit 2, naming the limit) where the process may not (RLIMIT_RTPRIO, not root).
    #[arg(long, value_name = "PRIO", num_args = 0..=1, default_missing_value = "80",
          value_parser = clap::value_parser!(i32).range(1..=99))]
    pub rt: Option<i32>,
    /// Pin the processes: one role per CPU with three or more (the sensor at SCHED_FIFO 10
    /// when allowed); with two, sensor and controller on the first, the actuator on the
    /// second. The report says which layout ran.
    #[arg(long)]
    pub pin: bool,
}

/// The plant, the critic's basis and the box policy iteration trains over: the flags `train`
/// shares with the commands that run a loop.
#[derive(Debug, Clone, Args)]
pub struct ModelArgs {
    /// Preset (pendulum, crane) or path to a TOML plant file.
    #[arg(long, default_value = "pendulum")]
    pub plant: String,
    /// Critic basis: full (all quadratic monomials) | paper (the 9-term crane basis).
    #[arg(long, default_value = "full", value_parser = ["full", "paper"])]
    pub basis: String,
    /// Half-width R of the box [−R, R]ⁿ for policy iteration and the D_f/D_g/D_u estimates
    /// (default: the box spanned by |x0|, every axis at least ¼‖x0‖).
    #[arg(long, allow_negative_numbers = true)]
    pub region: Option<f64>,
    /// States drawn for policy iteration.
    #[arg(long, default_value_t = 1000)]
    pub states: usize,
    /// Initial admissible policy of pi: auto | lqr | zero | w0.
    #[arg(long, default_value = "auto")]
    pub init: InitPolicy,
}

impl ModelArgs {
    /// A run configuration of this plant, basis and box (everything else the plant's defaults).
    pub fn to_config(&self) -> RunConfig {
        let mut c = RunConfig::new(self.plant.clone());
        c.paper_basis = self.basis == "paper";
        c.region = self.region;
        c.states = self.states;
        c.init = self.init;
        c
    }
}

/// Flags of `kairos train`: the plant and what its training uses (for `irl` the world it
/// learns on and the integration step), nothing of a run's trigger, clock or noise.
#[derive(Debug, Clone, Args)]
pub struct TrainArgs {
    /// The plant and the critic's basis and training box.
    #[command(flatten)]
    pub model: ModelArgs,
    /// pi (policy iteration on the model, the default) | irl (integral RL on the world).
    #[arg(long)]
    pub critic: Option<CriticLaw>,
    /// The world `irl` learns on (preset, plant file, or either with parameter changes, e.g.
    /// pendulum:mass*1.2). Default: --plant.
    #[arg(long)]
    pub world: Option<String>,
    /// Fixed RK4 integration step of `irl`'s episodes on the world, in s.
    #[arg(long, allow_negative_numbers = true, default_value_t = 1e-3)]
    pub dt: f64,
}

impl TrainArgs {
    /// The configuration training is set up from (`train` checks the critic).
    pub fn to_config(&self) -> RunConfig {
        let mut c = self.model.to_config();
        c.critic = self.critic;
        c.world = self.world.clone();
        c.dt_s = self.dt;
        c
    }
}

/// Flags of `kairos plant`: which generated plant to print.
#[derive(Debug, Clone, Args)]
pub struct PlantGenArgs {
    /// A linear test plant of N states (1..=16, MAX_N): a controllable chain with random
    /// bounded couplings, Q = I, R = I (core/src/plant/linear_gen.rs).
    #[arg(long, value_name = "N", allow_negative_numbers = true)]
    pub linear: usize,
    /// Seed of the plant's coefficients and x0.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// Flags that configure a run (the `RunConfig` of kairos-core). Unset values take the plant's defaults,
/// which for the presets are the paper's own.
#[derive(Debug, Clone, Args)]
pub struct RunArgs {
    /// The plant and the critic's basis and training box.
    #[command(flatten)]
    pub model: ModelArgs,
    /// periodic | paper | event | predictive | guarded (presets: paper; plant files: predictive)
    /// | relative (Tabuada 2007) | petc (Heemels et al. 2013) | dynamic (Girard 2015).
    #[arg(long)]
    pub trigger: Option<TriggerKind>,
    /// relative, petc, dynamic in their self-triggered form: the controller predicts on the
    /// model the first check at which the rule fires, and the sensor sleeps until then.
    #[arg(long)]
    pub predict: bool,
    /// How often petc checks, in s (h; a multiple of --dt; default: the period).
    #[arg(long, allow_negative_numbers = true)]
    pub check_period: Option<f64>,
    /// β > 0 of dynamic: η̇ = −βη + σ²‖x‖² − ‖x − x_k‖², in 1/s [default: 1].
    #[arg(long, allow_negative_numbers = true)]
    pub beta: Option<f64>,
    /// θ > 0 of dynamic: transmit when η + θ(σ²‖x‖² − ‖x − x_k‖²) < 0.
    #[arg(long, allow_negative_numbers = true, default_value_t = 1.0)]
    pub theta: f64,
    /// A file with the gain of --critic gain: k = [[…]] (m rows of n), u = K x (default: the
    /// plant file's [gain] k, else the CARE's gain of the linearisation).
    #[arg(long, value_name = "FILE")]
    pub gain: Option<String>,
    /// δ ∈ (0, 1] of the paper's rule (eq. 35); preset default 0.7.
    #[arg(long, allow_negative_numbers = true)]
    pub delta: Option<f64>,
    /// λ > 0 of eq. 35 (pendulum 0.1, crane 0.4).
    #[arg(long, allow_negative_numbers = true)]
    pub lambda: Option<f64>,
    /// Period of the periodic baseline and step of --grid, in s (default 0.05).
    #[arg(long, allow_negative_numbers = true)]
    pub period: Option<f64>,
    /// Relative threshold σ of the threshold rules: sample when ‖x − x_k‖ > σ‖x‖ + ε
    /// [presets: 0.4], or `auto`: the fewest samples within --cost-budget × periodic's cost,
    /// found by simulation on the model [the default for plant files].
    #[arg(long, allow_negative_numbers = true)]
    pub sigma: Option<SigmaArg>,
    /// What --sigma auto allows: the run's cost at most this × the periodic baseline's
    /// [default: 1.05].
    #[arg(long, allow_negative_numbers = true)]
    pub cost_budget: Option<f64>,
    /// Absolute dead band ε of event/predictive.
    #[arg(long, allow_negative_numbers = true, default_value_t = 1e-3)]
    pub epsilon: f64,
    /// Longest interval Δ_max (heartbeat) of event/predictive, in s.
    #[arg(long, allow_negative_numbers = true, default_value_t = 2.0)]
    pub max_interval: f64,
    /// Shortest interval Δ_min of predictive, in s (default: one integration step).
    #[arg(long, allow_negative_numbers = true)]
    pub min_interval: Option<f64>,
    /// How often the event-triggered sensor checks the state, in s.
    #[arg(long, allow_negative_numbers = true, default_value_t = 1e-3)]
    pub event_check: f64,
    /// nested (normalised, default) | faithful (eqs. 16–17 as printed) | pi (policy iteration) | fixed (W0, no learning) | irl (integral RL from measured intervals: learns the plant, not the model; its default trigger is predictive) | gain (u = K x, a given gain: --gain, [gain] k, or the CARE's).
    #[arg(long)]
    pub critic: Option<CriticLaw>,
    /// Run length in s (pendulum 50, crane 40).
    #[arg(long, allow_negative_numbers = true)]
    pub t_end: Option<f64>,
    /// Round eq. 35's intervals to the period, as the paper did (the default; refused
    /// together with --no-grid).
    #[arg(long, conflicts_with = "no_grid")]
    pub grid: bool,
    /// Use eq. 35's intervals as computed (rounded to the integration step only).
    #[arg(long)]
    pub no_grid: bool,
    /// Fixed RK4 integration step, in s.
    #[arg(long, allow_negative_numbers = true, default_value_t = 1e-3)]
    pub dt: f64,
    /// Input saturation |u_i| ≤ U_MAX (default: none).
    #[arg(long, allow_negative_numbers = true)]
    pub u_max: Option<f64>,
    /// The world: the plant the actuator integrates (preset, plant file, or either with
    /// parameter changes, e.g. pendulum:mass*1.2). Default: --plant, which stays the model.
    #[arg(long)]
    pub world: Option<String>,
    /// Gaussian measurement noise: standard deviation added to every state component the
    /// sensor reads. The thresholds of event/predictive/guarded widen with it.
    #[arg(long, allow_negative_numbers = true, default_value_t = 0.0)]
    pub noise: f64,
    /// Seed of the measurement noise.
    #[arg(long, default_value_t = kairos_core::config::DEFAULT_SEED)]
    pub seed: u64,
    /// At plant time T s the world's state jumps by (V1, V2, …): T:V1,V2,… (repeatable).
    #[arg(long, allow_negative_numbers = true)]
    pub push: Vec<kairos_core::world::Push>,
    /// How often the guarded sensor compares the plant with the prediction, in s.
    #[arg(long, allow_negative_numbers = true, default_value_t = 0.05)]
    pub guard_period: f64,
    /// Online nested/faithful critic: also descend the HJB error at fixed points of the
    /// training box Ω (Bellman-error extrapolation; `irl` replays its intervals instead).
    #[arg(long)]
    pub extrapolate: bool,
    /// Where online `irl` takes the input map B from: auto (fitted to the recorded intervals
    /// once they determine it, the model's g(0) until then; the default) | estimate (fitted;
    /// no update until they determine it) | model (g(0) of the model).
    #[arg(long)]
    pub irl_b: Option<kairos_core::irl::InputMap>,
    /// The initial state V1,V2,… of the plant (default: the plant's x0; training boxes and
    /// the trigger's constants stay the plant's).
    #[arg(long, allow_hyphen_values = true, value_delimiter = ',')]
    pub x0: Option<Vec<f64>>,
}

impl RunArgs {
    /// The run configuration these flags describe.
    pub fn to_config(&self) -> RunConfig {
        let mut c = self.model.to_config();
        c.trigger = self.trigger;
        c.delta = self.delta;
        c.lambda = self.lambda;
        c.period_s = self.period;
        match self.sigma {
            Some(SigmaArg::Value(v)) => c.sigma = Some(v),
            Some(SigmaArg::Auto) => c.sigma_auto = true,
            None => {}
        }
        c.cost_budget = self.cost_budget;
        c.epsilon = self.epsilon;
        c.max_interval_s = self.max_interval;
        c.min_interval_s = self.min_interval;
        c.event_check_s = self.event_check;
        c.critic = self.critic;
        c.t_end_s = self.t_end;
        c.grid = !self.no_grid;
        c.dt_s = self.dt;
        c.u_max = self.u_max;
        c.world = self.world.clone();
        c.noise = self.noise;
        c.seed = self.seed;
        c.pushes = self.push.clone();
        c.guard_period_s = self.guard_period;
        c.extrapolate = self.extrapolate;
        c.irl_b = self.irl_b;
        c.x0 = self.x0.clone();
        c.predict = self.predict;
        c.check_period_s = self.check_period;
        c.beta = self.beta.unwrap_or(1.0);
        c.theta = self.theta;
        c.gain = self.gain.clone();
        c
    }
}

/// `--sigma`: a number, or `auto` (core/src/choose.rs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SigmaArg {
    /// This σ.
    Value(f64),
    /// Chosen by simulation on the model.
    Auto,
}

impl std::str::FromStr for SigmaArg {
    type Err = String;
    fn from_str(s: &str) -> Result<SigmaArg, String> {
        if s.eq_ignore_ascii_case("auto") {
            return Ok(SigmaArg::Auto);
        }
        s.parse::<f64>()
            .map(SigmaArg::Value)
            .map_err(|_| format!("expected a number or 'auto', got '{s}'"))
    }
}
