//! Message and file types of stackpick. Types only: no logic lives here.
//!
//! Units are SI (metres, kilograms, seconds). Shelf coordinates: x along the shelf (0 at the left
//! upright), y up (0 on the shelf floor), z into the rack (0 at the shelf front). A box is an
//! axis-aligned rectangular solid whose front face lies at z = 0.
//!
//! The JSON Schema of the scene file is `schemas/scene.schema.json` (next to this crate's
//! `Cargo.toml`); keep the two in step.

use serde::{Deserialize, Serialize};

pub mod events;
pub mod msg;

/// The `format` string of a scene file line, version 1.
pub const SCENE_FORMAT_V1: &str = "stackpick.scene/1";
/// The `format` string of a label line.
pub const LABEL_FORMAT_V1: &str = "stackpick.label/1";
/// The `format` string of a dataset's `summary.json`.
pub const DATASET_FORMAT_V1: &str = "stackpick.dataset/1";

/// Default friction coefficient for every contact (box–box, box–floor, box–upright).
pub const DEFAULT_FRICTION: f64 = 0.5;

fn default_friction() -> f64 {
    DEFAULT_FRICTION
}

fn default_true() -> bool {
    true
}

/// One shelf bay with its wall of boxes and the chosen target boxes: one line of a `.jsonl`
/// scene file. Readers accept (and ignore) extra fields.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Scene {
    /// Always [`SCENE_FORMAT_V1`] for this version.
    pub format: String,
    /// Scene id, unique within a file.
    pub id: String,
    /// Generator case 1–4 of the reference paper's Table 1, 0 for hand-made scenes.
    #[serde(default)]
    pub case: u8,
    pub shelf: Shelf,
    /// Friction coefficient used for every contact.
    #[serde(default = "default_friction")]
    pub friction: f64,
    pub boxes: Vec<BoxSpec>,
    /// Ids of the boxes to remove (the order's targets).
    #[serde(default)]
    pub targets: Vec<u32>,
    /// The structure envelope a generated wall was built in (informative; absent in
    /// hand-made scenes, ignored by physics).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub envelope: Option<Envelope>,
}

/// The envelope of a generated wall: `width` × `height` from the shelf's lower-left corner,
/// rectangular or, with `step`, L-shaped.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Envelope {
    pub width: f64,
    pub height: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub step: Option<EnvelopeStep>,
}

/// The lower side of an L-shaped envelope: left of `split_x` or right of it, `low_height` tall.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct EnvelopeStep {
    pub split_x: f64,
    pub low_height: f64,
    pub low_side: Side,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    Left,
    Right,
}

/// The shelf bay: floor at y = 0 from x = 0 to `width`, optional uprights at x = 0 and
/// x = `width` up to `height`, no back wall.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Shelf {
    pub width: f64,
    pub height: f64,
    pub depth: f64,
    #[serde(default = "default_true")]
    pub side_walls: bool,
}

/// One box. `x`, `y` is the lower-left corner of its front face, `w` × `h` the front face,
/// `d` its depth (along z). `mass` in kg; when absent it is density × volume.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct BoxSpec {
    pub id: u32,
    pub x: f64,
    pub y: f64,
    pub w: f64,
    pub h: f64,
    pub d: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mass: Option<f64>,
}

/// A front-face rectangle in shelf coordinates (metres): what the complement stage sees of a
/// box, from the scene or from a camera frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct FaceRect {
    pub id: u32,
    pub x: f64,
    pub y: f64,
    pub w: f64,
    pub h: f64,
}

/// Physics label of one scene: the complement (scene minus its targets) is stable iff no
/// remaining box moves more than the displacement threshold or turns more than the rotation
/// threshold during the simulated time. One line of `labels.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Label {
    pub id: String,
    /// Case of the scene (0 hand-made).
    #[serde(default)]
    pub case: u8,
    pub stable: bool,
    /// Largest displacement of any remaining box between the settled pose and the end (m).
    pub max_displacement_m: f64,
    /// Largest rotation of any remaining box between the settled pose and the end (degrees).
    pub max_rotation_deg: f64,
    /// Ids of the remaining boxes beyond either threshold, ascending. A labeller that stops
    /// once the answer is decided (`PhysicsSettings::stop_when_decided`) reports the boxes and
    /// the largest motion at that moment, and nothing here if the wall fell while settling.
    pub moved: Vec<u32>,
    /// False when the scene already moved during settling, before any box was removed; such a
    /// scene is labelled unstable whatever happens after.
    pub base_stable: bool,
    /// Boxes that moved during settling (before removal), ascending.
    #[serde(default)]
    pub moved_in_settle: Vec<u32>,
    /// The label was made again with the finer solver because the wall rocked while settling
    /// with the labeller's: a box beyond the thresholds, none far enough to decide the label
    /// (`PhysicsSettings::refine_unsettled`); absent: it was not.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub refined: bool,
}

/// One image of a dataset: one line of a dataset's `labels.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetRecord {
    /// Image file name, relative to the dataset folder.
    pub image: String,
    pub scene_id: String,
    pub case: u8,
    pub stable: bool,
    pub max_displacement_m: f64,
    pub max_rotation_deg: f64,
    /// Number of boxes left in the complement.
    pub boxes: usize,
    pub targets: Vec<u32>,
}

/// A dataset's `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetSummary {
    pub format: String,
    pub seed: u64,
    pub count: usize,
    pub stable: usize,
    pub unstable: usize,
    pub cases: Vec<u8>,
    /// Images per case.
    pub per_case: Vec<CaseCount>,
    /// Scenes generated and labelled to reach the balanced count (the rest were surplus of one
    /// class).
    pub candidates_labelled: usize,
    /// Pixels per metre of every image.
    pub px_per_m: f64,
    pub image_width: u32,
    pub image_height: u32,
    /// The label protocol, for reproduction.
    pub physics: PhysicsSettings,
    /// The files written, relative to the dataset folder: `scenes.jsonl`, `labels.jsonl`, images.
    pub scenes_file: String,
    pub labels_file: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CaseCount {
    pub case: u8,
    pub stable: usize,
    pub unstable: usize,
}

/// Settings of the physics labeller, written next to every dataset so it can be reproduced.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PhysicsSettings {
    /// Time step (s).
    pub dt: f64,
    /// Settling time before the targets are removed (s).
    pub settle_s: f64,
    /// Simulated time after removal (s).
    pub simulate_s: f64,
    pub solver_iterations: usize,
    /// rapier's stabilization passes per substep; absent in older summaries (rapier's 1).
    #[serde(default = "default_one")]
    pub stabilization_iterations: usize,
    /// Natural frequency of contacts (Hz), box–box and with the floor and uprights alike.
    pub contact_hz: f64,
    /// Damping ratio of contacts.
    #[serde(default = "default_damping")]
    pub contact_damping: f64,
    /// Coulomb friction per contact point (else rapier's simplified model).
    #[serde(default)]
    pub coulomb_friction: bool,
    /// rapier's contact recycling.
    #[serde(default = "default_true")]
    pub contact_recycling: bool,
    /// A box that moves more than this is "moved" (m).
    pub displacement_threshold_m: f64,
    /// A box that turns more than this is "moved" (degrees).
    pub rotation_threshold_deg: f64,
    /// Density used where a box has no mass (kg/m³).
    pub density_kg_m3: f64,
    pub gravity_m_s2: f64,
    /// Each label's run stopped once a box moved far enough to decide it "unstable" (3 × the
    /// displacement threshold or 5 × the rotation threshold); absent in older summaries.
    #[serde(default)]
    pub stop_when_decided: bool,
    /// A label whose wall rocked while settling (a box beyond the thresholds, none beyond
    /// 3 × / 5 × them) was made again with twice the substeps and twice the contact frequency
    /// (`Label::refined`); absent in older summaries.
    #[serde(default)]
    pub refine_unsettled: bool,
    /// Two boxes meeting only along an edge or at a corner (extents overlapping by under half
    /// a millimetre both across and up the wall) had no contact; absent in older summaries.
    #[serde(default)]
    pub drop_corner_contacts: bool,
}

fn default_one() -> usize {
    1
}

fn default_damping() -> f64 {
    10.0
}

/// What a step of a picking plan does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum StepKind {
    /// Pull the box out and put it in the buffer; it is returned after the order.
    SetAside,
    /// Pull a target out: the order's purpose.
    Pick,
}

/// One step of a picking plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct PlanStep {
    pub kind: StepKind,
    #[serde(rename = "box")]
    pub box_id: u32,
    /// Why the step is there, in words.
    pub reason: String,
}

/// A picking plan for the targets of one order: steps in execution order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Plan {
    /// The planner that made it (`graph-g`, `paper`, `min`).
    pub planner: String,
    pub targets: Vec<u32>,
    pub steps: Vec<PlanStep>,
    /// How the plan was found, in words.
    pub explanation: String,
    /// True when the planner fell back to another one (min → graph-g).
    #[serde(default)]
    pub fallback: bool,
    /// True when the planner found no plan it can call safe: `steps` is empty and the order
    /// goes to a person.
    #[serde(default)]
    pub refused: bool,
    /// Stability assessments made while planning.
    #[serde(default)]
    pub assessments: usize,
}
