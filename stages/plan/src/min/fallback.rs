//! When the assessor accepts no plan: graph G's, if its rehearsal in the twin fails on at most
//! `fallback_accept` of the walls the faces could be (the wall as seen and `fallback_variants`
//! others, each edge moved again within the noise: samples of what the camera saw). With
//! `fallback_standing_draws` (on by default), a plan that fails that count also passes when it passes
//! on every one of the walls drawn that stand (at least `fallback_min_standing`, up to as many as
//! the count has): the camera saw the wall standing, so a wall in which a box the plan removes or
//! comes near falls with nothing removed is not one it could have seen, and is left out. When a
//! rehearsal fails because pulling a box moves others beside it
//! (a neighbour pushed against it, a box it counterweights), those boxes and whatever rests on
//! them are set aside first and the plan is rehearsed again, up to `fallback_repairs` times —
//! clearing the neighbourhood, as a person would; when every box it moves is pulled later in
//! the plan anyway, those are pulled first where nothing still rests on them. Otherwise the
//! order is refused and goes to a person.

use std::collections::{BTreeSet, HashMap};

use stackpick_schemas::{Plan, PlanStep, StepKind};
use stackpick_twin::SupportGraph;

use stackpick_classify::observed::touch_tol;

use super::Min;
use super::search::{Rehearsal, Rehearsals, Search};
use crate::graph_g::GraphG;
use crate::{Wall, list, top_down};

/// `order` rehearsed on the wall as seen and on `fallback_variants` walls the same faces could
/// have been seen from, until the outcome under the accepted share is decided either way.
fn rehearse_all(min: &Min, s: &mut Search<'_>, order: &[u32]) -> Rehearsals {
    s.max_rehearsals = usize::MAX;
    let accept = min.cfg.fallback_accept;
    let bad = s.rehearse(order);
    if s.spent() {
        return Rehearsals::out_of_simulations();
    }
    let seen = Rehearsal {
        bad: bad.flatten(),
        stands: s.seen_stands(order),
    };
    let mut r = s.judged_on_variants(order, seen, min.variant_rule());
    if r.pass(accept, 1)
        && let Some(bad) = s.as_seen(order)
    {
        // Must pass (see `MinConfig::sides_as_seen`).
        r.as_seen_failed = true;
        r.first_bad = Some(bad);
    }
    r
}

/// Graph G's plan as the fallback (repaired by the rehearsal if need be), or a refusal; `how`
/// is what the search tried.
pub(super) fn graph_g_or_refuse(
    min: &Min,
    s: &mut Search<'_>,
    wall: &Wall,
    targets: &[u32],
    g: &SupportGraph,
    how: &[String],
) -> Plan {
    let mut p = GraphG.plan_with(wall, targets, g);
    if min.cfg.fallback_strictness != min.cfg.rehearsal_strictness {
        // Other thresholds: the search's rehearsals do not count for the fallback's.
        s.physics = min.rehearsal_physics(min.cfg.fallback_strictness);
        s.rehearsed.clear();
    }
    let rep = repair(min, s, wall, targets, g, &p);
    let graph_g_set = p
        .steps
        .iter()
        .filter(|st| st.kind == StepKind::SetAside)
        .count();
    let (rep, wider_note, widened) = widened(min, s, wall, targets, g, rep, graph_g_set);
    let Repaired {
        order,
        mut reasons,
        added,
        rounds: repaired,
        bad: rehearsal,
        failed,
        of,
        left_out,
        standing_note,
        as_seen_failed,
    } = rep;
    let after_repair = if repaired > 0 {
        format!(" (after {repaired} round(s) of rehearsal repair)")
    } else {
        String::new()
    };
    let left_out = left_out_note(left_out);
    let searched = if how.is_empty() {
        "greedy repair did not converge".to_owned()
    } else {
        how.join(", ")
    };
    p.planner = "min".to_owned();
    p.assessments = s.memo.len();
    let assessor = min.assessor.name();
    let budget = min.cfg.max_assessments;
    match rehearsal {
        None => {
            if repaired > 0 || widened {
                p.steps = order
                    .iter()
                    .map(|&id| PlanStep {
                        kind: if targets.contains(&id) {
                            StepKind::Pick
                        } else {
                            StepKind::SetAside
                        },
                        box_id: id,
                        reason: reasons.remove(&id).unwrap_or_default(),
                    })
                    .collect();
            }
            p.fallback = true;
            let repairs = if widened {
                format!(", with {added} more set-aside(s) in all")
            } else if repaired > 0 {
                format!(
                    ", with {} more set-aside(s) found by {repaired} round(s) of rehearsal repair",
                    added
                )
            } else {
                String::new()
            };
            p.explanation = format!(
                "min: no plan the {assessor} assessor accepts within {budget} assessments \
                 ({searched}); fell back to graph G{repairs}{}{wider_note} — {}",
                if min.cfg.max_rehearsals > 0 {
                    format!(
                        ", whose rehearsal in the twin passed (failed on {failed} of {of} rehearsed \
                         walls the faces could be{left_out})"
                    )
                } else {
                    String::new()
                },
                p.explanation
            );
        }
        Some(_) if s.spent() => {
            p.refused = true;
            p.explanation = format!(
                "min: refused — no plan the {assessor} assessor accepts within {budget} \
                 assessments ({searched}), and the rehearsals in the twin used up their budget \
                 of {} simulations before graph G's plan{after_repair} passed; the order needs a \
                 person",
                min.cfg.max_simulations.unwrap_or_default()
            );
            p.steps.clear();
        }
        Some((k, moving)) => {
            p.refused = true;
            p.explanation = format!(
                "min: refused — no plan the {assessor} assessor accepts within {budget} \
                 assessments ({searched}), and graph G's plan{} fails its rehearsal in the twin \
                 {} (first: removing box {} moves box(es) {}); the order needs a person",
                after_repair,
                if as_seen_failed {
                    format!(
                        "with side neighbours as seen (on the walls the faces could be it failed \
                         on {failed} of {of}{left_out})"
                    )
                } else {
                    format!(
                        "on {failed} of {of} rehearsed walls the faces could be{left_out}\
                         {standing_note}"
                    )
                },
                order[k],
                list(&moving)
            );
            p.steps.clear();
        }
    }
    debug_assert!(p.refused || p.steps.iter().any(|s| s.kind == StepKind::Pick));
    p
}

/// A plan's removals cleared wider, and each box added with the box beside the plan it came with.
type Cleared = (Vec<u32>, Vec<(u32, u32)>);

/// `order` (a plan's removals) cleared wider on `scene` (the wall as seen): with every box beside
/// one it removes (faces within `tol` sideways, sharing height) and everything resting on those,
/// top-down, up to the last target — so a neighbour standing lower than every target stays
/// (it would come after the picks), while what rests on it goes. Also each box added with the
/// box beside the plan it came with. None when nothing is beside.
fn cleared_wider(
    scene: &stackpick_schemas::Scene,
    wall: &Wall,
    targets: &[u32],
    g: &SupportGraph,
    order: &[u32],
    tol: f64,
) -> Option<Cleared> {
    let by_id: HashMap<u32, &stackpick_schemas::BoxSpec> =
        scene.boxes.iter().map(|b| (b.id, b)).collect();
    let mut take: BTreeSet<u32> = order.iter().copied().collect();
    let beside: Vec<u32> = scene
        .boxes
        .iter()
        .filter(|b| !take.contains(&b.id))
        .filter(|b| {
            take.iter().filter_map(|t| by_id.get(t)).any(|t| {
                let gx = b.x.max(t.x) - (b.x + b.w).min(t.x + t.w);
                let gy = b.y.max(t.y) - (b.y + b.h).min(t.y + t.h);
                gx <= tol && gy < 0.0
            })
        })
        .map(|b| b.id)
        .collect();
    if beside.is_empty() {
        return None;
    }
    let mut added = Vec::new();
    for &b in &beside {
        for a in std::iter::once(b).chain(g.above(b)) {
            if !targets.contains(&a) && take.insert(a) {
                added.push((a, b));
            }
        }
    }
    let order = top_down(wall, take.iter().copied());
    // Nothing is taken after the last target (a box lower than every target is left).
    let last = order.iter().rposition(|b| targets.contains(b))?;
    let order = order[..=last].to_vec();
    added.retain(|(a, _)| order.contains(a));
    Some((order, added))
}

/// With `fallback_wider`, `rep` replaced by its [`wider`] clearing where that does better; the
/// explanation's note and whether it was.
fn widened(
    min: &Min,
    s: &mut Search<'_>,
    wall: &Wall,
    targets: &[u32],
    g: &SupportGraph,
    rep: Repaired,
    graph_g_set: usize,
) -> (Repaired, String, bool) {
    if !(min.cfg.fallback_wider
        && min.cfg.max_rehearsals > 0
        && (rep.bad.is_some() || rep.failed > 0))
    {
        return (rep, String::new(), false);
    }
    let Some((w, r, reasons)) = wider(min, s, wall, targets, g, &rep) else {
        return (rep, String::new(), false);
    };
    let note = format!(
        "; cleared wider (every box beside one the plan removes and what rests on those, up \
         to the last target: {} more set-aside(s)), as graph G's plan{} failed on \
         {} of {} rehearsed walls the faces could be and this on {} of {}",
        w.len() - rep.order.len(),
        if rep.rounds > 0 { " (repaired)" } else { "" },
        rep.failed,
        rep.of,
        r.failed,
        r.of
    );
    let rep = Repaired {
        added: w.iter().filter(|b| !targets.contains(b)).count() - graph_g_set,
        order: w,
        reasons,
        rounds: rep.rounds,
        bad: None,
        failed: r.failed,
        of: r.of,
        left_out: r.left_out,
        standing_note: r.standing_note,
        as_seen_failed: false,
    };
    (rep, note, true)
}

/// Graph G's (repaired) plan `rep` cleared wider, as a person clears around a box that does not
/// come out cleanly: every box beside one the plan removes (faces within the touch tolerance
/// sideways on the wall as seen, sharing height) and everything resting on those, set aside
/// top-down before the targets ([`cleared_wider`]). Taken
/// when its rehearsal passes by the fallback's rule and fails on a smaller share of the walls
/// the faces could be than `rep` (which may have passed): the order, its rehearsals, each
/// step's reason. None when there is nothing more to clear or it does not do better.
fn wider(
    min: &Min,
    s: &mut Search<'_>,
    wall: &Wall,
    targets: &[u32],
    g: &SupportGraph,
    rep: &Repaired,
) -> Option<(Vec<u32>, Rehearsals, HashMap<u32, String>)> {
    let (order, added) = cleared_wider(
        s.scene,
        wall,
        targets,
        g,
        &rep.order,
        touch_tol(wall.noise_m),
    )?;
    let mut reasons = rep.reasons.clone();
    for (a, b) in added {
        reasons.insert(
            a,
            format!(
                "set aside to clear around the plan: graph G's plan failed on {} of {} \
                 rehearsed walls the faces could be (box {b} stands beside it{})",
                rep.failed,
                rep.of,
                if a == b {
                    String::new()
                } else {
                    "; this one rests on it".to_owned()
                }
            ),
        );
    }
    let r = rehearse_all(min, s, &order);
    tracing::debug!(
        ?order,
        failed = r.failed,
        of = r.of,
        "fallback cleared wider rehearsed"
    );
    let share = |f: usize, o: usize| if o == 0 { 1.0 } else { f as f64 / o as f64 };
    let better = rep.bad.is_some() || share(r.failed, r.of) < share(rep.failed, rep.of);
    (r.pass(min.cfg.fallback_accept, 1) && better).then_some((order, r, reasons))
}

/// What the explanation says of the walls drawn that did not stand (nothing when none).
fn left_out_note(n: usize) -> String {
    if n == 0 {
        return String::new();
    }
    format!(
        "; judged on those that stand with nothing removed where the plan works, every one \
         passing: {n} drawn that do not stand left out"
    )
}

/// Graph G's plan after the rehearsal's repair rounds.
struct Repaired {
    order: Vec<u32>,
    /// Each step's reason.
    reasons: HashMap<u32, String>,
    /// Set-asides added to graph G's.
    added: usize,
    rounds: usize,
    /// The first step that fails, with the boxes it moves; None when the rehearsals passed.
    bad: Option<(usize, Vec<u32>)>,
    /// Rehearsals of the last order that failed, of how many; whether its rehearsal with side
    /// neighbours as seen failed.
    failed: usize,
    of: usize,
    left_out: usize,
    /// What the walls that stand found, where they were rehearsed and did not pass the plan.
    standing_note: String,
    as_seen_failed: bool,
}

/// Rehearses graph G's plan `p`; while a step moves boxes that are not set aside, sets those
/// aside first (with what rests on them) and rehearses again, `fallback_repairs` rounds at most.
fn repair(
    min: &Min,
    s: &mut Search<'_>,
    wall: &Wall,
    targets: &[u32],
    g: &SupportGraph,
    p: &Plan,
) -> Repaired {
    let mut order: Vec<u32> = p.steps.iter().map(|st| st.box_id).collect();
    let mut reasons: HashMap<u32, String> = p
        .steps
        .iter()
        .map(|st| (st.box_id, st.reason.clone()))
        .collect();
    let mut set: BTreeSet<u32> = p
        .steps
        .iter()
        .filter(|st| st.kind == StepKind::SetAside)
        .map(|st| st.box_id)
        .collect();
    let graph_g_set = set.len();
    let mut repaired = 0usize;
    // (m, a): pull m just before a (the repair found that pulling a moves m).
    let mut before: Vec<(u32, u32)> = Vec::new();
    let (mut failed, mut of, mut left_out, mut as_seen_failed) = (0, 0, 0, false);
    let mut standing_note = String::new();
    // The first step that fails, with the boxes it moves; None when the rehearsals passed.
    let bad = if min.cfg.max_rehearsals > 0 {
        loop {
            let r = rehearse_all(min, s, &order);
            (failed, of, left_out, as_seen_failed) = (r.failed, r.of, r.left_out, r.as_seen_failed);
            standing_note.clone_from(&r.standing_note);
            tracing::debug!(
                ?order,
                round = repaired,
                failed,
                of,
                left_out,
                first_bad = ?r.first_bad,
                standing = %r.standing_note,
                "fallback rehearsed"
            );
            if r.pass(min.cfg.fallback_accept, 1) {
                break None;
            }
            let bad = r.first_bad;
            let Some((k, moving)) = &bad else {
                break None;
            };
            if repaired >= min.cfg.fallback_repairs {
                break bad;
            }
            let mut add = BTreeSet::new();
            for &m in moving {
                if set.contains(&m) || targets.contains(&m) {
                    continue;
                }
                add.insert(m);
                add.extend(
                    g.above(m)
                        .into_iter()
                        .filter(|b| !set.contains(b) && !targets.contains(b)),
                );
            }
            let pulled = order[*k];
            if add.is_empty() {
                // Every box it moves is pulled later anyway: pull those first, where nothing
                // still rests on them (a box lower than the pulled one but not under it).
                let earlier: BTreeSet<u32> = order[..*k].iter().copied().collect();
                let up: Vec<u32> = moving
                    .iter()
                    .copied()
                    .filter(|m| {
                        order[*k + 1..].contains(m)
                            && g.above(*m).iter().all(|b| earlier.contains(b))
                    })
                    .collect();
                if up.is_empty() {
                    break bad;
                }
                for &m in &up {
                    before.push((m, pulled));
                    let why =
                        format!("; pulled before box {pulled}, whose pull moved it in the twin");
                    reasons.entry(m).or_default().push_str(&why);
                }
                order = reorder(order, &before, g);
                repaired += 1;
                continue;
            }
            for &b in &add {
                reasons.insert(
                    b,
                    format!(
                        "set aside first: in the twin, pulling box {pulled} moved box(es) {} \
                         (this one, or one it rests on)",
                        list(moving)
                    ),
                );
            }
            set.extend(add);
            order = reorder(
                top_down(wall, set.iter().copied().chain(targets.iter().copied())),
                &before,
                g,
            );
            repaired += 1;
        }
    } else {
        None
    };
    Repaired {
        order,
        reasons,
        added: set.len() - graph_g_set,
        rounds: repaired,
        bad,
        failed,
        of,
        left_out,
        standing_note,
        as_seen_failed,
    }
}

/// `order` with each `(m, a)` of `before` applied: m moved to just before a, when m comes after
/// a and every box resting on m is pulled before a (else left where it is).
fn reorder(mut order: Vec<u32>, before: &[(u32, u32)], g: &SupportGraph) -> Vec<u32> {
    for &(m, a) in before {
        let (Some(i), Some(j)) = (
            order.iter().position(|&b| b == m),
            order.iter().position(|&b| b == a),
        ) else {
            continue;
        };
        if i > j && g.above(m).iter().all(|b| order[..j].contains(b)) {
            order.remove(i);
            order.insert(j, m);
        }
    }
    order
}

#[cfg(test)]
mod tests {
    use super::*;
    use stackpick_schemas::{BoxSpec, SCENE_FORMAT_V1, Scene, Shelf};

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

    /// A 2 × 2 m shelf holding `boxes`, targets `targets`.
    fn scene(id: &str, boxes: Vec<BoxSpec>, targets: Vec<u32>) -> Scene {
        Scene {
            format: SCENE_FORMAT_V1.to_owned(),
            id: id.to_owned(),
            case: 0,
            shelf: Shelf {
                width: 2.0,
                height: 2.0,
                depth: 0.6,
                side_walls: false,
            },
            friction: 0.5,
            boxes,
            targets,
            envelope: None,
        }
    }

    /// Pillar 0 carries box 1 (high); box 2 stands on the floor beside it, box 3 on box 2.
    fn graph() -> SupportGraph {
        let boxes = vec![
            b(0, 0.0, 0.0, 0.3, 0.6),
            b(1, 0.0, 0.6, 0.3, 0.3),
            b(2, 0.5, 0.0, 0.3, 0.3),
            b(3, 0.5, 0.3, 0.3, 0.2),
        ];
        SupportGraph::from_scene(&scene("reorder", boxes, vec![]))
    }

    /// Cleared wider: box 2 stands beside target 1 (their faces touch, sharing 30 cm of height)
    /// but lower (its bottom 20 cm below the target's): it would come after the pick and stays;
    /// box 9 (beside the target too, and on box 2) and box 10 (on 9) go. Box 5 is 10 cm away,
    /// box 0 carries the target. Top-down: 10, 4 (graph G's, on the target), 9, 1.
    #[test]
    fn clearing_wider_takes_what_stands_beside_the_plan_and_what_rests_on_it() {
        let boxes = vec![
            b(0, 0.5, 0.0, 0.3, 0.2),
            b(1, 0.5, 0.2, 0.3, 0.4),
            b(2, 0.2, 0.0, 0.3, 0.5),
            b(4, 0.55, 0.6, 0.2, 0.2),
            b(5, 0.9, 0.0, 0.2, 0.5),
            b(9, 0.3, 0.5, 0.2, 0.2),
            b(10, 0.3, 0.7, 0.15, 0.2),
        ];
        let scene = scene("wider", boxes, vec![1]);
        let wall = Wall {
            faces: stackpick_twin::scene::complement_faces(&scene, &[]),
            shelf: scene.shelf,
            friction: scene.friction,
            noise_m: 0.0,
        };
        let g = SupportGraph::from_scene(&scene);
        let (order, added) = cleared_wider(&scene, &wall, &[1], &g, &[4, 1], 0.005).unwrap();
        assert_eq!(order, vec![10, 4, 9, 1]);
        assert_eq!(added, vec![(9, 2), (10, 2)]);
        // Nothing beside: nothing to clear.
        assert!(cleared_wider(&scene, &wall, &[5], &g, &[5], 0.005).is_none());
    }

    #[test]
    fn the_fallback_passes_when_at_most_its_share_of_rehearsals_fail() {
        let r = |failed, of| Rehearsals {
            failed,
            of,
            left_out: 0,
            standing_note: String::new(),
            first_bad: (failed > 0).then(|| (0, vec![1])),
            as_seen_failed: false,
        };
        // Half of nine is 4.5: four failures pass, five do not.
        assert!(r(4, 9).pass(0.5, 1) && !r(5, 9).pass(0.5, 1));
        // Decided early: none of five failed (the other four could not change it) passes; four
        // of five failed does not (the rest were not drawn: walls that did not stand).
        assert!(r(0, 5).pass(0.5, 1) && !r(4, 5).pass(0.5, 1));
        // Share 0: every rehearsal must pass; share 1: any plan passes.
        assert!(r(0, 9).pass(0.0, 1) && !r(1, 9).pass(0.0, 1) && r(9, 9).pass(1.0, 1));
        // Too few walls stood to judge: fewer rehearsals than needed fail the plan, and none at
        // all never passes.
        assert!(!r(0, 2).pass(0.5, 3) && r(0, 3).pass(0.5, 3) && !r(0, 0).pass(1.0, 0));
        // The rehearsal with the sides as seen must pass, whatever the share.
        let as_seen = Rehearsals {
            as_seen_failed: true,
            ..r(0, 9)
        };
        assert!(!as_seen.pass(1.0, 1));
        // Seen exactly there is one rehearsal: it must pass below share 1.
        assert!(!r(1, 1).pass(0.75, 1) && r(0, 1).pass(0.75, 1));
    }

    #[test]
    fn a_box_moves_before_the_pull_that_moved_it_only_once_nothing_rests_on_it() {
        let g = graph();
        // Box 2 carries nothing still on the wall once 3 is gone: it may go before 1.
        assert_eq!(reorder(vec![3, 1, 2, 0], &[(2, 1)], &g), vec![3, 2, 1, 0]);
        // Box 3 still rests on 2 when 1 is pulled: 2 stays where it is.
        assert_eq!(reorder(vec![1, 3, 2], &[(2, 1)], &g), vec![1, 3, 2]);
        // Already before it, or not in the plan: nothing changes.
        assert_eq!(reorder(vec![2, 1], &[(2, 1)], &g), vec![2, 1]);
        assert_eq!(reorder(vec![1, 0], &[(2, 1)], &g), vec![1, 0]);
    }
}
