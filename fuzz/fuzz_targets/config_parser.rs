//! Config loading on arbitrary text.
//!
//! Properties (shared with the proptests, `config/tests/support/config_check.rs`):
//! `Config::from_toml_str` never panics; an accepted config validates,
//! serialises and loads back equal; a syntax or type error names the file
//! and the line; a value error lists problems whose paths name real fields,
//! each with its value and rule, exactly as `Config::validate` reports them.
//!
//! Seed with the shipped configs and use the dictionary of keys, see
//! docs/fuzzing.md.

#![no_main]

use libfuzzer_sys::fuzz_target;

#[path = "../../config/tests/support/config_check.rs"]
mod config_check;

fuzz_target!(|data: &[u8]| {
    // A config file is text; invalid UTF-8 is refused before the parser
    // (`Config::load` reads with read_to_string).
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Err(why) = config_check::check_text(text) {
        panic!("{why}\n--- input ---\n{text}");
    }
});
