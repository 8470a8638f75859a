//! `stackpick bench twin`: what the live twin's check is worth, over generated walls in a rack
//! that differs from the twin (`warehouse` variation: hidden mass, centre of mass and friction
//! per box) and pulls boxes out. Each order runs the pipeline's own stages, called directly
//! (capture → segment → complement → classify → plan → execute → twin → plant), twice on the
//! same rack: with the twin's check (an alarm stops the order; one fresh plan, as `[twin]
//! replans = 1`) and without it. Surprises come from the rack's ground truth: a box still on
//! the shelf that moved more than 1 cm or turned more than 2° during a step, or left the shelf.

use std::time::Instant;

use anyhow::{Context, Result};
use rayon::prelude::*;
use serde_json::json;
use stackpick_capture::stage::{Capture, Pictures};
use stackpick_capture::{CameraConfig, RackSettings, SimRack, Variation};
use stackpick_execute::Motion;
use stackpick_execute::plant::Plant;
use stackpick_execute::stage::Execute;
use stackpick_schemas::events::{AckStatus, Order};
use stackpick_schemas::msg::{PlantReply, PlantRequest, RobotReply, StepRequest};
use stackpick_schemas::{Scene, Shelf};
use stackpick_stage::{Ctx, PlantLink, RobotLink, Stage, StageError};
use stackpick_twin::{PhysicsConfig, Pull, generate_scene};
use stackpick_watch::WorldModel;
use stackpick_watch::stage::Watch;

use super::print_json;
use crate::flow::build::{DecisionSettings, Decisions, edge_error, segmenter};

/// `bench twin`'s options.
#[derive(Debug, Clone, clap::Args)]
pub struct TwinArgs {
    /// Orders (one generated wall each, its targets the order's).
    #[arg(long, default_value_t = 300)]
    pub orders: u64,
    #[arg(long, default_value_t = 31)]
    pub seed: u64,
    /// Only the run without the twin's check.
    #[arg(long)]
    pub no_check: bool,
    /// Carry out steps the twin's world says move or drop boxes (only the check after them
    /// stops the order).
    #[arg(long)]
    pub no_veto: bool,
    /// Without the twin's pixel check (`[twin] pixel_check = false`; on by default since
    /// session 19): a face whose pixels did not change between the frames before and after a
    /// step is not moved, missing or new.
    #[arg(long, conflicts_with = "pixel_check")]
    pub no_pixel_check: bool,
    /// With the pixel check: the default (the flag is kept so that the commands written
    /// before it was the default run as they did).
    #[arg(long)]
    pub pixel_check: bool,
    /// With the pixel check: change no face explains is no alarm (`[twin] unexplained =
    /// false`).
    #[arg(long)]
    pub no_unexplained: bool,
    /// With the pixel check: the frames compared as they are, their exposure not matched
    /// (`[twin] match_exposure = false`).
    #[arg(long)]
    pub no_exposure_match: bool,
    /// The twin does not leave out what the box the robot took explains by its recorded size
    /// (`[twin] pulled_box = false`).
    #[arg(long)]
    pub no_pulled_box: bool,
    /// With the pixel check: turned edges are no move (`[twin] turn_check = false`).
    #[arg(long)]
    pub no_turn_check: bool,
    /// With the pixel check and its turn check: the least turn of two edges that makes a
    /// face moved, instead of `stackpick_watch::TURN_DEG` (for choosing it on development
    /// seeds).
    #[arg(long, value_name = "DEG", conflicts_with = "no_turn_check")]
    pub turn_deg: Option<f64>,
    /// With the pixel check: a box that crept is no move (`[twin] creep_check = false`).
    #[arg(long)]
    pub no_creep_check: bool,
    /// With the pixel check and its creep check: the most a face may have crept, in all,
    /// instead of `stackpick_watch::CREEP_M` (metres; for choosing it on development seeds).
    #[arg(long, value_name = "M", conflicts_with = "no_creep_check")]
    pub creep_m: Option<f64>,
    /// The simulated camera is an RGB-D one (`[camera] depth = true`): a depth image beside
    /// each frame, which the twin's depth check reads.
    #[arg(long)]
    pub depth: bool,
    /// With `--depth`: the depth camera's per-pixel RMS error at 1 m (m; `[camera]
    /// depth_rms_at_1m`; default: a RealSense D415's).
    #[arg(long, value_name = "M", requires = "depth")]
    pub depth_rms: Option<f64>,
    /// With `--depth`: a move in depth is no move (`[twin] depth_check = false`).
    #[arg(long, requires = "depth")]
    pub no_depth_check: bool,
    /// With `--depth` and the depth check: the least move in depth that makes a face moved,
    /// instead of `stackpick_watch::DEPTH_M` (metres; for choosing it on development seeds).
    #[arg(
        long,
        value_name = "M",
        requires = "depth",
        conflicts_with = "no_depth_check"
    )]
    pub depth_m: Option<f64>,
    /// With `--depth` and the depth check: a slide and a move in depth, each under its
    /// gate, are no move together (`[twin] combined_check = false`).
    #[arg(long, requires = "depth", conflicts_with = "no_depth_check")]
    pub no_combined_check: bool,
    /// With the combined check: the standard errors its change in depth counts less, instead
    /// of `stackpick_watch::COMBINED_SIGMAS` (for choosing it on development seeds).
    #[arg(
        long,
        value_name = "K",
        requires = "depth",
        conflicts_with = "no_combined_check"
    )]
    pub combined_sigmas: Option<f64>,
    /// The twin brings its frames to the exposure of the plan's frame before it segments
    /// them (`[twin] plan_exposure = true`; off by default).
    #[arg(long)]
    pub plan_exposure: bool,
    /// The simulated camera's sensor noise (standard deviation, 0–255 units, each frame its
    /// own; `[camera] noise`).
    #[arg(long, default_value_t = 0.0)]
    pub camera_noise: f64,
    /// The simulated camera's auto exposure: each frame's gain drawn from `[1 − e, 1 + e]`
    /// (`[camera] exposure`, 0–0.3).
    #[arg(long, default_value_t = 0.0)]
    pub camera_exposure: f64,
    /// The segmenter the decisions and the twin see with.
    #[arg(long, default_value = "model-4")]
    pub segmenter: String,
    /// The learned segmenter's ONNX file (its card beside it; default: the committed model).
    #[arg(long)]
    pub segmenter_model: Option<std::path::PathBuf>,
    /// Speed the robot pulls boxes out (m/s).
    #[arg(long, default_value_t = 0.4)]
    pub pull_m_s: f64,
    /// The rack's variation from the twin: `warehouse` or `none`.
    #[arg(long, default_value = "warehouse")]
    pub variation: String,
    /// Write every alarm and every surprise of the checked run here (JSON Lines: order, step,
    /// surprise, the rack's moved boxes, the twin's reason).
    #[arg(long)]
    pub alarms: Option<std::path::PathBuf>,
    /// Write every step the robot was sent, of both runs (JSON Lines: order, run, step, kind,
    /// the commanded face's size, the box the robot found at its centre and its size, what the
    /// rack did, the boxes the step moved) — for choosing the face-height check's tolerance.
    #[arg(long)]
    pub faces: Option<std::path::PathBuf>,
    /// Run only this order (1-based, as `--alarms` numbers them) of the seed's walls: the same
    /// wall and rack as in the whole run.
    #[arg(long)]
    pub only: Option<u64>,
    /// Write, for every step the twin checked in the checked run, its frames (PNG) and a JSON
    /// line with the check and the rack's boxes before and after (`steps.jsonl`, in order
    /// and step order), into this folder (refused if it exists and is not empty; filled aside
    /// and moved into place when the run ends) — for looking at an alarm.
    #[arg(long)]
    pub dump: Option<std::path::PathBuf>,
    /// The min planner's drag rule (`share` or `off`; default: the rule of a robot that pulls,
    /// off with `--pull-m-s 0`): a box resting on one to be pulled with more than this share
    /// of its weight is set aside first.
    #[arg(long, value_parser = super::plan_bench::share_or_off)]
    pub drag_share: Option<super::plan_bench::DragShare>,
    /// The min planner's budget of rehearsal simulations per order (0: none).
    #[arg(long, default_value_t = stackpick_plan::MinConfig::default().max_simulations.unwrap_or(0))]
    pub max_simulations: usize,
    /// Without the robot's face-height check (`[robot] face_height_check = false`): a face
    /// taller than the box scanned at its centre is pulled all the same.
    #[arg(long)]
    pub no_face_height_check: bool,
    /// Orders run at once (0: one per core). The live pipeline runs one order at a time, so
    /// `--jobs 1` times the twin's check as it runs there; two at once on 2 cores share them
    /// with the other order's planning and rapier worlds.
    #[arg(long, default_value_t = 0)]
    pub jobs: usize,
    /// Print a machine-readable result on stdout.
    #[arg(long)]
    pub json: bool,
}

/// What one step did and what the twin said of it.
#[derive(Debug, Clone, Default)]
struct StepStat {
    surprise: bool,
    /// The twin alarmed after it (or refused it before).
    alarm: bool,
    refused: bool,
    moved: Vec<u32>,
    check_ms: Option<f64>,
    /// The twin's alarm, if any.
    reason: Option<String>,
    /// For each box the step moved (ground truth): how far on the front plane (cm) and how
    /// far it turned about the depth axis (°) — what a front camera can see of its motion.
    seen_motion: Vec<(u32, f64, f64)>,
    /// For each box the step moved (ground truth): how far it moved in depth (cm, negative:
    /// towards the aisle) — what a depth camera sees of it.
    depth_motion: Vec<(u32, f64)>,
    /// The box that moved most in depth during the step, and how far (cm; ground truth).
    most_depth_motion: Option<(u32, f64)>,
    /// The faces the twin's depth check saw moved in depth.
    depth_moved: Vec<stackpick_watch::depth::DepthMove>,
}

/// One order's run.
#[derive(Debug, Clone, Default)]
struct OrderRun {
    steps: Vec<StepStat>,
    /// Boxes that moved beyond the thresholds or left the shelf, over the order.
    harmed: usize,
    picked: bool,
    /// `--dump`'s lines (the checked run's).
    dumped: Vec<String>,
    /// Steps the robot refused before the pull: the face taller than the box scanned.
    face_too_tall: usize,
    /// `--faces`' lines.
    faces: Vec<String>,
}

/// The robot as execute reaches it: the twin, then the plant, in this thread.
struct Local<'a> {
    watch: &'a mut Watch,
    plant: &'a mut Plant,
    order: u64,
    attempt: u32,
    steps: &'a mut Vec<StepStat>,
    face_too_tall: &'a mut usize,
    faces: &'a mut Vec<String>,
    check: bool,
    dump: Option<&'a std::path::Path>,
    /// `--dump`'s lines of this order, and its first failure (the run then fails with it).
    dumped: &'a mut Vec<String>,
    dump_err: &'a mut Option<String>,
}

struct Direct<'a> {
    plant: &'a mut Plant,
    order: u64,
    attempt: u32,
}

impl PlantLink for Direct<'_> {
    fn send(&mut self, r: PlantRequest) -> Result<PlantReply, StageError> {
        let mut ctx = Ctx {
            order: self.order,
            attempt: self.attempt,
            robot: None,
            plant: None,
        };
        self.plant.process(&mut ctx, &r)
    }
}

impl Local<'_> {
    /// Where the rack's boxes are (its ground truth).
    fn plant_boxes(&self) -> Vec<stackpick_schemas::events::BoxState> {
        self.plant.boxes().unwrap_or_default()
    }
}

impl RobotLink for Local<'_> {
    fn act(&mut self, request: StepRequest) -> Result<RobotReply, StageError> {
        let _step = tracing::debug_span!(
            "step",
            order = self.order,
            attempt = self.attempt,
            step = request.step,
            check = self.check
        )
        .entered();
        let before = self.plant_boxes();
        let depth_before = self.plant.depth_offsets().unwrap_or_default();
        let mut direct = Direct {
            plant: self.plant,
            order: self.order,
            attempt: self.attempt,
        };
        let mut ctx = Ctx {
            order: self.order,
            attempt: self.attempt,
            robot: None,
            plant: Some(&mut direct),
        };
        let c = self.watch.process(&mut ctx, &request)?;
        if let Some(dir) = self.dump.filter(|_| self.dump_err.is_none()) {
            let after = self.plant_boxes();
            match dump_step(dir, self.order, self.attempt, &c, &before, &after) {
                Ok(line) => self.dumped.push(line),
                Err(e) => *self.dump_err = Some(format!("--dump: {e:#}")),
            }
        }
        let refused = c.refused.is_some();
        if c.reply.status == AckStatus::FaceTooTall {
            *self.face_too_tall += 1;
        }
        if let Some(f) = request.command.face {
            let found = stackpick_execute::plant::box_at_face(
                &before
                    .iter()
                    .map(stackpick_schemas::BoxSpec::from)
                    .collect::<Vec<_>>(),
                &f,
            )
            .and_then(|id| before.iter().find(|b| b.id == id));
            self.faces.push(
                json!({
                    "order": self.order, "run": if self.check { "with_check" } else { "without_check" },
                    "attempt": self.attempt, "step": request.step, "kind": request.command.kind,
                    "face_cm": [100.0 * f.w, 100.0 * f.h],
                    "box": found.map(|b| b.id), "box_cm": found.map(|b| [100.0 * b.w, 100.0 * b.h]),
                    "status": c.reply.status, "moved": c.reply.moved,
                })
                .to_string(),
            );
        }
        if c.reply.status == AckStatus::Done || refused {
            // Each box's motion in depth over the step (cm; infinite: it left the shelf).
            let now = self.plant.depth_offsets().unwrap_or_default();
            let depth_moves: Vec<(u32, f64)> = depth_before
                .iter()
                .map(|(id, b)| match now.iter().find(|n| n.0 == *id) {
                    Some(n) => (*id, 100.0 * (n.1 - b)),
                    None => (*id, f64::INFINITY),
                })
                .collect();
            self.steps.push(StepStat {
                surprise: !c.reply.moved.is_empty(),
                alarm: refused || c.check.as_ref().is_some_and(|k| !k.ok()),
                refused,
                depth_moved: c
                    .check
                    .as_ref()
                    .map(|k| k.compared.depth_moved.clone())
                    .unwrap_or_default(),
                moved: c.reply.moved.clone(),
                check_ms: c.check.as_ref().map(|k| k.check_ms),
                reason: c.reply.alarm.clone(),
                seen_motion: c
                    .reply
                    .moved
                    .iter()
                    .map(|id| {
                        let now = self.plant_boxes();
                        let (b, n) = (
                            before.iter().find(|b| b.id == *id),
                            now.iter().find(|b| b.id == *id),
                        );
                        match (b, n) {
                            (Some(b), Some(n)) => (
                                *id,
                                100.0 * (n.x - b.x).hypot(n.y - b.y),
                                (n.angle_deg - b.angle_deg).abs(),
                            ),
                            // Left the shelf.
                            _ => (*id, f64::INFINITY, f64::INFINITY),
                        }
                    })
                    .collect(),
                most_depth_motion: depth_moves
                    .iter()
                    .filter(|m| m.1.is_finite())
                    .copied()
                    .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs())),
                depth_motion: depth_moves
                    .iter()
                    .filter(|m| c.reply.moved.contains(&m.0))
                    .copied()
                    .chain(
                        c.reply
                            .moved
                            .iter()
                            .filter(|id| !depth_moves.iter().any(|m| m.0 == **id))
                            .map(|id| (*id, f64::INFINITY)),
                    )
                    .collect(),
            });
        }
        Ok(c.reply)
    }
}

/// One step of `--dump`: the twin's frames of it as PNG in `dir`, and its line of
/// `steps.jsonl`.
fn dump_step(
    dir: &std::path::Path,
    order: u64,
    attempt: u32,
    c: &stackpick_watch::stage::Checked,
    before: &[stackpick_schemas::events::BoxState],
    after: &[stackpick_schemas::events::BoxState],
) -> Result<String> {
    let mut frames = Vec::new();
    for cap in &c.frames {
        let name = format!("{order:04}-{attempt}-{:02}-{}.png", c.step, cap.frame.seq);
        let path = dir.join(&name);
        cap.frame
            .image
            .save(&path)
            .with_context(|| format!("writing {}", path.display()))?;
        let k = cap.frame.camera;
        // An RGB-D camera's depth image beside it: a 16-bit grey PNG in millimetres.
        let depth = match &cap.frame.depth_mm {
            Some(mm) => {
                let dname = format!(
                    "{order:04}-{attempt}-{:02}-{}-depth.png",
                    c.step, cap.frame.seq
                );
                let dpath = dir.join(&dname);
                image::ImageBuffer::<image::Luma<u16>, _>::from_raw(k.width, k.height, mm.clone())
                    .context("a depth image of the frame's size")?
                    .save(&dpath)
                    .with_context(|| format!("writing {}", dpath.display()))?;
                Some(dname)
            }
            None => None,
        };
        frames.push(json!({
            "file": name,
            "depth_mm_file": depth,
            "camera": {"width": k.width, "height": k.height, "f_px": k.f_px, "pos": k.pos,
                       "yaw": k.yaw, "pitch": k.pitch},
        }));
    }
    Ok(json!({
        "order": order, "attempt": attempt, "step": c.step, "frames": frames,
        "refused": c.refused, "alarm": c.reply.alarm, "rack_moved": c.reply.moved,
        "check": c.check, "rack_before": before, "rack_after": after,
    })
    .to_string())
}

#[derive(Clone)]
struct Setting {
    camera: CameraConfig,
    settings: RackSettings,
    decisions: DecisionSettings,
    pull: Option<Pull>,
    veto: bool,
    pixel_check: Option<stackpick_watch::PixelCheck>,
    plan_exposure: bool,
    pulled_box: bool,
    dump: Option<std::path::PathBuf>,
    face_height_check_m: Option<f64>,
}

/// One order on `scene`'s wall: the decisions on a fresh frame, the plan executed through
/// the twin (`check`), one fresh plan after an alarm when checking.
fn run_order(
    k: u64,
    scene: &Scene,
    seed: u64,
    s: &Setting,
    d: &mut Decisions,
    check: bool,
) -> Result<OrderRun> {
    let rack_seed = seed.wrapping_mul(1000).wrapping_add(k);
    let rack = SimRack::with_settings(scene, s.camera, rack_seed, s.settings);
    let mut plant =
        Plant::new(Some(rack), Motion::instant()).with_face_height_check(s.face_height_check_m);
    let seg = d.segment.segmenter.clone();
    let world = WorldModel {
        shelf: s.decisions.shelf,
        friction: s.decisions.friction,
        noise_m: s.decisions.noise_m,
        pull: s.pull,
    };
    let edge = edge_error(&seg, s.decisions.noise_m)?;
    let mut watch = Watch::new(s.camera, rack_seed, seg, world, edge, check)
        .with_veto(s.veto)
        .with_pixel_check(s.pixel_check)
        .with_plan_exposure(s.plan_exposure)
        .with_pulled_box(s.pulled_box);
    let mut capture = Capture {
        pictures: Pictures::Sim {
            camera: s.camera,
            seed: rack_seed,
            point_targets: !d.segment.segmenter.is_oracle(),
        },
    };
    let mut run = OrderRun::default();
    let mut dump_err: Option<String> = None;
    let mut order = Order {
        id: k + 1,
        targets: scene.targets.clone(),
        pixels: vec![],
    };
    let before: Vec<u32> = plant
        .rack
        .as_ref()
        .map(SimRack::box_ids)
        .unwrap_or_default();
    for attempt in 1..=2u32 {
        if let Some(e) = dump_err.take() {
            anyhow::bail!(e);
        }
        plant.begin(order.id, attempt);
        let frame = plant.take_frame();
        let shot = plant.shot(&order, frame);
        let mut ctx = Ctx {
            order: order.id,
            attempt,
            robot: None,
            plant: None,
        };
        // A decision stage's failure (a target not found, a refusal) ends the order there.
        let Ok(cap) = capture.process(&mut ctx, &shot) else {
            break;
        };
        let Ok(segd) = d.segment.process(&mut ctx, &cap) else {
            break;
        };
        let Ok(comp) = d.complement.process(&mut ctx, &segd) else {
            break;
        };
        let Ok(cls) = d.classify.process(&mut ctx, &comp) else {
            break;
        };
        let Ok(plan) = d.plan.process(&mut ctx, &cls) else {
            break;
        };
        if plan.plan.refused {
            break;
        }
        let n0 = run.steps.len();
        let mut local = Local {
            watch: &mut watch,
            plant: &mut plant,
            order: order.id,
            attempt,
            steps: &mut run.steps,
            face_too_tall: &mut run.face_too_tall,
            faces: &mut run.faces,
            check,
            dump: s.dump.as_deref().filter(|_| check),
            dumped: &mut run.dumped,
            dump_err: &mut dump_err,
        };
        let mut ctx = Ctx {
            order: order.id,
            attempt,
            robot: Some(&mut local),
            plant: None,
        };
        let out = Execute.process(&mut ctx, &plan);
        let alarmed = run.steps[n0..].iter().any(|s| s.alarm);
        let picked: Vec<u32> = plant.pulled().to_vec();
        order.targets.retain(|t| !picked.contains(t));
        if order.targets.is_empty() {
            run.picked = true;
            break;
        }
        if out.is_ok() || !alarmed || !check {
            break;
        }
    }
    if let Some(e) = dump_err {
        anyhow::bail!(e);
    }
    let after: Vec<u32> = plant
        .rack
        .as_ref()
        .map(SimRack::box_ids)
        .unwrap_or_default();
    let pulled = plant.pulled().to_vec();
    let mut harmed: Vec<u32> = run.steps.iter().flat_map(|s| s.moved.clone()).collect();
    // Boxes that left the shelf without the robot taking them.
    harmed.extend(
        before
            .iter()
            .filter(|b| !after.contains(b) && !pulled.contains(b)),
    );
    harmed.sort_unstable();
    harmed.dedup();
    run.harmed = harmed.len();
    Ok(run)
}

fn pct(sorted: &[f64], p: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    Some(sorted[((sorted.len() - 1) as f64 * p).round() as usize])
}

/// The options' own checks; the rack's variation they name.
fn checked(a: &TwinArgs) -> Result<Variation> {
    anyhow::ensure!(a.orders > 0, "--orders must be at least 1");
    anyhow::ensure!(a.pull_m_s >= 0.0, "--pull-m-s must not be negative");
    anyhow::ensure!(
        !a.no_pixel_check || !a.no_unexplained,
        "--no-unexplained: change no face explains is part of the pixel check, which --no-pixel-check turns off"
    );
    anyhow::ensure!(
        !a.no_pixel_check || !a.no_exposure_match,
        "--no-exposure-match: matching the frames' exposure is part of the pixel check, which --no-pixel-check turns off"
    );
    anyhow::ensure!(
        !a.no_pixel_check || (!a.no_turn_check && a.turn_deg.is_none()),
        "--no-turn-check / --turn-deg: the turn check is part of the pixel check, which --no-pixel-check turns off"
    );
    anyhow::ensure!(
        !a.no_pixel_check || (!a.no_creep_check && a.creep_m.is_none()),
        "--no-creep-check / --creep-m: the creep check is part of the pixel check, which --no-pixel-check turns off"
    );
    anyhow::ensure!(
        !a.no_pixel_check || (!a.no_depth_check && a.depth_m.is_none()),
        "--no-depth-check / --depth-m: the depth check is part of the pixel check, which --no-pixel-check turns off"
    );
    anyhow::ensure!(
        !a.no_pixel_check || (!a.no_combined_check && a.combined_sigmas.is_none()),
        "--no-combined-check / --combined-sigmas: the combined check is part of the pixel check, which --no-pixel-check turns off"
    );
    if let Some(k) = a.combined_sigmas {
        anyhow::ensure!(
            k.is_finite() && (0.0..=10.0).contains(&k),
            "--combined-sigmas {k}: give from 0 to 10 standard errors"
        );
    }
    if let Some(m) = a.depth_m {
        anyhow::ensure!(
            m.is_finite() && m > 0.0 && m < 0.05,
            "--depth-m {m}: give a move in depth above 0 and under 0.05 m"
        );
    }
    if let Some(r) = a.depth_rms {
        let most = crate::live::config::MAX_DEPTH_RMS_M;
        anyhow::ensure!(
            r.is_finite() && r > 0.0 && r <= most,
            "--depth-rms {r}: give an RMS error at 1 m above 0 and up to {most} m"
        );
    }
    if let Some(m) = a.creep_m {
        anyhow::ensure!(
            m.is_finite() && m > 0.0 && m < 0.05,
            "--creep-m {m}: give a creep above 0 and under 0.05 m"
        );
    }
    if let Some(d) = a.turn_deg {
        anyhow::ensure!(
            d.is_finite() && d > 0.0,
            "--turn-deg {d}: give a turn above 0 degrees"
        );
    }
    let most = crate::live::config::MAX_EXPOSURE;
    anyhow::ensure!(
        a.camera_exposure.is_finite() && (0.0..=most).contains(&a.camera_exposure),
        "--camera-exposure {}: give a share of brightness from 0 to {most} (each frame's gain within 1 ± it)",
        a.camera_exposure
    );
    let most = crate::live::config::MAX_NOISE;
    anyhow::ensure!(
        a.camera_noise.is_finite() && (0.0..=most).contains(&a.camera_noise),
        "--camera-noise {}: give a standard deviation from 0 to {most} (0–255 units)",
        a.camera_noise
    );
    if let Some(o) = a.only {
        anyhow::ensure!(
            (1..=a.orders).contains(&o),
            "--only {o}: the run has orders 1 to {}",
            a.orders
        );
    }
    Ok(match a.variation.as_str() {
        "warehouse" => Variation::Warehouse,
        "none" => Variation::None,
        other => anyhow::bail!("--variation {other:?}: choose warehouse or none"),
    })
}

pub fn run(a: TwinArgs) -> Result<()> {
    let variation = checked(&a)?;
    let staged = match &a.dump {
        Some(dir) => {
            anyhow::ensure!(
                std::fs::read_dir(dir).map_or(true, |mut d| d.next().is_none()),
                "--dump {}: the folder exists and is not empty; choose another",
                dir.display()
            );
            Some(crate::output::StagedDir::new(dir, false).context("--dump")?)
        }
        None => None,
    };
    let cfg = PhysicsConfig::default();
    let ks: Vec<u64> = (0..a.orders)
        .filter(|k| a.only.is_none_or(|o| o == k + 1))
        .collect();
    let scenes: Vec<(u64, Scene)> = ks
        .iter()
        .map(|&k| (k, generate_scene(a.seed, k, &[1, 2, 3, 4], &cfg)))
        .collect();
    let shelf: Shelf = scenes[0].1.shelf;
    let decisions = DecisionSettings {
        segmenter: a.segmenter.clone(),
        segmenter_model: a.segmenter_model.clone(),
        assessor: "ensemble".into(),
        members: vec!["statics".into(), "cnn".into(), "twin".into()],
        planner: "min".into(),
        noise_m: 0.005,
        shelf,
        friction: scenes[0].1.friction,
        drag_share: drag_share(&a),
        max_simulations: (a.max_simulations > 0).then_some(a.max_simulations),
    };
    segmenter(&a.segmenter, a.segmenter_model.as_deref()).context("--segmenter")?;
    let setting = Setting {
        camera: CameraConfig {
            noise: a.camera_noise,
            exposure: a.camera_exposure,
            depth: depth_sensor(&a),
            ..CameraConfig::default()
        },
        settings: RackSettings {
            variation,
            pull_m_s: a.pull_m_s,
        },
        decisions,
        pull: (a.pull_m_s > 0.0).then(|| Pull::picking(a.pull_m_s)),
        veto: !a.no_veto,
        pixel_check: pixel_check(&a),
        plan_exposure: a.plan_exposure,
        pulled_box: !a.no_pulled_box,
        dump: staged.as_ref().map(|d| d.path().to_path_buf()),
        face_height_check_m: face_height_check_m(&a).context("--segmenter")?,
    };
    let n = scenes.len() as u64;
    let pb = crate::output::progress(n * if a.no_check { 1 } else { 2 }, "orders");
    let t = Instant::now();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(a.jobs)
        .build()
        .context("--jobs")?;
    let runs: Vec<(OrderRun, Option<OrderRun>)> = pool.install(|| {
        scenes
            .par_iter()
            .map_init(
                || setting.decisions.decisions().expect("the decision stages"),
                |d, (k, scene)| -> Result<(OrderRun, Option<OrderRun>)> {
                    let k = *k;
                    let mut s = setting.decisions.clone();
                    s.shelf = scene.shelf;
                    s.friction = scene.friction;
                    let one = Setting {
                        decisions: s,
                        ..setting.clone()
                    };
                    d.plan.shelf = scene.shelf;
                    d.plan.friction = scene.friction;
                    d.classify.shelf = scene.shelf;
                    d.classify.friction = scene.friction;
                    let without = run_order(k, scene, a.seed, &one, d, false)?;
                    pb.inc(1);
                    let with = if a.no_check {
                        None
                    } else {
                        let r = run_order(k, scene, a.seed, &one, d, true)?;
                        pb.inc(1);
                        Some(r)
                    };
                    Ok((without, with))
                },
            )
            .collect::<Result<_>>()
    })?;
    pb.finish_and_clear();
    let secs = t.elapsed().as_secs_f64();
    if let Some(path) = &a.alarms {
        write_alarms(path, &ks, &runs)?;
    }
    if let Some(path) = &a.faces {
        write_faces(path, &runs)?;
    }
    if let Some(d) = staged {
        let lines = runs
            .iter()
            .filter_map(|r| r.1.as_ref())
            .flat_map(|r| r.dumped.clone());
        crate::output::write_lines_atomic(&d.path().join("steps.jsonl"), lines)?;
        d.commit().context("--dump")?;
    }
    let out = figures(&a, &runs, secs);
    if a.json {
        print_json(&out);
    } else {
        println!("{}", serde_json::to_string_pretty(&out)?);
    }
    Ok(())
}

/// `--faces`: every step sent to the robot, of both runs, a JSON line each.
fn write_faces(path: &std::path::Path, runs: &[(OrderRun, Option<OrderRun>)]) -> Result<()> {
    let lines = runs
        .iter()
        .flat_map(|r| {
            r.0.faces
                .iter()
                .chain(r.1.iter().flat_map(|w| w.faces.iter()))
        })
        .cloned();
    crate::output::write_lines_atomic(path, lines)
}

/// Every alarm and every surprise of the checked run, a JSON line each.
fn write_alarms(
    path: &std::path::Path,
    ks: &[u64],
    runs: &[(OrderRun, Option<OrderRun>)],
) -> Result<()> {
    let mut lines = Vec::new();
    for (k, r) in ks.iter().zip(runs) {
        for (i, st) in r.1.iter().flat_map(|w| w.steps.iter()).enumerate() {
            if st.alarm || st.surprise {
                let seen: Vec<serde_json::Value> = st
                    .seen_motion
                    .iter()
                    .map(|(id, cm, deg)| {
                        if cm.is_finite() {
                            json!([id, cm, deg])
                        } else {
                            json!([id, "off the shelf", null])
                        }
                    })
                    .collect();
                lines.push(serde_json::to_string(&json!({
                    "order": k + 1, "step": i, "surprise": st.surprise,
                    "moved": st.moved, "alarm": st.reason, "seen_motion_cm_deg": seen,
                    "depth_motion_cm": st.depth_motion.iter().map(|(id, cm)| if cm.is_finite() { json!([id, cm]) } else { json!([id, "off the shelf"]) }).collect::<Vec<_>>(),
                    "most_depth_motion_cm": st.most_depth_motion,
                    "depth_moved": st.depth_moved,
                }))?);
            }
        }
    }
    crate::output::write_lines_atomic(path, lines)?;
    Ok(())
}

/// The min planner's drag rule: `--drag-share`, else that of a robot pulling at `--pull-m-s`.
fn drag_share(a: &TwinArgs) -> Option<f64> {
    match a.drag_share {
        Some(d) => d.0,
        None => crate::flow::build::drag_share_of(a.pull_m_s),
    }
}

/// The benchmark's figures.
fn figures(a: &TwinArgs, runs: &[(OrderRun, Option<OrderRun>)], secs: f64) -> serde_json::Value {
    let n = runs.len() as f64;
    let harm_without: usize = runs.iter().map(|r| r.0.harmed).sum();
    if a.no_check {
        json!({
            "orders": runs.len(), "only": a.only, "seed": a.seed, "segmenter": a.segmenter,
            "variation": a.variation, "pull_m_s": a.pull_m_s, "camera_noise": a.camera_noise,
            "camera_exposure": a.camera_exposure,
            "fallen_per_1000_without_check": harm_without as f64 * 1000.0 / n,
            "picked_without_check": runs.iter().filter(|r| r.0.picked).count(),
            "face_height_check_m": face_height_check_m(a).ok().flatten(),
            "faces_too_tall_without_check": runs.iter().map(|r| r.0.face_too_tall).sum::<usize>(),
            "seconds": secs,
        })
    } else {
        let with: Vec<&OrderRun> = runs.iter().filter_map(|r| r.1.as_ref()).collect();
        // Steps carried out (a refused one moved nothing and is counted apart).
        let all: Vec<&StepStat> = with.iter().flat_map(|r| r.steps.iter()).collect();
        let refusals = all.iter().filter(|s| s.refused).count();
        let steps: Vec<&&StepStat> = all.iter().filter(|s| !s.refused).collect();
        let surprises = steps.iter().filter(|s| s.surprise).count();
        let caught = steps.iter().filter(|s| s.surprise && s.alarm).count();
        let false_alarms = steps.iter().filter(|s| s.alarm && !s.surprise).count();
        let mut ms: Vec<f64> = steps.iter().filter_map(|s| s.check_ms).collect();
        ms.sort_by(f64::total_cmp);
        let harm_with: usize = with.iter().map(|r| r.harmed).sum();
        // Steps without the check, for the surprises a run without it met.
        let steps_without: Vec<&StepStat> = runs.iter().flat_map(|r| r.0.steps.iter()).collect();
        json!({
            "orders": runs.len(),
            "only": a.only,
            "steps": steps.len(),
            "surprises": surprises,
            "caught": caught,
            "false_alarms": false_alarms,
            "false_alarm_rate": if steps.is_empty() { 0.0 } else { false_alarms as f64 / steps.len() as f64 },
            "fallen_per_1000_with_check": harm_with as f64 * 1000.0 / n,
            "fallen_per_1000_without_check": harm_without as f64 * 1000.0 / n,
            "check_ms_p50": pct(&ms, 0.5),
            "check_ms_p99": pct(&ms, 0.99),
            "refused_before_a_step": refusals,
            "orders_refused_by_the_twin": with.iter().filter(|r| r.steps.last().is_some_and(|s| s.refused)).count(),
            "steps_without_check": steps_without.len(),
            "surprises_without_check": steps_without.iter().filter(|s| s.surprise).count(),
            "picked_with_check": with.iter().filter(|r| r.picked).count(),
            "picked_without_check": runs.iter().filter(|r| r.0.picked).count(),
            "seed": a.seed, "segmenter": a.segmenter, "variation": a.variation,
            "pull_m_s": a.pull_m_s, "veto": !a.no_veto, "pixel_check": !a.no_pixel_check,
            "unexplained": !a.no_pixel_check && !a.no_unexplained,
            "match_exposure": !a.no_pixel_check && !a.no_exposure_match,
            "turn_deg": (!a.no_pixel_check && !a.no_turn_check)
                .then(|| a.turn_deg.unwrap_or(stackpick_watch::TURN_DEG)),
            "creep_m": pixel_check(a).and_then(|p| p.creep_m),
            "depth_camera": depth_sensor(a).map(|d| json!({"rms_at_1m": d.rms_at_1m, "dropout": d.dropout, "block_px": d.block_px})),
            "depth_m": pixel_check(a).and_then(|p| p.depth_m),
            "combined_sigmas": pixel_check(a).and_then(|p| p.combined_sigmas),
            "plan_exposure": a.plan_exposure,
            "pulled_box": !a.no_pulled_box,
            "camera_noise": a.camera_noise, "camera_exposure": a.camera_exposure, "seconds": secs,
            "jobs": a.jobs, "drag_share": drag_share(a),
            "max_simulations": (a.max_simulations > 0).then_some(a.max_simulations),
            "face_height_check_m": face_height_check_m(a).ok().flatten(),
            "faces_too_tall_with_check": with.iter().map(|r| r.face_too_tall).sum::<usize>(),
            "faces_too_tall_without_check": runs.iter().map(|r| r.0.face_too_tall).sum::<usize>(),
        })
    }
}

/// The twin's pixel check the flags ask for (None: `--no-pixel-check`), the turn check's
/// least turn `--turn-deg` where given.
fn pixel_check(a: &TwinArgs) -> Option<stackpick_watch::PixelCheck> {
    crate::live::config::pixel_check(
        !a.no_pixel_check,
        !a.no_unexplained,
        !a.no_exposure_match,
        !a.no_turn_check,
        !a.no_creep_check,
        a.depth && !a.no_depth_check,
        !a.no_combined_check,
    )
    .map(|p| stackpick_watch::PixelCheck {
        turn_deg: p.turn_deg.map(|d| a.turn_deg.unwrap_or(d)),
        creep_m: p.creep_m.map(|m| a.creep_m.unwrap_or(m)),
        depth_m: p.depth_m.map(|m| a.depth_m.unwrap_or(m)),
        combined_sigmas: p.combined_sigmas.map(|k| a.combined_sigmas.unwrap_or(k)),
        ..p
    })
}

/// The depth camera the flags ask for (None: an RGB camera).
fn depth_sensor(a: &TwinArgs) -> Option<stackpick_capture::DepthSensor> {
    let d = stackpick_capture::DepthSensor::default();
    a.depth.then(|| stackpick_capture::DepthSensor {
        rms_at_1m: a.depth_rms.unwrap_or(d.rms_at_1m),
        ..d
    })
}

/// The face-height check's tolerance of the run (None: `--no-face-height-check`).
fn face_height_check_m(a: &TwinArgs) -> Result<Option<f64>> {
    if a.no_face_height_check {
        return Ok(None);
    }
    crate::flow::build::face_height_check(&a.segmenter, a.segmenter_model.as_deref(), 0.005)
        .map(Some)
}
