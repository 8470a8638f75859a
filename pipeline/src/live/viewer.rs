//! Streaming to rerun: every event and image of a run, as the recorder sees them, drawn so a
//! person can check each decision (`--rerun out/run.rrd` saves a file the viewer opens;
//! `--rerun rerun+http://127.0.0.1:9876/proxy` streams to a running viewer; `stackpick view
//! REC.mcap` turns any recording into the same picture).
//!
//! Everything is derived from the events (the event log is the truth): the camera frame with
//! the segmented front faces on it (targets red, boxes the plan sets aside orange, numbered in
//! plan order; boxes that moved in a collapse magenta), the complement image, the twin's wall in
//! 3-D as the rack's own log changes it (boxes leave when the rack reports them taken), the
//! verdict's probability over time, and a text log line per event.
//!
//! Timelines: `frame` (frame number), `order` (order id) and `run_time` (seconds since the run
//! started, from the event stamps).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow};
use image::RgbImage;
use rerun::{
    Boxes2D, Boxes3D, Color, Image, RecordingStream, RecordingStreamBuilder, Scalars, TextLog,
};
use stackpick_capture::Camera;
use stackpick_schemas::events::{Body, Event};
use stackpick_schemas::{BoxSpec, FaceRect, Shelf, StepKind};

use super::record::Topic;
use crate::flow::state::RunState;

/// The faces are a child of the frame, so the viewer's default view of the frame shows them.
const FACES: &str = "camera/frame/faces";
/// The twin's regions of change no face explains (the pixel check's).
const UNEXPLAINED: &str = "camera/frame/unexplained";

const GREY: [u8; 3] = [150, 160, 170];
const RED: [u8; 3] = [230, 40, 40];
const ORANGE: [u8; 3] = [255, 150, 20];
const MAGENTA: [u8; 3] = [230, 30, 220];

fn color([r, g, b]: [u8; 3]) -> Color {
    Color::from_rgb(r, g, b)
}

/// The faces of one frame and what the decisions made of them.
#[derive(Debug, Default, Clone)]
struct FrameView {
    camera: Option<Camera>,
    faces: Vec<FaceRect>,
    targets: Vec<u32>,
    /// Set-asides in plan order.
    set_aside: Vec<u32>,
    moved: Vec<u32>,
}

/// A rerun stream fed with the run's events and images.
pub struct Viewer {
    rec: RecordingStream,
    shelf: Option<Shelf>,
    frames: BTreeMap<u64, FrameView>,
    /// Frame the current attempt of each order works on.
    order_frame: BTreeMap<(u64, u32), u64>,
    /// The run as the log says so far (the one fold): the wall drawn in 3-D is its boxes —
    /// the rack's own poses where it logs them, else the latest segmentation's faces, less
    /// what was taken since.
    state: RunState,
    logged: u64,
    /// For a file: (name while written, name once finished).
    finished_name: Option<(PathBuf, PathBuf)>,
}

impl Viewer {
    /// `target`: a path ending in `.rrd` (a file the rerun viewer opens) or a
    /// `rerun+http://…/proxy` address of a running viewer.
    pub fn open(target: &str, name: &str) -> Result<Self> {
        let b = RecordingStreamBuilder::new("stackpick").recording_name(name);
        let rec = if target.starts_with("rerun+http://") || target.starts_with("rerun://") {
            b.connect_grpc_opts(target.to_owned())
                .with_context(|| format!("connecting to the rerun viewer at {target}"))?
        } else {
            let path = Path::new(target);
            if path.extension().and_then(|e| e.to_str()) != Some("rrd") {
                return Err(anyhow!(
                    "--rerun {target}: give a file ending in .rrd or a rerun+http://…/proxy address"
                ));
            }
            if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("creating {}", dir.display()))?;
            }
            // Written as `<name>.rrd.partial` and renamed when finished, as the recording is.
            let partial = path.with_extension("rrd.partial");
            let rec = b
                .save(&partial)
                .with_context(|| format!("creating the rerun file {}", partial.display()))?;
            let mut v = Self::on(rec);
            v.finished_name = Some((partial, path.to_path_buf()));
            return Ok(v);
        };
        Ok(Self::on(rec))
    }

    /// A viewer on an existing stream (tests use a memory sink).
    pub fn on(rec: RecordingStream) -> Self {
        Self {
            rec,
            shelf: None,
            frames: BTreeMap::new(),
            order_frame: BTreeMap::new(),
            state: RunState::default(),
            logged: 0,
            finished_name: None,
        }
    }

    /// Messages logged so far.
    pub fn logged(&self) -> u64 {
        self.logged
    }

    fn times(&self, order: u64, ns: u64) {
        self.rec.set_time_sequence("order", order as i64);
        self.rec.set_duration_secs("run_time", ns as f64 / 1e9);
    }

    fn log<A: rerun::AsComponents>(&mut self, path: &str, a: &A) -> Result<()> {
        self.rec
            .log(path, a)
            .with_context(|| format!("logging {path} to rerun"))?;
        self.logged += 1;
        Ok(())
    }

    pub fn image(&mut self, topic: Topic, frame: u64, ns: u64, img: &RgbImage) -> Result<()> {
        self.rec.set_time_sequence("frame", frame as i64);
        self.rec.set_duration_secs("run_time", ns as f64 / 1e9);
        let path = match topic {
            Topic::Frame => "camera/frame",
            Topic::Complement => "complement/image",
        };
        let im = Image::from_rgb24(img.as_raw().clone(), [img.width(), img.height()]);
        self.log(path, &im)
    }

    /// An RGB-D camera's depth image of a frame (mm, 0: no reading), beside the frame.
    pub fn depth(
        &mut self,
        frame: u64,
        ns: u64,
        width: u32,
        height: u32,
        mm: &[u16],
    ) -> Result<()> {
        self.rec.set_time_sequence("frame", frame as i64);
        self.rec.set_duration_secs("run_time", ns as f64 / 1e9);
        let bytes: Vec<u8> = mm.iter().flat_map(|v| v.to_le_bytes()).collect();
        let im = rerun::DepthImage::from_gray16(bytes, [width, height]).with_meter(1000.0);
        self.log("camera/depth", &im)
    }

    pub fn event(&mut self, e: &Event) -> Result<()> {
        self.state.apply(e);
        self.times(e.meta.order, e.meta.stamp_ns);
        let key = (e.meta.order, e.meta.attempt);
        let mut level = TextLog::new(summary(e)).with_level(rerun::TextLogLevel::INFO);
        match &e.body {
            Body::RunStarted { shelf, .. } => self.shelf_drawn(*shelf)?,
            Body::FrameCaptured { .. } => {
                let (frame, camera) = super::replay::captured(&e.body).expect("a frame event");
                self.rec.set_time_sequence("frame", frame as i64);
                self.order_frame.insert(key, frame);
                self.frames.entry(frame).or_default().camera = Some(camera);
                // A new frame: the faces of the last one no longer apply (this frame's are
                // drawn if they are already known, else when its segmentation arrives).
                self.log(FACES, &rerun::Clear::flat())?;
                self.draw(frame)?;
            }
            Body::Segmented {
                frame,
                faces,
                targets,
                ..
            } => {
                self.rec.set_time_sequence("frame", *frame as i64);
                self.order_frame.insert(key, *frame);
                let v = self.frames.entry(*frame).or_default();
                v.faces = faces.clone();
                v.targets = targets.clone();
                v.set_aside.clear();
                v.moved.clear();
                self.draw(*frame)?;
                let faces = faces.clone();
                self.draw_wall(&faces, targets, &[], &[])?;
            }
            Body::Classified { p_stable, .. } => {
                self.log("classify/p_stable", &Scalars::single(*p_stable))?;
            }
            Body::Planned { frame, plan } => {
                self.rec.set_time_sequence("frame", *frame as i64);
                let v = self.frames.entry(*frame).or_default();
                v.set_aside = plan
                    .steps
                    .iter()
                    .filter(|s| s.kind == StepKind::SetAside)
                    .map(|s| s.box_id)
                    .collect();
                let (faces, targets, aside) =
                    (v.faces.clone(), v.targets.clone(), v.set_aside.clone());
                self.draw(*frame)?;
                self.draw_wall(&faces, &targets, &aside, &[])?;
                let text = std::iter::once(format!(
                    "plan for order {} ({}): {}",
                    e.meta.order,
                    plan.planner,
                    if plan.refused { "refused" } else { "accepted" }
                ))
                .chain(plan.steps.iter().enumerate().map(|(i, s)| {
                    format!("  {}. {:?} box {}: {}", i + 1, s.kind, s.box_id, s.reason)
                }))
                .collect::<Vec<_>>()
                .join("\n");
                self.log("plan", &TextLog::new(text))?;
            }
            Body::RackSettled { .. } | Body::RackDisturbed { .. } => {
                self.draw_wall(&[], &[], &[], &[])?;
                if matches!(e.body, Body::RackDisturbed { .. }) {
                    level = level.with_level(rerun::TextLogLevel::WARN);
                }
            }
            Body::RackStep {
                box_id,
                moved,
                accepted,
                ..
            } => {
                if *accepted {
                    self.taken(key, &[*box_id], moved)?;
                }
                if !moved.is_empty() {
                    level = level.with_level(rerun::TextLogLevel::ERROR);
                }
            }
            Body::Executed {
                steps,
                collapsed_at,
            } => {
                // The execute stage's account: all there is in recordings made before the rack
                // logged its steps (schema 1); on newer ones the rack steps already did this.
                let ids: Vec<u32> = steps.iter().map(|s| s.box_id).collect();
                let moved: Vec<u32> = steps.iter().flat_map(|s| s.moved.clone()).collect();
                self.taken(key, &ids, &moved)?;
                if collapsed_at.is_some() {
                    level = level.with_level(rerun::TextLogLevel::ERROR);
                }
            }
            Body::OrderFailed { .. } | Body::TwinAlarm { .. } => {
                level = level.with_level(rerun::TextLogLevel::ERROR);
            }
            Body::StageRestarted { .. }
            | Body::RackChanged { .. }
            | Body::OrderReplanned { .. } => {
                level = level.with_level(rerun::TextLogLevel::WARN);
            }
            Body::PickChecked { ok, .. } => {
                self.ghosts(&e.body)?;
                if !ok {
                    level = level.with_level(rerun::TextLogLevel::ERROR);
                }
            }
            _ => {}
        }
        self.log(&format!("events/{}", e.meta.stage), &level)
    }

    /// The shelf, drawn once.
    fn shelf_drawn(&mut self, s: Shelf) -> Result<()> {
        self.shelf = Some(s);
        // Shelf coordinates are x right, y up, z into the rack (left-handed); the
        // viewer's 3-D space is right-handed, so z is drawn mirrored (towards the aisle
        // is +z), which keeps the picture as the camera sees it.
        self.rec
            .log_static("twin", &rerun::ViewCoordinates::RIGHT_HAND_Y_UP())
            .context("logging the twin's axes to rerun")?;
        self.rec
            .log_static(
                "twin/shelf",
                &Boxes3D::from_mins_and_sizes(
                    [(0.0, 0.0, -s.depth as f32)],
                    [(s.width as f32, s.height as f32, s.depth as f32)],
                )
                .with_colors([color(GREY)])
                .with_labels(["shelf"]),
            )
            .context("logging the shelf to rerun")?;
        Ok(())
    }

    /// The twin's check of a step: the wall it predicted as ghost boxes (thin slabs on the
    /// front plane, translucent cyan) and the wall the frame after the step showed (green, or
    /// red for the faces off their prediction and all of them when the check failed); on the
    /// camera's frame, the regions that changed where no face explains it (red).
    fn ghosts(&mut self, check: &Body) -> Result<()> {
        let Body::PickChecked {
            ok,
            predicted,
            observed,
            moved,
            frame_after,
            unexplained,
            ..
        } = check
        else {
            return Ok(());
        };
        let ok = *ok;
        self.rec.set_time_sequence("frame", *frame_after as i64);
        // Where the frame after the step changed and no face explains it: red on the frame.
        let regions = Boxes2D::from_mins_and_sizes(
            unexplained.iter().map(|r| (r.px[0] as f32, r.px[1] as f32)),
            unexplained
                .iter()
                .map(|r| ((r.px[2] - r.px[0]) as f32, (r.px[3] - r.px[1]) as f32)),
        )
        .with_colors([color(RED)])
        .with_labels(
            unexplained
                .iter()
                .map(|r| format!("changed, {} px", r.area)),
        );
        self.log(UNEXPLAINED, &regions)?;
        let slab = |faces: &[FaceRect], z: f32| {
            let mins: Vec<(f32, f32, f32)> =
                faces.iter().map(|f| (f.x as f32, f.y as f32, z)).collect();
            let sizes: Vec<(f32, f32, f32)> = faces
                .iter()
                .map(|f| (f.w as f32, f.h as f32, 0.01))
                .collect();
            Boxes3D::from_mins_and_sizes(mins, sizes)
        };
        let ghost = slab(predicted, 0.0)
            .with_colors([Color::from_unmultiplied_rgba(60, 220, 240, 90)])
            .with_labels(predicted.iter().map(|f| format!("{} predicted", f.id)));
        self.log("twin/predicted", &ghost)?;
        let seen_colors: Vec<Color> = observed
            .iter()
            .map(|_| if ok { color([40, 200, 80]) } else { color(RED) })
            .collect();
        let seen = slab(observed, 0.012)
            .with_colors(seen_colors)
            .with_labels(observed.iter().map(|f| format!("{} seen", f.id)));
        self.log("twin/observed", &seen)?;
        let off: Vec<FaceRect> = predicted
            .iter()
            .filter(|f| moved.contains(&f.id))
            .copied()
            .collect();
        let off = slab(&off, 0.024).with_colors([color(RED)]);
        self.log("twin/off", &off)
    }

    /// Boxes `ids` left the shelf (and `moved` moved) during attempt `key` of an order.
    fn taken(&mut self, key: (u64, u32), ids: &[u32], moved: &[u32]) -> Result<()> {
        // The fold has already taken out what the rack logged; for recordings without a rack
        // log (schema 1) this is the execute stage's account of what left the shelf.
        for id in ids {
            self.state.boxes.remove(id);
        }
        let frame = self.order_frame.get(&key).copied();
        if !moved.is_empty()
            && let Some(f) = frame
        {
            self.frames.entry(f).or_default().moved = moved.to_vec();
            self.draw(f)?;
        }
        let (faces, targets, aside) = frame
            .and_then(|f| self.frames.get(&f))
            .map(|v| (v.faces.clone(), v.targets.clone(), v.set_aside.clone()))
            .unwrap_or_default();
        self.draw_wall(&faces, &targets, &aside, moved)
    }

    /// The faces of `frame` drawn on its camera image (once both the camera and faces exist).
    fn draw(&mut self, frame: u64) -> Result<()> {
        let Some(v) = self.frames.get(&frame).cloned() else {
            return Ok(());
        };
        let Some(cam) = v.camera else {
            return Ok(());
        };
        if v.faces.is_empty() {
            return Ok(());
        }
        let (mut mins, mut sizes, mut colors, mut labels) = (vec![], vec![], vec![], vec![]);
        for f in &v.faces {
            let corners = [
                (f.x, f.y),
                (f.x + f.w, f.y),
                (f.x, f.y + f.h),
                (f.x + f.w, f.y + f.h),
            ];
            let px: Vec<(f64, f64)> = corners
                .iter()
                .filter_map(|&(x, y)| cam.project([x, y, 0.0]))
                .collect();
            if px.len() < 4 {
                continue;
            }
            let (u0, u1) = minmax(px.iter().map(|p| p.0));
            let (v0, v1) = minmax(px.iter().map(|p| p.1));
            mins.push((u0 as f32, v0 as f32));
            sizes.push(((u1 - u0) as f32, (v1 - v0) as f32));
            let (color, label) = role(f.id, &v.targets, &v.set_aside, &v.moved);
            colors.push(color);
            labels.push(label);
        }
        let boxes = Boxes2D::from_mins_and_sizes(mins, sizes)
            .with_colors(colors)
            .with_labels(labels);
        self.rec.set_time_sequence("frame", frame as i64);
        self.log(FACES, &boxes)
    }

    /// The twin's wall in 3-D (shelf coordinates, metres, y up). `targets` and `aside` are
    /// ids of `faces` (the segmenter's numbering), drawn on the rack's box at each face (the
    /// box the robot would find there); `moved` are the rack's ids.
    fn draw_wall(
        &mut self,
        faces: &[FaceRect],
        targets: &[u32],
        aside: &[u32],
        moved: &[u32],
    ) -> Result<()> {
        let depth = self.shelf.map(|s| s.depth).unwrap_or(0.4) as f32;
        let specs: Vec<BoxSpec> = self.state.boxes.values().map(BoxSpec::from).collect();
        let on_rack = |ids: &[u32]| -> Vec<u32> {
            ids.iter()
                .filter_map(|id| {
                    let f = faces.iter().find(|f| f.id == *id)?;
                    stackpick_execute::plant::box_at_face(&specs, f)
                })
                .collect()
        };
        let (targets, aside) = (on_rack(targets), on_rack(aside));
        let (targets, aside) = (targets.as_slice(), aside.as_slice());
        let (mut mins, mut sizes, mut colors, mut labels) = (vec![], vec![], vec![], vec![]);
        for f in self.state.boxes.values() {
            let d = if f.d > 0.0 { f.d as f32 } else { depth };
            mins.push((f.x as f32, f.y as f32, -d));
            sizes.push((f.w as f32, f.h as f32, d));
            let (c, l) = role(f.id, targets, aside, moved);
            colors.push(c);
            labels.push(l);
        }
        let boxes = Boxes3D::from_mins_and_sizes(mins, sizes)
            .with_colors(colors)
            .with_labels(labels);
        self.log("twin/boxes", &boxes)
    }

    /// Flushes everything to the sink (the file or the viewer).
    pub fn finish(self) -> Result<()> {
        self.rec
            .flush_blocking()
            .map_err(|e| anyhow!("flushing the rerun stream: {e}"))?;
        if let Some((partial, dest)) = &self.finished_name {
            std::fs::rename(partial, dest)
                .with_context(|| format!("moving the finished rerun file to {}", dest.display()))?;
        }
        Ok(())
    }
}

fn minmax(it: impl Iterator<Item = f64>) -> (f64, f64) {
    it.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
        (a.min(x), b.max(x))
    })
}

/// Colour and label of box `id` given the decisions so far.
fn role(id: u32, targets: &[u32], aside: &[u32], moved: &[u32]) -> (Color, String) {
    if moved.contains(&id) {
        (color(MAGENTA), format!("{id} moved"))
    } else if targets.contains(&id) {
        (color(RED), format!("{id} target"))
    } else if let Some(k) = aside.iter().position(|a| *a == id) {
        (color(ORANGE), format!("{id} set aside #{}", k + 1))
    } else {
        (color(GREY), id.to_string())
    }
}

/// One line on an event, for the text log.
fn summary(e: &Event) -> String {
    let o = e.meta.order;
    if let Some(line) = twin_summary(o, &e.body) {
        return line;
    }
    match &e.body {
        Body::RunStarted {
            assessor, planner, ..
        } => format!("run started: assessor {assessor}, planner {planner}"),
        Body::RackSettled { boxes } => format!("rack settled: {} boxes", boxes.len()),
        Body::RackDisturbed {
            after_order,
            box_id,
            what,
            boxes,
        } => format!(
            "rack disturbed after order {after_order}: box {box_id} {what}; {} boxes",
            boxes.len()
        ),
        Body::OrderReceived { order } => format!(
            "order {o} received: targets {:?} pixels {:?}",
            order.targets, order.pixels
        ),
        Body::FrameCaptured { frame, source, .. } => {
            format!("order {o}: frame {frame} captured ({})", source.as_str())
        }
        Body::Segmented {
            faces,
            targets,
            segmenter,
            oracle,
            ..
        } => format!(
            "order {o}: {} faces by {segmenter}{}, targets {targets:?}",
            faces.len(),
            if *oracle { " (oracle)" } else { "" }
        ),
        Body::ComplementMade { faces_left, .. } => {
            format!("order {o}: complement with {faces_left} faces")
        }
        Body::Classified {
            assessor,
            stable,
            p_stable,
            ..
        } => format!(
            "order {o}: {assessor} says {} (p_stable {p_stable:.3})",
            if *stable { "stable" } else { "unstable" }
        ),
        Body::Planned { plan, .. } => format!(
            "order {o}: {} plan of {} steps ({} set-asides){}",
            plan.planner,
            plan.steps.len(),
            plan.steps
                .iter()
                .filter(|s| s.kind == StepKind::SetAside)
                .count(),
            if plan.refused { ", refused" } else { "" }
        ),
        Body::Executed {
            steps,
            collapsed_at,
        } => match collapsed_at {
            Some(k) => format!("order {o}: COLLAPSE after step {}", k + 1),
            None => format!("order {o}: executed {} steps", steps.len()),
        },
        Body::StageReady { stage, pid } => format!("{stage} stage ready (pid {pid})"),
        Body::StageRestarted {
            stage,
            status,
            retry_attempt,
            ..
        } => format!("{stage} stage died ({status}); order {o} retried as attempt {retry_attempt}"),
        Body::RackStep {
            kind,
            box_id,
            moved,
            accepted,
            ..
        } => format!(
            "rack: {kind:?} box {box_id} {}{}",
            if *accepted { "done" } else { "refused" },
            if moved.is_empty() {
                String::new()
            } else {
                format!(", boxes moved: {moved:?}")
            }
        ),
        Body::OrderFailed { stage, error } => format!("order {o} failed at {stage}: {error}"),
        Body::PickChecked { .. }
        | Body::TwinAlarm { .. }
        | Body::RackChanged { .. }
        | Body::OrderReplanned { .. } => unreachable!("twin_summary says these"),
        Body::OrderDone { picked, set_aside } => {
            format!("order {o} done: picked {picked:?}, set aside {set_aside:?}")
        }
    }
}

/// One line on an event of the live twin (or the replan it causes); None for the others.
fn twin_summary(o: u64, body: &Body) -> Option<String> {
    Some(match body {
        Body::PickChecked {
            step,
            box_id,
            ok,
            max_deviation_m,
            tolerance_m,
            moved,
            missing,
            unexpected,
            unexplained,
            check_ms,
            ..
        } => format!(
            "order {o}: twin checked step {} (box {box_id}): {} — deviation {:.1} cm (tolerance {:.1}), moved {moved:?}, missing {missing:?}, unexpected {unexpected:?}{}, {check_ms:.0} ms",
            step + 1,
            if *ok {
                "as predicted"
            } else {
                "NOT as predicted"
            },
            max_deviation_m * 100.0,
            tolerance_m * 100.0,
            if unexplained.is_empty() {
                String::new()
            } else {
                format!(
                    ", changed where no face explains it: {} region(s)",
                    unexplained.len()
                )
            }
        ),
        Body::TwinAlarm {
            step,
            before,
            reason,
        } => format!(
            "order {o}: TWIN ALARM {} step {}: {reason}",
            if *before { "before" } else { "after" },
            step + 1
        ),
        Body::RackChanged {
            moved,
            missing,
            unexpected,
            ..
        } => format!(
            "order {o}: the rack changed since the last order: moved {moved:?}, missing {missing:?}, unexpected {unexpected:?}"
        ),
        Body::OrderReplanned {
            retry_attempt,
            reason,
            ..
        } => format!(
            "order {o}: replanned from a fresh frame (attempt {retry_attempt}) after: {reason}"
        ),
        _ => return None,
    })
}
