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

use crate::maps::{
    cut_at_seam_lines, drop_nested, groups_of_maps, rect_of_group, split_bridges, split_groups,
};
use crate::net::{NetShape, classes_of_logits, input_of};
use crate::refine::{RefineConfig, refine_face};
use crate::seams::{SeamSplit, split_face};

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

/// The committed model whose map has a cell every 4 frame pixels (`--segmenter model-4`):
/// `stages/segment/models/seg4.onnx`, found as [`default_model_path`] is.
pub fn model_4_path() -> PathBuf {
    stackpick_onnx::committed_model(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("models/seg4.onnx"),
        "stages/segment/models/seg4.onnx",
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
        || !matches!(s.stride, 1 | 2 | 4 | 8 | 16)
    {
        return Err(ModelError(format!(
            "{}: field shape {s:?}: scale must be > 0, height and width positive multiples of \
             16, stride one of 1, 2, 4, 8, 16",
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

/// A second pass of the network over the frame at full resolution (not shrunk), tile by tile of
/// the card's input size, for the faces too small for the shrunk frame's cells: a face under
/// 10 cm on a side is 2–3 cells of 8 frame pixels there, 4–6 of 4 here. The network was trained
/// on shrunk frames, where such a face's pixels look as a face twice its size does: the sizes
/// it learned. Only faces smaller than `max_side_m` on a side, wholly inside their tile, scored
/// at least `min_score` and overlapping no face of the first pass (nor another of this one) are
/// added; their edges are refined as the first pass's are. Four times the network's work at
/// 1280 × 720.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FinePass {
    pub max_side_m: f64,
    pub min_cells: usize,
    pub min_score: f64,
}

impl Default for FinePass {
    /// Chosen on development seed 9101 (30 frames of each look, README "The full-resolution
    /// pass").
    fn default() -> Self {
        Self {
            max_side_m: 0.12,
            min_cells: 12,
            min_score: 0.8,
        }
    }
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
    /// Groups joined by a bridge at most two cells wide are parted where their cores (cells
    /// with all four neighbours in the group) fall apart into parts of at least this many
    /// cells ([`crate::maps::split_bridges`]; the card's `decode.min_core`, or 0: none).
    pub min_core: usize,
    /// Groups inside another group's box are left out ([`crate::maps::drop_nested`]; the
    /// card's `decode.drop_nested`, or false).
    pub drop_nested: bool,
    /// Groups cut along a line the network drew as a seam across them: (share of the line,
    /// lowest P(seam) of a group's cell on it) ([`crate::maps::cut_at_seam_lines`]; the card's
    /// `decode.seam_lines` `[share, p]`, or None: off).
    pub seam_lines: Option<(f64, f32)>,
    /// The full-resolution pass for small faces (None: off; the card's `decode.fine`).
    pub fine: Option<FinePass>,
    /// Faces cut at the seams the image shows inside them ([`crate::seams`]; None: off; the
    /// card's `decode.seams`).
    pub seams: Option<SeamSplit>,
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
        // A decode setting of the card: absent or null is None; one of the wrong kind is an
        // error naming the field (never silently the default).
        fn decode<T: serde::de::DeserializeOwned>(
            card: &SegCard,
            k: &str,
            what: &str,
        ) -> Result<Option<T>, String> {
            match card.extra.get("decode").and_then(|d| d.get(k)) {
                None | Some(serde_json::Value::Null) => Ok(None),
                Some(v) => serde_json::from_value(v.clone())
                    .map(Some)
                    .map_err(|e| format!("card field decode.{k}: {what} expected: {e}")),
            }
        }
        let seam_lines: Option<(f64, f32)> =
            decode(&card, "seam_lines", "[share, p]").map_err(err)?;
        if let Some(lines) = seam_lines {
            crate::maps::check_seam_lines(lines)
                .map_err(|e| err(format!("card field decode.seam_lines: {e}")))?;
        }
        Ok(Self {
            session: Mutex::new(session),
            path: model.to_path_buf(),
            refine: RefineConfig::for_stride(stride),
            min_cells: decode(&card, "min_cells", "a count of cells")
                .map_err(err)?
                .unwrap_or(2),
            seam_bias: decode(&card, "seam_bias", "a number")
                .map_err(err)?
                .unwrap_or(0.0),
            min_fill: decode(&card, "min_fill", "a number")
                .map_err(err)?
                .unwrap_or(0.0),
            min_core: decode(&card, "min_core", "a count of cells")
                .map_err(err)?
                .unwrap_or(0),
            seam_lines,
            drop_nested: decode(&card, "drop_nested", "true or false")
                .map_err(err)?
                .unwrap_or(false),
            fine: decode(&card, "fine", "the full-resolution pass's settings").map_err(err)?,
            seams: decode(&card, "seams", "the seam cut's settings").map_err(err)?,
            card,
        })
    }

    /// The network's logits for `img` ([3, mh, mw] planes) and the map's size.
    pub fn logits(&self, img: &RgbImage) -> Result<(Vec<f32>, (u32, u32)), ModelError> {
        self.logits_as(img, self.card.shape)
    }

    /// The network's logits for `img` fed as `s` (the card's input size; another scale).
    fn logits_as(&self, img: &RgbImage, s: NetShape) -> Result<(Vec<f32>, (u32, u32)), ModelError> {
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

    /// The faces in `img` seen through `cam`: from the frame shrunk as the card says, and with
    /// [`LearnedSegmenter::fine`] the small faces the full-resolution pass adds.
    pub fn faces(&self, img: &RgbImage, cam: &Camera) -> Result<Vec<ScoredFace>, ModelError> {
        let mut out = self.faces_coarse(img, cam)?;
        if let Some(fine) = self.fine {
            for mut f in self.faces_fine(img, cam, &fine, &out)? {
                f.face.id = out.len() as u32;
                out.push(f);
            }
        }
        Ok(out)
    }

    /// The small faces the network finds in the frame at full resolution ([`FinePass`]), tile
    /// by tile, that no face of `coarse` overlaps.
    fn faces_fine(
        &self,
        img: &RgbImage,
        cam: &Camera,
        fine: &FinePass,
        coarse: &[ScoredFace],
    ) -> Result<Vec<ScoredFace>, ModelError> {
        let (tw, th) = (self.card.shape.width, self.card.shape.height);
        let (w, h) = (img.width(), img.height());
        // A cell of the map is `cs` frame pixels here.
        let cs = self.card.shape.stride;
        let refine = RefineConfig::for_stride(cs);
        // The card's input size, fed the frame as it is.
        let full = NetShape {
            scale: 1,
            ..self.card.shape
        };
        let mut out: Vec<ScoredFace> = Vec::new();
        for &v0 in &tile_starts(h, th, cs) {
            for &u0 in &tile_starts(w, tw, cs) {
                let tile = image::imageops::crop_imm(img, u0, v0, tw.min(w - u0), th.min(h - v0))
                    .to_image();
                let (logits, (mw, mh)) = self.logits_as(&tile, full)?;
                let classes = classes_of_logits(&logits, (mw, mh), self.seam_bias);
                let n = (mw * mh) as usize;
                let (tmw, tmh) = (tile.width() / cs, tile.height() / cs);
                for g in groups_of_maps(&classes, (mw, mh), fine.min_cells) {
                    // Wholly inside the tile (a tile's edge inside the frame cuts faces).
                    if (g.c0 == 0 && u0 > 0)
                        || (g.r0 == 0 && v0 > 0)
                        || (g.c1 + 1 >= tmw && u0 + tw < w)
                        || (g.r1 + 1 >= tmh && v0 + th < h)
                    {
                        continue;
                    }
                    let shifted = crate::maps::Group {
                        c0: g.c0 + u0 / cs,
                        c1: g.c1 + u0 / cs,
                        r0: g.r0 + v0 / cs,
                        r1: g.r1 + v0 / cs,
                        cells: vec![],
                    };
                    let Some(seed) = rect_of_group(&shifted, cs, cam) else {
                        continue;
                    };
                    if seed.w.min(seed.h) >= fine.max_side_m {
                        continue;
                    }
                    let score = mean_interior(&logits, n, &g.cells);
                    if score < fine.min_score {
                        continue;
                    }
                    let (face, _) = refine_face(img, cam, &seed, &refine);
                    let overlaps = |c: &ScoredFace| crate::score::iou(&c.face, &face) > 0.0;
                    if coarse.iter().any(overlaps) || out.iter().any(overlaps) {
                        continue;
                    }
                    let Some(px) = cam.px_box(&face) else {
                        continue;
                    };
                    out.push(ScoredFace { face, score, px });
                }
            }
        }
        Ok(out)
    }

    /// The faces in `img` seen through `cam`, from the frame shrunk as the card says.
    fn faces_coarse(&self, img: &RgbImage, cam: &Camera) -> Result<Vec<ScoredFace>, ModelError> {
        let (logits, (mw, mh)) = self.logits(img)?;
        let classes = classes_of_logits(&logits, (mw, mh), self.seam_bias);
        let n = (mw * mh) as usize;
        let stride = self.card.shape.cell_px();
        let mut out = Vec::new();
        let groups = split_bridges(
            groups_of_maps(&classes, (mw, mh), self.min_cells),
            (mw, mh),
            self.min_core,
        );
        let p_seam: Vec<f32> = (0..n)
            .map(|k| {
                let (b, i, s) = (logits[k], logits[n + k], logits[2 * n + k]);
                let m = b.max(i).max(s);
                (s - m).exp() / ((b - m).exp() + (i - m).exp() + (s - m).exp())
            })
            .collect();
        let mut groups = split_groups(groups, mw, self.min_fill, self.min_cells, &p_seam);
        if let Some(lines) = self.seam_lines {
            groups = cut_at_seam_lines(groups, &classes, mw, &p_seam, lines, self.min_cells);
        }
        if self.drop_nested {
            groups = drop_nested(groups);
        }
        for g in groups {
            let Some(seed) = rect_of_group(&g, stride, cam) else {
                continue;
            };
            let score = mean_interior(&logits, n, &g.cells);
            let (face, _) = refine_face(img, cam, &seed, &self.refine);
            let mut parts: Vec<(FaceRect, f64)> = match &self.seams {
                Some(s) => split_face(img, cam, &face, s, &self.refine)
                    .into_iter()
                    .map(|f| {
                        let sc = cam
                            .px_box(&f)
                            .map_or(0.0, |px| mean_interior_in(&logits, (mw, mh), stride, px));
                        (f, sc)
                    })
                    .collect(),
                None => vec![(face, score)],
            };
            if parts.len() > 1 {
                let best = parts.iter().map(|p| p.1).fold(f64::MIN, f64::max);
                let min = self.seams.map_or(0.0, |s| s.min_score).min(best);
                parts.retain(|p| p.1 >= min);
            }
            for (mut face, score) in parts {
                face.id = out.len() as u32;
                let Some(px) = cam.px_box(&face) else {
                    continue;
                };
                out.push(ScoredFace { face, score, px });
            }
        }
        Ok(out)
    }
}

/// Where tiles of `t` pixels start along a side of `n` (as few as cover it, spread evenly,
/// each start a whole number of cells of `cell` pixels so a tile's cells are the frame's).
fn tile_starts(n: u32, t: u32, cell: u32) -> Vec<u32> {
    if n <= t {
        return vec![0];
    }
    let k = n.div_ceil(t);
    let mut starts: Vec<u32> = (0..k)
        .map(|i| (n - t) * i / (k - 1) / cell * cell)
        .collect();
    // A side within a cell of the tile's rounds its second start down to the first.
    starts.dedup();
    starts
}

/// Mean P(interior) over the cells of a map of `map` cells of `stride` frame pixels whose
/// centres lie inside the pixel box `px` (the cell under its centre when none does).
fn mean_interior_in(logits: &[f32], map: (u32, u32), stride: u32, px: [f64; 4]) -> f64 {
    let (mw, mh) = map;
    let s = f64::from(stride);
    let range = |a: f64, b: f64, n: u32| {
        let lo = ((a / s - 0.5).ceil().max(0.0) as u32).min(n);
        let hi = (((b / s - 0.5).floor() + 1.0).max(0.0) as u32).min(n);
        lo..hi
    };
    let mut cells: Vec<usize> = range(px[1], px[3], mh)
        .flat_map(|r| range(px[0], px[2], mw).map(move |c| (r * mw + c) as usize))
        .collect();
    if cells.is_empty() {
        let c = (((px[0] + px[2]) / 2.0 / s).floor().max(0.0) as u32).min(mw.saturating_sub(1));
        let r = (((px[1] + px[3]) / 2.0 / s).floor().max(0.0) as u32).min(mh.saturating_sub(1));
        cells.push((r * mw + c) as usize);
    }
    mean_interior(logits, (mw * mh) as usize, &cells)
}

/// Mean P(interior) over `cells` of logits planes of `n` cells each.
fn mean_interior(logits: &[f32], n: usize, cells: &[usize]) -> f64 {
    cells
        .iter()
        .map(|&k| {
            let (b, i, s) = (logits[k], logits[n + k], logits[2 * n + k]);
            let m = b.max(i).max(s);
            let e = |x: f32| f64::from((x - m).exp());
            e(i) / (e(b) + e(i) + e(s))
        })
        .sum::<f64>()
        / cells.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::maps::NET_STRIDE;

    /// Tiles cover the side to within a cell, start on cell boundaries, and overlap only as
    /// much as covering it needs: 1280 = 2 × 640 exactly; 720 needs two 368-px tiles, the second
    /// from 352 (= 720 − 368, a multiple of 4); a side the tile spans, or spans but for less
    /// than a cell, is one tile.
    #[test]
    fn tiles_cover_the_frame_on_cell_boundaries() {
        let c = NET_STRIDE;
        assert_eq!(tile_starts(1280, 640, c), vec![0, 640]);
        assert_eq!(tile_starts(720, 368, c), vec![0, 352]);
        assert_eq!(tile_starts(368, 368, c), vec![0]);
        assert_eq!(tile_starts(100, 368, c), vec![0]);
        assert_eq!(tile_starts(642, 640, c), vec![0]);
        assert_eq!(tile_starts(644, 640, c), vec![0, 4]);
        // Cells of 2 pixels: starts on even pixels.
        assert_eq!(tile_starts(642, 640, 2), vec![0, 2]);
        for n in [641u32, 1000, 1281, 1920, 2001] {
            let s = tile_starts(n, 640, c);
            assert!(s.len() as u32 <= n.div_ceil(640), "{n}: {s:?}");
            assert!(s.iter().all(|v| v % NET_STRIDE == 0), "{n}: {s:?}");
            assert!(
                s.windows(2).all(|w| w[1] > w[0] && w[1] <= w[0] + 640),
                "{n}: {s:?}"
            );
            assert!(
                n - (s.last().unwrap() + 640).min(n) < NET_STRIDE,
                "{n}: {s:?}"
            );
        }
    }
}
