//! User errors: what the binary reports on one line with exit code 2 (everything else is 1).

use kairos_core::ConfigError;

/// A user error: exit 2 with one line.
#[derive(Debug)]
pub struct UserError(String);

impl std::fmt::Display for UserError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}
impl std::error::Error for UserError {}

/// A configuration error as a user error.
pub fn user(e: ConfigError) -> anyhow::Error {
    UserError(e.to_string()).into()
}

/// A user error from a message.
pub fn user_msg(s: impl Into<String>) -> anyhow::Error {
    UserError(s.into()).into()
}
