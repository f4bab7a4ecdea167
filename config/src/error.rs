use std::fmt;

/// One invalid value: where it is, what it was, and what would be valid.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldProblem {
    /// Dotted path, e.g. `loop.rate_hz`.
    pub path: String,
    /// The offending value as written.
    pub value: String,
    /// What would be valid, e.g. `must be in 10..=10000`.
    pub rule: String,
}

impl fmt::Display for FieldProblem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} = {}: {}", self.path, self.value, self.rule)
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config file {file}")]
    Read {
        file: String,
        #[source]
        source: std::io::Error,
    },
    #[error("config file {file} is not valid ndap TOML: {message}")]
    Parse { file: String, message: String },
    #[error("config file {file} has {} invalid value(s):\n{}", problems.len(), list(problems))]
    Invalid {
        file: String,
        problems: Vec<FieldProblem>,
    },
}

fn list(problems: &[FieldProblem]) -> String {
    problems
        .iter()
        .map(|p| format!("  - {p}"))
        .collect::<Vec<_>>()
        .join("\n")
}
