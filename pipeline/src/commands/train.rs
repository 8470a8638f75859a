use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde_json::json;
use stackpick_classify::cnn::{MODEL_CARD_FORMAT, card_path, default_model_path};
use stackpick_schemas::DatasetSummary;
use stackpick_train::{TrainConfig, export_onnx, load_dataset, train};

use super::print_json;
use crate::output::progress;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// A `stackpick dataset` folder.
    #[arg(long)]
    pub data: PathBuf,
    /// Where to write the ONNX model (its card goes beside it as <model>.json, the curves as
    /// <model>.loss.png and <model>.accuracy.png).
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[arg(long, default_value_t = TrainConfig::default().epochs)]
    pub epochs: usize,
    #[arg(long, default_value_t = TrainConfig::default().batch)]
    pub batch: usize,
    #[arg(long, default_value_t = TrainConfig::default().lr)]
    pub lr: f64,
    #[arg(long, default_value_t = TrainConfig::default().lr_decay)]
    pub lr_decay: f64,
    /// Seed of the split, shuffles, augmentation, initialisation and dropout.
    #[arg(long, default_value_t = TrainConfig::default().seed)]
    pub seed: u64,
    /// Use only the first N images (quick runs).
    #[arg(long)]
    pub limit: Option<usize>,
    /// Turn augmentation off.
    #[arg(long)]
    pub no_augment: bool,
    /// Print the final card as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

fn with_suffix(path: &Path, suffix: &str) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(suffix);
    PathBuf::from(s)
}

pub fn run(a: Args) -> Result<()> {
    let out = a.out.clone().unwrap_or_else(default_model_path);
    let summary: DatasetSummary = serde_json::from_str(
        &std::fs::read_to_string(a.data.join("summary.json"))
            .with_context(|| format!("reading {}/summary.json", a.data.display()))?,
    )
    .with_context(|| format!("{}/summary.json is not a dataset summary", a.data.display()))?;
    let cfg = TrainConfig {
        epochs: a.epochs,
        batch: a.batch,
        lr: a.lr,
        lr_decay: a.lr_decay,
        seed: a.seed,
        augment: !a.no_augment,
        ..TrainConfig::default()
    };
    anyhow::ensure!(
        cfg.epochs > 0 && cfg.batch > 0,
        "--epochs and --batch must be > 0"
    );
    tracing::info!(data = %a.data.display(), "loading the dataset");
    let data = load_dataset(&a.data, a.limit)?;
    anyhow::ensure!(
        data.len() >= 10,
        "the dataset has only {} images",
        data.len()
    );
    let pb = progress(0, "train");
    let trained = train(
        &data,
        &cfg,
        |epoch, step, steps| {
            if step == 1 {
                pb.set_length(steps as u64);
                pb.set_position(0);
                pb.set_message(format!("epoch {epoch}"));
            }
            pb.set_position(step as u64);
        },
        |e| {
            pb.suspend(|| {
                eprintln!(
                    "epoch {}: train loss {:.4} acc {:.4} | val loss {:.4} acc {:.4} (stable {:.4}, unstable {:.4}) | {:.0} s",
                    e.epoch, e.train_loss, e.train_accuracy, e.val_loss, e.val_accuracy,
                    e.val_stable_recall, e.val_unstable_recall, e.seconds
                )
            });
        },
    );
    pb.finish_and_clear();
    if let Some(dir) = out.parent() {
        std::fs::create_dir_all(dir).ok();
    }
    export_onnx(&trained.model, &out)?;
    let ep = &trained.epochs;
    crate::plots::curves_png(
        &with_suffix(&out, ".loss.png"),
        "CNN training: binary cross-entropy",
        "loss",
        &[
            ("train", ep.iter().map(|e| e.train_loss).collect()),
            ("validation", ep.iter().map(|e| e.val_loss).collect()),
        ],
    )?;
    crate::plots::curves_png(
        &with_suffix(&out, ".accuracy.png"),
        "CNN training: accuracy",
        "accuracy",
        &[
            ("train", ep.iter().map(|e| e.train_accuracy).collect()),
            ("validation", ep.iter().map(|e| e.val_accuracy).collect()),
        ],
    )?;
    let best = &ep[trained.best_epoch - 1];
    let command: Vec<String> = std::env::args().collect();
    let card = json!({
        "format": MODEL_CARD_FORMAT,
        "input": [3, stackpick_classify::cnn::INPUT_H, stackpick_classify::cnn::INPUT_W],
        "dataset_seed": summary.seed,
        "dataset": {"path": a.data.display().to_string(), "count": summary.count,
                    "stable": summary.stable, "unstable": summary.unstable,
                    "cases": summary.cases, "px_per_m": summary.px_per_m,
                    "command": format!("stackpick dataset --count {} --seed {} --out {}", summary.count, summary.seed, a.data.display())},
        "train": {"config": cfg, "train_images": trained.train_count,
                  "validation_images": trained.val_count, "limit": a.limit},
        "command": command.join(" "),
        "best_epoch": trained.best_epoch,
        "metrics": {"validation_accuracy": best.val_accuracy, "validation_stable_recall": best.val_stable_recall,
                    "validation_unstable_recall": best.val_unstable_recall, "validation_loss": best.val_loss,
                    "train_accuracy": best.train_accuracy},
        "epochs": ep,
        "architecture": "conv3x3(32)-relu-maxpool2, conv3x3(64)-relu-maxpool2, conv3x3(128)-relu-maxpool2, flatten, fc512-relu, dropout0.5, fc1-sigmoid",
        "onnx": {"opset": 18, "input": "position 0: [batch, 3, 60, 80] f32 in [0,1]", "output": "position 0: [batch, 1] P(stable)"},
    });
    std::fs::write(card_path(&out), serde_json::to_string_pretty(&card)? + "\n")?;
    if a.json {
        print_json(&card);
    } else {
        println!(
            "model {} (best epoch {}: validation accuracy {:.4}); card {}",
            out.display(),
            trained.best_epoch,
            best.val_accuracy,
            card_path(&out).display()
        );
    }
    Ok(())
}
