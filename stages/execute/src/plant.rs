//! The plant node: the rack and its robot. Robot commands in, replies out when the motion
//! ends, and the rack's own log of every step (`rack_step`: what moved, where every box is
//! now). It also shoots the camera's views ([`Plant::shot`]) and knows which attempt of which
//! order may move boxes, so a plan of a given-up attempt or of an old frame is never carried
//! out. With no rack (frames from a folder or a recording) it is a dry run: every command is
//! accepted and nothing moves.

use std::time::Duration;

use stackpick_capture::SimRack;
use stackpick_schemas::events::{AckStatus, Body, BoxState, Order, StageId};
use stackpick_schemas::msg::{RobotCommand, RobotReply, Shot, View};
use stackpick_stage::{Ctx, Stage, StageError};

use crate::Motion;

/// A step the plant took (or refused), with the rack after it.
#[derive(Debug, Clone)]
pub struct PlantStep {
    pub reply: RobotReply,
    /// Every box on the shelf after the step (None for a dry run).
    pub boxes: Option<Vec<BoxState>>,
}

/// The plant stage.
pub struct Plant {
    /// The simulated rack, or None for a dry run.
    pub rack: Option<SimRack>,
    pub motion: Motion,
    /// The (order, attempt) that may move boxes now.
    current: Option<(u64, u32)>,
    latest_frame: u64,
    /// Boxes pulled out, in order.
    pulled: Vec<u32>,
}

impl Plant {
    pub fn new(rack: Option<SimRack>, motion: Motion) -> Self {
        Self {
            rack,
            motion,
            current: None,
            latest_frame: 0,
            pulled: vec![],
        }
    }

    /// Attempt `attempt` of order `order` is the one under way (earlier ones are given up).
    pub fn begin(&mut self, order: u64, attempt: u32) {
        self.current = Some((order, attempt));
    }

    /// What the camera is to see for frame `frame` of `order`: the rack's boxes as they are
    /// now (with no rack, the source's frame `frame`).
    pub fn shot(&mut self, order: &Order, frame: u64) -> Shot {
        self.latest_frame = frame;
        Shot {
            order: order.clone(),
            frame,
            view: self.rack.as_ref().map(|r| View {
                shelf: r.truth().shelf,
                boxes: r.current_boxes(),
            }),
        }
    }

    /// Boxes pulled out (picked or set aside), in order.
    pub fn pulled(&self) -> &[u32] {
        &self.pulled
    }

    /// Where every box is (None for a dry run).
    pub fn boxes(&self) -> Option<Vec<BoxState>> {
        self.rack.as_ref().map(SimRack::box_states)
    }
}

impl Stage for Plant {
    type In = RobotCommand;
    type Out = PlantStep;
    const ID: StageId = StageId::Plant;

    fn process(&mut self, ctx: &mut Ctx<'_>, c: &RobotCommand) -> Result<PlantStep, StageError> {
        let mut reply = RobotReply {
            command: *c,
            status: AckStatus::Done,
            moved: vec![],
            latest_frame: self.latest_frame,
        };
        if self.current != Some((ctx.order, ctx.attempt)) {
            // An attempt given up after a crash (or an order not under way): never carried out.
            reply.status = AckStatus::GivenUp;
        } else if c.frame < self.latest_frame {
            reply.status = AckStatus::Stale;
        } else if let Some(rack) = self.rack.as_mut() {
            match rack.remove(c.box_id) {
                Some(o) => reply.moved = o.moved,
                None => reply.status = AckStatus::NoSuchBox,
            }
        }
        if reply.status == AckStatus::Done {
            self.pulled.push(c.box_id);
            tracing::debug!(
                target: "stackpick::robot",
                order = ctx.order,
                attempt = ctx.attempt,
                box_id = c.box_id,
                "motion started"
            );
        }
        Ok(PlantStep {
            reply,
            boxes: self.boxes(),
        })
    }

    fn events(&self, s: &PlantStep) -> Vec<Body> {
        let r = &s.reply;
        vec![Body::RackStep {
            kind: r.command.kind,
            box_id: r.command.box_id,
            moved: r.moved.clone(),
            accepted: r.status == AckStatus::Done,
            status: Some(r.status),
            boxes: s.boxes.clone(),
        }]
    }

    /// A step the rack carried out is answered when the robot's motion ends.
    fn due_after(&self, s: &PlantStep) -> Duration {
        if s.reply.status == AckStatus::Done {
            self.motion.duration(s.reply.command.kind)
        } else {
            Duration::ZERO
        }
    }
}
