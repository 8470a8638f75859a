//! Hand-built scenes whose answer follows from geometry, labelled by the rapier twin.

use stackpick_tests::{handmade, handmade_scene};
use stackpick_twin::support::{Contact, Support};
use stackpick_twin::{PhysicsConfig, SupportGraph, label_scene};

#[test]
fn every_handmade_scene_gets_the_answer_geometry_gives() {
    let plain = PhysicsConfig::default();
    // With rapier's own contacts at corners (no corner filter) the answers are geometry's too:
    // no hand-built wall stands or falls by a corner.
    let rapier = PhysicsConfig {
        drop_corner_contacts: false,
        ..plain
    };
    assert!(plain.drop_corner_contacts);
    let all = handmade();
    assert!(all.len() >= 12);
    for (h, cfg) in all.iter().flat_map(|h| [(h, plain), (h, rapier)]) {
        let l = label_scene(&h.scene, &cfg);
        assert!(
            l.base_stable,
            "{}: moved before removal: {:?}",
            h.scene.id, l.moved_in_settle
        );
        assert_eq!(
            l.stable, h.expect_stable,
            "{}: expected stable = {} ({}), got {:?}",
            h.scene.id, h.expect_stable, h.why, l
        );
        if l.stable {
            assert!(l.moved.is_empty());
            assert!(l.max_displacement_m <= cfg.displacement_threshold_m);
        } else {
            assert!(!l.moved.is_empty());
            // A real collapse, far beyond the threshold, not a borderline wobble.
            assert!(
                l.max_displacement_m > 5.0 * cfg.displacement_threshold_m
                    || l.max_rotation_deg > 5.0 * cfg.rotation_threshold_deg,
                "{}: {:?}",
                h.scene.id,
                l
            );
        }
    }
}

#[test]
fn the_boxes_that_fall_are_the_ones_geometry_names() {
    let cfg = PhysicsConfig::default();
    let moved = |id: &str| label_scene(&handmade_scene(id), &cfg).moved;
    // Box 3 loses its support; box 5 rests on it.
    assert_eq!(moved("pyramid-corner"), vec![3, 5]);
    assert_eq!(moved("bridge-pillar"), vec![2]);
    assert_eq!(moved("overhang-outside"), vec![2]);
    assert_eq!(moved("only-support"), vec![1]);
    assert_eq!(moved("tower-second"), vec![2, 3]);
    // Without the counterweight the plank tips; the counterweight itself is gone.
    assert_eq!(moved("cantilever-counterweight-removed"), vec![2]);
}

#[test]
fn support_graph_of_the_pyramid() {
    let g = SupportGraph::from_scene(&handmade_scene("pyramid-middle"));
    let sup = g.supports_of(3);
    assert_eq!(sup.len(), 2);
    assert_eq!(sup[0].0, Support::Box(0));
    let Contact { x0, x1 } = sup[0].1;
    assert!(
        (x0 - 0.15).abs() < 1e-9 && (x1 - 0.5).abs() < 1e-9,
        "{sup:?}"
    );
    assert_eq!(sup[1].0, Support::Box(1));
    assert!((sup[1].1.x0 - 0.504).abs() < 1e-9 && (sup[1].1.x1 - 0.55).abs() < 1e-9);
    assert_eq!(g.carried_by(Support::Floor), vec![0, 1, 2]);
    assert_eq!(g.carried_by(Support::Box(1)), vec![3, 4]);
    assert_eq!(g.above(1), vec![3, 4, 5]);
    assert_eq!(g.above(0), vec![3, 5]);
    assert_eq!(g.above(5), Vec::<u32>::new());
    assert_eq!(g.support_count(5), 2);
    assert!(g.unsupported().is_empty());
    // The cantilever: the counterweight rests on the plank, the plank on box 0.
    let g = SupportGraph::from_scene(&handmade_scene("cantilever-held"));
    assert_eq!(g.above(0), vec![2, 3]);
    assert_eq!(g.supports_of(3)[0].0, Support::Box(2));
}

#[test]
fn labels_are_bit_identical_run_to_run_and_across_thread_counts() {
    let cfg = PhysicsConfig::default();
    let scenes: Vec<_> = handmade().into_iter().map(|h| h.scene).collect();
    let key = |l: &stackpick_schemas::Label| {
        (
            l.stable,
            l.max_displacement_m.to_bits(),
            l.max_rotation_deg.to_bits(),
            l.moved.clone(),
        )
    };
    let first: Vec<_> = scenes.iter().map(|s| key(&label_scene(s, &cfg))).collect();
    let second: Vec<_> = scenes.iter().map(|s| key(&label_scene(s, &cfg))).collect();
    assert_eq!(first, second);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let parallel: Vec<_> = pool.install(|| {
        use rayon::prelude::*;
        scenes
            .par_iter()
            .map(|s| key(&label_scene(s, &cfg)))
            .collect()
    });
    assert_eq!(first, parallel);
}

/// The geometric support graph names the same "rests on" pairs as the load-bearing contacts of
/// the settled rapier world, on hand-built and on generated walls.
#[test]
fn support_graph_matches_the_settled_contacts() {
    use std::collections::BTreeSet;
    let cfg = PhysicsConfig::default();
    let mut scenes: Vec<_> = handmade().into_iter().map(|h| h.scene).collect();
    scenes.extend((0..40).map(|i| stackpick_twin::generate_scene(31, i, &[1, 2, 3, 4], &cfg)));
    let mut pairs = 0;
    for s in &scenes {
        let g = SupportGraph::from_scene(s);
        let geometric: BTreeSet<(Support, Support)> = s
            .boxes
            .iter()
            .flat_map(|b| {
                g.supports_of(b.id)
                    .into_iter()
                    .map(move |(sup, _)| (Support::Box(b.id), sup))
            })
            .collect();
        let mut twin = stackpick_twin::Twin::new(s, &cfg);
        twin.simulate(cfg.settle_s);
        // A millinewton-second per step: far below any box's weight (≥ 0.5 kg × 9.81 / 60).
        // Side neighbours pushed together (0 mm) meet the box beside the one they rest on
        // along a corner edge: a contact of zero width, which physics may load a little and
        // geometry does not count. Such corner contacts are left out.
        let overlap = |a: u32, b: u32| {
            let (p, q) = (&s.boxes[a as usize], &s.boxes[b as usize]);
            (p.x + p.w).min(q.x + q.w) - p.x.max(q.x)
        };
        let physical: BTreeSet<(Support, Support)> = twin
            .resting_contacts(1e-3)
            .into_iter()
            .filter(|(u, l, _)| match (u, l) {
                (Support::Box(a), Support::Box(b)) => overlap(*a, *b) > 1e-6,
                _ => true,
            })
            .map(|(u, l, _)| (u, l))
            .collect();
        assert_eq!(geometric, physical, "{}", s.id);
        pairs += geometric.len();
    }
    assert!(pairs > 400, "{pairs}");
}

/// The labeller of datasets stops a run once a box has moved 3 × / turned 5 × the thresholds;
/// the answer must be the whole run's, on hand-built walls, Table-1 walls and skyline walls
/// (which often fall while settling). (Which boxes it names may differ: those beyond the
/// thresholds when it stopped, in a wall still falling.) The walls are of seeds not used to choose the factors (31 and 101 were).
#[test]
fn stopping_once_decided_gives_the_whole_runs_answers() {
    let early = PhysicsConfig::labelling();
    let whole = PhysicsConfig {
        stop_when_decided: false,
        ..early
    };
    assert!(early.stop_when_decided && early.refine_unsettled);
    let mut scenes: Vec<_> = handmade().into_iter().map(|h| h.scene).collect();
    scenes.extend(
        (0..24).map(|i| {
            stackpick_twin::generate_scene(57, i, &[1, 2, 3, 4], &PhysicsConfig::default())
        }),
    );
    scenes.extend((0..40).map(|i| stackpick_twin::generate_skyline(57, i)));
    // A wall whose 5 × 8 cm box 31 rocks on its edge to 10.9° while settling, its centre
    // 6.6 mm away, and comes back: a turn alone must not decide it.
    let rocks = stackpick_twin::generate_skyline(204, 16);
    assert!(label_scene(&rocks, &whole).base_stable);
    scenes.push(rocks);
    let (mut unstable, mut fell) = (0, 0);
    for s in &scenes {
        let a = label_scene(s, &whole);
        let b = label_scene(s, &early);
        assert_eq!(
            (a.stable, a.base_stable),
            (b.stable, b.base_stable),
            "{}: whole run {a:?}, stopped once decided {b:?}",
            s.id
        );
        // An unstable answer names what moved (at the moment it was decided).
        assert!(
            b.stable || !b.moved.is_empty() || !b.moved_in_settle.is_empty(),
            "{}: {b:?}",
            s.id
        );
        if a.stable {
            // Nothing decided early: the same run, bit for bit.
            assert_eq!(a, b, "{}", s.id);
        }
        unstable += usize::from(!a.stable);
        fell += usize::from(!a.base_stable);
    }
    // The check covers both ways a label is decided early.
    assert!(
        unstable >= 20 && fell >= 3,
        "{unstable} unstable, {fell} fell while settling"
    );
}

/// What decides a label early: 3 cm alone, or 10° with the centre past 1 cm (a box that
/// turned in place is rocking on an edge and may come back; one that falls takes its centre
/// with it).
#[test]
fn a_turn_decides_a_label_only_with_the_centre_gone_a_centimetre() {
    let cfg = PhysicsConfig::labelling();
    assert!(cfg.decides(0.031, 0.0));
    assert!(!cfg.decides(0.029, 9.9));
    assert!(!cfg.decides(0.0066, 10.9));
    assert!(cfg.decides(0.011, 10.1));
    assert!(!cfg.decides(0.011, 9.9));
}

/// A run that is decided stops at once: pulling the only support from under a box decides it
/// within a fraction of the 2 s; a wall that stands runs to the end.
#[test]
fn a_decided_run_stops_early_and_a_standing_wall_runs_to_the_end() {
    let cfg = PhysicsConfig::labelling();
    let steps = |id: &str| {
        let s = handmade_scene(id);
        let mut twin = stackpick_twin::Twin::new(&s, &cfg);
        let settled = twin.poses();
        twin.remove(&s.targets);
        let decided = twin.simulate_until_decided(cfg.simulate_s, &settled);
        (decided, twin.steps_done())
    };
    let full = (cfg.simulate_s / cfg.dt).round() as usize;
    let (decided, n) = steps("only-support");
    // Free fall of 3 cm takes 0.08 s (5 steps); allow for the box tipping rather than falling.
    assert!(
        decided && n <= full / 4,
        "decided {decided} after {n} of {full} steps"
    );
    let (decided, n) = steps("pyramid-middle");
    assert!(
        !decided && n == full,
        "decided {decided} after {n} of {full} steps"
    );
}

/// The labeller makes a label again with the finer solver only when the wall rocked while
/// settling (a box beyond the thresholds, none beyond 3 × / 5 × them): hand-built walls that
/// stand get the label the labeller's solver gives, bit for bit and unrefined; of the skyline
/// walls of seed 57 (not used to choose anything) those that fell while settling keep their
/// label, those that rocked get the finer solver's, whole.
#[test]
fn only_a_wall_that_moves_while_settling_is_labelled_again_with_the_finer_solver() {
    let refine = PhysicsConfig::labelling();
    let once = PhysicsConfig {
        refine_unsettled: false,
        ..refine
    };
    let finer = refine.finer();
    assert_eq!(
        (
            finer.solver_iterations,
            finer.contact_hz,
            finer.refine_unsettled
        ),
        (2 * refine.solver_iterations, 2.0 * refine.contact_hz, false)
    );
    for h in handmade() {
        let (a, b) = (label_scene(&h.scene, &refine), label_scene(&h.scene, &once));
        assert!(!a.refined, "{}", h.scene.id);
        assert_eq!(a, b, "{}", h.scene.id);
    }
    let mut refined = 0;
    for i in 0..40 {
        let s = stackpick_twin::generate_skyline(57, i);
        let (a, b) = (label_scene(&s, &refine), label_scene(&s, &once));
        // Fell: decided while settling (a box 3 × / 5 × the thresholds from its spawn; the
        // label then names no box and gives that motion). Rocked: moved beyond the
        // thresholds while settling without falling.
        let fell = b.moved.is_empty()
            && (b.max_displacement_m >= 3.0 * refine.displacement_threshold_m
                || b.max_rotation_deg >= 5.0 * refine.rotation_threshold_deg);
        let rocked = !b.base_stable && !fell;
        assert_eq!(a.refined, rocked, "{}: {b:?}", s.id);
        if !a.refined {
            assert_eq!(a, b, "{}", s.id);
        } else {
            refined += 1;
            // Made again from the spawn with the finer solver: what that gives, whole.
            let f = label_scene(&s, &finer);
            assert_eq!(
                a,
                stackpick_schemas::Label { refined: true, ..f },
                "{}",
                s.id
            );
        }
    }
    assert!(
        refined >= 1,
        "{refined} skyline walls rocked while settling"
    );
}
