//! What a plant's states and inputs are called and measured in, for reports and figures: the
//! presets know theirs, a plant file may give them in an optional `[names]` table.
//!
//! ```toml
//! [names]                         # optional; each list has one entry per state (input)
//! states = ["angle", "rate"]
//! state_units = ["rad", "rad/s"]
//! inputs = ["torque"]
//! input_units = ["N·m"]
//! ```

use serde::{Deserialize, Serialize};

use crate::error::ConfigError;

/// Longest name or unit accepted, in characters (they go into legends and axis labels).
pub const MAX_NAME_CHARS: usize = 40;

/// Names and units of the states x1..xn and inputs u1..um. An empty string: not named.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Names {
    /// What each state is (`cart position`).
    pub states: Vec<String>,
    /// The unit of each state (`m`).
    pub state_units: Vec<String>,
    /// What each input is (`cart force`).
    pub inputs: Vec<String>,
    /// The unit of each input (`N`).
    pub input_units: Vec<String>,
}

fn owned(v: &[&str]) -> Vec<String> {
    v.iter().map(|s| s.to_string()).collect()
}

impl Names {
    /// n states and m inputs, none named.
    pub fn unnamed(n: usize, m: usize) -> Names {
        Names {
            states: vec![String::new(); n],
            state_units: vec![String::new(); n],
            inputs: vec![String::new(); m],
            input_units: vec![String::new(); m],
        }
    }

    /// The pendulum of Example 1.
    pub fn pendulum() -> Names {
        Names {
            states: owned(&["angle θ", "angular rate ω"]),
            state_units: owned(&["rad", "rad/s"]),
            inputs: owned(&["torque"]),
            input_units: owned(&["N·m"]),
        }
    }

    /// The overhead crane of Example 2.
    pub fn crane() -> Names {
        Names {
            states: owned(&["cart position", "cart velocity", "swing angle", "swing rate"]),
            state_units: owned(&["m", "m/s", "rad", "rad/s"]),
            inputs: owned(&["cart force"]),
            input_units: owned(&["N"]),
        }
    }
}

/// A plant file's `[names]` table: every list optional, its length checked against x0 (states)
/// and g or B (inputs).
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct NamesFile {
    states: Option<Vec<String>>,
    state_units: Option<Vec<String>>,
    inputs: Option<Vec<String>>,
    input_units: Option<Vec<String>>,
}

/// One list of `[names]`: `len` entries (one per `what`), each short and printable.
fn list(field: &str, v: Option<Vec<String>>, len: usize, what: &str) -> Result<Vec<String>, ConfigError> {
    let Some(v) = v else {
        return Ok(vec![String::new(); len]);
    };
    if v.len() != len {
        return Err(ConfigError::invalid(
            field,
            format!("expected one entry per {what} ({len}), got {}", v.len()),
        ));
    }
    for (i, s) in v.iter().enumerate() {
        if s.chars().any(char::is_control) || s.chars().count() > MAX_NAME_CHARS {
            return Err(ConfigError::invalid(
                format!("{field}[{i}]"),
                format!("must be at most {MAX_NAME_CHARS} characters, none of them a control character"),
            ));
        }
    }
    Ok(v)
}

impl NamesFile {
    /// The names of a plant of `n` states and `m` inputs.
    pub(crate) fn build(self, n: usize, m: usize) -> Result<Names, ConfigError> {
        Ok(Names {
            states: list("names.states", self.states, n, "state of x0")?,
            state_units: list("names.state_units", self.state_units, n, "state of x0")?,
            inputs: list("names.inputs", self.inputs, m, "input")?,
            input_units: list("names.input_units", self.input_units, m, "input")?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field(e: ConfigError) -> String {
        match e {
            ConfigError::Invalid { field, .. } => field,
            other => panic!("not a field error: {other}"),
        }
    }

    #[test]
    fn lists_of_the_wrong_length_or_with_a_control_character_name_their_field() {
        let strs = |v: &[&str]| Some(owned(v));
        let f = NamesFile {
            states: strs(&["angle", "rate", "extra"]),
            ..NamesFile::default()
        };
        assert_eq!(field(f.build(2, 1).unwrap_err()), "names.states");
        let f = NamesFile {
            input_units: strs(&[]),
            ..NamesFile::default()
        };
        assert_eq!(field(f.build(2, 1).unwrap_err()), "names.input_units");
        let f = NamesFile {
            state_units: strs(&["rad", "rad/\ns"]),
            ..NamesFile::default()
        };
        assert_eq!(field(f.build(2, 1).unwrap_err()), "names.state_units[1]");
        let long = "x".repeat(MAX_NAME_CHARS + 1);
        let f = NamesFile {
            inputs: Some(vec![long]),
            ..NamesFile::default()
        };
        assert_eq!(field(f.build(2, 1).unwrap_err()), "names.inputs[0]");
    }

    #[test]
    fn lists_left_out_are_unnamed() {
        let f = NamesFile {
            state_units: Some(owned(&["rad", "rad/s"])),
            ..NamesFile::default()
        };
        let n = f.build(2, 1).unwrap();
        assert_eq!(n.state_units, ["rad", "rad/s"]);
        assert_eq!(n.states, ["", ""]);
        assert_eq!(n.inputs, [""]);
        assert_eq!(NamesFile::default().build(3, 2).unwrap(), Names::unnamed(3, 2));
    }
}
