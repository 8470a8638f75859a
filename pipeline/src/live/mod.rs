//! The live pipeline: capture → segment → complement → classify → plan → execute, in one
//! process over crossbeam channels (this module) or as separate processes (later), with every
//! event recorded to MCAP (`record`) and replayable (`replay`).
//!
//! The stage steps ([`Steps`]) are the same in both transports and in replay: each takes the
//! previous stage's output and returns its own, calling the stage crates' library functions.

pub mod config;
pub mod record;
pub mod replay;
pub mod viewer;

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread;
use std::time::Instant;

use anyhow::{Context, Result};
use crossbeam_channel::unbounded;
use image::RgbImage;
use stackpick_capture::{Camera, Frame, SimRack, read_dir_frames};
use stackpick_classify::{Assessment, Complement, StabilityAssessor};
use stackpick_complement::{Face, RenderConfig, render_complement};
use stackpick_execute::{Motion, Robot, SimRobot, execute};
use stackpick_plan::{Planner, Wall};
use stackpick_schemas::events::{Body, EVENT_SCHEMA_VERSION, Event, Meta, Order, StepResult};
use stackpick_schemas::{FaceRect, Plan, Shelf, StepKind};
use stackpick_segment::{Segmentation, Segmenter, box_at};

pub use config::RunConfig;
use record::{Recorder, Topic};

/// A stage that failed for one order: the order stops there, the rest keeps running.
#[derive(Debug, Clone, PartialEq)]
pub struct StageFailure {
    pub stage: &'static str,
    pub error: String,
}

impl StageFailure {
    /// The `order_failed` event that records it.
    pub fn body(&self) -> Body {
        Body::OrderFailed {
            stage: self.stage.to_owned(),
            error: self.error.clone(),
        }
    }
}

/// What the segment stage passes on.
#[derive(Debug, Clone)]
pub struct Segmented {
    pub seg: Segmentation,
    pub faces: Vec<FaceRect>,
    pub targets: Vec<u32>,
}

/// What the complement stage passes on.
#[derive(Debug, Clone)]
pub struct Complemented {
    pub faces_left: Vec<FaceRect>,
    /// The targets' faces: the assessors take the wall seen standing with them as evidence.
    pub removed: Vec<FaceRect>,
    pub image: RgbImage,
}

/// The decision side's stage functions with their settings.
pub struct Steps {
    pub segmenter: Segmenter,
    pub assessor: Arc<dyn StabilityAssessor>,
    pub planner: Box<dyn Planner>,
    pub render: RenderConfig,
    /// Error expected on each face edge (m), for the assessors and the planner.
    pub noise_m: f64,
    pub shelf: Shelf,
    pub friction: f64,
}

impl Steps {
    pub fn segment(&self, frame: &Frame, order: &Order) -> Result<Segmented, StageFailure> {
        let fail = |error: String| StageFailure {
            stage: "segment",
            error,
        };
        let seg = self
            .segmenter
            .segment(frame)
            .map_err(|e| fail(e.to_string()))?;
        let faces: Vec<FaceRect> = seg.detections.iter().map(|d| d.face).collect();
        let mut targets = Vec::new();
        for &t in &order.targets {
            if !faces.iter().any(|f| f.id == t) {
                let mut ids: Vec<u32> = faces.iter().map(|f| f.id).collect();
                ids.sort_unstable();
                return Err(fail(format!(
                    "order {}: target box {t} is not in frame {} (boxes seen: {ids:?})",
                    order.id, frame.seq
                )));
            }
            targets.push(t);
        }
        for &[u, v] in &order.pixels {
            match box_at(&seg, u, v) {
                Some(id) => targets.push(id),
                None => {
                    return Err(fail(format!(
                        "order {}: pixel ({u}, {v}) of frame {} shows no box",
                        order.id, frame.seq
                    )));
                }
            }
        }
        targets.sort_unstable();
        targets.dedup();
        if targets.is_empty() {
            return Err(fail(format!("order {} names no target", order.id)));
        }
        Ok(Segmented {
            seg,
            faces,
            targets,
        })
    }

    pub fn complement(&self, s: &Segmented) -> Complemented {
        let (removed, faces_left): (Vec<FaceRect>, Vec<FaceRect>) =
            s.faces.iter().partition(|f| s.targets.contains(&f.id));
        let f: Vec<Face> = faces_left.iter().copied().map(Face::from).collect();
        Complemented {
            image: render_complement(&f, &self.render, 0),
            faces_left,
            removed,
        }
    }

    pub fn classify(&self, c: &Complemented) -> Result<Assessment, StageFailure> {
        self.assessor
            .assess(&Complement {
                faces: c.faces_left.clone(),
                removed: c.removed.clone(),
                shelf: self.shelf,
                friction: self.friction,
                noise_m: self.noise_m,
                image: self.assessor.needs_image().then(|| c.image.clone()),
            })
            .map_err(|e| StageFailure {
                stage: "classify",
                error: e.to_string(),
            })
    }

    pub fn plan(&self, s: &Segmented) -> Result<Plan, StageFailure> {
        self.planner
            .plan(
                &Wall {
                    faces: s.faces.clone(),
                    shelf: self.shelf,
                    friction: self.friction,
                    noise_m: self.noise_m,
                },
                &s.targets,
            )
            .map_err(|e| StageFailure {
                stage: "plan",
                error: e.to_string(),
            })
    }
}

/// Assigns event sequence numbers and stamps.
pub struct Clock {
    seq: AtomicU64,
    start: Instant,
}

impl Default for Clock {
    fn default() -> Self {
        Self {
            seq: AtomicU64::new(1),
            start: Instant::now(),
        }
    }
}

impl Clock {
    pub fn event(&self, stage: &str, order: u64, parents: &[u64], body: Body) -> Event {
        Event {
            meta: Meta {
                schema_version: EVENT_SCHEMA_VERSION,
                seq: self.seq.fetch_add(1, Ordering::SeqCst),
                stamp_ns: self.start.elapsed().as_nanos() as u64,
                order,
                attempt: 1,
                parents: parents.to_vec(),
                stage: stage.to_owned(),
            },
            body,
        }
    }
}

/// What goes to the recorder.
pub enum Record {
    Event(Event),
    Image {
        topic: Topic,
        seq: u32,
        stamp_ns: u64,
        image: Arc<RgbImage>,
    },
    Ids {
        seq: u32,
        stamp_ns: u64,
        width: u32,
        height: u32,
        ids: Arc<Vec<u16>>,
    },
}

/// The body of a `frame_captured` event for a frame.
pub fn frame_event(frame: &Frame, source: &str) -> Body {
    Body::FrameCaptured {
        frame: frame.seq,
        width: frame.image.width(),
        height: frame.image.height(),
        source: source.to_owned(),
        f_px: frame.camera.f_px,
        cam_pos: frame.camera.pos,
        yaw: frame.camera.yaw,
        pitch: frame.camera.pitch,
    }
}

/// The `segmented`, `classified` and `planned` bodies: the decisions replay compares.
pub fn segmented_body(s: &Segmented) -> Body {
    Body::Segmented {
        frame: s.seg.frame_seq,
        segmenter: s.seg.segmenter.to_owned(),
        oracle: s.seg.oracle,
        faces: s.faces.clone(),
        targets: s.targets.clone(),
    }
}

pub fn classified_body(name: &str, a: &Assessment) -> Body {
    Body::Classified {
        assessor: name.to_owned(),
        stable: a.stable,
        p_stable: a.p_stable,
        explanation: a.explanation.as_ref().map(|e| e.reason.clone()),
    }
}

/// The `executed` and `order_done` bodies of an execution.
pub fn executed_bodies(x: &stackpick_execute::Executed) -> (Body, Body) {
    let steps: Vec<StepResult> = x
        .steps
        .iter()
        .map(|s| StepResult {
            kind: s.kind,
            box_id: s.box_id,
            moved: s.moved.clone(),
        })
        .collect();
    let of = |k: StepKind| -> Vec<u32> {
        steps
            .iter()
            .filter(|s| s.kind == k)
            .map(|s| s.box_id)
            .collect()
    };
    let done = Body::OrderDone {
        picked: of(StepKind::Pick),
        set_aside: of(StepKind::SetAside),
    };
    (
        Body::Executed {
            steps,
            collapsed_at: x.collapsed_at,
        },
        done,
    )
}

/// Where the frames of `run_in_process` come from.
pub enum Source {
    /// The simulated rack: frames of its world, and a simulated robot acting on it with these
    /// motion times.
    Sim(Box<SimRack>, Motion),
    /// Frames from a folder (`dir`) or a recording (`recording`), one per order; there is no
    /// robot (a dry run: steps are recorded, nothing moves).
    Frames {
        name: &'static str,
        frames: Vec<Frame>,
    },
}

/// Frames of a `dir` or `recording` source, with the shelf and friction the decisions assume.
pub struct LoadedFrames {
    pub name: &'static str,
    pub frames: Vec<Frame>,
    pub shelf: Shelf,
    pub friction: f64,
}

/// The frames of the config's source, or None for the simulated rack (`sim`).
pub fn load_frames(c: &RunConfig) -> Result<Option<LoadedFrames>> {
    match c.rack.source.as_str() {
        "recording" => {
            let path = c.rack.path.as_ref().context("[rack] path")?;
            let rec = record::read(path)?;
            let (shelf, friction) = recorded_context(&rec)?;
            Ok(Some(LoadedFrames {
                name: "recording",
                frames: replay::frames_of(&rec)?,
                shelf,
                friction,
            }))
        }
        "dir" => {
            let scene = c.scene()?;
            let cam = Camera::facing(
                scene.shelf.width,
                scene.shelf.height,
                c.camera.width,
                c.camera.height,
            );
            let dir = c.rack.path.as_ref().context("[rack] path")?;
            Ok(Some(LoadedFrames {
                name: "dir",
                frames: read_dir_frames(dir, cam)?,
                shelf: scene.shelf,
                friction: scene.friction,
            }))
        }
        _ => Ok(None),
    }
}

/// The shelf and friction the decision stages assume: the simulated or configured wall's, or
/// the recording's settings.
pub fn decision_context(c: &RunConfig) -> Result<(Shelf, f64)> {
    if c.rack.source == "recording" {
        let path = c.rack.path.as_ref().context("[rack] path")?;
        return recorded_context(&record::read(path)?);
    }
    let scene = c.scene()?;
    Ok((scene.shelf, scene.friction))
}

/// The shelf and friction a recording's decisions were made with.
fn recorded_context(rec: &record::Recording) -> Result<(Shelf, f64)> {
    let Body::RunStarted {
        shelf, friction, ..
    } = replay::settings(rec)?
    else {
        unreachable!("settings returns run_started")
    };
    Ok((*shelf, *friction))
}

impl OrderSummary {
    fn failed(order: u64, why: String) -> Self {
        Self {
            order,
            targets: vec![],
            stable: None,
            p_stable: None,
            set_aside: vec![],
            picked: vec![],
            refused: false,
            collapsed: false,
            failed: Some(why),
            explanation: None,
            finished: true,
        }
    }
}

/// In flight between stages, in one process.
struct Job {
    order: Order,
    frame: Arc<Frame>,
    /// Sequence number of the latest event of this order.
    last: u64,
    seg: Option<Segmented>,
    comp: Option<Complemented>,
    verdict: Option<(bool, f64)>,
    plan: Option<Plan>,
}

/// The summary of one order, as printed by `run` and `demo`.
#[derive(Debug, Clone, serde::Serialize)]
pub struct OrderSummary {
    pub order: u64,
    pub targets: Vec<u32>,
    pub stable: Option<bool>,
    pub p_stable: Option<f64>,
    pub set_aside: Vec<u32>,
    pub picked: Vec<u32>,
    pub refused: bool,
    pub collapsed: bool,
    pub failed: Option<String>,
    pub explanation: Option<String>,
    /// The order reached its end (done or failed).
    #[serde(default)]
    pub finished: bool,
}

/// A stage thread of the in-process graph: `decide` makes the stage's decision for a job
/// (storing it in the job) and returns the event that records it; the job then goes on to
/// `next`. A failure is recorded and ends the order there.
fn decision_thread(
    stage: &'static str,
    rx: crossbeam_channel::Receiver<Job>,
    next: crossbeam_channel::Sender<Job>,
    (clock, rec, fail): (
        Arc<Clock>,
        crossbeam_channel::Sender<Record>,
        impl Fn(&Job, StageFailure) + Send + 'static,
    ),
    decide: impl Fn(&mut Job) -> Result<Body, StageFailure> + Send + 'static,
) -> thread::JoinHandle<()> {
    thread::spawn(move || {
        for mut job in rx {
            match decide(&mut job) {
                Ok(body) => {
                    let e = clock.event(stage, job.order.id, &[job.last], body);
                    job.last = e.meta.seq;
                    rec.send(Record::Event(e)).ok();
                    if next.send(job).is_err() {
                        break;
                    }
                }
                Err(f) => fail(&job, f),
            }
        }
    })
}

/// Runs `orders` one after the other through the stages as threads joined by crossbeam
/// channels, the simulated rack and robot at the ends, recording everything to `recorder`.
pub fn run_in_process(
    source: Source,
    steps: Steps,
    started: Body,
    orders: Vec<Order>,
    recorder: Recorder,
) -> Result<Vec<OrderSummary>> {
    let (rack, frames, source_name, motion) = match source {
        Source::Sim(r, m) => (Some(Arc::new(Mutex::new(*r))), None, "sim", m),
        Source::Frames { name, frames } => (
            None,
            Some(Arc::new(Mutex::new(
                frames
                    .into_iter()
                    .collect::<std::collections::VecDeque<Frame>>(),
            ))),
            name,
            Motion::instant(),
        ),
    };
    let clock = Arc::new(Clock::default());
    let steps = Arc::new(steps);
    let (rec_tx, rec_rx) = unbounded::<Record>();
    rec_tx
        .send(Record::Event(clock.event("pipeline", 0, &[], started)))
        .ok();
    let recorder_thread = thread::spawn(move || recorder.run(rec_rx));
    let (cap_tx, cap_rx) = unbounded::<Order>();
    let (seg_tx, seg_rx) = unbounded::<Job>();
    let (comp_tx, comp_rx) = unbounded::<Job>();
    let (cls_tx, cls_rx) = unbounded::<Job>();
    let (plan_tx, plan_rx) = unbounded::<Job>();
    let (exe_tx, exe_rx) = unbounded::<Job>();
    let (done_tx, done_rx) = unbounded::<OrderSummary>();
    let latest_frame = Arc::new(AtomicU64::new(0));

    let mut handles = Vec::new();
    // capture
    {
        let (rack, frames, clock, rec, latest, done) = (
            rack.clone(),
            frames.clone(),
            clock.clone(),
            rec_tx.clone(),
            latest_frame.clone(),
            done_tx.clone(),
        );
        handles.push(thread::spawn(move || {
            for order in cap_rx {
                let e = clock.event(
                    "orders",
                    order.id,
                    &[],
                    Body::OrderReceived {
                        order: order.clone(),
                    },
                );
                let order_seq = e.meta.seq;
                rec.send(Record::Event(e)).ok();
                let frame = match (&rack, &frames) {
                    (Some(r), _) => r.lock().expect("rack").capture(),
                    (None, Some(f)) => match f.lock().expect("frames").pop_front() {
                        Some(f) => f,
                        None => {
                            let error = format!("the {source_name} source has no more frames");
                            let e = clock.event(
                                "capture",
                                order.id,
                                &[order_seq],
                                Body::OrderFailed {
                                    stage: "capture".into(),
                                    error: error.clone(),
                                },
                            );
                            rec.send(Record::Event(e)).ok();
                            done.send(OrderSummary::failed(order.id, format!("capture: {error}")))
                                .ok();
                            continue;
                        }
                    },
                    (None, None) => unreachable!("a source"),
                };
                latest.store(frame.seq, Ordering::SeqCst);
                let e = clock.event(
                    "capture",
                    order.id,
                    &[order_seq],
                    frame_event(&frame, source_name),
                );
                let stamp = e.meta.stamp_ns;
                let seq = e.meta.seq;
                rec.send(Record::Image {
                    topic: Topic::Frame,
                    seq: frame.seq as u32,
                    stamp_ns: stamp,
                    image: Arc::new(frame.image.clone()),
                })
                .ok();
                if let Some(ids) = &frame.instance_ids {
                    rec.send(Record::Ids {
                        seq: frame.seq as u32,
                        stamp_ns: stamp,
                        width: frame.image.width(),
                        height: frame.image.height(),
                        ids: Arc::new(ids.clone()),
                    })
                    .ok();
                }
                rec.send(Record::Event(e)).ok();
                let job = Job {
                    order,
                    frame: Arc::new(frame),
                    last: seq,
                    seg: None,
                    comp: None,
                    verdict: None,
                    plan: None,
                };
                if seg_tx.send(job).is_err() {
                    break;
                }
            }
        }));
    }
    // A failed order: record it and tell the order source.
    let fail = {
        let (clock, rec, done) = (clock.clone(), rec_tx.clone(), done_tx.clone());
        move |job: &Job, f: StageFailure| {
            let e = clock.event(f.stage, job.order.id, &[job.last], f.body());
            rec.send(Record::Event(e)).ok();
            done.send(OrderSummary {
                order: job.order.id,
                targets: job
                    .seg
                    .as_ref()
                    .map(|s| s.targets.clone())
                    .unwrap_or_default(),
                stable: None,
                p_stable: None,
                set_aside: vec![],
                picked: vec![],
                refused: false,
                collapsed: false,
                failed: Some(format!("{}: {}", f.stage, f.error)),
                explanation: None,
                finished: true,
            })
            .ok();
        }
    };
    // segment, classify, plan: a decision each, recorded as one event, passed on.
    handles.push(decision_thread(
        "segment",
        seg_rx,
        comp_tx,
        (clock.clone(), rec_tx.clone(), fail.clone()),
        {
            let steps = steps.clone();
            move |job: &mut Job| {
                let s = steps.segment(&job.frame, &job.order)?;
                let body = segmented_body(&s);
                job.seg = Some(s);
                Ok(body)
            }
        },
    ));
    // complement
    {
        let (steps, clock, rec) = (steps.clone(), clock.clone(), rec_tx.clone());
        handles.push(thread::spawn(move || {
            for mut job in comp_rx {
                let s = job.seg.as_ref().expect("segmented");
                let c = steps.complement(s);
                let e = clock.event(
                    "complement",
                    job.order.id,
                    &[job.last],
                    Body::ComplementMade {
                        frame: job.frame.seq,
                        targets: s.targets.clone(),
                        faces_left: c.faces_left.len(),
                        width: c.image.width(),
                        height: c.image.height(),
                    },
                );
                rec.send(Record::Image {
                    topic: Topic::Complement,
                    seq: job.frame.seq as u32,
                    stamp_ns: e.meta.stamp_ns,
                    image: Arc::new(c.image.clone()),
                })
                .ok();
                job.last = e.meta.seq;
                rec.send(Record::Event(e)).ok();
                job.comp = Some(c);
                if cls_tx.send(job).is_err() {
                    break;
                }
            }
        }));
    }
    handles.push(decision_thread(
        "classify",
        cls_rx,
        plan_tx,
        (clock.clone(), rec_tx.clone(), fail.clone()),
        {
            let steps = steps.clone();
            move |job: &mut Job| {
                let a = steps.classify(job.comp.as_ref().expect("complement"))?;
                job.verdict = Some((a.stable, a.p_stable));
                Ok(classified_body(steps.assessor.name(), &a))
            }
        },
    ));
    handles.push(decision_thread(
        "plan",
        plan_rx,
        exe_tx,
        (clock.clone(), rec_tx.clone(), fail.clone()),
        {
            let steps = steps.clone();
            move |job: &mut Job| {
                let p = steps.plan(job.seg.as_ref().expect("segmented"))?;
                job.plan = Some(p.clone());
                Ok(Body::Planned {
                    frame: job.frame.seq,
                    plan: p,
                })
            }
        },
    ));
    // execute
    {
        let (rack, clock, rec, fail, latest, done) = (
            rack.clone(),
            clock.clone(),
            rec_tx.clone(),
            fail.clone(),
            latest_frame.clone(),
            done_tx.clone(),
        );
        handles.push(thread::spawn(move || {
            let mut robot: Box<dyn Robot> = match rack {
                Some(rack) => Box::new(SimRobot { rack, motion }),
                None => Box::new(stackpick_execute::DryRun),
            };
            for job in exe_rx {
                let plan = job.plan.as_ref().expect("plan");
                let r = execute(
                    robot.as_mut(),
                    job.order.id,
                    plan,
                    job.frame.seq,
                    latest.load(Ordering::SeqCst),
                );
                match r {
                    Ok(x) => {
                        let (executed, order_done) = executed_bodies(&x);
                        let e = clock.event("execute", job.order.id, &[job.last], executed);
                        let last = e.meta.seq;
                        rec.send(Record::Event(e)).ok();
                        let Body::OrderDone { picked, set_aside } = order_done.clone() else {
                            unreachable!()
                        };
                        let e = clock.event("execute", job.order.id, &[last], order_done);
                        rec.send(Record::Event(e)).ok();
                        done.send(OrderSummary {
                            order: job.order.id,
                            targets: job
                                .seg
                                .as_ref()
                                .map(|s| s.targets.clone())
                                .unwrap_or_default(),
                            stable: job.verdict.map(|v| v.0),
                            p_stable: job.verdict.map(|v| v.1),
                            set_aside,
                            picked,
                            refused: plan.refused,
                            collapsed: x.collapsed_at.is_some(),
                            failed: None,
                            explanation: Some(plan.explanation.clone()),
                            finished: true,
                        })
                        .ok();
                    }
                    Err(e) => fail(
                        &job,
                        StageFailure {
                            stage: "execute",
                            error: e.to_string(),
                        },
                    ),
                }
            }
        }));
    }
    drop(rec_tx);
    drop(done_tx);
    // The order source: one order in flight at a time, so each sees the wall the last left.
    let mut out = Vec::new();
    for order in orders {
        cap_tx.send(order).context("the capture stage stopped")?;
        let s = done_rx.recv().context("the pipeline stopped mid-order")?;
        out.push(s);
    }
    drop(cap_tx);
    drop(fail);
    for h in handles {
        h.join()
            .map_err(|_| anyhow::anyhow!("a stage thread panicked"))?;
    }
    recorder_thread
        .join()
        .map_err(|_| anyhow::anyhow!("the recorder panicked"))??;
    Ok(out)
}

/// The decision side's stages from their names (as in `rack.toml` and `run_started`).
#[allow(clippy::too_many_arguments)]
pub fn build_steps(
    segmenter: &str,
    assessor: &str,
    members: &[String],
    planner: &str,
    noise_m: f64,
    shelf: Shelf,
    friction: f64,
) -> Result<Steps> {
    anyhow::ensure!(
        segmenter == "sim-truth",
        "unknown segmenter {segmenter:?} (only `sim-truth`, a test oracle, exists yet)"
    );
    let a: Arc<dyn StabilityAssessor> = Arc::from(crate::assessors::make(
        assessor,
        None,
        members,
        stackpick_classify::ensemble::Policy::Unanimous,
    )?);
    let Some(planner) = stackpick_plan::planner(planner, a.clone(), Default::default()) else {
        anyhow::bail!(
            "unknown planner {planner:?}; choose one of {:?}",
            stackpick_plan::PLANNERS
        );
    };
    Ok(Steps {
        segmenter: Segmenter::SimTruth,
        assessor: a,
        planner,
        render: RenderConfig::default(),
        noise_m,
        shelf,
        friction,
    })
}

/// The `run_started` event of a config.
pub fn run_started(c: &RunConfig, shelf: Shelf, friction: f64) -> Body {
    Body::RunStarted {
        shelf,
        friction,
        segmenter: c.stages.segmenter.clone(),
        assessor: c.stages.assessor.clone(),
        members: c.stages.members.clone(),
        planner: c.stages.planner.clone(),
        noise_m: c.stages.noise_m,
    }
}

/// The state of every order, folded from the events alone (in sequence order).
pub fn fold(events: &[Event]) -> Vec<OrderSummary> {
    let mut orders: std::collections::BTreeMap<u64, OrderSummary> = Default::default();
    // Only the latest attempt of an order counts (earlier ones were given up after a crash).
    let mut latest: std::collections::BTreeMap<u64, u32> = Default::default();
    for e in events {
        let a = latest.entry(e.meta.order).or_insert(0);
        *a = (*a).max(e.meta.attempt);
    }
    // What the rack itself logged (processes only): every accepted action of every attempt.
    let mut rack_log: std::collections::BTreeMap<u64, (Vec<u32>, Vec<u32>)> = Default::default();
    let mut sorted: Vec<&Event> = events.iter().collect();
    sorted.sort_by_key(|e| e.meta.seq);
    for e in &sorted {
        if let Body::RackStep {
            kind,
            box_id,
            accepted: true,
            ..
        } = &e.body
        {
            let l = rack_log.entry(e.meta.order).or_default();
            match kind {
                StepKind::Pick => l.0.push(*box_id),
                StepKind::SetAside => l.1.push(*box_id),
            }
        }
    }
    for e in sorted {
        if e.meta.attempt != latest[&e.meta.order] && !matches!(e.body, Body::OrderReceived { .. })
        {
            continue;
        }
        let id = e.meta.order;
        let entry = || OrderSummary {
            order: id,
            targets: vec![],
            stable: None,
            p_stable: None,
            set_aside: vec![],
            picked: vec![],
            refused: false,
            collapsed: false,
            failed: None,
            explanation: None,
            finished: false,
        };
        match &e.body {
            Body::OrderReceived { order } => {
                let mut s = entry();
                s.targets = order.targets.clone();
                orders.insert(id, s);
            }
            Body::Segmented { targets, .. } => {
                if let Some(s) = orders.get_mut(&id) {
                    s.targets = targets.clone();
                }
            }
            Body::Classified {
                stable, p_stable, ..
            } => {
                if let Some(s) = orders.get_mut(&id) {
                    s.stable = Some(*stable);
                    s.p_stable = Some(*p_stable);
                }
            }
            Body::Planned { plan, .. } => {
                if let Some(s) = orders.get_mut(&id) {
                    s.refused = plan.refused;
                    s.explanation = Some(plan.explanation.clone());
                }
            }
            Body::Executed { collapsed_at, .. } => {
                if let Some(s) = orders.get_mut(&id) {
                    s.collapsed = collapsed_at.is_some();
                }
            }
            Body::OrderDone { picked, set_aside } => {
                if let Some(s) = orders.get_mut(&id) {
                    // The rack's log holds the actions of earlier attempts too.
                    let (p, a) = rack_log
                        .get(&id)
                        .cloned()
                        .unwrap_or_else(|| (picked.clone(), set_aside.clone()));
                    s.picked = p;
                    s.set_aside = a;
                    s.finished = true;
                }
            }
            Body::OrderFailed { stage, error } => {
                if let Some(s) = orders.get_mut(&id) {
                    s.failed = Some(format!("{stage}: {error}"));
                    s.finished = true;
                }
            }
            Body::RunStarted { .. }
            | Body::FrameCaptured { .. }
            | Body::ComplementMade { .. }
            | Body::StageReady { .. }
            | Body::StageRestarted { .. }
            | Body::RackStep { .. } => {}
        }
    }
    orders.into_values().collect()
}
