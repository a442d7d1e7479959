//! Errors a user can cause. Each names the field at fault in one line.

use thiserror::Error;

/// Anything wrong with a run's configuration: CLI flags, plant files, presets.
/// The message is one line and starts with the field it is about.
#[derive(Debug, Clone, Error, PartialEq)]
pub enum ConfigError {
    /// A field has a value outside its domain (`--delta 1.5`, `r = [-1]`).
    #[error("{field}: {reason}")]
    Invalid {
        /// The flag or file field, e.g. `--delta` or `cost.q`.
        field: String,
        /// What is wrong with it, including the value seen.
        reason: String,
    },
    /// The plant name is neither a preset nor a readable file.
    #[error("{flag}: unknown plant '{name}' (presets: pendulum, crane; or a path to a .toml plant file)")]
    UnknownPlant {
        /// The flag that named it (`--plant`, `--world`).
        flag: String,
        /// The name given.
        name: String,
    },
    /// The plant file could not be read.
    #[error("{flag}: cannot read '{path}': {reason}")]
    Io {
        /// The flag that named it (`--plant`, `--world`).
        flag: String,
        /// The path given.
        path: String,
        /// The OS error.
        reason: String,
    },
    /// The plant file is not valid TOML or has unknown / missing fields.
    #[error("plant file '{path}': {reason}")]
    PlantFile {
        /// The path given.
        path: String,
        /// The parser's message, folded to one line.
        reason: String,
    },
}

impl ConfigError {
    /// Shorthand for [`ConfigError::Invalid`].
    pub fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        ConfigError::Invalid {
            field: field.into(),
            reason: reason.into(),
        }
    }
}

/// Fold a multi-line message (toml's errors carry a source excerpt) into one line.
pub fn one_line(s: &str) -> String {
    s.split('\n')
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('|') && !l.chars().all(|c| c == '^' || c == ' '))
        .collect::<Vec<_>>()
        .join("; ")
}

/// A value as a message shows it: `1e200` rather than its 201 digits (Display writes every
/// digit of a large f64), `0.05` as it is.
pub fn shown(v: f64) -> String {
    if v.is_finite() && v != 0.0 && !(1e-4..1e6).contains(&v.abs()) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

/// `s` with control characters (a newline in an expression or a path) escaped, so that a
/// message quoting it stays one line.
pub fn printable(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_control() {
                c.escape_default().to_string()
            } else {
                c.to_string()
            }
        })
        .collect()
}
