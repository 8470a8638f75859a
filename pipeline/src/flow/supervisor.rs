//! The one supervisor, over either transport: it owns the plant (the rack's ground truth, so
//! no stage crash loses it) and the recorder, starts the nodes ([`Nodes`]: processes or
//! threads), sends each order's shots, restarts a node that died and retries its order (the
//! targets already picked left out), and records every event, frame and complement.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Result, anyhow, bail};
use stackpick_capture::SimRack;
use stackpick_capture::stage::Captured;
use stackpick_complement::stage::Complemented;
use stackpick_execute::plant::Plant;
use stackpick_schemas::Scene;
use stackpick_schemas::StepKind;
use stackpick_schemas::events::{Body, CameraSetup, Event, Order, StageId};
use stackpick_schemas::msg::Shot;

use super::build::{Setup, frame_source};
use super::node::{Clock, IDLE, Node, Runnable};
use super::transport::{Publisher, Subscriber, Transport, header};
use crate::live::record::{Recorder, Topic};

/// Attempts of one order before it is given up (a node that dies on every try of it).
pub const MAX_ATTEMPTS: u32 = 3;

/// The nodes the supervisor starts: processes or threads.
pub trait Nodes {
    /// Starts node `id`; with `crash`, it crashes when its input for that order arrives.
    fn start(&mut self, id: StageId, crash: Option<u64>) -> Result<()>;
    /// A node that has exited since last asked, and how.
    fn exited(&mut self) -> Option<(StageId, String)>;
    /// Stops node `id` and waits for it.
    fn stop(&mut self, id: StageId);
    /// Stops every node and waits for them.
    fn stop_all(&mut self);
}

/// SIGINT / SIGTERM arrived: stop cleanly.
#[derive(Debug)]
pub struct Interrupted;

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("interrupted by a signal")
    }
}

impl std::error::Error for Interrupted {}

/// The outcome of a run.
pub struct RunOutcome {
    pub recording: PathBuf,
    pub restarts: usize,
    /// Stopped by SIGINT / SIGTERM before every order was done.
    pub interrupted: bool,
    pub transport: &'static str,
    /// The rack at the end, from the plant itself (the ground truth, not the log).
    pub rack: Option<Vec<stackpick_schemas::events::BoxState>>,
    /// Boxes the plant pulled out, in order (the ground truth).
    pub pulled: Vec<u32>,
}

/// The `run_started` event of a run.
pub fn run_started(s: &Setup, scene: Option<&Scene>) -> Body {
    let c = &s.cfg;
    Body::RunStarted {
        shelf: s.shelf,
        friction: s.friction,
        segmenter: c.stages.segmenter.clone(),
        assessor: c.stages.assessor.clone(),
        members: c.stages.members.clone(),
        planner: c.stages.planner.clone(),
        noise_m: c.stages.noise_m,
        source: Some(frame_source(c)),
        scene: scene.cloned().map(Box::new),
        camera: scene.map(|_| CameraSetup {
            width: c.camera.width,
            height: c.camera.height,
            jitter_m: c.camera.jitter_m,
            jitter_rad: c.camera.jitter_rad,
            seed: c.rack.camera_seed,
            noise: c.camera.noise,
            exposure: c.camera.exposure,
        }),
        drag_share: crate::flow::build::drag_share_of(c.robot.pull_m_s),
        max_simulations: stackpick_plan::MinConfig::default().max_simulations,
        face_height_check_m: s.face_height_check_m,
    }
}

/// The supervisor of one run.
pub struct Supervisor<'a, T: Transport, N: Nodes> {
    bus: &'a T,
    nodes: N,
    plant: Node<Plant, T>,
    shots: T::Pub<Shot>,
    out: T::Pub<Event>,
    events: T::Sub<Event>,
    frames: T::Sub<Captured>,
    complements: T::Sub<Complemented>,
    /// The twin's replies to execute, for the frames it took.
    checks: T::Sub<stackpick_watch::stage::Checked>,
    clock: Clock,
    recorder: Recorder,
    ready: BTreeMap<StageId, bool>,
    restarts: usize,
    frames_source: bool,
    /// `[[disturb]]`: what people do to the rack between orders.
    disturbances: Vec<crate::live::config::DisturbConfig>,
    /// Fresh plans an order gets after a twin alarm.
    replans: u32,
}

impl<'a, T: Transport + 'static, N: Nodes> Supervisor<'a, T, N> {
    /// Opens the supervisor's ports (before any node starts) and the recording.
    pub fn new(bus: &'a T, nodes: N, s: &Setup, record: &Path) -> Result<Self> {
        let frames_source = s.cfg.rack.source != "sim";
        let scene = (!frames_source).then(|| s.cfg.scene()).transpose()?;
        let settings = s.cfg.rack_settings()?;
        let rack = scene
            .as_ref()
            .map(|sc| SimRack::with_settings(sc, s.camera(), s.cfg.rack.camera_seed, settings));
        let plant = Node::new(
            Plant::new(rack, s.cfg.robot.motion()).with_face_height_check(s.face_height_check_m),
            bus,
            s.epoch_ns,
            None,
        )?;
        let mut sup = Self {
            bus,
            nodes,
            plant,
            shots: bus.publisher()?,
            out: bus.publisher()?,
            events: bus.subscriber()?,
            frames: bus.subscriber()?,
            complements: bus.subscriber()?,
            checks: bus.subscriber()?,
            clock: Clock::new(s.epoch_ns, StageId::Pipeline),
            recorder: Recorder::for_run(record, s.cfg.record.rerun.as_deref())?,
            ready: BTreeMap::new(),
            restarts: 0,
            frames_source,
            disturbances: s.cfg.disturb.clone(),
            replans: s.cfg.twin.replans,
        };
        sup.emit(StageId::Pipeline, (0, 0), 0, run_started(s, scene.as_ref()))?;
        if let Some(boxes) = sup.plant.stage.boxes() {
            sup.emit(StageId::Plant, (0, 0), 0, Body::RackSettled { boxes })?;
        }
        Ok(sup)
    }

    fn emit(&mut self, stage: StageId, key: (u64, u32), parent: u64, body: Body) -> Result<u64> {
        let e = self.clock.event(stage, key, parent, body);
        let seq = e.meta.seq;
        let h = header(key.0, key.1, seq, e.meta.stamp_ns, parent);
        self.out.send(h, Arc::new(e))?;
        Ok(seq)
    }

    /// Serves the plant, records what arrived; returns the events.
    fn pump(&mut self) -> Result<Vec<Event>> {
        while self.plant.poll(self.bus)? {}
        let mut got = Vec::new();
        while let Some((_, e)) = self.events.try_recv()? {
            let e = e?;
            if let Body::StageReady { stage, .. } = &e.body {
                self.ready.insert(*stage, true);
            }
            self.recorder.event(&e)?;
            got.push(Arc::unwrap_or_clone(e));
        }
        while let Some((h, c)) = self.frames.try_recv()? {
            self.record_frame(&c?.frame, h.stamp_ns)?;
        }
        while let Some((h, c)) = self.checks.try_recv()? {
            for f in &c?.frames {
                self.record_frame(&f.frame, h.stamp_ns)?;
            }
        }
        while let Some((h, c)) = self.complements.try_recv()? {
            let c = c?;
            let seq = c.frame as u32;
            self.recorder
                .image(Topic::Complement, seq, h.stamp_ns, &c.image)?;
        }
        Ok(got)
    }

    /// Records a frame's image and, for a simulated one, its instance ids; an RGB-D camera's
    /// depth image.
    fn record_frame(&mut self, f: &stackpick_capture::Frame, stamp_ns: u64) -> Result<()> {
        let seq = f.seq as u32;
        self.recorder.image(Topic::Frame, seq, stamp_ns, &f.image)?;
        let (w, h) = (f.image.width(), f.image.height());
        if let Some(ids) = &f.instance_ids {
            self.recorder.ids(seq, stamp_ns, w, h, ids)?;
        }
        if let Some(mm) = &f.depth_mm {
            self.recorder.depth(seq, stamp_ns, w, h, mm)?;
        }
        Ok(())
    }

    /// Sleeps until something arrives, the plant's motion under way ends, or IDLE passed.
    fn wait(&mut self) -> Result<()> {
        let now = Instant::now();
        let max = self
            .plant
            .next_due()
            .map_or(IDLE, |d| d.saturating_duration_since(now).min(IDLE));
        if !self.bus.wait(max) {
            return Err(anyhow!(Interrupted));
        }
        Ok(())
    }

    /// Waits until every started node said it is up.
    fn wait_ready(&mut self) -> Result<()> {
        let t = Instant::now();
        while self.ready.values().any(|r| !r) {
            if let Some((stage, status)) = self.nodes.exited() {
                bail!(
                    "the {stage} stage exited ({status}) before it was ready; its error is above"
                );
            }
            if t.elapsed() > Duration::from_secs(120) {
                let late: Vec<&StageId> = self
                    .ready
                    .iter()
                    .filter(|(_, r)| !**r)
                    .map(|(s, _)| s)
                    .collect();
                bail!("stages not ready after 120 s: {late:?}");
            }
            self.wait()?;
            self.pump()?;
        }
        Ok(())
    }

    fn start(&mut self, id: StageId, crash: Option<u64>) -> Result<()> {
        self.ready.insert(id, false);
        self.nodes.start(id, crash)
    }

    /// Runs the orders one after the other (each sees the wall the last left).
    fn orders(&mut self, orders: &[Order], crash: Option<(StageId, u64)>) -> Result<()> {
        for id in super::supervised() {
            self.start(id, crash.filter(|c| c.0 == id).map(|c| c.1))?;
        }
        self.wait_ready()?;
        for (index, order) in (0u64..).zip(orders) {
            self.order(index, order)?;
            self.disturb(order.id)?;
        }
        Ok(())
    }

    /// What people do to the rack after order `after` (`[[disturb]]`), each logged by the
    /// plant with where every box is after it settled.
    fn disturb(&mut self, after: u64) -> Result<()> {
        let todo: Vec<(usize, crate::live::config::DisturbConfig)> = self
            .disturbances
            .iter()
            .cloned()
            .enumerate()
            .filter(|(_, d)| d.after_order == after)
            .collect();
        for (k, d) in todo {
            let dist = d.disturbance(k)?;
            let Some(rack) = self.plant.stage.rack.as_mut() else {
                continue;
            };
            rack.disturb(&dist)
                .map_err(|e| anyhow::anyhow!("[[disturb]] #{} after order {after}: {e}", k + 1))?;
            let what = match dist {
                stackpick_capture::Disturbance::Shift { dx, dy, dz, .. } => match dz {
                    0.0 => format!("shift [{dx}, {dy}]"),
                    _ => format!("shift [{dx}, {dy}, {dz}]"),
                },
                stackpick_capture::Disturbance::Remove { .. } => "remove".into(),
                stackpick_capture::Disturbance::Add(_) => "add".into(),
            };
            let body = Body::RackDisturbed {
                after_order: after,
                box_id: d.box_id,
                what,
                boxes: rack.box_states(),
            };
            self.emit(StageId::Plant, (0, 0), 0, body)?;
        }
        Ok(())
    }

    /// One order, retried after a node died mid-way.
    fn order(&mut self, index: u64, order: &Order) -> Result<()> {
        let (mut attempt, mut remaining, mut picked) = (1u32, order.clone(), Vec::<u32>::new());
        let mut replans = 0u32;
        let received = Body::OrderReceived {
            order: order.clone(),
        };
        let mut parent = self.emit(StageId::Orders, (order.id, attempt), 0, received)?;
        'attempts: loop {
            self.plant.stage.begin(order.id, attempt);
            // A new frame of the simulated rack, or the order's own frame of a folder or
            // recording (the same one again on a retry).
            let frame = if self.frames_source {
                index
            } else {
                self.plant.stage.take_frame()
            };
            let shot = self.plant.stage.shot(&remaining, frame);
            let (_, stamp) = self.clock.tick();
            self.shots.send(
                header(order.id, attempt, parent, stamp, parent),
                Arc::new(shot),
            )?;
            let mut progress = Instant::now();
            let mut alarmed = None;
            loop {
                self.wait()?;
                let mut replan = None;
                for e in self.pump()? {
                    if (e.meta.order, e.meta.attempt) != (order.id, attempt) {
                        continue;
                    }
                    progress = Instant::now();
                    match &e.body {
                        // The rack's own record: its box ids (a plan's are the faces').
                        Body::RackStep {
                            kind: StepKind::Pick,
                            box_id,
                            accepted: true,
                            ..
                        } => picked.push(*box_id),
                        Body::TwinAlarm { reason, .. } => alarmed = Some(reason.clone()),
                        // The twin stopped the order: a fresh frame and plan, while replans
                        // are left; then the order goes to a person (its failure stands).
                        Body::OrderFailed { .. } if alarmed.is_some() && replans < self.replans => {
                            replan = Some(e.meta.seq);
                        }
                        Body::OrderDone { .. } | Body::OrderFailed { .. } => return Ok(()),
                        _ => {}
                    }
                }
                if let Some(failed) = replan {
                    replans += 1;
                    attempt += 1;
                    remaining.targets.retain(|t| !picked.contains(t));
                    if remaining.targets.is_empty() && remaining.pixels.is_empty() {
                        return Ok(());
                    }
                    let body = Body::OrderReplanned {
                        retry_attempt: attempt,
                        reason: alarmed.take().unwrap_or_default(),
                        retry: remaining.clone(),
                    };
                    parent = self.emit(StageId::Pipeline, (order.id, attempt), failed, body)?;
                    continue 'attempts;
                }
                if let Some((stage, status)) = self.nodes.exited() {
                    self.restarts += 1;
                    self.start(stage, None)?;
                    // The twin died with a step of execute's in hand: execute waits on the
                    // link for a reply that will never come, so it is restarted with it (its
                    // wait ends on the stop; the retry's plan finds a fresh execute).
                    if stage == StageId::Twin {
                        self.nodes.stop(StageId::Execute);
                        self.start(StageId::Execute, None)?;
                    }
                    self.wait_ready()?;
                    if attempt >= MAX_ATTEMPTS {
                        let failed = Body::OrderFailed {
                            stage: StageId::Pipeline,
                            error: format!(
                                "gave up after {MAX_ATTEMPTS} attempts: the {stage} stage died \
                                 on each ({status})"
                            ),
                        };
                        self.emit(StageId::Pipeline, (order.id, attempt), parent, failed)?;
                        return Ok(());
                    }
                    attempt += 1;
                    remaining.targets.retain(|t| !picked.contains(t));
                    let restarted = Body::StageRestarted {
                        stage,
                        status,
                        retry_attempt: attempt,
                        retry: remaining.clone(),
                    };
                    parent =
                        self.emit(StageId::Pipeline, (order.id, attempt), parent, restarted)?;
                    continue 'attempts;
                }
                if progress.elapsed() > Duration::from_secs(120) {
                    bail!("order {} made no progress in 120 s", order.id);
                }
            }
        }
    }

    /// Runs every order, then stops the nodes and finishes the recording.
    pub fn run(mut self, orders: &[Order], crash: Option<(StageId, u64)>) -> Result<RunOutcome> {
        let result = self.orders(orders, crash);
        self.nodes.stop_all();
        // Actions the rack carried out whose motion a stop cut short are still logged.
        self.plant.flush()?;
        self.pump()?;
        let recording = self.recorder.dest().to_path_buf();
        let rack = self.plant.stage.boxes();
        let pulled = self.plant.stage.pulled().to_vec();
        let count = self.recorder.finish()?;
        tracing::debug!(messages = count, "recording finished");
        let interrupted = match result {
            Ok(()) => false,
            Err(e) if e.is::<Interrupted>() => true,
            Err(e) => return Err(e),
        };
        Ok(RunOutcome {
            recording,
            restarts: self.restarts,
            interrupted,
            transport: self.bus.name(),
            rack,
            pulled,
        })
    }
}
