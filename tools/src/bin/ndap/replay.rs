//! `ndap replay PATH`: re-run the controller on a flight-recorder dump and
//! check that it reproduces every command bit for bit.
//!
//! A window that starts at the controller's first cycle is replayed from a
//! controller built from the embedded config; one that starts mid-run from
//! its first controller checkpoint (the cycles before it are reported as
//! not checked).
//!
//! Exit status: 0 when every cycle matched; 1 on a mismatch (the first one
//! is printed) or when the file cannot be replayed (bad, truncated, or a
//! mid-run window without a checkpoint).

use anyhow::{Result, bail};
use clap::Args;
use ndap_daemon::recording;
use ndap_rt::recorder::reason;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct ReplayArgs {
    /// A dump written by ndapd (on FAULT or `ndapctl dump`), `*.ndaprec`.
    pub path: PathBuf,
    /// Also write the result as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

pub fn run(args: ReplayArgs) -> Result<()> {
    let (dump, report) = recording::replay_file(&args.path)?;
    let h = &dump.header;
    let first = dump.first_cycle().unwrap_or(0);
    println!(
        "{}: {} dump, {} at {} Hz, {} cycles ({}..={}), ring of {}{}",
        args.path.display(),
        reason::name(h.reason),
        h.profile,
        h.rate_hz,
        dump.records.len(),
        first,
        first + dump.records.len().saturating_sub(1) as u64,
        h.capacity,
        if h.dropped > 0 {
            format!(", {} records lost while dumping", h.dropped)
        } else {
            String::new()
        }
    );
    if let Some(path) = &args.json {
        let m = report.mismatch.as_ref();
        let value = serde_json::json!({
            "file": args.path.display().to_string(),
            "cycles_in_file": dump.records.len(),
            "checkpoints_in_file": dump.checkpoints.len(),
            "replayed_from_cycle": report.from_cycle,
            "cycles_not_checked": report.skipped,
            "checkpoints_matched": report.checkpoints_matched,
            "cycles_replayed": report.cycles,
            "commands_compared": report.commands,
            "identical": m.is_none(),
            "first_mismatch": m.map(|m| serde_json::json!({
                "cycle": m.cycle,
                "field": m.field,
                "recorded": m.recorded,
                "replayed": m.replayed,
            })),
        });
        std::fs::write(path, serde_json::to_string_pretty(&value)? + "\n")
            .map_err(|e| anyhow::anyhow!("cannot write --json {}: {e}", path.display()))?;
    }
    if report.from_cycle > 0 {
        println!(
            "starting from the checkpoint at cycle {} (the first of {} in the file); the {} cycles before it are not checked",
            report.from_cycle,
            dump.checkpoints.len(),
            report.skipped
        );
    }
    match &report.mismatch {
        None => {
            let checkpoints = match report.checkpoints_matched {
                0 => String::new(),
                n => format!(", and the controller's state at {n} later checkpoints"),
            };
            println!(
                "replayed {} cycles: all {} commands identical bit for bit{checkpoints}",
                report.cycles, report.commands
            );
            Ok(())
        }
        Some(m) => {
            println!("replayed {} cycles: MISMATCH at {m}", report.cycles);
            bail!(
                "{}: the replay diverged from the recording at cycle {} ({})",
                args.path.display(),
                m.cycle,
                m.field
            )
        }
    }
}
