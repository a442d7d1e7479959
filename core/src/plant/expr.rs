//! Plants whose f and g are expressions in x1..xn (a plant file's `[dynamics]`), parsed once
//! by exmex and evaluated on the hot path without allocating.

use exmex::prelude::*;
use exmex::{FloatOpsFactory, MakeOperators, MatchLiteral};

use crate::error::{one_line, printable, ConfigError};
use crate::plant::params::Params;
use crate::plant::{Dynamics, MAX_N};

/// exmex's number literals (`[0-9.]` runs with at most one dot) plus an optional decimal
/// exponent, so that `-1e3*x1` and `2.5E-2*x2` read as numbers.
#[derive(Clone, Debug, Default, PartialEq, Eq, PartialOrd, Ord)]
pub struct SciNumber;

impl MatchLiteral for SciNumber {
    fn is_literal(text: &str) -> Option<&str> {
        let b = text.as_bytes();
        let mantissa = b.iter().take_while(|c| c.is_ascii_digit() || **c == b'.').count();
        let dots = b[..mantissa].iter().filter(|c| **c == b'.').count();
        if !((mantissa > 1 && dots < 2) || (mantissa == 1 && dots == 0)) {
            return None;
        }
        let mut end = mantissa;
        if matches!(b.get(end), Some(b'e' | b'E')) {
            let sign = usize::from(matches!(b.get(end + 1), Some(b'+' | b'-')));
            let digits = b[(end + 1 + sign).min(b.len())..]
                .iter()
                .take_while(|c| c.is_ascii_digit())
                .count();
            if digits > 0 {
                end += 1 + sign + digits;
            }
        }
        Some(&text[..end])
    }
}

type Expr = FlatEx<f64, FloatOpsFactory<f64>, SciNumber>;

/// Where one variable of an expression comes from.
#[derive(Debug, Clone, Copy)]
enum Slot {
    /// x_i (0-based).
    State(usize),
    /// A named parameter's value.
    Param(f64),
}

/// The most variables an expression may use: the states and up to this many parameters.
const MAX_VARS: usize = MAX_N + 32;

/// Longest expression accepted, in characters. Parsing is fast (a 150 000-character sum parses
/// in 0.1 s), but a run evaluates each f and g tens of thousands of times before it starts
/// (the bound estimates, policy iteration's 1000 states × up to 50 iterations): a 30 000-term
/// expression took 34 s there. The longest in plants/ is under 100 characters.
pub const MAX_EXPR_CHARS: usize = 4096;

/// One compiled expression and where its variables come from.
#[derive(Debug, Clone)]
pub struct CompiledExpr {
    expr: Expr,
    /// For each variable of the expression (in exmex's sorted order), its source.
    gather: Vec<Slot>,
}

impl CompiledExpr {
    /// Parse `text`, a function of x1..xn and of the named `params`; errors name `field`.
    pub fn compile(text: &str, n: usize, params: &Params, field: &str) -> Result<Self, ConfigError> {
        let chars = text.chars().count();
        if chars > MAX_EXPR_CHARS {
            return Err(ConfigError::invalid(
                field,
                format!("expression of {chars} characters, at most {MAX_EXPR_CHARS}"),
            ));
        }
        let shown = printable(text);
        let expr = Expr::parse(text).map_err(|e| {
            ConfigError::invalid(
                field,
                format!("cannot parse '{shown}': {}", parse_reason(text, &e.to_string())),
            )
        })?;
        let mut gather = Vec::new();
        for name in expr.var_names() {
            let state = name
                .strip_prefix('x')
                .and_then(|d| d.parse::<usize>().ok())
                .filter(|&i| i >= 1 && i <= n);
            let slot = match (state, params.iter().find(|(p, _)| p == name)) {
                (Some(i), _) => Slot::State(i - 1),
                (None, Some(&(_, v))) => Slot::Param(v),
                (None, None) => {
                    let names: Vec<&str> = params.iter().map(|(p, _)| p.as_str()).collect();
                    let also = match names.is_empty() {
                        true => String::new(),
                        false => format!(" or a parameter: {}", names.join(", ")),
                    };
                    return Err(ConfigError::invalid(
                        field,
                        format!(
                            "unknown variable '{}' in '{shown}' (use x1..x{n}{also})",
                            printable(name)
                        ),
                    ));
                }
            };
            gather.push(slot);
        }
        if gather.len() > MAX_VARS {
            return Err(ConfigError::invalid(
                field,
                format!("uses {} variables, at most {MAX_VARS}", gather.len()),
            ));
        }
        Ok(CompiledExpr { expr, gather })
    }

    /// The value at x (NaN where exmex cannot evaluate).
    pub fn eval(&self, x: &[f64]) -> f64 {
        let mut vars = [0.0; MAX_VARS];
        for (k, s) in self.gather.iter().enumerate() {
            vars[k] = match *s {
                Slot::State(i) => x[i],
                Slot::Param(v) => v,
            };
        }
        self.expr.eval(&vars[..self.gather.len()]).unwrap_or(f64::NAN)
    }
}

/// The functions an expression may call.
pub const FUNCTIONS: &[&str] = &[
    "sin", "cos", "tan", "asin", "acos", "atan", "sinh", "cosh", "tanh", "asinh", "acosh", "atanh", "exp", "ln", "log",
    "log2", "log10", "sqrt", "cbrt", "abs", "signum", "floor", "ceil", "round", "trunc", "fract",
];

/// Why `name` cannot name a parameter (or any other variable of an expression), if it cannot:
/// it is one of exmex's constants (`e` is Euler's number, `PI`, `π`, `TAU`, `τ`) or functions
/// (`sin`, `exp`, …), compared ASCII-case-insensitively so that `pi` or `Sin` cannot be
/// mistaken for them either; or it starts with one of exmex's binary operators written as words
/// (`min`, `max`, `atan2`), which exmex reads as that operator wherever it starts a name
/// (`maxf` would be `max` then `f`).
pub fn reserved(name: &str) -> Option<String> {
    let ops = FloatOpsFactory::<f64>::make();
    for op in &ops {
        let word = op.repr();
        if !word.chars().any(char::is_alphabetic) {
            continue;
        }
        let what = match op.constant() {
            Some(v) => format!("the built-in constant {word} = {v}"),
            None if op.has_bin() => format!("the built-in function {word}(a, b)"),
            None => format!("the built-in function {word}"),
        };
        if name.eq_ignore_ascii_case(word) {
            return Some(format!("'{}' is {what} of the expressions", printable(name)));
        }
        let prefix = name.get(..word.len()).is_some_and(|p| p.eq_ignore_ascii_case(word));
        if op.has_bin() && prefix {
            return Some(format!(
                "'{}' starts with {word}, which the expressions read as {what}",
                printable(name)
            ));
        }
    }
    None
}

/// exmex's parse error in one line, or, when the text calls a function exmex does not know
/// (`foo(x1)`), that function named with the known ones.
fn parse_reason(text: &str, exmex: &str) -> String {
    let b = text.as_bytes();
    let mut i = 0;
    while i < b.len() {
        if b[i].is_ascii_alphabetic() {
            let start = i;
            while i < b.len() && (b[i].is_ascii_alphanumeric() || b[i] == b'_') {
                i += 1;
            }
            let word = &text[start..i];
            let called = text[i..].trim_start().starts_with('(');
            if called && !FUNCTIONS.contains(&word) {
                return format!(
                    "unknown function '{}' (known: {})",
                    printable(word),
                    FUNCTIONS.join(", ")
                );
            }
        } else {
            i += 1;
        }
    }
    exmex_reason(exmex)
}

/// exmex's message in one line, without the Debug dump of its operators (fn pointers
/// included) that some carry: `…, Operator { repr: "*", bin_op: Some(BinOp { apply:
/// 0x55…` becomes `… ('*' next to '+')`.
fn exmex_reason(exmex: &str) -> String {
    let msg = one_line(exmex);
    let Some(cut) = msg.find("Operator {") else {
        return msg;
    };
    let reprs: Vec<String> = msg
        .split("repr: \"")
        .skip(1)
        .filter_map(|r| r.split('"').next())
        .map(|r| format!("'{}'", printable(r)))
        .collect();
    let head = msg[..cut].trim_end_matches([' ', ',', '(']);
    match reprs.is_empty() {
        true => head.to_string(),
        false => format!("{head} ({})", reprs.join(" next to ")),
    }
}

/// f and g as expressions.
#[derive(Debug, Clone)]
pub struct ExprDynamics {
    /// f_i, one per state.
    pub(crate) f: Vec<CompiledExpr>,
    /// Row-major n × m.
    pub(crate) g: Vec<CompiledExpr>,
    /// Input dimension.
    pub(crate) m: usize,
}

impl Dynamics for ExprDynamics {
    fn n(&self) -> usize {
        self.f.len()
    }
    fn m(&self) -> usize {
        self.m
    }
    #[inline(always)]
    fn f(&self, x: &[f64], out: &mut [f64]) {
        for (o, fe) in out.iter_mut().zip(&self.f) {
            *o = fe.eval(x);
        }
    }
    #[inline(always)]
    fn g(&self, x: &[f64], out: &mut [f64]) {
        for (o, ge) in out.iter_mut().zip(&self.g) {
            *o = ge.eval(x);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scientific_literals_read_as_numbers() {
        let e = CompiledExpr::compile("-1e3*x1 + 2.5E-2*x2 + 1e+1 + 3.", 2, &Vec::new(), "f").unwrap();
        assert_eq!(e.eval(&[1.0, 4.0]), -1000.0 + 0.1 + 10.0 + 3.0);
        // An `e` without exponent digits is not part of the number.
        assert!(CompiledExpr::compile("2e", 2, &Vec::new(), "f").is_err());
    }

    #[test]
    fn an_unknown_function_is_named_with_the_known_ones() {
        let e = CompiledExpr::compile("foo(x1) + sin(x2)", 2, &Vec::new(), "dynamics.f[1]").unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.starts_with("dynamics.f[1]:") && msg.contains("unknown function 'foo'"),
            "{msg}"
        );
        assert!(msg.contains("sin, cos") && !msg.contains('\n'), "{msg}");
        // A parameter is a variable, not a function.
        let p: Params = vec![("k".into(), 2.0)];
        assert_eq!(CompiledExpr::compile("k*x1", 1, &p, "f").unwrap().eval(&[3.0]), 6.0);
    }

    #[test]
    fn expressions_are_bounded_in_length() {
        // 4096 characters: `x1 + x1 + … + x1 + 1` (819 terms x1) compiles, quickly, to its value.
        let mut text = vec!["x1"; 819].join(" + ");
        text.push_str(" + 1");
        assert_eq!(text.chars().count(), MAX_EXPR_CHARS);
        let t = std::time::Instant::now();
        let e = CompiledExpr::compile(&text, 1, &Vec::new(), "dynamics.f[1]").unwrap();
        assert_eq!(e.eval(&[0.5]), 410.5);
        assert!(t.elapsed().as_secs_f64() < 2.0, "compiled in {:?}", t.elapsed());
        // One character more is refused naming the field and both lengths (in characters, not
        // bytes: `θ` is two bytes).
        let long = format!("{text}θ");
        let e = CompiledExpr::compile(&long, 1, &Vec::new(), "dynamics.f[1]").unwrap_err();
        assert_eq!(
            e,
            ConfigError::invalid("dynamics.f[1]", "expression of 4097 characters, at most 4096")
        );
        let huge = vec!["x1"; 30_000].join(" + ");
        let e = CompiledExpr::compile(&huge, 1, &Vec::new(), "dynamics.g[0][0]").unwrap_err();
        assert_eq!(
            e.to_string(),
            "dynamics.g[0][0]: expression of 149997 characters, at most 4096"
        );
    }

    #[test]
    fn exmex_messages_carry_no_debug_dump() {
        // exmex quoted its operators with {:?}: `Operator { repr: "*", bin_op: Some(BinOp {
        // apply: 0x555a28d5f370, …`.
        let e = CompiledExpr::compile("+*1", 1, &Vec::new(), "f")
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "f: cannot parse '+*1': a binary operator cannot be on the right of another operator ('*' next to '+')"
        );
        // No message over 20 000 random strings of exmex's tokens carries a dump.
        let toks = [
            "x1", "sin", "(", ")", "+", "-", "*", "/", "^", "1", "e", "atan2", ",", "min", "{", "}", " ", "2.5", "!",
        ];
        let mut rng = crate::rng::SplitMix64::new(3);
        for _ in 0..20_000 {
            let k = 1 + rng.uniform(0.0, 5.0) as usize;
            let text: String = (0..k)
                .map(|_| toks[rng.uniform(0.0, toks.len() as f64) as usize])
                .collect();
            if let Err(e) = CompiledExpr::compile(&text, 1, &Vec::new(), "f") {
                let m = e.to_string();
                assert!(
                    !m.contains("0x") && !m.contains("Operator {") && !m.contains('\n'),
                    "{text:?}: {m}"
                );
            }
        }
    }
}
