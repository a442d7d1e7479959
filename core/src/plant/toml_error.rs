//! A plant file's TOML errors named by the field they are about. toml's messages for a value
//! of the wrong type carry no key (`invalid type: string "1,2", expected a sequence`), and an
//! untagged enum says only `data did not match any variant of untagged enum Weight`; the error's
//! span does point into the text, so the field is found by walking the parsed document
//! (toml's spanned `DeTable`) to the value that holds it.

use std::ops::Range;

use toml::de::{DeTable, DeValue};
use toml::Spanned;

use crate::error::{one_line, printable, ConfigError};

/// The error `e` of parsing `text` as a plant file, one line, starting with the field it is
/// about where its span says (`x0: expected an array, got string "1,2"`).
pub(crate) fn plant_file_error(text: &str, e: &toml::de::Error) -> ConfigError {
    let reason = tidy(&one_line(e.message()));
    let field = e
        .span()
        .and_then(|s| field_at(text, &s, e.message() == "duplicate key"));
    match field {
        Some(field) if !field.is_empty() => ConfigError::invalid(field, reason),
        _ => ConfigError::PlantFile {
            path: String::new(),
            reason,
        },
    }
}

/// The dotted path (`cost.r`, `dynamics.f[1]`) of the innermost key or value whose span holds
/// `span`: "" for the whole document, None where it does not parse. A duplicate key is a
/// syntax error whose span is the second key: it is named with the `[table]` it is under.
fn field_at(text: &str, span: &Range<usize>, duplicate: bool) -> Option<String> {
    if duplicate {
        return duplicate_at(text, span);
    }
    let doc = DeTable::parse(text).ok()?;
    let mut path = String::new();
    walk_table(doc.get_ref(), span, &mut path);
    Some(path)
}

fn duplicate_at(text: &str, span: &Range<usize>) -> Option<String> {
    let key = text.get(span.clone())?.trim().trim_matches('"');
    let table = text[..span.start]
        .lines()
        .map(str::trim)
        .rfind(|l| l.starts_with('[') && !l.starts_with("[["))
        .map(|l| l.trim_matches(['[', ']']).trim())
        .filter(|t| !t.is_empty());
    Some(match table {
        Some(t) => format!("{}.{}", printable(t), printable(key)),
        None => printable(key),
    })
}

/// A non-empty span inside another.
fn holds(outer: &Range<usize>, inner: &Range<usize>) -> bool {
    inner.start < inner.end && outer.start <= inner.start && inner.end <= outer.end
}

/// Extend `path` to the entry of `t` that holds `span`; false if none does. A `[section]`
/// table's own span is its header only, so every table is looked into.
fn walk_table(t: &DeTable, span: &Range<usize>, path: &mut String) -> bool {
    for (k, v) in t {
        let here = holds(&k.span(), span) || holds(&v.span(), span);
        let len = path.len();
        if !path.is_empty() {
            path.push('.');
        }
        path.push_str(&printable(k.get_ref()));
        if walk_value(v, span, path) || here {
            return true;
        }
        path.truncate(len);
    }
    false
}

fn walk_value(v: &Spanned<DeValue>, span: &Range<usize>, path: &mut String) -> bool {
    match v.get_ref() {
        DeValue::Table(t) => walk_table(t, span, path),
        DeValue::Array(a) => match a.iter().enumerate().find(|(_, item)| holds(&item.span(), span)) {
            Some((i, item)) => {
                path.push_str(&format!("[{i}]"));
                walk_value(item, span, path);
                true
            }
            None => false,
        },
        _ => false,
    }
}

/// serde's wording in the plant file's terms: `invalid type: X, expected Y` as `expected Y,
/// got X`, with `a sequence` an array, `f64` a number, `struct …`/`a map` a table, and the cost
/// weights' untagged enum spelt out.
fn tidy(msg: &str) -> String {
    if msg.contains("untagged enum Weight") {
        return "expected a list of numbers (the diagonal) or a matrix (a list of rows)".to_string();
    }
    let words = |s: &str| {
        s.replace("a sequence", "an array")
            .replace("f64", "a number")
            .replace("a map", "a table")
    };
    if msg == "duplicate key" {
        return "given twice".to_string();
    }
    if let Some(rest) = msg.strip_prefix("invalid type: ") {
        if let Some((got, want)) = rest.split_once(", expected ") {
            let want = if want.starts_with("struct ") { "a table" } else { want };
            return format!("expected {}, got {}", words(want), words(got));
        }
    }
    msg.to_string()
}

#[cfg(test)]
mod tests {
    use crate::error::ConfigError;
    use crate::Plant;

    const DYN: &str = "[dynamics]\nf = [\"x2\", \"-x1\"]\ng = [[\"0\"], [\"1\"]]\n";

    fn error_of(text: &str) -> String {
        Plant::from_toml(text).unwrap_err().to_string()
    }

    #[test]
    fn type_errors_name_their_field() {
        let head = "name = \"t\"\nx0 = [1.0, -1.0]\n";
        let cases = [
            (
                format!("name = \"t\"\nx0 = \"1,2\"\n{DYN}"),
                "x0: expected an array, got string \"1,2\"",
            ),
            (
                format!("name = \"t\"\nx0 = [1.0, \"a\"]\n{DYN}"),
                "x0[1]: expected a number, got string \"a\"",
            ),
            (
                format!("name = 5\nx0 = [1.0, -1.0]\n{DYN}"),
                "name: expected a string, got integer `5`",
            ),
            (
                format!("{head}t_end = \"5\"\n{DYN}"),
                "t_end: expected a number, got string \"5\"",
            ),
            (
                format!("{head}dynamics = 3\n"),
                "dynamics: expected a table, got integer `3`",
            ),
            (
                format!("{head}[dynamics]\nf = [\"x2\", 3]\ng = [[\"0\"], [\"1\"]]\n"),
                "dynamics.f[1]: expected a string, got integer `3`",
            ),
            (
                format!("{head}{DYN}[params]\nk = \"a\"\n"),
                "params.k: expected a number, got string \"a\"",
            ),
            (
                format!("{head}{DYN}[critic]\nl_c = \"a\"\n"),
                "critic.l_c: expected a number, got string \"a\"",
            ),
            (
                format!("{head}{DYN}[names]\nstates = [\"a\", 2]\n"),
                "names.states[1]: expected a string, got integer `2`",
            ),
        ];
        for (text, want) in cases {
            assert_eq!(error_of(&text), want, "{text}");
        }
    }

    #[test]
    fn a_weight_of_the_wrong_shape_and_a_duplicate_key_name_their_field() {
        let head = "name = \"t\"\nx0 = [1.0, -1.0]\n";
        let weight = "expected a list of numbers (the diagonal) or a matrix (a list of rows)";
        assert_eq!(
            error_of(&format!("{head}{DYN}[cost]\nr = \"1\"\n")),
            format!("cost.r: {weight}")
        );
        assert_eq!(
            error_of(&format!("{head}cost = {{ r = \"1\" }}\n{DYN}")),
            format!("cost.r: {weight}")
        );
        assert_eq!(
            error_of(&format!("{head}{DYN}[cost]\nq = [[1.0, 0.0], [0.0, \"x\"]]\n")),
            format!("cost.q: {weight}")
        );
        assert_eq!(error_of(&format!("{head}x0 = [2.0]\n{DYN}")), "x0: given twice");
        assert_eq!(
            error_of(&format!("{head}{DYN}[cost]\nr = [1.0]\nr = [2.0]\n")),
            "cost.r: given twice"
        );
        assert_eq!(error_of(&format!("{head}{DYN}{DYN}")), "dynamics: given twice");
        // What already named its field, and a syntax error, read as before.
        assert_eq!(
            error_of(&format!("{head}{DYN}[cost]\nz = 1\n")),
            "cost.z: unknown field `z`, expected `q` or `r`"
        );
        let e = Plant::from_toml(&format!("{head}x1 = [1.0,,]\n")).unwrap_err();
        assert!(matches!(e, ConfigError::PlantFile { .. }), "{e}");
        assert!(!e.to_string().contains('\n'), "{e}");
    }
}
