//! The learned segmenter: the network of `stackpick_train::seg` through ONNX Runtime, its map
//! decoded into faces ([`crate::maps::faces_of_maps`]) and each face's edges refined on the
//! full-resolution image ([`crate::refine`]).
//!
//! The model file is ONNX with its card beside it (`<model>.json`, format [`CARD_FORMAT`]):
//! the card says how the frame is fed ([`NetShape`]). A missing or corrupt model or card, a
//! model whose input is not the card's, a frame too large for it and a NaN logit are errors
//! that name the file, never panics.

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use image::RgbImage;
use ndarray::Array4;
use ort::session::Session;
use ort::value::{TensorElementType, TensorRef, ValueType};
use serde::{Deserialize, Serialize};
use stackpick_capture::Camera;
use stackpick_schemas::FaceRect;

use crate::maps::{groups_of_maps, rect_of_group, split_groups};
use crate::net::{NetShape, classes_of_logits, input_of};
use crate::refine::{RefineConfig, refine_face};

/// The format string of a segmenter's card.
pub const CARD_FORMAT: &str = "stackpick.seg/1";

/// What is written beside a trained segmenter (`<model>.onnx.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SegCard {
    pub format: String,
    pub shape: NetShape,
    /// Everything else: command, seeds, steps, metrics.
    #[serde(flatten)]
    pub extra: serde_json::Map<String, serde_json::Value>,
}

/// The committed model: `stages/segment/models/seg.onnx` (found from this crate's source
/// folder, or from `stages/segment/models` above the executable).
pub fn default_model_path() -> PathBuf {
    stackpick_onnx::committed_model(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("models/seg.onnx"),
        "stages/segment/models/seg.onnx",
    )
}

/// Path of the card of `model`.
pub fn card_path(model: &Path) -> PathBuf {
    let mut s = model.as_os_str().to_owned();
    s.push(".json");
    PathBuf::from(s)
}

/// A model-side failure, naming the file.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct ModelError(pub String);

fn read_card(model: &Path) -> Result<SegCard, ModelError> {
    let path = card_path(model);
    let text = std::fs::read_to_string(&path).map_err(|e| {
        ModelError(format!(
            "cannot read the segmenter's card {}: {e}; `stackpick train-seg` writes it next \
             to the model",
            path.display()
        ))
    })?;
    let card: SegCard = serde_json::from_str(&text)
        .map_err(|e| ModelError(format!("{}: bad segmenter card: {e}", path.display())))?;
    if card.format != CARD_FORMAT {
        return Err(ModelError(format!(
            "{}: field format is {:?}, expected {CARD_FORMAT:?}",
            path.display(),
            card.format
        )));
    }
    let s = card.shape;
    if s.scale == 0
        || s.height == 0
        || s.width == 0
        || !s.height.is_multiple_of(16)
        || !s.width.is_multiple_of(16)
    {
        return Err(ModelError(format!(
            "{}: field shape {s:?}: scale must be > 0 and height, width positive multiples of 16",
            path.display()
        )));
    }
    Ok(card)
}

/// One face the model found: its rectangle on the shelf plane (refined) and its score (the
/// mean probability of "interior" over its cells).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScoredFace {
    pub face: FaceRect,
    pub score: f64,
    /// Pixel box `[u0, v0, u1, v1]` of the refined face in the frame.
    pub px: [f64; 4],
}

/// The learned segmenter.
pub struct LearnedSegmenter {
    session: Mutex<Session>,
    pub path: PathBuf,
    pub card: SegCard,
    pub refine: RefineConfig,
    /// Groups of fewer interior cells are noise.
    pub min_cells: usize,
    /// Added to the seam logit before the argmax (the card's `decode.seam_bias`, or 0).
    pub seam_bias: f32,
    /// Groups filling less of their cell box are cut into rectangles
    /// ([`crate::maps::split_groups`]; the card's `decode.min_fill`, or 0: none).
    pub min_fill: f64,
}

impl LearnedSegmenter {
    /// Loads `model` (and its card) with `threads` intra-op threads.
    pub fn load(model: &Path, threads: usize) -> Result<Self, ModelError> {
        if !model.is_file() {
            return Err(ModelError(format!(
                "segmenter model {} not found; train one with `stackpick train-seg` or pass \
                 --segmenter-model",
                model.display()
            )));
        }
        let card = read_card(model)?;
        let err = |e: String| ModelError(format!("{}: {e}", model.display()));
        let session = stackpick_onnx::session(model, threads).map_err(ModelError)?;
        let s = card.shape;
        let want = [1, 3, i64::from(s.height), i64::from(s.width)];
        let input_ok = match session.inputs().first().map(|i| i.dtype()) {
            Some(ValueType::Tensor {
                ty: TensorElementType::Float32,
                shape,
                ..
            }) => shape.iter().copied().eq(want),
            _ => false,
        };
        if session.inputs().len() != 1 || session.outputs().len() != 1 || !input_ok {
            let ins: Vec<String> = session
                .inputs()
                .iter()
                .map(|i| i.dtype().to_string())
                .collect();
            return Err(err(format!(
                "the model's inputs are {ins:?}; the card's shape says one Tensor<f32>{want:?} \
                 in, one out"
            )));
        }
        let stride = s.cell_px();
        let decode = |k: &str| card.extra.get("decode").and_then(|d| d.get(k)).cloned();
        Ok(Self {
            session: Mutex::new(session),
            path: model.to_path_buf(),
            refine: RefineConfig::for_stride(stride),
            min_cells: decode("min_cells")
                .and_then(|v| v.as_u64())
                .map_or(2, |v| v as usize),
            seam_bias: decode("seam_bias")
                .and_then(|v| v.as_f64())
                .map_or(0.0, |v| v as f32),
            min_fill: decode("min_fill").and_then(|v| v.as_f64()).unwrap_or(0.0),
            card,
        })
    }

    /// The network's logits for `img` ([3, mh, mw] planes) and the map's size.
    pub fn logits(&self, img: &RgbImage) -> Result<(Vec<f32>, (u32, u32)), ModelError> {
        let s = self.card.shape;
        let x =
            input_of(img, &s).map_err(|e| ModelError(format!("{}: {e}", self.path.display())))?;
        let arr = Array4::from_shape_vec((1, 3, s.height as usize, s.width as usize), x)
            .map_err(|e| ModelError(e.to_string()))?;
        let ort_err = |e: ort::Error| ModelError(format!("{}: {e}", self.path.display()));
        let mut session = self.session.lock().unwrap_or_else(|e| e.into_inner());
        let input = TensorRef::from_array_view(arr.view()).map_err(ort_err)?;
        let outputs = session.run(ort::inputs![input]).map_err(ort_err)?;
        let (_, y) = outputs[0].try_extract_tensor::<f32>().map_err(ort_err)?;
        let (mw, mh) = s.map();
        if y.len() != 3 * (mw * mh) as usize {
            return Err(ModelError(format!(
                "{}: the model gave {} logits, expected 3 × {mw} × {mh}",
                self.path.display(),
                y.len()
            )));
        }
        if let Some(bad) = y.iter().find(|v| !v.is_finite()) {
            return Err(ModelError(format!(
                "{}: the model gave a logit of {bad}",
                self.path.display()
            )));
        }
        Ok((y.to_vec(), (mw, mh)))
    }

    /// The faces in `img` seen through `cam`.
    pub fn faces(&self, img: &RgbImage, cam: &Camera) -> Result<Vec<ScoredFace>, ModelError> {
        let (logits, (mw, mh)) = self.logits(img)?;
        let classes = classes_of_logits(&logits, (mw, mh), self.seam_bias);
        let n = (mw * mh) as usize;
        let stride = self.card.shape.cell_px();
        let mut out = Vec::new();
        let groups = groups_of_maps(&classes, (mw, mh), self.min_cells);
        let p_seam: Vec<f32> = (0..n)
            .map(|k| {
                let (b, i, s) = (logits[k], logits[n + k], logits[2 * n + k]);
                let m = b.max(i).max(s);
                (s - m).exp() / ((b - m).exp() + (i - m).exp() + (s - m).exp())
            })
            .collect();
        for g in split_groups(groups, mw, self.min_fill, self.min_cells, &p_seam) {
            let Some(seed) = rect_of_group(&g, stride, cam) else {
                continue;
            };
            // Mean P(interior) over the group's cells.
            let score = g
                .cells
                .iter()
                .map(|&k| {
                    let (b, i, s) = (logits[k], logits[n + k], logits[2 * n + k]);
                    let m = b.max(i).max(s);
                    let e = |x: f32| f64::from((x - m).exp());
                    e(i) / (e(b) + e(i) + e(s))
                })
                .sum::<f64>()
                / g.cells.len() as f64;
            let (mut face, _) = refine_face(img, cam, &seed, &self.refine);
            face.id = out.len() as u32;
            let corner = |x: f64, y: f64| cam.project([x, y, 0.0]);
            let px = match (
                corner(face.x, face.y + face.h),
                corner(face.x + face.w, face.y),
            ) {
                (Some((u0, v0)), Some((u1, v1))) => {
                    [u0.min(u1), v0.min(v1), u0.max(u1), v0.max(v1)]
                }
                _ => continue,
            };
            out.push(ScoredFace { face, score, px });
        }
        Ok(out)
    }
}
