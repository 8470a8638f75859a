//! `stackpick plan-bench`: every planner on generated structures, every plan executed step by
//! step in the ground-truth physics world.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};
use rayon::prelude::*;
use serde_json::json;
use stackpick_plan::{MinConfig, Planner, VariantDraw, Wall, forced_set_asides, planners};
use stackpick_schemas::{FaceRect, Plan, Scene, StepKind};
use stackpick_twin::generate::mix_seed;
use stackpick_twin::perceive::perturb_faces;
use stackpick_twin::{Execution, PhysicsConfig, complement_faces, execute_removals};

use super::eval::AssessorOpts;
use super::{CasesArg, generate, print_json};
use crate::output::{progress, write_lines_atomic};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Number of generated structures.
    #[arg(long, default_value_t = 300)]
    pub structures: u64,
    /// Seed of the structures (and of the perception noise).
    #[arg(long)]
    pub seed: u64,
    /// Assessor of the `paper` and `min` planners: cnn, statics, twin or ensemble.
    #[arg(long, default_value = "ensemble")]
    pub assessor: String,
    /// Each front-face edge the planners see moves by up to ± this (m); execution is in the
    /// true geometry.
    #[arg(long, default_value_t = 0.0)]
    pub noise: f64,
    /// Where the faces come from: `noise` (the true faces ± `--noise`) or `model` (the learned
    /// segmenter on a rendered frame of the wall; `--noise` is then the error the planners are
    /// told the faces carry, not added), or `model-fine` (the same with its full-resolution pass
    /// for small faces). A structure whose target the model does not find is refused by
    /// perception and counted apart.
    #[arg(long, value_enum, default_value = "noise")]
    pub perception: crate::perception::PerceptionKind,
    /// The learned segmenter's ONNX file, for `--perception model`.
    #[arg(long)]
    pub segmenter_model: Option<PathBuf>,
    /// Most targets per structure (the generator draws 1–3 or 1–2 by case; extra ones are
    /// dropped).
    #[arg(long, default_value_t = 2)]
    pub max_targets: usize,
    #[command(flatten)]
    pub cases: CasesArg,
    #[command(flatten)]
    pub opts: AssessorOpts,
    #[command(flatten)]
    pub min: MinArgs,
    #[command(flatten)]
    pub cycle: CycleTime,
    /// Execute the plans in a world that differs from the scene: `warehouse` (hidden mass,
    /// centre of mass and friction per box, as the simulated rack's `[rack] variation`) or
    /// `none`. The planners still assume the scene.
    #[arg(long, default_value = "none")]
    pub variation: String,
    /// Execute each removal as a pull towards the aisle at this speed (m/s; 0: boxes vanish,
    /// the label protocol's removal).
    #[arg(long, default_value_t = 0.0)]
    pub pull_m_s: f64,
    /// How the robot carries out a plan's steps: `faces` (the simulated rack's robot: each step
    /// goes to its face's centre and takes the box there, a face with no box there is a wasted
    /// move, and the order stops, to a person, at a face taller than the box scanned there by
    /// more than the face-height check's tolerance or a pick that reads a box not ordered) or
    /// `ids` (each step removes the box its face was matched to; a phantom face's step removes
    /// nothing — how this bench executed plans before session 33). From true faces ± noise both
    /// remove the same boxes.
    #[arg(long, value_enum, default_value = "faces")]
    pub robot: RobotModel,
    /// How an order names its targets to the planners when faces come from the segmenter:
    /// `pixel` (as the pipeline's orders do: each target is the face seen at its box's front
    /// face centre, `segment::box_at`; none there: refused by perception) or `matched` (the
    /// face matched to the target box at IoU ≥ 0.5; none: refused by perception — how this
    /// bench named them before session 33).
    #[arg(long, value_enum, default_value = "pixel")]
    pub targets: TargetsBy,
    /// The robot's face-height check off (`--robot faces`: `[robot] face_height_check =
    /// false`).
    #[arg(long)]
    pub no_face_height_check: bool,
    /// Write every structure's plans and executions (JSON Lines) here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print the result as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Budget of the `min` planner.
#[derive(Debug, Clone, clap::Args)]
pub struct MinArgs {
    /// Most stability assessments per plan of the `min` planner.
    #[arg(long, default_value_t = MinConfig::default().max_assessments)]
    pub max_assessments: usize,
    /// Most candidate subsets the `min` planner enumerates per plan.
    #[arg(long, default_value_t = MinConfig::default().max_subsets)]
    pub max_subsets: usize,
    /// Most rehearsals in the twin per plan of the `min` planner (0: none).
    #[arg(long, default_value_t = MinConfig::default().max_rehearsals)]
    pub max_rehearsals: usize,
    /// Most rehearsal simulations in the twin per order of the `min` planner, both searches
    /// and the fallback together; once spent the order is refused (0: no limit).
    #[arg(long, default_value_t = MinConfig::default().max_simulations.unwrap_or(0))]
    pub max_simulations: usize,
    /// Simulated seconds after each removal in a rehearsal.
    #[arg(long, value_parser = positive, default_value_t = MinConfig::default().rehearsal_step_s)]
    pub rehearsal_step_s: f64,
    /// A rehearsal whose wall only rocks where the plan works is made again with twice the
    /// substeps and contact frequency (as the labeller does; off by default).
    #[arg(long)]
    pub rehearsal_refine: bool,
    /// The rehearsal's motion thresholds as a fraction of the label's.
    #[arg(long, value_parser = positive, default_value_t = MinConfig::default().rehearsal_strictness)]
    pub rehearsal_strictness: f64,
    /// Rounds of rehearsal repair of the `min` planner's graph-G fallback (0: refuse at the
    /// fallback's first failed rehearsal).
    #[arg(long, default_value_t = MinConfig::default().fallback_repairs)]
    pub fallback_repairs: usize,
    /// Do not try the fallback cleared wider (by default, when its rehearsal fails on some walls
    /// the faces could be, it is also rehearsed with every box beside one it removes and what
    /// rests on those set aside too, and taken so when that fails on fewer).
    #[arg(long)]
    pub no_fallback_wider: bool,
    /// The fallback's rehearsal thresholds as a fraction of the label's.
    #[arg(long, value_parser = positive, default_value_t = MinConfig::default().fallback_strictness)]
    pub fallback_strictness: f64,
    /// Walls the faces could be (each edge moved again within the noise) on which the
    /// fallback is rehearsed besides the wall as seen.
    #[arg(long, default_value_t = MinConfig::default().fallback_variants)]
    pub fallback_variants: usize,
    /// The fallback is accepted when at most this share of its rehearsals fail (0: all must
    /// pass).
    #[arg(long, value_parser = share, default_value_t = MinConfig::default().fallback_accept)]
    pub fallback_accept: f64,
    /// A fallback refused by the count over every wall drawn also passes when it passes on every
    /// wall the faces could be that stands with nothing removed where it works, drawing this many
    /// at most (at least --fallback-variants); 0: off.
    #[arg(long, default_value_t = MinConfig::default().fallback_standing_draws.unwrap_or(0))]
    pub fallback_draws: usize,
    /// With `--fallback-draws`, at least this many walls the faces could be must stand (and
    /// pass): from 1 to 1 + --fallback-variants.
    #[arg(long, default_value_t = MinConfig::default().fallback_min_standing)]
    pub fallback_min_standing: usize,
    /// Take neighbours seen within the noise of each other as pushed together without first
    /// looking for a plan that also holds with them as seen.
    #[arg(long)]
    pub no_sides_as_seen: bool,
    /// A plan the search finds must also pass on the walls the faces could be, by the
    /// fallback's rule (--fallback-variants, --fallback-accept, --fallback-draws,
    /// --fallback-min-standing).
    #[arg(long)]
    pub search_on_variants: bool,
    /// How the walls the faces could be are drawn: `redraw` (every edge seen moved again within
    /// the noise, then rebuilt) or `sight` (the rebuild's joined edges moved together, every
    /// edge within the noise of the sight).
    #[arg(long, value_enum, default_value_t = DrawArg::from(MinConfig::default().variant_draw))]
    pub variant_draw: DrawArg,
    /// A box resting on a box to be pulled with more than this share of its weight (its
    /// centre of mass anywhere within 15 % of its width off its centre) is set aside first —
    /// the pull would drag it; `off`: boxes are judged as if they vanished. Default: the rule
    /// of a robot that pulls (`stackpick_plan::DRAG_SHARE`) with `--pull-m-s` above 0, off
    /// with boxes that vanish.
    #[arg(long, value_parser = share_or_off)]
    pub drag_share: Option<DragShare>,
}

/// `--drag-share`: a share, or off.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DragShare(pub Option<f64>);

pub fn share_or_off(v: &str) -> Result<DragShare, String> {
    match v {
        "off" => Ok(DragShare(None)),
        _ => share(v).map(|x| DragShare(Some(x))),
    }
}

impl std::fmt::Display for DragShare {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.0 {
            None => f.write_str("off"),
            Some(x) => write!(f, "{x}"),
        }
    }
}

/// `--variant-draw`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DrawArg {
    Redraw,
    Sight,
}

impl From<VariantDraw> for DrawArg {
    fn from(d: VariantDraw) -> Self {
        match d {
            VariantDraw::Redraw => DrawArg::Redraw,
            VariantDraw::WithinSight => DrawArg::Sight,
        }
    }
}

impl From<DrawArg> for VariantDraw {
    fn from(d: DrawArg) -> Self {
        match d {
            DrawArg::Redraw => VariantDraw::Redraw,
            DrawArg::Sight => VariantDraw::WithinSight,
        }
    }
}

/// A number from 0 to 1 (a share).
fn share(v: &str) -> Result<f64, String> {
    match v.parse::<f64>() {
        Ok(x) if (0.0..=1.0).contains(&x) => Ok(x),
        Ok(x) => Err(format!("must be a share from 0 to 1, got {x}")),
        Err(e) => Err(format!("not a number: {e}")),
    }
}

/// A finite number above 0 (a time or a fraction of the label's thresholds).
fn positive(v: &str) -> Result<f64, String> {
    match v.parse::<f64>() {
        Ok(x) if x.is_finite() && x > 0.0 => Ok(x),
        Ok(x) => Err(format!("must be a finite number above 0, got {x}")),
        Err(e) => Err(format!("not a number: {e}")),
    }
}

impl MinArgs {
    /// The settings for a robot that pulls boxes out at `pull_m_s` (0: they vanish; it sets
    /// the drag rule's default), or an error naming the flag whose value cannot be used with
    /// the others.
    pub fn config(&self, pull_m_s: f64) -> anyhow::Result<MinConfig> {
        if self.fallback_draws > 0 {
            anyhow::ensure!(
                self.fallback_draws >= self.fallback_variants,
                "--fallback-draws {} is below --fallback-variants {}: the walls that stand are \
                 drawn from at least as many as the count rehearses (0 turns it off)",
                self.fallback_draws,
                self.fallback_variants
            );
            anyhow::ensure!(
                (1..=1 + self.fallback_variants).contains(&self.fallback_min_standing),
                "--fallback-min-standing {} must be from 1 to {} (the wall as seen and \
                 --fallback-variants {}): more standing walls than are judged can never be found",
                self.fallback_min_standing,
                1 + self.fallback_variants,
                self.fallback_variants
            );
        }
        Ok(MinConfig {
            max_assessments: self.max_assessments,
            max_subsets: self.max_subsets,
            max_rehearsals: self.max_rehearsals,
            max_simulations: (self.max_simulations > 0).then_some(self.max_simulations),
            rehearsal_strictness: self.rehearsal_strictness,
            rehearsal_step_s: self.rehearsal_step_s,
            rehearsal_refine: self.rehearsal_refine,
            fallback_repairs: self.fallback_repairs,
            fallback_wider: !self.no_fallback_wider,
            fallback_strictness: self.fallback_strictness,
            fallback_variants: self.fallback_variants,
            fallback_accept: self.fallback_accept,
            fallback_standing_draws: (self.fallback_draws > 0).then_some(self.fallback_draws),
            fallback_min_standing: self.fallback_min_standing,
            sides_as_seen: !self.no_sides_as_seen,
            search_on_variants: self.search_on_variants,
            variant_draw: self.variant_draw.into(),
            drag_share: match self.drag_share {
                Some(d) => d.0,
                None => crate::flow::build::drag_share_of(pull_m_s),
            },
        })
    }
}

/// The cycle-time model: a pick cycle of a robot arm at a rack is ~10 s; a set-aside is the
/// same pull-and-place motion to a buffer, and the box is put back after the order (a second
/// motion). Linear, so total time ratios are bounded by the removal ratios.
#[derive(Debug, Clone, clap::Args)]
pub struct CycleTime {
    /// Seconds per target pick.
    #[arg(long, default_value_t = 10.0)]
    pub pick_s: f64,
    /// Seconds per set-aside (rack → buffer).
    #[arg(long, default_value_t = 10.0)]
    pub set_aside_s: f64,
    /// Seconds per return (buffer → rack) of a set-aside box.
    #[arg(long, default_value_t = 10.0)]
    pub return_s: f64,
}

impl CycleTime {
    pub fn of(&self, plan: &Plan) -> f64 {
        plan.steps
            .iter()
            .map(|s| match s.kind {
                StepKind::Pick => self.pick_s,
                StepKind::SetAside => self.set_aside_s + self.return_s,
            })
            .sum()
    }
}

/// What perception gives the planners for structure `i`: every face off by up to `noise`.
pub fn wall_for(scene: &Scene, seed: u64, i: u64, noise: f64) -> Wall {
    Wall {
        faces: perturb_faces(
            &complement_faces(scene, &[]),
            noise,
            mix_seed(seed ^ 0x91a7, i),
        ),
        shelf: scene.shelf,
        friction: scene.friction,
        noise_m: noise,
    }
}

/// The boxes a plan removes, in order.
pub fn removal_order(plan: &Plan) -> Vec<u32> {
    plan.steps.iter().map(|s| s.box_id).collect()
}

/// `--robot`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RobotModel {
    /// Each step at its face's centre, as the simulated rack's robot; its checks stop an order.
    Faces,
    /// Each step removes the box its face was matched to (phantoms: nothing).
    Ids,
}

/// `--targets`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum TargetsBy {
    /// The face seen at each target box's front face centre.
    Pixel,
    /// The face matched to each target box (IoU ≥ 0.5).
    Matched,
}

/// The faces `seen` at the centres of `scene`'s target boxes' front faces, as an order that
/// points at its boxes by pixel names them (the smallest face holding the point, first of
/// equals, as `segment::box_at` takes the smallest detection holding the pixel); two targets
/// in one face name it once. None when a centre shows no face.
pub fn targets_at_centres(scene: &Scene, seen: &[FaceRect]) -> Option<Vec<u32>> {
    let mut out = Vec::new();
    for t in &scene.targets {
        let b = scene.boxes.iter().find(|b| b.id == *t)?;
        let (cx, cy) = (b.x + b.w / 2.0, b.y + b.h / 2.0);
        let f = seen
            .iter()
            .filter(|f| (f.x..f.x + f.w).contains(&cx) && (f.y..f.y + f.h).contains(&cy))
            .reduce(|a, b| if b.w * b.h < a.w * a.h { b } else { a })?;
        if !out.contains(&f.id) {
            out.push(f.id);
        }
    }
    Some(out)
}

/// Why the robot stopped an order before a step (it goes to a person; nothing more moves).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RobotStop {
    /// The commanded face is taller than the box the scanner read at its centre by more than
    /// the face-height check's tolerance (a box standing on another seen as one face).
    FaceTooTall,
    /// A pick's face holds a box that was not ordered.
    WrongBox,
}

/// What the robot of the simulated rack takes for each step of `plan`, whose faces are `seen`
/// (by id), on the wall of `boxes` (the true front faces, where the boxes stand before the
/// plan): the box whose face holds the step's face centre among those not yet taken
/// (`execute::plant::box_at_face`, where the gripper goes); a face with no box there is a
/// wasted move. The order stops before a step whose face is taller than the box there by more
/// than `too_tall_m` (`plant::face_too_tall`; None: no check) or whose pick reads a box not in
/// `targets`. The boxes are taken where they stood before the plan: a box a step moved is
/// found at its old place (a step that moves one is already a collapse).
pub fn robot_removals(
    plan: &Plan,
    seen: &[FaceRect],
    boxes: &[stackpick_schemas::BoxSpec],
    targets: &[u32],
    too_tall_m: Option<f64>,
) -> (Vec<u32>, Option<(usize, RobotStop)>) {
    let mut left: Vec<stackpick_schemas::BoxSpec> = boxes.to_vec();
    let mut order = Vec::with_capacity(plan.steps.len());
    for (k, step) in plan.steps.iter().enumerate() {
        let Some(face) = seen.iter().find(|f| f.id == step.box_id) else {
            continue;
        };
        let Some(found) = stackpick_execute::plant::box_at_face(&left, face) else {
            continue;
        };
        if stackpick_execute::plant::face_too_tall(face, &left, found, too_tall_m) {
            return (order, Some((k, RobotStop::FaceTooTall)));
        }
        if step.kind == StepKind::Pick && !targets.contains(&found) {
            return (order, Some((k, RobotStop::WrongBox)));
        }
        left.retain(|b| b.id != found);
        order.push(found);
    }
    (order, None)
}

fn set_asides(plan: &Plan) -> usize {
    plan.steps
        .iter()
        .filter(|s| s.kind == StepKind::SetAside)
        .count()
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i]
}

/// The plan whose work counts for method `m`: its own, or graph G's (planner 0) when it
/// refused the order (a person then does graph G's work by hand).
fn counted(r: &Row, m: usize) -> &Plan {
    if r.plans[m].0.refused {
        &r.plans[0].0
    } else {
        &r.plans[m].0
    }
}

struct Row {
    scene: Scene,
    /// Set-asides that no planner can avoid (from the true geometry).
    forced: usize,
    plans: Vec<(Plan, f64)>,
    executions: Vec<Execution>,
    /// Per plan, where and why the robot stopped it (`--robot faces`).
    stops: Vec<Option<(usize, RobotStop)>>,
    /// The faces the planners were given (perception's, with the ids of the boxes they were
    /// matched to; phantoms from `PHANTOM_ID0`) and the boxes no face was matched to.
    seen: Vec<FaceRect>,
    missed: Vec<u32>,
}

pub fn run(a: Args) -> Result<()> {
    anyhow::ensure!(
        a.noise.is_finite() && (0.0..=0.1).contains(&a.noise),
        "--noise must be within [0, 0.1] m, got {}",
        a.noise
    );
    anyhow::ensure!(a.structures > 0, "--structures must be at least 1");
    anyhow::ensure!(a.max_targets > 0, "--max-targets must be at least 1");
    let assessor: Arc<dyn stackpick_classify::StabilityAssessor> =
        Arc::from(a.opts.build(&a.assessor)?);
    crate::cnn::refuse_training_seed(&a.assessor, &a.opts, a.seed)?;
    let planners = planners(assessor, a.min.config(a.pull_m_s)?);
    let mut scenes = generate(a.seed, 0, a.structures, &a.cases.cases, !a.json);
    for s in &mut scenes {
        s.targets.truncate(a.max_targets);
    }
    let perception =
        crate::perception::Perception::new(a.perception, a.noise, a.segmenter_model.as_deref())?;
    let (rows, unseen) = plan_all(&a, &planners, &perception, scenes)?;
    let world = ExecWorld::of(&a)?;
    let rows = execute_all(rows, &world);
    let names: Vec<String> = planners.iter().map(|p| p.name().to_owned()).collect();
    let mut methods = serde_json::Map::new();
    for (m, name) in names.iter().enumerate() {
        methods.insert(name.clone(), method_figures(&a, &rows, m));
    }
    let mut out = summary(&a, &rows, &names, methods);
    out["perception"] = json!(a.perception.name());
    out["targets_not_seen"] = json!(unseen);
    out["structures_planned"] = json!(rows.len());
    out["walls_without_a_standing_truth"] =
        json!(world.unstanding.load(std::sync::atomic::Ordering::Relaxed));
    if let Some(path) = &a.out {
        write_rows(path, &rows)?;
    }
    if a.json {
        print_json(&out);
    } else {
        print_table(&a, &rows, &names, &out);
    }
    Ok(())
}

/// Plans every structure with every planner, one structure at a time (so the latency is that
/// of one order on this machine).
/// Structures whose target perception did not find are not planned: their ids are returned.
fn plan_all(
    a: &Args,
    planners: &[Box<dyn Planner>],
    perception: &crate::perception::Perception,
    scenes: Vec<Scene>,
) -> Result<(Vec<Row>, Vec<String>)> {
    let pb = progress(scenes.len() as u64, "plan");
    let mut rows = Vec::with_capacity(scenes.len());
    let mut unseen = Vec::new();
    for (i, scene) in scenes.into_iter().enumerate() {
        let mut missed = Vec::new();
        let mut planned_targets = scene.targets.clone();
        let wall = match perception {
            crate::perception::Perception::Noise(n) => wall_for(&scene, a.seed, i as u64, *n),
            crate::perception::Perception::Model { .. } => {
                let seen = perception
                    .see(&scene, mix_seed(a.seed ^ 0x5e6, i as u64))
                    .with_context(|| format!("segmenting {}", scene.id))?;
                let ordered = match a.targets {
                    TargetsBy::Matched => seen.sees(&scene.targets).then(|| scene.targets.clone()),
                    TargetsBy::Pixel => targets_at_centres(&scene, &seen.faces),
                };
                let Some(ordered) = ordered else {
                    unseen.push(scene.id.clone());
                    pb.inc(1);
                    continue;
                };
                planned_targets = ordered;
                missed = seen.missed;
                Wall {
                    faces: seen.faces,
                    shelf: scene.shelf,
                    friction: scene.friction,
                    noise_m: a.noise,
                }
            }
        };
        let mut plans = Vec::new();
        for p in planners {
            let t = Instant::now();
            let plan = p
                .plan(&wall, &planned_targets)
                .with_context(|| format!("planning {} with {}", scene.id, p.name()))?;
            plans.push((plan, t.elapsed().as_secs_f64() * 1e3));
        }
        let forced = forced_set_asides(
            &stackpick_twin::SupportGraph::from_scene(&scene),
            &scene.targets,
        )
        .len();
        rows.push(Row {
            forced,
            scene,
            plans,
            executions: Vec::new(),
            stops: Vec::new(),
            seen: wall.faces,
            missed,
        });
        pb.inc(1);
    }
    pb.finish_and_clear();
    Ok((rows, unseen))
}

/// The world plans are executed in.
struct ExecWorld {
    variation: stackpick_capture::Variation,
    seed: u64,
    pull: Option<stackpick_twin::Pull>,
    robot: RobotModel,
    /// The face-height check's tolerance (m) of `--robot faces`; None: off, or `--robot ids`.
    too_tall_m: Option<f64>,
    /// Walls for which no drawn hidden truth stood (the last draw was used).
    unstanding: std::sync::atomic::AtomicUsize,
}

impl ExecWorld {
    fn of(a: &Args) -> Result<Self> {
        let variation = match a.variation.as_str() {
            "none" => stackpick_capture::Variation::None,
            "warehouse" => stackpick_capture::Variation::Warehouse,
            other => anyhow::bail!("--variation {other:?}: choose none or warehouse"),
        };
        anyhow::ensure!(
            (0.0..=5.0).contains(&a.pull_m_s),
            "--pull-m-s {}: outside [0, 5] m/s (0: boxes vanish)",
            a.pull_m_s
        );
        Ok(Self {
            variation,
            seed: a.seed,
            pull: (a.pull_m_s > 0.0).then(|| stackpick_twin::Pull::picking(a.pull_m_s)),
            robot: a.robot,
            too_tall_m: if a.no_face_height_check || a.robot == RobotModel::Ids {
                None
            } else if a.perception == crate::perception::PerceptionKind::Noise {
                // Faces off by at most the noise on each edge: the check's rule with the
                // noise as the p95 error.
                Some(crate::flow::build::FACE_HEIGHT_CHECK_FLOOR_M.max(2.0 * a.noise))
            } else {
                Some(crate::flow::build::face_height_check(
                    &a.perception.name(),
                    a.segmenter_model.as_deref(),
                    a.noise,
                )?)
            },
            unstanding: Default::default(),
        })
    }
}

/// Executes every plan in the ground truth (with `world`'s hidden truth and pulls), in
/// parallel.
fn execute_all(mut rows: Vec<Row>, world: &ExecWorld) -> Vec<Row> {
    let cfg = PhysicsConfig::execution();
    let pb = progress(rows.len() as u64, "execute");
    rows.par_iter_mut().enumerate().for_each(|(k, r)| {
        // A hidden truth the wall stands under (a standing wall in a warehouse stands).
        let (truth, stands) = stackpick_capture::draw_standing_truth(
            &r.scene,
            world.variation,
            stackpick_twin::generate::mix_seed(world.seed ^ 0x7a11, k as u64),
            &cfg,
        );
        if !stands {
            world
                .unstanding
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        }
        let (executions, stops) = r
            .plans
            .iter()
            .map(|(p, _)| {
                let (order, stop) = match world.robot {
                    RobotModel::Faces => robot_removals(
                        p,
                        &r.seen,
                        &r.scene.boxes,
                        &r.scene.targets,
                        world.too_tall_m,
                    ),
                    // A phantom face's set-aside finds nothing to lift: a wasted move.
                    RobotModel::Ids => (
                        removal_order(p)
                            .into_iter()
                            .filter(|id| *id < crate::perception::PHANTOM_ID0)
                            .collect(),
                        None,
                    ),
                };
                let e = if world.variation == stackpick_capture::Variation::None
                    && world.pull.is_none()
                {
                    execute_removals(&r.scene, &order, &cfg)
                } else {
                    stackpick_twin::execute_removals_in(&r.scene, &order, &cfg, &truth, world.pull)
                };
                (e, stop)
            })
            .unzip();
        r.executions = executions;
        r.stops = stops;
        pb.inc(1);
    });
    pb.finish_and_clear();

    rows
}

/// One planner's figures over every structure.
fn method_figures(a: &Args, rows: &[Row], m: usize) -> serde_json::Value {
    let mut ms: Vec<f64> = rows.iter().map(|r| r.plans[m].1).collect();
    ms.sort_by(f64::total_cmp);
    let removed: usize = rows.iter().map(|r| set_asides(counted(r, m))).sum();
    let collapses = rows
        .iter()
        .filter(|r| r.executions[m].collapsed_at.is_some())
        .count();
    let collapsed_boxes: usize = rows
        .iter()
        .filter_map(|r| r.executions[m].steps.last().map(|s| s.moved.len()))
        .sum();
    let drifts = rows
        .iter()
        .filter(|r| r.executions[m].drifted_at.is_some() && r.executions[m].collapsed_at.is_none())
        .count();
    let fallbacks = rows.iter().filter(|r| r.plans[m].0.fallback).count();
    let refused = rows.iter().filter(|r| r.plans[m].0.refused).count();
    // Orders carried out to the end, without a collapse, that did not take every target (two
    // targets seen as one face: the robot takes one box there).
    let targets_left = rows
        .iter()
        .zip(rows.iter().map(|r| &r.executions[m]))
        .filter(|(r, e)| {
            !r.plans[m].0.refused
                && r.stops[m].is_none()
                && e.collapsed_at.is_none()
                && !r
                    .scene
                    .targets
                    .iter()
                    .all(|t| e.steps.iter().any(|s| s.removed == *t))
        })
        .count();
    let stopped = |why: RobotStop| {
        rows.iter()
            .filter(|r| r.stops[m].is_some_and(|(_, w)| w == why))
            .count()
    };
    let direct = rows
        .iter()
        .filter(|r| !r.plans[m].0.refused && set_asides(&r.plans[m].0) == 0)
        .count();
    let assessments: usize = rows.iter().map(|r| r.plans[m].0.assessments).sum();
    let pick_time: f64 = rows.iter().map(|r| a.cycle.of(counted(r, m))).sum();
    let mut per_case: BTreeMap<u8, (usize, usize, usize)> = BTreeMap::new();
    for r in rows {
        let e = per_case.entry(r.scene.case).or_default();
        e.0 += 1;
        e.1 += set_asides(counted(r, m));
        e.2 += usize::from(r.executions[m].collapsed_at.is_some());
    }
    json!({
        "removed": removed,
        "collapses": collapses,
        "collapsed_boxes": collapsed_boxes,
        "drifts": drifts,
        "direct_picks": direct,
        "fallbacks": fallbacks,
        "refused": refused,
        "stopped_by_robot": {"face_too_tall": stopped(RobotStop::FaceTooTall), "wrong_box": stopped(RobotStop::WrongBox)},
        "targets_left": targets_left,
        "assessments_mean": assessments as f64 / rows.len() as f64,
        "plan_ms_p50": percentile(&ms, 0.5),
        "plan_ms_p95": percentile(&ms, 0.95),
        "plan_ms_max": ms.last().copied().unwrap_or(f64::NAN),
        "pick_time_s": pick_time,
        "per_case": per_case.iter().map(|(c, (n, rem, col))| (c.to_string(),
            json!({"structures": n, "removed": rem, "collapses": col})))
            .collect::<serde_json::Map<_, _>>(),
    })
}

/// The run's figures, with the method table and min against graph G.
fn summary(
    a: &Args,
    rows: &[Row],
    names: &[String],
    methods: serde_json::Map<String, serde_json::Value>,
) -> serde_json::Value {
    let idx = |n: &str| names.iter().position(|x| x == n).expect("planner");
    let (g, mi) = (idx("graph-g"), idx("min"));
    let total = |m: usize| -> (f64, f64) {
        rows.iter().fold((0.0, 0.0), |acc, r| {
            (
                acc.0 + set_asides(counted(r, m)) as f64,
                acc.1 + a.cycle.of(counted(r, m)),
            )
        })
    };
    let ((gr, gt), (mr, mt)) = (total(g), total(mi));
    let with_removals: Vec<&Row> = rows
        .iter()
        .filter(|r| set_asides(&r.plans[g].0) > 0)
        .collect();
    let mean = |f: &dyn Fn(&Row) -> f64| -> f64 {
        with_removals.iter().map(|r| f(r)).sum::<f64>() / with_removals.len().max(1) as f64
    };
    let ratio_mean =
        mean(&|r| set_asides(counted(r, mi)) as f64 / set_asides(&r.plans[g].0) as f64);
    let ratio_time_mean = mean(&|r| a.cycle.of(counted(r, mi)) / a.cycle.of(&r.plans[g].0));
    json!({
        "structures": rows.len(),
        "seed": a.seed,
        "noise_m": a.noise, "variation": a.variation, "pull_m_s": a.pull_m_s,
        "assessor": a.assessor,
        "members": if a.assessor == "ensemble" { json!(a.opts.members) } else { json!(null) },
        "targets": rows.iter().map(|r| r.scene.targets.len()).sum::<usize>(),
        "structures_graph_g_removes": with_removals.len(),
        "forced_set_asides": rows.iter().map(|r| r.forced).sum::<usize>(),
        "ratio_forced_total": rows.iter().map(|r| r.forced).sum::<usize>() as f64 / gr.max(1.0),
        "ratio_forced_mean": mean(&|r| r.forced as f64 / set_asides(&r.plans[g].0) as f64),
        "methods": methods,
        "ratio_total": mr / gr.max(1.0),
        "ratio_mean": ratio_mean,
        "ratio_pick_time_total": mt / gt.max(1e-9),
        "ratio_pick_time_mean": ratio_time_mean,
        "cycle_time_s": {"pick": a.cycle.pick_s, "set_aside": a.cycle.set_aside_s, "return": a.cycle.return_s},
        "min_budget": {"max_assessments": a.min.max_assessments, "max_subsets": a.min.max_subsets, "max_rehearsals": a.min.max_rehearsals, "max_simulations": (a.min.max_simulations > 0).then_some(a.min.max_simulations), "rehearsal_strictness": a.min.rehearsal_strictness, "fallback_repairs": a.min.fallback_repairs, "fallback_wider": !a.min.no_fallback_wider, "fallback_strictness": a.min.fallback_strictness, "fallback_variants": a.min.fallback_variants, "fallback_accept": a.min.fallback_accept, "fallback_draws": a.min.fallback_draws, "fallback_min_standing": a.min.fallback_min_standing, "sides_as_seen": !a.min.no_sides_as_seen, "search_on_variants": a.min.search_on_variants, "variant_draw": format!("{:?}", a.min.variant_draw).to_lowercase(), "drag_share": a.min.config(a.pull_m_s).ok().and_then(|c| c.drag_share)},
    })
}

/// One line per structure: its plans and what they did.
fn write_rows(path: &std::path::Path, rows: &[Row]) -> Result<()> {
    write_lines_atomic(
        path,
        rows.iter().map(|r| {
            json!({
                "id": r.scene.id, "case": r.scene.case, "targets": r.scene.targets,
                "forced_set_asides": r.forced,
                "seen": r.seen, "missed": r.missed,
                "plans": r.plans.iter().zip(&r.executions).zip(&r.stops).map(|(((p, ms), e), stop)| json!({
                    "plan": p, "plan_ms": ms,
                    "stopped_by_robot": stop.map(|(k, why)| json!({"step": k, "why": why})),
                    "collapsed_at": e.collapsed_at,
                    "removed": e.steps.iter().map(|s| s.removed).collect::<Vec<_>>(),
                    "drifted_at": e.drifted_at,
                    "moved": e.steps.last().map(|s| s.moved.clone()).unwrap_or_default(),
                })).collect::<Vec<_>>(),
            })
            .to_string()
        }),
    )?;
    Ok(())
}

/// The method table on stdout.
fn print_table(a: &Args, rows: &[Row], names: &[String], out: &serde_json::Value) {
    println!(
        "{} structures, seed {}, noise ±{} m, assessor {}",
        rows.len(),
        a.seed,
        a.noise,
        a.assessor
    );
    println!(
        "{:<8} {:>8} {:>10} {:>10} {:>8} {:>12} {:>12}",
        "method", "removed", "collapses", "fallbacks", "refused", "plan p95 ms", "pick time s"
    );
    for n in names {
        let m = &out["methods"][n];
        println!(
            "{:<8} {:>8} {:>10} {:>10} {:>8} {:>12.1} {:>12.0}",
            n,
            m["removed"],
            m["collapses"],
            m["fallbacks"],
            m["refused"],
            m["plan_ms_p95"].as_f64().unwrap_or(f64::NAN),
            m["pick_time_s"].as_f64().unwrap_or(f64::NAN)
        );
    }
    println!(
        "min / graph-g removals: {:.3} (totals), {:.3} (mean per structure); pick time {:.3} / {:.3}",
        out["ratio_total"].as_f64().unwrap_or(f64::NAN),
        out["ratio_mean"].as_f64().unwrap_or(f64::NAN),
        out["ratio_pick_time_total"].as_f64().unwrap_or(f64::NAN),
        out["ratio_pick_time_mean"].as_f64().unwrap_or(f64::NAN)
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use stackpick_schemas::{BoxSpec, PlanStep};

    fn b(id: u32, x: f64, y: f64, w: f64, h: f64) -> BoxSpec {
        BoxSpec {
            id,
            x,
            y,
            w,
            h,
            d: 0.4,
            mass: None,
        }
    }

    fn face(id: u32, x: f64, y: f64, w: f64, h: f64) -> FaceRect {
        FaceRect { id, x, y, w, h }
    }

    fn plan(steps: &[(StepKind, u32)]) -> Plan {
        Plan {
            planner: "min".into(),
            targets: vec![0],
            steps: steps
                .iter()
                .map(|&(kind, box_id)| PlanStep {
                    kind,
                    box_id,
                    reason: String::new(),
                })
                .collect(),
            explanation: String::new(),
            fallback: false,
            refused: false,
            assessments: 0,
        }
    }

    /// Target 0 on the floor; 1 and 2 side by side on it; 3 standing on 1; 4 beside 0.
    fn wall() -> Vec<BoxSpec> {
        vec![
            b(0, 0.0, 0.0, 0.6, 0.3),
            b(1, 0.0, 0.3, 0.3, 0.3),
            b(2, 0.3, 0.3, 0.3, 0.3),
            b(3, 0.0, 0.6, 0.3, 0.3),
            b(4, 0.6, 0.0, 0.4, 0.3),
        ]
    }

    const P: u32 = crate::perception::PHANTOM_ID0;

    #[test]
    fn the_robot_takes_the_box_at_each_faces_centre_and_stops_where_its_checks_say() {
        use StepKind::{Pick, SetAside};
        let boxes = wall();
        // Faces seen within a few millimetres of their boxes: the boxes they were matched to.
        let seen = vec![
            face(0, 0.004, 0.0, 0.59, 0.302),
            face(3, 0.0, 0.6, 0.3, 0.3),
            face(1, 0.002, 0.3, 0.3, 0.3),
            face(2, 0.3, 0.3, 0.3, 0.3),
        ];
        let p = plan(&[(SetAside, 3), (SetAside, 1), (SetAside, 2), (Pick, 0)]);
        assert_eq!(
            robot_removals(&p, &seen, &boxes, &[0], Some(0.056)),
            (vec![3, 1, 2, 0], None)
        );
        // 1 and 2 seen as one face 0.6 wide (a phantom): the gripper, at its centre x = 0.3,
        // takes 2 (the half-open faces give the point to the box on the right); 1 stays.
        let merged = vec![
            face(0, 0.0, 0.0, 0.6, 0.3),
            face(3, 0.0, 0.6, 0.3, 0.3),
            face(P, 0.0, 0.3, 0.6, 0.3),
        ];
        let p = plan(&[(SetAside, 3), (SetAside, P), (Pick, 0)]);
        assert_eq!(
            robot_removals(&p, &merged, &boxes, &[0], Some(0.056)),
            (vec![3, 2, 0], None)
        );
        // 3 standing on 1 seen as one face 0.6 tall: taller than the box at its centre (3, at
        // y = 0.6) by 0.3 m, far beyond the tolerance, so the order stops before that step.
        let stacked = vec![
            face(0, 0.0, 0.0, 0.6, 0.3),
            face(P, 0.0, 0.3, 0.3, 0.6),
            face(2, 0.3, 0.3, 0.3, 0.3),
        ];
        let p = plan(&[(SetAside, 2), (SetAside, P), (Pick, 0)]);
        assert_eq!(
            robot_removals(&p, &stacked, &boxes, &[0], Some(0.056)),
            (vec![2], Some((1, RobotStop::FaceTooTall)))
        );
        // Without the check the robot takes the box at the centre (3); 1 stays on the target.
        assert_eq!(
            robot_removals(&p, &stacked, &boxes, &[0], None),
            (vec![2, 3, 0], None)
        );
        // A face where no box is: a wasted move. A pick whose face holds box 4: the wrong box.
        let odd = vec![face(P, 1.5, 1.5, 0.2, 0.2), face(0, 0.55, 0.0, 0.4, 0.3)];
        let p = plan(&[(SetAside, P), (Pick, 0)]);
        assert_eq!(
            robot_removals(&p, &odd, &boxes, &[0], Some(0.056)),
            (vec![], Some((1, RobotStop::WrongBox)))
        );
    }

    #[test]
    fn an_order_names_the_faces_seen_at_its_boxes_centres() {
        let scene = Scene {
            format: stackpick_schemas::SCENE_FORMAT_V1.into(),
            id: "t".into(),
            case: 1,
            shelf: stackpick_schemas::Shelf {
                width: 2.0,
                height: 2.0,
                depth: 0.6,
                side_walls: true,
            },
            friction: 0.5,
            boxes: wall(),
            targets: vec![1, 2],
            envelope: None,
        };
        // 1 and 2 (centres (0.15, 0.45) and (0.45, 0.45)) seen as one face: named once.
        let merged = vec![face(0, 0.0, 0.0, 0.6, 0.3), face(P, 0.0, 0.3, 0.6, 0.3)];
        assert_eq!(targets_at_centres(&scene, &merged), Some(vec![P]));
        // Seen apart, a face each, in the order's order.
        let apart = vec![face(2, 0.3, 0.3, 0.3, 0.3), face(1, 0.0, 0.3, 0.3, 0.3)];
        assert_eq!(targets_at_centres(&scene, &apart), Some(vec![1, 2]));
        // A face seen over the left half of box 2 only misses its centre: refused.
        let part = vec![face(1, 0.0, 0.3, 0.3, 0.3), face(P, 0.3, 0.3, 0.14, 0.3)];
        assert_eq!(targets_at_centres(&scene, &part), None);
        // A face drawn over both beside box 1's own face: box 1's centre lies in both and
        // names the smaller, its own; box 2's only in the merged face, which it names.
        let both = vec![face(P, 0.0, 0.3, 0.6, 0.3), face(1, 0.0, 0.3, 0.3, 0.3)];
        assert_eq!(targets_at_centres(&scene, &both), Some(vec![1, P]));
    }

    #[test]
    fn from_true_faces_within_a_centimetre_the_robot_takes_the_boxes_the_plan_names() {
        // A face whose edges are each within 1 cm of its box has its centre within 1 cm of the
        // box's, inside a box at least 2 cm on a side, and is at most 2 cm taller: the robot
        // takes exactly the plan's boxes and never stops (so `--robot faces` and `--robot ids`
        // execute the same removals for `--perception noise`).
        let boxes = wall();
        let truth: Vec<FaceRect> = boxes
            .iter()
            .map(|b| face(b.id, b.x, b.y, b.w, b.h))
            .collect();
        let p = plan(&[
            (StepKind::SetAside, 3),
            (StepKind::SetAside, 1),
            (StepKind::SetAside, 2),
            (StepKind::Pick, 0),
        ]);
        for seed in 0..200 {
            let seen = perturb_faces(&truth, 0.01, seed);
            assert_eq!(
                robot_removals(&p, &seen, &boxes, &[0], Some(0.03)),
                (removal_order(&p), None),
                "seed {seed}"
            );
        }
    }
}
