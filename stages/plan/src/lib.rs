//! The plan stage: which boxes to set aside, and in which order, before the targets of an
//! order can be picked without bringing the wall down.
//!
//! Planners work on the wall as perception gives it ([`Wall`]: front faces, possibly off by
//! `noise_m` on every edge) and return a [`Plan`]: steps `set_aside` / `pick`, each with its
//! reason. Three are implemented:
//! - [`GraphG`] — the reference paper's fallback: every box resting directly or transitively on
//!   a target (the support DAG, from the wall rebuilt by `twin::perceive::rebuild_scene`) is set
//!   aside top-down, then the targets are picked.
//! - [`Paper`] — the paper's Algorithm 1, per target (top-down): if the assessor calls the wall
//!   without the target stable, pick it directly; else graph G for that target.
//! - [`Min`] — as few set-asides as possible: a bounded search over subsets of the boxes above
//!   the targets for the smallest set whose removal, top-down with the targets, keeps every
//!   intermediate wall and the final one stable by the assessor. Several targets are planned
//!   jointly. Falls back to graph G when nothing is found within its budget.
//!
//! The library knows nothing of processes or files; the pipeline's plan stage and
//! `stackpick plan-bench` call it.

mod graph_g;
mod min;
mod paper;
pub mod stage;

use std::collections::{BTreeSet, HashMap};
use std::sync::Arc;

use stackpick_classify::{AssessError, Assessment, Complement, StabilityAssessor};
use stackpick_complement::{Face, RenderConfig, render_complement};
use stackpick_schemas::{FaceRect, Plan, Scene, Shelf};
use stackpick_twin::perceive::{RebuildConfig, perturb_faces, rebuild_scene, vary_within_sight};
use stackpick_twin::{Support, SupportGraph};

pub use graph_g::GraphG;
pub use min::{COM_OFFSET_SHARE, DRAG_SHARE, MAX_SIMULATIONS, Min, MinConfig, worst_share_on};
pub use paper::Paper;

/// The wall as the planner sees it.
#[derive(Debug, Clone)]
pub struct Wall {
    /// Front faces of every box on the shelf (targets included), shelf coordinates (m).
    pub faces: Vec<FaceRect>,
    pub shelf: Shelf,
    pub friction: f64,
    /// Largest error expected on each face edge (m): 0 for exact geometry.
    pub noise_m: f64,
}

/// How the min planner draws the walls the faces could be, on which its fallback (and, with
/// `search_on_variants`, its search) rehearses a plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum VariantDraw {
    /// Every edge of every face seen moved again by up to ± the noise, then rebuilt like the
    /// faces seen: contacts are joined at the mean of two draws and boxes set down on each
    /// other, so edges end up to twice the noise (and a stack's tops more) off the sight.
    #[default]
    Redraw,
    /// `twin::perceive::vary_within_sight`: the edges the rebuild joins move together, each
    /// edge within the noise of where it was seen: walls the camera could have seen as it did.
    WithinSight,
}

/// The seed of the `k`-th wall the faces could be, for either draw.
fn could_be_seed(k: usize) -> u64 {
    0xfa11 + k as u64
}

impl Wall {
    /// The `k`-th wall the same faces could have been seen from, drawn the old way
    /// ([`VariantDraw::Redraw`]: every edge of every face moved again by up to ± `noise_m`,
    /// seeded by `k`), before its rebuild: itself when seen exactly.
    pub fn could_be(&self, k: usize) -> Wall {
        Wall {
            faces: perturb_faces(&self.faces, self.noise_m, could_be_seed(k)),
            ..self.clone()
        }
    }

    /// The `k`-th wall the same faces could have been seen from, rebuilt as the twin
    /// rehearses on it (drawn by `draw`, seeded by `k`).
    pub fn could_be_scene(&self, k: usize, draw: VariantDraw) -> Scene {
        match draw {
            VariantDraw::Redraw => rebuilt(&self.could_be(k)),
            VariantDraw::WithinSight => {
                let cfg = RebuildConfig::for_noise(self.noise_m);
                let faces = vary_within_sight(&self.faces, self.noise_m, &cfg, could_be_seed(k));
                rebuild_scene("plan", &faces, self.shelf, self.friction, &cfg.as_drawn())
            }
        }
    }
}

/// Errors of the planners.
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    #[error("the order names no target")]
    NoTargets,
    #[error("target {0} is not a box of the wall (known ids: {1})")]
    UnknownTarget(u32, String),
    #[error("target {0} is named twice")]
    DuplicateTarget(u32),
    #[error("assessing an intermediate wall: {0}")]
    Assess(#[from] AssessError),
}

/// A way of planning the picks of one order.
pub trait Planner: Send + Sync {
    /// Name as used on the command line.
    fn name(&self) -> &str;
    fn plan(&self, wall: &Wall, targets: &[u32]) -> Result<Plan, PlanError>;

    /// As [`Planner::plan`], with the classify stage's verdict on the wall without exactly the
    /// targets already known (`given`): planners that would ask the assessor about that wall
    /// use it instead.
    fn plan_given(
        &self,
        wall: &Wall,
        targets: &[u32],
        given: Option<&stackpick_classify::Assessment>,
    ) -> Result<Plan, PlanError> {
        let _ = given;
        self.plan(wall, targets)
    }
}

/// Names of the planners, as on the command line.
pub const PLANNERS: [&str; 3] = ["graph-g", "paper", "min"];

/// The three planners, `assessor` deciding for `paper` and `min`, in the order of [`PLANNERS`].
pub fn planners(assessor: Arc<dyn StabilityAssessor>, min: MinConfig) -> Vec<Box<dyn Planner>> {
    vec![
        Box::new(GraphG),
        Box::new(Paper {
            assessor: assessor.clone(),
        }),
        Box::new(Min { assessor, cfg: min }),
    ]
}

/// The planner called `name`, or None.
pub fn planner(
    name: &str,
    assessor: Arc<dyn StabilityAssessor>,
    min: MinConfig,
) -> Option<Box<dyn Planner>> {
    planners(assessor, min)
        .into_iter()
        .find(|p| p.name() == name)
}

/// The targets, checked: at least one, each a box of the wall, none twice. Ascending.
pub fn check_targets(wall: &Wall, targets: &[u32]) -> Result<Vec<u32>, PlanError> {
    if targets.is_empty() {
        return Err(PlanError::NoTargets);
    }
    let mut seen = BTreeSet::new();
    for &t in targets {
        if !wall.faces.iter().any(|f| f.id == t) {
            let ids: Vec<String> = wall.faces.iter().map(|f| f.id.to_string()).collect();
            return Err(PlanError::UnknownTarget(t, ids.join(", ")));
        }
        if !seen.insert(t) {
            return Err(PlanError::DuplicateTarget(t));
        }
    }
    Ok(seen.into_iter().collect())
}

/// The support graph planners use: that of the wall rebuilt from the faces (edges levelled,
/// boxes set down), so that noise does not cut a box off what it rests on.
pub fn support_graph(wall: &Wall) -> SupportGraph {
    SupportGraph::from_scene(&rebuilt(wall))
}

/// The wall rebuilt from the faces as a valid scene (`twin::perceive::rebuild_scene`).
pub fn rebuilt(wall: &Wall) -> Scene {
    rebuild_scene(
        "plan",
        &wall.faces,
        wall.shelf,
        wall.friction,
        &RebuildConfig::for_noise(wall.noise_m),
    )
}

/// `ids` in the order a robot takes them off a wall: highest bottom first (a box is never
/// below what rests on it), then left to right, then by id.
pub fn top_down(wall: &Wall, ids: impl IntoIterator<Item = u32>) -> Vec<u32> {
    let pos: HashMap<u32, (f64, f64)> = wall.faces.iter().map(|f| (f.id, (f.y, f.x))).collect();
    let mut v: Vec<u32> = ids.into_iter().collect();
    v.sort_by(|a, b| {
        let (pa, pb) = (pos[a], pos[b]);
        pb.0.total_cmp(&pa.0)
            .then(pa.1.total_cmp(&pb.1))
            .then(a.cmp(b))
    });
    v
}

/// Every box resting directly or transitively on one of `targets`, targets excluded.
pub fn boxes_above(g: &SupportGraph, targets: &[u32]) -> BTreeSet<u32> {
    let mut u: BTreeSet<u32> = targets.iter().flat_map(|&t| g.above(t)).collect();
    for t in targets {
        u.remove(t);
    }
    u
}

/// The set-asides no planner can avoid: the boxes that would be left resting only on removed
/// boxes (targets, or boxes already forced), found as a fixpoint on the support graph. A lower
/// bound on any plan's set-asides that pulls boxes out one at a time.
pub fn forced_set_asides(g: &SupportGraph, targets: &[u32]) -> BTreeSet<u32> {
    let mut gone: BTreeSet<u32> = targets.iter().copied().collect();
    let mut forced = BTreeSet::new();
    loop {
        let next: Vec<u32> = boxes_above(g, targets)
            .into_iter()
            .filter(|b| !gone.contains(b))
            .filter(|&b| {
                let sup = g.supports_of(b);
                !sup.is_empty()
                    && sup.iter().all(|(s, _)| match s {
                        Support::Floor => false,
                        Support::Box(i) => gone.contains(i),
                    })
            })
            .collect();
        if next.is_empty() {
            return forced;
        }
        gone.extend(&next);
        forced.extend(next);
    }
}

pub(crate) fn list(ids: &[u32]) -> String {
    let v: Vec<String> = ids.iter().map(|i| i.to_string()).collect();
    v.join(", ")
}

/// What the assessor says of the wall without `removed`.
pub(crate) fn assess_without(
    assessor: &dyn StabilityAssessor,
    wall: &Wall,
    removed: &BTreeSet<u32>,
) -> Result<Assessment, AssessError> {
    let (removed_faces, faces): (Vec<FaceRect>, Vec<FaceRect>) =
        wall.faces.iter().partition(|f| removed.contains(&f.id));
    let image = assessor.needs_image().then(|| {
        let f: Vec<Face> = faces.iter().copied().map(Face::from).collect();
        render_complement(&f, &RenderConfig::default(), 0)
    });
    assessor.assess(&Complement {
        faces,
        removed: removed_faces,
        shelf: wall.shelf,
        friction: wall.friction,
        noise_m: wall.noise_m,
        image,
    })
}

pub(crate) fn verdict(a: &Assessment) -> String {
    match &a.explanation {
        Some(e) if !e.reason.is_empty() => format!("p_stable {:.2}: {}", a.p_stable, e.reason),
        _ => format!("p_stable {:.2}", a.p_stable),
    }
}
