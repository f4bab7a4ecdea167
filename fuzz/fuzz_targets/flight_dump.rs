//! The flight-recorder dump reader on arbitrary bytes (what `ndap replay`
//! reads from disk).
//!
//! Properties: `parse_dump` never panics and never allocates beyond what
//! the input's length allows (its length check comes before any record is
//! decoded); a dump it accepts encodes to bytes that parse back to the
//! same dump (records and checkpoints bit for bit).

#![no_main]

use libfuzzer_sys::fuzz_target;
use ndap_rt::recorder::{encode_dump, parse_dump};

fuzz_target!(|data: &[u8]| {
    let Ok(dump) = parse_dump(data) else {
        return;
    };
    let mut again = Vec::new();
    encode_dump(&mut again, &dump.header, &dump.records, &dump.checkpoints)
        .expect("writing to memory cannot fail");
    let back = parse_dump(&again).unwrap_or_else(|e| panic!("a re-encoded dump is refused: {e}"));
    assert_eq!(back.header, dump.header);
    assert_eq!(back.checkpoints, dump.checkpoints);
    // Records hold f64s (NaN != NaN): compare their encodings.
    assert_eq!(back.records.len(), dump.records.len());
    for (a, b) in back.records.iter().zip(&dump.records) {
        let (mut ea, mut eb) = (Vec::new(), Vec::new());
        ndap_rt::recorder::encode_record(&mut ea, a);
        ndap_rt::recorder::encode_record(&mut eb, b);
        assert_eq!(ea, eb, "cycle {}", a.cycle);
    }
});
