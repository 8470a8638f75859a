//! One candidate plan of [`super::Min`] checked: the free support-graph test, the assessor on
//! every wall on the way (answers cached), and the rehearsal in the twin of the perceived wall.

use std::collections::{BTreeSet, HashMap};

use stackpick_classify::observed::{near_removal, touch_tol, traced_to_removal};
use stackpick_classify::{Assessment, StabilityAssessor};
use stackpick_schemas::Scene;
use stackpick_twin::physics::Motion;
use stackpick_twin::{PhysicsConfig, Support, SupportGraph, Twin, execute_removals_judged};

use rayon::prelude::*;

use crate::{PlanError, VariantDraw, Wall, assess_without, list, top_down, verdict};

/// Outcome of checking one candidate set of set-asides.
pub(super) enum Check {
    Valid,
    /// The wall after removing `order[step]` is not stable: `moving` boxes named.
    Invalid {
        step: usize,
        moving: Vec<u32>,
        why: String,
    },
    OutOfBudget,
}

pub(super) struct Search<'a> {
    pub(super) wall: &'a Wall,
    pub(super) assessor: &'a dyn StabilityAssessor,
    pub(super) g: &'a SupportGraph,
    pub(super) targets: &'a [u32],
    pub(super) memo: HashMap<Vec<u32>, Assessment>,
    pub(super) budget: usize,
    pub(super) scene: &'a Scene,
    pub(super) physics: PhysicsConfig,
    pub(super) rehearsed: HashMap<Vec<u32>, Rehearsal>,
    pub(super) max_rehearsals: usize,
    /// The classify stage's verdict on the wall without exactly the targets (sorted), used in
    /// place of asking the assessor again.
    pub(super) given: Option<(Vec<u32>, Assessment)>,
    /// The perceived wall with its side neighbours as seen (not pushed together where their
    /// faces are within the noise of each other): a plan must also pass its rehearsal there
    /// (None: not asked).
    pub(super) sides_as_seen: Option<Scene>,
    pub(super) on_sides_as_seen: HashMap<Vec<u32>, Outcome>,
    /// What an earlier search of the same order found out that does not depend on the sides
    /// (answers and rehearsals of the wall pushed together), so a second search costs less; it
    /// counts against the budgets as if made anew, so it decides the same.
    pub(super) known: Known,
    /// With it, a plan whose rehearsal passes on the wall as seen must also pass on the walls
    /// the faces could be, by this rule (the fallback's; see `MinConfig::search_on_variants`).
    pub(super) on_variants: Option<VariantRule>,
    /// How the walls the faces could be are drawn.
    pub(super) variant_draw: VariantDraw,
    /// See `MinConfig::drag_share`.
    pub(super) drag_share: Option<f64>,
    /// See `MinConfig::max_simulations` (spent are counted in `known`).
    pub(super) max_simulations: Option<usize>,
}

/// The centre of mass of a box may lie this share of its width off its centre, either way: the
/// warehouse spread the planners do not know (`[rack] variation = "warehouse"`).
pub const COM_OFFSET_SHARE: f64 = 0.15;

/// The largest share of box `u`'s weight that may rest on box `b`, its centre of mass anywhere
/// within [`COM_OFFSET_SHARE`] of its width off its centre, for a rigid box on contacts that
/// give like springs (rapier's, and a real carton's): the pressure under it is linear along its
/// contacts (those on boxes in `gone` left out), its resultant through the centre of mass; the
/// share is what acts over the contacts on `b`, from 0 to 1 (1 when it rests on nothing else,
/// 0 when it does not rest on `b`).
pub fn worst_share_on(g: &SupportGraph, wall: &Wall, u: u32, b: u32, gone: &BTreeSet<u32>) -> f64 {
    let Some(f) = wall.faces.iter().find(|f| f.id == u) else {
        return 0.0;
    };
    let contacts: Vec<(bool, f64, f64)> = g
        .supports_of(u)
        .into_iter()
        .filter(|(s, _)| !matches!(s, Support::Box(i) if *i != b && gone.contains(i)))
        .map(|(s, c)| (s == Support::Box(b), c.x0, c.x1))
        .collect();
    let length = |on: bool| -> f64 {
        contacts
            .iter()
            .filter(|c| c.0 == on)
            .map(|c| c.2 - c.1)
            .sum()
    };
    let (on_b, other) = (length(true), length(false));
    if on_b <= 0.0 {
        return 0.0;
    }
    if other <= 0.0 {
        return 1.0;
    }
    // p(x) = (1 + k (x − m)) / L: its integral is 1, its moment about m is k I / L.
    let total = on_b + other;
    let m = contacts
        .iter()
        .map(|c| (c.1 + c.2) / 2.0 * (c.2 - c.1))
        .sum::<f64>()
        / total;
    let inertia: f64 = contacts
        .iter()
        .map(|c| {
            let (l, d) = (c.2 - c.1, (c.1 + c.2) / 2.0 - m);
            l.powi(3) / 12.0 + l * d * d
        })
        .sum();
    let share_at = |com: f64| -> f64 {
        let k = (com - m) * total / inertia;
        contacts
            .iter()
            .filter(|c| c.0)
            .map(|c| (c.2 - c.1) * (1.0 + k * ((c.1 + c.2) / 2.0 - m)) / total)
            .sum::<f64>()
            .clamp(0.0, 1.0)
    };
    let centre = f.x + f.w / 2.0;
    let off = COM_OFFSET_SHARE * f.w;
    share_at(centre - off).max(share_at(centre + off))
}

/// The first box left on the wall after pulling `b` (the boxes in `gone`, `b` included, taken
/// out) that rests on `b` with more than `share` of its weight ([`worst_share_on`]), with that
/// share: the pull drags it.
fn dragged(
    g: &SupportGraph,
    wall: &Wall,
    b: u32,
    gone: &BTreeSet<u32>,
    share: f64,
) -> Option<(u32, f64)> {
    g.carried_by(Support::Box(b))
        .into_iter()
        .filter(|u| !gone.contains(u))
        .map(|u| (u, worst_share_on(g, wall, u, b, gone)))
        .find(|&(_, got)| got > share)
}

/// How a plan is judged on the walls the faces could be: the count (at most `accept` of the
/// wall as seen and `variants` others fail), else, with `draws`, every one that stands with
/// nothing removed where the plan works passing (at least `min_standing` of them).
#[derive(Debug, Clone, Copy)]
pub(super) struct VariantRule {
    pub(super) variants: usize,
    pub(super) accept: f64,
    pub(super) draws: Option<usize>,
    pub(super) min_standing: usize,
}

/// A rehearsal's outcome: the first failing step and the boxes it moves (None: it passed).
pub(super) type Outcome = Option<(usize, Vec<u32>)>;

/// One rehearsal: its outcome, and whether the wall rehearsed stands with nothing removed where
/// the plan works (no box the plan removes or comes near moves beyond the label's thresholds,
/// 1 cm / 2°, while the wall settles or as long as the plan takes after): a wall the camera could
/// have seen standing.
#[derive(Debug, Clone)]
pub(super) struct Rehearsal {
    pub(super) bad: Outcome,
    pub(super) stands: bool,
}

/// The rehearsals' thresholds (displacement, rotation) as bits: part of what a kept rehearsal
/// was judged by.
type Thresholds = (u64, u64);

/// Answers and rehearsals kept from one search of an order to the next (see [`Search::known`]);
/// rehearsals keyed by order and the thresholds they were judged by.
#[derive(Default)]
pub(super) struct Known {
    assessed: HashMap<Vec<u32>, Assessment>,
    rehearsed: HashMap<(Vec<u32>, Thresholds), Rehearsal>,
    on_variants: HashMap<(Vec<u32>, Thresholds, bool), Rehearsals>,
    /// Rehearsal simulations run so far for this order (both searches).
    pub(super) simulations: usize,
    /// A rehearsal was refused for want of simulations (`MinConfig::max_simulations`).
    pub(super) spent: bool,
}

/// Walls the faces could be rehearsed side by side (the rest of the count waits for them):
/// the two cores of the target machine.
const REHEARSALS_AT_ONCE: usize = 2;

/// What rehearsals on the walls the faces could be found: how many of them failed, of how
/// many, and the first failing step of the first that failed (the wall as seen first), with
/// the boxes it moves; and whether the rehearsal with side neighbours as seen, which must pass,
/// failed (its failing step is then `first_bad`).
#[derive(Debug, Clone)]
pub(super) struct Rehearsals {
    pub(super) failed: usize,
    pub(super) of: usize,
    /// Walls drawn that did not stand with nothing removed where the plan works, left out.
    pub(super) left_out: usize,
    pub(super) first_bad: Outcome,
    pub(super) as_seen_failed: bool,
    /// Where the count failed and the walls that stand were rehearsed too without passing:
    /// what they found, for the explanation (else empty).
    pub(super) standing_note: String,
}

impl Rehearsals {
    /// The plan passes: at most `accept` of the rehearsals made fail (the outcome is decided
    /// early only when the rest could not change it), at least `min_of` were made (walls drawn
    /// that do not stand left out), and the one with the sides as seen did not fail.
    pub(super) fn pass(&self, accept: f64, min_of: usize) -> bool {
        !self.as_seen_failed
            && self.of >= min_of.max(1)
            && self.failed as f64 <= accept * self.of as f64
    }

    /// Nothing rehearsed for want of simulations (`MinConfig::max_simulations`): failed.
    pub(super) fn out_of_simulations() -> Self {
        Rehearsals {
            failed: 1,
            of: 1,
            left_out: 0,
            first_bad: Some((0, Vec::new())),
            as_seen_failed: false,
            standing_note: String::new(),
        }
    }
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
        let a = match (&self.given, self.known.assessed.get(&key)) {
            (_, Some(a)) => a.clone(),
            (Some((k, a)), None) if *k == key => a.clone(),
            _ => assess_without(self.assessor, self.wall, removed)?,
        };
        self.known.assessed.insert(key.clone(), a.clone());
        self.memo.insert(key, a.clone());
        Ok(Some(a))
    }

    pub(super) fn order(&self, set: &BTreeSet<u32>) -> Vec<u32> {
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

    pub(super) fn check(&mut self, set: &BTreeSet<u32>) -> Result<Check, PlanError> {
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
        // Free: a pull that would drag a box resting on the pulled one (`MinConfig::drag_share`).
        if let Some(share) = self.drag_share {
            for (k, r) in prefixes.iter().enumerate() {
                if let Some((u, got)) = dragged(self.g, self.wall, order[k], r, share) {
                    return Ok(Check::Invalid {
                        step: k,
                        moving: vec![u],
                        why: format!(
                            "pulling box {} would drag box {u}, which rests on it with up to \
                             {:.0} % of its weight",
                            order[k],
                            got * 100.0
                        ),
                    });
                }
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
            Some(None) => match self.as_seen(&order) {
                None => Ok(self.check_on_variants(&order)),
                Some((k, moving)) => Ok(Check::Invalid {
                    step: k,
                    why: format!(
                        "rehearsed in the twin with side neighbours as seen: removing box {} \
                         moves box(es) {}",
                        order[k],
                        list(&moving)
                    ),
                    moving,
                }),
            },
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

    /// With [`Search::on_variants`], `order` (whose rehearsals on the wall as seen passed)
    /// judged on the walls the faces could be; valid without it.
    fn check_on_variants(&mut self, order: &[u32]) -> Check {
        let Some(rule) = self.on_variants else {
            return Check::Valid;
        };
        if self.wall.noise_m <= 0.0 {
            return Check::Valid;
        }
        let seen = Rehearsal {
            bad: None,
            stands: self.seen_stands(order),
        };
        let r = self.judged_on_variants(order, seen, rule);
        if r.pass(rule.accept, 1) {
            return Check::Valid;
        }
        let (step, moving) = r.first_bad.unwrap_or((0, Vec::new()));
        Check::Invalid {
            step,
            why: format!(
                "rehearsed in the twin on the walls the faces could be: failed on {} of {}{}",
                r.failed, r.of, r.standing_note
            ),
            moving,
        }
    }

    /// `order`, whose rehearsal on the wall as seen gave `seen`, judged by `rule` on the walls
    /// the faces could be (see [`VariantRule`]): the count's rehearsals, or the standing walls'
    /// where they pass and the count does not (what they found kept in `standing_note` when
    /// they do not pass either).
    pub(super) fn judged_on_variants(
        &mut self,
        order: &[u32],
        seen: Rehearsal,
        rule: VariantRule,
    ) -> Rehearsals {
        let mut r = self.with_variants(order, seen.clone(), rule.variants, rule.accept, None);
        if !r.pass(rule.accept, 1)
            && let Some(draws) = rule.draws
            && self.wall.noise_m > 0.0
        {
            // Judged on the walls that stand instead, every one of them must pass.
            let standing = self.with_variants(order, seen, rule.variants, 0.0, Some(draws));
            if standing.pass(0.0, rule.min_standing) {
                r = standing;
            } else {
                r.standing_note = format!(
                    "; on those that stand with nothing removed where the plan works (every one \
                     must pass, at least {}) it failed on {} of {}, {} drawn that do not stand \
                     left out",
                    rule.min_standing, standing.failed, standing.of, standing.left_out
                );
            }
        }
        r
    }

    /// The plan executed in the twin of the perceived wall: the first step that moves (or
    /// lets creep) a box, with those boxes; None when out of rehearsals.
    pub(super) fn rehearse(&mut self, order: &[u32]) -> Option<Option<(usize, Vec<u32>)>> {
        if let Some(r) = self.rehearsed.get(order) {
            return Some(r.bad.clone());
        }
        if self.rehearsed.len() >= self.max_rehearsals {
            return None;
        }
        let key = (order.to_vec(), self.thresholds());
        let r = match self.known.rehearsed.get(&key) {
            Some(r) => r.clone(),
            None => {
                if !self.spend(1) {
                    return None;
                }
                rehearse_standing(self.scene, order, &self.physics, self.wall.noise_m, true)
            }
        };
        self.known.rehearsed.insert(key, r.clone());
        self.rehearsed.insert(order.to_vec(), r.clone());
        Some(r.bad)
    }

    /// Takes `n` simulations from the plan's budget (`MinConfig::max_simulations`); false, and
    /// the budget marked spent, when there are not that many left.
    pub(super) fn spend(&mut self, n: usize) -> bool {
        if let Some(cap) = self.max_simulations
            && self.known.simulations + n > cap
        {
            self.known.spent = true;
            return false;
        }
        self.known.simulations += n;
        true
    }

    /// Whether a rehearsal was refused for want of simulations.
    pub(super) fn spent(&self) -> bool {
        self.known.spent
    }

    /// Whether the wall as seen stood where `order` works, in its rehearsal (false: not
    /// rehearsed).
    pub(super) fn seen_stands(&self, order: &[u32]) -> bool {
        self.rehearsed.get(order).is_some_and(|r| r.stands)
    }

    /// The rehearsals' thresholds, as a key.
    fn thresholds(&self) -> Thresholds {
        (
            self.physics.displacement_threshold_m.to_bits(),
            self.physics.rotation_threshold_deg.to_bits(),
        )
    }

    /// `order` rehearsed on the wall with its side neighbours as seen: the first failing step
    /// and the boxes it moves (None: passed, or not asked).
    pub(super) fn as_seen(&mut self, order: &[u32]) -> Outcome {
        self.sides_as_seen.as_ref()?;
        if let Some(r) = self.on_sides_as_seen.get(order) {
            return r.clone();
        }
        if !self.spend(1) {
            // Out of simulations: not passed.
            return Some((0, Vec::new()));
        }
        let scene = self.sides_as_seen.as_ref()?;
        let bad = rehearse_on(scene, order, &self.physics, self.wall.noise_m);
        self.on_sides_as_seen.insert(order.to_vec(), bad.clone());
        bad
    }

    /// `order`, whose rehearsal on the wall as seen gave `seen`, rehearsed on `variants` walls
    /// the same faces could have been seen from (every edge moved again within the noise; none
    /// without noise), until the outcome under the share `accept` is decided either way. With
    /// `draws` (at least `variants`), walls that do not stand with nothing removed where the
    /// plan works — the wall as seen too — are left out (the camera saw the wall standing) and
    /// more are drawn, `draws` at most; without, every wall drawn counts. Kept for a later
    /// search of the same order.
    pub(super) fn with_variants(
        &mut self,
        order: &[u32],
        seen: Rehearsal,
        variants: usize,
        accept: f64,
        draws: Option<usize>,
    ) -> Rehearsals {
        let wall = self.wall;
        // Seen exactly, the wall seen is the wall: it counts whatever the twin makes of it.
        let standing = draws.is_some() && wall.noise_m > 0.0;
        let key = (order.to_vec(), self.thresholds(), standing);
        if let Some(r) = self.known.on_variants.get(&key) {
            return r.clone();
        }
        let seen_counts = !standing || seen.stands;
        let mut r = Rehearsals {
            failed: usize::from(seen_counts && seen.bad.is_some()),
            of: usize::from(seen_counts),
            left_out: usize::from(!seen_counts),
            first_bad: if seen_counts { seen.bad } else { None },
            as_seen_failed: false,
            standing_note: String::new(),
        };
        if wall.noise_m <= 0.0 {
            return r;
        }
        let total = 1 + variants;
        // Fewer draws than the count's variants would judge standing walls on fewer walls than
        // the count itself (`MinArgs::config` refuses such settings on the command line).
        let draws = draws.unwrap_or(variants).max(variants);
        let allowed = accept * total as f64;
        let mut v = 0;
        while v < draws && r.of < total {
            // Decided: too many failed already, or too few are left to fail.
            if r.failed as f64 > allowed || (r.failed + total - r.of) as f64 <= allowed {
                break;
            }
            // A fixed number at a time, side by side: the same walls and counts on any machine.
            let end = (v + REHEARSALS_AT_ONCE).min(draws);
            if !self.spend(end - v) {
                // Out of simulations: what is not rehearsed fails.
                r.failed += total - r.of;
                r.of = total;
                r.first_bad.get_or_insert((0, Vec::new()));
                break;
            }
            let results: Vec<Rehearsal> = (v..end)
                .into_par_iter()
                .map(|k| {
                    // A wall that does not stand is left out: not executed.
                    rehearse_standing(
                        &wall.could_be_scene(k, self.variant_draw),
                        order,
                        &self.physics,
                        wall.noise_m,
                        !standing,
                    )
                })
                .collect();
            for (k, one) in (v..end).zip(results) {
                tracing::debug!(
                    ?order,
                    variant = k,
                    stands = one.stands,
                    bad = ?one.bad,
                    "rehearsed on a wall the faces could be"
                );
                if r.of >= total {
                    break;
                }
                if standing && !one.stands {
                    r.left_out += 1;
                    continue;
                }
                r.of += 1;
                if one.bad.is_some() {
                    r.failed += 1;
                    if r.first_bad.is_none() {
                        r.first_bad = one.bad;
                    }
                }
            }
            v = end;
        }
        self.known.on_variants.insert(key, r.clone());
        r
    }
}

/// `order` executed in the twin of `scene`: the first step that moves (or lets creep) a box,
/// with those boxes. The camera saw the wall standing, so motion the twin cannot trace to a box
/// the plan has removed (through a chain of moving boxes touching it) is its model's error and
/// does not count (`stackpick_classify::observed::traced_to_removal`). (Also excusing boxes the
/// twin moves with nothing removed, far from the removals, refused as many orders on the
/// development walls and costs a simulation more.)
pub(super) fn rehearse_on(
    scene: &Scene,
    order: &[u32],
    physics: &PhysicsConfig,
    noise_m: f64,
) -> Outcome {
    rehearse_standing(scene, order, physics, noise_m, true).bad
}

/// [`rehearse_on`], and whether the wall stands with nothing removed where the plan works (see
/// [`Rehearsal`]); a wall that does not stand is executed only if `execute_fallen` (else its
/// outcome is "failed at the first step", moving the boxes that fell).
pub(super) fn rehearse_standing(
    scene: &Scene,
    order: &[u32],
    physics: &PhysicsConfig,
    noise_m: f64,
    execute_fallen: bool,
) -> Rehearsal {
    let tol = touch_tol(noise_m);
    // Boxes the twin moves with nothing removed, over as long as the plan takes, that the plan
    // neither removes nor comes near: held in place, so their fall does not start a collapse the camera
    // would not see.
    let all: BTreeSet<u32> = order.iter().copied().collect();
    let near = near_removal(scene, &all, tol);
    // The wall with nothing removed, settled and then left as long as the plan takes (what
    // `label_removal` of nothing does, with the motions kept).
    let null_cfg = PhysicsConfig {
        simulate_s: physics.simulate_s * order.len() as f64,
        ..*physics
    };
    let mut twin = Twin::new(scene, &null_cfg);
    let spawn = twin.poses();
    twin.simulate(null_cfg.settle_s);
    let in_settle = twin.motions_since(&spawn);
    let settled = twin.poses();
    twin.simulate(null_cfg.simulate_s);
    let after = twin.motions_since(&settled);
    let beyond = |m: &Motion, d: f64, r: f64| m.displacement_m > d || m.rotation_deg > r;
    let pinned: Vec<u32> = after
        .iter()
        .filter(|m| {
            beyond(
                m,
                physics.displacement_threshold_m,
                physics.rotation_threshold_deg,
            )
        })
        .map(|m| m.id)
        .filter(|b| !near.contains(b) && !all.contains(b))
        .collect();
    // Standing: no box the plan removes or comes near moves beyond the label's thresholds while
    // settling or after (a box the rebuilt wall sets down a few millimetres, or that creeps, is
    // the rebuild's or the model's error, not a wall the camera could not have seen).
    let label = PhysicsConfig::execution();
    let mut fallen: Vec<u32> = in_settle
        .iter()
        .chain(&after)
        .filter(|m| {
            (near.contains(&m.id) || all.contains(&m.id))
                && beyond(
                    m,
                    label.displacement_threshold_m,
                    label.rotation_threshold_deg,
                )
        })
        .map(|m| m.id)
        .collect();
    fallen.sort_unstable();
    fallen.dedup();
    let stands = fallen.is_empty();
    if !stands && physics.refine_unsettled {
        // Rocked, not fell: no box the plan removes or comes near went as far as the factors
        // that decide a label.
        let fell = in_settle.iter().chain(&after).any(|m| {
            (near.contains(&m.id) || all.contains(&m.id))
                && label.decides(m.displacement_m, m.rotation_deg)
        });
        if !fell {
            return rehearse_standing(scene, order, &physics.finer(), noise_m, execute_fallen);
        }
    }
    if !stands {
        tracing::trace!(
            ?order,
            ?fallen,
            "moves with nothing removed where the plan works"
        );
    }
    if !stands && !execute_fallen {
        return Rehearsal {
            bad: Some((0, fallen)),
            stands,
        };
    }
    let counts = |removed: &[u32], moved: Vec<u32>| {
        let removed: BTreeSet<u32> = removed.iter().copied().collect();
        traced_to_removal(scene, &removed, &moved, tol)
    };
    let e = execute_removals_judged(scene, order, physics, &pinned, &counts);
    let bad = e.collapsed_at.or(e.drifted_at).map(|k| {
        let s = &e.steps[k];
        let mut v: Vec<u32> = s.moved.iter().chain(&s.drifted).copied().collect();
        v.sort_unstable();
        v.dedup();
        (k, v)
    });
    Rehearsal { bad, stands }
}
