//! The iceoryx2 transport: one process per node, each topic a publish-subscribe service of
//! byte slices in shared memory under the run's prefix, with a [`MsgHeader`] user header and
//! the body as [`super::wire`] encodes it. Services never overflow silently: a subscriber's
//! full buffer makes the publisher wait (back-pressure), and one that stays full for
//! [`SEND_TIMEOUT`] fails the send. A process sleeps on its own wake-up event service
//! (`wake/<node>`), notified after every message sent.

use std::marker::PhantomData;
use std::rc::Rc;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result, anyhow};
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use stackpick_schemas::events::StageId;
use stackpick_schemas::msg::MsgHeader;

use super::Topic;
use super::transport::{Publisher, Received, Subscriber, Transport};
use super::wire::Wire;

pub type Svc = ipc::Service;

/// Longest a publisher waits on a subscriber's full buffer.
pub const SEND_TIMEOUT: Duration = Duration::from_secs(30);
/// Samples a subscriber holds.
const BUFFER: usize = 16;

/// A node under the run's prefix.
pub fn node(prefix: &str) -> Result<Node<Svc>> {
    // iceoryx2 warns that it found no config file: it is not meant to (the defaults, and the
    // prefix, are set here).
    set_log_level(LogLevel::Error);
    NodeBuilder::new()
        .config(&config(prefix)?)
        .create::<Svc>()
        .map_err(|e| anyhow!("creating the iceoryx2 node: {e:?}"))
}

fn config(prefix: &str) -> Result<Config> {
    let mut config = Config::default();
    config.global.prefix = FileName::new(prefix.as_bytes())
        .map_err(|e| anyhow!("iceoryx2 prefix {prefix:?}: {e:?}"))?;
    Ok(config)
}

/// Frees what processes of the run that died (killed, crashed) left behind in shared memory,
/// so their full buffers hold no publisher up.
pub fn clean_up_dead(prefix: &str) -> Result<()> {
    let config = config(prefix)?;
    Node::<Svc>::list(&config, |state| {
        if let NodeState::Dead(view) = state
            && let Err(e) = view.blocking_remove_stale_resources(Duration::from_secs(1))
        {
            tracing::warn!("removing a dead iceoryx2 node's resources: {e:?}");
        }
        CallbackProgression::Continue
    })
    .map_err(|e| anyhow!("listing the run's iceoryx2 nodes: {e:?}"))
}

fn name(s: &str) -> Result<ServiceName> {
    s.try_into()
        .map_err(|e| anyhow!("service name {s:?}: {e:?}"))
}

/// Opens (or, first, creates) a byte-slice service with a user header.
pub fn slices<H: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<Svc>,
    service: &str,
    publishers: usize,
) -> Result<PortFactory<Svc, [u8], H>> {
    node.service_builder(&name(service)?)
        .publish_subscribe::<[u8]>()
        .user_header::<H>()
        .enable_safe_overflow(false)
        .max_publishers(publishers)
        .max_subscribers(4)
        .subscriber_max_buffer_size(BUFFER)
        .history_size(0)
        .open_or_create()
        .map_err(|e| anyhow!("service {service}: {e:?}"))
}

/// Every process of a run, for its wake-up service.
fn processes() -> impl Iterator<Item = StageId> {
    std::iter::once(StageId::Pipeline).chain(super::supervised())
}

/// Wakes processes when there is something for them: one iceoryx2 event service per process
/// (`wake/<name>`; subscribers cannot block on data), notified after every message sent, so
/// an idle pipeline sleeps instead of polling.
pub struct Wake {
    me: iceoryx2::port::listener::Listener<Svc>,
    others: Vec<iceoryx2::port::notifier::Notifier<Svc>>,
    /// A stop was asked for. iceoryx2 reports a signal once (it fetches it), so a node asked
    /// to stop deep inside a step (waiting for the robot) must remember it.
    stopping: std::cell::Cell<bool>,
}

impl Wake {
    /// The wake-up ports of process `me`.
    pub fn new(node: &Node<Svc>, me: StageId) -> Result<Self> {
        let mut listener = None;
        let mut others = Vec::new();
        for p in processes() {
            let service = format!("wake/{p}");
            let f = node
                .service_builder(&name(&service)?)
                .event()
                .max_notifiers(64)
                .max_listeners(8)
                .open_or_create()
                .map_err(|e| anyhow!("service {service}: {e:?}"))?;
            if p == me {
                listener = Some(
                    f.listener_builder()
                        .create()
                        .map_err(|e| anyhow!("listening on {service}: {e:?}"))?,
                );
            } else {
                others.push(
                    f.notifier_builder()
                        .create()
                        .map_err(|e| anyhow!("notifying on {service}: {e:?}"))?,
                );
            }
        }
        Ok(Self {
            me: listener.with_context(|| format!("{me} is not a process of the pipeline"))?,
            others,
            stopping: std::cell::Cell::new(false),
        })
    }

    /// Tells every other process to look at its inputs (a process that is gone is skipped).
    pub fn notify(&self) {
        for n in &self.others {
            let _ = n.notify();
        }
    }

    /// Sleeps until notified or `max` passed; false once SIGINT / SIGTERM arrived.
    pub fn wait(&self, node: &Node<Svc>, max: Duration) -> bool {
        if self.stopping.get() {
            return false;
        }
        let _ = self.me.timed_wait(|_| {}, max);
        if node.wait(Duration::ZERO).is_err() {
            self.stopping.set(true);
        }
        !self.stopping.get()
    }
}

/// One process's handle on the iceoryx2 transport.
pub struct Iox {
    node: Node<Svc>,
    wake: Rc<Wake>,
}

impl Iox {
    /// Process `me` of the run under `prefix`.
    pub fn open(prefix: &str, me: StageId) -> Result<Self> {
        let node = node(prefix)?;
        let wake = Rc::new(Wake::new(&node, me)?);
        Ok(Self { node, wake })
    }

    fn factory<M: Wire>(&self) -> Result<PortFactory<Svc, [u8], MsgHeader>> {
        let publishers = if M::TOPIC == Topic::Events { 32 } else { 8 };
        slices::<MsgHeader>(&self.node, M::TOPIC.name(), publishers)
    }
}

pub struct IoxPub<M> {
    port: iceoryx2::port::publisher::Publisher<Svc, [u8], MsgHeader>,
    wake: Rc<Wake>,
    _m: PhantomData<fn(M)>,
}

pub struct IoxSub<M> {
    port: iceoryx2::port::subscriber::Subscriber<Svc, [u8], MsgHeader>,
    _m: PhantomData<fn() -> M>,
}

fn give_up_after_timeout(info: &BackpressureInfo) -> BackpressureAction {
    if info.elapsed_time > SEND_TIMEOUT {
        BackpressureAction::DiscardDataAndFail
    } else {
        std::thread::sleep(Duration::from_micros(200));
        BackpressureAction::Retry
    }
}

impl<M: Wire> Publisher<M> for IoxPub<M> {
    fn send(&self, mut h: MsgHeader, m: Arc<M>) -> Result<()> {
        let topic = M::TOPIC.name();
        let (meta, bulk) = m.encode()?;
        let n = meta.len() + bulk.iter().map(|b| b.len()).sum::<usize>();
        h.meta_len = u32::try_from(meta.len())
            .with_context(|| format!("{topic}: {} bytes of fields", meta.len()))?;
        let mut s = self
            .port
            .loan_slice(n)
            .map_err(|e| anyhow!("{topic}: loaning {n} bytes: {e:?}"))?;
        *s.user_header_mut() = h;
        let out = s.payload_mut();
        let mut at = 0;
        for part in std::iter::once(meta.as_slice()).chain(bulk) {
            out[at..at + part.len()].copy_from_slice(part);
            at += part.len();
        }
        s.send()
            .map_err(|e| anyhow!("{topic}: sending (a subscriber's buffer stayed full?): {e:?}"))?;
        self.wake.notify();
        Ok(())
    }
}

impl<M: Wire> Subscriber<M> for IoxSub<M> {
    fn try_recv(&self) -> Result<Option<Received<M>>> {
        let Some(s) = self
            .port
            .receive()
            .map_err(|e| anyhow!("{}: receiving: {e:?}", M::TOPIC.name()))?
        else {
            return Ok(None);
        };
        let h = *s.user_header();
        let bytes = s.payload();
        let k = (h.meta_len as usize).min(bytes.len());
        Ok(Some((h, M::decode(&bytes[..k], &bytes[k..]).map(Arc::new))))
    }
}

impl Transport for Iox {
    type Pub<M: Wire> = IoxPub<M>;
    type Sub<M: Wire> = IoxSub<M>;

    fn publisher<M: Wire>(&self) -> Result<IoxPub<M>> {
        let port = self
            .factory::<M>()?
            .publisher_builder()
            .initial_max_slice_len(M::TYPICAL_LEN)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .set_backpressure_handler(give_up_after_timeout)
            .create()
            .map_err(|e| anyhow!("publishing on {}: {e:?}", M::TOPIC.name()))?;
        Ok(IoxPub {
            port,
            wake: self.wake.clone(),
            _m: PhantomData,
        })
    }

    fn subscriber<M: Wire>(&self) -> Result<IoxSub<M>> {
        let port = self
            .factory::<M>()?
            .subscriber_builder()
            .create()
            .map_err(|e| anyhow!("subscribing to {}: {e:?}", M::TOPIC.name()))?;
        Ok(IoxSub {
            port,
            _m: PhantomData,
        })
    }

    fn wait(&self, max: Duration) -> bool {
        self.wake.wait(&self.node, max)
    }

    fn name(&self) -> &'static str {
        "iceoryx2"
    }
}
