//! The segment node: a captured frame in, its faces and the order's targets out.

use stackpick_capture::stage::Captured;
use stackpick_schemas::FaceRect;
use stackpick_schemas::events::{Body, StageId};
use stackpick_schemas::msg::Segmented;
use stackpick_stage::{Ctx, Stage, StageError};

use crate::{Segmenter, box_at};

/// The segment stage.
pub struct Segment {
    pub segmenter: Segmenter,
}

impl Stage for Segment {
    type In = Captured;
    type Out = Segmented;
    const ID: StageId = StageId::Segment;

    fn process(&mut self, _ctx: &mut Ctx<'_>, c: &Captured) -> Result<Segmented, StageError> {
        let (frame, order) = (&c.frame, &c.order);
        let seg = self
            .segmenter
            .segment(frame)
            .map_err(|e| StageError::new(e.to_string()))?;
        let faces: Vec<FaceRect> = seg.detections.iter().map(|d| d.face).collect();
        let mut targets = Vec::new();
        for &t in &order.targets {
            if !faces.iter().any(|f| f.id == t) {
                let mut ids: Vec<u32> = faces.iter().map(|f| f.id).collect();
                ids.sort_unstable();
                return Err(StageError::new(format!(
                    "order {}: target box {t} is not in frame {} (boxes seen: {ids:?})",
                    order.id, frame.seq
                )));
            }
            targets.push(t);
        }
        for &[u, v] in &order.pixels {
            match box_at(&seg, u, v) {
                Some(id) => targets.push(id),
                None => {
                    return Err(StageError::new(format!(
                        "order {}: pixel ({u}, {v}) of frame {} shows no box",
                        order.id, frame.seq
                    )));
                }
            }
        }
        targets.sort_unstable();
        targets.dedup();
        if targets.is_empty() {
            return Err(StageError::new(format!(
                "order {} names no target",
                order.id
            )));
        }
        Ok(Segmented {
            frame: seg.frame_seq,
            segmenter: seg.segmenter.to_owned(),
            oracle: seg.oracle,
            faces,
            targets,
            exposure: stackpick_capture::exposure_grid(&frame.image),
        })
    }

    fn events(&self, s: &Segmented) -> Vec<Body> {
        vec![Body::Segmented {
            frame: s.frame,
            segmenter: s.segmenter.clone(),
            oracle: s.oracle,
            faces: s.faces.clone(),
            targets: s.targets.clone(),
        }]
    }
}
