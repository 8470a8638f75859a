//! The one drive loop: a [`Node`] receives its stage's input, calls
//! [`Stage::process`](stackpick_stage::Stage::process), records the stage's events and sends
//! its output, the same under both transports. The event clock is here too.

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Result, anyhow};
use stackpick_execute::plant::PlantStep;
use stackpick_schemas::events::{Body, EVENT_SCHEMA_VERSION, Event, Meta, StageId};
use stackpick_schemas::msg::{MsgHeader, PlantRequest, RobotReply, StepRequest};
use stackpick_stage::{Ctx, PlantLink, RobotLink, Stage, StageError};
use stackpick_watch::stage::Checked;

use super::transport::{Publisher, Subscriber, Transport, header};
use super::wire::Wire;

/// Longest a node sleeps without a wake-up (it then looks at its inputs anyway).
pub const IDLE: Duration = Duration::from_millis(20);

/// Nanoseconds since the UNIX epoch.
pub fn unix_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// Event sequence numbers and stamps of one node: stamps from the run's epoch, sequence
/// numbers the stamp with the node's index in its low bits (unique across nodes, processes
/// and threads, and in causal order: an event is stamped before what it caused is sent).
pub struct Clock {
    epoch_ns: u64,
    index: u64,
    last: u64,
}

impl Clock {
    pub fn new(epoch_ns: u64, id: StageId) -> Self {
        let index = StageId::ALL.iter().position(|s| *s == id).unwrap_or(0) as u64;
        Self {
            epoch_ns,
            index,
            last: 0,
        }
    }

    /// A new (sequence number, stamp).
    pub fn tick(&mut self) -> (u64, u64) {
        let stamp = unix_ns().saturating_sub(self.epoch_ns);
        let mut seq = (stamp << 4) | self.index;
        if seq <= self.last {
            seq = self.last + 16;
        }
        self.last = seq;
        (seq, stamp)
    }

    /// An event of `stage` for attempt `attempt` of `order`, derived from event `parent`.
    pub fn event(
        &mut self,
        stage: StageId,
        (order, attempt): (u64, u32),
        parent: u64,
        body: Body,
    ) -> Event {
        let (seq, stamp_ns) = self.tick();
        Event {
            meta: Meta {
                schema_version: EVENT_SCHEMA_VERSION,
                seq,
                stamp_ns,
                order,
                attempt,
                parents: if parent == 0 { vec![] } else { vec![parent] },
                stage,
            },
            body,
        }
    }
}

/// The fault injection of a test run: the node crashes when its input for `order` (first
/// attempt) arrives, before it does anything with it — a deterministic point, so nothing of
/// that attempt was sent on.
#[derive(Debug)]
pub struct Crash {
    pub order: u64,
}

impl std::fmt::Display for Crash {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "crashed on purpose at order {} (fault injection)",
            self.order
        )
    }
}

impl std::error::Error for Crash {}

/// A request whose answer comes back on another topic, and how the answer is recognised.
pub trait Answered: Wire {
    type Answer: Wire;
    /// `a` answers this request.
    fn answered_by(&self, a: &Self::Answer) -> bool;
}

impl Answered for StepRequest {
    type Answer = Checked;
    fn answered_by(&self, a: &Checked) -> bool {
        a.reply.command == self.command
    }
}

impl Answered for PlantRequest {
    type Answer = PlantStep;
    fn answered_by(&self, a: &PlantStep) -> bool {
        a.reply.command == self.command && a.look == self.look
    }
}

/// A node's link to the node that answers its requests (execute's to the twin, the twin's to
/// the plant), over the transport.
pub struct Link<T: Transport, R: Answered> {
    cmd: T::Pub<R>,
    ack: T::Sub<R::Answer>,
    /// Longest wait for a reply (the longest motion and then some).
    timeout: Duration,
}

impl<T: Transport, R: Answered> Link<T, R> {
    pub fn new(bus: &T, timeout: Duration) -> Result<Self> {
        Ok(Self {
            cmd: bus.publisher()?,
            ack: bus.subscriber()?,
            timeout,
        })
    }
}

/// The link bound to the order at hand.
struct Bound<'a, T: Transport, R: Answered> {
    link: &'a Link<T, R>,
    bus: &'a T,
    h: MsgHeader,
}

impl<T: Transport, R: Answered> Bound<'_, T, R> {
    fn ask(&mut self, request: R, what: &str) -> Result<Arc<R::Answer>, StageError> {
        let h = self.h;
        let request = Arc::new(request);
        self.link
            .cmd
            .send(h, request.clone())
            .map_err(|e| StageError::new(format!("{e:#}")))?;
        let t = Instant::now();
        while t.elapsed() < self.link.timeout {
            if !self.bus.wait(IDLE) {
                return Err(StageError::new("robot: shutting down"));
            }
            while let Some((a, answer)) = self
                .link
                .ack
                .try_recv()
                .map_err(|e| StageError::new(format!("{e:#}")))?
            {
                let answer = answer.map_err(|e| StageError::new(e.to_string()))?;
                if a.order == h.order && a.attempt == h.attempt && request.answered_by(&answer) {
                    return Ok(answer);
                }
            }
        }
        Err(StageError::new(format!(
            "robot: no reply for {what} in {:.0} s",
            self.link.timeout.as_secs_f64()
        )))
    }
}

impl<T: Transport> RobotLink for Bound<'_, T, StepRequest> {
    fn act(&mut self, request: StepRequest) -> Result<RobotReply, StageError> {
        let what = format!("box {}", request.command.box_id);
        Ok(self.ask(request, &what)?.reply.clone())
    }
}

impl<T: Transport> PlantLink for Bound<'_, T, PlantRequest> {
    fn send(&mut self, request: PlantRequest) -> Result<PlantStep, StageError> {
        let what = format!("box {} from the plant", request.command.box_id);
        Ok(Arc::unwrap_or_clone(self.ask(request, &what)?))
    }
}

/// A node of the graph over transport `T`.
pub struct Node<S: Stage, T: Transport>
where
    S::In: Wire,
    S::Out: Wire,
{
    pub stage: S,
    input: T::Sub<S::In>,
    output: T::Pub<S::Out>,
    events: T::Pub<Event>,
    clock: Clock,
    /// Execute's link to the robot (through the twin).
    link: Option<Link<T, StepRequest>>,
    /// The twin's link to the plant.
    plant: Option<Link<T, PlantRequest>>,
    /// Outputs made but not yet due (a robot's motion under way), with their input's header.
    pending: VecDeque<(Instant, MsgHeader, S::Out)>,
    crash_at: Option<u64>,
}

/// A node with its stage type erased: what the drive loop runs.
pub trait Runnable<T: Transport> {
    /// Says the node is up (`stage_ready`).
    fn ready(&mut self) -> Result<()>;
    /// Handles one input, or sends an output that fell due; false when there was nothing.
    fn poll(&mut self, bus: &T) -> Result<bool>;
}

impl<S: Stage, T: Transport> Node<S, T>
where
    S::In: Wire,
    S::Out: Wire,
{
    pub fn new(
        stage: S,
        bus: &T,
        epoch_ns: u64,
        link: Option<Link<T, StepRequest>>,
    ) -> Result<Self> {
        Ok(Self {
            stage,
            input: bus.subscriber()?,
            output: bus.publisher()?,
            events: bus.publisher()?,
            clock: Clock::new(epoch_ns, S::ID),
            link,
            plant: None,
            pending: VecDeque::new(),
            crash_at: None,
        })
    }

    /// The node's link to the plant (the twin's).
    pub fn with_plant(mut self, plant: Link<T, PlantRequest>) -> Self {
        self.plant = Some(plant);
        self
    }

    /// Crash when the input of `order` arrives (fault injection for tests).
    pub fn crash_at(mut self, order: Option<u64>) -> Self {
        self.crash_at = order;
        self
    }

    /// When the next pending output falls due.
    pub fn next_due(&self) -> Option<Instant> {
        self.pending.iter().map(|p| p.0).min()
    }

    /// Sends every pending output now (a stop cut the motions short; what the rack did is
    /// still recorded).
    pub fn flush(&mut self) -> Result<()> {
        while let Some((_, h, out)) = self.pending.pop_front() {
            self.finish(h, out)?;
        }
        Ok(())
    }

    fn emit(&mut self, key: (u64, u32), parent: u64, body: Body) -> Result<u64> {
        let e = self.clock.event(S::ID, key, parent, body);
        let seq = e.meta.seq;
        let h = header(key.0, key.1, seq, e.meta.stamp_ns, parent);
        self.events.send(h, Arc::new(e))?;
        Ok(seq)
    }

    /// Records the output's events and sends it on.
    fn finish(&mut self, h: MsgHeader, out: S::Out) -> Result<()> {
        let key = (h.order, h.attempt);
        let mut parent = h.seq;
        for body in self.stage.events(&out) {
            parent = self.emit(key, parent, body)?;
        }
        let (_, stamp) = self.clock.tick();
        let oh = header(key.0, key.1, parent, stamp, h.seq);
        self.output.send(oh, Arc::new(out))
    }

    fn handle(&mut self, bus: &T, h: MsgHeader, input: &S::In) -> Result<()> {
        let key = (h.order, h.attempt);
        if self.crash_at == Some(h.order) && h.attempt == 1 {
            return Err(anyhow!(Crash { order: h.order }));
        }
        let mut bound = self.link.as_ref().map(|link| Bound { link, bus, h });
        let mut to_plant = self.plant.as_ref().map(|link| Bound { link, bus, h });
        let mut ctx = Ctx {
            order: h.order,
            attempt: h.attempt,
            robot: bound.as_mut().map(|b| b as &mut dyn RobotLink),
            plant: to_plant.as_mut().map(|b| b as &mut dyn PlantLink),
        };
        match self.stage.process(&mut ctx, input) {
            Ok(out) => {
                let due = self.stage.due_after(&out);
                if due.is_zero() {
                    self.finish(h, out)
                } else {
                    self.pending.push_back((Instant::now() + due, h, out));
                    Ok(())
                }
            }
            Err(e) => {
                let body = Body::OrderFailed {
                    stage: S::ID,
                    error: e.message,
                };
                self.emit(key, h.seq, body).map(|_| ())
            }
        }
    }
}

impl<S: Stage, T: Transport> Runnable<T> for Node<S, T>
where
    S::In: Wire,
    S::Out: Wire,
{
    fn ready(&mut self) -> Result<()> {
        let body = Body::StageReady {
            stage: S::ID,
            pid: std::process::id(),
        };
        self.emit((0, 0), 0, body).map(|_| ())
    }

    fn poll(&mut self, bus: &T) -> Result<bool> {
        let now = Instant::now();
        if let Some(k) = self.pending.iter().position(|p| p.0 <= now) {
            let (_, h, out) = self.pending.remove(k).expect("a pending output");
            self.finish(h, out)?;
            return Ok(true);
        }
        let Some((h, input)) = self.input.try_recv()? else {
            return Ok(false);
        };
        match input {
            Ok(input) => self.handle(bus, h, &input)?,
            Err(e) => {
                let body = Body::OrderFailed {
                    stage: S::ID,
                    error: e.to_string(),
                };
                self.emit((h.order, h.attempt), h.seq, body)?;
            }
        }
        Ok(true)
    }
}

/// The drive loop of a node of its own (a process or a thread): up, then every input as it
/// comes, until asked to stop.
pub fn drive<T: Transport>(node: &mut dyn Runnable<T>, bus: &T) -> Result<()> {
    node.ready()?;
    while bus.wait(IDLE) {
        while node.poll(bus)? {}
    }
    Ok(())
}
