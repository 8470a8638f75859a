//! The YOLOv8-seg contract: a model a user trained with ultralytics on their own rack images,
//! exported to ONNX, run through ONNX Runtime and decoded as ultralytics decodes it (8.4,
//! `retina_masks=True`), so that its faces feed the same edge refinement as our own network's.
//!
//! Two export layouts are read, told apart by the export's metadata (`args` … `'nms': True`)
//! and the output shapes:
//! - raw (`nms=False`): `output0 [1, 4 + nc + 32, N]` — per anchor cx, cy, w, h (input
//!   pixels), nc class scores (already sigmoided), 32 mask coefficients;
//! - `nms=True`: `output0 [1, max_det, 6 + 32]` — x1, y1, x2, y2, score, class, coefficients,
//!   the kept rows first;
//!
//! and in both `output1 [1, 32, H/4, W/4]`, the mask prototypes. `names`, `stride` and
//! `imgsz` come from the metadata; any class count and rectangular `imgsz` work.
//!
//! Steps (ultralytics' own, function by function): letterbox (centred, bilinear resize with
//! half-pixel centres, pad 114, Python's rounding), RGB / 255; raw: best class score > conf,
//! xywh → xyxy, class-wise greedy NMS (IoU > iou suppresses), at most `max_det`; nms layout:
//! rows with score > conf; boxes back to the image (minus the padding, over the per-axis gain,
//! clipped); masks: coefficients × prototypes, bilinear × f (the smallest of 1, 2, 4 that
//! crops the padding on whole pixels), the letterbox content cropped, bilinear to the image
//! size, logit > 0, zero outside the box; detections with an empty mask dropped.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use image::RgbImage;
use ndarray::Array4;
use ort::session::Session;
use ort::value::TensorRef;
use stackpick_capture::Camera;
use stackpick_schemas::FaceRect;

use crate::model::{ModelError, ScoredFace};
use crate::refine::{RefineConfig, refine_face};

/// Which layout the export has.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    Raw,
    Nms,
}

/// What the export's metadata says.
#[derive(Debug, Clone, PartialEq)]
pub struct YoloMeta {
    pub names: BTreeMap<u32, String>,
    pub stride: u32,
    /// Input height and width.
    pub imgsz: [u32; 2],
    pub layout: Layout,
}

/// One detection, in the original image's pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct YoloDetection {
    pub class: u32,
    pub score: f32,
    pub box_xyxy: [f32; 4],
    /// Row-major, the image's size.
    pub mask: Vec<bool>,
}

/// A YOLOv8-seg export with its decoding settings.
pub struct YoloSegmenter {
    session: Mutex<Session>,
    pub path: PathBuf,
    pub meta: YoloMeta,
    /// Score threshold (strict, as ultralytics').
    pub conf: f32,
    /// NMS IoU above which the lower-scored box goes.
    pub iou: f32,
    pub max_det: usize,
    /// Classes whose detections are front faces (all when empty).
    pub face_classes: Vec<u32>,
    pub refine: RefineConfig,
}

/// Python's `round` (half to even).
fn py_round(x: f64) -> i64 {
    x.round_ties_even() as i64
}

/// Reads ultralytics' `names` metadata, a Python dict repr: `{0: 'kraft', 1: "it's"}`.
pub fn parse_names(s: &str) -> Result<BTreeMap<u32, String>, String> {
    let bad = |why: &str| format!("metadata names {s:?}: {why}");
    let inner = s
        .trim()
        .strip_prefix('{')
        .and_then(|t| t.strip_suffix('}'))
        .ok_or_else(|| bad("not a {…} dict"))?;
    let mut out = BTreeMap::new();
    let mut rest = inner.trim();
    while !rest.is_empty() {
        let colon = rest.find(':').ok_or_else(|| bad("an entry without ':'"))?;
        let key: u32 = rest[..colon]
            .trim()
            .parse()
            .map_err(|_| bad("a key that is not a class number"))?;
        let after = rest[colon + 1..].trim_start();
        let quote = after
            .chars()
            .next()
            .filter(|c| *c == '\'' || *c == '"')
            .ok_or_else(|| bad("a name that is not quoted"))?;
        let mut name = String::new();
        let mut chars = after[1..].char_indices();
        let mut end = None;
        while let Some((i, c)) = chars.next() {
            match c {
                '\\' => {
                    if let Some((_, e)) = chars.next() {
                        name.push(e);
                    }
                }
                c if c == quote => {
                    end = Some(1 + i + 1);
                    break;
                }
                c => name.push(c),
            }
        }
        let end = end.ok_or_else(|| bad("an unterminated name"))?;
        out.insert(key, name);
        rest = after[end..].trim_start();
        rest = rest.strip_prefix(',').unwrap_or(rest).trim_start();
    }
    if out.is_empty() {
        return Err(bad("no classes"));
    }
    Ok(out)
}

/// Reads `imgsz` metadata: `[192, 256]` (height, width) or a single `640`.
pub fn parse_imgsz(s: &str) -> Result<[u32; 2], String> {
    let t = s.trim().trim_start_matches('[').trim_end_matches(']');
    let v: Vec<u32> = t
        .split(',')
        .map(|x| x.trim().parse::<u32>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("metadata imgsz {s:?}: not a size"))?;
    match v[..] {
        [n] if n > 0 => Ok([n, n]),
        [h, w] if h > 0 && w > 0 => Ok([h, w]),
        _ => Err(format!("metadata imgsz {s:?}: not [height, width]")),
    }
}

/// Bilinear resize with half-pixel centres and no antialiasing (PyTorch's `interpolate`,
/// `align_corners=False`; OpenCV's `INTER_LINEAR` within rounding) of `n` planes `h` × `w`.
fn bilinear(x: &[f32], n: usize, (h, w): (usize, usize), (oh, ow): (usize, usize)) -> Vec<f32> {
    let axis = |out_n: usize, in_n: usize| -> Vec<(usize, usize, f32)> {
        let scale = in_n as f32 / out_n as f32;
        (0..out_n)
            .map(|o| {
                let src = ((o as f32 + 0.5) * scale - 0.5).max(0.0);
                let i0 = (src.floor() as usize).min(in_n - 1);
                let i1 = (i0 + 1).min(in_n - 1);
                (i0, i1, src - i0 as f32)
            })
            .collect()
    };
    let (ys, xs) = (axis(oh, h), axis(ow, w));
    let mut out = vec![0f32; n * oh * ow];
    for p in 0..n {
        let plane = &x[p * h * w..(p + 1) * h * w];
        for (oy, &(y0, y1, ly)) in ys.iter().enumerate() {
            for (ox, &(x0, x1, lx)) in xs.iter().enumerate() {
                let top = plane[y0 * w + x0] * (1.0 - lx) + plane[y0 * w + x1] * lx;
                let bot = plane[y1 * w + x0] * (1.0 - lx) + plane[y1 * w + x1] * lx;
                out[p * oh * ow + oy * ow + ox] = top * (1.0 - ly) + bot * ly;
            }
        }
    }
    out
}

/// The letterbox of an image for input `ih` × `iw`: the resized size and the top-left padding.
pub fn letterbox_params(w: u32, h: u32, [ih, iw]: [u32; 2]) -> (usize, usize, usize, usize) {
    let r = (f64::from(ih) / f64::from(h)).min(f64::from(iw) / f64::from(w));
    let nw = py_round(f64::from(w) * r).max(1) as usize;
    let nh = py_round(f64::from(h) * r).max(1) as usize;
    let dw = (iw as usize - nw) as f64 / 2.0;
    let dh = (ih as usize - nh) as f64 / 2.0;
    let (left, top) = (py_round(dw - 0.1) as usize, py_round(dh - 0.1) as usize);
    (nw, nh, left, top)
}

/// The network's input: the letterboxed image, RGB planes / 255.
pub fn letterbox(img: &RgbImage, imgsz: [u32; 2]) -> (Vec<f32>, (usize, usize, usize, usize)) {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let (ih, iw) = (imgsz[0] as usize, imgsz[1] as usize);
    let (nw, nh, left, top) = letterbox_params(img.width(), img.height(), imgsz);
    let mut planes = vec![0f32; 3 * h * w];
    for (u, v, p) in img.enumerate_pixels() {
        for c in 0..3 {
            planes[c * h * w + v as usize * w + u as usize] = f32::from(p[c]);
        }
    }
    let resized = if (nw, nh) == (w, h) {
        planes
    } else {
        bilinear(&planes, 3, (h, w), (nh, nw))
            .into_iter()
            .map(|x| x.round().clamp(0.0, 255.0))
            .collect()
    };
    let mut out = vec![114.0 / 255.0; 3 * ih * iw];
    for c in 0..3 {
        for y in 0..nh {
            for x in 0..nw {
                out[c * ih * iw + (top + y) * iw + left + x] =
                    resized[c * nh * nw + y * nw + x] / 255.0;
            }
        }
    }
    (out, (nw, nh, left, top))
}

/// A candidate before the masks: box in input pixels, score, class, coefficients.
struct Candidate {
    xyxy: [f32; 4],
    score: f32,
    class: u32,
    coeffs: Vec<f32>,
}

fn iou_xyxy(a: &[f32; 4], b: &[f32; 4]) -> f32 {
    let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = iw * ih;
    let area = |r: &[f32; 4]| (r[2] - r[0]) * (r[3] - r[1]);
    inter / (area(a) + area(b) - inter)
}

/// Class-wise greedy NMS, best score first (ties in input order).
fn nms(mut c: Vec<Candidate>, iou: f32, max_det: usize) -> Vec<Candidate> {
    let mut order: Vec<usize> = (0..c.len()).collect();
    order.sort_by(|&a, &b| c[b].score.total_cmp(&c[a].score));
    let mut keep: Vec<usize> = Vec::new();
    for i in order {
        if keep.len() == max_det {
            break;
        }
        if keep
            .iter()
            .all(|&k| c[k].class != c[i].class || iou_xyxy(&c[k].xyxy, &c[i].xyxy) <= iou)
        {
            keep.push(i);
        }
    }
    let mut taken: Vec<Option<Candidate>> = c.drain(..).map(Some).collect();
    keep.into_iter().filter_map(|k| taken[k].take()).collect()
}

impl YoloSegmenter {
    /// Loads an ultralytics ONNX export and reads its metadata.
    pub fn load(model: &Path, threads: usize) -> Result<Self, ModelError> {
        let err = |e: String| ModelError(format!("{}: {e}", model.display()));
        if !model.is_file() {
            return Err(err("no such YOLOv8-seg model file".into()));
        }
        let session = stackpick_onnx::session(model, threads).map_err(ModelError)?;
        let meta = session.metadata().map_err(|e| err(e.to_string()))?;
        let get = |k: &str| {
            meta.custom(k).ok_or_else(|| {
                err(format!(
                    "metadata {k}: missing (is this an ultralytics export?)"
                ))
            })
        };
        let task = get("task")?;
        if task != "segment" {
            return Err(err(format!(
                "metadata task is {task:?}; a segmentation model (task \"segment\") is needed"
            )));
        }
        let names = parse_names(&get("names")?).map_err(err)?;
        let imgsz = parse_imgsz(&get("imgsz")?).map_err(err)?;
        let stride: u32 = get("stride")?
            .trim()
            .parse()
            .map_err(|_| err("metadata stride: not a number".into()))?;
        let args = meta.custom("args").unwrap_or_default();
        let end2end = meta.custom("end2end").is_some_and(|v| v.trim() == "True");
        let nms_flag = end2end || args.replace(' ', "").contains("'nms':True");
        drop(meta);
        let nc = names.len();
        let shape0 = match session.outputs().first().map(|o| o.dtype()) {
            Some(ort::value::ValueType::Tensor { shape, .. }) => shape.to_vec(),
            _ => return Err(err("output0 is not a tensor".into())),
        };
        let layout = match (nms_flag, &shape0[..]) {
            (false, [1, rows, _]) if *rows == (4 + nc + 32) as i64 => Layout::Raw,
            (true, [1, _, cols]) if *cols == 6 + 32 => Layout::Nms,
            _ => {
                return Err(err(format!(
                    "output0 has shape {shape0:?}; for {nc} classes a raw export gives [1, {}, N] \
                     and an nms=True export [1, max_det, 38] (export args say nms={nms_flag})",
                    4 + nc + 32
                )));
            }
        };
        if session.outputs().len() != 2 {
            return Err(err(format!(
                "{} outputs; a YOLOv8-seg export has output0 and output1 (the prototypes)",
                session.outputs().len()
            )));
        }
        Ok(Self {
            session: Mutex::new(session),
            path: model.to_path_buf(),
            meta: YoloMeta {
                names,
                stride,
                imgsz,
                layout,
            },
            conf: 0.25,
            iou: 0.7,
            max_det: 300,
            face_classes: Vec::new(),
            refine: RefineConfig::default(),
        })
    }

    /// The detections in `img`, as ultralytics' predictor gives them (`retina_masks=True`).
    pub fn detect(&self, img: &RgbImage) -> Result<Vec<YoloDetection>, ModelError> {
        let err = |e: String| ModelError(format!("{}: {e}", self.path.display()));
        let [ih, iw] = self.meta.imgsz;
        let (x, (nw, nh, left, top)) = letterbox(img, self.meta.imgsz);
        let arr = Array4::from_shape_vec((1, 3, ih as usize, iw as usize), x)
            .map_err(|e| err(e.to_string()))?;
        let mut session = self.session.lock().unwrap_or_else(|e| e.into_inner());
        let input = TensorRef::from_array_view(arr.view()).map_err(|e| err(e.to_string()))?;
        let outputs = session
            .run(ort::inputs![input])
            .map_err(|e| err(e.to_string()))?;
        let (s0, out0) = outputs[0]
            .try_extract_tensor::<f32>()
            .map_err(|e| err(e.to_string()))?;
        let (s1, protos) = outputs[1]
            .try_extract_tensor::<f32>()
            .map_err(|e| err(e.to_string()))?;
        let (s0, s1): (Vec<i64>, Vec<i64>) = (s0.to_vec(), s1.to_vec());
        if s1.len() != 4 || s1[1] != 32 {
            return Err(err(format!(
                "output1 has shape {s1:?}, not [1, 32, H/4, W/4]"
            )));
        }
        let (mh, mw) = (s1[2] as usize, s1[3] as usize);
        let nc = self.meta.names.len();
        let cands = match self.meta.layout {
            Layout::Raw => {
                let n = s0[2] as usize;
                let at = |r: usize, k: usize| out0[r * n + k];
                let mut c = Vec::new();
                for k in 0..n {
                    let (mut best, mut class) = (f32::NEG_INFINITY, 0);
                    for j in 0..nc {
                        if at(4 + j, k) > best {
                            (best, class) = (at(4 + j, k), j as u32);
                        }
                    }
                    if best > self.conf {
                        let (cx, cy, bw, bh) = (at(0, k), at(1, k), at(2, k), at(3, k));
                        c.push(Candidate {
                            xyxy: [cx - bw / 2.0, cy - bh / 2.0, cx + bw / 2.0, cy + bh / 2.0],
                            score: best,
                            class,
                            coeffs: (0..32).map(|m| at(4 + nc + m, k)).collect(),
                        });
                    }
                }
                nms(c, self.iou, self.max_det)
            }
            Layout::Nms => {
                let rows = s0[1] as usize;
                let row = |r: usize| &out0[r * 38..(r + 1) * 38];
                (0..rows)
                    .map(row)
                    .filter(|r| r[4] > self.conf)
                    .take(self.max_det)
                    .map(|r| Candidate {
                        xyxy: [r[0], r[1], r[2], r[3]],
                        score: r[4],
                        class: r[5].round().max(0.0) as u32,
                        coeffs: r[6..38].to_vec(),
                    })
                    .collect()
            }
        };
        let (w, h) = (img.width() as usize, img.height() as usize);
        let (gx, gy) = (nw as f32 / w as f32, nh as f32 / h as f32);
        // Mask logits at prototype resolution, then ultralytics' native upsampling.
        let logits: Vec<f32> = cands
            .iter()
            .flat_map(|c| {
                (0..mh * mw).map(move |p| {
                    (0..32)
                        .map(|m| c.coeffs[m] * protos[m * mh * mw + p])
                        .sum::<f32>()
                })
            })
            .collect();
        let masks = native_masks(&logits, cands.len(), (mh, mw), (h, w));
        let mut out = Vec::new();
        for (i, c) in cands.iter().enumerate() {
            let b = [
                ((c.xyxy[0] - left as f32) / gx).clamp(0.0, w as f32),
                ((c.xyxy[1] - top as f32) / gy).clamp(0.0, h as f32),
                ((c.xyxy[2] - left as f32) / gx).clamp(0.0, w as f32),
                ((c.xyxy[3] - top as f32) / gy).clamp(0.0, h as f32),
            ];
            let plane = &masks[i * h * w..(i + 1) * h * w];
            let mask: Vec<bool> = (0..h * w)
                .map(|k| {
                    let (col, row) = ((k % w) as f32, (k / w) as f32);
                    plane[k] > 0.0 && col >= b[0] && col < b[2] && row >= b[1] && row < b[3]
                })
                .collect();
            if mask.iter().any(|&m| m) {
                out.push(YoloDetection {
                    class: c.class,
                    score: c.score,
                    box_xyxy: b,
                    mask,
                });
            }
        }
        Ok(out)
    }

    /// The front faces in `img` seen through `cam`: each detection of a face class, its
    /// mask's pixel box onto the shelf plane, refined on the image.
    pub fn faces(&self, img: &RgbImage, cam: &Camera) -> Result<Vec<ScoredFace>, ModelError> {
        let mut out = Vec::new();
        let w = img.width() as usize;
        for d in self.detect(img)? {
            if !self.face_classes.is_empty() && !self.face_classes.contains(&d.class) {
                continue;
            }
            let (mut u0, mut v0, mut u1, mut v1) = (usize::MAX, usize::MAX, 0, 0);
            for (k, _) in d.mask.iter().enumerate().filter(|(_, m)| **m) {
                let (u, v) = (k % w, k / w);
                (u0, v0, u1, v1) = (u0.min(u), v0.min(v), u1.max(u + 1), v1.max(v + 1));
            }
            let (um, vm) = ((u0 + u1) as f64 / 2.0, (v0 + v1) as f64 / 2.0);
            let (Some((xl, _)), Some((xr, _)), Some((_, yt)), Some((_, yb))) = (
                cam.unproject_front(u0 as f64, vm),
                cam.unproject_front(u1 as f64, vm),
                cam.unproject_front(um, v0 as f64),
                cam.unproject_front(um, v1 as f64),
            ) else {
                continue;
            };
            let seed = FaceRect {
                id: out.len() as u32,
                x: xl,
                y: yb,
                w: xr - xl,
                h: yt - yb,
            };
            let (face, _) = refine_face(img, cam, &seed, &self.refine);
            out.push(ScoredFace {
                face: FaceRect {
                    id: out.len() as u32,
                    ..face
                },
                score: f64::from(d.score),
                px: [u0 as f64, v0 as f64, u1 as f64, v1 as f64],
            });
        }
        Ok(out)
    }
}

/// `ops.process_mask_native` up to the threshold: `n` logit planes `mh` × `mw` at ¼ of the
/// input, upsampled by f, the letterbox content cropped, resized to the image (`h` × `w`).
fn native_masks(
    logits: &[f32],
    n: usize,
    (mh, mw): (usize, usize),
    (h, w): (usize, usize),
) -> Vec<f32> {
    if n == 0 {
        return Vec::new();
    }
    let gain = (4.0 * mh as f64 / h as f64).min(4.0 * mw as f64 / w as f64);
    let pad = (4 * mh as i64 - py_round(h as f64 * gain).max(1))
        | (4 * mw as i64 - py_round(w as f64 * gain).max(1));
    let f = 4 / gcd(4, pad | (pad / 2)) as usize;
    let (up, (h1, w1)) = if f > 1 {
        (
            bilinear(logits, n, (mh, mw), (mh * f, mw * f)),
            (mh * f, mw * f),
        )
    } else {
        (logits.to_vec(), (mh, mw))
    };
    // scale_masks: the content of the letterbox, then to the image size.
    let g = (h1 as f64 / h as f64).min(w1 as f64 / w as f64);
    let ch = py_round(h as f64 * g).max(1) as usize;
    let cw = py_round(w as f64 * g).max(1) as usize;
    let (ph, pw) = ((h1 - ch) as f64 / 2.0, (w1 - cw) as f64 / 2.0);
    let (t, l) = (py_round(ph - 0.1) as usize, py_round(pw - 0.1) as usize);
    let mut crop = Vec::with_capacity(n * ch * cw);
    for p in 0..n {
        for y in t..t + ch {
            let row = p * h1 * w1 + y * w1;
            crop.extend_from_slice(&up[row + l..row + l + cw]);
        }
    }
    if (ch, cw) == (h, w) {
        return crop;
    }
    bilinear(&crop, n, (ch, cw), (h, w))
}

fn gcd(a: i64, b: i64) -> i64 {
    let (mut a, mut b) = (a.abs(), b.abs());
    while b != 0 {
        (a, b) = (b, a % b);
    }
    a
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Metadata as ultralytics writes it (Python reprs).
    #[test]
    fn names_and_imgsz_are_read_from_python_reprs() {
        let n = parse_names("{0: 'kraft', 1: \"it's\", 12: 'a, b'}").unwrap();
        assert_eq!(n[&0], "kraft");
        assert_eq!(n[&1], "it's");
        assert_eq!(n[&12], "a, b");
        assert!(parse_names("[0, 1]").is_err());
        assert!(parse_names("{0: kraft}").is_err());
        assert_eq!(parse_imgsz("[192, 256]").unwrap(), [192, 256]);
        assert_eq!(parse_imgsz("640").unwrap(), [640, 640]);
        assert!(parse_imgsz("[0, 3]").is_err());
    }

    /// The letterbox of a 300 × 200 image into 192 × 256: scale 0.8533, 256 × 171, 10 rows
    /// above (round(10.5 − 0.1)), as ultralytics' LetterBox computes.
    #[test]
    fn the_letterbox_centres_with_pythons_rounding() {
        assert_eq!(letterbox_params(300, 200, [192, 256]), (256, 171, 0, 10));
        assert_eq!(letterbox_params(256, 192, [192, 256]), (256, 192, 0, 0));
        // A tall image into a wide input: 100 × 400 into 320 × 320 → 80 × 320, 120 each side.
        assert_eq!(letterbox_params(100, 400, [320, 320]), (80, 320, 120, 0));
    }

    /// Class-wise NMS keeps overlapping boxes of different classes and the best of a class.
    #[test]
    fn nms_is_class_wise_and_best_first() {
        let c = |x: f32, s: f32, class: u32| Candidate {
            xyxy: [x, 0.0, x + 10.0, 10.0],
            score: s,
            class,
            coeffs: Vec::new(),
        };
        let kept = nms(
            vec![
                c(0.0, 0.5, 0),
                c(1.0, 0.9, 0),
                c(1.0, 0.8, 1),
                c(30.0, 0.3, 0),
            ],
            0.7,
            300,
        );
        let got: Vec<(f32, u32)> = kept.iter().map(|k| (k.score, k.class)).collect();
        assert_eq!(got, vec![(0.9, 0), (0.8, 1), (0.3, 0)]);
    }
}
