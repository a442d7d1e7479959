//! Property tests of the plant-file parser: generated and mutated TOML plant files and
//! expression strings never panic and never take more than 2 s; what parses evaluates to
//! numbers (or NaN) without panicking. Hand-written cases cover the errors we thought of;
//! these cover the inputs we did not.

use std::sync::mpsc;
use std::time::Duration;

use kairos_core::{ConfigError, Plant};
use proptest::prelude::*;

/// Run `f` on a watchdog: fail the case if it panics or takes more than 2 s.
fn within_2s<T: Send + 'static>(what: String, f: impl FnOnce() -> T + Send + 'static) -> T {
    let (tx, rx) = mpsc::channel();
    let worker = std::thread::spawn(move || {
        let _ = tx.send(f());
    });
    match rx.recv_timeout(Duration::from_secs(2)) {
        Ok(v) => {
            let _ = worker.join();
            v
        }
        Err(mpsc::RecvTimeoutError::Disconnected) => {
            let _ = worker.join();
            panic!("panicked on: {what}")
        }
        Err(mpsc::RecvTimeoutError::Timeout) => panic!("took over 2 s on: {what}"),
    }
}

/// Parse, and if it parses, evaluate f and g and linearise: nothing may panic.
fn exercise(text: String) -> Result<(), ConfigError> {
    let p = Plant::from_toml(&text)?;
    let (n, m) = (p.n, p.m);
    let mut f = vec![0.0; n];
    let mut g = vec![0.0; n * m];
    for x in [vec![0.0; n], p.x0.clone(), vec![0.5; n], vec![-3.0; n]] {
        p.f(&x, &mut f);
        p.g(&x, &mut g);
        let mut xd = vec![0.0; n];
        p.xdot(&x, &vec![1.0; m], &mut xd);
    }
    let _ = p.linearize();
    Ok(())
}

fn toml_str(s: &str) -> String {
    let mut out = String::from("\"");
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if c.is_control() => out.push_str(&format!("\\u{:04X}", c as u32)),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

fn number() -> impl Strategy<Value = String> {
    prop_oneof![
        (0u32..1000).prop_map(|v| v.to_string()),
        (0u32..100, 0u32..1000).prop_map(|(a, b)| format!("{a}.{b}")),
        (0u32..10, -400i32..400).prop_map(|(a, e)| format!("{a}e{e}")),
        (0u32..10, 0u32..99, -30i32..30).prop_map(|(a, b, e)| format!("{a}.{b}E{e:+}")),
        Just(".5".to_string()),
        Just("1.".to_string()),
        Just("1..2".to_string()),
        Just("2e".to_string()),
        Just("3e+".to_string()),
        Just("1e309".to_string()),
    ]
}

fn leaf() -> impl Strategy<Value = String> {
    prop_oneof![
        6 => (1usize..9).prop_map(|i| format!("x{i}")),
        1 => prop_oneof![Just("x0"), Just("x9"), Just("x10"), Just("y")].prop_map(str::to_string),
        6 => number(),
        1 => Just("PI".to_string()),
        1 => "[a-z]{1,4}",
    ]
}

fn expression() -> impl Strategy<Value = String> {
    leaf().prop_recursive(4, 32, 3, |inner| {
        let op = prop_oneof![
            6 => prop_oneof![Just("+"), Just("-"), Just("*"), Just("/"), Just("^")],
            1 => prop_oneof![Just(""), Just("**"), Just(" "), Just("%")],
        ];
        let func = prop_oneof![
            8 => prop_oneof![
                Just("sin"),
                Just("cos"),
                Just("tan"),
                Just("exp"),
                Just("ln"),
                Just("sqrt"),
                Just("abs"),
                Just("tanh"),
                Just("-"),
                Just(""),
            ],
            1 => prop_oneof![Just("signum"), Just("foo"), Just("sin sin")],
        ];
        prop_oneof![
            4 => (inner.clone(), op, inner.clone()).prop_map(|(a, o, b)| format!("{a}{o}{b}")),
            3 => (func, inner.clone()).prop_map(|(f, a)| format!("{f}({a})")),
            1 => inner.clone().prop_map(|a| format!("({a}")),
            1 => inner.prop_map(|a| format!("-({a})")),
        ]
    })
}

/// An expression, sometimes (one in three) with a random character inserted or removed.
fn mutated_expression() -> impl Strategy<Value = String> {
    (expression(), any::<prop::sample::Index>(), any::<char>(), 0u8..6).prop_map(|(e, at, c, how)| {
        let mut chars: Vec<char> = e.chars().collect();
        let i = at.index(chars.len() + 1);
        match how {
            0 => chars.insert(i, c),
            1 if !chars.is_empty() => {
                chars.remove(i.min(chars.len() - 1));
            }
            _ => {}
        }
        chars.into_iter().collect()
    })
}

fn float() -> impl Strategy<Value = String> {
    prop_oneof![
        6 => (-10.0f64..10.0).prop_map(|v| format!("{v:?}")),
        1 => Just("nan".to_string()),
        1 => Just("inf".to_string()),
        1 => Just("-inf".to_string()),
        1 => Just("1e300".to_string()),
        1 => Just("1e-300".to_string()),
        1 => Just("0.0".to_string()),
        1 => Just("1e200".to_string()),
        1 => Just("2e154".to_string()),
    ]
}

fn floats(len: std::ops::Range<usize>) -> impl Strategy<Value = String> {
    prop::collection::vec(float(), len).prop_map(|v| format!("[{}]", v.join(", ")))
}

fn matrix(rows: std::ops::Range<usize>, cols: std::ops::Range<usize>) -> impl Strategy<Value = String> {
    prop::collection::vec(floats(cols), rows).prop_map(|v| format!("[{}]", v.join(", ")))
}

fn quoted(v: &[String]) -> String {
    format!("[{}]", v.iter().map(|s| toml_str(s)).collect::<Vec<_>>().join(", "))
}

/// `[dynamics]` of n states and m inputs (sometimes of other dimensions), `[linear]`, or none.
fn dynamics(n: usize, m: usize) -> impl Strategy<Value = String> {
    let dims = prop_oneof![4 => Just((n, m)), 1 => (0usize..5, 0usize..4)];
    let exprs = dims.prop_flat_map(|(fn_, gm)| {
        (
            prop::collection::vec(mutated_expression(), fn_),
            prop::collection::vec(prop::collection::vec(mutated_expression(), gm), fn_),
        )
    });
    prop_oneof![
        6 => exprs.prop_map(|(f, g)| {
            let g: Vec<String> = g.iter().map(|row| quoted(row)).collect();
            format!("[dynamics]\nf = {}\ng = [{}]\n", quoted(&f), g.join(", "))
        }),
        2 => (matrix(n..n + 1, n..n + 1), matrix(n..n + 1, m..m + 1))
            .prop_map(|(a, b)| format!("[linear]\na = {a}\nb = {b}\n")),
        1 => (matrix(0..4, 0..4), matrix(0..4, 0..3)).prop_map(|(a, b)| format!("[linear]\na = {a}\nb = {b}\n")),
        1 => Just(String::new()),
    ]
}

/// A plant file: mostly well-formed, with random dimensions, values and sections.
fn plant_file() -> impl Strategy<Value = String> {
    (1usize..5, 1usize..3).prop_flat_map(|(n, m)| {
        let x0 = prop_oneof![
            4 => prop::collection::vec(-2.0f64..2.0, n)
                .prop_map(|v| format!("[{}]", v.iter().map(|x| format!("{x:?}")).collect::<Vec<_>>().join(", "))),
            1 => floats(0..5),
        ];
        let weight = |k: usize| prop_oneof![floats(k..k + 1), floats(0..4), matrix(0..4, 0..4)];
        let cost = prop_oneof![
            3 => Just(String::new()),
            1 => (weight(n), weight(m)).prop_map(|(q, r)| format!("[cost]\nq = {q}\nr = {r}\n")),
        ];
        let l = n * (n + 1) / 2;
        let critic = prop_oneof![
            3 => Just(String::new()),
            1 => (floats(l..l + 1), float(), float())
                .prop_map(|(w, l, g)| format!("[critic]\nw0 = {w}\nl_c = {l}\ngamma = {g}\n")),
        ];
        let t_end = prop_oneof![3 => Just(String::new()), 1 => float().prop_map(|t| format!("t_end = {t}\n"))];
        (x0, t_end, dynamics(n, m), cost, critic, "[a-z ]{0,8}")
            .prop_map(|(x0, t, d, c, k, name)| format!("name = {}\nx0 = {x0}\n{t}{d}{c}{k}", toml_str(&name)))
    })
}

/// A plant file with a random byte-level edit (the TOML itself may break).
fn mutated_plant_file() -> impl Strategy<Value = String> {
    (
        plant_file(),
        any::<prop::sample::Index>(),
        any::<char>(),
        0u8..3,
        0usize..8,
    )
        .prop_map(|(t, at, c, how, len)| {
            let mut chars: Vec<char> = t.chars().collect();
            let i = at.index(chars.len() + 1);
            match how {
                0 => chars.insert(i, c),
                1 => {
                    let end = (i + len).min(chars.len());
                    chars.drain(i.min(end)..end);
                }
                _ => {}
            }
            chars.into_iter().collect()
        })
}

fn config(cases: u32) -> ProptestConfig {
    ProptestConfig {
        cases,
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

proptest! {
    #![proptest_config(config(6000))]

    #[test]
    fn expressions_never_panic_or_hang(e in mutated_expression()) {
        // Eight states, so that x1..x8 are all known variables; e is f_2 and g_21.
        let mut f: Vec<String> = (2..=9).map(|i| format!("-x{}", i.min(8))).collect();
        f[1] = e.clone();
        let mut g = vec![vec!["1".to_string()]; 8];
        g[1][0] = e.clone();
        let g: Vec<String> = g.iter().map(|row| quoted(row)).collect();
        let text = format!(
            "name = \"p\"\nx0 = [0.5, -0.5, 0.1, 0.2, 0.3, 0.4, 0.6, 0.7]\n[dynamics]\nf = {}\ng = [{}]\n",
            quoted(&f),
            g.join(", ")
        );
        let _ = within_2s(e.clone(), move || exercise(text));
    }

    #[test]
    fn plant_files_never_panic_or_hang(text in mutated_plant_file()) {
        let shown = text.clone();
        let r = within_2s(shown, move || exercise(text));
        if let Err(e) = r {
            // Every refusal is one line.
            prop_assert!(!e.to_string().contains('\n'), "{e}");
        }
    }
}
