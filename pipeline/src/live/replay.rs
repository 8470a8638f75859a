//! Replay: the recorded frames and orders through the current stages, in process, every
//! decision compared with the recording.

use std::sync::Arc;

use anyhow::{Context, Result, bail};
use image::RgbImage;
use rayon::prelude::*;
use stackpick_capture::stage::Captured;
use stackpick_capture::{Camera, Frame};
use stackpick_schemas::events::{Body, Event, FrameSource, Order, StageId};
use stackpick_stage::{Ctx, Stage};

use super::record::Recording;
use crate::flow::build::{DecisionSettings, Decisions};
use crate::flow::state::RunState;

/// Relative tolerance on numbers when comparing decisions (verdicts, ids and plans compare
/// exactly): ONNX Runtime may pick other kernels on another CPU.
pub const FLOAT_TOLERANCE: f64 = 1e-6;

/// One difference between the recording and now.
#[derive(Debug, Clone, PartialEq)]
pub struct Diff {
    pub order: u64,
    pub stage: String,
    pub recorded: String,
    pub now: String,
    /// The differing fields, `path: recorded → now`.
    pub fields: Vec<String>,
}

/// What a replay found.
#[derive(Debug, Default)]
pub struct ReplayReport {
    pub orders: usize,
    /// Orders the recording holds no outcome for (stopped or cut off mid-order).
    pub incomplete_orders: Vec<u64>,
    pub decisions: usize,
    pub diffs: Vec<Diff>,
}

/// The recorded settings of the decision side.
pub fn settings(rec: &Recording) -> Result<&Body> {
    rec.events
        .iter()
        .map(|e| &e.body)
        .find(|b| matches!(b, Body::RunStarted { .. }))
        .context("the recording has no run_started event: it was not written by `stackpick run`")
}

/// The frame number and calibrated camera of a `frame_captured` event.
pub(crate) fn captured(b: &Body) -> Option<(u64, Camera)> {
    match b {
        Body::FrameCaptured {
            frame,
            width,
            height,
            f_px,
            cam_pos,
            yaw,
            pitch,
            ..
        } => Some((
            *frame,
            Camera {
                width: *width,
                height: *height,
                f_px: *f_px,
                pos: *cam_pos,
                yaw: *yaw,
                pitch: *pitch,
            },
        )),
        _ => None,
    }
}

/// Every recorded frame (with its instance ids and camera), in frame order.
pub fn frames_of(rec: &Recording) -> Result<Vec<Frame>> {
    let mut out = Vec::new();
    for (frame, camera) in rec.events.iter().filter_map(|e| captured(&e.body)) {
        let Some(image) = rec.frames.get(&frame) else {
            continue;
        };
        out.push(Frame {
            seq: frame,
            image: (**image).clone(),
            instance_ids: rec.ids.get(&frame).map(|v| (**v).clone()),
            depth_mm: rec.depth.get(&frame).map(|v| (**v).clone()),
            camera,
        });
    }
    out.sort_by_key(|f| f.seq);
    out.dedup_by_key(|f| f.seq);
    Ok(out)
}

/// The decision side as recorded, with the planner and assessor optionally replaced.
pub fn decision_settings(
    rec: &Recording,
    planner: Option<&str>,
    assessor: Option<&str>,
) -> Result<DecisionSettings> {
    let Body::RunStarted {
        shelf,
        friction,
        segmenter,
        assessor: a,
        members,
        planner: p,
        noise_m,
        drag_share,
        max_simulations,
        ..
    } = settings(rec)?
    else {
        unreachable!("settings returns run_started")
    };
    let d = DecisionSettings {
        segmenter: segmenter.clone(),
        // The model is not recorded: the committed one (a `yolo` run cannot be replayed).
        segmenter_model: None,
        assessor: assessor.unwrap_or(a).to_owned(),
        members: members.clone(),
        planner: planner.unwrap_or(p).to_owned(),
        noise_m: *noise_m,
        shelf: *shelf,
        friction: *friction,
        drag_share: *drag_share,
        max_simulations: *max_simulations,
    };
    // Unknown names fail here, before any order.
    d.decisions()?;
    Ok(d)
}

/// Same decision? Floats within `tol`, everything else exactly.
fn same(a: &serde_json::Value, b: &serde_json::Value, tol: f64) -> bool {
    use serde_json::Value::*;
    match (a, b) {
        (Number(x), Number(y)) => match (x.as_f64(), y.as_f64()) {
            (Some(x), Some(y)) => (x - y).abs() <= tol * (1.0 + x.abs().max(y.abs())),
            _ => x == y,
        },
        (Array(x), Array(y)) => x.len() == y.len() && x.iter().zip(y).all(|(x, y)| same(x, y, tol)),
        (Object(x), Object(y)) => {
            x.len() == y.len()
                && x.iter()
                    .all(|(k, v)| y.get(k).is_some_and(|w| same(v, w, tol)))
        }
        _ => a == b,
    }
}

fn compare(
    report: &mut ReplayReport,
    order: u64,
    stage: &str,
    rec_body: Option<&Body>,
    now: Option<Body>,
) {
    if rec_body.is_none() && report.incomplete_orders.contains(&order) {
        // The recording stops before this stage (stopped by a signal or cut off).
        return;
    }
    report.decisions += 1;
    let (r, n) = (
        rec_body.map(|b| serde_json::to_value(b).expect("json")),
        now.as_ref().map(|b| serde_json::to_value(b).expect("json")),
    );
    let equal = match (&r, &n) {
        (Some(a), Some(b)) => same(a, b, FLOAT_TOLERANCE),
        (None, None) => true,
        _ => false,
    };
    if !equal {
        let mut fields = Vec::new();
        if let (Some(a), Some(b)) = (&r, &n) {
            paths("", a, b, &mut fields);
        }
        report.diffs.push(Diff {
            order,
            stage: stage.to_owned(),
            recorded: r
                .map(|v| v.to_string())
                .unwrap_or_else(|| "(nothing)".into()),
            now: n
                .map(|v| v.to_string())
                .unwrap_or_else(|| "(nothing)".into()),
            fields,
        });
    }
}

/// The fields where two values differ: `path: recorded → now`.
fn paths(at: &str, a: &serde_json::Value, b: &serde_json::Value, out: &mut Vec<String>) {
    use serde_json::Value::*;
    if same(a, b, FLOAT_TOLERANCE) {
        return;
    }
    match (a, b) {
        (Object(x), Object(y)) => {
            let mut keys: Vec<&std::string::String> = x.keys().chain(y.keys()).collect();
            keys.sort();
            keys.dedup();
            for k in keys {
                let p = if at.is_empty() {
                    k.clone()
                } else {
                    format!("{at}.{k}")
                };
                match (x.get(k), y.get(k)) {
                    (Some(v), Some(w)) => paths(&p, v, w, out),
                    (v, w) => out.push(format!(
                        "{p}: {} → {}",
                        v.map(|v| v.to_string())
                            .unwrap_or_else(|| "(absent)".into()),
                        w.map(|v| v.to_string())
                            .unwrap_or_else(|| "(absent)".into())
                    )),
                }
            }
        }
        (Array(x), Array(y)) if x.len() == y.len() => {
            for (i, (v, w)) in x.iter().zip(y).enumerate() {
                paths(&format!("{at}[{i}]"), v, w, out);
            }
        }
        _ => out.push(format!("{at}: {a} → {b}")),
    }
}

/// Replays every order of `rec` through the decision stages `settings` make.
pub fn replay(rec: &Recording, settings: &DecisionSettings) -> Result<ReplayReport> {
    let state = RunState::fold(&rec.events);
    let orders: Vec<Order> = rec
        .events
        .iter()
        .filter_map(|e| match &e.body {
            Body::OrderReceived { order } => Some(order.clone()),
            _ => None,
        })
        .collect();
    // Orders are independent given their recorded frames: replay them in parallel, each
    // worker with its own stages.
    let parts: Vec<ReplayReport> = orders
        .into_par_iter()
        .map_init(
            || settings.decisions(),
            |d, o| match d {
                Ok(d) => replay_order(rec, &state, d, o),
                Err(e) => Err(anyhow::anyhow!("{e:#}")),
            },
        )
        .collect::<Result<_>>()?;
    let mut report = ReplayReport::default();
    for p in parts {
        report.orders += p.orders;
        report.decisions += p.decisions;
        report.diffs.extend(p.diffs);
        report.incomplete_orders.extend(p.incomplete_orders);
    }
    Ok(report)
}

/// Replays one order.
fn replay_order(
    rec: &Recording,
    state: &RunState,
    d: &mut Decisions,
    order: Order,
) -> Result<ReplayReport> {
    let mut report = ReplayReport {
        orders: 1,
        ..Default::default()
    };
    // The attempt that counts (earlier ones were given up after a crash).
    let folded = state.order(order.id);
    let last = folded.map_or(1, |o| o.attempt);
    let events: Vec<&Event> = rec
        .events
        .iter()
        .filter(|e| e.meta.order == order.id && e.meta.attempt == last)
        .collect();
    // A retry sends the order without the targets already picked.
    let order = events
        .iter()
        .find_map(|e| match &e.body {
            Body::StageRestarted { retry, .. } | Body::OrderReplanned { retry, .. } => {
                Some(retry.clone())
            }
            _ => None,
        })
        .unwrap_or(order);
    if !folded.is_some_and(|o| o.finished) {
        report.incomplete_orders.push(order.id);
    }
    let Some((frame_no, cam)) = events.iter().find_map(|e| captured(&e.body)) else {
        return Ok(report);
    };
    // Where the rack's warehouse system pointed at the targets in the frame (for a segmenter
    // that sees pixels): the order the segment stage was given.
    let pointed = events.iter().find_map(|e| match &e.body {
        Body::FrameCaptured { pointed, .. } if !pointed.is_empty() => Some(pointed.clone()),
        _ => None,
    });
    let order = match pointed {
        Some(pixels) => Order {
            targets: vec![],
            pixels,
            ..order
        },
        None => order,
    };
    let (w, h) = (cam.width, cam.height);
    let Some(image) = rec.frames.get(&frame_no) else {
        if rec.truncated {
            // Cut off before the frame was written: nothing of this order to replay.
            if !report.incomplete_orders.contains(&order.id) {
                report.incomplete_orders.push(order.id);
            }
            return Ok(report);
        }
        bail!(
            "order {}: frame {frame_no} is not in the recording",
            order.id
        );
    };
    if image.width() != w || image.height() != h {
        bail!(
            "order {}: frame {frame_no} is {}×{} but its event says {w}×{h}",
            order.id,
            image.width(),
            image.height()
        );
    }
    let captured = Captured {
        order: order.clone(),
        source: FrameSource::Recording,
        frame: Frame {
            seq: frame_no,
            image: (**image).clone(),
            instance_ids: rec.ids.get(&frame_no).map(|v| (**v).clone()),
            depth_mm: rec.depth.get(&frame_no).map(|v| (**v).clone()),
            camera: cam,
        },
    };
    decide(&mut report, d, &events, rec, &captured);
    twin_checks(&mut report, d, &events, rec, cam)?;
    Ok(report)
}

/// The twin's checks of the attempt, again: its frames before and after each step segmented
/// by the current segmenter, the step predicted in a fresh rapier world of the wall seen
/// before it, the prediction compared with the wall seen after — each `pick_checked` compared
/// with the recorded one (all but `check_ms`, a timing).
/// The frames before and after a step of order `id` as the twin saw them: as recorded, or
/// brought to the exposure of the plan's frame `plan_frame` (the twin's `plan_exposure`).
fn twin_frames(
    rec: &Recording,
    id: u64,
    (before, after): (u64, u64),
    plan_frame: Option<u64>,
) -> Result<(Arc<RgbImage>, Arc<RgbImage>)> {
    let reference = match plan_frame {
        Some(p) => Some(stackpick_capture::exposure_grid(
            rec.frames.get(&p).with_context(|| {
                format!(
                    "order {id}: the plan's frame {p}, whose exposure the twin saw its frames \
                     at, is not in the recording"
                )
            })?,
        )),
        None => None,
    };
    let seen = |frame: u64| -> Result<Arc<RgbImage>> {
        let image = rec.frames.get(&frame).with_context(|| {
            format!("order {id}: the twin's frame {frame} is not in the recording")
        })?;
        let matched = match &reference {
            Some(r) => stackpick_watch::at_exposure_of(r, image)
                .with_context(|| format!("order {id}: the twin's frame {frame}"))?,
            None => None,
        };
        Ok(matched.map_or_else(|| image.clone(), |(m, _)| Arc::new(m)))
    };
    Ok((seen(before)?, seen(after)?))
}

fn twin_checks(
    report: &mut ReplayReport,
    d: &Decisions,
    events: &[&Event],
    rec: &Recording,
    cam: Camera,
) -> Result<()> {
    for e in events {
        let Body::PickChecked {
            step,
            kind,
            box_id,
            at,
            tolerance_m,
            single_edge_tolerance_m,
            frame_before,
            frame_after,
            pull_m_s,
            check_ms,
            pixel_check,
            camera_frame,
            plan_exposure,
            pulled_size,
            ..
        } = &e.body
        else {
            continue;
        };
        let id = e.meta.order;
        if rec.truncated
            && !(rec.frames.contains_key(frame_before) && rec.frames.contains_key(frame_after))
        {
            // Cut off before the twin's frames were written: nothing more of this order.
            if !report.incomplete_orders.contains(&id) {
                report.incomplete_orders.push(id);
            }
            return Ok(());
        }
        let (seen_before, seen_after) = twin_frames(
            rec,
            id,
            (*frame_before, *frame_after),
            plan_exposure.then_some(*camera_frame),
        )?;
        let faces_of = |frame: u64, image: &RgbImage| -> Result<Vec<stackpick_schemas::FaceRect>> {
            let f = Frame {
                seq: frame,
                image: image.clone(),
                instance_ids: rec.ids.get(&frame).map(|v| (**v).clone()),
                depth_mm: None,
                camera: cam,
            };
            let seg = d
                .segment
                .segmenter
                .segment(&f)
                .map_err(|e| anyhow::anyhow!("order {id}: the twin's frame {frame}: {e}"))?;
            Ok(seg.detections.iter().map(|d| d.face).collect())
        };
        let before = faces_of(*frame_before, &seen_before)?;
        let observed = faces_of(*frame_after, &seen_after)?;
        let tol = stackpick_watch::Tolerance {
            edge_m: *tolerance_m,
            single_edge_m: *single_edge_tolerance_m,
        };
        let world = stackpick_watch::WorldModel {
            shelf: d.plan.shelf,
            friction: d.plan.friction,
            noise_m: d.plan.noise_m,
            pull: (*pull_m_s > 0.0).then(|| stackpick_twin::Pull::picking(*pull_m_s)),
        };
        let prediction = match at {
            Some(at) => stackpick_watch::predict(&before, at, &world, tol),
            None => stackpick_watch::Prediction {
                face: None,
                faces: before.clone(),
                moved: vec![],
                clear: vec![],
                fallen: vec![],
            },
        };
        let pixels = pixel_check.map(|p| {
            (
                p,
                stackpick_watch::StepFrames {
                    cam: &cam,
                    before: &seen_before,
                    after: &seen_after,
                    depth: rec
                        .depth
                        .get(frame_before)
                        .zip(rec.depth.get(frame_after))
                        .map(|(a, b)| (a.as_slice(), b.as_slice())),
                },
            )
        });
        let compared = stackpick_watch::check_step(
            &before,
            &prediction,
            &observed,
            &tol,
            at.as_ref(),
            pixels,
            world.shelf.depth,
            *pulled_size,
        );
        let check = stackpick_watch::stage::Check {
            step: *step,
            kind: *kind,
            box_id: *box_id,
            at: *at,
            prediction,
            compared,
            tolerance: tol,
            frame_before: *frame_before,
            frame_after: *frame_after,
            camera_frame: *camera_frame,
            pull_m_s: *pull_m_s,
            observed,
            check_ms: *check_ms,
            pixel_check: *pixel_check,
            plan_exposure: *plan_exposure,
            pulled_size: *pulled_size,
        };
        let now = stackpick_watch::stage::checked_event(&check);
        compare(report, id, "twin", Some(&e.body), Some(now));
    }
    Ok(())
}

/// The first event of `events` whose body `pred` picks.
fn recorded<'a>(events: &[&'a Event], pred: fn(&Body) -> bool) -> Option<&'a Body> {
    events.iter().find(|e| pred(&e.body)).map(|e| &e.body)
}

/// Runs the decision stages on one recorded frame and compares each decision (a stage that
/// fails now is compared as the failure event it would record).
fn decide(
    report: &mut ReplayReport,
    d: &mut Decisions,
    events: &[&Event],
    rec: &Recording,
    captured: &Captured,
) {
    let id = captured.order.id;
    let frame_no = captured.frame.seq;
    let mut ctx = Ctx {
        order: id,
        attempt: 1,
        robot: None,
        plant: None,
    };
    let failure = |stage: StageId, error: String| Body::OrderFailed { stage, error };
    let seg = match d.segment.process(&mut ctx, captured) {
        Ok(s) => s,
        Err(e) => {
            let rec_fail = recorded(events, |b| matches!(b, Body::OrderFailed { .. }));
            let now = failure(StageId::Segment, e.message);
            compare(report, id, "segment", rec_fail, Some(now));
            return;
        }
    };
    let [segmented] = &d.segment.events(&seg)[..] else {
        unreachable!("segment records one event")
    };
    let rec_seg = recorded(events, |b| matches!(b, Body::Segmented { .. }));
    compare(report, id, "segment", rec_seg, Some(segmented.clone()));
    let Ok(comp) = d.complement.process(&mut ctx, &seg) else {
        unreachable!("the complement stage does not fail")
    };
    if let Some(img) = rec.complements.get(&frame_no) {
        report.decisions += 1;
        if **img != comp.image {
            let differ = img
                .pixels()
                .zip(comp.image.pixels())
                .filter(|(a, b)| a != b)
                .count();
            report.diffs.push(Diff {
                fields: vec![format!("image: {differ} pixels differ")],
                order: id,
                stage: "complement".into(),
                recorded: format!("image {}×{}", img.width(), img.height()),
                now: format!(
                    "image {}×{}, {differ} pixels differ",
                    comp.image.width(),
                    comp.image.height()
                ),
            });
        }
    }
    let rec_cls = recorded(events, |b| matches!(b, Body::Classified { .. }));
    let cls = match d.classify.process(&mut ctx, &comp) {
        Ok(c) => c,
        Err(e) => {
            let now = failure(StageId::Classify, e.message);
            compare(report, id, "classify", rec_cls, Some(now));
            return;
        }
    };
    let now = d.classify.events(&cls).into_iter().next();
    compare(report, id, "classify", rec_cls, now);
    let planned = match d.plan.process(&mut ctx, &cls) {
        Ok(p) => d.plan.events(&p).into_iter().next(),
        Err(e) => Some(failure(StageId::Plan, e.message)),
    };
    let rec_plan = recorded(events, |b| matches!(b, Body::Planned { .. }));
    compare(report, id, "plan", rec_plan, planned);
}
