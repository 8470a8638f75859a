//! [`Min`]: as few set-asides as possible. The search (no set-aside, greedy repair, pruning,
//! then every smaller subset while the budget lasts) checks each candidate with
//! [`search::Search`]; with nothing valid found, graph G's plan is the [`fallback`] if its
//! rehearsal passes, else the order is refused.

mod fallback;
mod search;
mod subsets;

pub use search::{COM_OFFSET_SHARE, worst_share_on};

/// The drag rule's share for a robot that pulls boxes out (`MinConfig::drag_share`), chosen
/// on development walls (README, "Plans that know the robot pulls").
pub const DRAG_SHARE: f64 = 0.1;

use std::collections::{BTreeSet, HashMap};
use std::sync::Arc;

use stackpick_classify::{Assessment, StabilityAssessor};
use stackpick_schemas::{Plan, PlanStep, Scene, StepKind};
use stackpick_twin::perceive::{RebuildConfig, rebuild_scene};
use stackpick_twin::{PhysicsConfig, Support, SupportGraph};

use crate::{
    PlanError, Planner, VariantDraw, Wall, boxes_above, check_targets, rebuilt, top_down, verdict,
};
use search::{Check, Known, Search, VariantRule};
use subsets::for_each_subset;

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
    /// on this many variants of the perceived wall (every edge moved again within the noise:
    /// walls the same faces could have been seen from).
    pub fallback_variants: usize,
    /// The fallback is accepted when at most this share of its rehearsals (the wall as seen and
    /// its variants) fail; else it is repaired, or the order refused. The share estimates how
    /// likely the plan is to fail in the twin given what the camera saw (0: all must pass).
    pub fallback_accept: f64,
    /// A fallback whose rehearsals fail more than `fallback_accept` of the walls drawn also
    /// passes when it passes on every wall drawn that stands with nothing removed where the plan
    /// works (the camera saw the wall standing; the wall as seen included), up to
    /// `1 + fallback_variants` of them, drawing this many variants at most (at least
    /// `fallback_variants` are drawn; 24 by default; see the README, "Only walls that stand
    /// count"); None: only the count over every wall drawn.
    pub fallback_standing_draws: Option<usize>,
    /// With `fallback_standing_draws`, at least this many walls must stand (and pass); more
    /// than `1 + fallback_variants` never passes.
    pub fallback_min_standing: usize,
    /// Rounds of repair of the fallback: when its rehearsal fails because pulling a box moves
    /// boxes that are not set aside, those and what rests on them are set aside first and the
    /// plan is rehearsed again (0: refuse at the first failure).
    pub fallback_repairs: usize,
    /// When graph G's (repaired) plan fails its rehearsal on the wall seen exactly, or seen with
    /// noise on some of the walls the faces could be (refused or not), it is also rehearsed
    /// cleared wider — every box beside one it removes and what rests on those set aside too,
    /// up to the last target — and that plan is taken when it passes and fails on a smaller
    /// share of the walls.
    pub fallback_wider: bool,
    /// The fallback's rehearsal thresholds as a fraction of the label's (its rehearsal must
    /// pass on the wall seen and on its variants, which already stand for perception error).
    pub fallback_strictness: f64,
    /// Simulated time after each removal in a rehearsal (s); the label's is 2 s.
    pub rehearsal_step_s: f64,
    /// A rehearsal whose wall does not stand where the plan works, but only rocks there (no
    /// box beyond 3 × / 5 × the label's thresholds), is made again with the finer solver, as
    /// the labeller makes such labels again (`PhysicsConfig::refine_unsettled`). Off by
    /// default (tried in session 33, README "Walls that rock while settling").
    pub rehearsal_refine: bool,
    /// Seen with noise, a plan is first searched for whose rehearsals also pass on the wall
    /// with side neighbours as seen (not pushed together where their faces are within the
    /// noise of each other); when that search refuses the order, it is searched again without.
    pub sides_as_seen: bool,
    /// Seen with noise, a plan the search finds (the assessor accepts every wall on the way and
    /// its rehearsal on the wall as seen passes) must also pass on the walls the faces could
    /// be, by the fallback's rule (`fallback_variants`, `fallback_accept`,
    /// `fallback_standing_draws`, `fallback_min_standing`); one that does not is invalid, and
    /// the search goes on (greedy repair sets aside what its failing rehearsal moved).
    pub search_on_variants: bool,
    /// How the walls the faces could be are drawn (see [`VariantDraw`]).
    pub variant_draw: VariantDraw,
    /// A box is pulled out towards the aisle, and friction drags what rests on it: with
    /// `Some(s)`, a plan may not pull a box while a box left on the wall rests on it with more
    /// than `s` of its weight (its centre of mass anywhere within 15 % of its width off its
    /// centre; `search::worst_share_on`) — that box is set aside first. None: only the walls
    /// on the way are judged (boxes vanish, as in the paper).
    pub drag_share: Option<f64>,
    /// Most simulations in the twin one plan may run for its rehearsals — the search's, the
    /// fallback's, on the wall as seen, with side neighbours as seen and on the walls the faces
    /// could be, both searches of an order together (the assessor's own are
    /// `max_assessments`'). Once they are spent every further rehearsal fails, so no plan is
    /// taken unrehearsed and the order is refused, saying so. Deterministic, unlike a time
    /// limit. None: no limit. The default, 150, was chosen on the development walls of both
    /// generators so that no decision differs from a planner without a limit: the most an
    /// order took was 134 on skyline seed 101 (145 walls MuJoCo holds, ±1 cm; 40 refused 5 of
    /// them more, 80 2, 120 1) and 89 on Table-1 seed 5 (150 walls, ±1 cm, warehouse truth
    /// and pulls). A refused order goes to a person, which costs more than seconds of
    /// planning; the budget bounds the slowest orders (on Table-1 seed 5 the slowest 11.8 s
    /// against 5.9 s with 40; README, "Plans that know the robot pulls").
    pub max_simulations: Option<usize>,
}

/// The default of `MinConfig::max_simulations`.
pub const MAX_SIMULATIONS: usize = 150;

impl Default for MinConfig {
    fn default() -> Self {
        Self {
            max_assessments: 40,
            max_subsets: 20_000,
            max_rehearsals: 8,
            rehearsal_strictness: 0.5,
            fallback_variants: 8,
            fallback_accept: 0.5,
            fallback_standing_draws: Some(24),
            fallback_min_standing: 3,
            fallback_repairs: 3,
            fallback_wider: true,
            fallback_strictness: 0.5,
            rehearsal_step_s: 1.0,
            rehearsal_refine: false,
            sides_as_seen: true,
            search_on_variants: false,
            variant_draw: VariantDraw::Redraw,
            drag_share: None,
            max_simulations: Some(MAX_SIMULATIONS),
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

/// What greedy repair found: a valid set, or none; and the boxes it had to take that are not
/// above any target (one leaning on a target, say), which the enumeration may use too.
struct Repair {
    set: Option<BTreeSet<u32>>,
    extra: BTreeSet<u32>,
}

/// 1 and 2: from no set-aside, check; at the first wall the assessor (or the rehearsal) rejects,
/// set aside the boxes it names as moving, else what rests on the box just removed, else what
/// is above it, else (boxes not above a target) the moving ones themselves; again.
fn greedy_repair(
    s: &mut Search<'_>,
    g: &SupportGraph,
    pool: &BTreeSet<u32>,
    targets: &[u32],
) -> Result<Repair, PlanError> {
    let mut set: BTreeSet<u32> = BTreeSet::new();
    let mut extra: BTreeSet<u32> = BTreeSet::new();
    loop {
        let (step, moving) = match s.check(&set)? {
            Check::Valid => {
                return Ok(Repair {
                    set: Some(set),
                    extra,
                });
            }
            Check::OutOfBudget => return Ok(Repair { set: None, extra }),
            Check::Invalid { step, moving, .. } => (step, moving),
        };
        let removed_box = s.order(&set)[step];
        let fresh = |v: Vec<u32>, set: &BTreeSet<u32>| -> Vec<u32> {
            v.into_iter()
                .filter(|b| pool.contains(b) && !set.contains(b))
                .collect()
        };
        let mut add = fresh(moving.clone(), &set);
        if add.is_empty() {
            add = fresh(g.carried_by(Support::Box(removed_box)), &set);
        }
        if add.is_empty() {
            add = fresh(g.above(removed_box), &set);
        }
        if add.is_empty() {
            // A box that is not above any target moves (one leaning on a target or on a
            // removed box): set it aside too, if it can be.
            add = moving
                .into_iter()
                .filter(|b| !targets.contains(b) && !set.contains(b))
                .collect();
            extra.extend(&add);
        }
        if add.is_empty() {
            return Ok(Repair { set: None, extra });
        }
        set.extend(add);
    }
}

/// 3: drop each set-aside, lowest first (they carry the most), while the plan stays valid;
/// for the ones kept, why (the wall that would fail without them).
fn prune(
    s: &mut Search<'_>,
    wall: &Wall,
    mut set: BTreeSet<u32>,
) -> Result<(BTreeSet<u32>, HashMap<u32, String>), PlanError> {
    let mut why_needed: HashMap<u32, String> = HashMap::new();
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
                        format!("without it, removing box {at} leaves an unstable wall ({why})"),
                    );
                }
                Check::OutOfBudget => {}
            }
        }
    }
    Ok((set, why_needed))
}

/// What the enumeration of smaller sets found.
struct Enumerated {
    /// The first valid set of the smallest size tried, with that size.
    hit: Option<(usize, BTreeSet<u32>)>,
    /// The size at which the budget ran out, if it did.
    exhausted_at: Option<usize>,
}

/// 4: every subset of `pool` smaller than `best`, smallest first, until one is valid or the
/// budget (assessments, or `max_subsets` candidates) runs out.
fn enumerate_smaller(
    s: &mut Search<'_>,
    pool: &[u32],
    best: usize,
    max_subsets: usize,
) -> Result<Enumerated, PlanError> {
    let mut subsets = 0usize;
    for k in 1..best {
        let mut hit: Option<BTreeSet<u32>> = None;
        let mut out_of_budget = false;
        let mut err = None;
        for_each_subset(pool, k, |cand| {
            subsets += 1;
            if subsets > max_subsets {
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
            return Ok(Enumerated {
                hit: Some((k, c)),
                exhausted_at: None,
            });
        }
        if out_of_budget {
            return Ok(Enumerated {
                hit: None,
                exhausted_at: Some(k),
            });
        }
    }
    Ok(Enumerated {
        hit: None,
        exhausted_at: None,
    })
}

impl Min {
    /// How a plan is judged on the walls the faces could be (the fallback's settings).
    fn variant_rule(&self) -> VariantRule {
        VariantRule {
            variants: self.cfg.fallback_variants,
            accept: self.cfg.fallback_accept,
            draws: self.cfg.fallback_standing_draws,
            min_standing: self.cfg.fallback_min_standing,
        }
    }

    /// The rehearsal's physics: the execution settings, the label's thresholds scaled by the
    /// strictness, `rehearsal_step_s` after each removal.
    fn rehearsal_physics(&self, strictness: f64) -> PhysicsConfig {
        let x = PhysicsConfig::execution();
        PhysicsConfig {
            displacement_threshold_m: x.displacement_threshold_m * strictness,
            rotation_threshold_deg: x.rotation_threshold_deg * strictness,
            simulate_s: self.cfg.rehearsal_step_s,
            refine_unsettled: self.cfg.rehearsal_refine,
            ..x
        }
    }

    /// The plan of a valid set: its steps top-down, each with its reason.
    fn plan_of(
        &self,
        s: &Search<'_>,
        targets: Vec<u32>,
        set: &BTreeSet<u32>,
        why_needed: &HashMap<u32, String>,
        explanation: String,
    ) -> Plan {
        let order = s.order(set);
        let all: Vec<u32> = order
            .iter()
            .copied()
            .collect::<BTreeSet<u32>>()
            .into_iter()
            .collect();
        let final_p = s.memo.get(&all).map(verdict).unwrap_or_default();
        let rehearsed = if self.cfg.max_rehearsals > 0 {
            "; the plan was rehearsed in the twin"
        } else {
            ""
        };
        let steps = order
            .iter()
            .map(|&id| {
                if targets.contains(&id) {
                    PlanStep {
                        kind: StepKind::Pick,
                        box_id: id,
                        reason: format!(
                            "target; every wall on the way is stable by {} (final: {final_p}){rehearsed}",
                            self.assessor.name(),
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
        Plan {
            planner: "min".to_owned(),
            targets,
            steps,
            explanation,
            fallback: false,
            refused: false,
            assessments: s.memo.len(),
        }
    }
}

impl Planner for Min {
    fn name(&self) -> &str {
        "min"
    }

    fn plan(&self, wall: &Wall, targets: &[u32]) -> Result<Plan, PlanError> {
        self.plan_given(wall, targets, None)
    }

    fn plan_given(
        &self,
        wall: &Wall,
        targets: &[u32],
        given: Option<&Assessment>,
    ) -> Result<Plan, PlanError> {
        let targets = check_targets(wall, targets)?;
        if !self.cfg.sides_as_seen || wall.noise_m <= 0.0 {
            return Ok(self
                .search(wall, &targets, given, None, Known::default())?
                .0);
        }
        // Neighbours seen within the noise of each other are pushed together in the twin; a
        // plan that also holds with them as seen (a gap, where the camera saw one) does not
        // lean on a contact that may not exist. Only when there is none is a plan that needs
        // them together taken.
        let as_seen = rebuild_scene(
            "plan",
            &wall.faces,
            wall.shelf,
            wall.friction,
            &RebuildConfig {
                side_join_m: 0.0,
                ..RebuildConfig::for_noise(wall.noise_m)
            },
        );
        let (mut p, known) = self.search(wall, &targets, given, Some(as_seen), Known::default())?;
        if p.refused {
            // What the first search found out of the wall pushed together is known: the second
            // decides as if it searched alone, at less cost.
            let why = p.explanation;
            p = self.search(wall, &targets, given, None, known)?.0;
            p.explanation = format!(
                "{}; searched first with side neighbours as seen: {why}",
                p.explanation
            );
        } else {
            p.explanation.push_str(
                "; every rehearsal also with side neighbours as seen (not pushed together)",
            );
        }
        Ok(p)
    }
}

/// The rehearsal simulations a search has run for its order so far (`MinConfig::max_simulations`).
fn log_simulations(s: &Search<'_>, p: &Plan) {
    tracing::debug!(
        simulations = s.known.simulations,
        spent = s.known.spent,
        refused = p.refused,
        "rehearsal simulations of the plan"
    );
}

impl Min {
    /// The search of [`Min`] (see there); with `sides_as_seen`, every rehearsal is made there
    /// too and must pass.
    fn search(
        &self,
        wall: &Wall,
        targets: &[u32],
        given: Option<&Assessment>,
        sides_as_seen: Option<Scene>,
        known: Known,
    ) -> Result<(Plan, Known), PlanError> {
        let targets = targets.to_vec();
        let scene = rebuilt(wall);
        let g = SupportGraph::from_scene(&scene);
        let pool_set = boxes_above(&g, &targets);
        let mut s = Search {
            wall,
            assessor: self.assessor.as_ref(),
            g: &g,
            targets: &targets,
            memo: HashMap::new(),
            budget: self.cfg.max_assessments,
            scene: &scene,
            physics: self.rehearsal_physics(self.cfg.rehearsal_strictness),
            rehearsed: HashMap::new(),
            max_rehearsals: self.cfg.max_rehearsals,
            given: given.map(|a| {
                let mut k = targets.clone();
                k.sort_unstable();
                (k, a.clone())
            }),
            sides_as_seen,
            on_sides_as_seen: HashMap::new(),
            known,
            on_variants: self.cfg.search_on_variants.then(|| self.variant_rule()),
            variant_draw: self.cfg.variant_draw,
            drag_share: self.cfg.drag_share,
            max_simulations: self.cfg.max_simulations,
        };
        let mut how = Vec::new();
        let repair = greedy_repair(&mut s, &g, &pool_set, &targets)?;
        let (mut found, mut why_needed) = (None, HashMap::new());
        if let Some(set) = repair.set {
            how.push(format!("greedy repair found {}", set.len()));
            let set = if set.is_empty() {
                set
            } else {
                let (set, why) = prune(&mut s, wall, set)?;
                how.push(format!("pruned to {}", set.len()));
                why_needed = why;
                set
            };
            found = Some(set);
        }
        let pool: Vec<u32> = pool_set
            .iter()
            .copied()
            .chain(repair.extra.iter().copied())
            .collect();
        let best = found.as_ref().map_or(pool.len() + 1, |f| f.len());
        let e = enumerate_smaller(&mut s, &pool, best, self.cfg.max_subsets)?;
        if let Some((k, c)) = e.hit {
            how.push(format!("a smaller set of {k} found by enumeration"));
            found = Some(c);
            why_needed.clear();
        }
        match e.exhausted_at {
            Some(k) => how.push(format!(
                "sets of {k} or more not all checked (budget: {} assessments, {} subsets)",
                self.cfg.max_assessments, self.cfg.max_subsets
            )),
            None if found.is_some() => how.push("no smaller set exists".to_owned()),
            None => {}
        }
        let Some(set) = found else {
            let p = fallback::graph_g_or_refuse(self, &mut s, wall, &targets, &g, &how);
            log_simulations(&s, &p);
            return Ok((p, s.known));
        };
        let on_variants = if s.on_variants.is_some() && wall.noise_m > 0.0 && s.max_rehearsals > 0 {
            ", each passing on the walls the faces could be too (the fallback's rule)"
        } else {
            ""
        };
        let explanation = format!(
            "min: {} set-aside(s) of the {} box(es) above the target(s); {}; {} assessments, \
             {} rehearsal(s) in the twin{on_variants}",
            set.len(),
            pool.len(),
            how.join(", "),
            s.memo.len(),
            s.rehearsed.len()
        );
        let p = self.plan_of(&s, targets.clone(), &set, &why_needed, explanation);
        log_simulations(&s, &p);
        Ok((p, s.known))
    }
}
