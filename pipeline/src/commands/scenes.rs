use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::Result;
use serde_json::json;
use stackpick_twin::scene::scene_to_line;

use super::{CasesArg, generate, print_json};
use crate::output::write_lines_atomic;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Number of scenes.
    #[arg(long)]
    pub count: u64,
    /// Seed; scene k of seed S is the same whatever the thread count.
    #[arg(long)]
    pub seed: u64,
    #[command(flatten)]
    pub cases: CasesArg,
    /// Which generator: `table1` (the paper's Table 1, the default) or `skyline` (a second
    /// generator with other habits, for measuring only: touching neighbours, narrow contacts,
    /// small boxes, centres of mass near support edges; `--cases` does not apply).
    #[arg(long, value_enum, default_value_t = Generator::Table1)]
    pub generator: Generator,
    /// Scene file to write (JSON Lines, format stackpick.scene/1).
    #[arg(long)]
    pub out: PathBuf,
    /// Print a machine-readable summary on stdout.
    #[arg(long)]
    pub json: bool,
}

/// The scene generators.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Generator {
    Table1,
    Skyline,
}

pub fn run(a: Args) -> Result<()> {
    let scenes = match a.generator {
        Generator::Table1 => generate(a.seed, 0, a.count, &a.cases.cases, true),
        Generator::Skyline => {
            use rayon::prelude::*;
            (0..a.count)
                .into_par_iter()
                .map(|i| stackpick_twin::generate_skyline(a.seed, i))
                .collect()
        }
    };
    write_lines_atomic(&a.out, scenes.iter().map(scene_to_line))?;
    let mut per_case: BTreeMap<String, usize> = BTreeMap::new();
    for s in &scenes {
        *per_case.entry(s.case.to_string()).or_default() += 1;
    }
    let boxes: usize = scenes.iter().map(|s| s.boxes.len()).sum();
    let targets: usize = scenes.iter().map(|s| s.targets.len()).sum();
    let n = scenes.len().max(1) as f64;
    let summary = json!({
        "count": scenes.len(), "seed": a.seed, "generator": format!("{:?}", a.generator).to_lowercase(), "cases": a.cases.cases, "per_case": per_case,
        "boxes_mean": boxes as f64 / n, "targets_mean": targets as f64 / n,
        "out": a.out.display().to_string(),
    });
    if a.json {
        print_json(&summary);
    } else {
        eprintln!(
            "wrote {} scenes to {} ({:.1} boxes, {:.2} targets per scene)",
            scenes.len(),
            a.out.display(),
            boxes as f64 / n,
            targets as f64 / n
        );
    }
    Ok(())
}
