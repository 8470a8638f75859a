//! The capture node: a [`Shot`] in (what the camera is to see), a [`Captured`] frame out.

use stackpick_schemas::events::{Body, FrameSource, Order, StageId};
use stackpick_schemas::msg::Shot;
use stackpick_stage::{Ctx, Stage, StageError};

use crate::{CameraConfig, Frame, camera_for, render};

/// A frame taken for an order.
#[derive(Debug, Clone)]
pub struct Captured {
    pub order: Order,
    pub source: FrameSource,
    pub frame: Frame,
}

/// Where the capture node's pictures come from.
pub enum Pictures {
    /// The simulated camera drawing the rack's boxes of each shot.
    Sim { camera: CameraConfig, seed: u64 },
    /// Frames loaded from a folder or a recording; a shot names one by its index.
    Loaded {
        source: FrameSource,
        frames: Vec<Frame>,
    },
}

/// The capture stage.
pub struct Capture {
    pub pictures: Pictures,
}

impl Stage for Capture {
    type In = Shot;
    type Out = Captured;
    const ID: StageId = StageId::Capture;

    fn process(&mut self, _ctx: &mut Ctx<'_>, shot: &Shot) -> Result<Captured, StageError> {
        let (source, frame) = match &self.pictures {
            Pictures::Sim { camera, seed } => {
                let view = shot.view.as_ref().ok_or_else(|| {
                    StageError::new(format!(
                        "shot {} of order {} shows no rack (the simulated camera needs one)",
                        shot.frame, shot.order.id
                    ))
                })?;
                let cam = camera_for(&view.shelf, camera, *seed, shot.frame);
                let (image, ids) = render(&view.shelf, &view.boxes, &cam, *seed);
                let frame = Frame {
                    seq: shot.frame,
                    image,
                    instance_ids: Some(ids),
                    camera: cam,
                };
                (FrameSource::Sim, frame)
            }
            Pictures::Loaded { source, frames } => {
                let frame = usize::try_from(shot.frame)
                    .ok()
                    .and_then(|i| frames.get(i))
                    .ok_or_else(|| {
                        StageError::new(format!(
                            "no more frames: the {} source holds {}",
                            source.as_str(),
                            frames.len()
                        ))
                    })?;
                (*source, frame.clone())
            }
        };
        Ok(Captured {
            order: shot.order.clone(),
            source,
            frame,
        })
    }

    fn events(&self, c: &Captured) -> Vec<Body> {
        vec![Body::FrameCaptured {
            frame: c.frame.seq,
            width: c.frame.image.width(),
            height: c.frame.image.height(),
            source: c.source,
            f_px: c.frame.camera.f_px,
            cam_pos: c.frame.camera.pos,
            yaw: c.frame.camera.yaw,
            pitch: c.frame.camera.pitch,
        }]
    }
}
