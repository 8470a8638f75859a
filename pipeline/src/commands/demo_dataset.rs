use std::path::PathBuf;

use anyhow::Result;
use rayon::prelude::*;
use serde_json::json;
use stackpick_complement::RenderConfig;

use super::dataset::{build, report};
use super::eval::{AssessorOpts, complement_for};
use super::{load_scenes, print_json};
use crate::output::StagedDir;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Where to write the demo dataset (replaced if it exists).
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// Number of images.
    #[arg(long, default_value_t = 48)]
    pub count: usize,
    /// Seed of the demo walls (not 1: that seed made the CNN's training data).
    #[arg(long, default_value_t = 11)]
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
    if !a.json {
        report(&built, &a.out, false);
    }
    // Judge every complement with each assessor, against its physics label.
    let scenes = load_scenes(&a.out.join("scenes.jsonl"))?;
    let labels: Vec<bool> = std::fs::read_to_string(a.out.join("labels.jsonl"))?
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).map(|v| v["stable"] == true))
        .collect::<Result<_, _>>()?;
    let opts = AssessorOpts {
        model: None,
        members: vec!["cnn".into(), "statics".into(), "twin".into()],
        policy: "unanimous".into(),
    };
    let mut rows = Vec::new();
    for name in ["cnn", "statics", "twin", "ensemble"] {
        let assessor = match opts.build(name) {
            Ok(x) => x,
            Err(e) => {
                eprintln!("  {name}: not available ({e:#})");
                continue;
            }
        };
        let with_image = assessor.needs_image();
        let said: Vec<bool> = scenes
            .par_iter()
            .enumerate()
            .map(|(i, s)| {
                assessor
                    .assess(&complement_for(s, a.seed, i, 0.0, with_image))
                    .map(|r| r.stable)
            })
            .collect::<Result<_, _>>()?;
        let right = said.iter().zip(&labels).filter(|(x, y)| x == y).count();
        let false_stable = said
            .iter()
            .zip(&labels)
            .filter(|(x, y)| **x && !**y)
            .count();
        rows.push(json!({"assessor": name, "right": right, "of": said.len(), "false_stable": false_stable}));
        if !a.json {
            println!(
                "  {name:>8}: {right}/{} complements judged as physics labels them, {false_stable} unstable ones called stable",
                said.len()
            );
        }
    }
    if a.json {
        let mut v = serde_json::to_value(&built.summary)?;
        v["out"] = a.out.display().to_string().into();
        v["seconds"] = built.seconds.into();
        v["assessors"] = json!(rows);
        print_json(&v);
    }
    Ok(())
}
