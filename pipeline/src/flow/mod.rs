//! The dataflow core: one graph of [`Stage`](stackpick_stage::Stage) nodes, one drive loop
//! ([`node`]), one supervisor ([`supervisor`]), over either transport ([`transport`]:
//! iceoryx2 between processes, crossbeam between threads). The log is the source of truth:
//! [`state::RunState`] folds it into the rack and the orders at any point.
//!
//! The graph. Every edge is a topic that carries one message type ([`wire::Wire::TOPIC`]); a
//! node's input and output topics follow from its stage's `In` and `Out` types:
//!
//! ```text
//!  supervisor ─shots─► capture ─frames─► segment ─faces─► complement ─complement─► classify
//!      ▲   (plant: the rack)                                                          │
//!      │                                                                          verdicts
//!      │                                                                              ▼
//!      └─ plant ◄─plant/cmd─ twin ◄─robot/cmd── execute ◄──────── plans ─────────  plan
//!           └──plant/ack──►  twin ──robot/ack──► execute
//!   (execute's link to the robot: a step out, its reply back once the twin has checked it;
//!    the twin's link to the plant: a look or a command out, the plant's answer back)
//!  every node ─events─► supervisor (records; frames and complement are recorded too)
//! ```

pub mod build;
pub mod inproc;
pub mod iox;
pub mod node;
pub mod nodes;
pub mod state;
pub mod supervisor;
pub mod transport;
pub mod wire;

use stackpick_schemas::events::StageId;

/// The topics (edges) of the graph.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Topic {
    Shots,
    Frames,
    Faces,
    Complement,
    Verdicts,
    Plans,
    RobotCmd,
    RobotAck,
    PlantCmd,
    PlantAck,
    /// What execute did (events carry it to the supervisor; nothing subscribes).
    Done,
    Events,
}

impl Topic {
    /// The iceoryx2 service name.
    pub fn name(self) -> &'static str {
        match self {
            Topic::Shots => "shots",
            Topic::Frames => "frames",
            Topic::Faces => "faces",
            Topic::Complement => "complement",
            Topic::Verdicts => "verdicts",
            Topic::Plans => "plans",
            Topic::RobotCmd => "robot/cmd",
            Topic::RobotAck => "robot/ack",
            Topic::PlantCmd => "plant/cmd",
            Topic::PlantAck => "plant/ack",
            Topic::Done => "done",
            Topic::Events => "events",
        }
    }
}

/// One node of the graph: its stage, the topic it reads and the one it writes, and whether
/// the supervisor restarts it when it dies (the plant runs inside the supervisor: it holds the
/// rack's ground truth, which no crash may lose).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NodeDecl {
    pub id: StageId,
    pub input: Topic,
    pub output: Topic,
    /// Started as a process / thread of its own (and restarted on a crash).
    pub supervised: bool,
}

/// The graph declaration. Adding a stage: implement `Stage`, give its output type a topic in
/// [`wire`], add a line here and a line in [`build::node`].
pub const GRAPH: [NodeDecl; 8] = [
    NodeDecl {
        id: StageId::Capture,
        input: Topic::Shots,
        output: Topic::Frames,
        supervised: true,
    },
    NodeDecl {
        id: StageId::Segment,
        input: Topic::Frames,
        output: Topic::Faces,
        supervised: true,
    },
    NodeDecl {
        id: StageId::Complement,
        input: Topic::Faces,
        output: Topic::Complement,
        supervised: true,
    },
    NodeDecl {
        id: StageId::Classify,
        input: Topic::Complement,
        output: Topic::Verdicts,
        supervised: true,
    },
    NodeDecl {
        id: StageId::Plan,
        input: Topic::Verdicts,
        output: Topic::Plans,
        supervised: true,
    },
    NodeDecl {
        id: StageId::Execute,
        input: Topic::Plans,
        output: Topic::Done,
        supervised: true,
    },
    NodeDecl {
        id: StageId::Twin,
        input: Topic::RobotCmd,
        output: Topic::RobotAck,
        supervised: true,
    },
    NodeDecl {
        id: StageId::Plant,
        input: Topic::PlantCmd,
        output: Topic::PlantAck,
        supervised: false,
    },
];

/// The nodes the supervisor starts, in pipeline order.
pub fn supervised() -> impl Iterator<Item = StageId> {
    GRAPH.iter().filter(|n| n.supervised).map(|n| n.id)
}
