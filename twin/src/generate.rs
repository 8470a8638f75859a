//! Scene generator after the reference paper's Table 1 (lengths read as decimetres).
//!
//! | case | envelope         | box front face            | boxes per size type | targets |
//! |------|------------------|---------------------------|---------------------|---------|
//! | 1    | rectangular      | 0.15–0.72 × 0.15–0.53 m   | 1–16                | 1–3     |
//! | 2    | rectangular      | 0.15–1.03 × 0.15–0.75 m   | 1–8                 | 1–2     |
//! | 3    | L-shaped         | 0.15–0.72 × 0.15–0.53 m   | 1–16                | 1–3     |
//! | 4    | L-shaped         | 0.15–1.03 × 0.15–0.75 m   | 1–8                 | 1–2     |
//!
//! Envelope W 2.0–3.0 m × H 2.0–2.2 m; the shelf is as wide as the envelope (uprights at both
//! ends) and 0.6 m deep. An L-shaped envelope is full height on one side and 35–60 % of it on
//! the other. Box depths 0.3–0.6 m.
//!
//! A wall is built by dropping boxes one by one, in random order, at candidate positions
//! (aligned with an edge below, next to a neighbour, centred over a gap between two supports,
//! or anywhere) and keeping a low one with a scene-dependent amount of randomness. That makes
//! boxes bridging two or three supports, overhangs, gaps under bridges, columns of different
//! heights and boxes carried by carried boxes. Rules every placement keeps: boxes touch what
//! they rest on exactly (lengths are whole millimetres); side neighbours are pushed together
//! (0 mm) in most walls ([`TOUCHING_SHARE`]) and keep the wall's clearance (2 to
//! [`MAX_SIDE_CLEARANCE_MM`]) in the rest; a lower box is either touched or at least
//! [`MIN_GAP_MM`] below; every support contact is at least the wall's shortest contact
//! ([`MIN_CONTACT_MM`] to [`MAX_MIN_CONTACT_MM`]); a share of the size types are small boxes
//! (the small end of the case's range); the centre of mass lies over the
//! supports with a margin, except for a few deliberate cantilevers, each placed together with a
//! counterweight box on its inner end. Every placement (or cantilever-and-counterweight pair)
//! must then hold still for a short simulated while, since a load can tip boxes further down,
//! which the local rule cannot see; otherwise the next-best spot is tried. The finished wall is then settled in physics ([`crate::physics`]) with nothing removed;
//! boxes that move more than half the label thresholds are taken out and the wall checked again (repair), and a wall that still
//! moves after a few rounds is discarded and generated anew from the next sub-seed.
//!
//! Scene `k` of seed `S` depends on `(S, k)` only, so any thread count gives the same scenes.

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use stackpick_schemas::{BoxSpec, EnvelopeStep, SCENE_FORMAT_V1, Scene, Shelf, Side};

use crate::physics::{PhysicsConfig, Twin, label_removal};
use crate::scene::validate;

/// Share of walls whose side neighbours are pushed together (0 mm, as on real racks); the
/// other walls keep a clearance of up to [`MAX_SIDE_CLEARANCE_MM`] (a variant).
pub const TOUCHING_SHARE: f64 = 0.7;
/// Largest clearance between side neighbours and to the uprights in the clearance variant (mm;
/// at least 2 mm there).
pub const MAX_SIDE_CLEARANCE_MM: i64 = 8;
/// A box below a new box is touched or at least this far below it (mm).
pub const MIN_GAP_MM: i64 = 15;
/// Shortest support contact (mm): each wall draws its own shortest contact from this to
/// [`MAX_MIN_CONTACT_MM`].
pub const MIN_CONTACT_MM: i64 = 15;
pub const MAX_MIN_CONTACT_MM: i64 = 40;
/// Small boxes: each wall turns up to this share of its size types into small ones, drawn at
/// the small end of its case's Table-1 range (up to [`SMALL_FACE_MM`] each way).
pub const MAX_SMALL_SHARE: f64 = 0.3;
pub const SMALL_FACE_MM: i64 = 220;
/// Shelf depth of generated scenes (m).
pub const SHELF_DEPTH_M: f64 = 0.6;
/// A generated wall is accepted only if, with nothing removed, every box stays within this
/// fraction of the label thresholds.
pub const ACCEPT_FRACTION: f64 = 0.5;
/// The check after each placement: settle this long (s), then watch this long (s) and
/// tolerate this much further motion. Boxes that are tipping keep moving; settling has ended.
const PLACEMENT_SETTLE_S: f64 = 0.2;
const PLACEMENT_CHECK_S: f64 = 0.3;
const PLACEMENT_MAX_MOVE_M: f64 = 0.002;
const PLACEMENT_MAX_TURN_DEG: f64 = 0.5;
/// Spots tried per box before it is left out.
const PLACEMENT_TRIES: usize = 3;
/// Repair rounds before a wall is discarded.
const REPAIR_ROUNDS: usize = 4;

/// The four cases of Table 1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CaseSpec {
    pub case: u8,
    pub l_shaped: bool,
    pub face_w_mm: (i64, i64),
    pub face_h_mm: (i64, i64),
    pub per_type: (usize, usize),
    pub targets: (usize, usize),
}

pub fn case_spec(case: u8) -> Option<CaseSpec> {
    let small = ((150, 720), (150, 530), (1, 16), (1, 3));
    let large = ((150, 1030), (150, 750), (1, 8), (1, 2));
    let (l_shaped, (fw, fh, pt, tg)) = match case {
        1 => (false, small),
        2 => (false, large),
        3 => (true, small),
        4 => (true, large),
        _ => return None,
    };
    Some(CaseSpec {
        case,
        l_shaped,
        face_w_mm: fw,
        face_h_mm: fh,
        per_type: pt,
        targets: tg,
    })
}

/// Mixes a seed and an index into an independent stream seed (splitmix64).
pub fn mix_seed(seed: u64, index: u64) -> u64 {
    let mut z = seed
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(index.wrapping_mul(0xD1B5_4A32_D192_ED03))
        .wrapping_add(0x94D0_49BB_1331_11EB);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The case of scene `index` when generating from `cases`: they take turns.
pub fn case_for(index: u64, cases: &[u8]) -> u8 {
    cases[(index % cases.len() as u64) as usize]
}

/// Scene id of scene `index` of `seed`.
pub fn scene_id(seed: u64, index: u64) -> String {
    format!("s{seed}-{index:06}")
}

/// A box in whole millimetres: lower-left corner of the front face, face, depth.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Rect {
    pub(crate) x: i64,
    pub(crate) y: i64,
    pub(crate) w: i64,
    pub(crate) h: i64,
    pub(crate) d: i64,
}

impl Rect {
    pub(crate) fn right(&self) -> i64 {
        self.x + self.w
    }
    pub(crate) fn top(&self) -> i64 {
        self.y + self.h
    }
    /// Length of the overlap with `o` along x (negative when apart).
    pub(crate) fn overlap_x(&self, o: &Rect) -> i64 {
        self.right().min(o.right()) - self.x.max(o.x)
    }
}

/// Per-wall placement habits.
#[derive(Debug, Clone, Copy)]
struct Habits {
    /// Side clearance (mm; 0 = touching).
    clearance: i64,
    /// Shortest support contact (mm).
    min_contact: i64,
}

/// Envelope of the wall: width, and the allowed height at each x.
#[derive(Debug, Clone, Copy)]
struct Envelope {
    width: i64,
    height: i64,
    /// L-shape: (split x, lower height, lower side is the right one).
    step: Option<(i64, i64, bool)>,
}

impl Envelope {
    /// Highest allowed top over `[x0, x1)`.
    fn max_top(&self, x0: i64, x1: i64) -> i64 {
        match self.step {
            None => self.height,
            Some((split, low, right_low)) => {
                let touches_low = if right_low { x1 > split } else { x0 < split };
                if touches_low { low } else { self.height }
            }
        }
    }
}

/// Generates scene `index` of `seed`, with the case chosen from `cases` by turns. Panics if a
/// case is not 1–4 (the CLI checks).
pub fn generate_scene(seed: u64, index: u64, cases: &[u8], cfg: &PhysicsConfig) -> Scene {
    let case = case_for(index, cases);
    let spec = case_spec(case).expect("case must be 1–4");
    let id = scene_id(seed, index);
    for attempt in 0u64.. {
        let mut rng = Pcg64Mcg::seed_from_u64(mix_seed(mix_seed(seed, index), attempt));
        if let Some(scene) = try_generate(&mut rng, &spec, &id, cfg) {
            return scene;
        }
    }
    unreachable!()
}

fn try_generate(
    rng: &mut Pcg64Mcg,
    spec: &CaseSpec,
    id: &str,
    cfg: &PhysicsConfig,
) -> Option<Scene> {
    let width = rng.random_range(2000..=3000i64);
    let height = rng.random_range(2000..=2200i64);
    let step = spec.l_shaped.then(|| {
        let split = rng.random_range(width * 35 / 100..=width * 65 / 100);
        let low = rng.random_range(height * 35 / 100..=height * 60 / 100);
        (split, low, rng.random_bool(0.5))
    });
    let env = Envelope {
        width,
        height,
        step,
    };
    let env_area = match step {
        None => width * height,
        Some((split, low, right_low)) => {
            let low_w = if right_low { width - split } else { split };
            (width - low_w) * height + low_w * low
        }
    } as f64;
    // Scene depth and box depths: boxes of one wall are of similar depth, so a box's centre of
    // mass never sits near the back edge of the box under it (the front view cannot show it).
    let depth_max = rng.random_range(300..=600i64);
    let depth_min = (depth_max * 3 / 4).max(300);
    let habits = Habits {
        clearance: if rng.random_bool(TOUCHING_SHARE) {
            0
        } else {
            rng.random_range(2..=MAX_SIDE_CLEARANCE_MM)
        },
        min_contact: rng.random_range(MIN_CONTACT_MM..=MAX_MIN_CONTACT_MM),
    };
    let small_share = rng.random_range(0.0..MAX_SMALL_SHARE);
    // Size types until the pool covers a random fraction of the envelope.
    let fill = rng.random_range(0.5..1.4);
    let mut pool: Vec<(i64, i64, i64)> = Vec::new();
    let mut area = 0.0;
    while area < fill * env_area && pool.len() < 80 {
        let small = rng.random_bool(small_share);
        let (w_hi, h_hi) = if small {
            (
                SMALL_FACE_MM.min(spec.face_w_mm.1),
                SMALL_FACE_MM.min(spec.face_h_mm.1),
            )
        } else {
            (spec.face_w_mm.1, spec.face_h_mm.1)
        };
        let w = rng.random_range(spec.face_w_mm.0..=w_hi);
        let h = rng.random_range(spec.face_h_mm.0..=h_hi);
        let d = rng.random_range(depth_min..=depth_max);
        let n = rng.random_range(spec.per_type.0..=spec.per_type.1);
        for _ in 0..n {
            pool.push((w, h, d));
            area += (w * h) as f64;
        }
    }
    // Placement order: shuffled, or (as people stack) one size type after another, which
    // makes rows of level tops that later boxes bridge.
    if rng.random_bool(0.5) {
        pool.shuffle(rng);
    }
    // How much a placement may prefer a higher spot over the lowest (mm of height).
    let messiness = rng.random_range(0.0..1.0f64).powi(2) * 900.0;
    let cantilever_p = rng.random_range(0.0..0.15);
    let shelf = Shelf {
        width: width as f64 / 1000.0,
        height: (height + 200) as f64 / 1000.0,
        depth: SHELF_DEPTH_M,
        side_walls: true,
    };
    let placed = place_pool(
        rng,
        &env,
        habits,
        &pool,
        (messiness, cantilever_p),
        shelf,
        cfg,
    );
    let nt_min = spec.targets.0;
    if placed.len() < nt_min + 2 {
        return None;
    }
    let mut scene = Scene {
        format: SCENE_FORMAT_V1.to_owned(),
        id: id.to_owned(),
        case: spec.case,
        shelf,
        friction: stackpick_schemas::DEFAULT_FRICTION,
        boxes: to_boxes(&placed),
        targets: Vec::new(),
        envelope: Some(stackpick_schemas::Envelope {
            width: width as f64 / 1000.0,
            height: height as f64 / 1000.0,
            step: step.map(|(split, low, right_low)| EnvelopeStep {
                split_x: split as f64 / 1000.0,
                low_height: low as f64 / 1000.0,
                low_side: if right_low { Side::Right } else { Side::Left },
            }),
        }),
    };
    let stable = settle_and_repair(&mut scene, cfg);
    if !stable || scene.boxes.len() < nt_min + 2 {
        return None;
    }
    let nt = rng.random_range(spec.targets.0..=spec.targets.1);
    let mut ids: Vec<u32> = scene.boxes.iter().map(|b| b.id).collect();
    ids.shuffle(rng);
    let mut targets: Vec<u32> = ids.into_iter().take(nt).collect();
    targets.sort_unstable();
    scene.targets = targets;
    debug_assert!(validate(&scene).is_ok(), "{:?}", validate(&scene));
    Some(scene)
}

/// Places the pool's boxes one after the other where they hold still (a cantilever only with
/// the next box of the pool on its inner end as a counterweight).
fn place_pool(
    rng: &mut Pcg64Mcg,
    env: &Envelope,
    habits: Habits,
    pool: &[(i64, i64, i64)],
    (messiness, cantilever_p): (f64, f64),
    shelf: Shelf,
    cfg: &PhysicsConfig,
) -> Vec<Rect> {
    let mut placed: Vec<Rect> = Vec::new();
    let mut i = 0;
    while i < pool.len() {
        let (w, h, d) = pool[i];
        i += 1;
        let options = spots(rng, env, habits, &placed, w, h, d, messiness, cantilever_p);
        for (r, cantilever) in options.into_iter().take(PLACEMENT_TRIES) {
            placed.push(r);
            if !cantilever {
                if holds_still(&placed, 1, shelf, cfg) {
                    break;
                }
                placed.pop();
                continue;
            }
            // A cantilever: the next box of the pool goes on its inner end as a counterweight;
            // both stay only if the pair holds still.
            if let Some(&(cw, ch, cd)) = pool.get(i) {
                let on_top: Vec<Rect> = spots(rng, env, habits, &placed, cw, ch, cd, 0.0, 0.0)
                    .into_iter()
                    .filter(|(c, cantilever)| {
                        !cantilever && c.y == r.top() && c.x >= r.x && c.right() <= r.right()
                    })
                    .map(|(c, _)| c)
                    .collect();
                let mut held = false;
                for c in on_top.into_iter().take(PLACEMENT_TRIES) {
                    placed.push(c);
                    if holds_still(&placed, 2, shelf, cfg) {
                        held = true;
                        break;
                    }
                    placed.pop();
                }
                if held {
                    i += 1;
                    break;
                }
            }
            placed.pop();
        }
    }
    placed
}

/// Settles the wall in physics with nothing removed and takes out what moves, a few rounds;
/// true once nothing moves.
fn settle_and_repair(scene: &mut Scene, cfg: &PhysicsConfig) -> bool {
    // Settle in physics with nothing removed; take out what moves; discard if that fails.
    // Acceptance is stricter than a label (half the thresholds), so a generated wall is
    // clearly stable, not just under the line, and stays so under other solver settings.
    // The walls a seed makes do not depend on the labeller's refinement of walls that move
    // while settling: a wall that moves with the generator's solver is repaired or dropped.
    let check = PhysicsConfig {
        displacement_threshold_m: cfg.displacement_threshold_m * ACCEPT_FRACTION,
        rotation_threshold_deg: cfg.rotation_threshold_deg * ACCEPT_FRACTION,
        refine_unsettled: false,
        ..*cfg
    };
    let mut stable = false;
    for _ in 0..REPAIR_ROUNDS {
        let label = label_removal(scene, &[], &check);
        let mut moved = label.moved_in_settle.clone();
        moved.extend(&label.moved);
        if moved.is_empty() {
            stable = true;
            break;
        }
        scene.boxes.retain(|b| !moved.contains(&b.id));
        renumber(&mut scene.boxes);
    }
    stable
}

/// A box in shelf metres.
pub(crate) fn box_spec(r: &Rect, id: u32) -> BoxSpec {
    BoxSpec {
        id,
        x: r.x as f64 / 1000.0,
        y: r.y as f64 / 1000.0,
        w: r.w as f64 / 1000.0,
        h: r.h as f64 / 1000.0,
        d: r.d as f64 / 1000.0,
        mass: None,
    }
}

/// Boxes in shelf metres, ids ascending bottom-to-top, left-to-right.
fn to_boxes(placed: &[Rect]) -> Vec<BoxSpec> {
    let mut v: Vec<BoxSpec> = placed.iter().map(|r| box_spec(r, 0)).collect();
    renumber(&mut v);
    v
}

fn renumber(boxes: &mut [BoxSpec]) {
    boxes.sort_by(|a, b| a.y.total_cmp(&b.y).then(a.x.total_cmp(&b.x)));
    for (i, b) in boxes.iter_mut().enumerate() {
        b.id = i as u32;
    }
}

/// Candidate left edges for a box of width `w`.
fn candidates(
    rng: &mut Pcg64Mcg,
    env: &Envelope,
    habits: Habits,
    placed: &[Rect],
    w: i64,
) -> Vec<i64> {
    let c = habits.clearance;
    let lo = c;
    let hi = env.width - c - w;
    let mut xs = vec![lo, hi];
    for r in placed {
        xs.push(r.x); // left-aligned with a box
        xs.push(r.right() - w); // right-aligned
        xs.push(r.right() + c); // next to it, right
        xs.push(r.x - c - w); // next to it, left
        xs.push(r.x + r.w / 2 - w / 2); // centred on it
        xs.push(r.x + r.w / 2); // starting over its middle (spans what lies right of it)
        xs.push(r.x + r.w / 2 - w); // ending over its middle
        xs.push(r.x + r.w / 3); // a third in: wide boxes then reach two or three tops
        xs.push(r.right() - r.w / 3 - w);
        // Reaching just over its edge: the wall's shortest contact (narrow contacts are
        // common on real racks).
        xs.push(r.right() - habits.min_contact);
        xs.push(r.x + habits.min_contact - w);
    }
    // Centred over the gap between two boxes whose tops are level: a bridge.
    for (i, a) in placed.iter().enumerate() {
        for b in placed.iter().skip(i + 1) {
            if a.top() == b.top() {
                let (l, r) = if a.x < b.x { (a, b) } else { (b, a) };
                xs.push((l.right() + r.x) / 2 - w / 2);
            }
        }
    }
    for _ in 0..8 {
        if hi >= lo {
            xs.push(rng.random_range(lo..=hi));
        }
    }
    xs.retain(|x| *x >= lo && *x <= hi);
    xs.sort_unstable();
    xs.dedup();
    xs
}

/// Where a box of `w` × `h` dropped at `x` comes to rest, if that spot keeps the rules.
/// Returns its y and whether its centre of mass lies outside its supports (a cantilever).
fn drop_at(
    env: &Envelope,
    habits: Habits,
    placed: &[Rect],
    x: i64,
    w: i64,
    h: i64,
) -> Option<(i64, bool)> {
    let c = habits.clearance;
    let right = x + w;
    let y = placed
        .iter()
        .filter(|r| r.x < right && r.right() > x)
        .map(|r| r.top())
        .max()
        .unwrap_or(0);
    if y + h > env.max_top(x, right) {
        return None;
    }
    let mut sup_lo = i64::MAX;
    let mut sup_hi = i64::MIN;
    for r in placed {
        let ox = right.min(r.right()) - x.max(r.x);
        if ox > 0 {
            if r.top() == y {
                if ox < habits.min_contact {
                    return None;
                }
                sup_lo = sup_lo.min(x.max(r.x));
                sup_hi = sup_hi.max(right.min(r.right()));
            } else if r.top() > y - MIN_GAP_MM {
                return None;
            }
        } else {
            // Beside: keep the clearance where the boxes share heights.
            let oy = (y + h).min(r.top()) - y.max(r.y);
            let gap = if r.right() <= x {
                x - r.right()
            } else {
                r.x - right
            };
            if oy > 0 && gap < c {
                return None;
            }
        }
    }
    if y == 0 {
        return Some((0, false));
    }
    // Centre of mass over the supports, with a margin of 5 % of the width (at least 15 mm).
    let com2 = 2 * x + w;
    let margin = (w / 20).max(15);
    let inside = com2 >= 2 * (sup_lo + margin) && com2 <= 2 * (sup_hi - margin);
    Some((y, !inside))
}

/// Valid spots for a box, best (lowest, with the scene's randomness) first, each with whether
/// it is a deliberate cantilever.
#[allow(clippy::too_many_arguments)]
fn spots(
    rng: &mut Pcg64Mcg,
    env: &Envelope,
    habits: Habits,
    placed: &[Rect],
    w: i64,
    h: i64,
    d: i64,
    messiness: f64,
    cantilever_p: f64,
) -> Vec<(Rect, bool)> {
    let mut scored: Vec<(f64, Rect, bool)> = Vec::new();
    for x in candidates(rng, env, habits, placed, w) {
        let Some((y, cantilever)) = drop_at(env, habits, placed, x, w, h) else {
            continue;
        };
        if cantilever && !rng.random_bool(cantilever_p) {
            continue;
        }
        let score = y as f64 + messiness * rng.random_range(0.0..1.0);
        scored.push((score, Rect { x, y, w, h, d }, cantilever));
    }
    scored.sort_by(|a, b| a.0.total_cmp(&b.0));
    scored.into_iter().map(|(_, r, c)| (r, c)).collect()
}

/// Whether the wall `placed` holds still for a short while in physics after its last `new`
/// boxes were put on: the check each placement passes (a load can tip boxes further down, which
/// the local rule cannot see). Only the new boxes and what carries them, directly or
/// transitively, are simulated; the rest of the wall is held fixed. A load mostly travels down;
/// where neighbours are pushed together friction carries some sideways, which this local check
/// misses and the settle of the finished wall catches.
fn holds_still(placed: &[Rect], new: usize, shelf: Shelf, cfg: &PhysicsConfig) -> bool {
    let mut free = vec![false; placed.len()];
    let mut stack: Vec<usize> = (placed.len() - new..placed.len()).collect();
    while let Some(i) = stack.pop() {
        if std::mem::replace(&mut free[i], true) {
            continue;
        }
        let r = placed[i];
        for (j, q) in placed.iter().enumerate() {
            if !free[j] && q.top() == r.y && q.x < r.right() && q.right() > r.x {
                stack.push(j);
            }
        }
    }
    let scene = Scene {
        format: SCENE_FORMAT_V1.to_owned(),
        id: String::new(),
        case: 0,
        shelf,
        friction: stackpick_schemas::DEFAULT_FRICTION,
        boxes: placed
            .iter()
            .enumerate()
            .map(|(i, r)| box_spec(r, i as u32))
            .collect(),
        targets: Vec::new(),
        envelope: None,
    };
    let mut twin = Twin::with_fixed(&scene, cfg, |id| !free[id as usize]);
    twin.simulate(PLACEMENT_SETTLE_S);
    let start = twin.poses();
    twin.simulate(PLACEMENT_CHECK_S);
    twin.motions_since(&start)
        .iter()
        .all(|m| m.displacement_m < PLACEMENT_MAX_MOVE_M && m.rotation_deg < PLACEMENT_MAX_TURN_DEG)
}
