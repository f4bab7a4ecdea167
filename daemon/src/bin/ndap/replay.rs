//! `ndap replay PATH`: re-run the controller on a flight-recorder dump.

use anyhow::{Result, bail};
use clap::Args;

#[derive(Args, Debug)]
pub struct ReplayArgs {}

pub fn run(_args: ReplayArgs) -> Result<()> {
    bail!("`ndap replay` is not built yet")
}
