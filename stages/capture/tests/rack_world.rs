//! The simulated rack as a world that differs from the twin: hidden truth per box, and boxes
//! pulled out towards the aisle instead of vanishing. Expected values from statics and
//! geometry, not from the engine's last output.

use stackpick_capture::{CameraConfig, RackSettings, SimRack, Variation, draw_truth};
use stackpick_schemas::{BoxSpec, Scene, Shelf};
use stackpick_twin::physics::BoxTruth;
use stackpick_twin::{PhysicsConfig, Twin, generate_scene};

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

fn scene(boxes: Vec<BoxSpec>) -> Scene {
    Scene {
        format: stackpick_schemas::SCENE_FORMAT_V1.into(),
        id: "hand".into(),
        case: 0,
        shelf: Shelf {
            width: 2.6,
            height: 2.2,
            depth: 0.6,
            side_walls: true,
        },
        friction: 0.5,
        boxes,
        targets: vec![],
        envelope: None,
    }
}

fn rack(s: &Scene, pull_m_s: f64) -> SimRack {
    let settings = RackSettings {
        variation: Variation::None,
        pull_m_s,
    };
    SimRack::with_settings(s, CameraConfig::default(), 5, settings)
}

/// A lone box pulled at 0.4 m/s leaves the shelf and nothing else moves; a box resting on
/// the pulled one is dragged out with it by friction (μ g ≈ 4.9 m/s² brings it to the pull's
/// speed within 0.1 s) and leaves the shelf towards the aisle, where one that vanished from
/// under it drops straight down and stays on the shelf.
#[test]
fn a_pulled_box_drags_what_rests_on_it_out_towards_the_aisle() {
    let s = scene(vec![
        b(0, 0.2, 0.0, 0.4, 0.3),
        b(1, 0.2, 0.3, 0.4, 0.3),
        b(2, 1.2, 0.0, 0.4, 0.3),
    ]);
    let mut pulled = rack(&s, 0.4);
    let lone = pulled.remove(2).unwrap();
    assert!(lone.moved.is_empty() && lone.fallen.is_empty(), "{lone:?}");
    assert_eq!(pulled.box_ids(), vec![0, 1]);
    let out = pulled.remove(0).unwrap();
    assert!(out.fallen.contains(&1), "{out:?}");
    assert!(out.moved.contains(&1), "{out:?}");
    assert!(pulled.box_ids().is_empty());
    let mut vanished = rack(&s, 0.0);
    let out = vanished.remove(0).unwrap();
    assert!(out.fallen.is_empty(), "{out:?}");
    assert!(out.moved.contains(&1), "it drops 30 cm: {out:?}");
    let now = vanished.box_states();
    let top = now.iter().find(|st| st.id == 1).unwrap();
    assert!(top.y.abs() < 0.02, "box 1 fell onto the floor: {top:?}");
    assert!(
        (top.x - 0.2).abs() < 0.02,
        "and stayed where it was: {top:?}"
    );
}

/// The pull takes as long as the lift, the box's depth and the clearance at its speed:
/// 0.005 + 0.42 m at 0.4 m/s is 1.0625 s (to the step).
#[test]
fn a_pull_lasts_its_distance_over_its_speed() {
    let s = scene(vec![b(0, 0.2, 0.0, 0.4, 0.3)]);
    let cfg = PhysicsConfig::execution();
    let mut twin = Twin::new(&s, &cfg);
    twin.simulate(0.5);
    let t = twin.pull(0, 0.4, 0.02, 0.005).unwrap();
    assert!((t - 1.0625).abs() <= 2.0 * cfg.dt, "{t} s");
    assert!(twin.box_ids().is_empty());
    assert!(twin.pull(0, 0.4, 0.02, 0.005).is_none(), "already gone");
}

/// A box on a narrow pedestal whose right edge lies 3 cm right of the box's centre: with the
/// centre of mass at the centre it stands (the centre is over the support); with the centre of
/// mass 6 cm (15 % of 40 cm) to the right, beyond the support's edge, it tips — the hidden
/// truth the twin does not know.
#[test]
fn an_offset_centre_of_mass_tips_a_box_the_twin_would_hold() {
    // The top box spans x 0.4–0.8 (centre 0.6), the pedestal 0.45–0.63.
    let pedestal = b(0, 0.45, 0.0, 0.18, 0.3);
    let top = b(1, 0.4, 0.3, 0.4, 0.2);
    let s = scene(vec![pedestal, top]);
    let cfg = PhysicsConfig::execution();
    let settle = |mut t: Twin| {
        let start = t.poses();
        t.simulate(2.0);
        t.motions_since(&start)
            .into_iter()
            .find(|m| m.id == 1)
            .unwrap()
    };
    let held = settle(Twin::new(&s, &cfg));
    assert!(held.displacement_m < 0.005, "{held:?}");
    let truth: std::collections::HashMap<u32, BoxTruth> = [(
        1,
        BoxTruth {
            mass_kg: 8.0,
            com_offset_m: [0.06, 0.0, 0.0],
            friction: 0.5,
        },
    )]
    .into();
    let tipped = settle(Twin::with_truth(&s, &cfg, &truth));
    assert!(
        tipped.displacement_m > 0.03 || tipped.rotation_deg > 5.0,
        "{tipped:?}"
    );
}

/// The hidden truth: the same seed draws the same boxes, another seed others; every draw in
/// the stated ranges (density 40–400 kg/m³, centre of mass within ±15 % of each side,
/// friction 0.35–0.7), light and heavy boxes of one size both drawn; `none` draws nothing.
#[test]
fn the_warehouse_truth_is_seeded_and_in_its_ranges() {
    let mut densities = Vec::new();
    for k in 0..20 {
        let s = generate_scene(11, k, &[1, 2, 3, 4], &PhysicsConfig::default());
        let t = draw_truth(&s, Variation::Warehouse, 7);
        assert_eq!(t, draw_truth(&s, Variation::Warehouse, 7));
        assert_ne!(t, draw_truth(&s, Variation::Warehouse, 8));
        assert!(draw_truth(&s, Variation::None, 7).is_empty());
        for bx in &s.boxes {
            let x = t[&bx.id];
            let density = x.mass_kg / (bx.w * bx.h * bx.d);
            assert!((40.0..=400.0).contains(&density), "{density}");
            for (o, side) in x.com_offset_m.iter().zip([bx.w, bx.h, bx.d]) {
                assert!(o.abs() <= 0.15 * side + 1e-12, "{o} of {side}");
            }
            assert!((0.35..=0.7).contains(&x.friction));
            densities.push(density);
        }
    }
    let light = densities.iter().filter(|d| **d < 80.0).count();
    let heavy = densities.iter().filter(|d| **d > 200.0).count();
    assert!(light > 0 && heavy > 0, "{light} light, {heavy} heavy");
}

/// Plans executed in a world that differs: with no hidden truth and no pull the execution is
/// the label protocol's own, step for step, on generated walls; pulling the box under another
/// carries that one out (a collapse at that step), and a lone box pulled out moves nothing.
#[test]
fn executions_in_the_other_world_reduce_to_the_protocol_and_see_the_drag() {
    use stackpick_twin::{Pull, execute_removals, execute_removals_in};
    let cfg = PhysicsConfig::execution();
    for k in 0..3 {
        let s = generate_scene(11, k, &[1, 2, 3, 4], &PhysicsConfig::default());
        let order: Vec<u32> = s.boxes.iter().rev().take(3).map(|b| b.id).collect();
        let plain = execute_removals(&s, &order, &cfg);
        let same = execute_removals_in(&s, &order, &cfg, &Default::default(), None);
        assert_eq!(plain, same, "{}", s.id);
    }
    let s = scene(vec![
        b(0, 0.2, 0.0, 0.4, 0.3),
        b(1, 0.2, 0.3, 0.4, 0.3),
        b(2, 1.2, 0.0, 0.4, 0.3),
    ]);
    let pull = Some(Pull::picking(0.4));
    let lone = execute_removals_in(&s, &[2], &cfg, &Default::default(), pull);
    assert_eq!(lone.collapsed_at, None, "{lone:?}");
    let under = execute_removals_in(&s, &[0], &cfg, &Default::default(), pull);
    assert_eq!(under.collapsed_at, Some(0), "{under:?}");
    assert_eq!(under.steps[0].moved, vec![1]);
}

/// A rack with warehouse variation stands before the robot touches it (a standing wall in a
/// warehouse stands with its real masses): on generated walls the truth the rack draws leaves
/// every box within the label thresholds of where the scene put it after settling, wherever
/// one was found within the tries.
#[test]
fn a_warehouse_rack_stands_before_anything_is_taken() {
    use stackpick_capture::draw_standing_truth;
    let cfg = PhysicsConfig::execution();
    let mut standing = 0;
    for k in 0..6 {
        let s = generate_scene(11, k, &[1, 2, 3, 4], &PhysicsConfig::default());
        let (truth, stands) = draw_standing_truth(&s, Variation::Warehouse, 5, &cfg);
        assert_eq!(truth.len(), s.boxes.len());
        if !stands {
            continue;
        }
        standing += 1;
        let settings = RackSettings {
            variation: Variation::Warehouse,
            pull_m_s: 0.0,
        };
        let rack = SimRack::with_settings(&s, CameraConfig::default(), 5, settings);
        for st in rack.box_states() {
            let b = s.boxes.iter().find(|b| b.id == st.id).unwrap();
            let moved = ((st.x - b.x).powi(2) + (st.y - b.y).powi(2)).sqrt();
            assert!(moved <= 0.01, "{}: box {} moved {moved} m", s.id, b.id);
        }
    }
    assert!(
        standing >= 4,
        "{standing} of 6 walls found a standing truth"
    );
    let s = generate_scene(11, 0, &[1], &PhysicsConfig::default());
    assert_eq!(
        draw_standing_truth(&s, Variation::None, 5, &cfg),
        (Default::default(), true)
    );
}
