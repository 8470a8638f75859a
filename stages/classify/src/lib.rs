//! The classify stage: is the complement structure — the wall once the targets are gone —
//! stable?
//!
//! Every assessor implements [`StabilityAssessor`]: given the [`Complement`] (front-face
//! rectangles of the remaining boxes in shelf coordinates, the shelf, and the complement image)
//! it returns P(stable), a verdict and, where it can, an explanation. Implementations:
//! - [`cnn::CnnAssessor`] — the reference paper's CNN on the complement image, through ONNX
//!   Runtime (ort);
//! - [`statics::StaticsAssessor`] — rigid-block static equilibrium as a linear feasibility
//!   problem;
//! - [`twin::TwinAssessor`] — the removal simulated in the rapier twin;
//! - [`ensemble::Ensemble`] — the decision policy over several assessors.
//!
//! [`stage::Classify`] is the classify node of the dataflow graph.

pub mod cnn;
pub mod ensemble;
pub mod observed;
pub mod stage;
pub mod statics;
pub mod twin;

use image::RgbImage;
use serde::Serialize;
use stackpick_schemas::{FaceRect, Shelf};

/// What an assessor is given: the complement structure as perception sees it.
#[derive(Debug, Clone)]
pub struct Complement {
    /// Front faces of the remaining boxes, shelf coordinates (m).
    pub faces: Vec<FaceRect>,
    /// Front faces of the boxes removed from the wall the camera saw standing (targets, boxes
    /// set aside), as seen. The physics assessors take that wall as evidence
    /// ([`observed`]); empty: the complement is judged alone.
    pub removed: Vec<FaceRect>,
    pub shelf: Shelf,
    /// Friction coefficient to assume.
    pub friction: f64,
    /// Largest error expected on each face edge (m): 0 for exact geometry.
    pub noise_m: f64,
    /// The complement image (from `stackpick_complement::render_complement`), for assessors
    /// that look at pixels.
    pub image: Option<RgbImage>,
}

/// An assessor's answer.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct Assessment {
    /// Probability that the complement stands.
    pub p_stable: f64,
    pub stable: bool,
    pub explanation: Option<Explanation>,
}

/// Why an assessor calls a complement unstable (or what it found).
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct Explanation {
    /// Boxes that would move (twin) or cannot be balanced (statics), ascending.
    pub boxes: Vec<u32>,
    /// One line a person can read.
    pub reason: String,
}

/// Errors of the assessors.
#[derive(Debug, thiserror::Error)]
pub enum AssessError {
    #[error("the {assessor} assessor needs the complement image, and none was given")]
    NoImage { assessor: &'static str },
    #[error("model: {0}")]
    Model(String),
    #[error("the model returned a non-finite output ({0}); the model file is probably broken")]
    NotFinite(f32),
    #[error("linear program: {0}")]
    Solver(String),
}

/// A way of judging whether a complement stands.
pub trait StabilityAssessor: Send + Sync {
    /// Name as used on the command line.
    fn name(&self) -> &str;
    /// Whether [`Complement::image`] must be set.
    fn needs_image(&self) -> bool {
        false
    }
    fn assess(&self, c: &Complement) -> Result<Assessment, AssessError>;
}
