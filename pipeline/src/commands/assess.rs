use std::path::PathBuf;

use anyhow::{Context, Result};
use rayon::prelude::*;
use serde_json::json;

use super::eval::{AssessorOpts, complement_for};
use super::{load_scenes, print_json};
use crate::output::{progress, write_lines_atomic};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// cnn, statics, twin or ensemble.
    #[arg(long)]
    pub assessor: String,
    /// Scene file (JSON Lines); each scene's complement (its targets removed) is assessed.
    #[arg(long)]
    pub scenes: PathBuf,
    /// Output file (JSON Lines); stdout if absent.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Perturb each face edge by up to ± this (m) first, as segmentation error would.
    #[arg(long, default_value_t = 0.0)]
    pub noise: f64,
    #[command(flatten)]
    pub opts: AssessorOpts,
    /// Print a summary as JSON on stdout (with --out).
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: Args) -> Result<()> {
    anyhow::ensure!(
        a.noise.is_finite() && (0.0..=0.1).contains(&a.noise),
        "--noise must be within [0, 0.1] m, got {}",
        a.noise
    );
    let scenes = load_scenes(&a.scenes)?;
    let assessor = a.opts.build(&a.assessor)?;
    let with_image = assessor.needs_image();
    let pb = progress(scenes.len() as u64, "assess");
    let lines: Vec<serde_json::Value> = scenes
        .par_iter()
        .enumerate()
        .map(|(i, s)| -> Result<serde_json::Value> {
            let c = complement_for(s, 0, i, a.noise, with_image);
            let r = assessor
                .assess(&c)
                .with_context(|| format!("{}: scene {:?}", a.scenes.display(), s.id))?;
            pb.inc(1);
            Ok(
                json!({"id": s.id, "stable": r.stable, "p_stable": r.p_stable,
                      "explanation": r.explanation}),
            )
        })
        .collect::<Result<_>>()?;
    pb.finish_and_clear();
    let stable = lines.iter().filter(|l| l["stable"] == true).count();
    match &a.out {
        Some(path) => {
            write_lines_atomic(path, lines.iter().map(|l| l.to_string()))?;
            let summary = json!({"assessor": a.assessor, "count": lines.len(), "stable": stable,
                                 "unstable": lines.len() - stable, "out": path.display().to_string()});
            if a.json {
                print_json(&summary);
            } else {
                eprintln!(
                    "{}: {} of {} complements stable; wrote {}",
                    a.assessor,
                    stable,
                    lines.len(),
                    path.display()
                );
            }
        }
        None => {
            for l in &lines {
                println!("{l}");
            }
        }
    }
    Ok(())
}
