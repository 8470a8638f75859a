//! Training the reference paper's CNN for the classify stage (burn 0.22, `flex` CPU backend)
//! and exporting it to ONNX (burn-onnx), so the product runs it through ONNX Runtime.
//!
//! Network: 3 × 3 convolutions with 32, 64, 128 filters, each followed by ReLU and 2 × 2
//! max-pooling; flatten; fully connected 512 with ReLU; dropout 0.5; one sigmoid output
//! (P(stable)). Input: [`stackpick_classify::cnn::preprocess`] of the complement image, RGB
//! 80 × 60 in [0, 1] — the same function the assessor uses.
//!
//! Data: a `stackpick dataset` folder; 80/20 train/validation split by a seeded shuffle.
//! Augmentation (train only): horizontal mirror (stability is mirror-symmetric), brightness and
//! contrast jitter, and a shift of up to ±2 px along the shelf. No vertical shift or scaling:
//! the image scale is fixed and the floor is the bottom row.

pub mod seg;

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::loss::BinaryCrossEntropyLossConfig;
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::nn::{Dropout, DropoutConfig, Linear, LinearConfig, Relu};
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::activation::sigmoid;
use burn::tensor::{Device, Int, Tensor, TensorData};
use burn_onnx::export::{AxisSpec, InputSpec, OnnxExporter};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use rayon::prelude::*;
use serde::Serialize;
use stackpick_classify::cnn::{INPUT_H, INPUT_W, preprocess};
use stackpick_schemas::DatasetRecord;

pub const PLANE: usize = INPUT_W * INPUT_H;
pub const VALUES: usize = 3 * PLANE;

/// Errors of training.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("{path}: {message}")]
    Data { path: PathBuf, message: String },
    #[error("export: {0}")]
    Export(String),
    #[error("{0}")]
    Io(#[from] std::io::Error),
}

/// The network.
#[derive(Module, Debug)]
pub struct Cnn {
    conv1: Conv2d,
    conv2: Conv2d,
    conv3: Conv2d,
    pool: MaxPool2d,
    relu: Relu,
    fc1: Linear,
    dropout: Dropout,
    fc2: Linear,
}

impl Cnn {
    pub fn new(device: &Device) -> Self {
        // 60×80 → conv 58×78 → pool 29×39 → conv 27×37 → pool 13×18 → conv 11×16 → pool 5×8
        let flat = 128 * 5 * 8;
        Self {
            conv1: Conv2dConfig::new([3, 32], [3, 3]).init(device),
            conv2: Conv2dConfig::new([32, 64], [3, 3]).init(device),
            conv3: Conv2dConfig::new([64, 128], [3, 3]).init(device),
            pool: MaxPool2dConfig::new([2, 2]).with_strides([2, 2]).init(),
            relu: Relu::new(),
            fc1: LinearConfig::new(flat, 512).init(device),
            dropout: DropoutConfig::new(0.5).init(),
            fc2: LinearConfig::new(512, 1).init(device),
        }
    }

    /// Logit of P(stable), [B, 1], for [B, 3, 60, 80] input.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let x = self.pool.forward(self.relu.forward(self.conv1.forward(x)));
        let x = self.pool.forward(self.relu.forward(self.conv2.forward(x)));
        let x = self.pool.forward(self.relu.forward(self.conv3.forward(x)));
        let x: Tensor<2> = x.flatten(1, 3);
        let x = self.relu.forward(self.fc1.forward(x));
        let x = self.dropout.forward(x);
        self.fc2.forward(x)
    }

    /// P(stable), [B, 1]: what is exported.
    pub fn forward_prob(&self, x: Tensor<4>) -> Tensor<2> {
        sigmoid(self.forward(x))
    }

    /// P(stable) for preprocessed images, on the plain (inference) device.
    pub fn predict(&self, images: &[Vec<f32>], device: &Device) -> Vec<f32> {
        let n = images.len();
        let mut data = Vec::with_capacity(n * VALUES);
        for x in images {
            data.extend_from_slice(x);
        }
        let x = Tensor::<4>::from_data(TensorData::new(data, [n, 3, INPUT_H, INPUT_W]), device);
        self.forward_prob(x)
            .into_data()
            .try_to_vec::<f32>()
            .expect("f32 output")
    }
}

/// The dataset in memory: preprocessed images as bytes (value × 255), labels, cases.
pub struct Data {
    pub images: Vec<Vec<u8>>,
    pub stable: Vec<bool>,
    pub case: Vec<u8>,
}

impl Data {
    pub fn len(&self) -> usize {
        self.images.len()
    }
    pub fn is_empty(&self) -> bool {
        self.images.is_empty()
    }
}

/// Loads a `stackpick dataset` folder (labels.jsonl + images), at most `limit` images.
pub fn load_dataset(dir: &Path, limit: Option<usize>) -> Result<Data, TrainError> {
    let labels = dir.join("labels.jsonl");
    let text = std::fs::read_to_string(&labels).map_err(|e| TrainError::Data {
        path: labels.clone(),
        message: format!("cannot read: {e}"),
    })?;
    let mut recs = Vec::new();
    for (i, line) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        let r: DatasetRecord = serde_json::from_str(line).map_err(|e| TrainError::Data {
            path: labels.clone(),
            message: format!("line {}: {e}", i + 1),
        })?;
        recs.push(r);
    }
    if let Some(n) = limit {
        recs.truncate(n);
    }
    let images: Vec<Vec<u8>> = recs
        .par_iter()
        .map(|r| -> Result<Vec<u8>, TrainError> {
            let path = dir.join(&r.image);
            let img = image::open(&path)
                .map_err(|e| TrainError::Data {
                    path: path.clone(),
                    message: format!("cannot read the image: {e}"),
                })?
                .to_rgb8();
            Ok(preprocess(&img)
                .into_iter()
                .map(|v| (v * 255.0).round() as u8)
                .collect())
        })
        .collect::<Result<_, _>>()?;
    Ok(Data {
        images,
        stable: recs.iter().map(|r| r.stable).collect(),
        case: recs.iter().map(|r| r.case).collect(),
    })
}

/// Training settings.
#[derive(Debug, Clone, Serialize)]
pub struct TrainConfig {
    pub epochs: usize,
    pub batch: usize,
    pub lr: f64,
    /// Learning rate multiplied by this after every epoch.
    pub lr_decay: f64,
    pub validation_fraction: f64,
    /// Seed of the split, the shuffles, the augmentation, initialisation and dropout.
    pub seed: u64,
    pub augment: bool,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            epochs: 6,
            batch: 32,
            lr: 1e-3,
            lr_decay: 0.7,
            validation_fraction: 0.2,
            seed: 7,
            augment: true,
        }
    }
}

/// One epoch's figures.
#[derive(Debug, Clone, Serialize)]
pub struct EpochStats {
    pub epoch: usize,
    pub train_loss: f64,
    pub train_accuracy: f64,
    pub val_loss: f64,
    pub val_accuracy: f64,
    pub val_stable_recall: f64,
    pub val_unstable_recall: f64,
    pub seconds: f64,
}

/// The outcome: the best epoch's model (by validation accuracy) and the curves.
pub struct Trained {
    pub model: Cnn,
    pub epochs: Vec<EpochStats>,
    pub best_epoch: usize,
    pub train_count: usize,
    pub val_count: usize,
}

/// Augments one preprocessed image (bytes) into floats.
fn augment(src: &[u8], rng: &mut Pcg64Mcg, on: bool) -> Vec<f32> {
    let mut out = vec![0f32; VALUES];
    if !on {
        for (o, s) in out.iter_mut().zip(src) {
            *o = *s as f32 / 255.0;
        }
        return out;
    }
    let flip = rng.random_bool(0.5);
    let shift: i64 = rng.random_range(-2..=2);
    let gain: f32 = rng.random_range(0.85..1.15);
    let bias: f32 = rng.random_range(-0.06..0.06);
    for c in 0..3 {
        for y in 0..INPUT_H {
            for x in 0..INPUT_W {
                let mut sx = x as i64 - shift;
                if flip {
                    sx = INPUT_W as i64 - 1 - sx;
                }
                // Outside the image: the background (the image's own corner pixel).
                let v = if (0..INPUT_W as i64).contains(&sx) {
                    src[c * PLANE + y * INPUT_W + sx as usize]
                } else {
                    src[c * PLANE]
                };
                out[c * PLANE + y * INPUT_W + x] =
                    ((v as f32 / 255.0) * gain + bias).clamp(0.0, 1.0);
            }
        }
    }
    out
}

fn batch_tensor(images: &[Vec<f32>], device: &Device) -> Tensor<4> {
    let n = images.len();
    let mut data = Vec::with_capacity(n * VALUES);
    for x in images {
        data.extend_from_slice(x);
    }
    Tensor::<4>::from_data(TensorData::new(data, [n, 3, INPUT_H, INPUT_W]), device)
}

/// Mean BCE and accuracy/recalls of `model` on `idx`.
fn evaluate(model: &Cnn, data: &Data, idx: &[usize], device: &Device) -> (f64, f64, f64, f64) {
    let mut loss = 0.0;
    let (mut ss, mut su, mut us, mut uu) = (0usize, 0usize, 0usize, 0usize);
    for chunk in idx.chunks(128) {
        let imgs: Vec<Vec<f32>> = chunk
            .iter()
            .map(|&i| data.images[i].iter().map(|v| *v as f32 / 255.0).collect())
            .collect();
        let p = model.predict(&imgs, device);
        for (k, &i) in chunk.iter().enumerate() {
            let pk = (p[k] as f64).clamp(1e-7, 1.0 - 1e-7);
            let y = data.stable[i];
            loss -= if y { pk.ln() } else { (1.0 - pk).ln() };
            match (y, pk >= 0.5) {
                (true, true) => ss += 1,
                (true, false) => su += 1,
                (false, true) => us += 1,
                (false, false) => uu += 1,
            }
        }
    }
    let n = idx.len().max(1) as f64;
    let r = |a: usize, b: usize| {
        if a + b == 0 {
            0.0
        } else {
            a as f64 / (a + b) as f64
        }
    };
    (loss / n, (ss + uu) as f64 / n, r(ss, su), r(uu, us))
}

/// The 80/20 split: (train, validation) indices.
pub fn split(n: usize, cfg: &TrainConfig) -> (Vec<usize>, Vec<usize>) {
    let mut idx: Vec<usize> = (0..n).collect();
    idx.shuffle(&mut Pcg64Mcg::seed_from_u64(cfg.seed ^ 0x5017));
    let nv = ((n as f64) * cfg.validation_fraction).round() as usize;
    let val = idx[..nv].to_vec();
    let train = idx[nv..].to_vec();
    (train, val)
}

/// Trains on `data`; `progress(epoch, step, steps)` is called after every step and
/// `epoch_done` after every epoch.
pub fn train(
    data: &Data,
    cfg: &TrainConfig,
    mut progress: impl FnMut(usize, usize, usize),
    mut epoch_done: impl FnMut(&EpochStats),
) -> Trained {
    let device = Device::flex();
    let train_device = device.clone().autodiff();
    device.seed(cfg.seed);
    train_device.seed(cfg.seed);
    let (train_idx, val_idx) = split(data.len(), cfg);
    let mut rng = Pcg64Mcg::seed_from_u64(cfg.seed);
    let mut model = Cnn::new(&train_device);
    let loss_fn = BinaryCrossEntropyLossConfig::new()
        .with_logits(true)
        .init(&train_device);
    let mut optim = AdamConfig::new().init();
    let mut lr = cfg.lr;
    let mut epochs = Vec::new();
    let mut best: Option<(f64, usize, Cnn)> = None;
    let steps = train_idx.len() / cfg.batch;
    for epoch in 1..=cfg.epochs {
        let t0 = std::time::Instant::now();
        let mut order = train_idx.clone();
        order.shuffle(&mut rng);
        let (mut loss_sum, mut correct, mut seen) = (0.0, 0usize, 0usize);
        for step in 0..steps {
            let ids = &order[step * cfg.batch..(step + 1) * cfg.batch];
            let seeds: Vec<u64> = ids.iter().map(|_| rng.random()).collect();
            let imgs: Vec<Vec<f32>> = ids
                .par_iter()
                .zip(seeds.par_iter())
                .map(|(&i, &s)| {
                    augment(
                        &data.images[i],
                        &mut Pcg64Mcg::seed_from_u64(s),
                        cfg.augment,
                    )
                })
                .collect();
            let labels: Vec<i64> = ids.iter().map(|&i| data.stable[i] as i64).collect();
            let x = batch_tensor(&imgs, &device).autodiff();
            let y = Tensor::<2, Int>::from_data(
                TensorData::new(labels.clone(), [ids.len(), 1]),
                &device,
            )
            .autodiff();
            let logits = model.forward(x);
            let loss = loss_fn.forward(logits.clone(), y);
            let l: f32 = loss.clone().into_scalar();
            let preds: Vec<f32> = logits.into_data().try_to_vec::<f32>().expect("f32");
            let grads = GradientsParams::from_grads(loss.backward(), &model);
            model = optim.step(lr, model, grads);
            loss_sum += l as f64 * ids.len() as f64;
            seen += ids.len();
            correct += preds
                .iter()
                .zip(&labels)
                .filter(|(p, y)| (**p >= 0.0) == (**y == 1))
                .count();
            progress(epoch, step + 1, steps);
        }
        let valid = model.valid();
        let (val_loss, val_acc, sr, ur) = evaluate(&valid, data, &val_idx, &device);
        let stats = EpochStats {
            epoch,
            train_loss: loss_sum / seen.max(1) as f64,
            train_accuracy: correct as f64 / seen.max(1) as f64,
            val_loss,
            val_accuracy: val_acc,
            val_stable_recall: sr,
            val_unstable_recall: ur,
            seconds: t0.elapsed().as_secs_f64(),
        };
        epoch_done(&stats);
        if best.as_ref().is_none_or(|(a, _, _)| val_acc > *a) {
            best = Some((val_acc, epoch, valid));
        }
        epochs.push(stats);
        lr *= cfg.lr_decay;
    }
    let (_, best_epoch, model) = best.expect("at least one epoch");
    Trained {
        model,
        epochs,
        best_epoch,
        train_count: train_idx.len(),
        val_count: val_idx.len(),
    }
}

/// Exports `model` (inference mode) to ONNX with a dynamic batch axis.
pub fn export_onnx(model: &Cnn, path: &Path) -> Result<(), TrainError> {
    let device = Device::flex();
    let model = model.clone().valid();
    let sample = Tensor::<4>::zeros([1, 3, INPUT_H, INPUT_W], &device);
    let validation = Tensor::<4>::zeros([2, 3, INPUT_H, INPUT_W], &device);
    let specs = [InputSpec::new([
        AxisSpec::dynamic("batch"),
        AxisSpec::Static,
        AxisSpec::Static,
        AxisSpec::Static,
    ])];
    let onnx = OnnxExporter::new()
        .export_dynamic(&model, sample, validation, &specs, Cnn::forward_prob)
        .map_err(|e| TrainError::Export(e.to_string()))?;
    let tmp = path.with_extension("onnx.partial");
    onnx.save(&tmp)
        .map_err(|e| TrainError::Export(e.to_string()))?;
    std::fs::rename(&tmp, path)?;
    Ok(())
}

/// A model with the architecture and fresh (seeded) weights, on the inference device: for
/// tests that need a model without training one.
pub fn untrained(seed: u64) -> Cnn {
    let device = Device::flex();
    device.seed(seed);
    Cnn::new(&device)
}
