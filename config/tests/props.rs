//! Property tests of config loading (`Config::from_toml_str`).
//!
//! Inputs are the shipped configs with random fields set to random values
//! (in range, on an edge, out of range, NaN/Inf, the wrong type, unknown
//! keys), random edits of the text, and arbitrary text. Every outcome is
//! checked by `support/config_check.rs` (never a panic; accepted configs
//! round-trip; every error names the file, and the line or the field). The
//! same checks run under cargo-fuzz in `fuzz/fuzz_targets/config_parser.rs`.

use ndap_config::{Config, ConfigError, SHIPPED_GANTRY2_TOML, SHIPPED_NDAP_TOML};
use proptest::prelude::*;
use proptest::test_runner::{Config as RunnerConfig, TestRunner};
use std::cell::Cell;

#[path = "support/config_check.rs"]
mod config_check;

/// Dotted paths and values of every leaf of a TOML table.
fn leaves(prefix: &str, table: &toml::Table, out: &mut Vec<(String, toml::Value)>) {
    for (k, v) in table {
        let path = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            toml::Value::Table(t) => leaves(&path, t, out),
            _ => out.push((path, v.clone())),
        }
    }
}

/// Every field the shipped config sets, plus the optional ones it leaves out.
fn fields() -> Vec<(String, toml::Value)> {
    let doc: toml::Table = toml::from_str(SHIPPED_NDAP_TOML).unwrap();
    let mut out = Vec::new();
    leaves("", &doc, &mut out);
    out.push(("loop.cpu".into(), toml::Value::Integer(0)));
    out.push(("planner.cpu".into(), toml::Value::Integer(1)));
    assert!(
        out.len() > 40,
        "the shipped config sets {} fields",
        out.len()
    );
    out
}

fn set(doc: &mut toml::Table, path: &str, value: toml::Value) {
    let mut keys: Vec<&str> = path.split('.').collect();
    let last = keys.pop().unwrap();
    let mut t = doc;
    for k in keys {
        t = t
            .entry(k)
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .expect("sections are tables");
    }
    t.insert(last.to_string(), value);
}

/// A value for a field whose shipped value is `like`: usually of the same
/// type (around the ranges the schema uses, with edges and non-finite
/// floats), sometimes of another type.
fn value_like(like: &toml::Value) -> BoxedStrategy<toml::Value> {
    use toml::Value as V;
    let ints = prop_oneof![
        -2i64..20_001,
        Just(0i64),
        Just(1),
        Just(-1),
        Just(255),
        Just(256),
        Just(i64::from(u32::MAX)),
        Just(i64::from(u32::MAX) + 1),
        Just(i64::MAX),
        Just(i64::MIN),
    ]
    .prop_map(V::Integer);
    let floats = prop_oneof![
        -10.0f64..1100.0,
        0.0f64..1.2,
        Just(0.0),
        Just(-0.0),
        Just(1e-7),
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY),
        Just(1e300),
    ]
    .prop_map(V::Float);
    let strings = prop_oneof![
        "[a-z0-9_-]{0,40}",
        "\\PC{0,12}",
        Just("panda7".to_string()),
        Just("gantry2".to_string()),
        Just("lockstep".to_string()),
    ]
    .prop_map(V::String);
    let bools = any::<bool>().prop_map(V::Boolean);
    let other = prop_oneof![
        Just(V::Array(vec![])),
        Just(V::Table(toml::Table::new())),
        bools.clone(),
    ];
    match like {
        V::Integer(_) => prop_oneof![16 => ints, 2 => floats, 1 => strings, 1 => other].boxed(),
        V::Float(_) => prop_oneof![16 => floats, 2 => ints, 1 => strings, 1 => other].boxed(),
        V::String(_) => prop_oneof![16 => strings, 1 => ints, 1 => other].boxed(),
        _ => prop_oneof![16 => bools, 1 => ints, 1 => strings].boxed(),
    }
}

/// The shipped config (either profile) with 1..=4 fields set to random
/// values, and sometimes an unknown key.
fn mutated_config() -> impl Strategy<Value = String> {
    let fields = fields();
    let n = fields.len();
    let edits = prop::collection::vec(
        (0..n).prop_flat_map(move |i| {
            let (path, like) = fields[i].clone();
            value_like(&like).prop_map(move |v| (path.clone(), v))
        }),
        1..=4,
    );
    (
        any::<bool>(),
        edits,
        prop::option::weighted(0.1, "[a-z]{1,8}\\.[a-z_]{1,12}"),
    )
        .prop_map(|(gantry, edits, unknown)| {
            let base = if gantry {
                SHIPPED_GANTRY2_TOML
            } else {
                SHIPPED_NDAP_TOML
            };
            let mut doc: toml::Table = toml::from_str(base).unwrap();
            for (path, v) in edits {
                set(&mut doc, &path, v);
            }
            if let Some(path) = unknown {
                set(&mut doc, &path, toml::Value::Integer(1));
            }
            toml::to_string(&doc).unwrap()
        })
}

/// Byte-level damage to a shipped file: a span deleted, replaced or
/// duplicated (at char boundaries).
fn damaged_text() -> impl Strategy<Value = String> {
    (
        any::<bool>(),
        any::<prop::sample::Index>(),
        0usize..40,
        "\\PC{0,6}|[\\[\\]=\"#.\\n]{1,3}",
        any::<bool>(),
    )
        .prop_map(|(gantry, at, len, insert, duplicate)| {
            let base = if gantry {
                SHIPPED_GANTRY2_TOML
            } else {
                SHIPPED_NDAP_TOML
            };
            let mut start = at.index(base.len());
            while !base.is_char_boundary(start) {
                start -= 1;
            }
            let mut end = (start + len).min(base.len());
            while !base.is_char_boundary(end) {
                end -= 1;
            }
            let middle = if duplicate {
                base[start..end].repeat(2)
            } else {
                insert
            };
            format!("{}{}{}", &base[..start], middle, &base[end..])
        })
}

fn run(text: &str) -> Result<(), TestCaseError> {
    config_check::check_text(text)
        .map_err(|why| TestCaseError::fail(format!("{why}\n--- input ---\n{text}")))
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 1500,
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    #[test]
    fn mutated_configs_load_or_say_why(text in mutated_config()) {
        run(&text)?;
    }

    #[test]
    fn damaged_files_load_or_say_why(text in damaged_text()) {
        run(&text)?;
    }

    #[test]
    fn any_text_loads_or_says_why(text in "\\PC{0,120}") {
        run(&text)?;
    }
}

/// A type error or an unknown key is a parse error that shows the key.
#[test]
fn type_errors_and_unknown_keys_show_the_key() {
    let mut runner = TestRunner::new(RunnerConfig {
        cases: 300,
        failure_persistence: None,
        ..RunnerConfig::default()
    });
    let fields = fields();
    let n = fields.len();
    let wrong = (0..n, any::<bool>()).prop_map(move |(i, unknown)| {
        let (path, like) = fields[i].clone();
        let (path, value) = if unknown {
            (format!("{path}_typo"), like)
        } else {
            // A value of another type than the field's.
            let v = match like {
                toml::Value::String(_) => toml::Value::Array(vec![]),
                _ => toml::Value::String("oops".into()),
            };
            (path, v)
        };
        let mut doc: toml::Table = toml::from_str(SHIPPED_NDAP_TOML).unwrap();
        set(&mut doc, &path, value);
        (path, toml::to_string(&doc).unwrap())
    });
    runner
        .run(&wrong, |(path, text)| {
            let leaf = path.rsplit('.').next().unwrap();
            match Config::from_toml_str(&text, config_check::ORIGIN) {
                Err(ConfigError::Parse { message, .. }) => {
                    prop_assert!(message.contains(leaf), "{path}: {message}");
                    prop_assert!(message.contains("line "), "{path}: {message}");
                }
                other => prop_assert!(false, "{path}: expected a parse error, got {other:?}"),
            }
            Ok(())
        })
        .unwrap();
}

/// The generator reaches every outcome, so the properties above are not
/// vacuously true of one branch.
#[test]
fn mutations_reach_every_outcome() {
    let (ok, parse, invalid) = (Cell::new(0), Cell::new(0), Cell::new(0));
    let mut runner = TestRunner::new(RunnerConfig {
        cases: 400,
        failure_persistence: None,
        ..RunnerConfig::default()
    });
    runner
        .run(&mutated_config(), |text| {
            match Config::from_toml_str(&text, "x") {
                Ok(_) => ok.set(ok.get() + 1),
                Err(ConfigError::Parse { .. }) => parse.set(parse.get() + 1),
                Err(_) => invalid.set(invalid.get() + 1),
            }
            Ok(())
        })
        .unwrap();
    let (ok, parse, invalid) = (ok.get(), parse.get(), invalid.get());
    println!("400 mutated configs: {ok} accepted, {parse} parse errors, {invalid} invalid values");
    assert!(
        ok > 10 && parse > 10 && invalid > 10,
        "{ok} {parse} {invalid}"
    );
}

/// The shipped files and one error of each kind pass the checks.
#[test]
fn shipped_files_and_simple_errors_pass_the_checks() {
    assert!(config_check::check_text(SHIPPED_NDAP_TOML).is_ok());
    assert!(config_check::check_text(SHIPPED_GANTRY2_TOML).is_ok());
    assert!(config_check::check_text("[loop]\nrate_hz = 0\n").is_ok());
    assert!(config_check::check_text("[loop\n").is_ok());
}
