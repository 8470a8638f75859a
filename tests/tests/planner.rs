//! The planners on hand-built walls whose answers follow from geometry, every plan executed in
//! the physics world of the true wall, and on generated walls (invariants).

use std::sync::Arc;

use stackpick_classify::StabilityAssessor;
use stackpick_classify::ensemble::{Ensemble, Policy};
use stackpick_classify::statics::StaticsAssessor;
use stackpick_classify::twin::TwinAssessor;
use stackpick_plan::{
    GraphG, Min, MinConfig, Paper, PlanError, Planner, Wall, forced_set_asides, support_graph,
};
use stackpick_schemas::{FaceRect, Plan, Scene, Shelf, StepKind};
use stackpick_tests::handmade_scene;
use stackpick_twin::perceive::perturb_faces;
use stackpick_twin::{
    PhysicsConfig, SupportGraph, complement_faces, execute_removals, generate_scene,
};

fn physics() -> Arc<dyn StabilityAssessor> {
    Arc::new(Ensemble::new(
        vec![
            Box::new(StaticsAssessor::default()),
            Box::new(TwinAssessor::default()),
        ],
        Policy::Unanimous,
    ))
}

fn wall(s: &Scene) -> Wall {
    Wall {
        faces: complement_faces(s, &[]),
        shelf: s.shelf,
        friction: s.friction,
        noise_m: 0.0,
    }
}

fn min() -> Min {
    min_with(MinConfig::default())
}

/// min with the ensemble of the physics assessors and `cfg`.
fn min_with(cfg: MinConfig) -> Min {
    Min {
        assessor: physics(),
        cfg,
    }
}

fn set_asides(p: &Plan) -> Vec<u32> {
    p.steps
        .iter()
        .filter(|s| s.kind == StepKind::SetAside)
        .map(|s| s.box_id)
        .collect()
}

fn picks(p: &Plan) -> Vec<u32> {
    p.steps
        .iter()
        .filter(|s| s.kind == StepKind::Pick)
        .map(|s| s.box_id)
        .collect()
}

fn collapses(s: &Scene, p: &Plan) -> Option<usize> {
    let order: Vec<u32> = p.steps.iter().map(|s| s.box_id).collect();
    execute_removals(s, &order, &PhysicsConfig::execution()).collapsed_at
}

fn sorted(mut v: Vec<u32>) -> Vec<u32> {
    v.sort_unstable();
    v
}

#[test]
fn a_bridged_target_is_picked_directly_by_min_but_not_by_graph_g() {
    // pyramid-middle: boxes 3 and 4 bridge target 1 with their centres over boxes 0 and 2;
    // box 5 rests on 3 and 4.
    let s = handmade_scene("pyramid-middle");
    let w = wall(&s);
    let g = GraphG.plan(&w, &s.targets).unwrap();
    assert_eq!(sorted(set_asides(&g)), vec![3, 4, 5]);
    assert_eq!(set_asides(&g)[0], 5, "top-down: box 5 first");
    assert_eq!(picks(&g), vec![1]);
    let m = min().plan(&w, &s.targets).unwrap();
    assert!(set_asides(&m).is_empty(), "{m:?}");
    assert_eq!(picks(&m), vec![1]);
    assert!(!m.fallback && !m.refused);
    let p = Paper {
        assessor: physics(),
    }
    .plan(&w, &s.targets)
    .unwrap();
    assert!(set_asides(&p).is_empty());
    for plan in [&g, &m, &p] {
        assert_eq!(collapses(&s, plan), None, "{}", plan.planner);
        assert!(plan.steps.iter().all(|st| !st.reason.is_empty()));
    }
}

#[test]
fn min_sets_aside_only_what_must_go_and_in_a_safe_order() {
    // pyramid-corner: removing box 0 tips box 3 (its centre 15 cm beyond box 1); box 5 rests
    // on 3 and 4 with its centre left of box 4, so it must go first.
    let s = handmade_scene("pyramid-corner");
    let w = wall(&s);
    let m = min().plan(&w, &s.targets).unwrap();
    assert_eq!(set_asides(&m), vec![5, 3], "{m:#?}");
    assert_eq!(picks(&m), vec![0]);
    assert_eq!(collapses(&s, &m), None);
    // Picking directly collapses the wall in physics: the plan is not trivially safe.
    let direct = Plan {
        steps: vec![m.steps[2].clone()],
        ..m.clone()
    };
    assert!(collapses(&s, &direct).is_some());
    // Each set-aside says why it is needed.
    for st in &m.steps[..2] {
        assert!(st.reason.contains("without it"), "{}", st.reason);
    }
}

#[test]
fn targets_of_one_order_are_planned_jointly() {
    // A tower 0–1–2–3: picking 1 and 2 sets aside 3 once, then picks 2 and 1.
    let mut s = handmade_scene("tower-second");
    s.targets = vec![1, 2];
    let w = wall(&s);
    for plan in [
        GraphG.plan(&w, &s.targets).unwrap(),
        min().plan(&w, &s.targets).unwrap(),
    ] {
        assert_eq!(set_asides(&plan), vec![3], "{}", plan.planner);
        assert_eq!(picks(&plan), vec![2, 1], "{}", plan.planner);
        assert_eq!(collapses(&s, &plan), None);
    }
}

#[test]
fn min_refuses_what_no_order_of_pulls_can_do_safely() {
    // The target is the counterweight of a plank that sticks out 0.5 m: whatever is pulled
    // first, the plank tips. Graph G picks it directly (nothing rests on it) and the wall
    // collapses; min refuses the order.
    let s = handmade_scene("cantilever-counterweight-removed");
    let w = wall(&s);
    let g = GraphG.plan(&w, &s.targets).unwrap();
    assert!(set_asides(&g).is_empty());
    assert!(collapses(&s, &g).is_some(), "graph G's pick collapses");
    let m = min().plan(&w, &s.targets).unwrap();
    assert!(m.refused, "{m:#?}");
    assert!(m.steps.is_empty());
    assert!(m.explanation.contains("refused"));
}

#[test]
fn bad_orders_are_refused_with_a_reason() {
    let s = handmade_scene("tower-second");
    let w = wall(&s);
    for p in [&GraphG as &dyn Planner, &min()] {
        assert!(matches!(p.plan(&w, &[]), Err(PlanError::NoTargets)));
        let e = p.plan(&w, &[99]).unwrap_err();
        assert!(matches!(e, PlanError::UnknownTarget(99, _)));
        assert!(e.to_string().contains("99") && e.to_string().contains("known ids"));
        assert!(matches!(
            p.plan(&w, &[1, 1]),
            Err(PlanError::DuplicateTarget(1))
        ));
    }
}

#[test]
fn on_generated_walls_min_is_valid_never_worse_than_graph_g_and_above_the_bound() {
    let cfg = PhysicsConfig::default();
    let m = min();
    let mut fewer = 0;
    for i in 0..16 {
        let mut s = generate_scene(41, i, &[1, 2, 3, 4], &cfg);
        s.targets.truncate(2);
        let w = wall(&s);
        let g = GraphG.plan(&w, &s.targets).unwrap();
        let p = m.plan(&w, &s.targets).unwrap();
        let forced = forced_set_asides(&SupportGraph::from_scene(&s), &s.targets);
        // Every target picked once, every box at most once.
        assert_eq!(sorted(picks(&g)), s.targets);
        let mut all: Vec<u32> = p.steps.iter().map(|st| st.box_id).collect();
        let n = all.len();
        all.sort_unstable();
        all.dedup();
        assert_eq!(all.len(), n, "{}: a box twice in {p:?}", s.id);
        if p.refused {
            continue;
        }
        assert_eq!(sorted(picks(&p)), s.targets);
        let (ng, nm) = (set_asides(&g).len(), set_asides(&p).len());
        if !p.fallback {
            assert!(nm <= ng, "{}: min {nm} > graph-g {ng}", s.id);
        }
        assert!(
            forced.iter().all(|b| set_asides(&p).contains(b)),
            "{}: a box left resting only on removed boxes",
            s.id
        );
        fewer += usize::from(nm < ng);
        // A box is never pulled out from under one still resting on it only.
        let gr = support_graph(&w);
        let mut gone = std::collections::BTreeSet::new();
        for st in &p.steps {
            gone.insert(st.box_id);
            for c in gr.carried_by(stackpick_twin::Support::Box(st.box_id)) {
                if !gone.contains(&c) {
                    assert!(
                        gr.supports_of(c).iter().any(|(sup, _)| match sup {
                            stackpick_twin::Support::Floor => true,
                            stackpick_twin::Support::Box(b) => !gone.contains(b),
                        }),
                        "{}: box {c} left with no support",
                        s.id
                    );
                }
            }
        }
    }
    assert!(fewer > 0, "min saved nothing on 16 walls");
}

#[test]
fn planning_is_deterministic_and_works_on_noisy_faces() {
    let s = generate_scene(43, 2, &[1, 2, 3, 4], &PhysicsConfig::default());
    let mut w = wall(&s);
    w.faces = perturb_faces(&w.faces, 0.01, 7);
    w.noise_m = 0.01;
    let a = min().plan(&w, &s.targets).unwrap();
    let b = min().plan(&w, &s.targets).unwrap();
    assert_eq!(a, b);
    assert!(a.assessments >= 1);
}

/// The planner sees a wall whose model cannot hold one box (its centre of gravity 5 cm past its
/// support's edge) although the camera saw the wall standing. A target far from it is picked
/// directly: nothing near that box changes, so its fall is the model's error. Removing the box
/// under it, the box counts, and it must be set aside first.
#[test]
fn the_wall_seen_standing_makes_a_box_the_model_cannot_hold_matter_only_near_the_removal() {
    let f = |id, x, y, w, h| FaceRect { id, x, y, w, h };
    let wall = Wall {
        faces: vec![
            f(0, 0.10, 0.0, 0.30, 0.30),
            f(1, 0.30, 0.30, 0.30, 0.20), // centre 0.45, support ends at 0.40
            f(2, 1.40, 0.0, 0.30, 0.30),
        ],
        shelf: Shelf {
            width: 2.0,
            height: 1.5,
            depth: 0.6,
            side_walls: true,
        },
        friction: 0.5,
        noise_m: 0.0,
    };
    let far = min().plan(&wall, &[2]).unwrap();
    assert!(!far.refused && !far.fallback, "{}", far.explanation);
    assert!(set_asides(&far).is_empty(), "{far:?}");
    assert_eq!(picks(&far), vec![2]);
    let under = min().plan(&wall, &[0]).unwrap();
    assert!(!under.refused, "{}", under.explanation);
    assert_eq!(set_asides(&under), vec![1], "{under:?}");
    assert_eq!(picks(&under), vec![0]);
}

/// A skyline wall (development seed 101, the 88th wall MuJoCo holds still) seen with ±1 cm on
/// every edge, as `stackpick plan --noise 0.01` sees it: no plan the assessors accept, and
/// graph G's plan fails its rehearsal because pulling a box moves boxes the support graph of
/// the wall seen does not put above the target. The fallback's repair sets those aside first;
/// without the repair (and without clearing wider, which takes the order as well) the order is
/// refused. The repaired plan holds in the true wall (rapier, true geometry), which the planner
/// never saw.
#[test]
fn the_fallback_sets_aside_first_what_its_rehearsal_sees_moving() {
    let (s, w) = seen_skyline("skyline-k101-000126.jsonl", 87);
    // The fallback as it was before its rehearsals were counted: all three must pass.
    let strict = MinConfig {
        fallback_variants: 2,
        fallback_accept: 0.0,
        fallback_standing_draws: None,
        ..MinConfig::default()
    };
    let plain = min_with(MinConfig {
        fallback_repairs: 0,
        fallback_wider: false,
        ..strict
    })
    .plan(&w, &s.targets)
    .unwrap();
    assert!(plain.refused, "{}", plain.explanation);
    // Without the repair, clearing wider (what stands beside the plan and what rests on it)
    // takes the order too; it holds in the true wall.
    let wide = min_with(MinConfig {
        fallback_repairs: 0,
        ..strict
    })
    .plan(&w, &s.targets)
    .unwrap();
    assert!(wide.fallback && !wide.refused, "{}", wide.explanation);
    assert!(
        wide.explanation.contains("cleared wider"),
        "{}",
        wide.explanation
    );
    assert_eq!(collapses(&s, &wide), None, "{:?}", wide.steps);
    let strict = MinConfig {
        fallback_wider: false,
        ..strict
    };
    let m = min_with(strict).plan(&w, &s.targets).unwrap();
    assert!(m.fallback && !m.refused, "{}", m.explanation);
    let g = GraphG.plan(&w, &s.targets).unwrap();
    let (ours, theirs) = (set_asides(&m), set_asides(&g));
    assert!(
        theirs.iter().all(|b| ours.contains(b)) && ours.len() > theirs.len(),
        "graph G sets aside {theirs:?}, the repaired fallback {ours:?}"
    );
    assert!(
        m.explanation.contains("rehearsal repair"),
        "{}",
        m.explanation
    );
    assert_eq!(collapses(&s, &m), None, "{:?}", m.steps);
}

/// The wall of a scene file seen with ±1 cm faces, as `plan-bench --seed SEED --noise 0.01`
/// sees structure `index` (its noise seed; `stackpick plan` is seed 0, `index` the line).
fn seen_with_noise(file: &str, seed: u64, index: u64) -> (Scene, Wall) {
    let path = stackpick_tests::scene_file(file);
    let s = stackpick_twin::read_scenes(&path).unwrap().remove(0);
    let w = Wall {
        faces: perturb_faces(
            &complement_faces(&s, &[]),
            0.01,
            stackpick_twin::generate::mix_seed(seed ^ 0x91a7, index),
        ),
        noise_m: 0.01,
        ..wall(&s)
    };
    (s, w)
}

/// A development skyline wall (seed 101) as `stackpick plan --noise 0.01` sees line `index`.
fn seen_skyline(file: &str, index: u64) -> (Scene, Wall) {
    seen_with_noise(file, 0, index)
}

/// The fallback counts its rehearsals over walls the faces could be: a plan that fails on a few
/// of them (perception error, not the wall) is taken where "all must pass" refused the order,
/// and it holds in the true wall (rapier here; MuJoCo held graph G's plan for this wall too,
/// `scripts/mujoco_execute.py`).
#[test]
fn a_fallback_that_holds_on_most_walls_the_faces_could_be_is_taken() {
    let (s, w) = seen_skyline("skyline-k101-000136.jsonl", 96);
    let strict = min_with(MinConfig {
        fallback_variants: 2,
        fallback_accept: 0.0,
        fallback_standing_draws: None,
        ..MinConfig::default()
    })
    .plan(&w, &s.targets)
    .unwrap();
    assert!(strict.refused, "{}", strict.explanation);
    let m = min().plan(&w, &s.targets).unwrap();
    assert!(m.fallback && !m.refused, "{}", m.explanation);
    assert!(
        m.explanation.contains("rehearsed walls the faces could be"),
        "{}",
        m.explanation
    );
    assert_eq!(collapses(&s, &m), None, "{:?}", m.steps);
}

/// ... and one that fails on every one of them is still refused: graph G's plan for this wall
/// collapses in the true wall, in rapier and in MuJoCo.
#[test]
fn a_fallback_that_fails_on_every_wall_the_faces_could_be_is_refused() {
    let (s, w) = seen_skyline("skyline-k101-000018.jsonl", 11);
    let m = min().plan(&w, &s.targets).unwrap();
    assert!(m.refused, "{}", m.explanation);
    // Every wall it was rehearsed on failed, more than the share accepted of all of them.
    let counts: Vec<usize> = m
        .explanation
        .split("fails its rehearsal in the twin on ")
        .nth(1)
        .and_then(|t| t.split(" rehearsed walls").next())
        .map(|t| t.split(" of ").filter_map(|n| n.parse().ok()).collect())
        .unwrap_or_default();
    let cfg = MinConfig::default();
    assert!(
        counts.len() == 2
            && counts[0] == counts[1]
            && counts[0] as f64 > cfg.fallback_accept * (1 + cfg.fallback_variants) as f64,
        "{}",
        m.explanation
    );
    let g = GraphG.plan(&w, &s.targets).unwrap();
    assert!(collapses(&s, &g).is_some(), "{:?}", g.steps);
}

/// The camera saw the wall standing: of the walls the faces could be, those in which a box the
/// plan removes or comes near falls with nothing removed are not walls it could have seen
/// (`fallback_standing_draws`). Here graph G's plan fails on all five walls rehearsed when every
/// wall drawn counts, most of which do not stand; it passes on every one of those that stand,
/// and it holds in the true wall (rapier here; MuJoCo too, `scripts/mujoco_execute.py`).
/// Requiring more standing walls than can be drawn leaves the count's refusal.
#[test]
fn the_fallback_is_also_judged_on_walls_the_faces_could_be_that_stand() {
    let (s, w) = seen_skyline("skyline-k101-000081.jsonl", 53);
    let plan_with = |cfg: MinConfig| min_with(cfg).plan(&w, &s.targets).unwrap();
    let every_wall = plan_with(MinConfig {
        fallback_standing_draws: None,
        ..MinConfig::default()
    });
    assert!(every_wall.refused, "{}", every_wall.explanation);
    let m = min().plan(&w, &s.targets).unwrap();
    assert!(m.fallback && !m.refused, "{}", m.explanation);
    assert!(
        m.explanation.contains("failed on 0 of")
            && m.explanation
                .contains("judged on those that stand with nothing removed where the plan works"),
        "{}",
        m.explanation
    );
    assert_eq!(collapses(&s, &m), None, "{:?}", m.steps);
    let draws = MinConfig::default().fallback_standing_draws.unwrap();
    // Unbounded simulations: drawing every standing wall there is to draw takes more than the
    // default budget, which would refuse first, for want of simulations.
    let too_few = plan_with(MinConfig {
        fallback_min_standing: draws + 2,
        max_simulations: None,
        ..MinConfig::default()
    });
    // The count's refusal, saying what the walls that stand found.
    assert!(
        too_few.refused
            && too_few
                .explanation
                .contains(&format!("every one must pass, at least {}", draws + 2)),
        "{}",
        too_few.explanation
    );
}

/// A development Table-1 wall (seed 2) as `plan-bench --seed 2 --noise 0.01` sees structure
/// `index` (the file keeps the first two targets, as there).
fn seen_table1(file: &str, index: u64) -> (Scene, Wall) {
    seen_with_noise(file, 2, index)
}

/// Box 19 carries box 26 on its left end and box 27 on its right; without 27 their centre of
/// gravity lies left of the edge of 17, the one box under 19, and 19 tips with 26 until 26
/// meets box 23, 1.1 cm to its left. The camera sees 23 and 26 within the noise of each other,
/// so the twin pushes them together and holds 26 up: pulling 27 before 26 passes every
/// rehearsal there, and brings 19, 23 and 26 down in the true wall (rapier here; MuJoCo too,
/// `scripts/mujoco_execute.py`). With the sides as seen the rehearsal sees the gap, and the
/// plan pulls 26 before 27.
#[test]
fn a_plan_that_leans_on_neighbours_pushed_together_within_the_noise_is_not_taken_first() {
    let (s, w) = seen_table1("table1-s2-000048.jsonl", 48);
    let together = min_with(MinConfig {
        sides_as_seen: false,
        ..MinConfig::default()
    })
    .plan(&w, &s.targets)
    .unwrap();
    assert!(!together.refused, "{}", together.explanation);
    let order = |p: &Plan| p.steps.iter().map(|st| st.box_id).collect::<Vec<u32>>();
    let at = |p: &Plan, b: u32| order(p).iter().position(|&x| x == b).unwrap();
    assert!(
        at(&together, 27) < at(&together, 26),
        "{:?}",
        order(&together)
    );
    assert!(collapses(&s, &together).is_some(), "{:?}", order(&together));
    let m = min().plan(&w, &s.targets).unwrap();
    assert!(!m.refused, "{}", m.explanation);
    assert!(
        m.explanation.contains("also with side neighbours as seen"),
        "{}",
        m.explanation
    );
    assert!(at(&m, 26) < at(&m, 27), "{:?}", order(&m));
    assert_eq!(collapses(&s, &m), None, "{:?}", order(&m));
}

/// When no plan holds with the sides as seen, the one that holds with them pushed together is
/// taken, as without the first search: here a direct pick of box 12, which holds in the true
/// wall.
#[test]
fn with_no_plan_that_holds_with_the_sides_as_seen_the_sides_are_taken_as_pushed_together() {
    let (s, w) = seen_table1("table1-s2-000061.jsonl", 61);
    let together = min_with(MinConfig {
        sides_as_seen: false,
        ..MinConfig::default()
    })
    .plan(&w, &s.targets)
    .unwrap();
    let m = min().plan(&w, &s.targets).unwrap();
    assert!(!m.refused, "{}", m.explanation);
    assert_eq!(m.steps, together.steps);
    assert!(
        m.explanation
            .contains("searched first with side neighbours as seen: min: refused"),
        "{}",
        m.explanation
    );
    assert_eq!(collapses(&s, &m), None, "{:?}", m.steps);
}

/// Table-1 development seed 5, structure 9, as `plan-bench --seed 5 --noise 0.01` sees it: the
/// search's plan sets aside box 12 alone before picking target 4 — the assessors accept every
/// wall on the way and its rehearsal on the wall as seen passes — and pulling 12 brings down box
/// 18 in the true wall. Required to pass on the walls the faces could be too
/// (`search_on_variants`), that plan fails there, and the plan found instead holds in the true
/// wall.
#[test]
fn a_search_plan_can_be_required_to_pass_on_the_walls_the_faces_could_be() {
    let (s, w) = seen_with_noise("table1-s5-000009.jsonl", 5, 9);
    let plain = min().plan(&w, &s.targets).unwrap();
    assert!(!plain.fallback && !plain.refused, "{}", plain.explanation);
    assert!(collapses(&s, &plain).is_some(), "{:?}", plain.steps);
    let careful = min_with(MinConfig {
        search_on_variants: true,
        ..MinConfig::default()
    })
    .plan(&w, &s.targets)
    .unwrap();
    assert!(
        !careful.refused
            && careful
                .explanation
                .contains("passing on the walls the faces could be too"),
        "{}",
        careful.explanation
    );
    assert!(
        !plain
            .explanation
            .contains("passing on the walls the faces could be")
    );
    assert_eq!(collapses(&s, &careful), None, "{:?}", careful.steps);
    assert_ne!(set_asides(&careful), set_asides(&plain));
}

#[test]
fn a_box_resting_on_a_pulled_box_is_set_aside_when_the_pull_could_drag_it() {
    // pyramid-middle: box 4 (x 0.612–1.012) rests on target 1 over [0.612, 0.704] and on box
    // 2 over [0.708, 1.012]; box 3 (0.15–0.55) on box 0 over [0.15, 0.5] and on 1 over
    // [0.504, 0.55]. A rigid box on spring-like contacts presses linearly along them, its
    // resultant through the centre of mass; with the centre of mass 6 cm (15 % of 40 cm)
    // towards box 1 the pressure's integral over the contact on 1 is, by hand:
    // box 4: contacts' middle m = 0.8130, second moment I = 0.005288 m³, slope k = (0.752 −
    // m) · 0.396 / I = −4.57 /m, share 0.092 · (1 + k (0.658 − m)) / 0.396 = 0.397;
    // box 3: m = 0.3485, I = 0.005240, k = 4.65, share 0.046 · (1 + k (0.527 − m)) / 0.396
    // = 0.213.
    let s = handmade_scene("pyramid-middle");
    let w = wall(&s);
    let g = support_graph(&w);
    let none = std::collections::BTreeSet::new();
    let share4 = stackpick_plan::worst_share_on(&g, &w, 4, 1, &none);
    let share3 = stackpick_plan::worst_share_on(&g, &w, 3, 1, &none);
    assert!((share4 - 0.397).abs() < 0.005, "{share4}");
    assert!((share3 - 0.213).abs() < 0.005, "{share3}");
    // Not resting on it: nothing; resting on nothing else: all of it.
    assert_eq!(stackpick_plan::worst_share_on(&g, &w, 5, 1, &none), 0.0);
    let gone: std::collections::BTreeSet<u32> = [2].into();
    assert_eq!(stackpick_plan::worst_share_on(&g, &w, 4, 1, &gone), 1.0);

    // Without the rule min picks box 1 directly (the wall without it stands); with a share of
    // 0.3, box 4 goes first — and box 5, which would tip off box 3 without it — while box 3,
    // at 0.21, stays; with 0.1 (`DRAG_SHARE`) box 3 goes too.
    let direct = min().plan(&w, &s.targets).unwrap();
    assert!(set_asides(&direct).is_empty(), "{direct:?}");
    let with = |share: f64| {
        min_with(MinConfig {
            drag_share: Some(share),
            ..MinConfig::default()
        })
        .plan(&w, &s.targets)
        .unwrap()
    };
    let m3 = with(0.3);
    assert_eq!(set_asides(&m3), vec![5, 4], "{m3:#?}");
    assert!(m3.steps[1].reason.contains("drag box 4"), "{m3:#?}");
    let m1 = with(stackpick_plan::DRAG_SHARE);
    assert_eq!(sorted(set_asides(&m1)), vec![3, 4, 5], "{m1:#?}");
    for m in [&m3, &m1] {
        assert_eq!(picks(m), vec![1]);
        assert_eq!(collapses(&s, m), None);
    }
    // Why, in the physics of a pull (the robot lifts the box 5 mm, which presses it into what
    // rests on it, then pulls it out at 0.4 m/s): box 1 with the rack's most grip (0.7), the
    // others the least (0.35), box 4's centre of mass 6 cm towards box 1 — pulling box 1
    // drags box 4; with 5 and 4 set aside first it drags box 3 (0.21 of its weight on box 1
    // as it stands, more once lifted); with 3 gone too, nothing moves.
    let truth: std::collections::HashMap<u32, stackpick_twin::BoxTruth> = s
        .boxes
        .iter()
        .map(|b| {
            let t = stackpick_twin::BoxTruth {
                mass_kg: 150.0 * b.w * b.h * b.d,
                com_offset_m: [if b.id == 4 { -0.06 } else { 0.0 }, 0.0, 0.0],
                friction: if b.id == 1 { 0.7 } else { 0.35 },
            };
            (b.id, t)
        })
        .collect();
    let pull = Some(stackpick_twin::Pull::picking(0.4));
    let run = |p: &Plan| {
        let order: Vec<u32> = p.steps.iter().map(|s| s.box_id).collect();
        stackpick_twin::execute_removals_in(&s, &order, &PhysicsConfig::execution(), &truth, pull)
    };
    let dragged = run(&direct);
    assert_eq!(dragged.collapsed_at, Some(0), "{dragged:?}");
    assert!(dragged.steps[0].moved.contains(&4), "{dragged:?}");
    let dragged = run(&m3);
    assert_eq!(dragged.collapsed_at, Some(2), "{dragged:?}");
    assert_eq!(dragged.steps[2].moved, vec![3], "{dragged:?}");
    let held = run(&m1);
    assert_eq!(held.collapsed_at, None, "{held:?}");
}

#[test]
fn a_plan_whose_rehearsals_run_out_of_simulations_is_refused_saying_so() {
    // pyramid-middle seen exactly: min picks box 1 directly once one rehearsal of that plan in
    // the twin passes (no variants without noise, no second search), so one simulation is
    // enough and none is not: then no plan is taken unrehearsed — graph G's fallback cannot
    // be rehearsed either — and the order is refused, naming the budget.
    let s = handmade_scene("pyramid-middle");
    let w = wall(&s);
    let with = |max_simulations| {
        min_with(MinConfig {
            max_simulations,
            ..MinConfig::default()
        })
        .plan(&w, &s.targets)
        .unwrap()
    };
    let free = with(None);
    assert!(!free.refused && set_asides(&free).is_empty(), "{free:#?}");
    let one = with(Some(1));
    assert_eq!(one.steps, free.steps, "{one:#?}");
    let none = with(Some(0));
    assert!(none.refused && none.steps.is_empty(), "{none:#?}");
    assert!(
        none.explanation
            .contains("used up their budget of 0 simulations"),
        "{}",
        none.explanation
    );
    assert_eq!(
        MinConfig::default().max_simulations,
        Some(stackpick_plan::MAX_SIMULATIONS)
    );
}
