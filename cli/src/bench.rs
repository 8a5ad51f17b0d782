//! `rayfarm bench`: throughput figures of the render core.

use anyhow::Result;
use clap::Args;

/// Arguments of `rayfarm bench`.
#[derive(Args, Debug)]
pub struct BenchArgs {}

/// Run the benchmarks.
pub fn run(_a: BenchArgs) -> Result<()> {
    Ok(())
}
