//! The segmenter's network (work in progress for the segmenter issue): a small encoder–decoder
//! that maps an RGB frame to the ¼-resolution interior / seam / background cells of
//! `stackpick_segment::maps`, trained on frames of `capture::aisle` drawn on the fly (seeded),
//! exported to ONNX for ONNX Runtime. Only operations burn-onnx exports are used (2-D
//! convolutions, nearest-neighbour resizing, concatenation).
//!
//! Layers: a 4 × 4 stride-4 stem (24 channels, ¼ resolution), 3 × 3 convolutions to 48, then
//! down to ⅛ (64) and 1/16 (96) with stride 2, back up by nearest resizing and 3 × 3
//! convolutions with the skip connections of the same resolution, and a 1 × 1 head with three
//! logits per cell. Input height and width must be multiples of 16.

use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::loss::CrossEntropyLossConfig;
use burn::nn::{PaddingConfig2d, Relu};
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};
use burn::tensor::{Device, Int, Tensor, TensorData};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use rayon::prelude::*;
use serde::Serialize;
use stackpick_capture::aisle::aisle_frame;
use stackpick_segment::maps::{STRIDE, maps_of_ids};

/// The network.
#[derive(Module, Debug)]
pub struct SegNet {
    stem: Conv2d,
    c1: Conv2d,
    down1: Conv2d,
    down2: Conv2d,
    up2: Conv2d,
    up1: Conv2d,
    head: Conv2d,
    relu: Relu,
}

fn conv3(i: usize, o: usize, stride: usize, device: &Device) -> Conv2d {
    Conv2dConfig::new([i, o], [3, 3])
        .with_stride([stride, stride])
        .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
        .init(device)
}

fn up(x: Tensor<4>, like: &Tensor<4>) -> Tensor<4> {
    let [_, _, h, w] = like.dims();
    interpolate(
        x,
        InterpolateOptions::new(InterpolateMode::Nearest).with_output_size([h, w]),
    )
}

impl SegNet {
    pub fn new(device: &Device) -> Self {
        Self {
            stem: Conv2dConfig::new([3, 24], [4, 4])
                .with_stride([4, 4])
                .init(device),
            c1: conv3(24, 48, 1, device),
            down1: conv3(48, 64, 2, device),
            down2: conv3(64, 96, 2, device),
            up2: conv3(96 + 64, 64, 1, device),
            up1: conv3(64 + 48, 48, 1, device),
            head: Conv2dConfig::new([48, 3], [1, 1]).init(device),
            relu: Relu::new(),
        }
    }

    /// Logits [B, 3, H/4, W/4] of an RGB batch [B, 3, H, W] in [0, 1].
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let r = |t| self.relu.forward(t);
        let a = r(self.c1.forward(r(self.stem.forward(x))));
        let b = r(self.down1.forward(a.clone()));
        let c = r(self.down2.forward(b.clone()));
        let u2 = r(self.up2.forward(Tensor::cat(vec![up(c, &b), b], 1)));
        let u1 = r(self
            .up1
            .forward(Tensor::cat(vec![up(u2, &a), a.clone()], 1)));
        self.head.forward(u1)
    }
}

/// Settings of a training run.
#[derive(Debug, Clone, Serialize)]
pub struct SegTrainConfig {
    pub steps: usize,
    pub batch: usize,
    /// Crop of each training frame (multiples of 16).
    pub crop: [usize; 2],
    /// Frames drawn at this size, then cropped.
    pub frame: [u32; 2],
    pub lr: f64,
    /// Loss weights of background, interior, seam (seams are rare and matter most).
    pub weights: [f32; 3],
    /// Seed of the frames, the crops and the initial weights.
    pub seed: u64,
}

impl Default for SegTrainConfig {
    fn default() -> Self {
        Self {
            steps: 2000,
            batch: 4,
            crop: [368, 640],
            frame: [1280, 720],
            lr: 2e-3,
            weights: [1.0, 1.0, 4.0],
            seed: 17,
        }
    }
}

/// One training crop: the pixels [3, h, w] in [0, 1] and the cell classes [h/4 · w/4].
pub fn crop_of(seed: u64, k: u64, cfg: &SegTrainConfig) -> Result<(Vec<f32>, Vec<i64>), String> {
    let [fw, fh] = cfg.frame;
    let [ch, cw] = cfg.crop;
    let f = aisle_frame(seed, k, fw, fh).map_err(|e| e.to_string())?;
    let mut r = Pcg64Mcg::seed_from_u64(seed ^ k.rotate_left(17));
    let s = STRIDE as usize;
    let max_u = (fw as usize).saturating_sub(cw) / s;
    let max_v = (fh as usize).saturating_sub(ch) / s;
    let (u0, v0) = (r.random_range(0..=max_u) * s, r.random_range(0..=max_v) * s);
    let mut px = vec![0f32; 3 * ch * cw];
    let mut ids = vec![0u16; ch * cw];
    for v in 0..ch {
        for u in 0..cw {
            let p = f.image.get_pixel((u0 + u) as u32, (v0 + v) as u32);
            for c in 0..3 {
                px[c * ch * cw + v * cw + u] = f32::from(p[c]) / 255.0;
            }
            ids[v * cw + u] = f.ids[(v0 + v) * fw as usize + u0 + u];
        }
    }
    let (_, _, cells) = maps_of_ids(&ids, cw as u32, ch as u32);
    Ok((px, cells.into_iter().map(i64::from).collect()))
}

/// What a training run did: the loss of every step.
pub struct SegTrained {
    pub model: SegNet,
    pub losses: Vec<f64>,
}

/// Trains from scratch; `progress(step, loss)` after every step.
pub fn train_seg(
    cfg: &SegTrainConfig,
    mut progress: impl FnMut(usize, f64),
) -> Result<SegTrained, String> {
    let device = Device::flex();
    let train_device = device.clone().autodiff();
    device.seed(cfg.seed);
    train_device.seed(cfg.seed);
    let mut model = SegNet::new(&train_device);
    let loss_fn = CrossEntropyLossConfig::new()
        .with_weights(Some(cfg.weights.to_vec()))
        .init(&train_device);
    let mut optim = AdamConfig::new().init();
    let [ch, cw] = cfg.crop;
    let (mh, mw) = (ch / STRIDE as usize, cw / STRIDE as usize);
    let mut losses = Vec::with_capacity(cfg.steps);
    for step in 0..cfg.steps {
        // The batch's crops drawn in parallel (each from its own seed: the same at any
        // thread count).
        let crops: Vec<(Vec<f32>, Vec<i64>)> = (0..cfg.batch)
            .into_par_iter()
            .map(|b| crop_of(cfg.seed, (step * cfg.batch + b) as u64, cfg))
            .collect::<Result<_, _>>()?;
        let (mut px, mut cells) = (Vec::new(), Vec::new());
        for (p, c) in crops {
            px.extend(p);
            cells.extend(c);
        }
        let n = cfg.batch;
        let x = Tensor::<4>::from_data(TensorData::new(px, [n, 3, ch, cw]), &device).autodiff();
        let y =
            Tensor::<1, Int>::from_data(TensorData::new(cells, [n * mh * mw]), &device).autodiff();
        let logits = model
            .forward(x)
            .permute([0, 2, 3, 1])
            .reshape([n * mh * mw, 3]);
        let loss = loss_fn.forward(logits, y);
        let l = f64::from(loss.clone().into_scalar::<f32>());
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = optim.step(cfg.lr, model, grads);
        losses.push(l);
        progress(step + 1, l);
    }
    Ok(SegTrained {
        model: model.valid(),
        losses,
    })
}

/// Exports `model` to ONNX for frames of `height` × `width` (multiples of 16; one frame a
/// run): input `frame` [1, 3, height, width] in [0, 1], output the logits [1, 3, height/4,
/// width/4].
pub fn export_seg_onnx(
    model: &SegNet,
    path: &std::path::Path,
    [height, width]: [usize; 2],
) -> Result<(), String> {
    if height % 16 != 0 || width % 16 != 0 {
        return Err(format!(
            "{height}×{width}: the network takes heights and widths that are multiples of 16"
        ));
    }
    let device = Device::flex();
    let model = model.clone();
    let sample = Tensor::<4>::zeros([1, 3, height, width], &device);
    let onnx = burn_onnx::export::OnnxExporter::new()
        .export(&model, sample, SegNet::forward)
        .map_err(|e| e.to_string())?;
    let tmp = path.with_extension("onnx.partial");
    onnx.save(&tmp).map_err(|e| e.to_string())?;
    std::fs::rename(&tmp, path).map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The flex device's random state is the process's: tests that seed it take turns.
    static DEVICE: std::sync::Mutex<()> = std::sync::Mutex::new(());

    /// The weighted cross-entropy of always answering the classes' frequencies in `cells`:
    /// what a network that learnt nothing but the priors scores.
    fn prior_loss(cells: &[i64], w: [f32; 3]) -> f64 {
        let mut n = [0f64; 3];
        for &c in cells {
            n[c as usize] += 1.0;
        }
        let total: f64 = n.iter().sum();
        let (mut num, mut den) = (0.0, 0.0);
        for c in 0..3 {
            if n[c] > 0.0 {
                num += f64::from(w[c]) * n[c] * -(n[c] / total).ln();
                den += f64::from(w[c]) * n[c];
            }
        }
        num / den
    }

    /// A short seeded run on small crops learns more than the class priors: the loss of its
    /// last steps is under what always answering the classes' frequencies scores on the same
    /// crops; the same seed gives the same losses; the logits have the contract's shape (three
    /// per ¼-resolution cell).
    #[test]
    fn a_short_run_learns_more_than_the_priors_and_is_reproducible() {
        let _turn = DEVICE.lock().unwrap_or_else(|e| e.into_inner());
        let cfg = SegTrainConfig {
            steps: 60,
            batch: 2,
            crop: [96, 160],
            frame: [320, 180],
            lr: 3e-3,
            ..Default::default()
        };
        let a = train_seg(&cfg, |_, _| {}).unwrap();
        let last = &a.losses[50..];
        let model_loss = last.iter().sum::<f64>() / last.len() as f64;
        let mut cells = Vec::new();
        for k in 100..120 {
            cells.extend(crop_of(cfg.seed, k, &cfg).unwrap().1);
        }
        let prior = prior_loss(&cells, cfg.weights);
        assert!(
            model_loss < prior,
            "loss {:.3} → {model_loss:.3}, priors {prior:.3}",
            a.losses[0]
        );
        let b = train_seg(&cfg, |_, _| {}).unwrap();
        assert_eq!(a.losses, b.losses);
        let device = Device::flex();
        let out = a
            .model
            .forward(Tensor::<4>::zeros([1, 3, 96, 160], &device));
        assert_eq!(out.dims(), [1, 3, 24, 40]);
    }

    /// The exported ONNX gives what burn gives, through ONNX Runtime (the product's runtime).
    #[test]
    fn the_exported_network_runs_in_onnx_runtime_as_in_burn() {
        let _turn = DEVICE.lock().unwrap_or_else(|e| e.into_inner());
        let device = Device::flex();
        device.seed(3);
        let model = SegNet::new(&device);
        let dir = std::env::temp_dir().join(format!("stackpick-seg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("seg.onnx");
        export_seg_onnx(&model, &path, [96, 160]).unwrap();
        assert!(export_seg_onnx(&model, &path, [90, 160]).is_err());
        let mut r = Pcg64Mcg::seed_from_u64(9);
        let x: Vec<f32> = (0..3 * 96 * 160)
            .map(|_| r.random_range(0.0..1.0))
            .collect();
        let burn_out: Vec<f32> = model
            .forward(Tensor::<4>::from_data(
                TensorData::new(x.clone(), [1, 3, 96, 160]),
                &device,
            ))
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let env = stackpick_classify::cnn::environment().unwrap();
        let mut session = ort::session::Session::builder(env)
            .unwrap()
            .commit_from_file(&path)
            .unwrap();
        let arr = ndarray::Array4::from_shape_vec((1, 3, 96, 160), x).unwrap();
        let input = ort::value::TensorRef::from_array_view(arr.view()).unwrap();
        let outputs = session.run(ort::inputs![input]).unwrap();
        let (shape, y) = outputs[0].try_extract_tensor::<f32>().unwrap();
        assert_eq!(shape.to_vec(), vec![1, 3, 24, 40]);
        let worst = y
            .iter()
            .zip(&burn_out)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        assert!(worst <= 1e-4, "largest difference {worst}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
