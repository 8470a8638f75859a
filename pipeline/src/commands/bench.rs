use std::time::Instant;

use anyhow::Result;
use rayon::prelude::*;
use serde_json::json;
use stackpick_schemas::Scene;
use stackpick_twin::{PhysicsConfig, label_scene};

use super::{generate, print_json};

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub what: What,
}

#[derive(Debug, clap::Subcommand)]
pub enum What {
    /// Labelled scenes per second, per case and overall, on all cores and on one.
    Label {
        /// Scenes per case.
        #[arg(long, default_value_t = 200)]
        count: u64,
        #[arg(long, default_value_t = 9001)]
        seed: u64,
        /// Timed repeats; medians are reported.
        #[arg(long, default_value_t = 5)]
        repeats: usize,
        /// Print a machine-readable result on stdout.
        #[arg(long)]
        json: bool,
    },
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}

/// Median scenes/s over `repeats` runs of labelling every scene on `pool`.
fn throughput(pool: &rayon::ThreadPool, scenes: &[Scene], repeats: usize) -> f64 {
    let cfg = PhysicsConfig::default();
    let runs = (0..repeats)
        .map(|_| {
            let t = Instant::now();
            let stable = pool.install(|| {
                scenes
                    .par_iter()
                    .map(|s| label_scene(s, &cfg).stable as usize)
                    .sum::<usize>()
            });
            std::hint::black_box(stable);
            scenes.len() as f64 / t.elapsed().as_secs_f64()
        })
        .collect();
    median(runs)
}

pub fn run(a: Args) -> Result<()> {
    let What::Label {
        count,
        seed,
        repeats,
        json,
    } = a.what;
    anyhow::ensure!(
        count > 0 && repeats > 0,
        "--count and --repeats must be > 0"
    );
    let threads = rayon::current_num_threads();
    let all = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?;
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    let mut rows = Vec::new();
    let mut mixed = Vec::new();
    for case in 1..=4u8 {
        let scenes = generate(seed, 0, count, &[case], true);
        let boxes = scenes.iter().map(|s| s.boxes.len()).sum::<usize>() as f64 / count as f64;
        let multi = throughput(&all, &scenes, repeats);
        let single = throughput(&one, &scenes, repeats);
        rows.push(json!({"case": case, "scenes": count, "boxes_mean": boxes,
            "scenes_per_s": multi, "scenes_per_s_1_thread": single, "speedup": multi / single}));
        mixed.extend(scenes);
    }
    let multi = throughput(&all, &mixed, repeats);
    let single = throughput(&one, &mixed, repeats);
    let result = json!({
        "bench": "label", "threads": threads, "repeats": repeats, "seed": seed,
        "physics": serde_json::to_value(PhysicsConfig::default().settings())?,
        "per_case": rows,
        "overall": {"scenes": mixed.len(), "scenes_per_s": multi,
                    "scenes_per_s_1_thread": single, "speedup": multi / single},
    });
    if json {
        print_json(&result);
    } else {
        println!("labelled scenes per second (median of {repeats}), {threads} threads vs 1:");
        for r in &rows {
            println!(
                "  case {}: {:7.1} /s  (1 thread {:6.1} /s, {:.1} boxes per scene)",
                r["case"],
                r["scenes_per_s"].as_f64().unwrap_or(0.0),
                r["scenes_per_s_1_thread"].as_f64().unwrap_or(0.0),
                r["boxes_mean"].as_f64().unwrap_or(0.0)
            );
        }
        println!("  overall: {multi:7.1} /s  (1 thread {single:6.1} /s)");
    }
    Ok(())
}
