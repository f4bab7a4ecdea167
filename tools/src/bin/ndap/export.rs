//! `ndap export --mcap OUT DUMP`: a flight-recorder dump as an MCAP file
//! with Foxglove schemas (topics: docs/flight-recorder.md). Prints what it
//! wrote, the time it took and the sizes, so the targets (a 10 s, 1 kHz
//! dump in at most 1 s, at most twice the dump's size) can be checked on
//! any dump.
//!
//! `ndap export lerobot --data DEMOS --out DIR` (a subcommand, so the two
//! forms do not mix): demonstrations as a LeRobot dataset (`crate::lerobot`,
//! docs/lerobot.md).

use anyhow::{Result, bail};
use clap::Args;
use ndap_tools::mcap_export;
use std::path::PathBuf;

#[derive(Args, Debug)]
#[command(args_conflicts_with_subcommands = true)]
pub struct ExportArgs {
    /// Another target than MCAP.
    #[command(subcommand)]
    pub format: Option<crate::lerobot::ExportCmd>,
    /// Write the MCAP file here.
    #[arg(long, value_name = "OUT.mcap")]
    pub mcap: Option<PathBuf>,
    /// A dump written by ndapd (on FAULT or `ndapctl dump`), `*.ndaprec`.
    pub dump: Option<PathBuf>,
}

pub fn run(args: ExportArgs) -> Result<()> {
    if let Some(format) = args.format {
        return crate::lerobot::run_export(format);
    }
    let Some(dump) = &args.dump else {
        bail!(
            "ndap export: name the dump to convert (ndap export --mcap OUT.mcap DUMP), \
             or `ndap export lerobot --data DEMOS --out DIR`"
        );
    };
    let Some(out) = &args.mcap else {
        bail!("ndap export: name the output format and file: --mcap OUT.mcap");
    };
    if out.extension().and_then(|e| e.to_str()) != Some("mcap") {
        bail!(
            "--mcap {}: the output file's name must end in .mcap (what Foxglove and the mcap tools look for)",
            out.display()
        );
    }
    let r = mcap_export::export_dump_file(dump, out)?;
    let messages: u64 = r.messages.values().sum();
    println!(
        "{}: {} cycles from cycle {}, {messages} messages on {} topics",
        out.display(),
        r.records,
        r.first_cycle,
        r.messages.len()
    );
    for (topic, n) in &r.messages {
        println!("  {topic:<15} {n:>8}");
    }
    println!(
        "exported in {:.0} ms: dump {} bytes, MCAP {} bytes ({:.2}× the dump)",
        r.seconds * 1e3,
        r.dump_bytes,
        r.mcap_bytes,
        r.size_ratio()
    );
    Ok(())
}
