use std::path::PathBuf;

use anyhow::Result;
use stackpick_complement::RenderConfig;

use super::dataset::{build, report};
use crate::output::StagedDir;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Where to write the demo dataset (replaced if it exists).
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// Number of images.
    #[arg(long, default_value_t = 48)]
    pub count: usize,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Print the summary as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: Args) -> Result<()> {
    let staged = StagedDir::new(&a.out, true)?;
    let built = build(
        staged.path(),
        a.count,
        a.seed,
        &[1, 2, 3, 4],
        &RenderConfig::default(),
        true,
    )?;
    staged.commit()?;
    report(&built, &a.out, a.json);
    Ok(())
}
