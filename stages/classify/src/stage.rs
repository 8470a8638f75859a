//! The classify node: the complement in, the assessor's verdict out (with the wall it was
//! made of, for the planner).

use std::sync::Arc;

use serde::{Deserialize, Serialize};
use stackpick_complement::stage::Complemented;
use stackpick_schemas::events::{Body, StageId};
use stackpick_schemas::{FaceRect, Shelf};
use stackpick_stage::{Ctx, Stage, StageError};

use crate::{Assessment, Complement, StabilityAssessor};

/// A verdict on the wall without the targets, and the wall as seen.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Classified {
    pub frame: u64,
    /// Every face seen, in the segmenter's order.
    pub faces: Vec<FaceRect>,
    pub targets: Vec<u32>,
    /// The assessor that judged it.
    pub assessor: String,
    pub assessment: Assessment,
    /// The frame's pixels on a grid, for the twin.
    pub exposure: stackpick_schemas::msg::ExposureGrid,
}

/// The classify stage.
pub struct Classify {
    pub assessor: Arc<dyn StabilityAssessor>,
    pub shelf: Shelf,
    pub friction: f64,
    /// Error expected on each face edge (m).
    pub noise_m: f64,
}

impl Classify {
    /// The assessor's answer on a complement.
    pub fn assess(&self, c: &Complemented) -> Result<Assessment, StageError> {
        let (removed, faces) = c.split();
        self.assessor
            .assess(&Complement {
                faces,
                removed,
                shelf: self.shelf,
                friction: self.friction,
                noise_m: self.noise_m,
                image: self.assessor.needs_image().then(|| c.image.clone()),
            })
            .map_err(|e| StageError::new(e.to_string()))
    }
}

impl Stage for Classify {
    type In = Complemented;
    type Out = Classified;
    const ID: StageId = StageId::Classify;

    fn process(&mut self, _ctx: &mut Ctx<'_>, c: &Complemented) -> Result<Classified, StageError> {
        Ok(Classified {
            frame: c.frame,
            faces: c.faces.clone(),
            targets: c.targets.clone(),
            assessor: self.assessor.name().to_owned(),
            assessment: self.assess(c)?,
            exposure: c.exposure.clone(),
        })
    }

    fn events(&self, c: &Classified) -> Vec<Body> {
        let a = &c.assessment;
        vec![Body::Classified {
            assessor: c.assessor.clone(),
            stable: a.stable,
            p_stable: a.p_stable,
            explanation: a.explanation.as_ref().map(|e| e.reason.clone()),
        }]
    }
}
