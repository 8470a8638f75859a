//! Messages between the nodes of the dataflow graph.
//!
//! Every message travels as a [`MsgHeader`] (`#[repr(C)]`, `ZeroCopySend`: the user header of
//! an iceoryx2 sample, the envelope of a crossbeam one) and a body. Over iceoryx2 the body is
//! a byte slice in shared memory: the message's fields (postcard) followed by its bulk bytes
//! (image pixels), variable in size, so nothing is ever cut to fit; in process the body is the
//! Rust value itself. The bodies that are plain data live here; those holding images live
//! with the stage that makes them (`capture::Captured`, `complement::Complemented`).

use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use serde::{Deserialize, Serialize};

use crate::events::{AckStatus, Order};
use crate::{BoxSpec, FaceRect, Plan, Shelf, StepKind};

/// Layout version of every message; the same number as the event schema.
pub const MSG_SCHEMA_VERSION: u32 = crate::events::EVENT_SCHEMA_VERSION;
/// Most parents a message names (every node names one: the event its input came with).
pub const MAX_PARENTS: usize = 4;

/// The envelope of every message.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("stackpick::MsgHeader")]
pub struct MsgHeader {
    pub schema_version: u32,
    /// Attempt of the order (a retry after a stage crashed is attempt 2, …).
    pub attempt: u32,
    /// Sequence number of the event that recorded this message's making.
    pub seq: u64,
    pub stamp_ns: u64,
    pub order: u64,
    pub n_parents: u32,
    /// Bytes of the body's fields (the rest of the slice is its bulk).
    pub meta_len: u32,
    pub parents: [u64; MAX_PARENTS],
}

/// What the camera is to see, from the plant to capture: frame `frame` for `order`, of the
/// rack's boxes as they are now (`view`), or, with no rack, the source's frame number `frame`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Shot {
    pub order: Order,
    pub frame: u64,
    pub view: Option<View>,
    /// Drawn from the camera pose of frame `pose_frame` (the camera did not move: the twin's
    /// frames of an order's steps are taken from the pose of the order's frame); None: its own.
    pub pose_frame: Option<u64>,
}

/// The rack as the simulated camera is to draw it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct View {
    pub shelf: Shelf,
    /// Each box upright where its centre is now (on the shelf plane).
    pub boxes: Vec<BoxSpec>,
    /// How the boxes listed here stand otherwise: drawn turned and out of the front plane as
    /// the rack has them (a box not listed is drawn upright, its front on the shelf plane).
    #[serde(default)]
    pub tilts: Vec<BoxTilt>,
}

/// A box's pose beyond its upright place: how far its centre came out of its placed depth
/// (`dz`, m; negative: towards the aisle) and its rotation about its centre from its placed
/// pose (unit quaternion `[x, y, z, w]`, shelf axes: x along the shelf, y up, z into it).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BoxTilt {
    pub id: u32,
    pub dz: f64,
    pub rotation: [f64; 4],
}

/// A frame's pixels on a grid (every `step`-th pixel across and down, from `step / 2`; RGB,
/// row by row) of a `width` × `height` frame: what the twin brings its own frames of the same
/// pose to the exposure of, so that its segmenter sees them as the plan's frame was seen.
/// Empty (`step` 0): none.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ExposureGrid {
    pub step: u32,
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
}

/// The front faces of a frame, from segment to complement: every face seen, and the order's
/// targets as box ids (pixels resolved), and the frame's [`ExposureGrid`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Segmented {
    pub frame: u64,
    pub segmenter: String,
    /// True when the segmenter is a test oracle (simulator ground truth).
    pub oracle: bool,
    pub faces: Vec<FaceRect>,
    pub targets: Vec<u32>,
    pub exposure: ExposureGrid,
}

/// A plan and the frame it was made from, from plan to execute, with the faces of that frame
/// (the plan's box ids are theirs: the segmenter's numbering).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanMade {
    pub frame: u64,
    pub plan: Plan,
    pub faces: Vec<FaceRect>,
    /// The frame's pixels on a grid, for the twin.
    pub exposure: ExposureGrid,
}

/// A robot command, from execute to the plant: one step of a plan made from frame `frame`.
/// `box_id` is the face's id in that frame; `face` is where the face was seen, which is what
/// the robot goes to (a segmenter that sees pixels numbers faces its own way, so the rack
/// resolves the face to the box there).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RobotCommand {
    pub frame: u64,
    pub kind: StepKind,
    pub box_id: u32,
    pub face: Option<FaceRect>,
}

/// The plant's answer to a [`RobotCommand`], sent when the motion ends.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotReply {
    pub command: RobotCommand,
    pub status: AckStatus,
    /// The rack's box the robot found at the commanded face (its own numbering), if any.
    pub pulled: Option<u32>,
    /// That box's front face, width and height (m), as the warehouse's records of the box the
    /// scanner read give it (None: no box read, or no records, as in a dry run).
    #[serde(default)]
    pub pulled_size: Option<[f64; 2]>,
    /// Boxes still on the shelf that moved beyond the label thresholds.
    pub moved: Vec<u32>,
    /// The newest frame the plant has been shot (a plan from an older one is stale).
    pub latest_frame: u64,
    /// The twin's alarm after the step (carried out, but the next must not be), or why it
    /// refused the step before it (`status: twin_refused`).
    pub alarm: Option<String>,
}

/// One step of a plan, from execute to the twin (which checks it and passes it on to the
/// plant): the command, its index in the plan, and the wall the plan expects before it (the
/// plan's faces less those its earlier steps took out).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepRequest {
    pub command: RobotCommand,
    pub step: u32,
    pub expected: Vec<FaceRect>,
    /// The plan's frame's pixels on a grid: the exposure the twin sees its frames at.
    pub exposure: ExposureGrid,
}

/// From the twin to the plant: carry out `command`, or (`look`) only say what the camera would
/// see now.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlantRequest {
    pub command: RobotCommand,
    pub look: bool,
}

/// The plant's answer to a [`PlantRequest`]: its reply, every box on the shelf after the step
/// (the ground truth's log; None for a dry run), and, for the twin's camera, the rack as the
/// camera is to draw it now (`view`) as frame `frame`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlantReply {
    pub reply: RobotReply,
    pub boxes: Option<Vec<crate::events::BoxState>>,
    pub view: Option<View>,
    pub frame: u64,
    /// The reply answers a look (nothing was done).
    pub look: bool,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The name iceoryx2 matches a service's user header by is the type's own (a copied
    /// attribute would make two header types look alike to a subscriber).
    #[test]
    fn the_envelope_has_its_own_zero_copy_name() {
        // SAFETY: `type_name` only returns the name the derive attribute set.
        #[allow(unsafe_code)]
        let given = unsafe { <MsgHeader as ZeroCopySend>::type_name() };
        let rust = std::any::type_name::<MsgHeader>()
            .rsplit("::")
            .next()
            .unwrap();
        assert_eq!(given, format!("stackpick::{rust}"));
    }
}
