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
    /// One 1280×720 RGB frame from one process to another: iceoryx2 (zero-copy) against a
    /// Unix socket, in the same run (p50, p99).
    Ipc {
        #[arg(long, default_value_t = 500)]
        frames: usize,
        #[arg(long)]
        json: bool,
    },
    /// Frame-to-plan latency over the stage processes (1280×720, default stages), and replay
    /// speed of the recordings against their own span.
    Pipeline {
        /// Generated walls (one run of the process pipeline each, two orders per wall).
        #[arg(long, default_value_t = 50)]
        walls: u64,
        #[arg(long, default_value_t = 21)]
        seed: u64,
        /// Let the simulated robot take its modelled motion times (10 s a motion) divided by
        /// this speed-up, so a recording spans what a live run beside a rack does (1 = real
        /// time); without it the robot moves instantly.
        #[arg(long)]
        robot_speed: Option<f64>,
        /// The segmenter of the runs: `model-4` (the pipeline's default), `model` or
        /// `sim-truth` (the oracle, for a baseline in the same minutes).
        #[arg(long, default_value = "model-4")]
        segmenter: String,
        #[arg(long)]
        json: bool,
    },
    /// rapier's labels against an independent engine's (`scripts/mujoco_label.py` output):
    /// agreement over the walls the reference holds still with nothing removed, on the clear
    /// cases (reference moves < 5 mm and < 1°, or > 3 cm or > 5°), false "stable" against clear
    /// collapses, and walls rapier moves while settling.
    Agree {
        /// Scene file (JSON Lines).
        #[arg(long)]
        scenes: std::path::PathBuf,
        /// The reference engine's labels for the same scenes.
        #[arg(long)]
        reference: std::path::PathBuf,
        /// Write every disagreement (rapier's label and the reference's) to this file.
        #[arg(long)]
        errors: Option<std::path::PathBuf>,
        #[command(flatten)]
        physics: super::bench_agree::PhysicsOverrides,
        #[arg(long)]
        json: bool,
    },
    /// What the live twin's check is worth: surprises caught, false alarms, boxes harmed per
    /// 1 000 orders with and without the check, check latency, on walls in a rack that differs
    /// from the twin and pulls boxes out.
    Twin(super::bench_twin::TwinArgs),
    /// CNN inference latency through ONNX Runtime: one image at a time (median, p99), with 1 and
    /// 2 intra-op threads, plus preprocessing, against the same network in burn.
    Cnn {
        /// The ONNX model (default: the committed one).
        #[arg(long)]
        model: Option<std::path::PathBuf>,
        /// Timed single-image runs.
        #[arg(long, default_value_t = 500)]
        runs: usize,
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
fn throughput(
    pool: &rayon::ThreadPool,
    scenes: &[Scene],
    repeats: usize,
    cfg: &PhysicsConfig,
) -> f64 {
    let runs = (0..repeats)
        .map(|_| {
            let t = Instant::now();
            let stable = pool.install(|| {
                scenes
                    .par_iter()
                    .map(|s| label_scene(s, cfg).stable as usize)
                    .sum::<usize>()
            });
            std::hint::black_box(stable);
            scenes.len() as f64 / t.elapsed().as_secs_f64()
        })
        .collect();
    median(runs)
}

pub fn run(a: Args) -> Result<()> {
    match a.what {
        What::Ipc { frames, json } => super::bench_ipc::ipc(frames, json),
        What::Pipeline {
            walls,
            seed,
            robot_speed,
            segmenter,
            json,
        } => super::bench_ipc::pipeline(walls, seed, robot_speed, &segmenter, json),
        What::Label {
            count,
            seed,
            repeats,
            json,
        } => label(count, seed, repeats, json),
        What::Cnn { model, runs, json } => cnn(model, runs, json),
        What::Twin(t) => super::bench_twin::run(t),
        What::Agree {
            scenes,
            reference,
            errors,
            physics,
            json,
        } => super::bench_agree::run(scenes, reference, errors, physics, json),
    }
}

fn cnn(model: Option<std::path::PathBuf>, runs: usize, json: bool) -> Result<()> {
    use stackpick_classify::cnn::{CnnAssessor, default_model_path, preprocess};
    use stackpick_complement::{Face, RenderConfig, render_complement};
    anyhow::ensure!(runs >= 10, "--runs must be ≥ 10");
    let path = model.unwrap_or_else(default_model_path);
    let cfg = PhysicsConfig::default();
    let scenes: Vec<Scene> = (0..32)
        .map(|i| stackpick_twin::generate_scene(9100, i, &[1, 2, 3, 4], &cfg))
        .collect();
    let images: Vec<image::RgbImage> = scenes
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let f: Vec<Face> = stackpick_twin::complement_faces(s, &s.targets)
                .into_iter()
                .map(Face::from)
                .collect();
            render_complement(&f, &RenderConfig::default(), i as u64)
        })
        .collect();
    let inputs: Vec<Vec<f32>> = images.iter().map(preprocess).collect();
    let time = |f: &mut dyn FnMut(usize)| -> (f64, f64) {
        for i in 0..10 {
            f(i);
        }
        let mut v: Vec<f64> = (0..runs)
            .map(|i| {
                let t = Instant::now();
                f(i);
                t.elapsed().as_secs_f64() * 1e3
            })
            .collect();
        v.sort_by(f64::total_cmp);
        (v[v.len() / 2], v[(v.len() * 99) / 100])
    };
    let mut rows = Vec::new();
    for threads in [1usize, 2] {
        let a = CnnAssessor::load(&path, threads)?;
        let (p50, p99) = time(&mut |i| {
            std::hint::black_box(
                a.predict(&inputs[i % inputs.len()..i % inputs.len() + 1])
                    .expect("runs"),
            );
        });
        rows.push(
            json!({"engine": "onnxruntime", "threads": threads, "ms_p50": p50, "ms_p99": p99}),
        );
    }
    let (pre50, pre99) = time(&mut |i| {
        std::hint::black_box(preprocess(&images[i % images.len()]));
    });
    // The same network in burn (the trainer), as a baseline in the same process.
    let device = burn::tensor::Device::flex();
    let burn_model = stackpick_train::untrained(1);
    let (b50, b99) = time(&mut |i| {
        std::hint::black_box(
            burn_model.predict(&inputs[i % inputs.len()..i % inputs.len() + 1], &device),
        );
    });
    rows.push(json!({"engine": "burn-flex (same architecture)", "threads": rayon::current_num_threads(), "ms_p50": b50, "ms_p99": b99}));
    let result = json!({"bench": "cnn", "model": path.display().to_string(), "runs": runs,
        "single_image": rows, "preprocess_ms_p50": pre50, "preprocess_ms_p99": pre99});
    if json {
        print_json(&result);
    } else {
        println!("CNN, one 80×60 image per call, {runs} runs:");
        for r in &rows {
            println!(
                "  {} ({} threads): p50 {:.3} ms, p99 {:.3} ms",
                r["engine"].as_str().unwrap_or(""),
                r["threads"],
                r["ms_p50"].as_f64().unwrap_or(0.0),
                r["ms_p99"].as_f64().unwrap_or(0.0)
            );
        }
        println!("  preprocessing (resize 160×120 → 80×60): p50 {pre50:.3} ms, p99 {pre99:.3} ms");
    }
    Ok(())
}

fn label(count: u64, seed: u64, repeats: usize, json: bool) -> Result<()> {
    anyhow::ensure!(
        count > 0 && repeats > 0,
        "--count and --repeats must be > 0"
    );
    // The labeller as datasets and `stackpick label` run it: stopping once decided.
    let cfg = PhysicsConfig::labelling();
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
        let multi = throughput(&all, &scenes, repeats, &cfg);
        let single = throughput(&one, &scenes, repeats, &cfg);
        rows.push(json!({"case": case, "scenes": count, "boxes_mean": boxes,
            "scenes_per_s": multi, "scenes_per_s_1_thread": single, "speedup": multi / single}));
        mixed.extend(scenes);
    }
    let multi = throughput(&all, &mixed, repeats, &cfg);
    let single = throughput(&one, &mixed, repeats, &cfg);
    // Baselines on the same scenes, in the same process and minutes: the whole run of the
    // protocol (what stopping once decided saves), and the lighter solver used before the
    // MuJoCo cross-check (4 substeps, 60 Hz contacts; what fidelity costs).
    let whole = PhysicsConfig {
        stop_when_decided: false,
        ..cfg
    };
    let whole_multi = throughput(&all, &mixed, repeats, &whole);
    let light = PhysicsConfig {
        solver_iterations: 4,
        contact_hz: 60.0,
        refine_unsettled: false,
        drop_corner_contacts: false,
        ..whole
    };
    let light_multi = throughput(&all, &mixed, repeats, &light);
    // The labeller with rapier's own contacts at corners (what the corner filter costs).
    let corners_kept = PhysicsConfig {
        drop_corner_contacts: false,
        ..cfg
    };
    let kept_multi = throughput(&all, &mixed, repeats, &corners_kept);
    // Stopping once decided must not change an answer: count the labels that differ.
    let answers = |c: &PhysicsConfig| -> Vec<bool> {
        all.install(|| mixed.par_iter().map(|s| label_scene(s, c).stable).collect())
    };
    let decided = answers(&cfg);
    let changed = decided
        .iter()
        .zip(answers(&whole))
        .filter(|(a, b)| **a != *b)
        .count();
    let stable = decided.iter().filter(|s| **s).count();
    let corner_changed = decided
        .iter()
        .zip(answers(&corners_kept))
        .filter(|(a, b)| **a != *b)
        .count();
    let result = json!({
        "bench": "label", "threads": threads, "repeats": repeats, "seed": seed,
        "physics": serde_json::to_value(cfg.settings())?,
        "per_case": rows,
        "overall": {"scenes": mixed.len(), "stable": stable, "scenes_per_s": multi,
                    "scenes_per_s_1_thread": single, "speedup": multi / single},
        "whole_run": {"scenes_per_s": whole_multi, "saving": multi / whole_multi,
                      "labels_changed": changed},
        "light_solver": {"solver_iterations": 4, "contact_hz": 60.0, "stop_when_decided": false,
                         "scenes_per_s": light_multi, "cost_ratio": light_multi / whole_multi},
        "corner_contacts_kept": {"scenes_per_s": kept_multi, "cost_ratio": multi / kept_multi,
                                 "labels_changed": corner_changed},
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
        println!(
            "  the same scenes simulated to the end: {whole_multi:7.1} /s (stopping once decided is {:.2}× faster; {changed} of {} labels differ)",
            multi / whole_multi,
            mixed.len()
        );
        println!(
            "  ... and with 4 substeps and 60 Hz contacts: {light_multi:7.1} /s ({:.2}× the whole run's speed)",
            light_multi / whole_multi
        );
        println!(
            "  the labeller with rapier's contacts at corners: {kept_multi:7.1} /s (the corner filter costs {:.2}×; {corner_changed} of {} labels differ)",
            multi / kept_multi,
            mixed.len()
        );
    }
    Ok(())
}
