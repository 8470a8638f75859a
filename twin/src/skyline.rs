//! A second scene generator with other habits than [`crate::generate`], for measuring only.
//!
//! Boxes are dropped one by one onto the skyline of what is already there: a box falls
//! straight down at its x until it meets the highest top under it, and rests on whatever is
//! at that height — contacts of any width (from 1 mm), gaps of any height under the rest of
//! it. Side neighbours are often pushed together (0 mm, as people do on real racks), boxes are
//! often placed so their centre of mass lies within 0.5–2.5 cm of a support edge, and a share
//! of walls are made of small boxes (5–15 cm faces). No physics engine is asked while
//! building: a box is kept when its centre of mass lies over its supports and the centre of
//! mass of everything resting on each box (transitively) lies over that box's supports.
//! Whether a wall really stands is for the engines to say (the MuJoCo cross-labeller filters
//! the measuring set); the generator knows nothing of rapier.
//!
//! Scenes carry `case` 0 (not Table 1) and ids `k{seed}-{index:06}`. Scene `index` of `seed`
//! depends on `(seed, index)` only.

use rand::seq::IndexedRandom;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use stackpick_schemas::{BoxSpec, SCENE_FORMAT_V1, Scene, Shelf};

use crate::generate::{Rect, box_spec, mix_seed};

/// Salt so that skyline seeds never share streams with the main generator's.
const SALT: u64 = 0x5EED_0F5C_7A1E_0002;

/// Scene id of skyline scene `index` of `seed`.
pub fn skyline_id(seed: u64, index: u64) -> String {
    format!("k{seed}-{index:06}")
}

type R = Rect;

/// Generates skyline scene `index` of `seed` (see the module docs).
pub fn generate_skyline(seed: u64, index: u64) -> Scene {
    let mut rng = Pcg64Mcg::seed_from_u64(mix_seed(seed ^ SALT, index));
    let width = rng.random_range(1200..=3000i64);
    let limit = rng.random_range(1000..=2000i64);
    // Size regime of the wall.
    let regime = rng.random_range(0..4u8);
    let (wr, hr, small_share): ((i64, i64), (i64, i64), f64) = match regime {
        0 => ((50, 150), (50, 150), 1.0),      // small boxes only
        1 | 2 => ((80, 700), (60, 500), 0.25), // mixed, a quarter small
        _ => ((150, 1000), (150, 700), 0.0),   // large
    };
    let depth_max = rng.random_range(250..=600i64);
    let depth_min = (depth_max * 3 / 4).max(150);
    let n_boxes = match regime {
        0 => rng.random_range(20..=120usize),
        _ => rng.random_range(6..=45usize),
    };
    // How often a box is pushed against a neighbour, and placed near a support edge.
    let touch_p = rng.random_range(0.3..0.8);
    let edge_p = rng.random_range(0.2..0.5);
    let mut placed: Vec<R> = Vec::new();
    let mut fails = 0;
    while placed.len() < n_boxes && fails < 60 {
        let (w, h) = if rng.random_bool(small_share) {
            (rng.random_range(50..=150i64), rng.random_range(50..=150i64))
        } else {
            (rng.random_range(wr.0..=wr.1), rng.random_range(hr.0..=hr.1))
        };
        let w = w.min(width);
        let d = rng.random_range(depth_min..=depth_max);
        let x = pick_x(&mut rng, &placed, width, w, touch_p, edge_p);
        match land(&placed, width, limit, x, w, h, d) {
            Some(r) => {
                placed.push(r);
                if loads_balanced(&placed) {
                    fails = 0;
                } else {
                    placed.pop();
                    fails += 1;
                }
            }
            None => fails += 1,
        }
    }
    placed.sort_by_key(|r| (r.y, r.x));
    let boxes: Vec<BoxSpec> = placed
        .iter()
        .enumerate()
        .map(|(i, r)| box_spec(r, i as u32))
        .collect();
    let nt = rng.random_range(1..=2usize).min(boxes.len());
    let ids: Vec<u32> = boxes.iter().map(|b| b.id).collect();
    let mut targets: Vec<u32> = ids.choose_multiple(&mut rng, nt).copied().collect();
    targets.sort_unstable();
    Scene {
        format: SCENE_FORMAT_V1.to_owned(),
        id: skyline_id(seed, index),
        case: 0,
        shelf: Shelf {
            width: width as f64 / 1000.0,
            height: (limit + 200) as f64 / 1000.0,
            depth: 0.6_f64.max(depth_max as f64 / 1000.0),
            side_walls: true,
        },
        friction: stackpick_schemas::DEFAULT_FRICTION,
        boxes,
        targets,
        envelope: None,
    }
}

/// Where to drop a box of width `w`: pushed against a neighbour's side or an upright, with
/// its centre just inside a box's edge, or anywhere.
fn pick_x(rng: &mut Pcg64Mcg, placed: &[R], width: i64, w: i64, touch_p: f64, edge_p: f64) -> i64 {
    let hi = width - w;
    let x = if placed.is_empty() || rng.random_bool(0.15) {
        if rng.random_bool(0.5) { 0 } else { hi }
    } else if rng.random_bool(touch_p) {
        let r = placed.choose(rng).expect("non-empty");
        if rng.random_bool(0.5) {
            r.right()
        } else {
            r.x - w
        }
    } else if rng.random_bool(edge_p) {
        // Centre of mass 5–25 mm inside one of a box's edges.
        let r = placed.choose(rng).expect("non-empty");
        let inset = rng.random_range(5..=25i64);
        let c = if rng.random_bool(0.5) {
            r.right() - inset
        } else {
            r.x + inset
        };
        c - w / 2
    } else {
        rng.random_range(0..=hi.max(0))
    };
    x.clamp(0, hi.max(0))
}

/// The box dropped at `x`, resting on the highest top under it, if it fits under the limit
/// and its centre of mass lies over its supports (at least 3 mm inside).
fn land(placed: &[R], width: i64, limit: i64, x: i64, w: i64, h: i64, d: i64) -> Option<R> {
    if x < 0 || x + w > width {
        return None;
    }
    let r0 = R { x, y: 0, w, h, d };
    let y = placed
        .iter()
        .filter(|p| p.overlap_x(&r0) > 0)
        .map(|p| p.top())
        .max()
        .unwrap_or(0);
    if y + h > limit {
        return None;
    }
    let r = R { y, ..r0 };
    if y == 0 {
        return Some(r);
    }
    let (lo, hi) = hull(placed, &r)?;
    let com2 = 2 * x + w;
    (com2 >= 2 * (lo + 3) && com2 <= 2 * (hi - 3)).then_some(r)
}

/// Extent along x of the contacts of `r` with the boxes it rests on.
fn hull(placed: &[R], r: &R) -> Option<(i64, i64)> {
    let mut lo = i64::MAX;
    let mut hi = i64::MIN;
    for p in placed {
        if p.top() == r.y && p.overlap_x(r) > 0 {
            lo = lo.min(p.x.max(r.x));
            hi = hi.max(p.right().min(r.right()));
        }
    }
    (lo < hi).then_some((lo, hi))
}

/// Every box above the floor carries what rests on it: the centre of mass of a box together
/// with everything resting on it, directly or transitively, lies over its supports.
fn loads_balanced(placed: &[R]) -> bool {
    let n = placed.len();
    // above[i]: boxes resting directly on box i.
    let above: Vec<Vec<usize>> = (0..n)
        .map(|i| {
            (0..n)
                .filter(|&j| placed[j].y == placed[i].top() && placed[j].overlap_x(&placed[i]) > 0)
                .collect()
        })
        .collect();
    for (i, r) in placed.iter().enumerate() {
        if r.y == 0 {
            continue;
        }
        let mut seen = vec![false; n];
        let mut stack = vec![i];
        let (mut m, mut mx) = (0.0f64, 0.0f64);
        while let Some(k) = stack.pop() {
            if std::mem::replace(&mut seen[k], true) {
                continue;
            }
            let b = placed[k];
            let mass = (b.w * b.h * b.d) as f64;
            m += mass;
            mx += mass * (b.x as f64 + b.w as f64 / 2.0);
            stack.extend(&above[k]);
        }
        let Some((lo, hi)) = hull(placed, r) else {
            return false;
        };
        let c = mx / m;
        if c < lo as f64 || c > hi as f64 {
            return false;
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::validate;

    #[test]
    fn skyline_scenes_are_valid_and_have_their_habits() {
        let scenes: Vec<Scene> = (0..60).map(|i| generate_skyline(901, i)).collect();
        let (mut touching, mut narrow, mut small) = (0, 0, 0);
        for s in &scenes {
            validate(s).unwrap_or_else(|e| panic!("{}: {e}", s.id));
            assert!(!s.boxes.is_empty() && !s.targets.is_empty());
            for a in &s.boxes {
                small += usize::from(a.w <= 0.15 && a.h <= 0.15);
                for b in &s.boxes {
                    let oy = (a.y + a.h).min(b.y + b.h) - a.y.max(b.y);
                    if oy > 1e-6 && ((a.x + a.w) - b.x).abs() < 1e-9 {
                        touching += 1;
                    }
                    let ox = (a.x + a.w).min(b.x + b.w) - a.x.max(b.x);
                    if ((b.y + b.h) - a.y).abs() < 1e-9 && ox > 0.0 && ox < 0.04 {
                        narrow += 1;
                    }
                }
            }
        }
        assert!(touching > 100, "side neighbours touching: {touching}");
        assert!(narrow > 20, "support contacts under 4 cm: {narrow}");
        assert!(small > 200, "boxes with faces ≤ 15 cm: {small}");
        // Same scene for the same (seed, index).
        assert_eq!(generate_skyline(901, 7), scenes[7]);
    }
}
