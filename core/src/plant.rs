//! Plants ẋ = f(x) + g(x) u: the paper's two presets, linear plants and expression-defined
//! plants from a TOML plant file (SPEC sections 2 and 4).

use std::path::Path;

use exmex::prelude::*;
use nalgebra::DMatrix;
use serde::Deserialize;

use crate::error::{one_line, ConfigError};

/// Largest state dimension kairos carries on the wire (fixed-size payloads).
pub const MAX_N: usize = 8;
/// Largest input dimension kairos carries on the wire.
pub const MAX_M: usize = 4;

/// The drift f and input matrix g of a plant.
#[derive(Debug, Clone)]
pub enum Dynamics {
    /// Torsional pendulum (paper Example 1): ẋ1 = x2, ẋ2 = −a sin x1 − b x2 + c u.
    Pendulum {
        /// Mgl/J, 1/s².
        a: f64,
        /// f_d/J, 1/s.
        b: f64,
        /// 1/J, 1/(kg m²).
        c: f64,
    },
    /// Overhead crane (paper Example 2, the standard cart–pendulum model of SPEC section 2).
    Crane {
        /// Cart mass M_c, kg.
        mc: f64,
        /// Load mass m, kg.
        m: f64,
        /// Rope length l, m.
        l: f64,
        /// Gravity g, m/s².
        g: f64,
    },
    /// ẋ = A x + B u.
    Linear {
        /// n × n.
        a: DMatrix<f64>,
        /// n × m.
        b: DMatrix<f64>,
    },
    /// Expressions in x1..xn, compiled once.
    Expr(Box<ExprDynamics>),
}

/// One compiled expression and where its variables come from in x.
#[derive(Debug, Clone)]
pub struct CompiledExpr {
    expr: FlatEx<f64>,
    /// For each variable of the expression (in exmex's sorted order), its index in x.
    gather: Vec<usize>,
}

impl CompiledExpr {
    fn compile(text: &str, n: usize, field: &str) -> Result<Self, ConfigError> {
        let expr = FlatEx::<f64>::parse(text)
            .map_err(|e| ConfigError::invalid(field, format!("cannot parse '{text}': {}", one_line(&e.to_string()))))?;
        let mut gather = Vec::new();
        for name in expr.var_names() {
            let idx = name
                .strip_prefix('x')
                .and_then(|d| d.parse::<usize>().ok())
                .filter(|&i| i >= 1 && i <= n)
                .ok_or_else(|| {
                    ConfigError::invalid(field, format!("unknown variable '{name}' in '{text}' (use x1..x{n})"))
                })?;
            gather.push(idx - 1);
        }
        Ok(CompiledExpr { expr, gather })
    }

    fn eval(&self, x: &[f64]) -> f64 {
        let mut vars = [0.0; MAX_N];
        for (k, &i) in self.gather.iter().enumerate() {
            vars[k] = x[i];
        }
        self.expr.eval(&vars[..self.gather.len()]).unwrap_or(f64::NAN)
    }
}

/// f and g as expressions.
#[derive(Debug, Clone)]
pub struct ExprDynamics {
    f: Vec<CompiledExpr>,
    /// Row-major n × m.
    g: Vec<CompiledExpr>,
}

/// Defaults a preset (or a plant file) brings along: the paper's own parameters.
#[derive(Debug, Clone)]
pub struct PlantDefaults {
    /// Initial critic weights W0 in the default basis order.
    pub w0: Vec<f64>,
    /// Critic learning rate l_c.
    pub l_c: f64,
    /// ε̂_M learning rate l_ε.
    pub l_eps: f64,
    /// Robust term gain Γ.
    pub gamma: f64,
    /// Trigger λ.
    pub lambda: f64,
    /// Trigger δ.
    pub delta: f64,
    /// Run length, s.
    pub t_end_s: f64,
    /// Periodic baseline period (and the paper's grid step), s.
    pub period_s: f64,
    /// Calibration of N for the paper trigger: c_i = (N_ii / ρ-coefficient) per state.
    pub n_band: Vec<f64>,
    /// Use the paper's 9-term crane basis by default (false: the full quadratic basis).
    pub paper_basis: bool,
    /// Half-width of the box policy iteration trains over by default (None: |x0|).
    pub train_region: Option<f64>,
}

/// A plant: dynamics, initial state, cost weights and the defaults that come with it.
#[derive(Debug, Clone)]
pub struct Plant {
    /// Name printed in reports.
    pub name: String,
    /// State dimension.
    pub n: usize,
    /// Input dimension.
    pub m: usize,
    /// Initial state.
    pub x0: Vec<f64>,
    /// State weight Q (n × n, SPD).
    pub q: DMatrix<f64>,
    /// Input weight R (m × m, SPD).
    pub r: DMatrix<f64>,
    /// R⁻¹.
    pub r_inv: DMatrix<f64>,
    /// f and g.
    pub dynamics: Dynamics,
    /// Preset defaults.
    pub defaults: PlantDefaults,
    /// Whether the model came from a preset (presets default to the paper's trigger).
    pub preset: bool,
}

impl Plant {
    /// The torsional pendulum of Example 1 with the paper's parameters.
    pub fn pendulum() -> Plant {
        let (mass, l, fd, grav) = (1.0 / 3.0, 2.0 / 3.0, 0.2, 9.8);
        let j = 4.0 / 3.0 * mass * l * l;
        Plant {
            name: "pendulum".into(),
            n: 2,
            m: 1,
            x0: vec![1.0, -1.0],
            q: DMatrix::identity(2, 2),
            r: DMatrix::identity(1, 1),
            r_inv: DMatrix::identity(1, 1),
            dynamics: Dynamics::Pendulum {
                a: mass * grav * l / j,
                b: fd / j,
                c: 1.0 / j,
            },
            defaults: PlantDefaults {
                w0: vec![0.502, -0.489, 0.012],
                l_c: 0.4,
                l_eps: 0.4,
                gamma: 0.5,
                lambda: 0.1,
                delta: 0.7,
                t_end_s: 50.0,
                period_s: 0.05,
                // Table I band c(x) ∈ [0.2886, 0.8834] (SPEC section 1): the angle direction
                // gets the short intervals, the rate the long ones (the assignment under which
                // paper W0 without learning gives SPEC's 97–98 samples at δ = 0.7).
                n_band: vec![0.2886, 0.8834],
                paper_basis: false,
                train_region: None,
            },
            preset: true,
        }
    }

    /// The overhead crane of Example 2 (model of SPEC section 2; M_c = 1.1, m = 0.9, l = 0.3).
    pub fn crane() -> Plant {
        Plant {
            name: "crane".into(),
            n: 4,
            m: 1,
            x0: vec![0.5, -0.5, 0.8, -0.9],
            q: DMatrix::identity(4, 4),
            r: DMatrix::identity(1, 1),
            r_inv: DMatrix::identity(1, 1),
            dynamics: Dynamics::Crane {
                mc: 1.1,
                m: 0.9,
                l: 0.3,
                g: 9.81,
            },
            defaults: PlantDefaults {
                // The paper's W0 is for its 9-term basis (no x3²); in the full basis the x3²
                // weight starts at 0.
                w0: vec![0.656, 0.759, -0.892, -0.497, 0.707, 0.905, -0.736, 0.0, -0.896, 0.092],
                l_c: 1.2,
                l_eps: 0.01,
                gamma: 0.001,
                lambda: 0.4,
                delta: 0.7,
                t_end_s: 40.0,
                period_s: 0.05,
                // c = 0.3 on the positions (x1, x3), 0.0722 on the rates (SPEC section 2).
                n_band: vec![0.3, 0.0722, 0.3, 0.0722],
                paper_basis: false,
                // Over ±|x0| the swing is so large that the quadratic basis cannot represent
                // V*: policy iteration there ends on an indefinite V̂. Over ±0.2 it lands
                // within 8% of the CARE solution (1.4% over ±0.1) and the policy stabilises
                // the run from x0.
                train_region: Some(0.2),
            },
            preset: true,
        }
    }

    /// A preset by name, or a plant file by path.
    pub fn load(name_or_path: &str) -> Result<Plant, ConfigError> {
        match name_or_path {
            "pendulum" => Ok(Plant::pendulum()),
            "crane" => Ok(Plant::crane()),
            p if Path::new(p).is_file() => Plant::from_file(Path::new(p)),
            p if p.ends_with(".toml") || p.contains('/') => Err(ConfigError::Io {
                path: p.into(),
                reason: "no such file".into(),
            }),
            other => Err(ConfigError::UnknownPlant(other.into())),
        }
    }

    /// Parse a plant file (SPEC section 4).
    pub fn from_file(path: &Path) -> Result<Plant, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Io {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
        Plant::from_toml(&text).map_err(|e| match e {
            ConfigError::PlantFile { reason, .. } => ConfigError::PlantFile {
                path: path.display().to_string(),
                reason,
            },
            ConfigError::Invalid { field, reason } => ConfigError::PlantFile {
                path: path.display().to_string(),
                reason: format!("{field}: {reason}"),
            },
            other => other,
        })
    }

    /// Parse a plant file's text.
    pub fn from_toml(text: &str) -> Result<Plant, ConfigError> {
        let file: PlantFile = toml::from_str(text).map_err(|e| ConfigError::PlantFile {
            path: String::new(),
            reason: one_line(e.message()),
        })?;
        file.build()
    }

    /// f(x) into `out` (length n).
    #[inline]
    pub fn f(&self, x: &[f64], out: &mut [f64]) {
        match &self.dynamics {
            Dynamics::Pendulum { a, b, .. } => {
                out[0] = x[1];
                out[1] = -a * x[0].sin() - b * x[1];
            }
            Dynamics::Crane { mc, m, l, g } => {
                let (s, c) = x[2].sin_cos();
                let d = mc + m * s * s;
                let x4 = x[3];
                out[0] = x[1];
                out[1] = (m * l * x4 * x4 * s + m * g * s * c) / d;
                out[2] = x4;
                out[3] = -((mc + m) * g * s + m * l * x4 * x4 * s * c) / (d * l);
            }
            Dynamics::Linear { a, .. } => {
                for i in 0..self.n {
                    let mut acc = 0.0;
                    for j in 0..self.n {
                        acc += a[(i, j)] * x[j];
                    }
                    out[i] = acc;
                }
            }
            Dynamics::Expr(e) => {
                for (o, fe) in out.iter_mut().zip(&e.f) {
                    *o = fe.eval(x);
                }
            }
        }
    }

    /// g(x) into `out`, row-major n × m.
    #[inline]
    pub fn g(&self, x: &[f64], out: &mut [f64]) {
        match &self.dynamics {
            Dynamics::Pendulum { c, .. } => {
                out[0] = 0.0;
                out[1] = *c;
            }
            Dynamics::Crane { mc, m, l, .. } => {
                let (s, co) = x[2].sin_cos();
                let d = mc + m * s * s;
                out[0] = 0.0;
                out[1] = 1.0 / d;
                out[2] = 0.0;
                out[3] = -co / (d * l);
            }
            Dynamics::Linear { b, .. } => {
                for i in 0..self.n {
                    for j in 0..self.m {
                        out[i * self.m + j] = b[(i, j)];
                    }
                }
            }
            Dynamics::Expr(e) => {
                for (o, ge) in out.iter_mut().zip(&e.g) {
                    *o = ge.eval(x);
                }
            }
        }
    }

    /// ẋ = f(x) + g(x) u into `out`.
    #[inline]
    pub fn xdot(&self, x: &[f64], u: &[f64], out: &mut [f64]) {
        let mut g = [0.0; MAX_N * MAX_M];
        self.f(x, out);
        self.g(x, &mut g);
        for i in 0..self.n {
            let mut acc = 0.0;
            for j in 0..self.m {
                acc += g[i * self.m + j] * u[j];
            }
            out[i] += acc;
        }
    }

    /// Running cost U(x, u) = xᵀQx + uᵀRu.
    #[inline]
    pub fn running_cost(&self, x: &[f64], u: &[f64]) -> f64 {
        quad(&self.q, x) + quad(&self.r, u)
    }

    /// Linearisation at the origin: A = ∂f/∂x(0) (central differences), B = g(0).
    pub fn linearize(&self) -> (DMatrix<f64>, DMatrix<f64>) {
        if let Dynamics::Linear { a, b } = &self.dynamics {
            return (a.clone(), b.clone());
        }
        let zero = vec![0.0; self.n];
        (self.jacobian_f(&zero), self.g_matrix(&zero))
    }

    /// ∂f/∂x at x by central differences (step 1e-6).
    pub fn jacobian_f(&self, x: &[f64]) -> DMatrix<f64> {
        let n = self.n;
        let mut a = DMatrix::zeros(n, n);
        let (mut xp, mut xm) = (x.to_vec(), x.to_vec());
        let (mut fp, mut fm) = (vec![0.0; n], vec![0.0; n]);
        let h = 1e-6;
        for j in 0..n {
            xp[j] = x[j] + h;
            xm[j] = x[j] - h;
            self.f(&xp, &mut fp);
            self.f(&xm, &mut fm);
            for i in 0..n {
                a[(i, j)] = (fp[i] - fm[i]) / (2.0 * h);
            }
            xp[j] = x[j];
            xm[j] = x[j];
        }
        a
    }

    /// g(x) as an n × m matrix.
    pub fn g_matrix(&self, x: &[f64]) -> DMatrix<f64> {
        let mut g = vec![0.0; self.n * self.m];
        self.g(x, &mut g);
        DMatrix::from_row_slice(self.n, self.m, &g)
    }

    /// The default region Ω: the box spanned by |x0| (each half-width at least 1e-3).
    pub fn default_region(&self) -> Vec<f64> {
        self.x0.iter().map(|v| v.abs().max(1e-3)).collect()
    }
}

/// xᵀ M x.
#[inline]
pub fn quad(m: &DMatrix<f64>, x: &[f64]) -> f64 {
    let n = x.len();
    let mut acc = 0.0;
    for i in 0..n {
        let mut row = 0.0;
        for j in 0..n {
            row += m[(i, j)] * x[j];
        }
        acc += x[i] * row;
    }
    acc
}

// ---- plant files -------------------------------------------------------------------------

/// A TOML plant file (SPEC section 4).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PlantFile {
    /// Name printed in reports.
    name: String,
    /// Initial state.
    x0: Vec<f64>,
    /// Run length, s (default 50).
    t_end: Option<f64>,
    /// Nonlinear dynamics as expressions.
    dynamics: Option<DynamicsFile>,
    /// Linear dynamics.
    linear: Option<LinearFile>,
    /// Cost weights.
    cost: Option<CostFile>,
    /// Critic settings.
    critic: Option<CriticFile>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct DynamicsFile {
    f: Vec<String>,
    g: Vec<Vec<String>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct LinearFile {
    a: Vec<Vec<f64>>,
    b: Vec<Vec<f64>>,
}

#[derive(Debug, Deserialize)]
#[serde(untagged)]
enum Weight {
    Diag(Vec<f64>),
    Full(Vec<Vec<f64>>),
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CostFile {
    q: Option<Weight>,
    r: Option<Weight>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CriticFile {
    w0: Option<Vec<f64>>,
    l_c: Option<f64>,
    l_eps: Option<f64>,
    gamma: Option<f64>,
}

fn finite(field: &str, v: &[f64]) -> Result<(), ConfigError> {
    if let Some(bad) = v.iter().find(|x| !x.is_finite()) {
        return Err(ConfigError::invalid(field, format!("must be finite, got {bad}")));
    }
    Ok(())
}

fn matrix(field: &str, rows: &[Vec<f64>], nr: usize, nc: usize) -> Result<DMatrix<f64>, ConfigError> {
    if rows.len() != nr || rows.iter().any(|r| r.len() != nc) {
        let got_c = rows.first().map_or(0, Vec::len);
        return Err(ConfigError::invalid(
            field,
            format!("expected {nr}×{nc}, got {}×{got_c}", rows.len()),
        ));
    }
    let flat: Vec<f64> = rows.iter().flatten().cloned().collect();
    finite(field, &flat)?;
    Ok(DMatrix::from_row_slice(nr, nc, &flat))
}

fn weight(field: &str, w: Option<&Weight>, size: usize) -> Result<DMatrix<f64>, ConfigError> {
    let m = match w {
        None => DMatrix::identity(size, size),
        Some(Weight::Diag(d)) => {
            if d.len() != size {
                return Err(ConfigError::invalid(
                    field,
                    format!("expected {size} diagonal entries, got {}", d.len()),
                ));
            }
            finite(field, d)?;
            DMatrix::from_diagonal(&nalgebra::DVector::from_column_slice(d))
        }
        Some(Weight::Full(rows)) => matrix(field, rows, size, size)?,
    };
    if !crate::linalg::is_spd(&m) {
        return Err(ConfigError::invalid(field, "must be symmetric positive definite"));
    }
    Ok(m)
}

impl PlantFile {
    fn build(self) -> Result<Plant, ConfigError> {
        let n = self.x0.len();
        if n == 0 || n > MAX_N {
            return Err(ConfigError::invalid("x0", format!("needs 1..={MAX_N} states, got {n}")));
        }
        finite("x0", &self.x0)?;
        let (dynamics, m) = match (self.dynamics, self.linear) {
            (Some(_), Some(_)) => {
                return Err(ConfigError::invalid(
                    "dynamics",
                    "give either [dynamics] or [linear], not both",
                ))
            }
            (None, None) => return Err(ConfigError::invalid("dynamics", "missing: give [dynamics] or [linear]")),
            (None, Some(lin)) => {
                let m = lin.b.first().map_or(0, Vec::len);
                if m == 0 || m > MAX_M {
                    return Err(ConfigError::invalid(
                        "linear.b",
                        format!("needs 1..={MAX_M} input columns, got {m}"),
                    ));
                }
                let a = matrix("linear.a", &lin.a, n, n)?;
                let b = matrix("linear.b", &lin.b, n, m)?;
                (Dynamics::Linear { a, b }, m)
            }
            (Some(d), None) => {
                if d.f.len() != n {
                    return Err(ConfigError::invalid(
                        "dynamics.f",
                        format!("expected {n} expressions (one per state of x0), got {}", d.f.len()),
                    ));
                }
                let m = d.g.first().map_or(0, Vec::len);
                if d.g.len() != n || m == 0 || m > MAX_M || d.g.iter().any(|r| r.len() != m) {
                    return Err(ConfigError::invalid(
                        "dynamics.g",
                        format!("expected {n} rows of 1..={MAX_M} equal columns, got {} rows", d.g.len()),
                    ));
                }
                let f =
                    d.f.iter()
                        .enumerate()
                        .map(|(i, s)| CompiledExpr::compile(s, n, &format!("dynamics.f[{i}]")))
                        .collect::<Result<Vec<_>, _>>()?;
                let g =
                    d.g.iter()
                        .enumerate()
                        .flat_map(|(i, row)| row.iter().enumerate().map(move |(j, s)| (i, j, s)))
                        .map(|(i, j, s)| CompiledExpr::compile(s, n, &format!("dynamics.g[{i}][{j}]")))
                        .collect::<Result<Vec<_>, _>>()?;
                (Dynamics::Expr(Box::new(ExprDynamics { f, g })), m)
            }
        };
        let cost = self.cost.unwrap_or(CostFile { q: None, r: None });
        let q = weight("cost.q", cost.q.as_ref(), n)?;
        let r = weight("cost.r", cost.r.as_ref(), m)?;
        let r_inv = r
            .clone()
            .try_inverse()
            .ok_or_else(|| ConfigError::invalid("cost.r", "not invertible"))?;
        let l = n * (n + 1) / 2;
        let critic = self.critic.unwrap_or(CriticFile {
            w0: None,
            l_c: None,
            l_eps: None,
            gamma: None,
        });
        let w0 = match critic.w0 {
            Some(w) if w.len() != l => {
                return Err(ConfigError::invalid(
                    "critic.w0",
                    format!("expected {l} weights (quadratic basis of {n} states), got {}", w.len()),
                ))
            }
            Some(w) => {
                finite("critic.w0", &w)?;
                w
            }
            None => vec![0.0; l],
        };
        let positive = |field: &str, v: Option<f64>, default: f64| -> Result<f64, ConfigError> {
            let v = v.unwrap_or(default);
            if !(v.is_finite() && v > 0.0) {
                return Err(ConfigError::invalid(
                    field,
                    format!("must be a positive number, got {v}"),
                ));
            }
            Ok(v)
        };
        let t_end_s = positive("t_end", self.t_end, 50.0)?;
        let defaults = PlantDefaults {
            w0,
            l_c: positive("critic.l_c", critic.l_c, 0.4)?,
            l_eps: positive("critic.l_eps", critic.l_eps, 0.4)?,
            gamma: positive("critic.gamma", critic.gamma, 0.5)?,
            lambda: 0.1,
            delta: 0.7,
            t_end_s,
            period_s: 0.05,
            n_band: vec![0.5; n],
            paper_basis: false,
            train_region: None,
        };
        if self.name.trim().is_empty() {
            return Err(ConfigError::invalid("name", "must not be empty"));
        }
        let plant = Plant {
            name: self.name,
            n,
            m,
            x0: self.x0,
            q,
            r,
            r_inv,
            dynamics,
            defaults,
            preset: false,
        };
        // Evaluate once at x0 so an expression that is undefined there (ln(x1) at 0) fails now.
        let mut fx = vec![0.0; n];
        plant.f(&plant.x0, &mut fx);
        if let Some(i) = fx.iter().position(|v| !v.is_finite()) {
            return Err(ConfigError::invalid(format!("dynamics.f[{i}]"), "is not finite at x0"));
        }
        Ok(plant)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pendulum_coefficients_match_the_paper() {
        match Plant::pendulum().dynamics {
            Dynamics::Pendulum { a, b, c } => {
                assert!((a - 11.025).abs() < 1e-12);
                assert!((b - 1.0125).abs() < 1e-12);
                assert!((c - 5.0625).abs() < 1e-12);
            }
            _ => unreachable!(),
        }
    }

    #[test]
    fn expression_plant_matches_the_native_pendulum() {
        let text = r#"
name = "pendulum-expr"
x0 = [1.0, -1.0]
[dynamics]
f = ["x2", "-11.025*sin(x1) - 1.0125*x2"]
g = [["0"], ["5.0625"]]
"#;
        let p = Plant::from_toml(text).unwrap();
        let native = Plant::pendulum();
        let x = [0.3, -0.7];
        let (mut a, mut b) = ([0.0; 2], [0.0; 2]);
        p.xdot(&x, &[0.2], &mut a);
        native.xdot(&x, &[0.2], &mut b);
        assert!((a[0] - b[0]).abs() < 1e-12 && (a[1] - b[1]).abs() < 1e-12);
        let (la, _) = p.linearize();
        assert!((la[(1, 0)] + 11.025).abs() < 1e-6);
    }

    #[test]
    fn variables_beyond_x9_map_correctly() {
        // exmex sorts variable names as strings (x10 < x2); the gather table must undo that.
        let f: Vec<String> = (1..=8).map(|i| format!("x{}", 9 - i)).collect();
        let g: Vec<Vec<String>> = (0..8).map(|_| vec!["1".to_string()]).collect();
        let text = format!(
            "name = \"perm\"\nx0 = [1,2,3,4,5,6,7,8]\n[dynamics]\nf = {:?}\ng = {:?}\n",
            f, g
        );
        let p = Plant::from_toml(&text).unwrap();
        let x: Vec<f64> = (1..=8).map(f64::from).collect();
        let mut out = [0.0; 8];
        p.f(&x, &mut out);
        assert_eq!(out.to_vec(), (1..=8).rev().map(f64::from).collect::<Vec<_>>());
    }
}
