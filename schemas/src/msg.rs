//! Messages between stage processes (iceoryx2, zero-copy): `#[repr(C)]`, `ZeroCopySend`, no
//! heap pointers. Images travel as byte slices behind a [`FrameHeader`]; everything else in
//! fixed-capacity records. Each carries a [`MsgHeader`]: sequence number, timestamp, order id,
//! the messages it was derived from, and the layout version.

use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

/// Layout version of every message; the same number as the event schema.
pub const MSG_SCHEMA_VERSION: u32 = crate::events::EVENT_SCHEMA_VERSION;
/// Most parents a message names.
pub const MAX_PARENTS: usize = 4;
/// Most faces in one segmentation.
pub const MAX_FACES: usize = 96;
/// Most targets in one order.
pub const MAX_TARGETS: usize = 8;
/// Most steps in one plan.
pub const MAX_STEPS: usize = 96;

/// Common header.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("stackpick::MsgHeader")]
pub struct MsgHeader {
    pub schema_version: u32,
    /// Attempt of the order (a retry after a stage crashed is attempt 2, …).
    pub attempt: u32,
    pub seq: u64,
    pub stamp_ns: u64,
    pub order: u64,
    pub n_parents: u32,
    pub _pad: u32,
    pub parents: [u64; MAX_PARENTS],
}

/// User header of an image slice (RGB8 rows, top to bottom).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("stackpick::FrameHeader")]
pub struct FrameHeader {
    pub msg: MsgHeader,
    pub frame: u64,
    pub width: u32,
    pub height: u32,
    /// Camera: focal length (px), position (m), yaw and pitch (rad).
    pub f_px: f64,
    pub cam_pos: [f64; 3],
    pub yaw: f64,
    pub pitch: f64,
    /// Bytes of RGB8 pixels in the slice; an instance-id plane (u16 per pixel) may follow.
    pub rgb_len: u64,
    pub ids_len: u64,
    /// The order the frame was taken for.
    pub n_targets: u32,
    pub n_pixels: u32,
    pub targets: [u32; MAX_TARGETS],
    pub pixels: [[u32; 2]; MAX_TARGETS],
}

/// An order.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("stackpick::OrderMsg")]
pub struct OrderMsg {
    pub msg: MsgHeader,
    pub n_targets: u32,
    pub n_pixels: u32,
    pub targets: [u32; MAX_TARGETS],
    pub pixels: [[u32; 2]; MAX_TARGETS],
}

/// One face.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("stackpick::FaceRecord")]
pub struct FaceRecord {
    pub id: u32,
    pub _pad: u32,
    pub x: f64,
    pub y: f64,
    pub w: f64,
    pub h: f64,
}

/// Output of the segment stage.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("stackpick::FacesMsg")]
pub struct FacesMsg {
    pub msg: MsgHeader,
    pub frame: u64,
    pub oracle: u32,
    pub n_faces: u32,
    pub n_targets: u32,
    pub _pad: u32,
    pub targets: [u32; MAX_TARGETS],
    pub faces: [FaceRecord; MAX_FACES],
}

/// User header of a complement image slice (RGB8): the faces that remain, then the removed
/// targets' faces, for the assessors.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("stackpick::ComplementHeader")]
pub struct ComplementHeader {
    pub msg: MsgHeader,
    pub frame: u64,
    pub width: u32,
    pub height: u32,
    /// Faces that remain: `faces[..n_faces]`.
    pub n_faces: u32,
    /// The targets' faces: `faces[n_faces..n_faces + n_removed]`.
    pub n_removed: u32,
    pub faces: [FaceRecord; MAX_FACES],
}

/// One box of the simulated world, as the camera is to draw it.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("stackpick::WorldBox")]
pub struct WorldBox {
    pub id: u32,
    pub _pad: u32,
    pub x: f64,
    pub y: f64,
    pub w: f64,
    pub h: f64,
    pub d: f64,
}

/// The simulated world's boxes, sent to the capture stage to draw a frame.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("stackpick::WorldState")]
pub struct WorldState {
    pub msg: MsgHeader,
    pub shelf: [f64; 3],
    pub side_walls: u32,
    pub n_boxes: u32,
    pub boxes: [WorldBox; MAX_FACES],
    /// The order the frame is for (copied into the frame).
    pub order: OrderMsg,
}

/// A robot command: kind 0 = set aside, 1 = pick.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("stackpick::RobotCmd")]
pub struct RobotCmd {
    pub msg: MsgHeader,
    pub kind: u32,
    pub box_id: u32,
}

/// Most boxes a robot acknowledgement reports as moved: every box of the biggest wall the
/// process transport takes (so none is ever left out).
pub const MAX_MOVED: usize = MAX_FACES;

/// [`RobotAck::ok`]: the command was refused (an unknown box).
pub const ACK_REFUSED: u32 = 0;
/// [`RobotAck::ok`]: the command was carried out.
pub const ACK_DONE: u32 = 1;
/// [`RobotAck::ok`]: refused, its attempt was given up after a stage crashed (the retry runs).
pub const ACK_GIVEN_UP: u32 = 2;

/// What a robot command did: `ok` is [`ACK_DONE`], [`ACK_REFUSED`] or [`ACK_GIVEN_UP`].
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("stackpick::RobotAck")]
pub struct RobotAck {
    pub msg: MsgHeader,
    pub box_id: u32,
    pub ok: u32,
    pub n_moved: u32,
    pub _pad: u32,
    pub moved: [u32; MAX_MOVED],
}

/// Output of the classify stage.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("stackpick::VerdictMsg")]
pub struct VerdictMsg {
    pub msg: MsgHeader,
    pub frame: u64,
    pub stable: u32,
    pub _pad: u32,
    pub p_stable: f64,
}

/// One plan step: kind 0 = set aside, 1 = pick.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("stackpick::StepRecord")]
pub struct StepRecord {
    pub kind: u32,
    pub box_id: u32,
}

/// Output of the plan stage.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("stackpick::PlanMsg")]
pub struct PlanMsg {
    pub msg: MsgHeader,
    pub frame: u64,
    pub refused: u32,
    pub n_steps: u32,
    pub steps: [StepRecord; MAX_STEPS],
}

impl Default for RobotAck {
    fn default() -> Self {
        Self {
            msg: MsgHeader::default(),
            box_id: 0,
            ok: 0,
            n_moved: 0,
            _pad: 0,
            moved: [0; MAX_MOVED],
        }
    }
}

impl Default for ComplementHeader {
    fn default() -> Self {
        Self {
            msg: MsgHeader::default(),
            frame: 0,
            width: 0,
            height: 0,
            n_faces: 0,
            n_removed: 0,
            faces: [FaceRecord::default(); MAX_FACES],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn zero_copy<T: ZeroCopySend>() -> &'static str {
        unsafe { <T as ZeroCopySend>::type_name() }
    }

    /// The name iceoryx2 matches a service's payload by, and the Rust type's own name.
    fn names<T: ZeroCopySend>() -> (&'static str, String) {
        let rust = std::any::type_name::<T>().rsplit("::").next().unwrap();
        (zero_copy::<T>(), format!("stackpick::{rust}"))
    }

    /// Every message's iceoryx2 name is its own type's (a copied attribute would make two
    /// payload types look alike to a subscriber), and no two are the same.
    #[test]
    fn every_message_has_its_own_zero_copy_name() {
        let all = [
            names::<MsgHeader>(),
            names::<FrameHeader>(),
            names::<OrderMsg>(),
            names::<FaceRecord>(),
            names::<FacesMsg>(),
            names::<ComplementHeader>(),
            names::<WorldBox>(),
            names::<WorldState>(),
            names::<RobotCmd>(),
            names::<RobotAck>(),
            names::<VerdictMsg>(),
            names::<StepRecord>(),
            names::<PlanMsg>(),
        ];
        for (given, own) in &all {
            assert_eq!(given, own);
        }
        let unique: std::collections::BTreeSet<&str> = all.iter().map(|(g, _)| *g).collect();
        assert_eq!(unique.len(), all.len());
    }
}
