//! The segment stage: the front faces of the boxes in a frame, in pixels and in shelf
//! coordinates.
//!
//! [`Segmenter::Model`] is the learned segmenter ([`model`]): a network through ONNX Runtime
//! whose map is decoded into faces and refined on the image — pixels only.
//! [`Segmenter::SimTruth`] reads the simulator's instance ids — a **test oracle**, not
//! perception: every output says so (`oracle: true`). A face's shelf rectangle is its pixel box mapped onto the front plane
//! through the calibrated camera, so it carries the pixel quantisation (~2.5 mm at rack
//! distance) like a real segmenter's output would.
//!
//! [`stage::Segment`] is the segment node of the dataflow graph: it also resolves the order's
//! targets (ids checked against the faces seen, pixels to the box they show).

pub mod maps;
pub mod model;
pub mod net;
pub mod refine;
pub mod score;
pub mod seams;
pub mod stage;
pub mod yolo;

use stackpick_capture::Frame;
use stackpick_schemas::FaceRect;

/// One detected front face.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    /// Pixel box `[u0, u1) × [v0, v1)`.
    pub px: [u32; 4],
    /// The face on the shelf front plane (m).
    pub face: FaceRect,
    /// Pixels of the face's mask.
    pub area_px: u32,
    /// The segmenter's confidence in [0, 1] (1 for the oracle).
    pub score: f64,
}

/// What the segment stage says of a frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Segmentation {
    pub frame_seq: u64,
    pub segmenter: &'static str,
    /// True for a test oracle (simulator ground truth), never for a model.
    pub oracle: bool,
    pub detections: Vec<Detection>,
}

#[derive(Debug, thiserror::Error)]
pub enum SegmentError {
    #[error(
        "frame {0} carries no instance ids: the sim-truth segmenter only works on simulated frames"
    )]
    NoInstanceIds(u64),
    #[error("frame {seq}: {err}")]
    Model { seq: u64, err: model::ModelError },
    #[error("frame {seq}: instance buffer has {got} entries for a {w}×{h} image")]
    BadInstanceBuffer {
        seq: u64,
        got: usize,
        w: u32,
        h: u32,
    },
}

/// The segmenters there are.
#[derive(Clone)]
pub enum Segmenter {
    /// The simulator's instance ids (test oracle).
    SimTruth,
    /// The learned segmenter (ONNX Runtime): pixels only.
    Model(std::sync::Arc<model::LearnedSegmenter>),
    /// A user's YOLOv8-seg export (ultralytics' ONNX contract): pixels only.
    Yolo(std::sync::Arc<yolo::YoloSegmenter>),
}

impl std::fmt::Debug for Segmenter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Segmenter::SimTruth => f.write_str("SimTruth"),
            Segmenter::Model(m) => write!(f, "Model({})", m.path.display()),
            Segmenter::Yolo(m) => write!(f, "Yolo({})", m.path.display()),
        }
    }
}

impl Segmenter {
    pub fn name(&self) -> &'static str {
        match self {
            Segmenter::SimTruth => "sim-truth",
            Segmenter::Model(m) if m.fine.is_some() => "model-fine",
            Segmenter::Model(m) if m.card.shape.cell_px() == 4 => "model-4",
            Segmenter::Model(_) => "model",
            Segmenter::Yolo(_) => "yolo",
        }
    }

    /// Whether this is a test oracle (reads the simulator's ids).
    pub fn is_oracle(&self) -> bool {
        matches!(self, Segmenter::SimTruth)
    }

    pub fn segment(&self, frame: &Frame) -> Result<Segmentation, SegmentError> {
        let faces = match self {
            Segmenter::SimTruth => return sim_truth(frame),
            Segmenter::Model(m) => m.faces(&frame.image, &frame.camera),
            Segmenter::Yolo(m) => m.faces(&frame.image, &frame.camera),
        }
        .map_err(|err| SegmentError::Model {
            seq: frame.seq,
            err,
        })?;
        let detections = faces
            .into_iter()
            .map(|f| {
                let clamp = |x: f64, hi: u32| x.round().clamp(0.0, f64::from(hi)) as u32;
                let (w, h) = (frame.image.width(), frame.image.height());
                let px = [
                    clamp(f.px[0], w),
                    clamp(f.px[1], h),
                    clamp(f.px[2], w),
                    clamp(f.px[3], h),
                ];
                Detection {
                    px,
                    face: f.face,
                    area_px: (px[2] - px[0]) * (px[3] - px[1]),
                    score: f.score,
                }
            })
            .collect();
        Ok(Segmentation {
            frame_seq: frame.seq,
            segmenter: self.name(),
            oracle: false,
            detections,
        })
    }
}

/// Faces from the instance ids: each id's pixel bounding box, mapped to the front plane.
pub fn sim_truth(frame: &Frame) -> Result<Segmentation, SegmentError> {
    let ids = frame
        .instance_ids
        .as_ref()
        .ok_or(SegmentError::NoInstanceIds(frame.seq))?;
    let (w, h) = (frame.image.width(), frame.image.height());
    if ids.len() != (w * h) as usize {
        return Err(SegmentError::BadInstanceBuffer {
            seq: frame.seq,
            got: ids.len(),
            w,
            h,
        });
    }
    let boxes = pixel_boxes(ids, w);
    let cam = frame.camera;
    let detections = boxes
        .into_iter()
        .filter_map(|(id, [u0, v0, u1, v1, n])| {
            // Pixel edges onto the plane: left/right from the middle row, top/bottom from the
            // middle column (the camera is nearly square to the shelf).
            let (um, vm) = ((u0 + u1) as f64 / 2.0, (v0 + v1) as f64 / 2.0);
            let (xl, _) = cam.unproject_front(u0 as f64, vm)?;
            let (xr, _) = cam.unproject_front(u1 as f64, vm)?;
            let (_, yt) = cam.unproject_front(um, v0 as f64)?;
            let (_, yb) = cam.unproject_front(um, v1 as f64)?;
            Some(Detection {
                px: [u0, v0, u1, v1],
                face: FaceRect {
                    id: id as u32 - 1,
                    x: xl,
                    y: yb,
                    w: xr - xl,
                    h: yt - yb,
                },
                area_px: n,
                score: 1.0,
            })
        })
        .collect();
    Ok(Segmentation {
        frame_seq: frame.seq,
        segmenter: "sim-truth",
        oracle: true,
        detections,
    })
}

/// Each instance id's pixel box `[u0, v0, u1, v1]` (u1, v1 past the last pixel) and pixel
/// count, from a row-major id plane `w` pixels wide (0: no face).
pub fn pixel_boxes(ids: &[u16], w: u32) -> std::collections::BTreeMap<u16, [u32; 5]> {
    let mut boxes: std::collections::BTreeMap<u16, [u32; 5]> = Default::default();
    for (i, &id) in ids.iter().enumerate() {
        if id == 0 {
            continue;
        }
        let (u, v) = (i as u32 % w, i as u32 / w);
        let e = boxes.entry(id).or_insert([u32::MAX, u32::MAX, 0, 0, 0]);
        e[0] = e[0].min(u);
        e[1] = e[1].min(v);
        e[2] = e[2].max(u + 1);
        e[3] = e[3].max(v + 1);
        e[4] += 1;
    }
    boxes
}

/// The box whose face contains pixel (u, v) — the paper's "direct teaching" selection. Where
/// several faces hold it (a learned segmenter may draw one face over a box and its neighbours
/// beside the box's own), the smallest of them (the first of equals): a face over several
/// boxes holds each of their faces' pixels, a box's own face only its own.
pub fn box_at(seg: &Segmentation, u: u32, v: u32) -> Option<u32> {
    seg.detections
        .iter()
        .filter(|d| u >= d.px[0] && u < d.px[2] && v >= d.px[1] && v < d.px[3])
        .reduce(|a, b| if b.area_px < a.area_px { b } else { a })
        .map(|d| d.face.id)
}

#[cfg(test)]
mod tests {
    use super::*;
    use stackpick_capture::{CameraConfig, SimRack};
    use stackpick_twin::{PhysicsConfig, generate_scene};

    /// Where a face drawn over two boxes overlaps a box's own face, a pixel of that box names
    /// its own face (the smaller), whichever comes first; a pixel only the merged face holds
    /// names it.
    #[test]
    fn a_pixel_names_the_smallest_face_that_holds_it() {
        let det = |id: u32, px: [u32; 4]| Detection {
            px,
            face: FaceRect {
                id,
                x: 0.0,
                y: 0.0,
                w: 0.1,
                h: 0.1,
            },
            area_px: (px[2] - px[0]) * (px[3] - px[1]),
            score: 0.9,
        };
        let merged = det(7, [100, 100, 300, 200]);
        let own = det(3, [100, 100, 200, 200]);
        for detections in [vec![merged, own], vec![own, merged]] {
            let seg = Segmentation {
                frame_seq: 0,
                segmenter: "test",
                oracle: false,
                detections,
            };
            assert_eq!(box_at(&seg, 150, 150), Some(3));
            assert_eq!(box_at(&seg, 250, 150), Some(7));
            assert_eq!(box_at(&seg, 350, 150), None);
        }
    }

    #[test]
    fn sim_truth_faces_are_the_true_faces_within_about_a_pixel() {
        let mut worst: f64 = 0.0;
        for k in 0..4 {
            let s = generate_scene(11, k, &[1, 2, 3, 4], &PhysicsConfig::default());
            let mut rack = SimRack::new(&s, CameraConfig::default(), 5);
            let frame = rack.capture();
            let seg = sim_truth(&frame).unwrap();
            assert!(seg.oracle);
            assert_eq!(
                seg.detections.len(),
                s.boxes.len(),
                "{}: every box seen",
                s.id
            );
            for d in &seg.detections {
                let b = s.boxes.iter().find(|b| b.id == d.face.id).unwrap();
                for e in [
                    d.face.x - b.x,
                    d.face.y - b.y,
                    d.face.x + d.face.w - (b.x + b.w),
                    d.face.y + d.face.h - (b.y + b.h),
                ] {
                    worst = worst.max(e.abs());
                }
            }
            // Pixel → box, the "direct teaching" selection: the pixel where the camera sees the
            // centre of each true front face names that box; a point beside the shelf none.
            let px = |x: f64, y: f64| {
                let (u, v) = frame
                    .camera
                    .project([x, y, 0.0])
                    .expect("in front of the camera");
                (u.round() as u32, v.round() as u32)
            };
            for b in &s.boxes {
                let (u, v) = px(b.x + b.w / 2.0, b.y + b.h / 2.0);
                assert_eq!(box_at(&seg, u, v), Some(b.id), "{}: box {}", s.id, b.id);
            }
            let (u, v) = px(-0.05, 0.1);
            assert_eq!(box_at(&seg, u, v), None);
        }
        // 1280 × 720 on a ~3 m bay: 3.7 mm per pixel; settling moves boxes a millimetre or so.
        assert!(worst < 0.006, "worst edge error {worst} m");
        eprintln!("worst edge error {worst:.4} m");
    }

    #[test]
    fn a_frame_without_instance_ids_is_refused() {
        let s = generate_scene(11, 0, &[1], &PhysicsConfig::default());
        let mut frame = SimRack::new(&s, CameraConfig::default(), 5).capture();
        frame.instance_ids = None;
        assert!(matches!(
            sim_truth(&frame),
            Err(SegmentError::NoInstanceIds(_))
        ));
    }
}
