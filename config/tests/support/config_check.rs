//! What loading a config must guarantee, for any text at all. Shared by
//! `tests/props.rs` (proptest, part of `cargo test`) and
//! `fuzz/fuzz_targets/config_parser.rs` (cargo-fuzz), so both check the same
//! properties:
//!
//! - `Config::from_toml_str` never panics;
//! - an accepted config validates, serialises, and loads back equal;
//! - a syntax or type error names the origin and the line it is on;
//! - a value error lists problems whose paths name real fields of the
//!   schema, each with the value and the rule, and the message shows them
//!   all; it is exactly what `Config::validate` says about the same file
//!   (parsed by `Config::parse_unvalidated`, the task's defaults filled in).
//!
//! Each check returns `Err(description)` rather than panicking, so proptest
//! can shrink and libFuzzer can report.

#![allow(dead_code, reason = "each user calls a different subset")]

use ndap_config::{Config, ConfigError};

/// The origin every check passes, so errors can be checked for naming it.
pub const ORIGIN: &str = "fuzz/input.toml";

/// Follows a dotted path (`task.region.x_mm`) through a TOML document.
fn lookup<'a>(doc: &'a toml::Value, path: &str) -> Option<&'a toml::Value> {
    path.split('.').try_fold(doc, |v, key| v.get(key))
}

/// Checks every guarantee above for `text`.
pub fn check_text(text: &str) -> Result<(), String> {
    match Config::from_toml_str(text, ORIGIN) {
        Ok(config) => check_accepted(&config),
        Err(ConfigError::Parse { file, message }) => {
            if file != ORIGIN {
                return Err(format!("parse error names file {file:?}"));
            }
            // toml's errors carry a span; the message must point at it.
            if !message.contains("line ") {
                return Err(format!("parse error without a line: {message:?}"));
            }
            if toml::from_str::<Config>(text).is_ok() {
                return Err("a parse error for text that parses".into());
            }
            Ok(())
        }
        Err(ConfigError::Invalid { file, problems }) => {
            if file != ORIGIN {
                return Err(format!("invalid-value error names file {file:?}"));
            }
            check_problems(text, &problems)
        }
        Err(e @ ConfigError::Read { .. }) => Err(format!("a read error from text: {e}")),
    }
}

fn check_accepted(config: &Config) -> Result<(), String> {
    if let Err(p) = config.validate() {
        return Err(format!("accepted a config that does not validate: {p:?}"));
    }
    // `to_toml_string` panics if a value is not representable; the fuzzer
    // reports that panic as a crash.
    let text = config.to_toml_string();
    match Config::from_toml_str(&text, "round-trip") {
        Ok(again) if again == *config => Ok(()),
        Ok(again) => Err(format!(
            "round trip changed the config:\n{config:?}\n!=\n{again:?}\nvia\n{text}"
        )),
        Err(e) => Err(format!(
            "the serialised config does not load back: {e}\n{text}"
        )),
    }
}

fn check_problems(text: &str, problems: &[ndap_config::FieldProblem]) -> Result<(), String> {
    if problems.is_empty() {
        return Err("an invalid-value error with no problems".into());
    }
    // The same text parsed without validation: the problems must be
    // exactly what validate() finds, on fields that exist in it.
    let raw = Config::parse_unvalidated(text, ORIGIN)
        .map_err(|e| format!("invalid values, but does not parse: {e}"))?;
    match raw.validate() {
        Err(p) if p == problems => {}
        other => return Err(format!("validate() says {other:?}, load said {problems:?}")),
    }
    let doc = toml::Value::try_from(&raw).map_err(|e| format!("cannot re-serialise: {e}"))?;
    let message = ConfigError::Invalid {
        file: ORIGIN.into(),
        problems: problems.to_vec(),
    }
    .to_string();
    for p in problems {
        if lookup(&doc, &p.path).is_none() {
            return Err(format!("problem path {:?} names no field", p.path));
        }
        if p.value.is_empty() || p.rule.is_empty() {
            return Err(format!("problem without value or rule: {p:?}"));
        }
        if !message.contains(&p.to_string()) {
            return Err(format!("message does not show {p}: {message}"));
        }
    }
    if !message.contains(ORIGIN) {
        return Err(format!("message does not name the file: {message}"));
    }
    Ok(())
}
