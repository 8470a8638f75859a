//! Boxes that meet only along an edge or at a corner carry nothing: the corner filter
//! (`PhysicsConfig::drop_corner_contacts`, on in every rapier world). rapier's box–box
//! contacts come from a separating axis, and where two boxes meet edge to edge the vertical
//! axis can win: a box lowered past a neighbour's top edge then rests on a support of no
//! width. The expected answers follow from geometry (nothing is under the box), and MuJoCo
//! 4.0.1 (`scripts/mujoco_label.py`) gives the same on each wall.

use stackpick_schemas::{BoxSpec, SCENE_FORMAT_V1, Scene, Shelf};
use stackpick_twin::{PhysicsConfig, generate_scene, label_removal, validate};

/// A 1.0 m shelf with uprights; boxes `(x, y, w, h)`, 0.4 m deep, ids in order.
fn wall(id: &str, boxes: &[(f64, f64, f64, f64)], targets: &[u32]) -> Scene {
    let s = Scene {
        format: SCENE_FORMAT_V1.to_owned(),
        id: id.to_owned(),
        case: 0,
        shelf: Shelf {
            width: 1.0,
            height: 1.0,
            depth: 0.6,
            side_walls: true,
        },
        friction: 0.5,
        boxes: boxes
            .iter()
            .enumerate()
            .map(|(i, &(x, y, w, h))| BoxSpec {
                id: i as u32,
                x,
                y,
                w,
                h,
                d: 0.4,
                mass: None,
            })
            .collect(),
        targets: targets.to_vec(),
        envelope: None,
    };
    validate(&s).expect("valid scene");
    s
}

/// The labeller, run to the end (every box that moved is named; the largest motion is the end's).
fn labeller() -> PhysicsConfig {
    PhysicsConfig {
        stop_when_decided: false,
        ..PhysicsConfig::labelling()
    }
}

/// Box 2 stands on target 1 in the gap between box 0 and the right upright, pushed against
/// both; box 0's top is 1 mm below box 2's bottom, so box 2's lower left edge meets box 0's
/// upper right edge once the target is gone. Nothing is under box 2 but the floor, 10.1 cm down:
/// it falls there (MuJoCo: 10.1 cm, both walls). rapier's own contacts catch it on the edge.
#[test]
fn a_box_lowered_past_a_neighbours_top_edge_falls_to_the_floor() {
    let single = wall(
        "edge-drop",
        &[
            (0.5, 0.0, 0.4, 0.1),
            (0.9, 0.0, 0.1, 0.101),
            (0.9, 0.101, 0.1, 0.07),
        ],
        &[1],
    );
    let column = wall(
        "edge-drop-column",
        &[
            (0.5, 0.0, 0.4, 0.1),
            (0.9, 0.0, 0.1, 0.101),
            (0.9, 0.101, 0.1, 0.07),
            (0.9, 0.171, 0.1, 0.08),
            (0.9, 0.251, 0.1, 0.06),
        ],
        &[1],
    );
    for (s, falls) in [(&single, vec![2]), (&column, vec![2, 3, 4])] {
        let l = label_removal(s, &s.targets, &labeller());
        assert!(l.base_stable && !l.stable, "{}: {l:?}", s.id);
        assert_eq!(l.moved, falls, "{}", s.id);
        // Down to the floor (10.1 cm), not a centimetre's slip onto the edge.
        assert!(l.max_displacement_m > 0.09, "{}: {l:?}", s.id);
        // Standing, the filter changes nothing: the wall is still.
        let still = label_removal(s, &[], &labeller());
        assert!(
            still.stable && still.max_displacement_m < 0.002,
            "{still:?}"
        );
    }
    // Why the filter is there: with rapier's own contacts the column hangs on the edge.
    let rapier = PhysicsConfig {
        drop_corner_contacts: false,
        ..labeller()
    };
    let hung = label_removal(&column, &column.targets, &rapier);
    assert!(hung.stable, "{hung:?}");
    let slipped = label_removal(&single, &single.targets, &rapier);
    assert!(slipped.max_displacement_m < 0.02, "{slipped:?}");
}

/// A Table-1 wall of development seed 31 the generator accepted while its check had rapier's
/// own contacts (until session 34): box 4's centre of mass is 15 cm beyond the edge of its only
/// support (box 2), and its upper right corner meets box 8's lower left corner. It tips, with
/// boxes 7 and 10 that rest on it, while settling with every box present; MuJoCo moves the same
/// three (21 cm). The generator no longer makes it.
#[test]
fn a_wall_that_stood_on_a_corner_falls_while_settling() {
    let rapier = PhysicsConfig {
        drop_corner_contacts: false,
        ..PhysicsConfig::default()
    };
    let s = generate_scene(31, 52, &[1, 2, 3, 4], &rapier);
    assert_eq!(s.id, "s31-000052");
    let today = generate_scene(31, 52, &[1, 2, 3, 4], &PhysicsConfig::default());
    assert_ne!(today, s);
    assert!(label_removal(&today, &[], &labeller()).base_stable);
    let b = |id: u32| s.boxes.iter().find(|b| b.id == id).expect("box");
    let (b2, b4, b8) = (b(2), b(4), b(8));
    // The geometry the test is about, as generated.
    assert!(
        b4.x + b4.w / 2.0 < b2.x - 0.1,
        "centre of mass beyond the support's edge"
    );
    assert!((b4.x + b4.w - b8.x).abs() < 1e-9 && (b4.y + b4.h - b8.y).abs() < 1e-9);
    let l = label_removal(&s, &[], &labeller());
    assert!(!l.base_stable, "{l:?}");
    assert_eq!(l.moved_in_settle, vec![4, 7, 10]);
    let rapier = PhysicsConfig {
        drop_corner_contacts: false,
        ..labeller()
    };
    assert!(label_removal(&s, &[], &rapier).base_stable);
}
