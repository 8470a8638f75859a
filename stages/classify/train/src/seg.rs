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
//!
//! With the fine head ([`FineHead`], `SegTrainConfig::stride` 2) the map has a cell every two
//! input pixels (4 frame pixels of a frame shrunk by 2, where a face under 10 cm on a side is
//! 4–7 cells across instead of 2–3): a 2 × 2 stride-2 stem of its own (16 channels) and a 3 × 3
//! convolution see the input at ½, the ¼ decoder's features are cut to 16 channels by a 1 × 1
//! convolution, resized up and joined with them, a 3 × 3 convolution (16) and a 1 × 1 head
//! give the logits. The rest is the stride-4 network's, so it can start from a trained one
//! (`SegTrainConfig::init`).

use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::loss::CrossEntropyLossConfig;
use burn::nn::{PaddingConfig2d, Relu};
use burn::optim::ModuleOptimizer;
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};
use burn::tensor::{Device, Int, Tensor, TensorData};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use stackpick_capture::aisle::aisle_frame;
use stackpick_segment::net::{NetShape, input_of, targets_of};
use std::path::{Path, PathBuf};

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
    /// The map at ½ of the input instead of ¼ (None: the stride-4 network).
    fine: Option<FineHead>,
}

/// The layers that take the stride-4 network's ¼ features to a map at ½ of the input.
#[derive(Module, Debug)]
pub struct FineHead {
    stem: Conv2d,
    c1: Conv2d,
    reduce: Conv2d,
    join: Conv2d,
    head: Conv2d,
}

impl FineHead {
    pub fn new(device: &Device) -> Self {
        Self {
            stem: Conv2dConfig::new([3, 16], [2, 2])
                .with_stride([2, 2])
                .init(device),
            c1: conv3(16, 16, 1, device),
            reduce: Conv2dConfig::new([48, 16], [1, 1]).init(device),
            join: conv3(16 + 16, 16, 1, device),
            head: Conv2dConfig::new([16, 3], [1, 1]).init(device),
        }
    }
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
    /// The stride-4 network, freshly initialised.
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
            fine: None,
        }
    }

    /// The network with a map cell every `stride` input pixels (4, or 2 with a fresh
    /// [`FineHead`]): the stride-4 network `self` is, with the fine head added at 2.
    pub fn at_stride(mut self, stride: usize, device: &Device) -> Result<Self, String> {
        match stride {
            4 => self.fine = None,
            2 => self.fine = Some(FineHead::new(device)),
            s => return Err(format!("stride {s}: the network's map is at stride 4 or 2")),
        }
        Ok(self)
    }

    /// Input pixels a map cell.
    pub fn stride(&self) -> usize {
        if self.fine.is_some() { 2 } else { 4 }
    }

    /// The ¼ decoder's features [B, 48, H/4, W/4].
    fn features(&self, x: Tensor<4>) -> Tensor<4> {
        let r = |t| self.relu.forward(t);
        let a = r(self.c1.forward(r(self.stem.forward(x))));
        let b = r(self.down1.forward(a.clone()));
        let c = r(self.down2.forward(b.clone()));
        let u2 = r(self.up2.forward(Tensor::cat(vec![up(c, &b), b], 1)));
        r(self
            .up1
            .forward(Tensor::cat(vec![up(u2, &a), a.clone()], 1)))
    }

    /// The stride-4 head's logits [B, 3, H/4, W/4] (with the fine head too: what the network
    /// it started from answers, while its shared layers are unchanged).
    pub fn forward_coarse(&self, x: Tensor<4>) -> Tensor<4> {
        self.head.forward(self.features(x))
    }

    /// Logits [B, 3, H/s, W/s] of an RGB batch [B, 3, H, W] in [0, 1], s the stride.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let Some(f) = &self.fine else {
            return self.forward_coarse(x);
        };
        let r = |t| self.relu.forward(t);
        let z = r(f.c1.forward(r(f.stem.forward(x.clone()))));
        let u = r(f.reduce.forward(self.features(x)));
        let j = r(f.join.forward(Tensor::cat(vec![up(u, &z), z], 1)));
        f.head.forward(j)
    }
}

/// Settings of a training run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SegTrainConfig {
    pub steps: usize,
    pub batch: usize,
    /// Frames drawn at this size (width, height), then shrunk by `scale`.
    pub frame: [u32; 2],
    pub scale: u32,
    /// Peak learning rate: reached after `warmup` steps, then down a cosine to 5 % of it.
    pub lr: f64,
    pub warmup: usize,
    /// Loss weights of background, interior, seam (seams are rare and matter most).
    pub weights: [f32; 3],
    /// Seed of the frames and the initial weights.
    pub seed: u64,
    /// Input pixels a map cell: 4, or 2 (the fine head).
    #[serde(default = "four")]
    pub stride: u32,
    /// Start from the network of this burnpack file (a checkpoint's `step-*.model.bpk`)
    /// instead of fresh weights: a stride-4 network (the fine head starts fresh), or at
    /// stride 2 also a stride-2 one, whole.
    #[serde(default)]
    pub init: Option<PathBuf>,
}

fn four() -> u32 {
    4
}

impl Default for SegTrainConfig {
    fn default() -> Self {
        Self {
            steps: 2400,
            batch: 4,
            frame: [1280, 720],
            scale: 2,
            lr: 2e-3,
            warmup: 50,
            weights: [1.0, 1.0, 4.0],
            seed: 17,
            stride: 4,
            init: None,
        }
    }
}

impl SegTrainConfig {
    /// The network's input for this run's frames.
    pub fn shape(&self) -> NetShape {
        NetShape::for_frame(self.frame[0], self.frame[1], self.scale).with_stride(self.stride)
    }

    /// The learning rate of step `step` (0-based).
    pub fn lr_at(&self, step: usize) -> f64 {
        if step < self.warmup {
            return self.lr * (step + 1) as f64 / self.warmup as f64;
        }
        let span = self.steps.saturating_sub(self.warmup).max(1) as f64;
        let t = ((step - self.warmup) as f64 / span).min(1.0);
        let floor = 0.05 * self.lr;
        floor + (self.lr - floor) * 0.5 * (1.0 + (std::f64::consts::PI * t).cos())
    }
}

/// One training sample: frame `k` of `seed`, as the network sees it ([3, h, w] planes) and
/// its cell classes.
pub fn sample_of(seed: u64, k: u64, cfg: &SegTrainConfig) -> Result<(Vec<f32>, Vec<i64>), String> {
    let [fw, fh] = cfg.frame;
    let shape = cfg.shape();
    let f = aisle_frame(seed, k, fw, fh).map_err(|e| e.to_string())?;
    let x = input_of(&f.image, &shape)?;
    let y = targets_of(&f.ids, fw, fh, &shape);
    Ok((x, y.into_iter().map(i64::from).collect()))
}

/// Where and how often a run keeps its state so that it can be resumed.
#[derive(Debug, Clone)]
pub struct Checkpointing {
    pub dir: PathBuf,
    /// Steps between checkpoints.
    pub every: usize,
    /// Stop (after a checkpoint) once the run has taken this long; resume later.
    pub stop_after: Option<std::time::Duration>,
    /// Stop at the checkpoint of this step (a multiple of `every`).
    pub stop_at_step: Option<usize>,
}

/// What a checkpoint's `state.json` holds.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SegCheckpoint {
    pub config: SegTrainConfig,
    /// Steps done.
    pub step: usize,
    pub losses: Vec<f64>,
    /// Wall seconds spent on the steps so far, over every resumption.
    pub seconds: f64,
}

const STATE_FILE: &str = "state.json";

fn ckpt_files(dir: &Path, step: usize) -> (PathBuf, PathBuf) {
    (
        dir.join(format!("step-{step:06}.model.bpk")),
        dir.join(format!("step-{step:06}.optim.bpk")),
    )
}

/// Reads the checkpoint in `dir`, if there is one.
pub fn read_checkpoint(dir: &Path) -> Result<Option<SegCheckpoint>, String> {
    let path = dir.join(STATE_FILE);
    match std::fs::read_to_string(&path) {
        Ok(text) => serde_json::from_str(&text)
            .map(Some)
            .map_err(|e| format!("{}: not a segmenter checkpoint: {e}", path.display())),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(format!("{}: {e}", path.display())),
    }
}

/// The network of the checkpoint in `dir` (for a look at a run under way), with its state.
pub fn checkpoint_model(dir: &Path) -> Result<(SegNet, SegCheckpoint), String> {
    let state = read_checkpoint(dir)?
        .ok_or_else(|| format!("{}: no checkpoint ({STATE_FILE}) there", dir.display()))?;
    let (m, _) = ckpt_files(dir, state.step);
    let device = Device::flex();
    let model = SegNet::new(&device)
        .at_stride(state.config.stride as usize, &device)?
        .try_load_file(&m)
        .map_err(|e| format!("{}: {e}", m.display()))?;
    Ok((model, state))
}

/// How a run ended.
pub enum SegRun {
    Finished(Box<SegTrained>),
    /// Stopped at a checkpoint after `Checkpointing::stop_after`; resume with the same call.
    Stopped {
        step: usize,
    },
}

/// What a finished run did: the loss of every step and the wall seconds it took.
pub struct SegTrained {
    pub model: SegNet,
    pub losses: Vec<f64>,
    pub seconds: f64,
}

fn save_checkpoint(
    ck: &Checkpointing,
    state: &SegCheckpoint,
    model: &SegNet,
    optim: &ModuleOptimizer,
) -> Result<(), String> {
    std::fs::create_dir_all(&ck.dir).map_err(|e| format!("{}: {e}", ck.dir.display()))?;
    let (m, o) = ckpt_files(&ck.dir, state.step);
    model
        .clone()
        .save_file(&m)
        .map_err(|e| format!("{}: {e}", m.display()))?;
    optim
        .save(&o)
        .map_err(|e| format!("{}: {e}", o.display()))?;
    // The state file names the step last: a crash before this leaves the previous one whole.
    let tmp = ck.dir.join("state.json.partial");
    let text = serde_json::to_string(state).map_err(|e| e.to_string())?;
    std::fs::write(&tmp, text).map_err(|e| format!("{}: {e}", tmp.display()))?;
    std::fs::rename(&tmp, ck.dir.join(STATE_FILE)).map_err(|e| e.to_string())?;
    // Older checkpoints are no longer needed.
    if let Ok(entries) = std::fs::read_dir(&ck.dir) {
        let keep = [m.file_name(), o.file_name()];
        for e in entries.flatten() {
            let name = e.file_name();
            let s = name.to_string_lossy();
            if s.starts_with("step-") && s.ends_with(".bpk") && !keep.contains(&Some(&name)) {
                std::fs::remove_file(e.path()).ok();
            }
        }
    }
    Ok(())
}

/// The network a run starts from: fresh weights, or those of `cfg.init` — a stride-4
/// network (at stride 2 its fine head starts fresh) or, at stride 2, a stride-2 network whole
/// (a run that goes on from a finished fine-head run with a schedule of its own). A stride-4
/// file is tried first, so a stride-4 start draws the fine head exactly as it always did.
fn initial_model(cfg: &SegTrainConfig, device: &Device) -> Result<SegNet, String> {
    let stride = cfg.stride as usize;
    let Some(init) = &cfg.init else {
        return SegNet::new(device).at_stride(stride, device);
    };
    match SegNet::new(device).try_load_file(init) {
        Ok(model) => model.at_stride(stride, device),
        Err(e4) if stride == 2 => SegNet::new(device)
            .at_stride(2, device)?
            .try_load_file(init)
            .map_err(|e2| {
                format!(
                    "{}: neither a stride-4 network ({e4}) nor a stride-2 one ({e2})",
                    init.display()
                )
            }),
        Err(e) => Err(format!("{}: not a stride-4 network: {e}", init.display())),
    }
}

/// Trains from scratch, or from the checkpoint in `ck.dir` when there is one (made with the
/// same settings; any other is an error naming the difference). The same settings give the
/// same losses however often the run was stopped and resumed: frame `k` of a step is drawn
/// from the seed and `k` alone, and a checkpoint holds the weights and the optimiser's state.
/// `progress(step, loss)` after every step.
pub fn train_seg(
    cfg: &SegTrainConfig,
    ck: Option<&Checkpointing>,
    mut progress: impl FnMut(usize, f64),
) -> Result<SegRun, String> {
    let device = Device::flex();
    let train_device = device.clone().autodiff();
    device.seed(cfg.seed);
    train_device.seed(cfg.seed);
    let mut model = initial_model(cfg, &train_device)?;
    let mut optim = AdamConfig::new().init();
    let mut state = SegCheckpoint {
        config: cfg.clone(),
        step: 0,
        losses: Vec::with_capacity(cfg.steps),
        seconds: 0.0,
    };
    if let Some(ck) = ck
        && let Some(found) = read_checkpoint(&ck.dir)?
    {
        if found.config != *cfg {
            return Err(format!(
                "{}: the checkpoint was made with other settings ({}) than these ({}); \
                 use another folder or the same settings",
                ck.dir.join(STATE_FILE).display(),
                serde_json::to_string(&found.config).unwrap_or_default(),
                serde_json::to_string(cfg).unwrap_or_default()
            ));
        }
        let (m, o) = ckpt_files(&ck.dir, found.step);
        model = model
            .try_load_file(&m)
            .map_err(|e| format!("{}: {e}", m.display()))?;
        optim = optim
            .load(&o)
            .map_err(|e| format!("{}: {e}", o.display()))?;
        state = found;
    }
    let loss_fn = CrossEntropyLossConfig::new()
        .with_weights(Some(cfg.weights.to_vec()))
        .init(&train_device);
    let shape = cfg.shape();
    let (h, w) = (shape.height as usize, shape.width as usize);
    let (mw, mh) = shape.map();
    let cells = (mw * mh) as usize;
    let started = std::time::Instant::now();
    let seconds_before = state.seconds;
    while state.step < cfg.steps {
        let step = state.step;
        // The batch's frames drawn in parallel (each from its own seed: the same at any
        // thread count).
        let samples: Vec<(Vec<f32>, Vec<i64>)> = (0..cfg.batch)
            .into_par_iter()
            .map(|b| sample_of(cfg.seed, (step * cfg.batch + b) as u64, cfg))
            .collect::<Result<_, _>>()?;
        let (mut px, mut ys) = (Vec::new(), Vec::new());
        for (p, c) in samples {
            px.extend(p);
            ys.extend(c);
        }
        let n = cfg.batch;
        let x = Tensor::<4>::from_data(TensorData::new(px, [n, 3, h, w]), &device).autodiff();
        let y = Tensor::<1, Int>::from_data(TensorData::new(ys, [n * cells]), &device).autodiff();
        let logits = model
            .forward(x)
            .permute([0, 2, 3, 1])
            .reshape([n * cells, 3]);
        let loss = loss_fn.forward(logits, y);
        let l = f64::from(loss.clone().into_scalar::<f32>());
        if !l.is_finite() {
            return Err(format!("step {}: the loss is {l}", step + 1));
        }
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = optim.step(cfg.lr_at(step), model, grads);
        state.losses.push(l);
        state.step += 1;
        state.seconds = seconds_before + started.elapsed().as_secs_f64();
        progress(state.step, l);
        if let Some(ck) = ck
            && (state.step.is_multiple_of(ck.every.max(1)) || state.step == cfg.steps)
        {
            save_checkpoint(ck, &state, &model, &optim)?;
            if state.step < cfg.steps && ck.stop_after.is_some_and(|d| started.elapsed() >= d) {
                return Ok(SegRun::Stopped { step: state.step });
            }
        }
    }
    Ok(SegRun::Finished(Box::new(SegTrained {
        model: model.valid(),
        losses: state.losses,
        seconds: state.seconds,
    })))
}

/// Exports `model` to ONNX for frames of `height` × `width` (multiples of 16; one frame a
/// run): input `frame` [1, 3, height, width] in [0, 1], output the logits [1, 3, height/s,
/// width/s], s its stride.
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
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;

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

    /// Small frames for the tests: 320 × 180 shrunk by 2 (input 160 × 96, 40 × 24 cells).
    fn small(steps: usize) -> SegTrainConfig {
        SegTrainConfig {
            steps,
            batch: 2,
            frame: [320, 180],
            scale: 2,
            lr: 3e-3,
            warmup: 5,
            ..Default::default()
        }
    }

    fn finished(run: SegRun) -> SegTrained {
        match run {
            SegRun::Finished(t) => *t,
            SegRun::Stopped { step } => panic!("stopped at step {step}"),
        }
    }

    /// A short seeded run learns more than the class priors: the loss of its last steps is
    /// under what always answering the classes' frequencies scores on other frames; the same
    /// seed gives the same losses; the logits have the contract's shape (three per cell of
    /// four input pixels).
    #[test]
    fn a_short_run_learns_more_than_the_priors_and_is_reproducible() {
        let _turn = DEVICE.lock().unwrap_or_else(|e| e.into_inner());
        let cfg = small(60);
        let a = finished(train_seg(&cfg, None, |_, _| {}).unwrap());
        let last = &a.losses[50..];
        let model_loss = last.iter().sum::<f64>() / last.len() as f64;
        let mut cells = Vec::new();
        for k in 1000..1020 {
            cells.extend(sample_of(cfg.seed, k, &cfg).unwrap().1);
        }
        let prior = prior_loss(&cells, cfg.weights);
        assert!(
            model_loss < prior,
            "loss {:.3} → {model_loss:.3}, priors {prior:.3}",
            a.losses[0]
        );
        let b = finished(train_seg(&cfg, None, |_, _| {}).unwrap());
        assert_eq!(a.losses, b.losses);
        let device = Device::flex();
        let out = a
            .model
            .forward(Tensor::<4>::zeros([1, 3, 96, 160], &device));
        assert_eq!(out.dims(), [1, 3, 24, 40]);
    }

    /// A run stopped at its checkpoints and resumed twice gives the losses and weights of the
    /// same run straight through; a checkpoint of other settings is refused, naming them.
    #[test]
    fn a_stopped_run_resumes_to_the_same_result() {
        let _turn = DEVICE.lock().unwrap_or_else(|e| e.into_inner());
        let cfg = small(9);
        let straight = finished(train_seg(&cfg, None, |_, _| {}).unwrap());
        let dir = tempfile::tempdir().unwrap();
        let ck = Checkpointing {
            dir: dir.path().join("ck"),
            every: 3,
            stop_after: Some(std::time::Duration::ZERO),
            stop_at_step: None,
        };
        let mut stops = Vec::new();
        let resumed = loop {
            match train_seg(&cfg, Some(&ck), |_, _| {}).unwrap() {
                SegRun::Stopped { step } => stops.push(step),
                SegRun::Finished(t) => break *t,
            }
        };
        assert_eq!(stops, vec![3, 6]);
        assert_eq!(resumed.losses, straight.losses);
        let device = Device::flex();
        let x = Tensor::<4>::ones([1, 3, 96, 160], &device);
        let (a, b) = (
            straight.model.forward(x.clone()).into_data(),
            resumed.model.forward(x).into_data(),
        );
        assert_eq!(a, b);
        let err = train_seg(&small(10), Some(&ck), |_, _| {}).err().unwrap();
        assert!(
            err.contains("other settings") && err.contains("\"steps\":9"),
            "{err}"
        );
    }

    /// The exported ONNX gives what burn gives, through ONNX Runtime (the product's runtime),
    /// for the stride-4 network and the one with the fine head.
    #[test]
    fn the_exported_network_runs_in_onnx_runtime_as_in_burn() {
        let _turn = DEVICE.lock().unwrap_or_else(|e| e.into_inner());
        let device = Device::flex();
        device.seed(3);
        let dir = std::env::temp_dir().join(format!("stackpick-seg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for stride in [4usize, 2] {
            let model = SegNet::new(&device).at_stride(stride, &device).unwrap();
            assert_eq!(model.stride(), stride);
            let path = dir.join(format!("seg-{stride}.onnx"));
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
            let (mh, mw) = (96 / stride as i64, 160 / stride as i64);
            assert_eq!(shape.to_vec(), vec![1, 3, mh, mw], "stride {stride}");
            assert_eq!(y.len(), burn_out.len());
            let worst = y
                .iter()
                .zip(&burn_out)
                .map(|(a, b)| (a - b).abs())
                .fold(0f32, f32::max);
            assert!(worst <= 1e-4, "stride {stride}: largest difference {worst}");
        }
        assert!(SegNet::new(&device).at_stride(3, &device).is_err());
        std::fs::remove_dir_all(&dir).ok();
    }

    /// The fine head starts from a trained stride-4 network: before a step its coarse head
    /// answers exactly what that network answers (the shared layers are its weights), its map
    /// has a cell every 2 input pixels, and a short run from there learns more than the
    /// priors of the finer cells. A file that is not a network is an error naming it.
    #[test]
    fn the_fine_head_starts_from_a_trained_network_and_learns() {
        let _turn = DEVICE.lock().unwrap_or_else(|e| e.into_inner());
        let base = finished(train_seg(&small(9), None, |_, _| {}).unwrap());
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("base.model.bpk");
        base.model.clone().save_file(&file).unwrap();
        let fine_cfg = |steps| SegTrainConfig {
            stride: 2,
            init: Some(file.clone()),
            ..small(steps)
        };
        let start = finished(train_seg(&fine_cfg(0), None, |_, _| {}).unwrap());
        let device = Device::flex();
        let mut r = Pcg64Mcg::seed_from_u64(5);
        let mut frame = || {
            Tensor::<4>::from_data(
                TensorData::new(
                    (0..3 * 96 * 160)
                        .map(|_| r.random_range(0.0..1.0))
                        .collect::<Vec<f32>>(),
                    [1, 3, 96, 160],
                ),
                &device,
            )
        };
        let x = frame();
        assert_eq!(
            start.model.forward_coarse(x.clone()).into_data(),
            base.model.forward(x.clone()).into_data()
        );
        assert_eq!(start.model.forward(x).dims(), [1, 3, 48, 80]);
        let cfg = fine_cfg(40);
        assert_eq!(cfg.shape().cell_px(), 4);
        let run = finished(train_seg(&cfg, None, |_, _| {}).unwrap());
        let last = &run.losses[30..];
        let model_loss = last.iter().sum::<f64>() / last.len() as f64;
        let mut cells = Vec::new();
        for k in 1000..1020 {
            cells.extend(sample_of(cfg.seed, k, &cfg).unwrap().1);
        }
        assert_eq!(cells.len(), 20 * 48 * 80);
        let prior = prior_loss(&cells, cfg.weights);
        assert!(
            model_loss < prior,
            "loss {:.3} → {model_loss:.3}, priors {prior:.3}",
            run.losses[0]
        );
        // A finished fine-head network goes on whole: before a step the run's network is it.
        let fine_file = dir.path().join("fine.model.bpk");
        run.model.clone().save_file(&fine_file).unwrap();
        let again = finished(
            train_seg(
                &SegTrainConfig {
                    init: Some(fine_file.clone()),
                    seed: 31,
                    ..fine_cfg(0)
                },
                None,
                |_, _| {},
            )
            .unwrap(),
        );
        let y = frame();
        assert_eq!(
            again.model.forward(y.clone()).into_data(),
            run.model.forward(y.clone()).into_data()
        );
        let refused = |cfg: SegTrainConfig| train_seg(&cfg, None, |_, _| {}).err().unwrap();
        // ... and a stride-4 run cannot start from it.
        let err = refused(SegTrainConfig {
            init: Some(fine_file.clone()),
            ..small(0)
        });
        assert!(err.contains("not a stride-4 network"), "{err}");
        let bad = dir.path().join("not-a-model.bpk");
        std::fs::write(&bad, b"no").unwrap();
        let err = refused(SegTrainConfig {
            init: Some(bad.clone()),
            ..fine_cfg(1)
        });
        assert!(err.contains("not-a-model.bpk"), "{err}");
    }
}
