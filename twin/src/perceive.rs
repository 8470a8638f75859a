//! From what a camera sees to a world the twin can simulate.
//!
//! Perception gives front-face rectangles whose edges are off by a few millimetres to
//! centimetres: boxes that touch appear to float or to overlap. [`rebuild_scene`] turns such
//! rectangles into a valid scene — no overlaps, boxes resting on what is within the snap
//! tolerance below them — so the physics twin and the statics check can run on it.
//! [`perturb_faces`] simulates segmentation error for evaluation.

use std::collections::HashMap;

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use stackpick_schemas::{BoxSpec, FaceRect, SCENE_FORMAT_V1, Scene, Shelf};

use crate::generate::mix_seed;

/// Depth assumed for a box seen only from the front (m): the middle of the generated range.
pub const ASSUMED_DEPTH_M: f64 = 0.45;

/// Moves every edge of every face by an independent uniform amount in ±`noise_m`, as
/// segmentation error does. Faces keep at least 1 cm of width and height.
pub fn perturb_faces(faces: &[FaceRect], noise_m: f64, seed: u64) -> Vec<FaceRect> {
    if noise_m <= 0.0 {
        return faces.to_vec();
    }
    let mut rng = Pcg64Mcg::seed_from_u64(mix_seed(seed, 0x0015e));
    faces
        .iter()
        .map(|f| {
            let mut u = || rng.random_range(-noise_m..=noise_m);
            let (x0, x1, y0, y1) = (f.x + u(), f.x + f.w + u(), f.y + u(), f.y + f.h + u());
            let (x1, y1) = (x1.max(x0 + 0.01), y1.max(y0 + 0.01));
            FaceRect {
                id: f.id,
                x: x0,
                y: y0,
                w: x1 - x0,
                h: y1 - y0,
            }
        })
        .collect()
}

/// How perceived faces are made into a scene.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RebuildConfig {
    /// A box whose bottom is within this of the top of a box under it (or of the floor) is
    /// set down on it (m). Covers the error of two edges.
    pub snap_m: f64,
    /// Side clearance kept between neighbours whose faces overlap sideways (m).
    pub clearance_m: f64,
    /// A box rests on one under it only where they overlap sideways by more than this (m).
    /// Smaller overlaps are taken for boxes standing side by side that noise made overlap: the
    /// upper box is narrowed to keep a clearance so it does not hang on the other's corner.
    /// Two edges' error, as real contacts in these walls are 4 cm or more.
    pub min_support_m: f64,
    /// Depth given to every box (m).
    pub depth_m: f64,
    /// How horizontal edges are made consistent before boxes are set down.
    pub levelling: Levelling,
    /// Side neighbours whose facing vertical edges are seen within this of each other (gap or
    /// overlap) are taken to be pushed together and made to touch ([`level_sides`]); 0 keeps
    /// the edges as seen (m). Real racks have boxes pushed together; without this the twin
    /// sees a gap or an overlap (narrowed to `clearance_m`) between them and never a neighbour
    /// leaning on or held by the box beside it.
    pub side_join_m: f64,
}

/// How [`rebuild_scene`] reconciles the noisy horizontal edges of boxes that rest on each other.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Levelling {
    /// [`level_contacts`]: only edges in contact are joined (default).
    Contacts,
    /// [`level_edges`]: every edge within the tolerance of another is joined, touching or not.
    Edges,
    /// Edges are taken as seen.
    None,
}

impl RebuildConfig {
    /// These settings for faces already joined as they would join them
    /// ([`vary_within_sight`]'s): no levelling, no pushing together; set down and clipped.
    pub fn as_drawn(&self) -> Self {
        Self {
            levelling: Levelling::None,
            side_join_m: 0.0,
            ..*self
        }
    }

    /// Settings for faces whose edges are off by up to `noise_m`.
    pub fn for_noise(noise_m: f64) -> Self {
        Self {
            snap_m: 2.0 * noise_m + 0.002,
            clearance_m: 0.004,
            min_support_m: (2.0 * noise_m).max(0.004),
            depth_m: ASSUMED_DEPTH_M,
            levelling: Levelling::Contacts,
            side_join_m: 2.0 * noise_m,
        }
    }
}

/// A valid scene (no targets) from perceived front faces: faces are taken bottom-up; each is
/// set down on the highest top under it when that top is within `snap_m` of its bottom (else
/// left where it is, floating, for physics to drop), and narrowed where it overlaps a
/// neighbour sideways. Boxes are clipped to the shelf. Masses follow from the assumed depth.
pub fn rebuild_scene(
    id: &str,
    faces: &[FaceRect],
    shelf: Shelf,
    friction: f64,
    cfg: &RebuildConfig,
) -> Scene {
    let mut order: Vec<FaceRect> = match cfg.levelling {
        Levelling::Contacts => level_contacts(faces, cfg.snap_m, cfg.min_support_m),
        Levelling::Edges => level_edges(faces, cfg.snap_m),
        Levelling::None => faces.to_vec(),
    };
    if cfg.side_join_m > 0.0 {
        order = level_sides(&order, cfg.side_join_m);
    }
    order.sort_by(|a, b| a.y.total_cmp(&b.y).then(a.x.total_cmp(&b.x)));
    let c = cfg.clearance_m;
    let mut placed: Vec<FaceRect> = Vec::with_capacity(order.len());
    for mut f in order {
        // Clip to the shelf.
        let x0 = f.x.max(c);
        let x1 = (f.x + f.w).min(shelf.width - c);
        f.x = x0;
        f.w = (x1 - x0).max(0.02);
        f.h = f.h.min(shelf.height).max(0.02);
        // Set down: the highest top under it within reach, or the floor.
        let under = placed
            .iter()
            .filter(|p| overlap(p.x, p.x + p.w, f.x, f.x + f.w) > cfg.min_support_m)
            .map(|p| p.y + p.h)
            .filter(|top| *top <= f.y + cfg.snap_m)
            .fold(f64::NEG_INFINITY, f64::max);
        // (`under` is at most `snap_m` above the bottom, so a finite one farther away is below:
        // a real gap, left for physics.)
        if under.is_finite() && (f.y - under).abs() <= cfg.snap_m {
            f.y = under;
        } else if f.y <= cfg.snap_m && !under.is_finite() {
            f.y = 0.0;
        }
        f.y = f.y.max(0.0);
        // Slivers: a box under it by less than the minimum support is a side neighbour.
        for p in &placed {
            let ox = overlap(p.x, p.x + p.w, f.x, f.x + f.w);
            if ox > 0.0 && ox <= cfg.min_support_m && (p.y + p.h - f.y).abs() <= 1e-9 {
                if f.x + f.w / 2.0 >= p.x + p.w / 2.0 {
                    let right = f.x + f.w;
                    f.x = p.x + p.w + c;
                    f.w = (right - f.x).max(0.02);
                } else {
                    f.w = (p.x - c - f.x).max(0.02);
                }
            }
        }
        // Overlaps left: narrow sideways against neighbours at the same height, or lift
        // above boxes it would cut into.
        for _ in 0..4 {
            let mut changed = false;
            for p in &placed {
                let ox = overlap(p.x, p.x + p.w, f.x, f.x + f.w);
                let oy = overlap(p.y, p.y + p.h, f.y, f.y + f.h);
                if ox <= 1e-9 || oy <= 1e-9 {
                    continue;
                }
                if ox < 0.5 * f.w.min(p.w) {
                    // A side neighbour: keep a clearance.
                    if f.x + f.w / 2.0 >= p.x + p.w / 2.0 {
                        let right = f.x + f.w;
                        f.x = p.x + p.w + c;
                        f.w = (right - f.x).max(0.02);
                    } else {
                        f.w = (p.x - c - f.x).max(0.02);
                    }
                } else {
                    f.y = p.y + p.h;
                }
                changed = true;
            }
            if !changed {
                break;
            }
        }
        if f.y + f.h > shelf.height {
            f.h = (shelf.height - f.y).max(0.0);
        }
        if f.h > 0.005 && f.w > 0.005 {
            placed.push(f);
        }
    }
    let boxes = placed
        .iter()
        .map(|f| BoxSpec {
            id: f.id,
            x: f.x,
            y: f.y,
            w: f.w,
            h: f.h,
            d: cfg.depth_m.min(shelf.depth),
            mass: None,
        })
        .collect();
    Scene {
        format: SCENE_FORMAT_V1.to_owned(),
        id: id.to_owned(),
        case: 0,
        shelf,
        friction,
        boxes,
        targets: Vec::new(),
        envelope: None,
    }
}

/// The horizontal edges that touch are made one level: a box's bottom and the tops of the boxes
/// it rests on (those under it, overlapping it sideways by more than `min_overlap`, whose tops
/// are within `tol` of the highest such top and of its bottom), and the floor for a bottom
/// within `tol` of it. Joined edges form classes (union-find), each moved to the mean of its
/// observed edges (the floor's class to 0). Unlike [`level_edges`], edges that merely lie at
/// similar heights in different places stay apart, so a box resting on one support is not
/// lowered to the level of an unrelated neighbour.
pub fn level_contacts(faces: &[FaceRect], tol: f64, min_overlap: f64) -> Vec<FaceRect> {
    if tol <= 0.0 || faces.is_empty() {
        return faces.to_vec();
    }
    let classes = contact_classes(faces, tol, min_overlap);
    let level = classes.means(faces.iter().flat_map(|f| [f.y, f.y + f.h]));
    let mut out = faces.to_vec();
    for (i, f) in out.iter_mut().enumerate() {
        let (b, t) = (level[2 * i], level[2 * i + 1]);
        if t - b > 0.01 {
            f.y = b;
            f.h = t - b;
        }
    }
    out
}

/// Classes of joined edges (union-find over edge indices), as the levelling functions form
/// them; a class holding `fixed` is at 0 (the floor).
struct Classes {
    root: Vec<usize>,
    fixed: Option<usize>,
}

impl Classes {
    /// Each edge's class's mean of `values` (one per edge, in edge order; the fixed class 0).
    fn means(&self, values: impl IntoIterator<Item = f64>) -> Vec<f64> {
        let n = self.root.len();
        let (mut sum, mut count) = (vec![0.0; n], vec![0usize; n]);
        for (e, v) in values.into_iter().enumerate() {
            sum[self.root[e]] += v;
            count[self.root[e]] += 1;
        }
        (0..n)
            .map(|e| {
                let r = self.root[e];
                if Some(r) == self.fixed.map(|f| self.root[f]) {
                    0.0
                } else {
                    sum[r] / count[r].max(1) as f64
                }
            })
            .collect()
    }

    /// How many edges share `e`'s class (the fixed edge not counted).
    fn size(&self, e: usize) -> usize {
        let r = self.root[e];
        (0..self.root.len())
            .filter(|&k| self.root[k] == r && Some(k) != self.fixed)
            .count()
    }
}

fn find(p: &mut [usize], mut a: usize) -> usize {
    while p[a] != a {
        p[a] = p[p[a]];
        a = p[a];
    }
    a
}

/// [`level_contacts`]' classes: edge 2i is the bottom of face i, 2i + 1 its top, 2n the floor.
fn contact_classes(faces: &[FaceRect], tol: f64, min_overlap: f64) -> Classes {
    let n = faces.len();
    let floor = 2 * n;
    let mut parent: Vec<usize> = (0..=floor).collect();
    let union = |p: &mut Vec<usize>, a: usize, b: usize| {
        let (ra, rb) = (find(p, a), find(p, b));
        if ra != rb {
            // The floor stays a root so its class is recognisable.
            if rb == floor {
                p[ra] = rb;
            } else {
                p[rb] = ra;
            }
        }
    };
    for (i, f) in faces.iter().enumerate() {
        let under: Vec<(usize, f64)> = faces
            .iter()
            .enumerate()
            .filter(|(j, g)| {
                *j != i
                    && overlap(g.x, g.x + g.w, f.x, f.x + f.w) > min_overlap
                    && (g.y + g.h - f.y).abs() <= tol
                    && g.y < f.y
            })
            .map(|(j, g)| (j, g.y + g.h))
            .collect();
        let highest = under.iter().map(|u| u.1).fold(f64::NEG_INFINITY, f64::max);
        for &(j, top) in &under {
            if top >= highest - tol {
                union(&mut parent, 2 * i, 2 * j + 1);
            }
        }
        if f.y.abs() <= tol && (under.is_empty() || highest <= tol) {
            union(&mut parent, 2 * i, floor);
        }
    }
    let root = (0..=floor).map(|e| find(&mut parent, e)).collect();
    Classes {
        root,
        fixed: Some(floor),
    }
}

/// Side neighbours are made to touch: the right edge of a face and the left edge of a face to
/// its right that shares more than half the smaller height with it, seen within `tol` of each
/// other (gap or overlap), are joined (union-find, so a row of boxes pushed together becomes
/// one chain) and moved to the mean of their observed values. A face that would be left under
/// 1 cm wide keeps its edges. Boxes resting on each other share no height and are left alone.
pub fn level_sides(faces: &[FaceRect], tol: f64) -> Vec<FaceRect> {
    if tol <= 0.0 || faces.is_empty() {
        return faces.to_vec();
    }
    let classes = side_classes(faces, tol);
    let level = classes.means(faces.iter().flat_map(|f| [f.x, f.x + f.w]));
    let mut out = faces.to_vec();
    for (i, f) in out.iter_mut().enumerate() {
        if classes.size(2 * i) == 1 && classes.size(2 * i + 1) == 1 {
            continue; // joined to nothing
        }
        let (x0, x1) = (level[2 * i], level[2 * i + 1]);
        if x1 - x0 > 0.01 {
            f.x = x0;
            f.w = x1 - x0;
        }
    }
    out
}

/// [`level_sides`]' classes: edge 2i is the left of face i, 2i + 1 its right.
fn side_classes(faces: &[FaceRect], tol: f64) -> Classes {
    let n = faces.len();
    let mut parent: Vec<usize> = (0..2 * n).collect();
    for (i, a) in faces.iter().enumerate() {
        for (j, b) in faces.iter().enumerate() {
            if i == j {
                continue;
            }
            // b to the right of a, side by side: they share a good part of their height.
            let oy = overlap(a.y, a.y + a.h, b.y, b.y + b.h);
            let centre_right = b.x + b.w / 2.0 > a.x + a.w / 2.0;
            if centre_right && oy > 0.5 * a.h.min(b.h) && (b.x - (a.x + a.w)).abs() <= tol {
                let (ra, rb) = (find(&mut parent, 2 * i + 1), find(&mut parent, 2 * j));
                if ra != rb {
                    parent[rb] = ra;
                }
            }
        }
    }
    let root = (0..2 * n).map(|e| find(&mut parent, e)).collect();
    Classes { root, fixed: None }
}

/// Faces of a wall the camera could have seen as `faces` (each edge off by at most `noise_m`),
/// drawn for the twin to rehearse on, seeded. The edges [`rebuild_scene`] joins with `cfg`
/// (a box's bottom and the tops it rests on; side neighbours pushed together) move together,
/// one draw per joined class, uniform within what keeps every edge of the class within
/// `noise_m` of where it was seen; other edges move by up to ± `noise_m`; the floor stays.
/// So the wall drawn keeps the contacts the rebuild gives the faces and, unlike faces drawn
/// again around the faces seen ([`perturb_faces`] then a rebuild, which averages two draws'
/// errors at every contact and sets boxes down on each other's, up to twice the noise off),
/// lies within the noise of the sight on every edge that it can. Rebuild the result with
/// [`RebuildConfig::as_drawn`] (the joining is done). A face left under 1 cm keeps its edges.
pub fn vary_within_sight(
    faces: &[FaceRect],
    noise_m: f64,
    cfg: &RebuildConfig,
    seed: u64,
) -> Vec<FaceRect> {
    if noise_m <= 0.0 || faces.is_empty() {
        return faces.to_vec();
    }
    let mut rng = Pcg64Mcg::seed_from_u64(mix_seed(seed, 0x5197));
    let n = faces.len();
    let singles = |edges: usize| Classes {
        root: (0..edges).collect(),
        fixed: None,
    };
    let vertical = match cfg.levelling {
        Levelling::Contacts if cfg.snap_m > 0.0 => {
            contact_classes(faces, cfg.snap_m, cfg.min_support_m)
        }
        _ => singles(2 * n),
    };
    let sides = if cfg.side_join_m > 0.0 {
        side_classes(faces, cfg.side_join_m)
    } else {
        singles(2 * n)
    };
    let mut draw = |classes: &Classes, seen: &[f64]| -> Vec<f64> {
        let level = classes.means(seen.iter().copied());
        let fixed = classes.fixed.map(|f| classes.root[f]);
        // Per class: the shift that keeps each of its edges within the noise of its sight.
        let mut range: HashMap<usize, (f64, f64)> = HashMap::new();
        for (e, &v) in seen.iter().enumerate() {
            let r = range
                .entry(classes.root[e])
                .or_insert((f64::NEG_INFINITY, f64::INFINITY));
            r.0 = r.0.max(v - noise_m - level[e]);
            r.1 = r.1.min(v + noise_m - level[e]);
        }
        let mut shift: HashMap<usize, f64> = HashMap::new();
        (0..seen.len())
            .map(|e| {
                let r = classes.root[e];
                if Some(r) == fixed {
                    return 0.0;
                }
                let d = *shift.entry(r).or_insert_with(|| {
                    let (lo, hi) = range[&r];
                    if lo < hi {
                        rng.random_range(lo..=hi)
                    } else {
                        0.5 * (lo + hi)
                    }
                });
                level[e] + d
            })
            .collect()
    };
    let ys: Vec<f64> = faces.iter().flat_map(|f| [f.y, f.y + f.h]).collect();
    let xs: Vec<f64> = faces.iter().flat_map(|f| [f.x, f.x + f.w]).collect();
    let ys = draw(&vertical, &ys);
    let xs = draw(&sides, &xs);
    faces
        .iter()
        .enumerate()
        .map(|(i, f)| {
            let mut g = *f;
            let (y0, y1) = (ys[2 * i].max(0.0), ys[2 * i + 1]);
            if y1 - y0 > 0.01 {
                g.y = y0;
                g.h = y1 - y0;
            }
            let (x0, x1) = (xs[2 * i], xs[2 * i + 1]);
            if x1 - x0 > 0.01 {
                g.x = x0;
                g.w = x1 - x0;
            }
            g
        })
        .collect()
}

/// Horizontal edges (bottoms and tops) that lie within `tol` of each other are taken to be one
/// level and moved to its mean: two boxes of one size side by side are seen with tops a couple
/// of centimetres apart, and a box bridging them would otherwise rest on one and tilt onto the
/// other. Levels are formed greedily bottom-up and span at most `tol`; the floor (y = 0) is a
/// level of its own that edges within `tol` join.
pub fn level_edges(faces: &[FaceRect], tol: f64) -> Vec<FaceRect> {
    if tol <= 0.0 || faces.is_empty() {
        return faces.to_vec();
    }
    // (value, face index, is_top)
    let mut edges: Vec<(f64, usize, bool)> = Vec::with_capacity(2 * faces.len());
    for (i, f) in faces.iter().enumerate() {
        edges.push((f.y, i, false));
        edges.push((f.y + f.h, i, true));
    }
    edges.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut out = faces.to_vec();
    let mut bottoms = vec![0.0; faces.len()];
    let mut tops = vec![0.0; faces.len()];
    let mut k = 0;
    while k < edges.len() {
        let start = edges[k].0;
        let mut end = k;
        while end < edges.len() && edges[end].0 - start <= tol {
            end += 1;
        }
        let group = &edges[k..end];
        let level = if start <= tol {
            0.0
        } else {
            group.iter().map(|e| e.0).sum::<f64>() / group.len() as f64
        };
        for &(_, i, is_top) in group {
            if is_top {
                tops[i] = level;
            } else {
                bottoms[i] = level;
            }
        }
        k = end;
    }
    for (i, f) in out.iter_mut().enumerate() {
        if tops[i] - bottoms[i] > 0.01 {
            f.y = bottoms[i];
            f.h = tops[i] - bottoms[i];
        }
    }
    out
}

fn overlap(a0: f64, a1: f64, b0: f64, b1: f64) -> f64 {
    a1.min(b1) - a0.max(b0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::validate;

    fn f(id: u32, x: f64, y: f64, w: f64, h: f64) -> FaceRect {
        FaceRect { id, x, y, w, h }
    }

    const SHELF: Shelf = Shelf {
        width: 2.0,
        height: 2.0,
        depth: 0.6,
        side_walls: true,
    };

    #[test]
    fn noisy_faces_become_a_valid_touching_wall() {
        // A tower of two and a neighbour, seen with centimetre errors.
        let faces = [
            f(0, 0.108, 0.007, 0.395, 0.29),
            f(1, 0.495, -0.006, 0.41, 0.31),
            f(2, 0.15, 0.309, 0.31, 0.28),
        ];
        let s = rebuild_scene("t", &faces, SHELF, 0.5, &RebuildConfig::for_noise(0.01));
        validate(&s).unwrap();
        let b = |id: u32| *s.boxes.iter().find(|b| b.id == id).unwrap();
        assert_eq!(b(0).y, 0.0);
        assert_eq!(b(1).y, 0.0);
        assert!(
            (b(2).y - (b(0).y + b(0).h)).abs() < 1e-12,
            "set down on box 0"
        );
        // They overlap by 8 mm as seen: pushed together, meeting halfway.
        assert!(
            (b(1).x - (b(0).x + b(0).w)).abs() < 1e-12 && (b(1).x - 0.499).abs() < 1e-9,
            "side overlap removed: {:?} {:?}",
            b(0),
            b(1)
        );
    }

    #[test]
    fn a_real_gap_stays_a_gap() {
        let faces = [f(0, 0.1, 0.0, 0.4, 0.3), f(1, 0.1, 0.45, 0.4, 0.3)];
        let s = rebuild_scene("t", &faces, SHELF, 0.5, &RebuildConfig::for_noise(0.01));
        assert!((s.boxes[1].y - 0.45).abs() < 1e-12);
    }

    #[test]
    fn only_touching_edges_are_levelled() {
        // Box 2 rests on box 1 (top seen at 0.316, box 2's bottom at 0.334); box 0 stands apart
        // with its top seen at 0.300. Levelling every nearby edge groups 0.300 with 0.316 and
        // leaves box 2 hanging 2.6 cm above box 1; levelling contacts keeps 1 and 2 together
        // and leaves box 0 alone.
        let faces = [
            f(0, 0.10, 0.0, 0.30, 0.300),
            f(1, 0.60, 0.0, 0.30, 0.316),
            f(2, 0.62, 0.334, 0.25, 0.30),
        ];
        let e = level_edges(&faces, 0.022);
        assert!(
            e[2].y - (e[1].y + e[1].h) > 0.022,
            "the failure this prevents"
        );
        let l = level_contacts(&faces, 0.022, 0.02);
        assert!((l[1].y + l[1].h - l[2].y).abs() < 1e-12, "1 and 2 touch");
        assert!(
            (l[2].y - 0.325).abs() < 1e-9,
            "at the mean of the joined edges"
        );
        assert!((l[0].y + l[0].h - 0.300).abs() < 1e-12, "box 0 untouched");
        assert!(l[0].y == 0.0 && l[1].y == 0.0, "floor stays at 0");
        let s = rebuild_scene("t", &faces, SHELF, 0.5, &RebuildConfig::for_noise(0.01));
        let b = |id: u32| *s.boxes.iter().find(|b| b.id == id).unwrap();
        assert!((b(2).y - (b(1).y + b(1).h)).abs() < 1e-12);
    }

    #[test]
    fn a_sliver_of_overlap_is_not_a_support() {
        // Box 1 stands beside box 0 (4 mm apart in truth) on box 2; noise makes it overlap
        // box 0 by 7 mm. It must not hang on box 0's corner: it is narrowed to a clearance.
        let faces = [
            f(0, 0.10, 0.0, 0.40, 0.40),
            f(2, 0.60, 0.0, 0.40, 0.40),
            f(1, 0.493, 0.40, 0.40, 0.30),
        ];
        let s = rebuild_scene("t", &faces, SHELF, 0.5, &RebuildConfig::for_noise(0.01));
        validate(&s).unwrap();
        let b = |id: u32| *s.boxes.iter().find(|b| b.id == id).unwrap();
        assert!(
            b(1).x >= 0.5 + 0.004 - 1e-12,
            "narrowed off box 0: {:?}",
            b(1)
        );
        assert!((b(1).y - 0.40).abs() < 1e-12);
        let g = crate::SupportGraph::from_scene(&s);
        let carried: Vec<u32> = g
            .supports_of(1)
            .iter()
            .filter_map(|(s, _)| match s {
                crate::support::Support::Box(id) => Some(*id),
                _ => None,
            })
            .collect();
        assert_eq!(carried, vec![2]);
    }

    #[test]
    fn neighbours_seen_within_the_tolerance_are_pushed_together() {
        // A row of three pushed together, seen with a 12 mm gap and a 9 mm overlap; a fourth
        // 5 cm away; a box resting on the first (shares no height with it).
        let faces = [
            f(0, 0.100, 0.0, 0.300, 0.30),
            f(1, 0.412, 0.0, 0.300, 0.25),
            f(2, 0.703, 0.0, 0.200, 0.28),
            f(3, 0.953, 0.0, 0.200, 0.28),
            f(4, 0.150, 0.30, 0.200, 0.20),
        ];
        let l = level_sides(&faces, 0.02);
        let right = |g: &FaceRect| g.x + g.w;
        assert!((right(&l[0]) - l[1].x).abs() < 1e-12, "0 and 1 touch");
        assert!((right(&l[1]) - l[2].x).abs() < 1e-12, "1 and 2 touch");
        assert!(
            (l[1].x - 0.406).abs() < 1e-9,
            "at the mean of 0.400 and 0.412"
        );
        assert!(
            (right(&l[1]) - 0.7075).abs() < 1e-9,
            "at the mean of 0.712 and 0.703"
        );
        assert_eq!(l[3], faces[3], "5 cm away stays");
        assert_eq!(l[4], faces[4], "resting on a box is not beside it");
        assert_eq!(l[0].x, 0.100, "outer edges stay");
        // The rebuilt wall keeps them touching (no clearance pushed in) and valid.
        let s = rebuild_scene("t", &faces, SHELF, 0.5, &RebuildConfig::for_noise(0.01));
        validate(&s).unwrap();
        let b = |id: u32| *s.boxes.iter().find(|b| b.id == id).unwrap();
        assert!(
            (b(0).x + b(0).w - b(1).x).abs() < 1e-9,
            "{:?} {:?}",
            b(0),
            b(1)
        );
        assert!((b(1).x + b(1).w - b(2).x).abs() < 1e-9);
        assert!(b(3).x - (b(2).x + b(2).w) > 0.04);
        // Without joining, the 9 mm overlap is narrowed to a 4 mm clearance.
        let apart = RebuildConfig {
            side_join_m: 0.0,
            ..RebuildConfig::for_noise(0.01)
        };
        let s = rebuild_scene("t", &faces, SHELF, 0.5, &apart);
        let b = |id: u32| *s.boxes.iter().find(|b| b.id == id).unwrap();
        assert!((b(2).x - (b(1).x + b(1).w) - 0.004).abs() < 1e-9);
    }

    #[test]
    fn perturbation_is_bounded_and_seeded() {
        let faces = [f(0, 0.1, 0.0, 0.4, 0.3)];
        let a = perturb_faces(&faces, 0.01, 3);
        assert_eq!(a, perturb_faces(&faces, 0.01, 3));
        assert_ne!(a, perturb_faces(&faces, 0.01, 4));
        assert!((a[0].x - 0.1).abs() <= 0.01 && (a[0].x + a[0].w - 0.5).abs() <= 0.01);
        assert!((a[0].y).abs() <= 0.01 && (a[0].y + a[0].h - 0.3).abs() <= 0.01);
        assert_eq!(perturb_faces(&faces, 0.0, 3), faces.to_vec());
    }

    /// Walls drawn within the sight: on a wall whose every contact the rebuild joins is a true
    /// contact (two columns of three pushed together, a box bridging them, a lone box 10 cm
    /// away, all clear of the shelf's sides), the truth itself shows that each joined class can
    /// move so that all its edges stay within the noise of the sight; so every edge drawn must,
    /// and every contact the rebuilt sight has must be kept. Faces drawn again around the sight
    /// and rebuilt (the old way) end more than the noise off.
    #[test]
    fn walls_drawn_within_the_sight_stay_within_it_and_keep_its_contacts() {
        let n = 0.01;
        let mut truth = Vec::new();
        for (c, x) in [0.30, 0.70].into_iter().enumerate() {
            for r in 0..3 {
                truth.push(f(10 * c as u32 + r, x, 0.25 * r as f64, 0.40, 0.25));
            }
        }
        truth.push(f(30, 0.40, 0.75, 0.60, 0.20));
        truth.push(f(40, 1.20, 0.0, 0.30, 0.35));
        let cfg = RebuildConfig::for_noise(n);
        let within = |a: &[f64; 4], b: &FaceRect, what: &str| {
            let e = [b.x, b.x + b.w, b.y, b.y + b.h];
            for (k, (u, v)) in a.iter().zip(e).enumerate() {
                assert!(
                    (u - v).abs() <= n + 1e-9,
                    "{what}: edge {k}: {u} vs sight {v}"
                );
            }
        };
        let supports = |s: &Scene| -> Vec<(u32, Vec<crate::support::Support>)> {
            let g = crate::SupportGraph::from_scene(s);
            let mut v: Vec<(u32, Vec<crate::support::Support>)> = s
                .boxes
                .iter()
                .map(|b| {
                    let on = g.supports_of(b.id).into_iter();
                    // Supports as the rebuild counts them: wider than `min_support_m` (a
                    // narrower overlap at two columns' meeting is a corner, not a support).
                    let on = on.filter(|c| c.1.length() > cfg.min_support_m);
                    let mut on: Vec<_> = on.map(|c| c.0).collect();
                    on.sort_by_key(|s| format!("{s:?}"));
                    (b.id, on)
                })
                .collect();
            v.sort_by_key(|p| p.0);
            v
        };
        let mut old_off = 0.0f64;
        for seed in 0..40 {
            let sight = perturb_faces(&truth, n, seed);
            let seen = rebuild_scene("t", &sight, SHELF, 0.5, &cfg);
            let d0 = vary_within_sight(&sight, n, &cfg, 0);
            assert_eq!(d0, vary_within_sight(&sight, n, &cfg, 0), "seeded");
            assert_ne!(d0, vary_within_sight(&sight, n, &cfg, 1));
            for k in 0..4 {
                let drawn = vary_within_sight(&sight, n, &cfg, k);
                let v = rebuild_scene("t", &drawn, SHELF, 0.5, &cfg.as_drawn());
                validate(&v).unwrap();
                assert_eq!(v.boxes.len(), truth.len());
                for (d, s) in drawn.iter().zip(&sight) {
                    let what = format!("seed {seed} k {k} box {}", d.id);
                    within(&[d.x, d.x + d.w, d.y, d.y + d.h], s, &what);
                }
                // The rebuild sets nothing down (the joined edges meet) and narrows a box only
                // off a neighbour's corner it overlaps, where two contacts at different
                // levels meet (a clearance from its edge): every other edge stays drawn.
                for b in &v.boxes {
                    let d = drawn.iter().find(|d| d.id == b.id).unwrap();
                    assert!(
                        (b.y - d.y).abs() < 1e-12 && (b.h - d.h).abs() < 1e-12,
                        "seed {seed} k {k} box {}: {:?} drawn {:?}",
                        b.id,
                        (b.y, b.h),
                        (d.y, d.h)
                    );
                    let at_corner = |e: f64| {
                        v.boxes.iter().any(|o| {
                            o.id != b.id
                                && [o.x, o.x + o.w]
                                    .iter()
                                    .any(|oe| ((e - oe).abs() - cfg.clearance_m).abs() < 1e-9)
                        })
                    };
                    for (got, want) in [(b.x, d.x), (b.x + b.w, d.x + d.w)] {
                        assert!(
                            (got - want).abs() < 1e-12 || at_corner(got),
                            "seed {seed} k {k} box {}: {got} drawn {want}",
                            b.id
                        );
                    }
                }
                assert_eq!(
                    supports(&v),
                    supports(&seen),
                    "seed {seed} k {k}: contacts kept"
                );
                // The old draw, for contrast.
                let old = rebuild_scene("t", &perturb_faces(&sight, n, k), SHELF, 0.5, &cfg);
                for b in &old.boxes {
                    let s = sight.iter().find(|s| s.id == b.id).unwrap();
                    for (u, v) in [
                        (b.x, s.x),
                        (b.x + b.w, s.x + s.w),
                        (b.y, s.y),
                        (b.y + b.h, s.y + s.h),
                    ] {
                        old_off = old_off.max((u - v).abs());
                    }
                }
            }
        }
        assert!(old_off > 1.5 * n, "the failure this prevents: {old_off}");
        assert_eq!(
            vary_within_sight(&truth, 0.0, &cfg, 3),
            truth,
            "seen exactly"
        );
    }
}
