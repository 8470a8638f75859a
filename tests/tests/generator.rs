//! Properties of generated scenes: valid, touching, stable with nothing removed (checked with a
//! stricter simulation than the generator's own), varied, and reproducible.

use proptest::prelude::*;
use rayon::prelude::*;
use stackpick_schemas::{Scene, Side};
use stackpick_twin::generate::{MAX_SIDE_CLEARANCE_MM, MIN_CONTACT_MM, SMALL_FACE_MM, case_spec};
use stackpick_twin::support::Support;
use stackpick_twin::{PhysicsConfig, SupportGraph, generate_scene, label_removal, validate};

fn gen_cfg() -> PhysicsConfig {
    PhysicsConfig::default()
}

/// Stricter than the generator's check: 5 s instead of 2 s.
fn strict_cfg() -> PhysicsConfig {
    PhysicsConfig {
        simulate_s: 5.0,
        ..PhysicsConfig::default()
    }
}

fn check_geometry(s: &Scene) {
    validate(s).unwrap_or_else(|e| panic!("{}: {e}", s.id));
    let spec = case_spec(s.case).expect("case 1-4");
    assert!(
        (spec.targets.0..=spec.targets.1).contains(&s.targets.len()),
        "{}: {} targets",
        s.id,
        s.targets.len()
    );
    for b in &s.boxes {
        let (w, h) = ((b.w * 1000.0).round() as i64, (b.h * 1000.0).round() as i64);
        assert!(
            (spec.face_w_mm.0..=spec.face_w_mm.1).contains(&w),
            "{}: w {w}",
            s.id
        );
        assert!(
            (spec.face_h_mm.0..=spec.face_h_mm.1).contains(&h),
            "{}: h {h}",
            s.id
        );
        assert!(
            (0.3 - 1e-9..=0.6 + 1e-9).contains(&b.d),
            "{}: d {}",
            s.id,
            b.d
        );
    }
    // Inside the envelope; L-shaped walls keep their low side low.
    let env = s.envelope.expect("generated scenes carry their envelope");
    assert_eq!(env.step.is_some(), spec.l_shaped, "{}", s.id);
    for b in &s.boxes {
        let mut top = env.height;
        if let Some(st) = env.step {
            let on_low = match st.low_side {
                // A box ending exactly at the split is on the high side (1e-9 for rounding).
                Side::Right => b.x + b.w > st.split_x + 1e-9,
                Side::Left => b.x < st.split_x - 1e-9,
            };
            if on_low {
                top = st.low_height;
            }
        }
        assert!(
            b.x + b.w <= env.width + 1e-9 && b.y + b.h <= top + 1e-9,
            "{}: box {}",
            s.id,
            b.id
        );
    }
    // Exactly touching: every box rests on something, with contacts long enough.
    let g = SupportGraph::from_faces(&stackpick_twin::complement_faces(s, &[]), 1e-6);
    assert!(
        g.unsupported().is_empty(),
        "{}: floating {:?}",
        s.id,
        g.unsupported()
    );
    for b in &s.boxes {
        for (_, c) in g.supports_of(b.id) {
            assert!(
                c.length() >= MIN_CONTACT_MM as f64 / 1000.0 - 1e-9,
                "{}: {c:?}",
                s.id
            );
        }
    }
    // Side neighbours touch or keep a gap, never overlap (validate checks overlaps too);
    // a wall's shortest contact is within the generator's range (checked above).
    for a in &s.boxes {
        assert!(
            a.x >= -1e-9 && a.x + a.w <= s.shelf.width + 1e-9,
            "{}: box {} in an upright",
            s.id,
            a.id
        );
    }
}

proptest! {
    // A fixed seed: CI runs the same 48 cases every time (a random seed made results vary).
    #![proptest_config(ProptestConfig {
        cases: 48,
        rng_seed: proptest::test_runner::RngSeed::Fixed(20_261_215),
        .. ProptestConfig::default()
    })]

    #[test]
    fn generated_scenes_stand_with_nothing_removed(seed in any::<u64>(), index in 0u64..1_000_000) {
        let s = generate_scene(seed, index, &[1, 2, 3, 4], &gen_cfg());
        check_geometry(&s);
        let l = label_removal(&s, &[], &strict_cfg());
        prop_assert!(l.stable, "{}: {:?}", s.id, l);
    }
}

#[test]
fn scenes_do_not_depend_on_thread_count_or_order() {
    let cfg = gen_cfg();
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let two = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let a: Vec<Scene> = one.install(|| {
        (0..24u64)
            .map(|i| generate_scene(5, i, &[1, 2, 3, 4], &cfg))
            .collect()
    });
    let mut b: Vec<Scene> = two.install(|| {
        (0..24u64)
            .rev()
            .collect::<Vec<_>>()
            .into_par_iter()
            .map(|i| generate_scene(5, i, &[1, 2, 3, 4], &cfg))
            .collect()
    });
    b.reverse();
    assert_eq!(a, b);
    // Another seed gives other scenes; cases take turns.
    assert_ne!(a[0], generate_scene(6, 0, &[1, 2, 3, 4], &cfg));
    assert_eq!(
        a.iter().map(|s| s.case).collect::<Vec<_>>()[..8],
        [1, 2, 3, 4, 1, 2, 3, 4]
    );
}

/// Counts of structural features over many generated walls.
#[derive(Debug, Default)]
struct Features {
    bridge2: usize,
    bridge3: usize,
    overhang: usize,
    gap_under: usize,
    carried_by_carried: usize,
    uneven_columns: usize,
    l_shape_visible: usize,
    /// Walls with side neighbours pushed together (0 mm).
    touching: usize,
    /// Walls whose narrowest gap between side neighbours is a clearance (2 mm to MAX_SIDE_CLEARANCE_MM).
    clearance: usize,
    /// Walls with a support contact shorter than 4 cm.
    narrow_contact: usize,
    /// Walls with a box whose face is small (both sides ≤ SMALL_FACE_MM).
    small_box: usize,
}

fn depth(g: &SupportGraph, id: u32) -> usize {
    g.supports_of(id)
        .iter()
        .map(|(s, _)| match s {
            Support::Floor => 0,
            Support::Box(b) => 1 + depth(g, *b),
        })
        .max()
        .unwrap_or(0)
}

#[test]
fn generated_walls_are_multi_directional() {
    let cfg = gen_cfg();
    let scenes: Vec<Scene> = (0..200u64)
        .into_par_iter()
        .map(|i| generate_scene(77, i, &[1, 2, 3, 4], &cfg))
        .collect();
    let mut f = Features::default();
    for s in &scenes {
        let g = SupportGraph::from_scene(s);
        let mut has = [false; 5];
        let mut min_gap = f64::MAX;
        for a in &s.boxes {
            for b in &s.boxes {
                let oy = (a.y + a.h).min(b.y + b.h) - a.y.max(b.y);
                if a.id != b.id && oy > 1e-9 && b.x >= a.x + a.w - 1e-9 {
                    min_gap = min_gap.min(b.x - (a.x + a.w));
                }
            }
            for (_, c) in g.supports_of(a.id) {
                if c.length() < 0.04 - 1e-9 {
                    f.narrow_contact += 1;
                    break;
                }
            }
        }
        f.touching += usize::from(min_gap < 1e-6);
        f.clearance += usize::from(
            (0.002 - 1e-9..=MAX_SIDE_CLEARANCE_MM as f64 / 1000.0 + 1e-9).contains(&min_gap),
        );
        let small = SMALL_FACE_MM as f64 / 1000.0 + 1e-9;
        f.small_box += usize::from(s.boxes.iter().any(|b| b.w <= small && b.h <= small));
        for b in &s.boxes {
            let sup = g.supports_of(b.id);
            let boxes_under = sup.iter().filter(|(s, _)| *s != Support::Floor).count();
            has[0] |= boxes_under >= 2;
            has[1] |= boxes_under >= 3;
            if boxes_under > 0 {
                let lo = sup.iter().map(|(_, c)| c.x0).fold(f64::MAX, f64::min);
                let hi = sup.iter().map(|(_, c)| c.x1).fold(f64::MIN, f64::max);
                has[2] |= lo - b.x > 0.05 || b.x + b.w - hi > 0.05;
                let mut iv: Vec<_> = sup.iter().map(|(_, c)| (c.x0, c.x1)).collect();
                iv.sort_by(|a, b| a.0.total_cmp(&b.0));
                has[3] |= iv.windows(2).any(|w| w[1].0 - w[0].1 > 0.02);
            }
            has[4] |= depth(&g, b.id) >= 2;
        }
        f.bridge2 += has[0] as usize;
        f.bridge3 += has[1] as usize;
        f.overhang += has[2] as usize;
        f.gap_under += has[3] as usize;
        f.carried_by_carried += has[4] as usize;
        let mut tops: Vec<i64> = s
            .boxes
            .iter()
            .filter(|b| g.carried_by(Support::Box(b.id)).is_empty())
            .map(|b| ((b.y + b.h) * 100.0).round() as i64)
            .collect();
        tops.sort_unstable();
        tops.dedup();
        f.uneven_columns += (tops.len() >= 3) as usize;
        if let Some(st) = s.envelope.and_then(|e| e.step) {
            // The L shows: some box on the high side rises above the low side's height.
            let high_used = s.boxes.iter().any(|b| {
                let on_high = match st.low_side {
                    Side::Right => b.x + b.w <= st.split_x,
                    Side::Left => b.x >= st.split_x,
                };
                on_high && b.y + b.h > st.low_height
            });
            f.l_shape_visible += high_used as usize;
        }
    }
    let n = scenes.len();
    eprintln!("{f:?} over {n} walls");
    assert!(
        f.bridge2 * 2 >= n,
        "boxes on two supports in too few walls: {f:?}"
    );
    assert!(
        f.bridge3 * 25 >= n,
        "boxes on three supports too rare: {f:?}"
    );
    assert!(f.overhang * 2 >= n, "overhangs too rare: {f:?}");
    assert!(f.gap_under * 5 >= n, "gaps under bridges too rare: {f:?}");
    assert!(
        f.carried_by_carried * 2 >= n,
        "stacks three high too rare: {f:?}"
    );
    // Real walls: neighbours pushed together in most, the clearance variant in some, narrow
    // contacts and small boxes common.
    assert!(f.touching * 2 >= n, "touching neighbours too rare: {f:?}");
    assert!(f.clearance * 10 >= n, "clearance variant too rare: {f:?}");
    assert!(f.narrow_contact * 5 >= n, "narrow contacts too rare: {f:?}");
    assert!(f.small_box * 5 >= n, "small boxes too rare: {f:?}");
    assert!(
        f.uneven_columns * 2 >= n,
        "columns of different heights too rare: {f:?}"
    );
}
