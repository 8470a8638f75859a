//! The in-process transport: crossbeam channels between threads. A topic is a list of bounded
//! queues, one per subscriber; a message is sent as one `Arc` to each (no copy), and every
//! subscriber's node is woken. A full queue makes the sender wait (back-pressure); one that
//! stays full for [`SEND_TIMEOUT`] is an error, as is sending into a stopped graph.

use std::any::Any;
use std::collections::HashMap;
use std::marker::PhantomData;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{Result, anyhow, bail};
use crossbeam_channel::{Receiver, SendTimeoutError, Sender, bounded};
use stackpick_schemas::msg::MsgHeader;

use super::Topic;
use super::transport::{Publisher, Received, Subscriber, Transport};
use super::wire::Wire;

/// Messages a subscriber's queue holds (as iceoryx2's subscriber buffer).
pub const QUEUE: usize = 16;
/// Longest a sender waits on a full queue.
pub const SEND_TIMEOUT: Duration = Duration::from_secs(30);

type Body = Arc<dyn Any + Send + Sync>;
/// A subscriber's queue: its node's key and the sending end.
type Queue = (usize, Sender<(MsgHeader, Body)>);

#[derive(Default)]
struct Registry {
    subs: HashMap<Topic, Vec<Queue>>,
    bells: HashMap<usize, Sender<()>>,
    next: usize,
}

/// The graph's channels; every thread's [`InProc`] handle comes from here.
#[derive(Clone, Default)]
pub struct Hub {
    reg: Arc<Mutex<Registry>>,
    stop: Arc<AtomicBool>,
}

impl Hub {
    /// A handle for a new node, and the flag that stops it alone.
    pub fn node(&self) -> (InProc, Arc<AtomicBool>) {
        let (tx, rx) = bounded(1);
        let mut reg = self.reg.lock().expect("hub registry");
        let me = reg.next;
        reg.next += 1;
        reg.bells.insert(me, tx);
        let stop = Arc::new(AtomicBool::new(false));
        (
            InProc {
                hub: self.clone(),
                me,
                bell: rx,
                stop: stop.clone(),
            },
            stop,
        )
    }

    /// Stops every node.
    pub fn stop_all(&self) {
        self.stop.store(true, Ordering::SeqCst);
        let reg = self.reg.lock().expect("hub registry");
        for b in reg.bells.values() {
            let _ = b.try_send(());
        }
    }
}

/// One node's handle on the in-process transport.
pub struct InProc {
    hub: Hub,
    me: usize,
    bell: Receiver<()>,
    stop: Arc<AtomicBool>,
}

impl Drop for InProc {
    fn drop(&mut self) {
        if let Ok(mut reg) = self.hub.reg.lock() {
            reg.bells.remove(&self.me);
            for subs in reg.subs.values_mut() {
                subs.retain(|(n, _)| *n != self.me);
            }
        }
    }
}

pub struct InPub<M> {
    hub: Hub,
    _m: PhantomData<fn(M)>,
}

pub struct InSub<M> {
    rx: Receiver<(MsgHeader, Body)>,
    _m: PhantomData<fn() -> M>,
}

impl<M: Wire> Publisher<M> for InPub<M> {
    fn send(&self, h: MsgHeader, m: Arc<M>) -> Result<()> {
        let subs = {
            let reg = self
                .hub
                .reg
                .lock()
                .map_err(|_| anyhow!("hub registry poisoned"))?;
            reg.subs.get(&M::TOPIC).cloned().unwrap_or_default()
        };
        for (node, tx) in subs {
            let body: Body = m.clone();
            match tx.send_timeout((h, body), SEND_TIMEOUT) {
                Ok(()) => {}
                // The subscriber's node is gone (a crashed stage): nothing is waiting for it.
                Err(SendTimeoutError::Disconnected(_)) => continue,
                Err(SendTimeoutError::Timeout(_)) => bail!(
                    "a subscriber of {} did not take a message for {} s (its queue of {QUEUE} \
                     stayed full)",
                    M::TOPIC.name(),
                    SEND_TIMEOUT.as_secs()
                ),
            }
            let reg = self
                .hub
                .reg
                .lock()
                .map_err(|_| anyhow!("hub registry poisoned"))?;
            if let Some(b) = reg.bells.get(&node) {
                let _ = b.try_send(());
            }
        }
        Ok(())
    }
}

impl<M: Wire> Subscriber<M> for InSub<M> {
    fn try_recv(&self) -> Result<Option<Received<M>>> {
        match self.rx.try_recv() {
            Ok((h, body)) => {
                let m = body
                    .downcast::<M>()
                    .map_err(|_| anyhow!("{}: a message of another type", M::TOPIC.name()))?;
                Ok(Some((h, Ok(m))))
            }
            Err(_) => Ok(None),
        }
    }
}

impl Transport for InProc {
    type Pub<M: Wire> = InPub<M>;
    type Sub<M: Wire> = InSub<M>;

    fn publisher<M: Wire>(&self) -> Result<InPub<M>> {
        Ok(InPub {
            hub: self.hub.clone(),
            _m: PhantomData,
        })
    }

    fn subscriber<M: Wire>(&self) -> Result<InSub<M>> {
        let (tx, rx) = bounded(QUEUE);
        let mut reg = self
            .hub
            .reg
            .lock()
            .map_err(|_| anyhow!("hub registry poisoned"))?;
        reg.subs.entry(M::TOPIC).or_default().push((self.me, tx));
        Ok(InSub {
            rx,
            _m: PhantomData,
        })
    }

    fn wait(&self, max: Duration) -> bool {
        let stopped = || self.stop.load(Ordering::SeqCst) || self.hub.stop.load(Ordering::SeqCst);
        if stopped() {
            return false;
        }
        let _ = self.bell.recv_timeout(max);
        !stopped()
    }

    fn name(&self) -> &'static str {
        "crossbeam"
    }
}
