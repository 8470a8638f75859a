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

use std::collections::{BTreeSet, HashMap};
use std::sync::Arc;

use stackpick_classify::observed::{near_removal, traced_to_removal};
use stackpick_classify::{AssessError, Assessment, Complement, StabilityAssessor};
use stackpick_complement::{Face, RenderConfig, render_complement};
use stackpick_schemas::{FaceRect, Plan, PlanStep, Scene, Shelf, StepKind};
use stackpick_twin::perceive::{RebuildConfig, perturb_faces, rebuild_scene};
use stackpick_twin::{
    PhysicsConfig, Support, SupportGraph, execute_removals_judged, label_removal,
};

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

fn list(ids: &[u32]) -> String {
    let v: Vec<String> = ids.iter().map(|i| i.to_string()).collect();
    v.join(", ")
}

/// Graph G: set aside everything above the targets, top-down, then pick the targets.
#[derive(Debug, Clone, Default)]
pub struct GraphG;

impl GraphG {
    fn plan_with(&self, wall: &Wall, targets: &[u32], g: &SupportGraph) -> Plan {
        let above = boxes_above(g, targets);
        let steps = top_down(wall, above.iter().copied().chain(targets.iter().copied()))
            .into_iter()
            .map(|id| {
                if targets.contains(&id) {
                    PlanStep {
                        kind: StepKind::Pick,
                        box_id: id,
                        reason: "target; everything resting on it has been set aside".to_owned(),
                    }
                } else {
                    let under: Vec<u32> = targets
                        .iter()
                        .copied()
                        .filter(|&t| g.above(t).contains(&id))
                        .collect();
                    PlanStep {
                        kind: StepKind::SetAside,
                        box_id: id,
                        reason: format!(
                            "rests on target {} directly or through other boxes (graph G)",
                            list(&under)
                        ),
                    }
                }
            })
            .collect();
        Plan {
            planner: "graph-g".to_owned(),
            targets: targets.to_vec(),
            steps,
            explanation: format!(
                "graph G: {} box(es) rest on the target(s) in the support graph; all are set \
                 aside top-down, then the target(s) are picked",
                above.len()
            ),
            fallback: false,
            refused: false,
            assessments: 0,
        }
    }
}

impl Planner for GraphG {
    fn name(&self) -> &str {
        "graph-g"
    }

    fn plan(&self, wall: &Wall, targets: &[u32]) -> Result<Plan, PlanError> {
        let targets = check_targets(wall, targets)?;
        Ok(self.plan_with(wall, &targets, &support_graph(wall)))
    }
}

/// What the assessor says of the wall without `removed`.
fn assess_without(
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

fn verdict(a: &Assessment) -> String {
    match &a.explanation {
        Some(e) if !e.reason.is_empty() => format!("p_stable {:.2}: {}", a.p_stable, e.reason),
        _ => format!("p_stable {:.2}", a.p_stable),
    }
}

/// The paper's Algorithm 1, applied to the targets one at a time, top-down: if the assessor
/// calls the wall without the target stable, pick it directly; otherwise graph G for it.
pub struct Paper {
    pub assessor: Arc<dyn StabilityAssessor>,
}

impl Planner for Paper {
    fn name(&self) -> &str {
        "paper"
    }

    fn plan(&self, wall: &Wall, targets: &[u32]) -> Result<Plan, PlanError> {
        let targets = check_targets(wall, targets)?;
        let g = support_graph(wall);
        let mut removed: BTreeSet<u32> = BTreeSet::new();
        let mut steps = Vec::new();
        let mut parts = Vec::new();
        let mut assessments = 0;
        for t in top_down(wall, targets.iter().copied()) {
            let mut without = removed.clone();
            without.insert(t);
            let a = assess_without(self.assessor.as_ref(), wall, &without)?;
            assessments += 1;
            if a.stable {
                parts.push(format!("target {t}: complement stable, picked directly"));
                steps.push(PlanStep {
                    kind: StepKind::Pick,
                    box_id: t,
                    reason: format!(
                        "the wall without it is stable ({}: {})",
                        self.assessor.name(),
                        verdict(&a)
                    ),
                });
            } else {
                let above: Vec<u32> = top_down(
                    wall,
                    g.above(t).into_iter().filter(|b| !removed.contains(b)),
                );
                parts.push(format!(
                    "target {t}: complement unstable, graph G sets aside {}",
                    above.len()
                ));
                for &b in &above {
                    steps.push(PlanStep {
                        kind: StepKind::SetAside,
                        box_id: b,
                        reason: format!(
                            "rests on target {t}, whose removal the {} assessor calls unsafe \
                             ({}); graph G",
                            self.assessor.name(),
                            verdict(&a)
                        ),
                    });
                    removed.insert(b);
                }
                steps.push(PlanStep {
                    kind: StepKind::Pick,
                    box_id: t,
                    reason: "target; everything resting on it has been set aside".to_owned(),
                });
            }
            removed.insert(t);
        }
        Ok(Plan {
            planner: "paper".to_owned(),
            targets,
            steps,
            explanation: format!("Algorithm 1 per target: {}", parts.join("; ")),
            fallback: false,
            refused: false,
            assessments,
        })
    }
}

/// Settings of [`Min`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MinConfig {
    /// Most stability assessments one plan may make (answers are cached, so a wall asked about
    /// twice counts once). Deterministic, unlike a time limit, so a replay plans the same.
    pub max_assessments: usize,
    /// Most subsets the exhaustive part of the search may look at (most are ruled out by the
    /// support graph alone, without an assessment).
    pub max_subsets: usize,
    /// Most rehearsals per plan: a plan the assessor accepts is executed step by step in the
    /// twin of the perceived wall (settle, then one removal at a time, the label's thresholds
    /// applied to every step and to the drift from the settled wall), as the real one will be.
    /// 0 turns rehearsal off.
    pub max_rehearsals: usize,
    /// The rehearsal's thresholds as a fraction of the label's (1 cm, 2°): below 1 it rejects
    /// plans whose twin only just holds, since the twin sees the wall with perception error.
    pub rehearsal_strictness: f64,
    /// When the assessor accepts no plan and graph G's is the fallback, it is also rehearsed
    /// on this many variants of the perceived wall (every edge moved again within the noise);
    /// all must pass, or the order is refused.
    pub fallback_variants: usize,
    /// Simulated time after each removal in a rehearsal (s); the label's is 2 s.
    pub rehearsal_step_s: f64,
}

impl Default for MinConfig {
    fn default() -> Self {
        Self {
            max_assessments: 40,
            max_subsets: 20_000,
            max_rehearsals: 8,
            rehearsal_strictness: 0.5,
            fallback_variants: 2,
            rehearsal_step_s: 1.0,
        }
    }
}

/// As few set-asides as possible (see the crate documentation). Search, in order:
/// 1. no set-aside at all;
/// 2. greedy repair: check the plan, and at the first intermediate wall the assessor calls
///    unstable set aside the boxes it names as moving (or, if it names none, those resting on
///    the box just removed), and again;
/// 3. pruning: drop every set-aside whose absence still gives a valid plan;
/// 4. every smaller subset of the boxes above the targets, smallest first, while the budget
///    lasts (subsets that leave a box resting only on removed boxes are ruled out for free).
///
/// A plan is valid when, removing the set-asides and the targets top-down, the wall after every
/// removal is stable by the assessor; what a removed box carries must therefore stay put or
/// be set aside first. With nothing valid found, graph G's plan is returned (`fallback`).
pub struct Min {
    pub assessor: Arc<dyn StabilityAssessor>,
    pub cfg: MinConfig,
}

/// Outcome of checking one candidate set of set-asides.
enum Check {
    Valid,
    /// The wall after removing `order[step]` is not stable: `moving` boxes named.
    Invalid {
        step: usize,
        moving: Vec<u32>,
        why: String,
    },
    OutOfBudget,
}

struct Search<'a> {
    wall: &'a Wall,
    assessor: &'a dyn StabilityAssessor,
    g: &'a SupportGraph,
    targets: &'a [u32],
    memo: HashMap<Vec<u32>, Assessment>,
    budget: usize,
    scene: &'a Scene,
    physics: PhysicsConfig,
    rehearsed: HashMap<Vec<u32>, Option<(usize, Vec<u32>)>>,
    max_rehearsals: usize,
}

impl Search<'_> {
    fn assess(&mut self, removed: &BTreeSet<u32>) -> Result<Option<Assessment>, PlanError> {
        let key: Vec<u32> = removed.iter().copied().collect();
        if let Some(a) = self.memo.get(&key) {
            return Ok(Some(a.clone()));
        }
        if self.memo.len() >= self.budget {
            return Ok(None);
        }
        let a = assess_without(self.assessor, self.wall, removed)?;
        self.memo.insert(key, a.clone());
        Ok(Some(a))
    }

    fn order(&self, set: &BTreeSet<u32>) -> Vec<u32> {
        top_down(
            self.wall,
            set.iter().copied().chain(self.targets.iter().copied()),
        )
    }

    /// A box still on the wall whose every support has been removed: it falls for sure.
    fn falls(&self, removed: &BTreeSet<u32>) -> Option<u32> {
        self.wall.faces.iter().map(|f| f.id).find(|&b| {
            if removed.contains(&b) {
                return false;
            }
            let sup = self.g.supports_of(b);
            !sup.is_empty()
                && sup.iter().all(|(s, _)| match s {
                    Support::Floor => false,
                    Support::Box(i) => removed.contains(i),
                })
        })
    }

    fn check(&mut self, set: &BTreeSet<u32>) -> Result<Check, PlanError> {
        let order = self.order(set);
        let prefixes: Vec<BTreeSet<u32>> = (1..=order.len())
            .map(|k| order[..k].iter().copied().collect())
            .collect();
        // Free: a box left resting only on removed boxes.
        for (k, r) in prefixes.iter().enumerate() {
            if let Some(b) = self.falls(r) {
                return Ok(Check::Invalid {
                    step: k,
                    moving: vec![b],
                    why: format!("box {b} would rest only on removed boxes"),
                });
            }
        }
        // The final wall first (it rules out most candidates), then the steps in order.
        let n = order.len();
        for k in std::iter::once(n - 1).chain(0..n - 1) {
            match self.assess(&prefixes[k])? {
                None => return Ok(Check::OutOfBudget),
                Some(a) if a.stable => {}
                Some(a) => {
                    return Ok(Check::Invalid {
                        step: k,
                        moving: a
                            .explanation
                            .as_ref()
                            .map(|e| e.boxes.clone())
                            .unwrap_or_default(),
                        why: format!("{}: {}", self.assessor.name(), verdict(&a)),
                    });
                }
            }
        }
        if self.max_rehearsals == 0 {
            return Ok(Check::Valid);
        }
        match self.rehearse(&order) {
            None => Ok(Check::OutOfBudget),
            Some(None) => Ok(Check::Valid),
            Some(Some((k, moving))) => Ok(Check::Invalid {
                step: k,
                why: format!(
                    "rehearsed in the twin: removing box {} moves box(es) {}",
                    order[k],
                    list(&moving)
                ),
                moving,
            }),
        }
    }

    /// The plan executed in the twin of the perceived wall: the first step that moves (or
    /// lets creep) a box, with those boxes; None when out of rehearsals.
    fn rehearse(&mut self, order: &[u32]) -> Option<Option<(usize, Vec<u32>)>> {
        if let Some(r) = self.rehearsed.get(order) {
            return Some(r.clone());
        }
        if self.rehearsed.len() >= self.max_rehearsals {
            return None;
        }
        let bad = rehearse_on(self.scene, order, &self.physics, self.wall.noise_m);
        self.rehearsed.insert(order.to_vec(), bad.clone());
        Some(bad)
    }
}

/// `order` executed in the twin of `scene`: the first step that moves (or lets creep) a box,
/// with those boxes. The camera saw the wall standing, so motion the twin cannot trace to a box
/// the plan has removed (through a chain of moving boxes touching it) is its model's error and
/// does not count (`stackpick_classify::observed::traced_to_removal`). (Also excusing boxes the
/// twin moves with nothing removed, far from the removals, refused as many orders on the
/// development walls and costs a simulation more.)
fn rehearse_on(
    scene: &Scene,
    order: &[u32],
    physics: &PhysicsConfig,
    noise_m: f64,
) -> Option<(usize, Vec<u32>)> {
    let tol = NEAR_TOL_M + 2.0 * noise_m;
    // Boxes the twin moves with nothing removed, over as long as the plan takes, that the plan
    // neither removes nor comes near: held in place, so their fall does not start a collapse the camera
    // would not see.
    let all: BTreeSet<u32> = order.iter().copied().collect();
    let near = near_removal(scene, &all, tol);
    let null = label_removal(
        scene,
        &[],
        &PhysicsConfig {
            simulate_s: physics.simulate_s * order.len() as f64,
            ..*physics
        },
    );
    let pinned: Vec<u32> = null
        .moved
        .iter()
        .copied()
        .filter(|b| !near.contains(b) && !all.contains(b))
        .collect();
    let counts = |removed: &[u32], moved: Vec<u32>| {
        let removed: BTreeSet<u32> = removed.iter().copied().collect();
        traced_to_removal(scene, &removed, &moved, tol)
    };
    let e = execute_removals_judged(scene, order, physics, &pinned, &counts);
    e.collapsed_at.or(e.drifted_at).map(|k| {
        let s = &e.steps[k];
        let mut v: Vec<u32> = s.moved.iter().chain(&s.drifted).copied().collect();
        v.sort_unstable();
        v.dedup();
        (k, v)
    })
}

/// Faces this close (plus twice the noise) touch, for what counts as near a removal (m): the
/// statics assessor's side gap.
const NEAR_TOL_M: f64 = 0.005;

/// The subsets of `pool` of size `k`, in lexicographic order, calling `f` until it says stop.
fn for_each_subset(pool: &[u32], k: usize, mut f: impl FnMut(&[u32]) -> bool) {
    if k > pool.len() {
        return;
    }
    let mut idx: Vec<usize> = (0..k).collect();
    let mut cur: Vec<u32> = Vec::with_capacity(k);
    loop {
        cur.clear();
        cur.extend(idx.iter().map(|&i| pool[i]));
        if !f(&cur) {
            return;
        }
        // Next combination.
        let mut i = k;
        loop {
            if i == 0 {
                return;
            }
            i -= 1;
            if idx[i] != i + pool.len() - k {
                break;
            }
            if i == 0 {
                return;
            }
        }
        idx[i] += 1;
        for j in i + 1..k {
            idx[j] = idx[j - 1] + 1;
        }
    }
}

impl Planner for Min {
    fn name(&self) -> &str {
        "min"
    }

    fn plan(&self, wall: &Wall, targets: &[u32]) -> Result<Plan, PlanError> {
        let targets = check_targets(wall, targets)?;
        let scene = rebuilt(wall);
        let g = SupportGraph::from_scene(&scene);
        let pool_set = boxes_above(&g, &targets);
        let pool: Vec<u32> = pool_set.iter().copied().collect();
        let mut s = Search {
            wall,
            assessor: self.assessor.as_ref(),
            g: &g,
            targets: &targets,
            memo: HashMap::new(),
            budget: self.cfg.max_assessments,
            scene: &scene,
            physics: {
                let x = PhysicsConfig::execution();
                PhysicsConfig {
                    displacement_threshold_m: x.displacement_threshold_m
                        * self.cfg.rehearsal_strictness,
                    rotation_threshold_deg: x.rotation_threshold_deg
                        * self.cfg.rehearsal_strictness,
                    simulate_s: self.cfg.rehearsal_step_s,
                    ..x
                }
            },
            rehearsed: HashMap::new(),
            max_rehearsals: self.cfg.max_rehearsals,
        };
        let mut how = Vec::new();
        // 1 and 2: from nothing, repair greedily.
        let mut set: BTreeSet<u32> = BTreeSet::new();
        let mut extra: BTreeSet<u32> = BTreeSet::new();
        let mut found = loop {
            match s.check(&set)? {
                Check::Valid => break true,
                Check::OutOfBudget => break false,
                Check::Invalid { step, moving, .. } => {
                    let order = s.order(&set);
                    let removed_box = order[step];
                    let mut add: Vec<u32> = moving
                        .iter()
                        .copied()
                        .filter(|b| pool_set.contains(b) && !set.contains(b))
                        .collect();
                    if add.is_empty() {
                        add = g
                            .carried_by(Support::Box(removed_box))
                            .into_iter()
                            .filter(|b| pool_set.contains(b) && !set.contains(b))
                            .collect();
                    }
                    if add.is_empty() {
                        add = g
                            .above(removed_box)
                            .into_iter()
                            .filter(|b| pool_set.contains(b) && !set.contains(b))
                            .collect();
                    }
                    if add.is_empty() {
                        // A box that is not above any target moves (one leaning on a target
                        // or on a removed box): set it aside too, if it can be.
                        add = moving
                            .into_iter()
                            .filter(|b| !targets.contains(b) && !set.contains(b))
                            .collect();
                        extra.extend(&add);
                    }
                    if add.is_empty() {
                        break false;
                    }
                    set.extend(add);
                }
            }
        };
        if found {
            how.push(format!("greedy repair found {}", set.len()));
        }
        // 3: prune, lowest boxes first (they carry the most).
        let mut why_needed: HashMap<u32, String> = HashMap::new();
        if found && !set.is_empty() {
            let mut changed = true;
            while changed {
                changed = false;
                let mut by_height = top_down(wall, set.iter().copied());
                by_height.reverse();
                for b in by_height {
                    let mut smaller = set.clone();
                    smaller.remove(&b);
                    match s.check(&smaller)? {
                        Check::Valid => {
                            set = smaller;
                            changed = true;
                        }
                        Check::Invalid { step, why, .. } => {
                            let at = s.order(&smaller)[step];
                            why_needed.insert(
                                b,
                                format!(
                                    "without it, removing box {at} leaves an unstable wall ({why})"
                                ),
                            );
                        }
                        Check::OutOfBudget => {}
                    }
                }
            }
            how.push(format!("pruned to {}", set.len()));
        }
        // 4: every smaller subset while the budget lasts (of the boxes above the targets and
        // any other the repair had to take).
        let pool: Vec<u32> = pool.into_iter().chain(extra.iter().copied()).collect();
        let best = if found { set.len() } else { pool.len() + 1 };
        let mut subsets = 0usize;
        let mut exhausted_at = None;
        'sizes: for k in 1..best {
            let mut hit: Option<BTreeSet<u32>> = None;
            let mut out_of_budget = false;
            let mut err = None;
            for_each_subset(&pool, k, |cand| {
                subsets += 1;
                if subsets > self.cfg.max_subsets {
                    out_of_budget = true;
                    return false;
                }
                let c: BTreeSet<u32> = cand.iter().copied().collect();
                match s.check(&c) {
                    Ok(Check::Valid) => {
                        hit = Some(c);
                        false
                    }
                    Ok(Check::Invalid { .. }) => true,
                    Ok(Check::OutOfBudget) => {
                        out_of_budget = true;
                        false
                    }
                    Err(e) => {
                        err = Some(e);
                        false
                    }
                }
            });
            if let Some(e) = err {
                return Err(e);
            }
            if let Some(c) = hit {
                how.push(format!("a smaller set of {k} found by enumeration"));
                set = c;
                found = true;
                why_needed.clear();
                break 'sizes;
            }
            if out_of_budget {
                exhausted_at = Some(k);
                break 'sizes;
            }
        }
        match exhausted_at {
            Some(k) => how.push(format!(
                "sets of {k} or more not all checked (budget: {} assessments, {} subsets)",
                self.cfg.max_assessments, self.cfg.max_subsets
            )),
            None if found => how.push("no smaller set exists".to_owned()),
            None => {}
        }
        let assessments = s.memo.len();
        let rehearsals = s.rehearsed.len();
        if !found {
            // Graph G's plan, if it passes a rehearsal in the twin; otherwise refuse.
            let mut p = GraphG.plan_with(wall, &targets, &g);
            let order: Vec<u32> = p.steps.iter().map(|st| st.box_id).collect();
            // The assessor accepted no plan, graph G's included, so its rehearsal must pass on
            // the wall as seen and on `fallback_variants` other walls the same faces could be
            // (each edge moved again within the noise).
            let rehearsal = if self.cfg.max_rehearsals > 0 {
                s.max_rehearsals = usize::MAX;
                let mut bad = s.rehearse(&order).flatten();
                for v in 0..self.cfg.fallback_variants {
                    if bad.is_some() || wall.noise_m <= 0.0 {
                        break;
                    }
                    let variant = Wall {
                        faces: perturb_faces(&wall.faces, wall.noise_m, 0xfa11 + v as u64),
                        ..wall.clone()
                    };
                    bad = rehearse_on(&rebuilt(&variant), &order, &s.physics, wall.noise_m);
                }
                bad
            } else {
                None
            };
            let searched = if how.is_empty() {
                "greedy repair did not converge".to_owned()
            } else {
                how.join(", ")
            };
            p.planner = "min".to_owned();
            p.assessments = assessments;
            match rehearsal {
                None => {
                    p.fallback = true;
                    p.explanation = format!(
                        "min: no plan the {} assessor accepts within {} assessments ({searched}); \
                         fell back to graph G{} — {}",
                        self.assessor.name(),
                        self.cfg.max_assessments,
                        if self.cfg.max_rehearsals > 0 {
                            ", whose rehearsal in the twin passed"
                        } else {
                            ""
                        },
                        p.explanation
                    );
                }
                Some((k, moving)) => {
                    p.refused = true;
                    p.explanation = format!(
                        "min: refused — no plan the {} assessor accepts within {} assessments \
                         ({searched}), and graph G's plan fails its rehearsal in the twin \
                         (removing box {} moves box(es) {}); the order needs a person",
                        self.assessor.name(),
                        self.cfg.max_assessments,
                        order[k],
                        list(&moving)
                    );
                    p.steps.clear();
                }
            }
            return Ok(p);
        }
        let order = s.order(&set);
        let all: BTreeSet<u32> = order.iter().copied().collect();
        let final_p = s
            .memo
            .get(&all.into_iter().collect::<Vec<_>>())
            .map(verdict)
            .unwrap_or_default();
        let steps = order
            .iter()
            .map(|&id| {
                if targets.contains(&id) {
                    PlanStep {
                        kind: StepKind::Pick,
                        box_id: id,
                        reason: format!(
                            "target; every wall on the way is stable by {} (final: {final_p}){}",
                            self.assessor.name(),
                            if self.cfg.max_rehearsals > 0 {
                                "; the plan was rehearsed in the twin"
                            } else {
                                ""
                            }
                        ),
                    }
                } else {
                    PlanStep {
                        kind: StepKind::SetAside,
                        box_id: id,
                        reason: why_needed.get(&id).cloned().unwrap_or_else(|| {
                            "part of the smallest set found whose removal keeps every wall stable"
                                .to_owned()
                        }),
                    }
                }
            })
            .collect();
        Ok(Plan {
            planner: "min".to_owned(),
            targets,
            steps,
            explanation: format!(
                "min: {} set-aside(s) of the {} box(es) above the target(s); {}; {} assessments, \
                 {} rehearsal(s) in the twin",
                set.len(),
                pool.len(),
                how.join(", "),
                assessments,
                rehearsals
            ),
            fallback: false,
            refused: false,
            assessments,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn subsets_in_lexicographic_order() {
        let mut seen = Vec::new();
        for_each_subset(&[1, 2, 3, 4], 2, |s| {
            seen.push(s.to_vec());
            true
        });
        assert_eq!(
            seen,
            vec![
                vec![1, 2],
                vec![1, 3],
                vec![1, 4],
                vec![2, 3],
                vec![2, 4],
                vec![3, 4]
            ]
        );
        let mut n = 0;
        for_each_subset(&[1, 2, 3], 3, |_| {
            n += 1;
            true
        });
        assert_eq!(n, 1);
        for_each_subset(&[1, 2], 3, |_| panic!("no subsets of 3 from 2"));
        let mut stop = 0;
        for_each_subset(&[1, 2, 3, 4], 1, |_| {
            stop += 1;
            stop < 2
        });
        assert_eq!(stop, 2);
    }
}
