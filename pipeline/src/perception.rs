//! What perception gives `eval` and `plan-bench`: the synthetic ± noise on the true faces, or
//! the learned segmenter on a rendered aisle frame of the wall (`--perception model`).
//!
//! From pixels, the faces found are matched to the wall's boxes (best IoU first, one to one,
//! IoU ≥ 0.5) to give them the box ids the benches score with; a box not found is missing
//! from what the deciders see (a hidden load above a target is the dangerous case), a face
//! found where no box is stays in as a box that is not there (a phantom, with an id of its
//! own). A target not found cannot be picked: the order is refused.

use anyhow::Result;
use stackpick_capture::Frame;
use stackpick_capture::aisle::{Look, aisle_camera, render_aisle};
use stackpick_schemas::{FaceRect, Scene};
use stackpick_segment::Segmenter;
use stackpick_segment::score::iou;
use stackpick_twin::complement_faces;
use stackpick_twin::perceive::perturb_faces;

/// `--perception`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PerceptionKind {
    /// The true faces, every edge moved by up to ± `--noise`.
    Noise,
    /// The first learned segmenter (`model`, cells of 8 frame pixels) on a rendered frame.
    Model,
    /// The default learned segmenter (`model-4`, cells of 4 frame pixels) on a rendered frame.
    #[value(name = "model-4")]
    Model4,
    /// The learned segmenter with its full-resolution pass for small faces (`model-fine`).
    ModelFine,
}

impl PerceptionKind {
    /// The name `--perception` takes (clap's, so the two cannot differ).
    pub fn name(self) -> String {
        use clap::ValueEnum;
        self.to_possible_value()
            .map_or_else(String::new, |v| v.get_name().to_owned())
    }
}

/// Ids given to phantom faces start here (no generated wall has this many boxes).
pub const PHANTOM_ID0: u32 = 1_000_000;

/// What the deciders see of one wall.
#[derive(Debug, Clone)]
pub struct Seen {
    /// Every face seen (targets included), with the ids of the boxes they were matched to.
    pub faces: Vec<FaceRect>,
    /// Boxes of the wall no face was matched to.
    pub missed: Vec<u32>,
    /// Faces matched to no box.
    pub phantoms: usize,
}

impl Seen {
    /// Whether every target was seen.
    pub fn sees(&self, targets: &[u32]) -> bool {
        targets
            .iter()
            .all(|t| self.faces.iter().any(|f| f.id == *t))
    }
}

/// How the faces are perceived.
pub enum Perception {
    Noise(f64),
    Model {
        segmenter: Segmenter,
        width: u32,
        height: u32,
    },
}

impl Perception {
    /// `--perception` with its settings; the model is loaded once.
    pub fn new(kind: PerceptionKind, noise: f64, model: Option<&std::path::Path>) -> Result<Self> {
        Ok(match kind {
            PerceptionKind::Noise => Perception::Noise(noise),
            PerceptionKind::Model | PerceptionKind::Model4 | PerceptionKind::ModelFine => {
                Perception::Model {
                    segmenter: crate::flow::build::segmenter(&kind.name(), model)?,
                    width: 1280,
                    height: 720,
                }
            }
        })
    }

    /// What is seen of `scene`'s wall (all its boxes standing), drawn from `seed` (the noise,
    /// or the camera and the looks of the frame).
    pub fn see(&self, scene: &Scene, seed: u64) -> Result<Seen> {
        let truth = complement_faces(scene, &[]);
        match self {
            Perception::Noise(n) => Ok(Seen {
                faces: perturb_faces(&truth, *n, seed),
                missed: Vec::new(),
                phantoms: 0,
            }),
            Perception::Model {
                segmenter,
                width,
                height,
            } => {
                let cam = aisle_camera(&scene.shelf, *width, *height, seed);
                let look = Look::draw(seed ^ 0x100c);
                let (image, _) = render_aisle(&scene.shelf, &scene.boxes, &cam, &look)
                    .map_err(|e| anyhow::anyhow!("drawing scene {}: {e}", scene.id))?;
                let frame = Frame {
                    seq: 0,
                    image,
                    instance_ids: None,
                    depth_mm: None,
                    camera: cam,
                };
                let seg = segmenter.segment(&frame)?;
                let found: Vec<FaceRect> = seg.detections.iter().map(|d| d.face).collect();
                Ok(match_faces(&truth, &found))
            }
        }
    }
}

/// Gives the faces `found` the ids of the `truth` faces they overlap best (IoU ≥ 0.5, one to
/// one, best first); the rest are phantoms.
pub fn match_faces(truth: &[FaceRect], found: &[FaceRect]) -> Seen {
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (i, t) in truth.iter().enumerate() {
        for (j, f) in found.iter().enumerate() {
            let v = iou(t, f);
            if v >= 0.5 {
                pairs.push((v, i, j));
            }
        }
    }
    pairs.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut id_of: Vec<Option<u32>> = vec![None; found.len()];
    let mut used = vec![false; truth.len()];
    for (_, i, j) in pairs {
        if !used[i] && id_of[j].is_none() {
            used[i] = true;
            id_of[j] = Some(truth[i].id);
        }
    }
    let mut phantoms = 0;
    let faces = found
        .iter()
        .zip(&id_of)
        .map(|(f, id)| {
            let id = id.unwrap_or_else(|| {
                phantoms += 1;
                PHANTOM_ID0 + phantoms - 1
            });
            FaceRect { id, ..*f }
        })
        .collect();
    let missed = truth
        .iter()
        .zip(&used)
        .filter(|(_, u)| !**u)
        .map(|(t, _)| t.id)
        .collect();
    Seen {
        faces,
        missed,
        phantoms: phantoms as usize,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn r(id: u32, x: f64, y: f64, w: f64, h: f64) -> FaceRect {
        FaceRect { id, x, y, w, h }
    }

    /// Hand-made: a face close to box 7 takes its id, one on nothing is a phantom, box 3 with
    /// nothing over half of it is missed.
    #[test]
    fn found_faces_take_the_ids_of_the_boxes_they_cover() {
        let truth = [r(3, 0.0, 0.0, 0.4, 0.3), r(7, 0.5, 0.0, 0.3, 0.3)];
        let found = [
            r(0, 0.51, 0.005, 0.29, 0.3),
            r(1, 1.5, 1.0, 0.2, 0.2),
            r(2, 0.0, 0.0, 0.1, 0.3),
        ];
        let s = match_faces(&truth, &found);
        assert_eq!(
            s.faces.iter().map(|f| f.id).collect::<Vec<_>>(),
            vec![7, PHANTOM_ID0, PHANTOM_ID0 + 1]
        );
        assert_eq!(s.missed, vec![3]);
        assert_eq!(s.phantoms, 2);
        assert!(s.sees(&[7]) && !s.sees(&[3]));
    }
}
