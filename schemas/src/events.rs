//! The event log: what every stage said, in order. The state of an order is a fold over its
//! events and nothing else, so a recording explains every decision. Recorded as JSON (one MCAP
//! channel per stage, JSON Schema from these types).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::{FaceRect, Plan, Scene, Shelf, StepKind};

/// Version of the event and message layouts; bumped on any change. Version 1 recordings (no
/// scene in `run_started`, no poses in `rack_step`) still read: the new fields are optional.
pub const EVENT_SCHEMA_VERSION: u32 = 2;

/// The nodes of the dataflow graph, and who else writes events (`orders`: the order source,
/// `pipeline`: the supervisor). Spelled in the log as the stage names always were.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum StageId {
    Orders,
    Capture,
    Segment,
    Complement,
    Classify,
    Plan,
    Execute,
    /// The rack and its robot (the simulated one, or none for a dry run).
    #[serde(alias = "rack")]
    Plant,
    Pipeline,
    /// The live twin: mirrors the rack from what the camera sees, predicts every step,
    /// checks it.
    Twin,
}

impl StageId {
    /// Every id, in pipeline order.
    pub const ALL: [StageId; 10] = [
        StageId::Orders,
        StageId::Capture,
        StageId::Segment,
        StageId::Complement,
        StageId::Classify,
        StageId::Plan,
        StageId::Execute,
        StageId::Plant,
        StageId::Pipeline,
        StageId::Twin,
    ];

    /// The name in the log and on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            StageId::Orders => "orders",
            StageId::Capture => "capture",
            StageId::Segment => "segment",
            StageId::Complement => "complement",
            StageId::Classify => "classify",
            StageId::Plan => "plan",
            StageId::Execute => "execute",
            StageId::Plant => "plant",
            StageId::Pipeline => "pipeline",
            StageId::Twin => "twin",
        }
    }

    /// The id named `s` (as [`StageId::as_str`] spells it).
    pub fn parse(s: &str) -> Option<StageId> {
        StageId::ALL.into_iter().find(|i| i.as_str() == s)
    }
}

impl std::fmt::Display for StageId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Where a frame came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum FrameSource {
    /// The simulated rack's camera.
    Sim,
    /// A folder of images.
    Dir,
    /// The frames of a recording.
    Recording,
}

impl FrameSource {
    pub fn as_str(self) -> &'static str {
        match self {
            FrameSource::Sim => "sim",
            FrameSource::Dir => "dir",
            FrameSource::Recording => "recording",
        }
    }
}

/// What the rack did with a robot command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum AckStatus {
    /// Carried out.
    Done,
    /// Refused: the box is not on the shelf.
    NoSuchBox,
    /// Refused: its attempt was given up after a stage crashed (the retry runs).
    GivenUp,
    /// Refused: the plan was made from a frame older than the latest one.
    Stale,
    /// Refused: a pick whose box, read by the gripper's scanner, is not one of the order's
    /// targets (the face the plan picked was another box than the one the order points at).
    WrongBox,
    /// Refused by the twin before the step: the wall it sees is not the one the plan was made
    /// on (a stale plan), or the command's face shows no box there.
    TwinRefused,
    /// Refused before the pull: the commanded face is taller than the box the gripper's
    /// scanner read at its centre (that box's size from the warehouse's records) by more than
    /// the run's tolerance (`run_started.face_height_check_m`) — the face holds a box standing
    /// on another (a segmenter's merge), and pulling the lower would drag the upper off.
    FaceTooTall,
}

/// Where one box is: its front face's lower-left corner as placed, moved by its centre's
/// displacement, and its turn about the shelf's depth axis (degrees, counter-clockwise).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct BoxState {
    pub id: u32,
    pub x: f64,
    pub y: f64,
    pub w: f64,
    pub h: f64,
    pub d: f64,
    pub angle_deg: f64,
}

/// The box where it is now, as a scene box (its mass unknown).
impl From<&BoxState> for crate::BoxSpec {
    fn from(b: &BoxState) -> Self {
        Self {
            id: b.id,
            x: b.x,
            y: b.y,
            w: b.w,
            h: b.h,
            d: b.d,
            mass: None,
        }
    }
}

/// The camera of a run: enough, with the rack's seed, to draw every frame again.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CameraSetup {
    pub width: u32,
    pub height: u32,
    pub jitter_m: f64,
    pub jitter_rad: f64,
    /// Seed of the pose jitter and the box textures.
    pub seed: u64,
    /// Sensor noise (standard deviation, 0–255 units), drawn afresh for each frame (0: none,
    /// as in recordings made before this field).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub noise: f64,
    /// Auto exposure: each frame's gain drawn from `[1 − exposure, 1 + exposure]` (0: none,
    /// as in recordings made before this field).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub exposure: f64,
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

fn one() -> u32 {
    1
}

/// What every event carries.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Meta {
    pub schema_version: u32,
    /// Sequence number of this event, unique in a run.
    pub seq: u64,
    /// Nanoseconds since the run started.
    pub stamp_ns: u64,
    /// The order it belongs to.
    pub order: u64,
    /// Attempt of the order (1, or more after a stage crashed mid-order).
    #[serde(default = "one")]
    pub attempt: u32,
    /// Sequence numbers of the events it was derived from.
    pub parents: Vec<u64>,
    /// The stage that emitted it.
    pub stage: StageId,
}

/// An order: target boxes by id, or by pixel of the frame ("direct teaching").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Order {
    pub id: u64,
    #[serde(default)]
    pub targets: Vec<u32>,
    /// Pixels (u, v) of the frame, each selecting the box whose face contains it.
    #[serde(default)]
    pub pixels: Vec<[u32; 2]>,
}

/// One executed step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct StepResult {
    pub kind: StepKind,
    #[serde(rename = "box")]
    pub box_id: u32,
    /// Boxes that moved although nobody moved them.
    pub moved: Vec<u32>,
}

/// The live twin's pixel check: a face whose pixels did not change between the frames before
/// and after a step (one pose) is not counted moved, missing or new.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PixelCheck {
    /// Brightness difference (0–255, any channel) a pixel must exceed to have changed.
    pub delta: u8,
    /// Most changed rows of a face's pixel box (changed pixels over its shorter side) for
    /// its pixels to count as unchanged.
    pub at_most: f64,
    /// The pixels of the box pulled out are not counted: they change by design (the pixel
    /// box of its face before the step extruded to the shelf's depth — its front, and the top
    /// and side faces the camera sees —, grown by a pixel). False in recordings made before
    /// this field. (Read with a default, always written: the twin's checks cross the wire in
    /// postcard, which cannot skip a field.)
    #[serde(default)]
    pub vacated_left_out: bool,
    /// Pixels that changed where the twin expected no change and no face explains it — a box
    /// the segmenter never found that moved or fell — raise an alarm (absent: not looked for,
    /// as in recordings made before this field).
    #[serde(default)]
    pub unexplained: Option<Unexplained>,
    /// The frame before the step is brought to the exposure of the frame after it before
    /// they are compared (a gain per channel, read off the pair: a camera's auto exposure
    /// changes every pixel's brightness between two frames of a wall that did not change).
    /// False in recordings made before this field.
    #[serde(default)]
    pub match_exposure: bool,
    /// A face whose pixels changed counts as moved when two of its edges, measured on the
    /// image gradients of the frames before and after the step, turned the same way by more
    /// than this many degrees (`stackpick_watch::turn`): a box that turned on a corner keeps
    /// most of its upright rectangle (None: not looked for, as in recordings made before this
    /// field).
    #[serde(default)]
    pub turn_deg: Option<f64>,
    /// A face whose pixels changed is still not counted moved, missing or new when the frame
    /// before, shifted on the shelf plane by at most this many metres in all (the shift and
    /// the half pixel each pixel may move beyond it), matches the frame after on it
    /// (`stackpick_watch::creep`): a box that crept by less than this, which the segmenter
    /// found differently (None: not looked for, as in recordings made before this field).
    #[serde(default)]
    pub creep_m: Option<f64>,
    /// With depth images of the two frames (an RGB-D camera), a face whose front moved in
    /// depth by more than this many metres, and beyond the noise of the frames' readings, is
    /// moved (`stackpick_watch::depth`): a box dragged towards the aisle, which a front camera
    /// barely sees (None: not looked for, as in recordings made before this field).
    #[serde(default)]
    pub depth_m: Option<f64>,
    /// With `depth_m`: a face whose change in depth and slide on the front plane (its edges'
    /// shifts in the frames, `stackpick_watch::turn::edge_shifts_px`) are each under the gates
    /// that judge them alone, but together beyond `depth_m`, is moved
    /// (`stackpick_watch::combined_moves`): a box shoved 11 mm sideways and 8.5 mm back moved
    /// 1.4 cm. The change in depth counts less this many of its standard errors
    /// (None: not looked for, as in recordings made before this field).
    #[serde(default)]
    pub combined_sigmas: Option<f64>,
}

/// How the pixel check looks for change no face explains: the pixels that changed between
/// the frames before and after a step (beyond the pixel check's `delta`), less those of the
/// box pulled out and of the commanded face, each kept only where its whole square of
/// `2 × erode_px + 1` pixels changed (an edge whose pixels flip as a neighbour creeps, a face
/// that slides by less than the square, is thinner), grouped into regions that touch.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Unexplained {
    pub erode_px: u32,
    /// Least area of a region (pixels left after the erosion) that is an alarm.
    pub min_px: u32,
}

/// A region of a frame that changed where no change was expected: its pixel box
/// `[u0, v0, u1, v1]` (u1, v1 past the end) and its area (pixels).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct ChangedRegion {
    pub px: [u32; 4],
    pub area: u32,
}

/// What happened.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum Body {
    /// The decision side's settings: everything replay needs besides the frames and orders.
    RunStarted {
        shelf: Shelf,
        friction: f64,
        segmenter: String,
        assessor: String,
        members: Vec<String>,
        planner: String,
        noise_m: f64,
        /// Where the frames come from.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        source: Option<FrameSource>,
        /// The simulated rack's wall (its ground truth: the decision side never reads it).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        scene: Option<Box<Scene>>,
        /// The simulated camera.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        camera: Option<CameraSetup>,
        /// The min planner's drag rule: a box resting on one to be pulled with more than this
        /// share of its weight is set aside first (set when the robot pulls boxes out; absent:
        /// boxes judged as if they vanished, as in every recording made before it).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        drag_share: Option<f64>,
        /// The min planner's budget of rehearsal simulations per order (`MinConfig::
        /// max_simulations`; absent: no limit, as in every recording made before it was
        /// recorded — the build of 2026-12-24 ran with 40 without recording it).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        max_simulations: Option<usize>,
        /// The robot's face-height check: a commanded face taller than the box scanned at its
        /// centre by more than this (m) is refused before the pull (`AckStatus::FaceTooTall`;
        /// absent: no such check, as in every recording made before it).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        face_height_check_m: Option<f64>,
    },
    OrderReceived {
        order: Order,
    },
    FrameCaptured {
        frame: u64,
        width: u32,
        height: u32,
        source: FrameSource,
        /// The calibrated camera of the frame: focal length (px), position (m), yaw, pitch.
        f_px: f64,
        cam_pos: [f64; 3],
        yaw: f64,
        pitch: f64,
        /// Where the warehouse system points at the order's targets in this frame (pixels; the
        /// simulated rack, for a segmenter that sees pixels and so cannot know box ids).
        #[serde(default, skip_serializing_if = "Vec::is_empty")]
        pointed: Vec<[u32; 2]>,
    },
    Segmented {
        frame: u64,
        segmenter: String,
        /// True when the segmenter is a test oracle (simulator ground truth).
        oracle: bool,
        faces: Vec<FaceRect>,
        /// The order's targets as ids (pixels resolved).
        targets: Vec<u32>,
    },
    ComplementMade {
        frame: u64,
        targets: Vec<u32>,
        faces_left: usize,
        width: u32,
        height: u32,
    },
    Classified {
        assessor: String,
        stable: bool,
        p_stable: f64,
        explanation: Option<String>,
    },
    Planned {
        frame: u64,
        plan: Plan,
    },
    Executed {
        steps: Vec<StepResult>,
        collapsed_at: Option<usize>,
    },
    /// A stage process is up and listening.
    StageReady {
        stage: StageId,
        pid: u32,
    },
    /// A stage process died and was started again; its in-flight order is retried.
    StageRestarted {
        stage: StageId,
        status: String,
        retry_attempt: u32,
        /// The order as the retry sends it (targets already picked dropped).
        retry: Order,
    },
    /// The rack settled before the first order: where every box is (the ground truth).
    RackSettled {
        boxes: Vec<BoxState>,
    },
    /// The rack's own record of a robot action (the ground truth's log): what was pulled out,
    /// what moved, and where every box on the shelf is after it; `accepted: false` for a
    /// command the rack refused (`status` says why; nothing moved).
    RackStep {
        kind: StepKind,
        /// The rack's box the step pulled (or the commanded face's id when none was found).
        #[serde(rename = "box")]
        box_id: u32,
        /// The face of the plan's frame the command named (the segmenter's numbering).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        face: Option<u32>,
        moved: Vec<u32>,
        accepted: bool,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        status: Option<AckStatus>,
        /// The boxes on the shelf after the step (absent for a dry run, which has no rack).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        boxes: Option<Vec<BoxState>>,
    },
    /// A person changed the rack between orders (`[[disturb]]`): what was done to which box,
    /// and where every box on the shelf is after it settled (the ground truth).
    RackDisturbed {
        after_order: u64,
        #[serde(rename = "box")]
        box_id: u32,
        /// `shift [dx, dy]`, `remove` or `add`.
        what: String,
        boxes: Vec<BoxState>,
    },
    /// The twin's check of one robot step: the wall it predicted (its rapier world of the
    /// wall seen before the step, the box pulled as the robot pulls it) against the wall the
    /// camera's frame after the step shows. `moved`: faces (the before frame's numbering) seen
    /// off their predicted place by more than the tolerance; `missing`: predicted but not seen;
    /// `unexpected`: seen but not predicted (the after frame's numbering); `predicted_moved`:
    /// faces the twin's world moved beyond the tolerance (reported; under 3 cm and 5° they are
    /// expected where they were seen), `predicted_collapse`: faces it moved beyond 3 cm or 5°
    /// or dropped. `ok` when `moved`, `missing`, `unexpected` and `predicted_collapse` are empty.
    PickChecked {
        step: u32,
        kind: StepKind,
        /// The rack's box the step pulled (its scanner's read).
        #[serde(rename = "box")]
        box_id: u32,
        /// The face of the before frame the twin pulled in its world (None: no face there).
        face: Option<u32>,
        /// The commanded face (where the gripper went, in the plan's frame).
        at: Option<FaceRect>,
        ok: bool,
        max_deviation_m: f64,
        /// Two edges beyond `tolerance_m`, or one beyond `single_edge_tolerance_m`: moved.
        tolerance_m: f64,
        single_edge_tolerance_m: f64,
        moved: Vec<u32>,
        missing: Vec<u32>,
        unexpected: Vec<u32>,
        /// Regions of the frame that changed where no face explains it (the pixel check's
        /// `unexplained`; absent: none, or not looked for).
        #[serde(default, skip_serializing_if = "Vec::is_empty")]
        unexplained: Vec<ChangedRegion>,
        predicted_moved: Vec<u32>,
        predicted_collapse: Vec<u32>,
        /// The frames the twin saw the wall in before and after the step, both from the pose
        /// of the plan's frame `camera_frame`; the robot's pull speed its world assumed (0: the
        /// box vanishes).
        frame_before: u64,
        frame_after: u64,
        camera_frame: u64,
        pull_m_s: f64,
        /// The wall as predicted (the before frame's faces, moved as the twin's world moved
        /// them; the pulled one and any that left the shelf gone) and as seen after.
        predicted: Vec<FaceRect>,
        observed: Vec<FaceRect>,
        /// From the frame after the step to this verdict (segmenting it and comparing), ms.
        check_ms: f64,
        /// The pixel check the comparison was made with (absent: none).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        pixel_check: Option<PixelCheck>,
        /// The twin's frames were brought to the exposure of the plan's frame (`camera_frame`)
        /// before it segmented them (absent: not, as in recordings made before session 20).
        #[serde(default, skip_serializing_if = "std::ops::Not::not")]
        plan_exposure: bool,
        /// The front face (w, h, m) of the box the robot took, from the records of the box its
        /// scanner read: what it explains of the faces gone and the change after the step is
        /// no alarm (absent: not known, as in recordings made before session 27).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        pulled_size: Option<[f64; 2]>,
    },
    /// The twin stops the order: after step `step` (`before: false`) the wall is not what it
    /// predicted, or before it (`before: true`) the wall is not the one the plan was made on.
    TwinAlarm {
        step: u32,
        before: bool,
        reason: String,
    },
    /// The first look of an order shows a wall that differs from the twin's mirror of the
    /// last one (someone changed the rack between orders): what differs. The order's plan was
    /// made on its own fresh frame; the twin's mirror is now this look.
    RackChanged {
        moved: Vec<u32>,
        missing: Vec<u32>,
        unexpected: Vec<u32>,
        max_deviation_m: f64,
    },
    /// The supervisor starts a new attempt of an order after the twin stopped it: a fresh
    /// frame, a fresh plan (targets already picked left out).
    OrderReplanned {
        retry_attempt: u32,
        reason: String,
        retry: Order,
    },
    /// The order failed at a stage; nothing after it ran.
    OrderFailed {
        stage: StageId,
        error: String,
    },
    OrderDone {
        picked: Vec<u32>,
        set_aside: Vec<u32>,
    },
}

/// One event of the log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Event {
    pub meta: Meta,
    pub body: Body,
}
