//! One module per subcommand.

pub mod assess;
pub mod bench;
pub mod bench_agree;
pub mod bench_ipc;
pub mod bench_twin;
pub mod dataset;
pub mod demo;
pub mod demo_dataset;
pub mod eval;
pub mod label;
pub mod plan;
pub mod plan_bench;
pub mod render;
pub mod replay;
pub mod run;
pub mod scenes;
pub mod seg_dataset;
pub mod seg_eval;
pub mod segment;
pub mod state;
pub mod train;
pub mod train_seg;
pub mod view;

use std::path::Path;

use anyhow::Result;
use rayon::prelude::*;
use stackpick_schemas::Scene;
use stackpick_twin::{PhysicsConfig, generate_scene, read_scenes};

use crate::output::progress;

/// The `--cases` option: a comma-separated list of Table-1 cases.
#[derive(Debug, Clone, clap::Args)]
pub struct CasesArg {
    /// Cases of the paper's Table 1 to generate, comma-separated; they take turns.
    #[arg(long, value_delimiter = ',', default_value = "1,2,3,4",
          value_parser = clap::value_parser!(u8).range(1..=4))]
    pub cases: Vec<u8>,
}

/// The `--px-per-m` option of commands that draw complement images.
#[derive(Debug, Clone, clap::Args)]
pub struct ScaleArg {
    /// Scale of the images (pixels per metre of shelf).
    #[arg(long, default_value_t = stackpick_complement::RenderConfig::default().px_per_m)]
    pub px_per_m: f64,
}

impl ScaleArg {
    /// The render settings, or an error for a scale outside (0, 1000].
    pub fn render_config(&self) -> Result<stackpick_complement::RenderConfig> {
        anyhow::ensure!(
            self.px_per_m.is_finite() && self.px_per_m > 0.0 && self.px_per_m <= 1000.0,
            "--px-per-m must be in (0, 1000], got {}",
            self.px_per_m
        );
        Ok(stackpick_complement::RenderConfig {
            px_per_m: self.px_per_m,
            ..Default::default()
        })
    }
}

/// Generates scenes `start..start + count` of `seed` in parallel, in index order.
pub fn generate(seed: u64, start: u64, count: u64, cases: &[u8], show: bool) -> Vec<Scene> {
    let cfg = PhysicsConfig::default();
    let pb = progress(count, "generate");
    if !show {
        pb.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let out: Vec<Scene> = (start..start + count)
        .into_par_iter()
        .map(|i| {
            let s = generate_scene(seed, i, cases, &cfg);
            pb.inc(1);
            s
        })
        .collect();
    pb.finish_and_clear();
    out
}

/// Reads a scene file, all of it validated before any work starts.
pub fn load_scenes(path: &Path) -> Result<Vec<Scene>> {
    Ok(read_scenes(path)?)
}

/// Prints `value` as one line of JSON on stdout.
pub fn print_json(value: &serde_json::Value) {
    println!("{}", serde_json::to_string(value).expect("json"));
}
