//! Generated linear test plants of any state dimension 1..=[`MAX_N`]: the plants the cost
//! against state dimension is measured on (docs/bench-dimension.md). `kairos plant --linear N
//! --seed S` prints one as a `[linear]` plant file (the format of [`super::file`]).
//!
//! The pair is **controllable by construction**: A is lower Hessenberg (a_ij = 0 for
//! j > i + 1) with every superdiagonal entry a_{i,i+1} in [0.5, 1.5], and the first input
//! drives only the last state (b_{n−1,0} in [0.5, 1.5]). Then A^k b has its first non-zero
//! entry in row n−1−k, so [b, Ab, …, A^{n−1}b] is triangular (in reversed row order) with a
//! non-zero diagonal: rank n. It is a chain of integrators x_i' = c_i x_{i+1} + … with
//! random bounded couplings back down the chain (|a_ij| ≤ 0.3 for j < i) and a diagonal in
//! [−1, 0.2] (so some plants are open-loop unstable). Every fourth state from the end gets an
//! input of its own (m = ⌈n/4⌉ ≤ [`MAX_M`]), which keeps the Riccati solution of long chains
//! moderate. [`LinearPlant::check`] confirms **stabilisability numerically**: the CARE
//! solves and A − BR⁻¹BᵀP is Hurwitz. Q = I, R = I; x0 has every |x0_i| in [0.2, 1], so the
//! default training box Ω (the box spanned by |x0|, docs/method.md "Policy iteration")
//! contains x0.

use nalgebra::DMatrix;

use super::{Plant, MAX_M, MAX_N};
use crate::error::ConfigError;
use crate::linalg::is_hurwitz;
use crate::rng::SplitMix64;

/// Coefficients are rounded to this many decimals, so the printed file is what was generated.
const DECIMALS: i32 = 4;

/// A generated linear plant ẋ = Ax + Bu with Q = I, R = I.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearPlant {
    /// Name printed in reports: `linear-n<N>-s<SEED>`.
    pub name: String,
    /// A, n × n, row-major rows.
    pub a: Vec<Vec<f64>>,
    /// B, n × m, row-major rows.
    pub b: Vec<Vec<f64>>,
    /// Initial state.
    pub x0: Vec<f64>,
    /// Run length, s.
    pub t_end_s: f64,
}

fn rounded(v: f64) -> f64 {
    let s = 10f64.powi(DECIMALS);
    (v * s).round() / s
}

impl LinearPlant {
    /// The plant of `n` states drawn from `seed` (the same pair for the same arguments, on
    /// every machine: [`SplitMix64`] and rounding only). `n` outside 1..=[`MAX_N`] is refused
    /// naming `n`.
    pub fn generate(n: usize, seed: u64) -> Result<LinearPlant, ConfigError> {
        if n == 0 || n > MAX_N {
            return Err(ConfigError::invalid(
                "n",
                format!("needs 1..={MAX_N} states (MAX_N, the payloads' bound), got {n}"),
            ));
        }
        let mut rng = SplitMix64::new(seed ^ 0x6b61_6972_6f73_4c47);
        let mut draw = |lo: f64, hi: f64| rounded(rng.uniform(lo, hi));
        let mut a = vec![vec![0.0; n]; n];
        for (i, row) in a.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate().take((i + 2).min(n)) {
                *v = match j {
                    _ if j == i + 1 => draw(0.5, 1.5),
                    _ if j == i => draw(-1.0, 0.2),
                    _ => draw(-0.3, 0.3),
                };
            }
        }
        let m = n.div_ceil(4).min(MAX_M);
        let mut b = vec![vec![0.0; m]; n];
        for (k, col) in (0..m).enumerate() {
            b[n - 1 - 4 * k][col] = draw(0.5, 1.5);
        }
        let x0 = (0..n)
            .map(|_| {
                let v = draw(0.2, 1.0);
                if draw(0.0, 1.0) < 0.5 {
                    -v
                } else {
                    v
                }
            })
            .collect();
        Ok(LinearPlant {
            name: format!("linear-n{n}-s{seed}"),
            a,
            b,
            x0,
            t_end_s: 20.0,
        })
    }

    /// A and B as matrices.
    pub fn matrices(&self) -> (DMatrix<f64>, DMatrix<f64>) {
        let (n, m) = (self.a.len(), self.b.first().map_or(0, Vec::len));
        let a = DMatrix::from_row_iterator(n, n, self.a.iter().flatten().cloned());
        let b = DMatrix::from_row_iterator(n, m, self.b.iter().flatten().cloned());
        (a, b)
    }

    /// Stabilisable, numerically: the CARE with Q = I, R = I solves and its closed loop
    /// A − BBᵀP is Hurwitz. Returns that closed loop's spectral abscissa (< 0).
    pub fn check(&self) -> Result<f64, ConfigError> {
        let (a, b) = self.matrices();
        let (n, m) = (a.nrows(), b.ncols());
        let p = crate::riccati::care(&a, &b, &DMatrix::identity(n, n), &DMatrix::identity(m, m))
            .map_err(|e| ConfigError::invalid("linear", format!("not stabilisable: {e}")))?;
        let closed = &a - &b * b.transpose() * p;
        if !is_hurwitz(&closed) {
            return Err(ConfigError::invalid("linear", "the CARE's closed loop is not Hurwitz"));
        }
        Ok(crate::linalg::spectral_abscissa(&closed))
    }

    /// W0 = the quadratic basis's weights of 2P, P the CARE's (Q = I, R = I), rounded to 4
    /// significant digits; None where the CARE does not solve.
    fn admissible_w0(&self) -> Option<Vec<f64>> {
        let (a, b) = self.matrices();
        let (n, m) = (a.nrows(), b.ncols());
        let p = crate::riccati::care(&a, &b, &DMatrix::identity(n, n), &DMatrix::identity(m, m)).ok()?;
        let w = crate::basis::Basis::quadratic(n).weights_of(&(p * 2.0));
        Some(w.into_iter().map(|v| format!("{v:.4e}").parse().unwrap_or(v)).collect())
    }

    /// The `[linear]` plant file (docs: core/src/plant/file.rs) that [`Plant::from_toml`]
    /// reads back to exactly these coefficients.
    pub fn to_toml(&self) -> String {
        let row = |r: &[f64]| {
            format!(
                "[{}]",
                r.iter().map(|v| format!("{v:?}")).collect::<Vec<_>>().join(", ")
            )
        };
        let rows = |m: &[Vec<f64>]| {
            m.iter()
                .map(|r| format!("  {},", row(r)))
                .collect::<Vec<_>>()
                .join("\n")
        };
        let n = self.a.len();
        let w0 = self.admissible_w0().map_or(String::new(), |w| {
            format!(
                "\n# Twice the CARE's weights: an admissible start for the online critics (the gain 2K\n\
                 # stabilises, the LQR's gain margin), not the optimum they learn.\n[critic]\nw0 = {}\n",
                row(&w)
            )
        });
        format!(
            "# A generated linear test plant: `kairos plant --linear {n} --seed {seed}`\n\
             # (core/src/plant/linear_gen.rs). A is lower Hessenberg with its superdiagonal in\n\
             # [0.5, 1.5] and the first input on the last state: (A, B) is controllable; Q = I, R = I.\n\
             name = \"{name}\"\n\
             x0 = {x0}\n\
             t_end = {t_end:?}\n\n\
             [linear]\n\
             a = [\n{a}\n]\n\
             b = [\n{b}\n]\n{w0}",
            seed = self.name.rsplit("-s").next().unwrap_or_default(),
            name = self.name,
            x0 = row(&self.x0),
            t_end = self.t_end_s,
            a = rows(&self.a),
            b = rows(&self.b),
        )
    }

    /// The plant, read back from [`LinearPlant::to_toml`] (one path for files and tests).
    pub fn plant(&self) -> Result<Plant, ConfigError> {
        Plant::from_toml(&self.to_toml())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_same_seed_gives_the_same_plant_and_another_seed_another() {
        for n in [1, 2, 5, 16] {
            let p = LinearPlant::generate(n, 7).unwrap();
            assert_eq!(p, LinearPlant::generate(n, 7).unwrap());
            assert_eq!(p.to_toml(), LinearPlant::generate(n, 7).unwrap().to_toml());
            assert_ne!(p.a, LinearPlant::generate(n, 8).unwrap().a);
        }
    }

    #[test]
    fn every_generated_pair_is_stabilisable_and_controllable() {
        for n in 1..=MAX_N {
            for seed in 0..8 {
                let p = LinearPlant::generate(n, seed).unwrap();
                let abscissa = p.check().unwrap_or_else(|e| panic!("n {n} seed {seed}: {e}"));
                assert!(abscissa < 0.0);
                // The Krylov matrix [b, Ab, …] of the first input is triangular in reversed
                // row order with the products of the superdiagonal on its diagonal.
                let (a, b) = p.matrices();
                let mut v = b.column(0).into_owned();
                for k in 0..n {
                    assert!(
                        v[n - 1 - k].abs() >= 0.5f64.powi(k as i32 + 1),
                        "n {n} seed {seed} k {k}"
                    );
                    assert!(v.rows(0, n - 1 - k).iter().all(|&e| e == 0.0));
                    v = &a * v;
                }
            }
        }
    }

    #[test]
    fn the_file_reads_back_to_the_same_coefficients() {
        let p = LinearPlant::generate(16, 3).unwrap();
        let plant = p.plant().unwrap();
        assert_eq!((plant.n, plant.m, plant.x0.clone()), (16, 4, p.x0.clone()));
        let (a, b) = plant.linearize();
        let (a0, b0) = p.matrices();
        assert!((a - a0).amax() < 1e-9 && (b - b0).amax() < 1e-9);
    }

    #[test]
    fn zero_and_more_than_max_n_states_are_refused_naming_the_bound() {
        for n in [0, MAX_N + 1, 1000] {
            let e = LinearPlant::generate(n, 1).unwrap_err().to_string();
            assert!(e.starts_with("n:") && e.contains(&format!("1..={MAX_N}")), "{e}");
        }
    }
}
