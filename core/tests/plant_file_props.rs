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
        3 => (0usize..11).prop_map(|i| format!("x{i}")),
        3 => number(),
        1 => Just("PI".to_string()),
        1 => Just("E".to_string()),
        1 => "[a-z]{1,4}",
    ]
}

fn expression() -> impl Strategy<Value = String> {
    leaf().prop_recursive(4, 32, 3, |inner| {
        let op = prop_oneof![
            Just("+"),
            Just("-"),
            Just("*"),
            Just("/"),
            Just("^"),
            Just(""),
            Just("**")
        ];
        let func = prop_oneof![
            Just("sin"),
            Just("cos"),
            Just("tan"),
            Just("exp"),
            Just("ln"),
            Just("sqrt"),
            Just("abs"),
            Just("tanh"),
            Just("signum"),
            Just("foo"),
            Just("-"),
            Just(""),
        ];
        prop_oneof![
            (inner.clone(), op, inner.clone()).prop_map(|(a, o, b)| format!("{a}{o}{b}")),
            (func, inner.clone()).prop_map(|(f, a)| format!("{f}({a})")),
            inner.clone().prop_map(|a| format!("({a}")),
            inner.prop_map(|a| format!("-({a})")),
        ]
    })
}

/// An expression, sometimes with a random character inserted or a slice removed.
fn mutated_expression() -> impl Strategy<Value = String> {
    (expression(), any::<prop::sample::Index>(), any::<char>(), 0u8..4).prop_map(|(e, at, c, how)| {
        let mut chars: Vec<char> = e.chars().collect();
        let i = if chars.is_empty() { 0 } else { at.index(chars.len() + 1) };
        match how {
            0 => chars.insert(i.min(chars.len()), c),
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

/// A plant file: mostly well-formed, with random dimensions, values and sections.
fn plant_file() -> impl Strategy<Value = String> {
    let exprs = |len: std::ops::Range<usize>| {
        prop::collection::vec(mutated_expression(), len)
            .prop_map(|v| format!("[{}]", v.iter().map(|s| toml_str(s)).collect::<Vec<_>>().join(", ")))
    };
    let g = prop::collection::vec(
        prop::collection::vec(mutated_expression(), 0..3)
            .prop_map(|v| format!("[{}]", v.iter().map(|s| toml_str(s)).collect::<Vec<_>>().join(", "))),
        0..5,
    )
    .prop_map(|v| format!("[{}]", v.join(", ")));
    let dynamics = prop_oneof![
        3 => (exprs(0..5), g).prop_map(|(f, g)| format!("[dynamics]\nf = {f}\ng = {g}\n")),
        1 => (matrix(0..4, 0..4), matrix(0..4, 0..3)).prop_map(|(a, b)| format!("[linear]\na = {a}\nb = {b}\n")),
        1 => Just(String::new()),
    ];
    let weight = prop_oneof![floats(0..4), matrix(0..4, 0..4)];
    let cost = prop_oneof![
        2 => Just(String::new()),
        1 => (weight.clone(), weight).prop_map(|(q, r)| format!("[cost]\nq = {q}\nr = {r}\n")),
    ];
    let critic = prop_oneof![
        2 => Just(String::new()),
        1 => (floats(0..11), float(), float()).prop_map(|(w, l, g)| format!("[critic]\nw0 = {w}\nl_c = {l}\ngamma = {g}\n")),
    ];
    let t_end = prop_oneof![Just(String::new()), float().prop_map(|t| format!("t_end = {t}\n"))];
    (floats(0..5), t_end, dynamics, cost, critic, "[a-z ]{0,8}")
        .prop_map(|(x0, t, d, c, k, name)| format!("name = {}\nx0 = {x0}\n{t}{d}{c}{k}", toml_str(&name)))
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
        let text = format!(
            "name = \"p\"\nx0 = [0.5, -0.5]\n[dynamics]\nf = [\"x2\", {}]\ng = [[\"0\"], [{}]]\n",
            toml_str(&e),
            toml_str(&e)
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
