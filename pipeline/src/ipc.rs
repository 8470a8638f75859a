//! The pipeline as separate processes on iceoryx2: one process per stage (`stackpick stage
//! NAME`), and a supervisor (`stackpick run --processes`) that owns the simulated world (the
//! rack's ground truth, so no stage crash loses it), starts and restarts the stages, retries
//! the in-flight order after a crash, and records every topic to MCAP.
//!
//! Services (under a per-run iceoryx2 prefix):
//! `world` (WorldState: the boxes to draw and the order; supervisor → capture),
//! `frames` (RGB8 + instance ids behind a FrameHeader; capture → segment, recorder),
//! `faces` (FacesMsg; segment → complement, plan), `complement` (RGB8 behind a
//! ComplementHeader; complement → classify, recorder), `verdicts` (VerdictMsg; classify →
//! plan), `plans` (PlanMsg; plan → execute), `robot/cmd` and `robot/ack` (execute ↔ the
//! world), `events` (JSON events behind a MsgHeader; every stage → recorder).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::rc::Rc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result, anyhow, bail};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use image::RgbImage;
use stackpick_capture::{CameraConfig, Frame, SimRack, camera_for, render};
use stackpick_execute::{ExecuteError, Motion, Robot, StepDone, execute};
use stackpick_schemas::events::{Body, EVENT_SCHEMA_VERSION, Event, Meta, Order};
use stackpick_schemas::msg::*;
use stackpick_schemas::{BoxSpec, FaceRect, Plan, PlanStep, Scene, Shelf, StepKind};

use crate::live::record::{Recorder, Topic};
use crate::live::{
    RunConfig, Segmented, Steps, build_steps, classified_body, decision_context, frame_event,
    load_frames, segmented_body,
};

type Svc = ipc::Service;

/// The stage processes, in pipeline order.
pub const STAGES: [&str; 6] = [
    "capture",
    "segment",
    "complement",
    "classify",
    "plan",
    "execute",
];

/// Largest frame slice: 1920 × 1080 RGB8 plus u16 instance ids.
const MAX_FRAME_BYTES: usize = 1920 * 1080 * 5;

/// A node under the run's prefix.
pub fn node(prefix: &str) -> Result<Node<Svc>> {
    // iceoryx2 warns that it found no config file: it is not meant to (the defaults, and the
    // prefix, are set here).
    set_log_level(LogLevel::Error);
    let mut config = Config::default();
    config.global.prefix = FileName::new(prefix.as_bytes())
        .map_err(|e| anyhow!("iceoryx2 prefix {prefix:?}: {e:?}"))?;
    NodeBuilder::new()
        .config(&config)
        .create::<Svc>()
        .map_err(|e| anyhow!("creating the iceoryx2 node: {e:?}"))
}

fn name(s: &str) -> Result<ServiceName> {
    s.try_into()
        .map_err(|e| anyhow!("service name {s:?}: {e:?}"))
}

/// Opens (or, first, creates) a service of fixed-size messages with the run's limits.
pub fn fixed<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<Svc>,
    service: &str,
) -> Result<PortFactory<Svc, T, ()>> {
    node.service_builder(&name(service)?)
        .publish_subscribe::<T>()
        .max_publishers(4)
        .max_subscribers(4)
        .subscriber_max_buffer_size(16)
        .history_size(0)
        .open_or_create()
        .map_err(|e| anyhow!("service {service}: {e:?}"))
}

/// Opens (or creates) a byte-slice service with a user header.
pub fn slices<H: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<Svc>,
    service: &str,
    publishers: usize,
) -> Result<PortFactory<Svc, [u8], H>> {
    node.service_builder(&name(service)?)
        .publish_subscribe::<[u8]>()
        .user_header::<H>()
        .max_publishers(publishers)
        .max_subscribers(4)
        .subscriber_max_buffer_size(16)
        .history_size(0)
        .open_or_create()
        .map_err(|e| anyhow!("service {service}: {e:?}"))
}

/// A subscriber of a fixed-size service.
fn subscriber<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<Svc>,
    service: &str,
) -> Result<iceoryx2::port::subscriber::Subscriber<Svc, T, ()>> {
    fixed::<T>(node, service)?
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow!("subscribing to {service}: {e:?}"))
}

/// A publisher of a fixed-size service.
fn publisher<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<Svc>,
    service: &str,
) -> Result<iceoryx2::port::publisher::Publisher<Svc, T, ()>> {
    fixed::<T>(node, service)?
        .publisher_builder()
        .create()
        .map_err(|e| anyhow!("publishing on {service}: {e:?}"))
}

/// A subscriber of a byte-slice service.
fn slice_subscriber<H: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<Svc>,
    service: &str,
    publishers: usize,
) -> Result<iceoryx2::port::subscriber::Subscriber<Svc, [u8], H>> {
    slices::<H>(node, service, publishers)?
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow!("subscribing to {service}: {e:?}"))
}

/// Every process of a run, for its wake-up service.
const PROCS: [&str; 7] = [
    "pipeline",
    "capture",
    "segment",
    "complement",
    "classify",
    "plan",
    "execute",
];

/// Longest a stage sleeps without a notification (it then looks at its inputs and for a
/// signal anyway).
const IDLE: Duration = Duration::from_millis(20);

/// Wakes processes when there is something for them: one iceoryx2 event service per process
/// (`wake/<name>`, subscribers cannot block on data), notified after every message sent, so
/// an idle pipeline sleeps instead of polling and the cores stay with the decisions.
pub struct Wake {
    me: iceoryx2::port::listener::Listener<Svc>,
    others: Vec<iceoryx2::port::notifier::Notifier<Svc>>,
    /// A stop was asked for. iceoryx2 reports a signal once (it fetches it), so a stage asked
    /// to stop deep inside a step (the robot waiting for an acknowledgement) must remember it.
    stopping: std::cell::Cell<bool>,
}

impl Wake {
    /// The wake-up ports of process `me` (the supervisor, `pipeline`, opens them first).
    pub fn new(node: &Node<Svc>, me: &str) -> Result<Self> {
        let mut listener = None;
        let mut others = Vec::new();
        for p in PROCS {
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

fn unix_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// Events of one process: sequence numbers from the clock (unique across processes), stamps
/// from the run's epoch.
pub struct ProcClock {
    epoch_ns: u64,
    stage_index: u64,
    last: u64,
}

impl ProcClock {
    pub fn new(epoch_ns: u64, stage: &str) -> Self {
        let stage_index = STAGES.iter().position(|s| *s == stage).map_or(0, |i| i + 1) as u64;
        Self {
            epoch_ns,
            stage_index,
            last: 0,
        }
    }

    pub fn header(&mut self, order: u64, attempt: u32, parents: &[u64]) -> MsgHeader {
        let stamp = unix_ns().saturating_sub(self.epoch_ns);
        let mut seq = (stamp << 3) | self.stage_index;
        if seq <= self.last {
            seq = self.last + 8;
        }
        self.last = seq;
        let mut p = [0u64; MAX_PARENTS];
        for (i, v) in parents.iter().take(MAX_PARENTS).enumerate() {
            p[i] = *v;
        }
        MsgHeader {
            schema_version: MSG_SCHEMA_VERSION,
            attempt,
            seq,
            stamp_ns: stamp,
            order,
            n_parents: parents.len().min(MAX_PARENTS) as u32,
            _pad: 0,
            parents: p,
        }
    }

    pub fn event(&self, h: &MsgHeader, stage: &str, body: Body) -> Event {
        Event {
            meta: Meta {
                schema_version: EVENT_SCHEMA_VERSION,
                seq: h.seq,
                stamp_ns: h.stamp_ns,
                order: h.order,
                attempt: h.attempt,
                parents: h.parents[..h.n_parents as usize].to_vec(),
                stage: stage.to_owned(),
            },
            body,
        }
    }
}

/// Publishes events as JSON.
pub struct EventPub {
    publisher: iceoryx2::port::publisher::Publisher<Svc, [u8], MsgHeader>,
    /// Every stage sends an event after each output: that is when the others are woken.
    wake: Rc<Wake>,
}

impl EventPub {
    pub fn new(node: &Node<Svc>, wake: Rc<Wake>) -> Result<Self> {
        let publisher = slices::<MsgHeader>(node, "events", 16)?
            .publisher_builder()
            .initial_max_slice_len(4096)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(|e| anyhow!("events publisher: {e:?}"))?;
        Ok(Self { publisher, wake })
    }

    pub fn send(&self, h: &MsgHeader, e: &Event) -> Result<()> {
        let bytes = serde_json::to_vec(e)?;
        let mut s = self
            .publisher
            .loan_slice_uninit(bytes.len())
            .map_err(|e| anyhow!("loaning an event sample: {e:?}"))?;
        *s.user_header_mut() = *h;
        s.write_from_slice(&bytes)
            .send()
            .map_err(|e| anyhow!("sending an event: {e:?}"))?;
        self.wake.notify();
        Ok(())
    }
}

fn order_msg(h: MsgHeader, o: &Order) -> OrderMsg {
    let mut m = OrderMsg {
        msg: h,
        ..Default::default()
    };
    m.n_targets = o.targets.len().min(MAX_TARGETS) as u32;
    for (i, t) in o.targets.iter().take(MAX_TARGETS).enumerate() {
        m.targets[i] = *t;
    }
    m.n_pixels = o.pixels.len().min(MAX_TARGETS) as u32;
    for (i, p) in o.pixels.iter().take(MAX_TARGETS).enumerate() {
        m.pixels[i] = *p;
    }
    m
}

fn order_of(id: u64, n_t: u32, t: &[u32], n_p: u32, p: &[[u32; 2]]) -> Order {
    Order {
        id,
        targets: t[..n_t as usize].to_vec(),
        pixels: p[..n_p as usize].to_vec(),
    }
}

fn face_record(f: &FaceRect) -> FaceRecord {
    FaceRecord {
        id: f.id,
        _pad: 0,
        x: f.x,
        y: f.y,
        w: f.w,
        h: f.h,
    }
}

fn face_of(r: &FaceRecord) -> FaceRect {
    FaceRect {
        id: r.id,
        x: r.x,
        y: r.y,
        w: r.w,
        h: r.h,
    }
}

/// Arguments of a stage process.
#[derive(Debug, Clone, clap::Args)]
pub struct StageArgs {
    /// capture, segment, complement, classify, plan or execute.
    pub name: String,
    #[arg(long)]
    pub config: PathBuf,
    /// iceoryx2 prefix of the run (its services are invisible to other runs).
    #[arg(long)]
    pub prefix: String,
    /// Start of the run (ns since the UNIX epoch), for the events' stamps.
    #[arg(long)]
    pub epoch_ns: u64,
}

/// One stage process: waits for its input, runs its step, publishes the output and its
/// event, until SIGINT / SIGTERM.
pub fn run_stage(a: StageArgs) -> Result<()> {
    let cfg = RunConfig::read(&a.config)?;
    let (shelf, friction) = decision_context(&cfg)?;
    let node = node(&a.prefix)?;
    let wake = Rc::new(Wake::new(&node, &a.name)?);
    let events = EventPub::new(&node, wake.clone())?;
    let mut clock = ProcClock::new(a.epoch_ns, &a.name);
    let needs_steps = matches!(
        a.name.as_str(),
        "segment" | "complement" | "classify" | "plan"
    );
    let steps: Option<Steps> = if needs_steps {
        Some(build_steps(
            &cfg.stages.segmenter,
            &cfg.stages.assessor,
            &cfg.stages.members,
            &cfg.stages.planner,
            cfg.stages.noise_m,
            shelf,
            friction,
        )?)
    } else {
        None
    };
    let h = clock.header(0, 0, &[]);
    let ready = clock.event(
        &h,
        &a.name,
        Body::StageReady {
            stage: a.name.clone(),
            pid: std::process::id(),
        },
    );
    let fail = |clock: &mut ProcClock,
                order: u64,
                attempt: u32,
                parent: u64,
                stage: &str,
                error: String|
     -> Result<()> {
        let h = clock.header(order, attempt, &[parent]);
        events.send(
            &h,
            &clock.event(
                &h,
                stage,
                Body::OrderFailed {
                    stage: stage.to_owned(),
                    error,
                },
            ),
        )
    };
    match a.name.as_str() {
        "capture" => {
            let sub = subscriber::<WorldState>(&node, "world")?;
            let publ = slices::<FrameHeader>(&node, "frames", 2)?
                .publisher_builder()
                .initial_max_slice_len(MAX_FRAME_BYTES)
                .create()
                .map_err(|e| anyhow!("{e:?}"))?;
            let source_name = match cfg.rack.source.as_str() {
                "dir" => "dir",
                "recording" => "recording",
                _ => "sim",
            };
            let cam_cfg = CameraConfig {
                width: cfg.camera.width,
                height: cfg.camera.height,
                jitter_m: cfg.camera.jitter_m,
                jitter_rad: cfg.camera.jitter_rad,
            };
            // Frames from a folder or a recording, loaded before the stage says it is ready
            // (a bad file stops the run with its error before any order).
            let loaded = load_frames(&cfg)?;
            events.send(&h, &ready)?;
            while wake.wait(&node, IDLE) {
                while let Some(s) = sub.receive().map_err(|e| anyhow!("{e:?}"))? {
                    let w = *s.payload();
                    let frame = match &loaded {
                        // The world names the order's frame by its index in the source.
                        Some(l) => match l.frames.get(w.msg.seq as usize) {
                            Some(f) => f.clone(),
                            None => {
                                fail(
                                    &mut clock,
                                    w.msg.order,
                                    w.msg.attempt,
                                    w.msg.parents[0],
                                    "capture",
                                    format!(
                                        "no more frames: the {} source holds {}",
                                        l.name,
                                        l.frames.len()
                                    ),
                                )?;
                                continue;
                            }
                        },
                        None => {
                            let shelf = Shelf {
                                width: w.shelf[0],
                                height: w.shelf[1],
                                depth: w.shelf[2],
                                side_walls: w.side_walls != 0,
                            };
                            let boxes: Vec<BoxSpec> = w.boxes[..w.n_boxes as usize]
                                .iter()
                                .map(|b| BoxSpec {
                                    id: b.id,
                                    x: b.x,
                                    y: b.y,
                                    w: b.w,
                                    h: b.h,
                                    d: b.d,
                                    mass: None,
                                })
                                .collect();
                            // Frame numbers come from the world, so a restarted capture
                            // continues them.
                            let seq = w.msg.seq;
                            let cam = camera_for(&shelf, &cam_cfg, cfg.rack.camera_seed, seq);
                            let (img, ids) = render(&shelf, &boxes, &cam, cfg.rack.camera_seed);
                            Frame {
                                seq,
                                image: img,
                                instance_ids: Some(ids),
                                camera: cam,
                            }
                        }
                    };
                    // Stamped once the frame exists (after the simulated camera rendered it).
                    let hdr = clock.header(w.msg.order, w.msg.attempt, &[w.msg.parents[0]]);
                    let seq = frame.seq;
                    let cam = frame.camera;
                    let e = clock.event(&hdr, "capture", frame_event(&frame, source_name));
                    let rgb = frame.image.as_raw();
                    let no_ids = Vec::new();
                    let ids = frame.instance_ids.as_ref().unwrap_or(&no_ids);
                    let n = rgb.len() + ids.len() * 2;
                    let mut sample = publ
                        .loan_slice_uninit(n)
                        .map_err(|e| anyhow!("loaning a frame: {e:?}"))?;
                    let o = w.order;
                    *sample.user_header_mut() = FrameHeader {
                        msg: hdr,
                        frame: seq,
                        width: frame.image.width(),
                        height: frame.image.height(),
                        f_px: cam.f_px,
                        cam_pos: cam.pos,
                        yaw: cam.yaw,
                        pitch: cam.pitch,
                        rgb_len: rgb.len() as u64,
                        ids_len: (ids.len() * 2) as u64,
                        n_targets: o.n_targets,
                        n_pixels: o.n_pixels,
                        targets: o.targets,
                        pixels: o.pixels,
                    };
                    let payload = sample.payload_mut();
                    for (d, s) in payload[..rgb.len()].iter_mut().zip(rgb) {
                        d.write(*s);
                    }
                    for (k, v) in ids.iter().enumerate() {
                        let b = v.to_le_bytes();
                        payload[rgb.len() + 2 * k].write(b[0]);
                        payload[rgb.len() + 2 * k + 1].write(b[1]);
                    }
                    unsafe { sample.assume_init() }
                        .send()
                        .map_err(|e| anyhow!("sending a frame: {e:?}"))?;
                    events.send(&hdr, &e)?;
                }
            }
        }
        "segment" => {
            let steps = steps.expect("steps");
            let sub = slice_subscriber::<FrameHeader>(&node, "frames", 2)?;
            let publ = publisher::<FacesMsg>(&node, "faces")?;
            events.send(&h, &ready)?;
            while wake.wait(&node, IDLE) {
                while let Some(s) = sub.receive().map_err(|e| anyhow!("{e:?}"))? {
                    let fh = *s.user_header();
                    let bytes = s.payload();
                    let want = (fh.width as usize) * (fh.height as usize);
                    if fh.rgb_len as usize != want * 3
                        || bytes.len() < (fh.rgb_len + fh.ids_len) as usize
                    {
                        fail(
                            &mut clock,
                            fh.msg.order,
                            fh.msg.attempt,
                            fh.msg.seq,
                            "segment",
                            format!(
                                "frame {}: {} bytes for a {}×{} frame",
                                fh.frame,
                                bytes.len(),
                                fh.width,
                                fh.height
                            ),
                        )?;
                        continue;
                    }
                    let img = RgbImage::from_raw(
                        fh.width,
                        fh.height,
                        bytes[..fh.rgb_len as usize].to_vec(),
                    )
                    .context("frame")?;
                    let ids: Vec<u16> = bytes
                        [fh.rgb_len as usize..(fh.rgb_len + fh.ids_len) as usize]
                        .chunks_exact(2)
                        .map(|c| u16::from_le_bytes([c[0], c[1]]))
                        .collect();
                    let frame = Frame {
                        seq: fh.frame,
                        image: img,
                        instance_ids: (fh.ids_len > 0).then_some(ids),
                        camera: stackpick_capture::Camera {
                            width: fh.width,
                            height: fh.height,
                            f_px: fh.f_px,
                            pos: fh.cam_pos,
                            yaw: fh.yaw,
                            pitch: fh.pitch,
                        },
                    };
                    let order = order_of(
                        fh.msg.order,
                        fh.n_targets,
                        &fh.targets,
                        fh.n_pixels,
                        &fh.pixels,
                    );
                    match steps.segment(&frame, &order).and_then(|seg| {
                        // A frame from a recording is not checked before the run: refuse what
                        // one faces message cannot hold rather than cut it.
                        if seg.faces.len() > MAX_FACES || seg.targets.len() > MAX_TARGETS {
                            return Err(crate::live::StageFailure {
                                stage: "segment",
                                error: format!(
                                    "the frame shows {} faces and the order {} targets; over stage \
                                     processes a faces message holds at most {MAX_FACES} faces \
                                     (schemas::msg::MAX_FACES) and {MAX_TARGETS} targets \
                                     (MAX_TARGETS): run it with --in-process",
                                    seg.faces.len(),
                                    seg.targets.len()
                                ),
                            });
                        }
                        Ok(seg)
                    }) {
                        Ok(seg) => {
                            let hdr = clock.header(fh.msg.order, fh.msg.attempt, &[fh.msg.seq]);
                            let mut m = FacesMsg {
                                msg: hdr,
                                frame: fh.frame,
                                oracle: seg.seg.oracle as u32,
                                n_faces: seg.faces.len().min(MAX_FACES) as u32,
                                n_targets: seg.targets.len().min(MAX_TARGETS) as u32,
                                _pad: 0,
                                targets: [0; MAX_TARGETS],
                                faces: [FaceRecord::default(); MAX_FACES],
                            };
                            for (i, f) in seg.faces.iter().take(MAX_FACES).enumerate() {
                                m.faces[i] = face_record(f);
                            }
                            for (i, t) in seg.targets.iter().take(MAX_TARGETS).enumerate() {
                                m.targets[i] = *t;
                            }
                            publ.send_copy(m).map_err(|e| anyhow!("{e:?}"))?;
                            events
                                .send(&hdr, &clock.event(&hdr, "segment", segmented_body(&seg)))?;
                        }
                        Err(f) => fail(
                            &mut clock,
                            fh.msg.order,
                            fh.msg.attempt,
                            fh.msg.seq,
                            "segment",
                            f.error,
                        )?,
                    }
                }
            }
        }
        "complement" => {
            let steps = steps.expect("steps");
            let sub = subscriber::<FacesMsg>(&node, "faces")?;
            let publ = slices::<ComplementHeader>(&node, "complement", 2)?
                .publisher_builder()
                .initial_max_slice_len(1024 * 1024)
                .allocation_strategy(AllocationStrategy::PowerOfTwo)
                .create()
                .map_err(|e| anyhow!("{e:?}"))?;
            events.send(&h, &ready)?;
            while wake.wait(&node, IDLE) {
                while let Some(s) = sub.receive().map_err(|e| anyhow!("{e:?}"))? {
                    let m = *s.payload();
                    let seg = segmented_of(&m);
                    let c = steps.complement(&seg);
                    let hdr = clock.header(m.msg.order, m.msg.attempt, &[m.msg.seq]);
                    let mut ch = ComplementHeader {
                        msg: hdr,
                        frame: m.frame,
                        width: c.image.width(),
                        height: c.image.height(),
                        n_faces: c.faces_left.len().min(MAX_FACES) as u32,
                        n_removed: 0,
                        faces: [FaceRecord::default(); MAX_FACES],
                    };
                    for (i, f) in c
                        .faces_left
                        .iter()
                        .chain(&c.removed)
                        .take(MAX_FACES)
                        .enumerate()
                    {
                        ch.faces[i] = face_record(f);
                    }
                    ch.n_removed =
                        (c.faces_left.len() + c.removed.len()).min(MAX_FACES) as u32 - ch.n_faces;
                    let mut sample = publ
                        .loan_slice_uninit(c.image.as_raw().len())
                        .map_err(|e| anyhow!("{e:?}"))?;
                    *sample.user_header_mut() = ch;
                    sample
                        .write_from_slice(c.image.as_raw())
                        .send()
                        .map_err(|e| anyhow!("{e:?}"))?;
                    let e = clock.event(
                        &hdr,
                        "complement",
                        Body::ComplementMade {
                            frame: m.frame,
                            targets: seg.targets.clone(),
                            faces_left: c.faces_left.len(),
                            width: c.image.width(),
                            height: c.image.height(),
                        },
                    );
                    events.send(&hdr, &e)?;
                }
            }
        }
        "classify" => {
            let steps = steps.expect("steps");
            let sub = slice_subscriber::<ComplementHeader>(&node, "complement", 2)?;
            let publ = publisher::<VerdictMsg>(&node, "verdicts")?;
            events.send(&h, &ready)?;
            while wake.wait(&node, IDLE) {
                while let Some(s) = sub.receive().map_err(|e| anyhow!("{e:?}"))? {
                    let ch = *s.user_header();
                    let img = RgbImage::from_raw(ch.width, ch.height, s.payload().to_vec())
                        .context("complement image")?;
                    let c = crate::live::Complemented {
                        faces_left: ch.faces[..ch.n_faces as usize]
                            .iter()
                            .map(face_of)
                            .collect(),
                        removed: ch.faces
                            [ch.n_faces as usize..(ch.n_faces + ch.n_removed) as usize]
                            .iter()
                            .map(face_of)
                            .collect(),
                        image: img,
                    };
                    match steps.classify(&c) {
                        Ok(a) => {
                            let hdr = clock.header(ch.msg.order, ch.msg.attempt, &[ch.msg.seq]);
                            publ.send_copy(VerdictMsg {
                                msg: hdr,
                                frame: ch.frame,
                                stable: a.stable as u32,
                                _pad: 0,
                                p_stable: a.p_stable,
                            })
                            .map_err(|e| anyhow!("{e:?}"))?;
                            events.send(
                                &hdr,
                                &clock.event(
                                    &hdr,
                                    "classify",
                                    classified_body(steps.assessor.name(), &a),
                                ),
                            )?;
                        }
                        Err(f) => fail(
                            &mut clock,
                            ch.msg.order,
                            ch.msg.attempt,
                            ch.msg.seq,
                            "classify",
                            f.error,
                        )?,
                    }
                }
            }
        }
        "plan" => {
            let steps = steps.expect("steps");
            let faces = subscriber::<FacesMsg>(&node, "faces")?;
            let verdicts = subscriber::<VerdictMsg>(&node, "verdicts")?;
            let publ = publisher::<PlanMsg>(&node, "plans")?;
            let mut seen: BTreeMap<(u64, u32), FacesMsg> = BTreeMap::new();
            let mut pending: Vec<VerdictMsg> = Vec::new();
            events.send(&h, &ready)?;
            while wake.wait(&node, IDLE) {
                while let Some(s) = faces.receive().map_err(|e| anyhow!("{e:?}"))? {
                    let m = *s.payload();
                    seen.insert((m.msg.order, m.msg.attempt), m);
                }
                while let Some(s) = verdicts.receive().map_err(|e| anyhow!("{e:?}"))? {
                    pending.push(*s.payload());
                }
                // A verdict is planned once the faces it was made from are here too (they
                // come on another service and may arrive later).
                let ready_now: Vec<(VerdictMsg, FacesMsg)> = {
                    let mut out = Vec::new();
                    pending.retain(|v| match seen.remove(&(v.msg.order, v.msg.attempt)) {
                        Some(m) => {
                            out.push((*v, m));
                            false
                        }
                        None => true,
                    });
                    out
                };
                for (v, m) in ready_now {
                    let seg = segmented_of(&m);
                    match steps.plan(&seg) {
                        Ok(p) => {
                            let hdr = clock.header(v.msg.order, v.msg.attempt, &[v.msg.seq]);
                            let mut pm = PlanMsg {
                                msg: hdr,
                                frame: v.frame,
                                refused: p.refused as u32,
                                n_steps: p.steps.len().min(MAX_STEPS) as u32,
                                steps: [StepRecord::default(); MAX_STEPS],
                            };
                            for (i, st) in p.steps.iter().take(MAX_STEPS).enumerate() {
                                pm.steps[i] = StepRecord {
                                    kind: (st.kind == StepKind::Pick) as u32,
                                    box_id: st.box_id,
                                };
                            }
                            publ.send_copy(pm).map_err(|e| anyhow!("{e:?}"))?;
                            events.send(
                                &hdr,
                                &clock.event(
                                    &hdr,
                                    "plan",
                                    Body::Planned {
                                        frame: v.frame,
                                        plan: p,
                                    },
                                ),
                            )?;
                        }
                        Err(f) => fail(
                            &mut clock,
                            v.msg.order,
                            v.msg.attempt,
                            v.msg.seq,
                            "plan",
                            f.error,
                        )?,
                    }
                }
            }
        }
        "execute" => {
            let plans = subscriber::<PlanMsg>(&node, "plans")?;
            let cmd = publisher::<RobotCmd>(&node, "robot/cmd")?;
            let ack = subscriber::<RobotAck>(&node, "robot/ack")?;
            events.send(&h, &ready)?;
            while wake.wait(&node, IDLE) {
                while let Some(s) = plans.receive().map_err(|e| anyhow!("{e:?}"))? {
                    let pm = *s.payload();
                    let plan = Plan {
                        planner: String::new(),
                        targets: vec![],
                        steps: pm.steps[..pm.n_steps as usize]
                            .iter()
                            .map(|r| PlanStep {
                                kind: if r.kind == 1 {
                                    StepKind::Pick
                                } else {
                                    StepKind::SetAside
                                },
                                box_id: r.box_id,
                                reason: String::new(),
                            })
                            .collect(),
                        explanation: String::new(),
                        fallback: false,
                        refused: pm.refused != 0,
                        assessments: 0,
                    };
                    let mut robot = IpcRobot {
                        cmd: &cmd,
                        ack: &ack,
                        node: &node,
                        clock: &mut clock,
                        order: pm.msg.order,
                        attempt: pm.msg.attempt,
                        parent: pm.msg.seq,
                        motion: cfg.robot.motion(),
                        wake: &wake,
                    };
                    // The world refuses commands of a stale attempt, so a plan is never
                    // executed twice; frames are newer only after a retry.
                    let r = execute(&mut robot, pm.msg.order, &plan, pm.frame, pm.frame);
                    match r {
                        Ok(x) => {
                            let (executed, order_done) = crate::live::executed_bodies(&x);
                            let hdr = clock.header(pm.msg.order, pm.msg.attempt, &[pm.msg.seq]);
                            events.send(&hdr, &clock.event(&hdr, "execute", executed))?;
                            let hdr2 = clock.header(pm.msg.order, pm.msg.attempt, &[hdr.seq]);
                            events.send(&hdr2, &clock.event(&hdr2, "execute", order_done))?;
                        }
                        Err(e) => fail(
                            &mut clock,
                            pm.msg.order,
                            pm.msg.attempt,
                            pm.msg.seq,
                            "execute",
                            e.to_string(),
                        )?,
                    }
                }
            }
        }
        other => bail!("unknown stage {other:?}; the stages are {STAGES:?}"),
    }
    Ok(())
}

fn segmented_of(m: &FacesMsg) -> Segmented {
    let faces: Vec<FaceRect> = m.faces[..m.n_faces as usize].iter().map(face_of).collect();
    Segmented {
        seg: stackpick_segment::Segmentation {
            frame_seq: m.frame,
            segmenter: "sim-truth",
            oracle: m.oracle != 0,
            detections: vec![],
        },
        faces,
        targets: m.targets[..m.n_targets as usize].to_vec(),
    }
}

/// The robot as the execute stage sees it: commands to the world, acknowledgements back.
struct IpcRobot<'a> {
    cmd: &'a iceoryx2::port::publisher::Publisher<Svc, RobotCmd, ()>,
    ack: &'a iceoryx2::port::subscriber::Subscriber<Svc, RobotAck, ()>,
    node: &'a Node<Svc>,
    clock: &'a mut ProcClock,
    order: u64,
    attempt: u32,
    parent: u64,
    /// The robot's motion times: how long an acknowledgement may take.
    motion: Motion,
    wake: &'a Wake,
}

impl IpcRobot<'_> {
    fn act(&mut self, kind: StepKind, id: u32) -> Result<StepDone, ExecuteError> {
        let h = self.clock.header(self.order, self.attempt, &[self.parent]);
        self.cmd
            .send_copy(RobotCmd {
                msg: h,
                kind: (kind == StepKind::Pick) as u32,
                box_id: id,
            })
            .map_err(|e| ExecuteError::Robot(format!("{e:?}")))?;
        self.wake.notify();
        let t = Instant::now();
        let limit = Duration::from_secs(30) + self.motion.duration(kind);
        while t.elapsed() < limit {
            if !self.wake.wait(self.node, IDLE) {
                return Err(ExecuteError::Robot("shutting down".into()));
            }
            while let Some(s) = self
                .ack
                .receive()
                .map_err(|e| ExecuteError::Robot(format!("{e:?}")))?
            {
                let a = *s.payload();
                if a.msg.order != self.order || a.msg.attempt != self.attempt || a.box_id != id {
                    continue;
                }
                if a.ok == ACK_GIVEN_UP {
                    return Err(ExecuteError::Robot(format!(
                        "refused: attempt {} of order {} was given up after a stage crashed, and its retry is under way",
                        self.attempt, self.order
                    )));
                }
                if a.ok == ACK_REFUSED {
                    return Err(ExecuteError::NoSuchBox(id));
                }
                return Ok(StepDone {
                    kind,
                    box_id: id,
                    moved: a.moved[..a.n_moved as usize].to_vec(),
                });
            }
        }
        Err(ExecuteError::Robot(format!(
            "no acknowledgement for box {id} in {:.0} s",
            limit.as_secs_f64()
        )))
    }
}

impl Robot for IpcRobot<'_> {
    fn set_aside(&mut self, id: u32) -> Result<StepDone, ExecuteError> {
        self.act(StepKind::SetAside, id)
    }
    fn pick(&mut self, id: u32) -> Result<StepDone, ExecuteError> {
        self.act(StepKind::Pick, id)
    }
}

/// A fault to inject for tests: SIGKILL `stage` once the stage before it has finished its
/// part of order `order` (so the kill lands mid-order).
#[derive(Debug, Clone)]
pub struct Chaos {
    pub stage: String,
    pub order: u64,
}

struct Children {
    exe: PathBuf,
    config: PathBuf,
    prefix: String,
    epoch_ns: u64,
    procs: BTreeMap<String, Child>,
}

impl Children {
    fn spawn(&mut self, stage: &str) -> Result<()> {
        let child = Command::new(&self.exe)
            .arg("stage")
            .arg(stage)
            .arg("--config")
            .arg(&self.config)
            .arg("--prefix")
            .arg(&self.prefix)
            .arg("--epoch-ns")
            .arg(self.epoch_ns.to_string())
            .spawn()
            .with_context(|| format!("starting the {stage} stage"))?;
        self.procs.insert(stage.to_owned(), child);
        Ok(())
    }

    fn stop_all(&mut self) {
        for c in self.procs.values_mut() {
            unsafe {
                libc::kill(c.id() as i32, libc::SIGTERM);
            }
        }
        let t = Instant::now();
        for c in self.procs.values_mut() {
            while t.elapsed() < Duration::from_secs(5) {
                if let Ok(Some(_)) = c.try_wait() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// A robot action the rack has carried out, acknowledged when its motion ends.
type Pending = (Instant, RobotCmd, RobotAck);

fn kind_of(c: &RobotCmd) -> StepKind {
    if c.kind == 1 {
        StepKind::Pick
    } else {
        StepKind::SetAside
    }
}

/// Sends the acknowledgement of command `c` and returns the rack's log entry of it.
fn ack_action(
    clock: &mut ProcClock,
    acks: &iceoryx2::port::publisher::Publisher<Svc, RobotAck, ()>,
    c: RobotCmd,
    mut a: RobotAck,
) -> Result<Event> {
    let h = clock.header(c.msg.order, c.msg.attempt, &[c.msg.seq]);
    a.msg = h;
    acks.send_copy(a).map_err(|e| anyhow!("{e:?}"))?;
    Ok(clock.event(
        &h,
        "rack",
        Body::RackStep {
            kind: kind_of(&c),
            box_id: c.box_id,
            moved: a.moved[..a.n_moved as usize].to_vec(),
            accepted: a.ok == ACK_DONE,
        },
    ))
}

fn world_state(rack: Option<&SimRack>, s: Shelf, h: MsgHeader, order: OrderMsg) -> WorldState {
    let boxes = rack.map(|r| r.current_boxes()).unwrap_or_default();
    let mut w = WorldState {
        msg: h,
        shelf: [s.width, s.height, s.depth],
        side_walls: s.side_walls as u32,
        n_boxes: boxes.len().min(MAX_FACES) as u32,
        boxes: [WorldBox::default(); MAX_FACES],
        order,
    };
    for (i, b) in boxes.iter().take(MAX_FACES).enumerate() {
        w.boxes[i] = WorldBox {
            id: b.id,
            _pad: 0,
            x: b.x,
            y: b.y,
            w: b.w,
            h: b.h,
            d: b.d,
        };
    }
    w
}

/// SIGINT / SIGTERM arrived: stop cleanly.
#[derive(Debug)]
struct Interrupted;

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("interrupted by a signal")
    }
}

impl std::error::Error for Interrupted {}

/// The stage messages have fixed capacities (`schemas::msg`); a wall or an order beyond one is
/// refused before anything starts, naming the limit, instead of being cut. (In process nothing
/// is cut: `--in-process` runs them.)
fn check_capacity(config_path: &Path, cfg: &RunConfig, scene: Option<&Scene>) -> Result<()> {
    let f = config_path.display();
    if let Some(s) = scene
        && s.boxes.len() > MAX_FACES
    {
        bail!(
            "{f}: the wall has {} boxes; over stage processes a frame's faces travel in one \
             message of at most {MAX_FACES} (schemas::msg::MAX_FACES), and the wall would be cut; \
             run it with --in-process",
            s.boxes.len()
        );
    }
    for o in &cfg.orders {
        for (what, n) in [("targets", o.targets.len()), ("pixels", o.pixels.len())] {
            if n > MAX_TARGETS {
                bail!(
                    "{f}: order {} names {n} {what}; over stage processes an order carries at \
                     most {MAX_TARGETS} (schemas::msg::MAX_TARGETS); split it or run with \
                     --in-process",
                    o.id
                );
            }
        }
    }
    Ok(())
}

/// The outcome of a run over processes.
pub struct ProcRun {
    pub recording: PathBuf,
    pub restarts: usize,
    /// Stopped by SIGINT / SIGTERM before every order was done.
    pub interrupted: bool,
}

/// Runs the orders of `cfg` over stage processes (see the module documentation).
pub fn run_processes(
    config_path: &Path,
    cfg: &RunConfig,
    record: &Path,
    chaos: Option<Chaos>,
) -> Result<ProcRun> {
    let (shelf, friction) = decision_context(cfg)?;
    // The simulated rack, or none for frames from a folder or a recording (a dry run: every
    // robot command is accepted and nothing moves).
    let frames_source = cfg.rack.source != "sim";
    let scene = (!frames_source).then(|| cfg.scene()).transpose()?;
    check_capacity(config_path, cfg, scene.as_ref())?;
    let epoch_ns = unix_ns();
    let prefix = format!("sp{}_{}_", std::process::id(), epoch_ns % 1_000_000);
    let node = node(&prefix)?;
    // The supervisor creates every service first: the first opener's limits hold.
    let wake = Wake::new(&node, "pipeline")?;
    let world = publisher::<WorldState>(&node, "world")?;
    let frames = slice_subscriber::<FrameHeader>(&node, "frames", 2)?;
    fixed::<FacesMsg>(&node, "faces")?;
    let complements = slice_subscriber::<ComplementHeader>(&node, "complement", 2)?;
    fixed::<VerdictMsg>(&node, "verdicts")?;
    fixed::<PlanMsg>(&node, "plans")?;
    let cmds = subscriber::<RobotCmd>(&node, "robot/cmd")?;
    let acks = publisher::<RobotAck>(&node, "robot/ack")?;
    let events = slice_subscriber::<MsgHeader>(&node, "events", 16)?;
    let mut clock = ProcClock::new(epoch_ns, "pipeline");
    let mut rack: Option<SimRack> = if frames_source {
        None
    } else {
        Some(SimRack::new(
            scene.as_ref().expect("the simulated rack's scene"),
            CameraConfig {
                width: cfg.camera.width,
                height: cfg.camera.height,
                jitter_m: cfg.camera.jitter_m,
                jitter_rad: cfg.camera.jitter_rad,
            },
            cfg.rack.camera_seed,
        ))
    };
    let mut recorder = Recorder::for_run(record, cfg.record.rerun.as_deref())?;
    let h = clock.header(0, 0, &[]);
    recorder.event(&clock.event(
        &h,
        "pipeline",
        crate::live::run_started(cfg, shelf, friction),
    ))?;
    let mut kids = Children {
        exe: std::env::current_exe().context("finding the stackpick executable")?,
        config: config_path.to_path_buf(),
        prefix: prefix.clone(),
        epoch_ns,
        procs: BTreeMap::new(),
    };
    let mut ready: BTreeMap<String, bool> = BTreeMap::new();
    for s in STAGES {
        kids.spawn(s)?;
        ready.insert(s.to_owned(), false);
    }
    let mut restarts = 0usize;
    let mut chaos = chaos;
    let motion = cfg.robot.motion();
    // Robot actions whose motion is still under way: acknowledged (and logged) when it ends.
    let mut pending: Vec<Pending> = Vec::new();
    let mut frame_no = 0u64;
    let result: Result<()> = (|| {
        // Pump: record what arrives, serve the robot, watch the children.
        let pump = |recorder: &mut Recorder,
                    rack: &mut Option<SimRack>,
                    ready: &mut BTreeMap<String, bool>,
                    current: Option<(u64, u32)>,
                    clock: &mut ProcClock,
                    pending: &mut Vec<Pending>|
         -> Result<Vec<Event>> {
            let mut got = Vec::new();
            while let Some(s) = events.receive().map_err(|e| anyhow!("{e:?}"))? {
                let e: Event = serde_json::from_slice(s.payload())
                    .context("an event from a stage is not valid JSON")?;
                if let Body::StageReady { stage, .. } = &e.body {
                    ready.insert(stage.clone(), true);
                }
                recorder.event(&e)?;
                got.push(e);
            }
            while let Some(s) = frames.receive().map_err(|e| anyhow!("{e:?}"))? {
                let fh = *s.user_header();
                let b = s.payload();
                if let Some(img) =
                    RgbImage::from_raw(fh.width, fh.height, b[..fh.rgb_len as usize].to_vec())
                {
                    recorder.image(Topic::Frame, fh.frame as u32, fh.msg.stamp_ns, &img)?;
                }
                // Instance ids exist only for frames of the simulated rack.
                if fh.ids_len > 0 {
                    let ids: Vec<u16> = b[fh.rgb_len as usize..(fh.rgb_len + fh.ids_len) as usize]
                        .chunks_exact(2)
                        .map(|c| u16::from_le_bytes([c[0], c[1]]))
                        .collect();
                    recorder.ids(fh.frame as u32, fh.msg.stamp_ns, fh.width, fh.height, &ids)?;
                }
            }
            while let Some(s) = complements.receive().map_err(|e| anyhow!("{e:?}"))? {
                let ch = *s.user_header();
                if let Some(img) = RgbImage::from_raw(ch.width, ch.height, s.payload().to_vec()) {
                    recorder.image(Topic::Complement, ch.frame as u32, ch.msg.stamp_ns, &img)?;
                }
            }
            while let Some(s) = cmds.receive().map_err(|e| anyhow!("{e:?}"))? {
                let c = *s.payload();
                let started = Instant::now();
                let mut a = RobotAck {
                    box_id: c.box_id,
                    ..Default::default()
                };
                if current.is_some_and(|(o, a)| o == c.msg.order && a != c.msg.attempt) {
                    // A plan of an attempt given up after a crash: never executed.
                    a.ok = ACK_GIVEN_UP;
                } else if current == Some((c.msg.order, c.msg.attempt)) && rack.is_none() {
                    a.ok = ACK_DONE; // dry run: nothing to move
                } else if current == Some((c.msg.order, c.msg.attempt))
                    && let Some(o) = rack.as_mut().and_then(|r| r.remove(c.box_id))
                {
                    a.ok = ACK_DONE;
                    a.n_moved = o.moved.len().min(MAX_MOVED) as u32;
                    for (i, m) in o.moved.iter().take(MAX_MOVED).enumerate() {
                        a.moved[i] = *m;
                    }
                }
                // An action the rack carries out ends when the robot's motion does.
                let due = if a.ok == ACK_DONE {
                    tracing::debug!(
                        target: "stackpick::robot",
                        order = c.msg.order,
                        attempt = c.msg.attempt,
                        box_id = c.box_id,
                        "motion started"
                    );
                    started + motion.duration(kind_of(&c))
                } else {
                    started
                };
                pending.push((due, c, a));
            }
            let now = Instant::now();
            let mut k = 0;
            while k < pending.len() {
                if pending[k].0 > now {
                    k += 1;
                    continue;
                }
                let (_, c, a) = pending.remove(k);
                let step = ack_action(clock, &acks, c, a)?;
                wake.notify();
                recorder.event(&step)?;
                got.push(step);
            }
            Ok(got)
        };
        let wait_ready = |pump: &mut dyn FnMut(&mut BTreeMap<String, bool>) -> Result<()>,
                          ready: &mut BTreeMap<String, bool>,
                          kids: &mut Children|
         -> Result<()> {
            let t = Instant::now();
            while ready.values().any(|r| !r) {
                for (stage, child) in kids.procs.iter_mut() {
                    if !ready[stage]
                        && let Ok(Some(status)) = child.try_wait()
                    {
                        bail!(
                            "the {stage} stage exited ({status}) before it was ready; its error is above"
                        );
                    }
                }
                if t.elapsed() > Duration::from_secs(60) {
                    bail!(
                        "stages not ready after 60 s: {:?}",
                        ready
                            .iter()
                            .filter(|(_, r)| !**r)
                            .map(|(s, _)| s)
                            .collect::<Vec<_>>()
                    );
                }
                if !wake.wait(&node, Duration::from_millis(2)) {
                    return Err(anyhow!(Interrupted));
                }
                pump(ready)?;
            }
            Ok(())
        };
        wait_ready(
            &mut |ready| {
                pump(
                    &mut recorder,
                    &mut rack,
                    ready,
                    None,
                    &mut clock,
                    &mut pending,
                )
                .map(|_| ())
            },
            &mut ready,
            &mut kids,
        )?;
        for (order_index, order) in (0u64..).zip(&cfg.orders) {
            let mut attempt = 1u32;
            let mut remaining = order.clone();
            let mut picked: Vec<u32> = Vec::new();
            let h = clock.header(order.id, attempt, &[]);
            let e = clock.event(
                &h,
                "orders",
                Body::OrderReceived {
                    order: order.clone(),
                },
            );
            recorder.event(&e)?;
            let mut parent = e.meta.seq;
            'attempts: loop {
                let mut wh = clock.header(order.id, attempt, &[parent]);
                // The frame to capture: a new one of the simulated rack, or the order's own
                // frame of a folder or recording (the same one again on a retry).
                wh.seq = if frames_source { order_index } else { frame_no };
                frame_no += 1;
                wh.parents[0] = parent;
                let om = order_msg(clock.header(order.id, attempt, &[parent]), &remaining);
                world
                    .send_copy(world_state(rack.as_ref(), shelf, wh, om))
                    .map_err(|e| anyhow!("{e:?}"))?;
                wake.notify();
                // Time since the order last made progress (robot motions can be long).
                let mut t = Instant::now();
                loop {
                    // Sleep until a stage sends something, or the robot's motion under way
                    // ends, or IDLE passed (to watch the children).
                    let now = Instant::now();
                    let max = pending
                        .iter()
                        .map(|p| p.0.saturating_duration_since(now))
                        .min()
                        .unwrap_or(IDLE)
                        .min(IDLE);
                    if !wake.wait(&node, max) {
                        return Err(anyhow!(Interrupted));
                    }
                    let got = pump(
                        &mut recorder,
                        &mut rack,
                        &mut ready,
                        Some((order.id, attempt)),
                        &mut clock,
                        &mut pending,
                    )?;
                    for e in &got {
                        if e.meta.order != order.id || e.meta.attempt != attempt {
                            continue;
                        }
                        t = Instant::now();
                        if let Body::Executed { steps, .. } = &e.body {
                            picked.extend(
                                steps
                                    .iter()
                                    .filter(|s| s.kind == StepKind::Pick)
                                    .map(|s| s.box_id),
                            );
                        }
                        if matches!(e.body, Body::OrderDone { .. } | Body::OrderFailed { .. }) {
                            break 'attempts;
                        }
                        // Fault injection: kill the chosen stage as soon as its input exists.
                        if let Some(c) = &chaos {
                            let before = STAGES.iter().position(|s| *s == c.stage).unwrap_or(1);
                            if c.order == order.id
                                && before > 0
                                && e.meta.stage == STAGES[before - 1]
                            {
                                if let Some(child) = kids.procs.get_mut(&c.stage) {
                                    let _ = child.kill();
                                }
                                chaos = None;
                            }
                        }
                    }
                    // A stage that died: restart it and retry this order.
                    let mut died = None;
                    for (name, child) in kids.procs.iter_mut() {
                        if let Ok(Some(status)) = child.try_wait() {
                            died = Some((name.clone(), status.to_string()));
                            break;
                        }
                    }
                    if let Some((stage, status)) = died {
                        restarts += 1;
                        ready.insert(stage.clone(), false);
                        kids.spawn(&stage)?;
                        wait_ready(
                            &mut |ready| {
                                pump(
                                    &mut recorder,
                                    &mut rack,
                                    ready,
                                    None,
                                    &mut clock,
                                    &mut pending,
                                )
                                .map(|_| ())
                            },
                            &mut ready,
                            &mut kids,
                        )?;
                        attempt += 1;
                        // Targets already picked are not picked again.
                        remaining.targets.retain(|t| !picked.contains(t));
                        let h = clock.header(order.id, attempt, &[parent]);
                        let e = clock.event(
                            &h,
                            "pipeline",
                            Body::StageRestarted {
                                stage,
                                status,
                                retry_attempt: attempt,
                                retry: remaining.clone(),
                            },
                        );
                        recorder.event(&e)?;
                        parent = e.meta.seq;
                        continue 'attempts;
                    }
                    if t.elapsed() > Duration::from_secs(120) {
                        bail!("order {} made no progress in 120 s", order.id);
                    }
                }
            }
        }
        Ok(())
    })();
    kids.stop_all();
    // Actions the rack carried out whose motion a stop cut short are still logged.
    for (_, c, a) in pending.drain(..) {
        let step = ack_action(&mut clock, &acks, c, a)?;
        recorder.event(&step)?;
    }
    let count = recorder.finish()?;
    tracing::debug!(messages = count, "recording finished");
    let interrupted = match result {
        Ok(()) => false,
        Err(e) if e.is::<Interrupted>() => true,
        Err(e) => return Err(e),
    };
    Ok(ProcRun {
        recording: record.to_path_buf(),
        restarts,
        interrupted,
    })
}
