//! `stackpick train-seg`: trains the learned segmenter from scratch on aisle frames drawn on
//! the fly (seeded), with checkpoints it resumes from, then exports the ONNX model and writes
//! its card (and the loss curve) beside it.

use std::path::PathBuf;

use anyhow::{Context, Result};
use serde_json::json;
use stackpick_train::seg::{Checkpointing, SegRun, SegTrainConfig, export_seg_onnx, train_seg};

use super::print_json;
use crate::output::progress;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Where to write the ONNX model (its card goes beside it as <model>.json, the loss curve
    /// as <model>.loss.png).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Checkpoint folder: a run finds its state there and goes on from it.
    #[arg(long, default_value = "target/train-seg")]
    pub checkpoints: PathBuf,
    /// Steps between checkpoints.
    #[arg(long, default_value_t = 25)]
    pub every: usize,
    /// Stop at the first checkpoint after this many minutes (run the same command again to go
    /// on).
    #[arg(long)]
    pub stop_after_minutes: Option<f64>,
    /// Stop at the checkpoint of this step (a multiple of --every); `--export-checkpoint`
    /// then exports that network.
    #[arg(long)]
    pub stop_at_step: Option<usize>,
    #[arg(long, default_value_t = SegTrainConfig::default().steps)]
    pub steps: usize,
    /// Frames a step.
    #[arg(long, default_value_t = SegTrainConfig::default().batch)]
    pub batch: usize,
    #[arg(long, default_value_t = SegTrainConfig::default().lr)]
    pub lr: f64,
    /// Seed of the frames and the initial weights (evaluate on other seeds).
    #[arg(long, default_value_t = SegTrainConfig::default().seed)]
    pub seed: u64,
    /// Input pixels a map cell: 4, or 2 (the fine head: cells of 4 frame pixels).
    #[arg(long, default_value_t = SegTrainConfig::default().stride)]
    pub stride: u32,
    /// Start from the network of this burnpack file (a checkpoint's step-*.model.bpk, e.g.
    /// the committed stages/segment/models/seg-train-checkpoint/…): a stride-4 network, or
    /// with --stride 2 also a stride-2 one (going on from a fine-head run).
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// Loss weight of the seam class (background and interior weigh 1).
    #[arg(long, default_value_t = SegTrainConfig::default().weights[2])]
    pub seam_weight: f32,
    /// Export the network of the checkpoint as it is (a look at a run under way: the card
    /// says which step of how many), without training.
    #[arg(long)]
    pub export_checkpoint: bool,
    /// Print the card as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: Args) -> Result<()> {
    let out = a
        .out
        .clone()
        .unwrap_or_else(stackpick_segment::model::default_model_path);
    let cfg = SegTrainConfig {
        steps: a.steps,
        batch: a.batch,
        lr: a.lr,
        seed: a.seed,
        stride: a.stride,
        init: a.init.clone(),
        weights: [1.0, 1.0, a.seam_weight],
        ..SegTrainConfig::default()
    };
    anyhow::ensure!(
        a.seam_weight.is_finite() && a.seam_weight > 0.0,
        "--seam-weight must be > 0, got {}",
        a.seam_weight
    );
    anyhow::ensure!(
        matches!(cfg.stride, 2 | 4),
        "--stride {}: the network's map is at stride 4 or 2",
        cfg.stride
    );
    if let Some(init) = &cfg.init {
        anyhow::ensure!(init.is_file(), "--init {}: no such file", init.display());
    }
    anyhow::ensure!(
        cfg.steps > 0 && cfg.batch > 0 && a.every > 0,
        "--steps, --batch and --every must be > 0"
    );
    anyhow::ensure!(
        cfg.lr.is_finite() && cfg.lr > 0.0,
        "--lr must be > 0, got {}",
        cfg.lr
    );
    let ck = Checkpointing {
        dir: a.checkpoints.clone(),
        every: a.every,
        stop_after: a
            .stop_after_minutes
            .map(|m| std::time::Duration::from_secs_f64(m.max(0.0) * 60.0)),
        stop_at_step: a.stop_at_step,
    };
    if let Some(s) = a.stop_at_step {
        anyhow::ensure!(
            s > 0 && s % a.every == 0,
            "--stop-at-step {s}: a checkpoint step, a multiple of --every {}",
            a.every
        );
    }
    if a.export_checkpoint {
        let (model, state) =
            stackpick_train::seg::checkpoint_model(&ck.dir).map_err(|e| anyhow::anyhow!(e))?;
        let trained = stackpick_train::seg::SegTrained {
            model,
            losses: state.losses,
            seconds: state.seconds,
        };
        return export(&a, &state.config, &out, &trained, Some(state.step));
    }
    let pb = progress(cfg.steps as u64, "train-seg");
    let mut smoothed = None::<f64>;
    let run = train_seg(&cfg, Some(&ck), |step, loss| {
        let s = smoothed.map_or(loss, |s| 0.98 * s + 0.02 * loss);
        smoothed = Some(s);
        pb.set_position(step as u64);
        pb.set_message(format!("loss {s:.4}"));
        if step % 50 == 0 {
            pb.suspend(|| tracing::info!(step, loss = s, "train-seg"));
        }
    })
    .map_err(|e| anyhow::anyhow!(e))?;
    pb.finish_and_clear();
    let trained = match run {
        SegRun::Stopped { step } => {
            println!(
                "stopped at step {step} of {} (checkpoint in {}); run the same command to go on",
                cfg.steps,
                ck.dir.display()
            );
            return Ok(());
        }
        SegRun::Finished(t) => t,
    };
    export(&a, &cfg, &out, &trained, None)
}

/// Writes the ONNX model, its loss curve and its card (`at_step`: a checkpoint's network, not
/// the finished run's).
fn export(
    a: &Args,
    cfg: &SegTrainConfig,
    out: &std::path::Path,
    trained: &stackpick_train::seg::SegTrained,
    at_step: Option<usize>,
) -> Result<()> {
    if let Some(dir) = out.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let shape = cfg.shape();
    export_seg_onnx(
        &trained.model,
        out,
        [shape.height as usize, shape.width as usize],
    )
    .map_err(|e| anyhow::anyhow!("exporting {}: {e}", out.display()))?;
    // The loss curve, in means of 25 steps.
    let means: Vec<f64> = trained
        .losses
        .chunks(25)
        .map(|c| c.iter().sum::<f64>() / c.len() as f64)
        .collect();
    let mut png = out.as_os_str().to_owned();
    png.push(".loss.png");
    crate::plots::curves_png(
        &PathBuf::from(png),
        "segmenter training: weighted cross-entropy (means of 25 steps)",
        "loss",
        &[("train", means.clone())],
    )?;
    let mut base = format!(
        "stackpick train-seg --steps {} --batch {} --lr {} --seed {}",
        cfg.steps, cfg.batch, cfg.lr, cfg.seed
    );
    if cfg.stride != 4 {
        base += &format!(" --stride {}", cfg.stride);
    }
    if let Some(init) = &cfg.init {
        base += &format!(" --init {}", init.display());
    }
    if cfg.weights != SegTrainConfig::default().weights {
        base += &format!(" --seam-weight {}", cfg.weights[2]);
    }
    let architecture = if cfg.stride == 2 {
        "conv4x4/4(24)-relu, conv3x3(48)-relu [a], conv3x3/2(64)-relu [b], conv3x3/2(96)-relu, nearest-up + [b] conv3x3(64)-relu, nearest-up + [a] conv3x3(48)-relu [u]; fine head: conv2x2/2(16)-relu, conv3x3(16)-relu [z], conv1x1 of [u] (16)-relu, nearest-up + [z] conv3x3(16)-relu, conv1x1(3)"
    } else {
        "conv4x4/4(24)-relu, conv3x3(48)-relu [a], conv3x3/2(64)-relu [b], conv3x3/2(96)-relu, nearest-up + [b] conv3x3(64)-relu, nearest-up + [a] conv3x3(48)-relu, conv1x1(3)"
    };
    let command = match at_step {
        None => base,
        Some(step) => format!(
            "{base} --every {} --stop-at-step {step} && {base} --export-checkpoint",
            a.every
        ),
    };
    let mut card = json!({
        "format": stackpick_segment::model::CARD_FORMAT,
        "shape": shape,
        "frame": cfg.frame,
        "classes": ["background", "interior", "seam"],
        "train": {"config": cfg, "steps_done": trained.losses.len(),
                  "frames": trained.losses.len() * cfg.batch, "seconds": trained.seconds,
                  "threads": rayon::current_num_threads(),
                  "data": format!("capture::aisle::aisle_frame(seed {}, k) for k in 0..{}, drawn on the fly at {}×{}", cfg.seed, trained.losses.len() * cfg.batch, cfg.frame[0], cfg.frame[1]),
                  "loss_first_25": means.first(), "loss_last_25": means.last()},
        "command": command,
        "architecture": architecture,
        "onnx": {"opset": 18, "input": format!("position 0: [1, 3, {}, {}] f32 in [0,1]: the frame shrunk by {} (block means), zero-padded right and bottom", shape.height, shape.width, shape.scale),
                 "output": format!("position 0: [1, 3, {}, {}] logits of background, interior, seam per cell of {} frame pixels", shape.height / shape.stride, shape.width / shape.stride, shape.cell_px())},
    });
    if let Some(step) = at_step {
        card["checkpoint"] = json!({"step": step, "of": cfg.steps,
            "note": "the network of a checkpoint of a run under way, not the finished run's"});
    }
    let card_path = stackpick_segment::model::card_path(out);
    std::fs::write(&card_path, serde_json::to_string_pretty(&card)? + "\n")
        .with_context(|| format!("writing {}", card_path.display()))?;
    if a.json {
        print_json(&card);
    } else {
        println!(
            "model {} ({} steps, {:.0} s; last loss {:.4}); card {}",
            out.display(),
            trained.losses.len(),
            trained.seconds,
            means.last().copied().unwrap_or(f64::NAN),
            card_path.display()
        );
    }
    Ok(())
}
