//! A world process in Rust: the template for a hardware driver or a simulator of your own
//! (docs/world.md). It serves one run's actuator: `reset` is the plant's state at t = 0,
//! `step` one dt under the input held. This one integrates a kairos plant (a preset or a
//! plant file) with RK4, so the loop with it is the built-in world's, sample for sample.
//!
//!   cargo build --release --example world
//!   kairos demo --world external --world-cmd "target/release/examples/world --plant pendulum"
//!
//! `--nan-at STEP` publishes a non-finite state once at that step (the actuator refuses it);
//! `--step-us US` takes that long per step (a world slower than real time).

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::{Duration, Instant};

use kairos_core::integrate::{rk4_step, Rk4Scratch};
use kairos_core::plant::Plant;
use kairos_link::world::{exit_code, serve, World};

struct Rk4World {
    plant: Arc<Plant>,
    x: Vec<f64>,
    k: u64,
    nan_at: Option<u64>,
    step_us: u64,
    scratch: Rk4Scratch,
}

impl World for Rk4World {
    fn n(&self) -> usize {
        self.plant.n
    }
    fn m(&self) -> usize {
        self.plant.m
    }
    fn reset(&mut self) -> Vec<f64> {
        self.x = self.plant.x0.clone();
        self.x.clone()
    }
    fn step(&mut self, u: &[f64], dt: f64) -> Vec<f64> {
        let t0 = Instant::now();
        rk4_step(&self.plant, &mut self.x, &u[..self.plant.m], dt, &mut self.scratch);
        self.k += 1;
        while t0.elapsed() < Duration::from_micros(self.step_us) {}
        match self.nan_at == Some(self.k) {
            true => vec![f64::NAN; self.plant.n],
            false => self.x.clone(),
        }
    }
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().collect();
    let flag = |name: &str| args.iter().position(|a| a == name).and_then(|i| args.get(i + 1));
    let (Some(run_id), Some(root)) = (flag("--run-id"), flag("--root")) else {
        eprintln!("world: usage: world [--plant P] [--nan-at K] [--step-us US] --run-id ID --root DIR");
        return ExitCode::from(2);
    };
    let plant = match Plant::load(flag("--plant").map_or("pendulum", String::as_str)) {
        Ok(p) => Arc::new(p),
        Err(e) => {
            eprintln!("world: {e}");
            return ExitCode::from(2);
        }
    };
    let number = |name: &str| flag(name).and_then(|v| v.parse::<u64>().ok());
    let mut w = Rk4World {
        x: plant.x0.clone(),
        plant,
        k: 0,
        nan_at: number("--nan-at"),
        step_us: number("--step-us").unwrap_or(0),
        scratch: Rk4Scratch::default(),
    };
    exit_code(serve(run_id, &PathBuf::from(root), &mut w, Duration::from_secs(30)))
}
