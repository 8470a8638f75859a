//! The plant node: the rack and its robot. Robot commands in, replies out when the motion
//! ends, and the rack's own log of every step (`rack_step`: what moved, where every box is
//! now). It also shoots the camera's views ([`Plant::shot`]) and knows which attempt of which
//! order may move boxes, so a plan of a given-up attempt or of an old frame is never carried
//! out. With no rack (frames from a folder or a recording) it is a dry run: every command is
//! accepted and nothing moves.

use std::time::Duration;

use stackpick_capture::SimRack;
use stackpick_schemas::events::{AckStatus, Body, BoxState, Order, StageId};
use stackpick_schemas::msg::{PlantRequest, RobotReply, Shot, View};
use stackpick_schemas::{BoxSpec, FaceRect, StepKind};
use stackpick_stage::{Ctx, Stage, StageError};

use crate::Motion;

/// A step the plant took (or refused), with the rack after it (every box on the shelf, None
/// for a dry run) and the view the twin's camera is to draw as frame `frame`.
pub use stackpick_schemas::msg::PlantReply as PlantStep;

/// The plant stage.
pub struct Plant {
    /// The simulated rack, or None for a dry run.
    pub rack: Option<SimRack>,
    pub motion: Motion,
    /// The (order, attempt) that may move boxes now.
    current: Option<(u64, u32)>,
    latest_frame: u64,
    /// The number the next frame gets (orders' frames and the twin's alike).
    next_frame: u64,
    /// Boxes pulled out, in order.
    pulled: Vec<u32>,
    /// The rack's ids of the targets of the order under way (what the gripper's scanner
    /// checks a pick against; empty when the order named its boxes by pixel only).
    targets: Vec<u32>,
    /// The face-height check's tolerance (m): a commanded face taller than the box scanned at
    /// its centre by more than this is refused (None: no check).
    face_height_check_m: Option<f64>,
}

impl Plant {
    pub fn new(rack: Option<SimRack>, motion: Motion) -> Self {
        Self {
            rack,
            motion,
            current: None,
            latest_frame: 0,
            next_frame: 0,
            pulled: vec![],
            targets: vec![],
            face_height_check_m: None,
        }
    }

    /// With the face-height check: before a pull the gripper's scanner reads the box at the
    /// face's centre, and the warehouse's records give that box's size; a face taller than it
    /// by more than `tol_m` holds more than one box, one standing on the other, and is refused
    /// ([`AckStatus::FaceTooTall`]): pulling the lower drags the upper off the shelf. A face
    /// only wider than its box (neighbours side by side) is pulled: the neighbour stays. None:
    /// no check.
    #[must_use]
    pub fn with_face_height_check(mut self, tol_m: Option<f64>) -> Self {
        self.face_height_check_m = tol_m;
        self
    }

    /// Attempt `attempt` of order `order` is the one under way (earlier ones are given up).
    pub fn begin(&mut self, order: u64, attempt: u32) {
        self.current = Some((order, attempt));
    }

    /// A new frame number (each frame of the rack's camera has its own).
    pub fn take_frame(&mut self) -> u64 {
        let f = self.next_frame;
        self.next_frame += 1;
        f
    }

    /// What the camera is to see for frame `frame` of `order`: the rack's boxes as they are
    /// now (with no rack, the source's frame `frame`).
    pub fn shot(&mut self, order: &Order, frame: u64) -> Shot {
        self.latest_frame = frame;
        self.next_frame = self.next_frame.max(frame + 1);
        self.targets.clone_from(&order.targets);
        Shot {
            order: order.clone(),
            frame,
            view: self.view(),
            pose_frame: None,
        }
    }

    /// The rack as the camera is to draw it now (None for a dry run).
    pub fn view(&self) -> Option<View> {
        self.rack.as_ref().map(|r| View {
            shelf: r.truth().shelf,
            boxes: r.current_boxes(),
            tilts: r.tilts(),
        })
    }

    /// Boxes pulled out (picked or set aside), in order.
    pub fn pulled(&self) -> &[u32] {
        &self.pulled
    }

    /// Where every box is (None for a dry run).
    pub fn boxes(&self) -> Option<Vec<BoxState>> {
        self.rack.as_ref().map(SimRack::box_states)
    }

    /// How far each box on the simulated rack's shelf came out of its place in depth (m,
    /// negative: towards the aisle; the bench's ground truth).
    pub fn depth_offsets(&self) -> Option<Vec<(u32, f64)>> {
        self.rack
            .as_ref()
            .map(|r| r.tilts().into_iter().map(|t| (t.id, t.dz)).collect())
    }
}

/// The box the robot finds at a commanded face: the one whose front face, where it is now,
/// holds the face's centre (where the gripper goes); None if that point shows no box.
pub fn box_at_face(boxes: &[BoxSpec], face: &FaceRect) -> Option<u32> {
    let (cx, cy) = (face.x + face.w / 2.0, face.y + face.h / 2.0);
    boxes
        .iter()
        .find(|b| (b.x..b.x + b.w).contains(&cx) && (b.y..b.y + b.h).contains(&cy))
        .map(|b| b.id)
}

/// Whether `face` is taller than box `id` (of `boxes`) by more than `tol_m` (None: never).
/// The box's size is what the warehouse's records hold for the box the scanner read.
pub fn face_too_tall(face: &FaceRect, boxes: &[BoxSpec], id: u32, tol_m: Option<f64>) -> bool {
    let (Some(tol), Some(b)) = (tol_m, boxes.iter().find(|b| b.id == id)) else {
        return false;
    };
    face.h > b.h + tol
}

impl Stage for Plant {
    type In = PlantRequest;
    type Out = PlantStep;
    const ID: StageId = StageId::Plant;

    fn process(&mut self, ctx: &mut Ctx<'_>, req: &PlantRequest) -> Result<PlantStep, StageError> {
        let c = &req.command;
        let mut reply = RobotReply {
            command: *c,
            status: AckStatus::Done,
            pulled: None,
            pulled_size: None,
            moved: vec![],
            latest_frame: self.latest_frame,
            alarm: None,
        };
        if req.look {
            // The twin's camera looks; nothing moves.
            let view = self.view();
            let frame = if view.is_some() { self.take_frame() } else { 0 };
            return Ok(PlantStep {
                reply,
                boxes: None,
                view,
                frame,
                look: true,
            });
        }
        if self.current != Some((ctx.order, ctx.attempt)) {
            // An attempt given up after a crash (or an order not under way): never carried out.
            reply.status = AckStatus::GivenUp;
        } else if c.frame < self.latest_frame {
            reply.status = AckStatus::Stale;
        } else if let Some(rack) = self.rack.as_mut() {
            // The robot goes where the face was seen; without a face, to the box of that id.
            let boxes = rack.current_boxes();
            let found = match &c.face {
                Some(f) => box_at_face(&boxes, f),
                None => Some(c.box_id),
            };
            reply.pulled = found;
            reply.pulled_size = found
                .and_then(|id| boxes.iter().find(|b| b.id == id))
                .map(|b| [b.w, b.h]);
            match found {
                Some(id)
                    if c.kind == StepKind::Pick
                        && !self.targets.is_empty()
                        && !self.targets.contains(&id) =>
                {
                    reply.status = AckStatus::WrongBox;
                }
                Some(id)
                    if c.face.is_some_and(|f| {
                        face_too_tall(&f, &boxes, id, self.face_height_check_m)
                    }) =>
                {
                    reply.status = AckStatus::FaceTooTall;
                }
                Some(id) => match rack.remove(id) {
                    Some(o) => reply.moved = o.moved,
                    None => reply.status = AckStatus::NoSuchBox,
                },
                None => reply.status = AckStatus::NoSuchBox,
            }
        } else {
            reply.pulled = Some(c.box_id);
        }
        if reply.status == AckStatus::Done {
            let id = reply.pulled.unwrap_or(c.box_id);
            self.pulled.push(id);
            tracing::debug!(
                target: "stackpick::robot",
                order = ctx.order,
                attempt = ctx.attempt,
                face = c.box_id,
                box_id = id,
                "motion started"
            );
        }
        let done = reply.status == AckStatus::Done;
        let view = if done { self.view() } else { None };
        let frame = if view.is_some() { self.take_frame() } else { 0 };
        Ok(PlantStep {
            reply,
            boxes: self.boxes(),
            view,
            frame,
            look: false,
        })
    }

    fn events(&self, s: &PlantStep) -> Vec<Body> {
        if s.look {
            return vec![];
        }
        let r = &s.reply;
        vec![Body::RackStep {
            kind: r.command.kind,
            box_id: r.pulled.unwrap_or(r.command.box_id),
            face: r.command.face.map(|_| r.command.box_id),
            moved: r.moved.clone(),
            accepted: r.status == AckStatus::Done,
            status: Some(r.status),
            boxes: s.boxes.clone(),
        }]
    }

    /// A step the rack carried out is answered when the robot's motion ends.
    fn due_after(&self, s: &PlantStep) -> Duration {
        if s.reply.status == AckStatus::Done && !s.look {
            self.motion.duration(s.reply.command.kind)
        } else {
            Duration::ZERO
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use stackpick_capture::CameraConfig;
    use stackpick_schemas::msg::RobotCommand;

    /// Box 0 and box 1 side by side on the floor (40 × 30 cm, 10 cm apart), box 2 on box 0.
    fn rack() -> SimRack {
        let scene: stackpick_schemas::Scene = serde_json::from_str(
            r#"{"format":"stackpick.scene/1","id":"three","shelf":{"width":2.6,"height":2.2,"depth":0.6},
            "boxes":[{"id":0,"x":0.2,"y":0.0,"w":0.4,"h":0.3,"d":0.4},
                     {"id":1,"x":0.7,"y":0.0,"w":0.4,"h":0.3,"d":0.4},
                     {"id":2,"x":0.2,"y":0.3,"w":0.4,"h":0.3,"d":0.4}]}"#,
        )
        .unwrap();
        SimRack::new(&scene, CameraConfig::default(), 5)
    }

    fn face(id: u32, x: f64, y: f64, w: f64, h: f64) -> Option<FaceRect> {
        Some(FaceRect { id, x, y, w, h })
    }

    fn step(plant: &mut Plant, kind: StepKind, id: u32, f: Option<FaceRect>) -> RobotReply {
        let mut ctx = Ctx {
            order: 1,
            attempt: 1,
            robot: None,
            plant: None,
        };
        let c = RobotCommand {
            frame: 0,
            kind,
            box_id: id,
            face: f,
        };
        let req = PlantRequest {
            command: c,
            look: false,
        };
        plant.process(&mut ctx, &req).unwrap().reply
    }

    /// The robot goes where the face was seen: a face numbered 7 by a segmenter, 2 cm off
    /// box 2, pulls box 2 (its centre is on box 2); a face over the gap between boxes 0 and
    /// 1 finds nothing; a pick of a box that is not the order's target is refused by the
    /// scanner and nothing is pulled; the target by its face is picked.
    #[test]
    fn a_commanded_face_is_resolved_to_the_box_at_its_centre() {
        let mut plant = Plant::new(Some(rack()), Motion::instant());
        plant.begin(1, 1);
        let order = Order {
            id: 1,
            targets: vec![1],
            pixels: vec![],
        };
        plant.shot(&order, 0);
        let r = step(
            &mut plant,
            StepKind::SetAside,
            7,
            face(7, 0.22, 0.31, 0.4, 0.28),
        );
        assert_eq!((r.status, r.pulled), (AckStatus::Done, Some(2)));
        // The records of the box read give its front face (the scene's 40 × 30 cm).
        assert_eq!(r.pulled_size, Some([0.4, 0.3]));
        let r = step(
            &mut plant,
            StepKind::SetAside,
            3,
            face(3, 0.55, 0.05, 0.2, 0.2),
        );
        assert_eq!(
            (r.status, r.pulled, r.pulled_size),
            (AckStatus::NoSuchBox, None, None)
        );
        let r = step(&mut plant, StepKind::Pick, 0, face(0, 0.2, 0.0, 0.4, 0.3));
        assert_eq!((r.status, r.pulled), (AckStatus::WrongBox, Some(0)));
        assert!(
            plant.rack.as_ref().unwrap().box_ids().contains(&0),
            "box 0 is still on the shelf"
        );
        let r = step(&mut plant, StepKind::Pick, 5, face(5, 0.71, 0.0, 0.38, 0.3));
        assert_eq!((r.status, r.pulled), (AckStatus::Done, Some(1)));
        assert_eq!(plant.pulled(), &[2, 1]);
        // Without a face (an oracle's plan names the rack's ids), the id itself.
        let r = step(&mut plant, StepKind::SetAside, 0, None);
        assert_eq!((r.status, r.pulled), (AckStatus::Done, Some(0)));
    }

    /// The face-height check: a face seen over box 0 and box 2 standing on it (58 cm tall, its
    /// centre on box 0, 30 cm tall) is refused before the pull with a tolerance of 5.6 cm —
    /// nothing is pulled, both boxes stay — and pulled without the check; a face 4 cm wider
    /// and 2 cm taller than box 1 alone is within the tolerance, and one twice its width (a
    /// side-by-side merge: the neighbour stays) is not checked: both are pulled.
    #[test]
    fn a_face_taller_than_the_box_scanned_is_refused_before_the_pull() {
        let order = Order {
            id: 1,
            targets: vec![],
            pixels: vec![],
        };
        let merged = face(4, 0.2, 0.0, 0.4, 0.58);
        let mut plant =
            Plant::new(Some(rack()), Motion::instant()).with_face_height_check(Some(0.056));
        plant.begin(1, 1);
        plant.shot(&order, 0);
        let r = step(&mut plant, StepKind::SetAside, 4, merged);
        assert_eq!((r.status, r.pulled), (AckStatus::FaceTooTall, Some(0)));
        assert_eq!(plant.rack.as_ref().unwrap().box_ids(), vec![0, 1, 2]);
        assert!(plant.pulled().is_empty());
        let r = step(
            &mut plant,
            StepKind::SetAside,
            5,
            face(5, 0.68, 0.0, 0.44, 0.32),
        );
        assert_eq!((r.status, r.pulled), (AckStatus::Done, Some(1)));
        let r = step(
            &mut plant,
            StepKind::SetAside,
            6,
            face(6, 0.15, 0.3, 0.8, 0.3),
        );
        assert_eq!((r.status, r.pulled), (AckStatus::Done, Some(2)));
        let mut unchecked = Plant::new(Some(rack()), Motion::instant());
        unchecked.begin(1, 1);
        unchecked.shot(&order, 0);
        let r = step(&mut unchecked, StepKind::SetAside, 4, merged);
        assert_eq!((r.status, r.pulled), (AckStatus::Done, Some(0)));
    }
}
