//! The capture node: a [`Shot`] in (what the camera is to see), a [`Captured`] frame out.

use stackpick_schemas::events::{Body, FrameSource, Order, StageId};
use stackpick_schemas::msg::Shot;
use stackpick_stage::{Ctx, Stage, StageError};

use crate::{Camera, CameraConfig, Frame, camera_for, depth_image, render_posed_depth};
use stackpick_schemas::BoxSpec;

/// `order` with its target ids replaced by the pixels where `cam` shows the centre of each
/// target's front face (pixels it already names kept).
pub fn point_at_targets(
    order: &Order,
    boxes: &[BoxSpec],
    cam: &Camera,
    frame: u64,
) -> Result<Order, StageError> {
    let mut pointed = order.clone();
    pointed.targets.clear();
    for &t in &order.targets {
        let b = boxes.iter().find(|b| b.id == t).ok_or_else(|| {
            StageError::new(format!(
                "order {}: target box {t} is not on the shelf",
                order.id
            ))
        })?;
        let at = cam
            .project([b.x + b.w / 2.0, b.y + b.h / 2.0, 0.0])
            .filter(|&(u, v)| {
                (0.0..f64::from(cam.width)).contains(&u)
                    && (0.0..f64::from(cam.height)).contains(&v)
            })
            .ok_or_else(|| {
                StageError::new(format!(
                    "order {}: target box {t} is outside frame {frame}",
                    order.id
                ))
            })?;
        pointed.pixels.push([at.0 as u32, at.1 as u32]);
    }
    Ok(pointed)
}

/// A frame taken for an order.
#[derive(Debug, Clone)]
pub struct Captured {
    pub order: Order,
    pub source: FrameSource,
    pub frame: Frame,
}

/// Where the capture node's pictures come from.
pub enum Pictures {
    /// The simulated camera drawing the rack's boxes of each shot. With `point_targets`, the
    /// order's target ids become the pixels where the frame shows them (the warehouse system
    /// pointing at the box, as the paper's operator does): a segmenter that sees pixels
    /// numbers the faces its own way and cannot know the rack's ids.
    Sim {
        camera: CameraConfig,
        seed: u64,
        point_targets: bool,
    },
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
        let mut order = shot.order.clone();
        let (source, frame) = match &self.pictures {
            Pictures::Sim {
                camera,
                seed,
                point_targets,
            } => {
                let view = shot.view.as_ref().ok_or_else(|| {
                    StageError::new(format!(
                        "shot {} of order {} shows no rack (the simulated camera needs one)",
                        shot.frame, shot.order.id
                    ))
                })?;
                let pose = shot.pose_frame.unwrap_or(shot.frame);
                let cam = camera_for(&view.shelf, camera, *seed, pose);
                let (mut image, ids, depth) = render_posed_depth(
                    &view.shelf,
                    &view.boxes,
                    &view.tilts,
                    &cam,
                    *seed,
                    camera.depth.is_some(),
                );
                crate::sensor_response(&mut image, camera, *seed, shot.frame);
                if *point_targets {
                    order = point_at_targets(&order, &view.boxes, &cam, shot.frame)?;
                }
                let frame = Frame {
                    seq: shot.frame,
                    image,
                    instance_ids: Some(ids),
                    depth_mm: depth_image(depth.as_deref(), camera, *seed, shot.frame),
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
            order,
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
            pointed: c.order.pixels.clone(),
        }]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use stackpick_twin::{PhysicsConfig, generate_scene};

    /// The pixel the rack points at for each target shows that target (the frame's own
    /// instance ids say so); a box not on the shelf is refused, naming it.
    #[test]
    fn targets_are_pointed_at_where_the_frame_shows_them() {
        for k in 0..3 {
            let s = generate_scene(11, k, &[1, 2, 3, 4], &PhysicsConfig::default());
            let cam = camera_for(&s.shelf, &CameraConfig::default(), 5, k);
            let (_, ids) = crate::render(&s.shelf, &s.boxes, &cam, 5);
            let order = Order {
                id: 1,
                targets: s.boxes.iter().map(|b| b.id).collect(),
                pixels: vec![],
            };
            let p = point_at_targets(&order, &s.boxes, &cam, k).unwrap();
            assert!(p.targets.is_empty());
            assert_eq!(p.pixels.len(), s.boxes.len());
            for (b, [u, v]) in s.boxes.iter().zip(&p.pixels) {
                let seen = ids[(v * cam.width + u) as usize];
                assert_eq!(u32::from(seen), b.id + 1, "{}: box {}", s.id, b.id);
            }
            let missing = Order {
                id: 2,
                targets: vec![999],
                pixels: vec![],
            };
            let e = point_at_targets(&missing, &s.boxes, &cam, k).unwrap_err();
            assert!(e.message.contains("999") && e.message.contains("not on the shelf"));
        }
    }
}
