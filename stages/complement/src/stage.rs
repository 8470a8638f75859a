//! The complement node: a frame's faces and targets in, the complement image out.

use image::RgbImage;
use stackpick_schemas::FaceRect;
use stackpick_schemas::events::{Body, StageId};
use stackpick_schemas::msg::{ExposureGrid, Segmented};
use stackpick_stage::{Ctx, Stage, StageError};

use crate::{Face, RenderConfig, render_complement};

/// The wall seen, the targets to take out of it, and the image of what is left.
#[derive(Debug, Clone)]
pub struct Complemented {
    pub frame: u64,
    /// Every face seen, in the segmenter's order.
    pub faces: Vec<FaceRect>,
    pub targets: Vec<u32>,
    /// The faces left once the targets are gone, drawn.
    pub image: RgbImage,
    /// The frame's pixels on a grid, for the twin.
    pub exposure: ExposureGrid,
}

impl Complemented {
    /// The faces that remain.
    pub fn faces_left(&self) -> Vec<FaceRect> {
        self.split().1
    }

    /// The targets' faces (the assessors take the wall seen standing with them as evidence).
    pub fn removed(&self) -> Vec<FaceRect> {
        self.split().0
    }

    /// (removed, left), each in the segmenter's order.
    pub fn split(&self) -> (Vec<FaceRect>, Vec<FaceRect>) {
        self.faces
            .iter()
            .partition(|f| self.targets.contains(&f.id))
    }
}

/// The complement stage.
pub struct Complement {
    pub render: RenderConfig,
}

impl Stage for Complement {
    type In = Segmented;
    type Out = Complemented;
    const ID: StageId = StageId::Complement;

    fn process(&mut self, _ctx: &mut Ctx<'_>, s: &Segmented) -> Result<Complemented, StageError> {
        let left: Vec<Face> = s
            .faces
            .iter()
            .filter(|f| !s.targets.contains(&f.id))
            .copied()
            .map(Face::from)
            .collect();
        Ok(Complemented {
            frame: s.frame,
            faces: s.faces.clone(),
            targets: s.targets.clone(),
            image: render_complement(&left, &self.render, 0),
            exposure: s.exposure.clone(),
        })
    }

    fn events(&self, c: &Complemented) -> Vec<Body> {
        vec![Body::ComplementMade {
            frame: c.frame,
            targets: c.targets.clone(),
            faces_left: c.faces.len() - c.split().0.len(),
            width: c.image.width(),
            height: c.image.height(),
        }]
    }
}
