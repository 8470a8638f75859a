//! Building a node from the run's config: each process (or thread) builds its own stage only.

use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use stackpick_capture::CameraConfig;
use stackpick_capture::stage::{Capture, Pictures};
use stackpick_classify::StabilityAssessor;
use stackpick_classify::stage::Classify;
use stackpick_complement::RenderConfig;
use stackpick_complement::stage::Complement;
use stackpick_execute::stage::Execute;
use stackpick_plan::stage::Plan;
use stackpick_schemas::Shelf;
use stackpick_schemas::events::{FrameSource, StageId};
use stackpick_segment::Segmenter;
use stackpick_segment::stage::Segment;

use super::node::{Link, Node, Runnable};
use super::transport::Transport;
use crate::live::{RunConfig, decision_context, load_frames};

/// What every node of a run is built from.
#[derive(Debug, Clone)]
pub struct Setup {
    pub cfg: RunConfig,
    /// The shelf and friction the decisions assume.
    pub shelf: Shelf,
    pub friction: f64,
    /// Start of the run (ns since the UNIX epoch), for the events' stamps.
    pub epoch_ns: u64,
    /// Fault injection: this node crashes when its input for this order arrives.
    pub crash: Option<(StageId, u64)>,
    /// The robot's face-height check's tolerance (m; None: off, or no rack to check).
    pub face_height_check_m: Option<f64>,
}

impl Setup {
    pub fn new(cfg: RunConfig, epoch_ns: u64, crash: Option<(StageId, u64)>) -> Result<Self> {
        let (shelf, friction) = decision_context(&cfg)?;
        let face_height_check_m = if cfg.robot.face_height_check && cfg.rack.source == "sim" {
            Some(face_height_check(
                &cfg.stages.segmenter,
                cfg.stages.segmenter_model.as_deref(),
                cfg.stages.noise_m,
            )?)
        } else {
            None
        };
        Ok(Self {
            cfg,
            shelf,
            friction,
            epoch_ns,
            crash,
            face_height_check_m,
        })
    }

    /// The simulated camera's settings.
    pub fn camera(&self) -> CameraConfig {
        let c = &self.cfg.camera;
        CameraConfig {
            width: c.width,
            height: c.height,
            jitter_m: c.jitter_m,
            jitter_rad: c.jitter_rad,
            noise: c.noise,
            exposure: c.exposure,
            depth: c.depth_sensor(),
        }
    }

    fn crash_of(&self, id: StageId) -> Option<u64> {
        self.crash.filter(|c| c.0 == id).map(|c| c.1)
    }
}

/// The ONNX file of the learned segmenter called `name`: `model_path` if given, else the
/// committed one (`seg4.onnx` for `model-4`, `seg.onnx` for `model` and `model-fine`).
pub fn learned_model_path(name: &str, model_path: Option<&std::path::Path>) -> std::path::PathBuf {
    let committed = if name == "model-4" {
        stackpick_segment::model::model_4_path
    } else {
        stackpick_segment::model::default_model_path
    };
    model_path.map_or_else(committed, std::path::Path::to_path_buf)
}

/// The segmenter called `name`: `model-4` (the default learned one), `model` (the first) or
/// `model-fine` (`model` with its full-resolution pass), from [`learned_model_path`]; `yolo`
/// (a YOLOv8-seg export at `model_path`) or `sim-truth` (the instance-id oracle).
pub fn segmenter(name: &str, model_path: Option<&std::path::Path>) -> Result<Segmenter> {
    match name {
        "sim-truth" => Ok(Segmenter::SimTruth),
        "model" | "model-fine" | "model-4" => {
            let path = learned_model_path(name, model_path);
            let mut m = stackpick_segment::model::LearnedSegmenter::load(&path, 2)?;
            if name == "model-fine" && m.fine.is_none() {
                m.fine = Some(stackpick_segment::model::FinePass::default());
            }
            Ok(Segmenter::Model(Arc::new(m)))
        }
        "yolo" => {
            let Some(path) = model_path else {
                bail!(
                    "--segmenter yolo needs --segmenter-model FILE.onnx (an ultralytics YOLOv8-seg export)"
                );
            };
            let m = stackpick_segment::yolo::YoloSegmenter::load(path, 2)?;
            Ok(Segmenter::Yolo(Arc::new(m)))
        }
        other => bail!(
            "unknown segmenter {other:?} (`model`, `model-fine` (the model with its full-resolution pass for small faces), `model-4` (the model whose cells are 4 frame pixels), `yolo` with --segmenter-model, or `sim-truth`, the test oracle)"
        ),
    }
}

/// The assessor called `name` (with its ensemble's members).
pub fn assessor(name: &str, members: &[String]) -> Result<Arc<dyn StabilityAssessor>> {
    Ok(Arc::from(crate::assessors::make(
        name,
        None,
        members,
        stackpick_classify::ensemble::Policy::Unanimous,
    )?))
}

/// The decision stages, as replay runs them (and as the nodes of a run are made).
pub struct Decisions {
    pub segment: Segment,
    pub complement: Complement,
    pub classify: Classify,
    pub plan: Plan,
}

/// The settings the decision stages are made from (a config's, or a recording's).
#[derive(Debug, Clone)]
pub struct DecisionSettings {
    pub segmenter: String,
    pub segmenter_model: Option<std::path::PathBuf>,
    pub assessor: String,
    pub members: Vec<String>,
    pub planner: String,
    pub noise_m: f64,
    pub shelf: Shelf,
    pub friction: f64,
    /// The min planner's drag rule (`MinConfig::drag_share`; see [`drag_share_of`]).
    pub drag_share: Option<f64>,
    /// The min planner's budget of rehearsal simulations per order (`MinConfig::
    /// max_simulations`).
    pub max_simulations: Option<usize>,
}

/// The min planner's drag rule for a robot that pulls boxes out at `pull_m_s` (0: they
/// vanish): `stackpick_plan::DRAG_SHARE` when it pulls, off when boxes vanish — the planner
/// knows how its robot takes a box out (lifted 5 mm and pulled, so friction drags what rests
/// on it), not the rack's hidden masses and frictions.
pub fn drag_share_of(pull_m_s: f64) -> Option<f64> {
    (pull_m_s > 0.0).then_some(stackpick_plan::DRAG_SHARE)
}

impl DecisionSettings {
    pub fn of(s: &Setup) -> Self {
        let st = &s.cfg.stages;
        Self {
            segmenter: st.segmenter.clone(),
            segmenter_model: st.segmenter_model.clone(),
            assessor: st.assessor.clone(),
            members: st.members.clone(),
            planner: st.planner.clone(),
            noise_m: st.noise_m,
            shelf: s.shelf,
            friction: s.friction,
            drag_share: drag_share_of(s.cfg.robot.pull_m_s),
            max_simulations: stackpick_plan::MinConfig::default().max_simulations,
        }
    }

    fn classify(&self) -> Result<Classify> {
        Ok(Classify {
            assessor: assessor(&self.assessor, &self.members)?,
            shelf: self.shelf,
            friction: self.friction,
            noise_m: self.noise_m,
        })
    }

    fn plan(&self) -> Result<Plan> {
        let a = assessor(&self.assessor, &self.members)?;
        let min = stackpick_plan::MinConfig {
            drag_share: self.drag_share,
            max_simulations: self.max_simulations,
            ..Default::default()
        };
        let Some(planner) = stackpick_plan::planner(&self.planner, a, min) else {
            bail!(
                "unknown planner {:?}; choose one of {:?}",
                self.planner,
                stackpick_plan::PLANNERS
            );
        };
        Ok(Plan {
            planner,
            shelf: self.shelf,
            friction: self.friction,
            noise_m: self.noise_m,
        })
    }

    /// All four decision stages.
    pub fn decisions(&self) -> Result<Decisions> {
        Ok(Decisions {
            segment: Segment {
                segmenter: segmenter(&self.segmenter, self.segmenter_model.as_deref())?,
            },
            complement: Complement {
                render: RenderConfig::default(),
            },
            classify: self.classify()?,
            plan: self.plan()?,
        })
    }
}

/// The capture stage of a run: the simulated camera, or the frames of a folder or recording.
pub fn capture(s: &Setup) -> Result<Capture> {
    let pictures = match load_frames(&s.cfg)? {
        Some(l) => Pictures::Loaded {
            source: l.source,
            frames: l.frames,
        },
        None => Pictures::Sim {
            camera: s.camera(),
            seed: s.cfg.rack.camera_seed,
            point_targets: s.cfg.stages.segmenter != "sim-truth",
        },
    };
    Ok(Capture { pictures })
}

/// The segmenter's measured edge error: the oracle's from `seg-eval --segmenter sim-truth`
/// (p50 0.09 cm, max 0.95 cm, README), the learned model's from its card (`seg-eval --card`);
/// for a user's export, the configured edge error `noise_m` (p50) and ten times it (max).
pub fn edge_error(segmenter: &Segmenter, noise_m: f64) -> Result<stackpick_watch::EdgeError> {
    use stackpick_watch::EdgeError;
    Ok(match segmenter {
        Segmenter::SimTruth => EdgeError {
            p50_m: 0.0009,
            max_m: 0.0095,
        },
        Segmenter::Model(m) => {
            let [p50, max] = card_metrics_cm(&m.path, ["edge_cm_p50", "edge_cm_max"])?;
            EdgeError {
                p50_m: p50 / 100.0,
                max_m: max / 100.0,
            }
        }
        Segmenter::Yolo(_) => EdgeError {
            p50_m: noise_m,
            max_m: 10.0 * noise_m,
        },
    })
}

/// The figures `keys` (cm) of the `metrics` that `seg-eval --card` wrote into the card of the
/// learned model at `model`, each missing one an error naming the card and the field.
fn card_metrics_cm<const N: usize>(model: &std::path::Path, keys: [&str; N]) -> Result<[f64; N]> {
    let card = stackpick_segment::model::card_path(model);
    let text = std::fs::read_to_string(&card)
        .with_context(|| format!("reading the segmenter's card {}", card.display()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{}: not JSON", card.display()))?;
    let mut out = [0.0; N];
    for (o, k) in out.iter_mut().zip(keys) {
        *o = v["metrics"][k].as_f64().with_context(|| {
            format!(
                "{}: metrics.{k} is missing (`stackpick seg-eval --card` writes it)",
                card.display()
            )
        })?;
    }
    Ok(out)
}

/// Smallest tolerance of the face-height check (m): a warehouse's recorded box sizes are good
/// to about a centimetre, and each of a face's two opposite edges may be off by one more.
pub const FACE_HEIGHT_CHECK_FLOOR_M: f64 = 0.03;

/// The face-height check's tolerance for the segmenter called `name` (its card read, not its
/// network): `max(3 cm, 2 × the segmenter's p95 edge error)` — a face's height is two
/// opposite edges, each off by at most the p95 error in 19 faces of 20, while a face that
/// holds a box standing on another is too tall by a whole box (15 cm or more on a Table-1
/// wall). The p95 error: the card's `metrics.edge_cm_p95` for the learned models, 0.27 cm for
/// the oracle (`seg-eval` of `sim-truth`, README), twice the assumed noise for a YOLOv8-seg
/// export.
pub fn face_height_check(
    name: &str,
    model_path: Option<&std::path::Path>,
    noise_m: f64,
) -> Result<f64> {
    let p95_m = match name {
        "sim-truth" => 0.0027,
        "yolo" => 2.0 * noise_m,
        "model" | "model-fine" | "model-4" => {
            let [p95] = card_metrics_cm(&learned_model_path(name, model_path), ["edge_cm_p95"])?;
            p95 / 100.0
        }
        other => bail!("unknown segmenter {other:?}: no edge error for the face-height check"),
    };
    Ok(FACE_HEIGHT_CHECK_FLOOR_M.max(2.0 * p95_m))
}

/// The twin stage of a run: the simulated camera (as the capture node draws it), the run's
/// segmenter, the decisions' shelf, friction and edge error, and the robot's pull.
pub fn twin(s: &Setup, d: &DecisionSettings) -> Result<stackpick_watch::stage::Watch> {
    let seg = segmenter(&d.segmenter, d.segmenter_model.as_deref())?;
    let pull =
        (s.cfg.robot.pull_m_s > 0.0).then(|| stackpick_twin::Pull::picking(s.cfg.robot.pull_m_s));
    let world = stackpick_watch::WorldModel {
        shelf: d.shelf,
        friction: d.friction,
        noise_m: d.noise_m,
        pull,
    };
    let edge = edge_error(&seg, d.noise_m)?;
    Ok(stackpick_watch::stage::Watch::new(
        s.camera(),
        s.cfg.rack.camera_seed,
        seg,
        world,
        edge,
        s.cfg.twin.check,
    )
    .with_veto(s.cfg.twin.veto)
    .with_pixel_check(s.cfg.twin.pixel_check(s.cfg.camera.depth))
    .with_plan_exposure(s.cfg.twin.plan_exposure)
    .with_pulled_box(s.cfg.twin.pulled_box))
}

/// The frame source of a run.
pub fn frame_source(cfg: &RunConfig) -> FrameSource {
    match cfg.rack.source.as_str() {
        "dir" => FrameSource::Dir,
        "recording" => FrameSource::Recording,
        _ => FrameSource::Sim,
    }
}

/// Longest execute waits for the robot's reply to one command.
fn reply_timeout(cfg: &RunConfig) -> Duration {
    let m = cfg.robot.motion();
    let longest = m
        .duration(stackpick_schemas::StepKind::Pick)
        .max(m.duration(stackpick_schemas::StepKind::SetAside));
    Duration::from_secs(30) + longest
}

fn boxed<S, T>(node: Node<S, T>, crash: Option<u64>) -> Box<dyn Runnable<T>>
where
    S: stackpick_stage::Stage,
    S::In: super::wire::Wire,
    S::Out: super::wire::Wire,
    T: Transport + 'static,
{
    Box::new(node.crash_at(crash))
}

/// Node `id` of the run, over `bus`: only its own stage is built.
pub fn node<T: Transport + 'static>(
    id: StageId,
    s: &Setup,
    bus: &T,
) -> Result<Box<dyn Runnable<T>>> {
    let d = DecisionSettings::of(s);
    let (e, crash) = (s.epoch_ns, s.crash_of(id));
    let built = match id {
        StageId::Capture => boxed(Node::new(capture(s)?, bus, e, None)?, crash),
        StageId::Segment => {
            let stage = Segment {
                segmenter: segmenter(&d.segmenter, d.segmenter_model.as_deref())?,
            };
            boxed(Node::new(stage, bus, e, None)?, crash)
        }
        StageId::Complement => {
            let stage = Complement {
                render: RenderConfig::default(),
            };
            boxed(Node::new(stage, bus, e, None)?, crash)
        }
        StageId::Classify => boxed(Node::new(d.classify()?, bus, e, None)?, crash),
        StageId::Plan => boxed(Node::new(d.plan()?, bus, e, None)?, crash),
        StageId::Execute => {
            // Execute waits for the motion, the twin's look, prediction and check.
            let link = Link::new(bus, reply_timeout(&s.cfg) + Duration::from_secs(30))?;
            boxed(Node::new(Execute, bus, e, Some(link))?, crash)
        }
        StageId::Twin => {
            let plant = Link::new(bus, reply_timeout(&s.cfg))?;
            let node = Node::new(twin(s, &d)?, bus, e, None)?.with_plant(plant);
            boxed(node, crash)
        }
        StageId::Plant | StageId::Orders | StageId::Pipeline => {
            bail!("{id} is not a node the supervisor starts")
        }
    };
    Ok(built)
}

/// Node `name` by its name on the command line.
pub fn stage_id(name: &str) -> Result<StageId> {
    let ids: Vec<&str> = super::supervised().map(StageId::as_str).collect();
    StageId::parse(name)
        .filter(|id| super::supervised().any(|s| s == *id))
        .with_context(|| format!("unknown stage {name:?}; the stages are {ids:?}"))
}

#[cfg(test)]
mod tests {
    use super::super::wire::Wire;
    use super::super::{GRAPH, Topic};
    use super::*;
    use stackpick_execute::plant::Plant as PlantStage;
    use stackpick_stage::Stage;

    fn topics<S: Stage>() -> (StageId, Topic, Topic)
    where
        S::In: Wire,
        S::Out: Wire,
    {
        (S::ID, <S::In as Wire>::TOPIC, <S::Out as Wire>::TOPIC)
    }

    /// The graph declaration says what the stages' types say: every edge carries the type its
    /// writer makes and its reader takes.
    #[test]
    fn the_graph_declaration_matches_the_stage_types() {
        let typed = [
            topics::<Capture>(),
            topics::<Segment>(),
            topics::<Complement>(),
            topics::<Classify>(),
            topics::<Plan>(),
            topics::<Execute>(),
            topics::<stackpick_watch::stage::Watch>(),
            topics::<PlantStage>(),
        ];
        let declared: Vec<(StageId, Topic, Topic)> =
            GRAPH.iter().map(|n| (n.id, n.input, n.output)).collect();
        assert_eq!(declared, typed.to_vec());
        // A chain: each decision node reads what the one before it writes.
        for w in GRAPH[..6].windows(2) {
            assert_eq!(w[0].output, w[1].input, "{:?} → {:?}", w[0].id, w[1].id);
        }
    }

    /// The face-height check's tolerance: the 3 cm floor for the oracle (its p95 edge error
    /// 0.27 cm), twice the p95 edge error on the committed card for each learned model (read
    /// here from the card itself), and a clear error for a model without a card.
    #[test]
    fn the_face_height_check_is_twice_the_p95_edge_error_and_at_least_3_cm() {
        assert_eq!(face_height_check("sim-truth", None, 0.005).unwrap(), 0.03);
        for (name, path) in [
            ("model-4", stackpick_segment::model::model_4_path()),
            ("model", stackpick_segment::model::default_model_path()),
        ] {
            let card: serde_json::Value = serde_json::from_str(
                &std::fs::read_to_string(stackpick_segment::model::card_path(&path)).unwrap(),
            )
            .unwrap();
            let p95_m = card["metrics"]["edge_cm_p95"].as_f64().unwrap() / 100.0;
            let tol = face_height_check(name, None, 0.005).unwrap();
            assert!(
                (tol - (2.0 * p95_m).max(0.03)).abs() < 1e-12,
                "{name}: {tol}"
            );
        }
        let tmp = tempfile::tempdir().unwrap();
        let lost = tmp.path().join("lost.onnx");
        let err = format!(
            "{:#}",
            face_height_check("model", Some(&lost), 0.005).unwrap_err()
        );
        assert!(err.contains("lost.onnx.json"), "{err}");
    }
}
