//! The [`Stage`] trait: one node of the dataflow graph, written once, run over any transport.
//!
//! A stage takes one typed input and makes one typed output (or fails for that order), and
//! names the events that record what it did. It never learns how messages reach it: the
//! pipeline's drive loop receives its input, calls [`Stage::process`], logs [`Stage::events`]
//! and publishes the output, over iceoryx2 between processes or crossbeam between threads.
//! A stage that must talk to the rack mid-step (execute) does so through [`Ctx::robot`]; the
//! twin, which stands between execute and the plant, through [`Ctx::plant`].

use std::time::Duration;

use stackpick_schemas::events::{Body, StageId};
use stackpick_schemas::msg::{PlantReply, PlantRequest, RobotReply, StepRequest};

/// A stage failed for one order: the order stops there (an `order_failed` event), the rest of
/// the run goes on.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{message}")]
pub struct StageError {
    pub message: String,
}

impl StageError {
    pub fn new(message: impl Into<String>) -> Self {
        Self {
            message: message.into(),
        }
    }
}

/// The robot as execute sees it: a step out, its reply back (when the motion ends and the
/// twin has checked it).
pub trait RobotLink {
    fn act(&mut self, request: StepRequest) -> Result<RobotReply, StageError>;
}

/// The plant as the twin sees it: a command (or a look) out, the plant's answer back.
pub trait PlantLink {
    fn send(&mut self, request: PlantRequest) -> Result<PlantReply, StageError>;
}

/// What the drive loop tells a stage about the input at hand.
pub struct Ctx<'a> {
    pub order: u64,
    pub attempt: u32,
    /// The robot, for the stages that move boxes (None elsewhere).
    pub robot: Option<&'a mut dyn RobotLink>,
    /// The plant, for the twin that stands between execute and the rack (None elsewhere).
    pub plant: Option<&'a mut dyn PlantLink>,
}

/// One node of the graph.
pub trait Stage: Send + 'static {
    type In: Send + Sync + 'static;
    type Out: Send + Sync + 'static;
    /// Its name in the graph and the log.
    const ID: StageId;

    /// Makes the output of one input.
    fn process(&mut self, ctx: &mut Ctx<'_>, input: &Self::In) -> Result<Self::Out, StageError>;

    /// The events that record an output, in order (the first names the input's event as its
    /// parent, each later one the one before).
    fn events(&self, out: &Self::Out) -> Vec<Body>;

    /// How long after it is made the output is due (a robot's motion); zero for decisions.
    fn due_after(&self, _out: &Self::Out) -> Duration {
        Duration::ZERO
    }
}
