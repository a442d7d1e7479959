//! Policy iteration (paper Algorithm 1) against closed-form optima: the CARE of linear plants
//! and of the pendulum's linearisation, and two nonlinear systems whose optimal value
//! function is known exactly.

use kairos_core::basis::Basis;
use kairos_core::riccati::{care, care_residual};
use kairos_core::train::{hjb_residual, lqr_gain, policy_iteration, training_states, InitPolicy, TrainOptions};
use kairos_core::Plant;

/// The options `kairos train --region R` uses (config.rs), for an n-state plant.
fn opts(half: f64, n: usize, init: InitPolicy, w0: Vec<f64>) -> TrainOptions {
    TrainOptions {
        half: vec![half; n],
        states: 1000,
        max_iterations: 50,
        tolerance: 1e-9,
        seed: 1,
        init,
        w0,
    }
}

/// Elementwise: relative error ≤ `rel` where |want| > 1e-6, absolute ≤ `abs` elsewhere.
fn assert_close(what: &str, got: &[f64], want: &[f64], rel: f64, abs: f64) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (k, (g, w)) in got.iter().zip(want).enumerate() {
        let ok = if w.abs() > 1e-6 {
            ((g - w) / w).abs() <= rel
        } else {
            (g - w).abs() <= abs
        };
        assert!(
            ok,
            "{what}: weight {k} is {g}, want {w} (rel {rel}, abs {abs})\n got  {got:?}\n want {want:?}"
        );
    }
}

/// The CARE of the plant's linearisation, in basis weights.
fn care_weights(plant: &Plant) -> Vec<f64> {
    let (a, b) = plant.linearize();
    let p = care(&a, &b, &plant.q, &plant.r).expect("stabilisable");
    assert!(care_residual(&a, &b, &plant.q, &plant.r, &p) < 1e-8 * (1.0 + p.amax()));
    Basis::quadratic(plant.n).weights_of(&p)
}

// ---- pendulum -----------------------------------------------------------------------------

#[test]
fn pendulum_small_region_recovers_the_riccati_weights() {
    let plant = Plant::pendulum();
    let basis = Basis::quadratic(2);
    let reference = [2.1078, 0.0864, 0.1701]; // CARE of the linearisation: [P11, 2 P12, P22] (README.md, training table)
    let riccati = care_weights(&plant);
    assert_close("CARE vs reference", &riccati, &reference, 5e-4, 0.0);
    let r = policy_iteration(
        &plant,
        &basis,
        &opts(0.05, 2, InitPolicy::Auto, plant.defaults.w0.clone()),
    )
    .unwrap();
    assert!(r.converged, "did not converge: {r:?}");
    assert!((2..=8).contains(&r.iterations), "iterations {}", r.iterations);
    assert_eq!(r.init, "lqr");
    assert_close("PI vs reference", &r.weights, &reference, 0.01, 0.0);
    assert_close("PI vs CARE", &r.weights, &riccati, 0.01, 0.0);
    assert!(r.hjb_residual < 1e-3, "hjb_residual {}", r.hjb_residual);
}

#[test]
fn pendulum_from_the_paper_w0_reaches_the_same_optimum() {
    // The paper's W0 is an admissible (if poor) start; PI must still land on the optimum.
    let plant = Plant::pendulum();
    let basis = Basis::quadratic(2);
    let r = policy_iteration(
        &plant,
        &basis,
        &opts(0.05, 2, InitPolicy::W0, plant.defaults.w0.clone()),
    )
    .unwrap();
    assert_eq!(r.init, "w0");
    assert!(r.converged);
    assert_close("PI from W0", &r.weights, &care_weights(&plant), 0.01, 0.0);
    // The paper's W0 itself is far from satisfying the HJB equation; the optimum nearly does.
    let states = training_states(&opts(0.05, 2, InitPolicy::Auto, vec![]));
    let bad = hjb_residual(&plant, &basis, &plant.defaults.w0, &states);
    let good = hjb_residual(&plant, &basis, &r.weights, &states);
    assert!(
        bad > 0.1 && good < 1e-3 && good < bad / 100.0,
        "residual W0 {bad}, PI {good}"
    );
}

#[test]
fn pendulum_wide_region_stays_near_the_riccati_weights() {
    // Over [−1, 1]² the sine bends V*, so PI leaves the CARE solution, but not by much
    // (README.md's trigger table uses these weights).
    let plant = Plant::pendulum();
    let r = policy_iteration(&plant, &Basis::quadratic(2), &opts(1.0, 2, InitPolicy::Auto, vec![])).unwrap();
    assert!(r.converged);
    assert_close("PI [−1,1]²", &r.weights, &care_weights(&plant), 0.1, 0.0);
    assert!(
        r.hjb_residual > 1e-3 && r.hjb_residual < 0.2,
        "hjb_residual {}",
        r.hjb_residual
    );
}

#[test]
fn training_is_deterministic() {
    let plant = Plant::pendulum();
    let o = opts(1.0, 2, InitPolicy::Auto, vec![]);
    let a = policy_iteration(&plant, &Basis::quadratic(2), &o).unwrap();
    let b = policy_iteration(&plant, &Basis::quadratic(2), &o).unwrap();
    let bits = |w: &[f64]| w.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&a.weights), bits(&b.weights));
}

#[test]
fn too_few_states_is_rank_deficient() {
    let plant = Plant::pendulum();
    let mut o = opts(1.0, 2, InitPolicy::Auto, vec![]);
    o.states = 2;
    let e = policy_iteration(&plant, &Basis::quadratic(2), &o).unwrap_err();
    assert!(e.to_string().starts_with("--states:"), "{e}");
}

#[test]
fn crane_small_region_lands_near_the_riccati_weights() {
    // docs/method.md, "Basis": with the full 10-term basis PI lands within 2% of the CARE solution.
    // That holds near the origin (±0.1 here). Over the default region (the box of |x0|,
    // swing angle up to 0.8 rad) the quadratic fit is poor and PI ends on a far-off
    // (indefinite) V; see the report.
    let plant = Plant::crane();
    let r = policy_iteration(&plant, &Basis::quadratic(4), &opts(0.1, 4, InitPolicy::Auto, vec![])).unwrap();
    assert!(r.converged);
    assert_close("crane PI ±0.1", &r.weights, &care_weights(&plant), 0.02, 1e-3);
}

// ---- linear plants: PI must reproduce the CARE --------------------------------------------

struct Linear {
    toml: &'static str,
    n: usize,
    init: InitPolicy,
}

const LINEAR: &[Linear] = &[
    // n = 1, unstable, scalar q and r.
    Linear {
        toml: r#"
name = "scalar-unstable"
x0 = [1.0]
[linear]
a = [[1.0]]
b = [[1.0]]
[cost]
q = [3.0]
r = [0.5]
"#,
        n: 1,
        init: InitPolicy::Auto,
    },
    // n = 2, unstable (eigenvalues 1, −2), full Q.
    Linear {
        toml: r#"
name = "second-order-unstable"
x0 = [1.0, -1.0]
[linear]
a = [[0.0, 1.0], [2.0, -1.0]]
b = [[0.0], [1.0]]
[cost]
q = [[2.0, 0.5], [0.5, 1.0]]
r = [0.3]
"#,
        n: 2,
        init: InitPolicy::Auto,
    },
    // n = 3, unstable chain of integrators with feedback, diagonal Q.
    Linear {
        toml: r#"
name = "third-order-unstable"
x0 = [1.0, 0.0, -1.0]
[linear]
a = [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, -2.0, 0.5]]
b = [[0.0], [0.0], [1.0]]
[cost]
q = [1.0, 2.0, 3.0]
r = [2.0]
"#,
        n: 3,
        init: InitPolicy::Auto,
    },
    // n = 4, m = 2, unstable, full R (the riccati.rs test plant).
    Linear {
        toml: r#"
name = "four-two-unstable"
x0 = [1.0, 0.0, -1.0, 0.5]
[linear]
a = [[0.0, 1.0, 0.0, 0.0], [2.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0], [1.0, 0.0, 3.0, -0.5]]
b = [[0.0, 0.0], [1.0, 0.0], [0.0, 0.0], [0.0, 1.0]]
[cost]
r = [[1.0, 0.2], [0.2, 2.0]]
"#,
        n: 4,
        init: InitPolicy::Auto,
    },
    // n = 5, m = 2, stable and coupled: PI from u = 0 (Kleinman's iteration, many steps).
    Linear {
        toml: r#"
name = "five-two-stable"
x0 = [1.0, 1.0, 1.0, 1.0, 1.0]
[linear]
a = [[-0.5, 1.0, 0.0, 0.0, 0.0], [-1.0, -0.2, 0.3, 0.0, 0.0], [0.0, 0.0, -1.0, 2.0, 0.0], [0.0, 0.0, -2.0, -0.1, 0.5], [0.1, 0.0, 0.0, 0.0, -3.0]]
b = [[0.0, 0.0], [1.0, 0.0], [0.0, 0.0], [0.0, 1.0], [0.5, 0.5]]
[cost]
q = [4.0, 1.0, 0.5, 2.0, 1.0]
r = [0.1, 3.0]
"#,
        n: 5,
        init: InitPolicy::Zero,
    },
];

#[test]
fn linear_plants_match_the_care() {
    for case in LINEAR {
        let plant = Plant::from_toml(case.toml).unwrap();
        assert_eq!(plant.n, case.n);
        let want = care_weights(&plant);
        let r = policy_iteration(
            &plant,
            &Basis::quadratic(plant.n),
            &opts(1.0, plant.n, case.init, vec![]),
        )
        .unwrap();
        assert!(r.converged, "{}: not converged", plant.name);
        assert_close(&plant.name, &r.weights, &want, 5e-3, 1e-6);
        assert!(r.hjb_residual < 1e-8, "{}: hjb_residual {}", plant.name, r.hjb_residual);
    }
}

#[test]
fn linear_plants_match_the_care_from_a_detuned_start() {
    // W0 = weights of 2P* is admissible (any gain βK, β ≥ ½, keeps xᵀP*x a Lyapunov
    // function), but not optimal: PI must walk to P* (Kleinman 1968).
    for case in LINEAR {
        let plant = Plant::from_toml(case.toml).unwrap();
        let basis = Basis::quadratic(plant.n);
        let want = care_weights(&plant);
        let w0: Vec<f64> = want.iter().map(|w| 2.0 * w).collect();
        let r = policy_iteration(&plant, &basis, &opts(1.0, plant.n, InitPolicy::W0, w0)).unwrap();
        assert!(
            r.converged && r.iterations >= 3,
            "{}: {} iterations",
            plant.name,
            r.iterations
        );
        assert_close(&plant.name, &r.weights, &want, 5e-3, 1e-6);
    }
}

#[test]
fn scalar_plant_matches_the_closed_form() {
    // ẋ = a x + b u, cost q x² + r u²: p = r (a + √(a² + b² q / r)) / b².
    let plant = Plant::from_toml(LINEAR[0].toml).unwrap();
    let (a, b, q, r) = (1.0f64, 1.0f64, 3.0f64, 0.5f64);
    let p = r * (a + (a * a + b * b * q / r).sqrt()) / (b * b);
    let t = policy_iteration(&plant, &Basis::quadratic(1), &opts(1.0, 1, InitPolicy::Auto, vec![])).unwrap();
    assert!((t.weights[0] - p).abs() < 1e-9 * p, "{} vs {p}", t.weights[0]);
    let (k, _) = lqr_gain(&plant).unwrap();
    assert!((k[(0, 0)] - b * p / r).abs() < 1e-9 * p);
}

#[test]
fn zero_policy_on_an_unstable_plant_is_refused() {
    let plant = Plant::from_toml(LINEAR[1].toml).unwrap();
    let e = policy_iteration(&plant, &Basis::quadratic(2), &opts(1.0, 2, InitPolicy::Zero, vec![])).unwrap_err();
    assert!(e.to_string().starts_with("--init:"), "{e}");
}

// ---- nonlinear plants with closed-form V* ---------------------------------------------------

/// Vamvoudakis & Lewis, "Online actor–critic algorithm to solve the continuous-time infinite
/// horizon optimal control problem", Automatica 46(5), 2010, Example 2 (constructed by the
/// converse HJB method of Nevistić & Primbs 1996): Q = I, R = 1, V*(x) = ½x1² + x2²,
/// u*(x) = −(cos(2x1) + 2) x2.
const VAMVOUDAKIS_LEWIS_2010: &str = r#"
name = "vamvoudakis-lewis-2010"
x0 = [1.0, -1.0]
[dynamics]
f = ["-x1 + x2", "-0.5*x1 - 0.5*x2*(1 - (cos(2*x1)+2)^2)"]
g = [["0"], ["cos(2*x1)+2"]]
"#;

/// Vrabie & Lewis, "Neural network approach to continuous-time direct adaptive optimal
/// control for partially unknown nonlinear systems", Neural Networks 22(3), 2009, Section 5.2:
/// Q = I, R = 1, V*(x) = ½x1² + x2², u*(x) = −sin(x1) x2. g(0) = 0: the linearisation is not
/// stabilisable through u, but it is stable, so PI starts from the zero-gain LQR of a stable A.
const VRABIE_LEWIS_2009: &str = r#"
name = "vrabie-lewis-2009"
x0 = [1.0, -1.0]
[dynamics]
f = ["-x1 + x2", "-0.5*(x1 + x2) + 0.5*x2*sin(x1)^2"]
g = [["0"], ["sin(x1)"]]
"#;

#[test]
fn expression_syntax_means_what_the_papers_write() {
    // `sin(x1)^2` must be (sin x1)², not sin(x1²); `(cos(2*x1)+2)^2` likewise.
    let x = [0.7, -0.3];
    let mut f = [0.0; 2];
    let vl = Plant::from_toml(VRABIE_LEWIS_2009).unwrap();
    vl.f(&x, &mut f);
    let want = -0.5 * (x[0] + x[1]) + 0.5 * x[1] * x[0].sin().powi(2);
    assert!((f[1] - want).abs() < 1e-14, "{} vs {want}", f[1]);
    let va = Plant::from_toml(VAMVOUDAKIS_LEWIS_2010).unwrap();
    va.f(&x, &mut f);
    let c = (2.0 * x[0]).cos() + 2.0;
    let want = -0.5 * x[0] - 0.5 * x[1] * (1.0 - c * c);
    assert!((f[1] - want).abs() < 1e-14, "{} vs {want}", f[1]);
    let g = va.g_matrix(&x);
    assert!((g[(1, 0)] - c).abs() < 1e-14 && g[(0, 0)] == 0.0);
}

#[test]
fn nonlinear_plants_with_known_value_functions_are_recovered() {
    for text in [VAMVOUDAKIS_LEWIS_2010, VRABIE_LEWIS_2009] {
        let plant = Plant::from_toml(text).unwrap();
        let basis = Basis::quadratic(2);
        let r = policy_iteration(&plant, &basis, &opts(1.0, 2, InitPolicy::Auto, vec![])).unwrap();
        assert!(r.converged, "{}: not converged", plant.name);
        assert_close(&plant.name, &r.weights, &[0.5, 0.0, 1.0], 0.01, 1e-3);
        // V* lies in the span of the basis, so the HJB equation holds to rounding error.
        assert!(r.hjb_residual < 1e-9, "{}: hjb_residual {}", plant.name, r.hjb_residual);
        // The first evaluation (of a linear initial policy) is not yet the optimum: PI worked.
        let first = &r.history[0];
        assert!(
            (first[0] - 0.5).abs() > 0.01 || (first[2] - 1.0).abs() > 0.01,
            "{}: {first:?}",
            plant.name
        );
        // And the exact weights satisfy the HJB equation on fresh states too.
        let fresh = training_states(&TrainOptions {
            seed: 99,
            ..opts(1.0, 2, InitPolicy::Auto, vec![])
        });
        assert!(hjb_residual(&plant, &basis, &[0.5, 0.0, 1.0], &fresh) < 1e-12);
    }
}

#[test]
fn optimal_control_of_the_vamvoudakis_lewis_plant_is_closed_form() {
    // û from W* = [0.5, 0, 1] must be u* = −(cos 2x1 + 2) x2.
    let plant = Plant::from_toml(VAMVOUDAKIS_LEWIS_2010).unwrap();
    let basis = Basis::quadratic(2);
    for x in [[0.3, -0.8], [-1.0, 0.4], [0.9, 0.9]] {
        let mut u = [0.0];
        basis.control(&plant, &[0.5, 0.0, 1.0], &x, &mut u);
        let want = -((2.0 * x[0]).cos() + 2.0) * x[1];
        assert!((u[0] - want).abs() < 1e-14, "{} vs {want}", u[0]);
    }
}

/// A `[linear]` plant file of A = `a` (n × n) and B = a column of `b`, x0 = ½ everywhere.
fn linear_file(name: &str, a: &nalgebra::DMatrix<f64>, b: f64) -> String {
    let n = a.nrows();
    let row = |i: usize| {
        format!(
            "[{}]",
            (0..n)
                .map(|j| format!("{:?}", a[(i, j)]))
                .collect::<Vec<_>>()
                .join(", ")
        )
    };
    let rows: Vec<String> = (0..n).map(row).collect();
    let bs = vec![format!("[{b:?}]"); n];
    let x0 = vec!["0.5"; n];
    format!(
        "name = \"{name}\"\nx0 = [{}]\n[linear]\na = [{}]\nb = [{}]\n",
        x0.join(", "),
        rows.join(", "),
        bs.join(", ")
    )
}

#[test]
fn repeated_eigenvalues_train_to_the_closed_form_quickly() {
    // `[linear] a = −I₈`, b = ones: the LQR start's CARE and the Hurwitz tests used to spin at
    // 100 % CPU in nalgebra's Schur iteration. P = ½I − (1/32)·11ᵀ
    // (core/src/riccati.rs, repeated_eigenvalues_solve_to_the_closed_form).
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let text = linear_file("minus-identity-8", &-nalgebra::DMatrix::<f64>::identity(8, 8), 1.0);
        let plant = Plant::from_toml(&text).unwrap();
        let r = policy_iteration(&plant, &Basis::quadratic(8), &opts(0.5, 8, InitPolicy::Auto, vec![]));
        tx.send(r.map(|r| (r.converged, r.weights, r.init))).ok()
    });
    let (converged, w, init) = rx
        .recv_timeout(std::time::Duration::from_secs(10))
        .expect("policy iteration on −I₈ returns within 10 s")
        .unwrap();
    let p = nalgebra::DMatrix::<f64>::identity(8, 8) * 0.5 - nalgebra::DMatrix::from_element(8, 8, 1.0 / 32.0);
    assert!(converged);
    assert_eq!(init, "lqr");
    assert_close("−I₈", &w, &Basis::quadratic(8).weights_of(&p), 1e-6, 1e-9);
}

#[test]
fn long_integrator_chains_converge_to_the_care() {
    // x_i' = x_{i+1}, x_n' = u: controllable, and its value weights span six decades (‖W‖ from
    // 2·10⁴ at n = 10 to 1.7·10⁷ at n = 16). n = 15, 16 were refused as rank deficient (one term
    // short at the singular-value threshold, whatever --states, --region, --init) and
    // n = 11..14 ended "not converged" after 50 iterations with the weights at the CARE to
    // 10⁻¹¹: the stop test ‖ΔW‖ ≤ 10⁻⁹ was absolute.
    for n in 10..=16 {
        let a = nalgebra::DMatrix::from_fn(n, n, |i, j| if j == i + 1 { 1.0 } else { 0.0 });
        let mut text = linear_file(&format!("chain-{n}"), &a, 0.0);
        let last_b = format!("[{}[1.0]]", "[0.0], ".repeat(n - 1));
        text = text.replace(&format!("[{}]", vec!["[0.0]"; n].join(", ")), &last_b);
        let plant = Plant::from_toml(&text).unwrap();
        let want = care_weights(&plant);
        let r = policy_iteration(&plant, &Basis::quadratic(n), &opts(0.5, n, InitPolicy::Auto, vec![]))
            .unwrap_or_else(|e| panic!("n = {n}: {e}"));
        assert!(r.converged, "n = {n}: not converged after {} iterations", r.iterations);
        assert!(r.iterations < 50, "n = {n}: {} iterations", r.iterations);
        assert_close(&plant.name, &r.weights, &want, 1e-6, 1e-6);
    }
}
