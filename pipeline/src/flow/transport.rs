//! The transport abstraction: typed publishers and subscribers of the graph's topics, and a
//! wait that wakes a node when something was sent to it. Two implementations:
//! [`super::iox::Iox`] (iceoryx2 shared memory between processes, bodies encoded by
//! [`super::wire`]) and [`super::inproc::InProc`] (crossbeam between threads, bodies as
//! `Arc`ed values). Stages never see either.

use std::sync::Arc;
use std::time::Duration;

use anyhow::Result;
use stackpick_schemas::msg::{MSG_SCHEMA_VERSION, MsgHeader};

use super::wire::Wire;

/// Sends messages of one type.
pub trait Publisher<M: Wire> {
    /// Sends `m` to every subscriber (waiting while one's queue is full; an error once one
    /// stays full too long or the transport is gone).
    fn send(&self, h: MsgHeader, m: Arc<M>) -> Result<()>;
}

/// A message received: its header, and its body or why the body could not be read.
pub type Received<M> = (MsgHeader, Result<Arc<M>, super::wire::WireError>);

/// Receives messages of one type.
pub trait Subscriber<M: Wire> {
    /// The next message, if one is waiting (an unreadable body is handed over as its error,
    /// so the order it belongs to fails by name and the node goes on).
    fn try_recv(&self) -> Result<Option<Received<M>>>;
}

/// One node's handle on a transport.
pub trait Transport {
    type Pub<M: Wire>: Publisher<M>;
    type Sub<M: Wire>: Subscriber<M>;
    fn publisher<M: Wire>(&self) -> Result<Self::Pub<M>>;
    fn subscriber<M: Wire>(&self) -> Result<Self::Sub<M>>;
    /// Sleeps until something was sent to this node or `max` passed; false once the node is
    /// asked to stop (SIGINT / SIGTERM for a process, the supervisor for a thread).
    fn wait(&self, max: Duration) -> bool;
    /// The transport's name (`iceoryx2`, `crossbeam`).
    fn name(&self) -> &'static str;
}

/// The header of a message of `order`'s attempt `attempt`, recorded by event `seq`.
pub fn header(order: u64, attempt: u32, seq: u64, stamp_ns: u64, parent: u64) -> MsgHeader {
    let mut parents = [0; stackpick_schemas::msg::MAX_PARENTS];
    parents[0] = parent;
    MsgHeader {
        schema_version: MSG_SCHEMA_VERSION,
        attempt,
        seq,
        stamp_ns,
        order,
        n_parents: u32::from(parent != 0),
        meta_len: 0,
        parents,
    }
}
