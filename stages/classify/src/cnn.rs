//! The reference paper's CNN, run through ONNX Runtime (ort, `load-dynamic`).
//!
//! Input: the complement image resized to [`INPUT_W`] × [`INPUT_H`], RGB, CHW, values in
//! [0, 1] ([`preprocess`]; the trainer uses the same function). Output: P(stable), shape
//! [N, 1]. The model file is ONNX with its config beside it (`<model>.json`).
//!
//! The ONNX Runtime library is found by `stackpick_onnx` (shared with the segmenter). A
//! missing library, a missing or corrupt model, a model with the wrong input shape and a NaN
//! output are errors that say what to do, never panics.

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use image::{RgbImage, imageops};
use ndarray::Array4;
use ort::environment::Environment;
use ort::session::Session;
use ort::session::builder::{GraphOptimizationLevel, SessionBuilder};
use ort::value::{TensorElementType, TensorRef, ValueType};
use serde::{Deserialize, Serialize};

use crate::{AssessError, Assessment, Complement, StabilityAssessor};

/// Input size of the network (pixels): the 160 × 120 complement image halved.
pub const INPUT_W: usize = 80;
pub const INPUT_H: usize = 60;
pub use stackpick_onnx::ORT_LIB_FILE;

/// The image as the network sees it: resized (triangle filter), RGB planes, values in [0, 1].
pub fn preprocess(img: &RgbImage) -> Vec<f32> {
    let small = if img.width() as usize == INPUT_W && img.height() as usize == INPUT_H {
        img.clone()
    } else {
        imageops::resize(
            img,
            INPUT_W as u32,
            INPUT_H as u32,
            imageops::FilterType::Triangle,
        )
    };
    let plane = INPUT_W * INPUT_H;
    let mut out = vec![0f32; 3 * plane];
    for (i, p) in small.pixels().enumerate() {
        for c in 0..3 {
            out[c * plane + i] = p[c] as f32 / 255.0;
        }
    }
    out
}

/// What is written beside a trained model (`<model>.onnx.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelCard {
    pub format: String,
    /// [channels, height, width].
    pub input: [usize; 3],
    /// Seed of the training dataset; evaluation must use other seeds.
    pub dataset_seed: u64,
    /// Everything else: command, seeds, epochs, metrics.
    #[serde(flatten)]
    pub extra: serde_json::Map<String, serde_json::Value>,
}

/// The format string of a model card.
pub const MODEL_CARD_FORMAT: &str = "stackpick.cnn/1";

/// The committed model: `stages/classify/models/cnn.onnx` (found from this crate's source
/// folder, or from `stages/classify/models` above the executable).
pub fn default_model_path() -> PathBuf {
    stackpick_onnx::committed_model(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("models/cnn.onnx"),
        "stages/classify/models/cnn.onnx",
    )
}

/// Path of the card of `model`.
pub fn card_path(model: &Path) -> PathBuf {
    let mut s = model.as_os_str().to_owned();
    s.push(".json");
    PathBuf::from(s)
}

/// Reads the card of `model`.
pub fn read_card(model: &Path) -> Result<ModelCard, AssessError> {
    let path = card_path(model);
    let text = std::fs::read_to_string(&path).map_err(|e| {
        AssessError::Model(format!(
            "cannot read the model card {}: {e}; it is written by `stackpick train` next to the model",
            path.display()
        ))
    })?;
    serde_json::from_str(&text)
        .map_err(|e| AssessError::Model(format!("{}: bad model card: {e}", path.display())))
}

/// The process's one ONNX Runtime environment ([`stackpick_onnx::environment`]).
pub fn environment() -> Result<&'static Environment, AssessError> {
    stackpick_onnx::environment().map_err(AssessError::Model)
}

fn ort_err(e: impl std::fmt::Display) -> AssessError {
    AssessError::Model(e.to_string())
}

fn builder_err(e: ort::Error<SessionBuilder>) -> AssessError {
    AssessError::Model(<ort::Error>::from(e).to_string())
}

/// The CNN assessor: one ONNX Runtime session (guarded; `run` needs `&mut`).
pub struct CnnAssessor {
    session: Mutex<Session>,
    pub path: PathBuf,
    pub card: Option<ModelCard>,
    /// P(stable) at or above which the verdict is "stable".
    pub threshold: f64,
}

impl CnnAssessor {
    /// Loads `model` with `threads` intra-op threads and checks its signature:
    /// one f32 input [N, 3, 60, 80], one f32 output [N, 1].
    pub fn load(model: &Path, threads: usize) -> Result<Self, AssessError> {
        if !model.is_file() {
            return Err(AssessError::Model(format!(
                "model file {} not found; train one with `stackpick train` or pass --model",
                model.display()
            )));
        }
        let env = environment()?;
        let session = Session::builder(env)
            .map_err(ort_err)?
            .with_optimization_level(GraphOptimizationLevel::Level3)
            .map_err(builder_err)?
            .with_intra_threads(threads)
            .map_err(builder_err)?
            .with_inter_threads(1)
            .map_err(builder_err)?
            .with_intra_op_spinning(false)
            .map_err(builder_err)?
            .commit_from_file(model)
            .map_err(|e| {
                AssessError::Model(format!(
                    "{}: cannot load the model ({e}); the file is not a valid ONNX model",
                    model.display()
                ))
            })?;
        check_signature(&session, model)?;
        let card = read_card(model).ok();
        Ok(Self {
            session: Mutex::new(session),
            path: model.to_path_buf(),
            card,
            threshold: 0.5,
        })
    }

    /// P(stable) for a batch of preprocessed images (each `3 × 60 × 80` values).
    pub fn predict(&self, batch: &[Vec<f32>]) -> Result<Vec<f32>, AssessError> {
        let n = batch.len();
        let mut data = Vec::with_capacity(n * 3 * INPUT_H * INPUT_W);
        for x in batch {
            if x.len() != 3 * INPUT_H * INPUT_W {
                return Err(AssessError::Model(format!(
                    "input has {} values, expected {}",
                    x.len(),
                    3 * INPUT_H * INPUT_W
                )));
            }
            data.extend_from_slice(x);
        }
        let arr = Array4::from_shape_vec((n, 3, INPUT_H, INPUT_W), data).map_err(ort_err)?;
        let mut session = self.session.lock().expect("session lock");
        let input = TensorRef::from_array_view(arr.view()).map_err(ort_err)?;
        let outputs = session.run(ort::inputs![input]).map_err(ort_err)?;
        let (_, y) = outputs[0].try_extract_tensor::<f32>().map_err(ort_err)?;
        let y = y.to_vec();
        if let Some(bad) = y.iter().find(|v| !v.is_finite()) {
            return Err(AssessError::NotFinite(*bad));
        }
        Ok(y)
    }
}

fn check_signature(session: &Session, model: &Path) -> Result<(), AssessError> {
    let (inputs, outputs) = (session.inputs(), session.outputs());
    let wrong = |what: String| {
        AssessError::Model(format!(
            "{}: {what}; expected one input Tensor<f32>(N, 3, {INPUT_H}, {INPUT_W}) and one \
             output Tensor<f32>(N, 1) — is this a stackpick CNN?",
            model.display()
        ))
    };
    if inputs.len() != 1 || outputs.len() != 1 {
        return Err(wrong(format!(
            "it has {} inputs and {} outputs",
            inputs.len(),
            outputs.len()
        )));
    }
    let want = [-1i64, 3, INPUT_H as i64, INPUT_W as i64];
    match inputs[0].dtype() {
        ValueType::Tensor {
            ty: TensorElementType::Float32,
            shape,
            ..
        } if shape.len() == 4 && shape.iter().zip(want).skip(1).all(|(a, b)| *a == b) => {}
        other => return Err(wrong(format!("its input is {other}"))),
    }
    match outputs[0].dtype() {
        ValueType::Tensor {
            ty: TensorElementType::Float32,
            shape,
            ..
        } if shape.len() == 2 && shape[1] == 1 => {}
        other => return Err(wrong(format!("its output is {other}"))),
    }
    Ok(())
}

impl StabilityAssessor for CnnAssessor {
    fn name(&self) -> &str {
        "cnn"
    }

    fn needs_image(&self) -> bool {
        true
    }

    fn assess(&self, c: &Complement) -> Result<Assessment, AssessError> {
        let img = c
            .image
            .as_ref()
            .ok_or(AssessError::NoImage { assessor: "cnn" })?;
        let p = self.predict(&[preprocess(img)])?[0] as f64;
        Ok(Assessment {
            p_stable: p,
            stable: p >= self.threshold,
            explanation: None,
        })
    }
}
