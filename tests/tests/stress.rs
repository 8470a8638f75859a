//! Walls the generator would never make, which a real rack has: a grid of 400 small boxes
//! pushed together, and a tall tower of cubes. Aligned stacks on a flat floor are statically
//! stable (every centre of mass over the middle of its support, nothing to tip, no lateral
//! force), so physics must hold them still — here with the definition the MuJoCo
//! cross-check uses for "holds still": every box within 5 mm and 1° of its spawn pose over the
//! label protocol's 2.5 s with nothing removed, and no box beyond the label thresholds while
//! settling. Under the default, the execution and the labeller's settings.

use stackpick_schemas::{BoxSpec, SCENE_FORMAT_V1, Scene, Shelf};
use stackpick_twin::physics::motion;
use stackpick_twin::{PhysicsConfig, Twin, label_removal, validate};

fn scene(id: &str, width: f64, height: f64, boxes: Vec<BoxSpec>) -> Scene {
    let s = Scene {
        format: SCENE_FORMAT_V1.to_owned(),
        id: id.to_owned(),
        case: 0,
        shelf: Shelf {
            width,
            height,
            depth: 0.6,
            side_walls: true,
        },
        friction: 0.5,
        boxes,
        targets: Vec::new(),
        envelope: None,
    };
    validate(&s).expect("valid scene");
    s
}

/// `cols` × `rows` boxes of `w` × `h`, side neighbours touching (0 mm), the outer columns
/// touching the uprights.
fn grid(cols: usize, rows: usize, w: f64, h: f64, d: f64) -> Scene {
    let mut boxes = Vec::new();
    for r in 0..rows {
        for c in 0..cols {
            boxes.push(BoxSpec {
                id: boxes.len() as u32,
                x: c as f64 * w,
                y: r as f64 * h,
                w,
                h,
                d,
                mass: None,
            });
        }
    }
    scene(
        &format!("grid-{cols}x{rows}"),
        cols as f64 * w,
        rows as f64 * h + 0.2,
        boxes,
    )
}

fn tower(n: usize, a: f64) -> Scene {
    let boxes = (0..n)
        .map(|i| BoxSpec {
            id: i as u32,
            x: 0.4,
            y: i as f64 * a,
            w: a,
            h: a,
            d: a,
            mass: None,
        })
        .collect();
    scene(&format!("tower-{n}"), 1.0, n as f64 * a + 0.2, boxes)
}

fn assert_still(s: &Scene, cfg: &PhysicsConfig) {
    let l = label_removal(s, &[], cfg);
    assert!(
        l.base_stable && l.moved.is_empty(),
        "{}: moved while settling {:?}, after {:?}",
        s.id,
        l.moved_in_settle,
        l.moved
    );
    let mut twin = Twin::new(s, cfg);
    let spawn = twin.poses();
    twin.simulate(cfg.settle_s + cfg.simulate_s);
    let now = twin.poses();
    let (mut worst_d, mut worst_r) = (0.0f64, 0.0f64);
    for ((id, a), (_, b)) in spawn.iter().zip(&now) {
        let m = motion(*id, a, b);
        worst_d = worst_d.max(m.displacement_m);
        worst_r = worst_r.max(m.rotation_deg);
    }
    assert!(
        worst_d < 0.005 && worst_r < 1.0,
        "{}: a box moved {worst_d:.4} m / {worst_r:.2}° over {} s",
        s.id,
        cfg.settle_s + cfg.simulate_s
    );
}

#[test]
fn a_grid_of_400_small_boxes_stands_still() {
    let g = grid(40, 10, 0.05, 0.05, 0.3);
    assert_eq!(g.boxes.len(), 400);
    assert_still(&g, &PhysicsConfig::default());
    assert_still(&g, &PhysicsConfig::execution());
    // Every corner is a joint of four boxes, where the corner filter is not put; the labeller
    // (stopping once decided, refining a wall that rocks) holds it still too.
    assert_still(&g, &PhysicsConfig::labelling());
}

#[test]
fn a_tower_of_ten_15_cm_cubes_stands_still() {
    let t = tower(10, 0.15);
    assert_still(&t, &PhysicsConfig::default());
    assert_still(&t, &PhysicsConfig::execution());
    assert_still(&t, &PhysicsConfig::labelling());
}
