use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use rayon::prelude::*;
use serde_json::json;
use stackpick_schemas::{Label, Scene};
use stackpick_twin::{PhysicsConfig, label_scene};

use super::{load_scenes, print_json};
use crate::output::{progress, write_lines_atomic};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scene file (JSON Lines); every scene is checked before any is simulated.
    #[arg(long)]
    pub scenes: PathBuf,
    /// Label file to write, one line per scene.
    #[arg(long)]
    pub out: PathBuf,
    /// Simulate the whole protocol (settle, removal, 2 s) even once a label is decided: every
    /// box that ends beyond the thresholds in `moved`, the largest motion by the end. Without
    /// it a run stops once a box has moved 3 × / turned 5 × the thresholds (the same stable /
    /// unstable answer, about twice as fast).
    #[arg(long)]
    pub whole_run: bool,
    /// Print a machine-readable summary on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Labels every scene on all threads with a progress bar; the labels in scene order and the
/// seconds it took.
pub fn label_all(scenes: &[Scene], cfg: &PhysicsConfig, what: &str) -> (Vec<Label>, f64) {
    let pb = progress(scenes.len() as u64, what);
    let t = Instant::now();
    let labels: Vec<Label> = scenes
        .par_iter()
        .map(|s| {
            let l = label_scene(s, cfg);
            pb.inc(1);
            l
        })
        .collect();
    let secs = t.elapsed().as_secs_f64();
    pb.finish_and_clear();
    (labels, secs)
}

pub fn run(a: Args) -> Result<()> {
    let scenes = load_scenes(&a.scenes)?;
    let cfg = PhysicsConfig {
        stop_when_decided: !a.whole_run,
        ..PhysicsConfig::labelling()
    };
    tracing::info!(scenes = scenes.len(), file = %a.scenes.display(), "labelling");
    let (labels, secs) = label_all(&scenes, &cfg, "label");
    write_lines_atomic(
        &a.out,
        labels
            .iter()
            .map(|l| serde_json::to_string(l).expect("json")),
    )?;
    let stable = labels.iter().filter(|l| l.stable).count();
    let base_unstable = labels.iter().filter(|l| !l.base_stable).count();
    let summary = json!({
        "count": labels.len(), "stable": stable, "unstable": labels.len() - stable,
        "base_unstable": base_unstable, "seconds": secs,
        "refined": labels.iter().filter(|l| l.refined).count(),
        "scenes_per_s": labels.len() as f64 / secs.max(1e-9),
        "out": a.out.display().to_string(),
    });
    if a.json {
        print_json(&summary);
    } else {
        eprintln!(
            "labelled {} scenes: {} stable, {} unstable ({} already moved before removal); wrote {}",
            labels.len(),
            stable,
            labels.len() - stable,
            base_unstable,
            a.out.display()
        );
    }
    Ok(())
}
