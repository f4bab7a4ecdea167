//! Errors from building a runtime network out of named weights.

/// Why a set of weights cannot become a runtime network. Every variant names
/// the tensor (by its candle variable name) and, where relevant, the shape
/// the configuration expects.
#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    #[error("invalid network config: {0}")]
    Config(String),
    #[error("weight `{name}` is missing (expected shape {expected:?})")]
    Missing { name: String, expected: Vec<usize> },
    #[error("weight `{name}` has shape {got:?}, expected {expected:?}")]
    Shape {
        name: String,
        got: Vec<usize>,
        expected: Vec<usize>,
    },
    #[error("weight `{name}` has {got} values, its shape {shape:?} needs {want}")]
    Length {
        name: String,
        shape: Vec<usize>,
        got: usize,
        want: usize,
    },
    #[error("weight `{name}`: {reason}")]
    Read { name: String, reason: String },
    #[error("weights file {path}: {reason}")]
    File { path: String, reason: String },
}
