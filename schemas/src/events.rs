//! The event log: what every stage said, in order. The state of an order is a fold over its
//! events and nothing else, so a recording explains every decision. Recorded as JSON (one MCAP
//! channel per stage, JSON Schema from these types).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::{FaceRect, Plan, Shelf, StepKind};

/// Version of the event and message layouts; bumped on any change.
pub const EVENT_SCHEMA_VERSION: u32 = 1;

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
    pub stage: String,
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
    },
    OrderReceived {
        order: Order,
    },
    FrameCaptured {
        frame: u64,
        width: u32,
        height: u32,
        source: String,
        /// The calibrated camera of the frame: focal length (px), position (m), yaw, pitch.
        f_px: f64,
        cam_pos: [f64; 3],
        yaw: f64,
        pitch: f64,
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
        stage: String,
        pid: u32,
    },
    /// A stage process died and was started again; its in-flight order is retried.
    StageRestarted {
        stage: String,
        status: String,
        retry_attempt: u32,
        /// The order as the retry sends it (targets already picked dropped).
        retry: Order,
    },
    /// The rack's own record of a robot action (the ground truth's log): what was pulled out
    /// and what moved; `accepted: false` for a command of a given-up attempt (not executed).
    RackStep {
        kind: StepKind,
        #[serde(rename = "box")]
        box_id: u32,
        moved: Vec<u32>,
        accepted: bool,
    },
    /// The order failed at a stage; nothing after it ran.
    OrderFailed {
        stage: String,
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
