//! `ndap soak --minutes M`: simulator, daemon and NDAP episodes, continuously.

use anyhow::{Result, bail};
use clap::Args;

#[derive(Args, Debug)]
pub struct SoakArgs {}

pub fn run(_args: SoakArgs) -> Result<()> {
    bail!("`ndap soak` is not built yet")
}
