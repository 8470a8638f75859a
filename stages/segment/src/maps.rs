//! The learned segmenter's output contract, at ¼ of the frame's resolution: each cell of the
//! map is background, the interior of one front face, or a seam (a cell where faces meet, or a
//! face meets what is not one). [`maps_of_ids`] makes the training targets from a frame's
//! front-face ids; [`faces_of_maps`] turns a map (the network's, or the targets) back into
//! faces on the shelf plane: each 4-connected group of interior cells is one face, its cell box
//! grown by half a cell each side (the true edge lies inside the seam around it), mapped onto
//! the front plane through the camera — the seed that [`crate::refine`] moves onto the image.

use stackpick_capture::Camera;
use stackpick_schemas::FaceRect;

/// Pixels of the network's input per map cell along each axis (its stem's stride).
pub const NET_STRIDE: u32 = 4;

/// A map cell's class.
pub const BACKGROUND: u8 = 0;
pub const INTERIOR: u8 = 1;
pub const SEAM: u8 = 2;

/// The classes of a `w` × `h` frame's ids (box id + 1 per pixel, 0: none) in cells of
/// `stride` × `stride` frame pixels: a cell wholly of one face, with a pixel around it, is its
/// interior; wholly of none, background; anything else seam. A partial cell at the right or
/// bottom border is left out.
/// Returns the map's width, height and cells (row-major).
pub fn maps_of_ids(ids: &[u16], w: u32, h: u32, stride: u32) -> (u32, u32, Vec<u8>) {
    let s = stride;
    let (mw, mh) = (w / s, h / s);
    let mut out = vec![BACKGROUND; (mw * mh) as usize];
    for j in 0..mh {
        for i in 0..mw {
            let mut first = None;
            let mut mixed = false;
            // The cell and a pixel around it: two faces that meet on a cell's border still get
            // a seam between their interiors.
            let (v0, v1) = ((j * s).saturating_sub(1), ((j + 1) * s + 1).min(h));
            let (u0, u1) = ((i * s).saturating_sub(1), ((i + 1) * s + 1).min(w));
            for v in v0..v1 {
                for u in u0..u1 {
                    let id = ids[(v * w + u) as usize];
                    match first {
                        None => first = Some(id),
                        Some(f) if f != id => mixed = true,
                        _ => {}
                    }
                }
            }
            out[(j * mw + i) as usize] = match (first, mixed) {
                (_, true) => SEAM,
                (Some(0) | None, false) => BACKGROUND,
                (Some(_), false) => INTERIOR,
            };
        }
    }
    (mw, mh, out)
}

/// A 4-connected group of interior cells: its cell box (inclusive) and its cells (indices).
#[derive(Debug, Clone, PartialEq)]
pub struct Group {
    pub c0: u32,
    pub r0: u32,
    pub c1: u32,
    pub r1: u32,
    pub cells: Vec<usize>,
}

/// The 4-connected groups of interior cells of a `mw` × `mh` map, in the order found; groups
/// of fewer than `min_cells` cells are noise and left out.
pub fn groups_of_maps(cells: &[u8], (mw, mh): (u32, u32), min_cells: usize) -> Vec<Group> {
    let mut seen = vec![false; cells.len()];
    let mut groups = Vec::new();
    for start in 0..cells.len() {
        if seen[start] || cells[start] != INTERIOR {
            continue;
        }
        let mut g = Group {
            c0: u32::MAX,
            r0: u32::MAX,
            c1: 0,
            r1: 0,
            cells: Vec::new(),
        };
        let mut stack = vec![start];
        seen[start] = true;
        while let Some(k) = stack.pop() {
            let (i, j) = (k as u32 % mw, k as u32 / mw);
            g.cells.push(k);
            (g.c0, g.r0, g.c1, g.r1) = (g.c0.min(i), g.r0.min(j), g.c1.max(i), g.r1.max(j));
            let mut push = |ii: u32, jj: u32| {
                let kk = (jj * mw + ii) as usize;
                if !seen[kk] && cells[kk] == INTERIOR {
                    seen[kk] = true;
                    stack.push(kk);
                }
            };
            if i > 0 {
                push(i - 1, j);
            }
            if i + 1 < mw {
                push(i + 1, j);
            }
            if j > 0 {
                push(i, j - 1);
            }
            if j + 1 < mh {
                push(i, j + 1);
            }
        }
        if g.cells.len() >= min_cells {
            groups.push(g);
        }
    }
    groups
}

impl Group {
    /// Share of its cell box that its cells fill (1 for a rectangle).
    pub fn fill(&self) -> f64 {
        let area = (self.c1 - self.c0 + 1) * (self.r1 - self.r0 + 1);
        self.cells.len() as f64 / f64::from(area)
    }

    fn of_cells(cells: Vec<usize>, mw: u32) -> Self {
        let mut g = Group {
            c0: u32::MAX,
            r0: u32::MAX,
            c1: 0,
            r1: 0,
            cells,
        };
        for &k in &g.cells {
            let (i, j) = (k as u32 % mw, k as u32 / mw);
            (g.c0, g.r0, g.c1, g.r1) = (g.c0.min(i), g.r0.min(j), g.c1.max(i), g.r1.max(j));
        }
        g
    }
}

/// Groups parted where they are joined by a bridge at most two cells wide (a seam the
/// network drew with a gap): a group's **core** is its cells whose four neighbours are all in
/// it; where the core falls into two or more 4-connected parts of at least `min_core` cells,
/// the group is parted among them, each of its other cells going to the part it reaches first
/// through the group (breadth first from every part at once, ties to the part found first).
/// A group with fewer than two such parts (a small or narrow face has no core at all) stays
/// whole. `min_core` 0 parts nothing.
pub fn split_bridges(groups: Vec<Group>, (mw, mh): (u32, u32), min_core: usize) -> Vec<Group> {
    if min_core == 0 {
        return groups;
    }
    let n = (mw * mh) as usize;
    // Which group each cell is in (usize::MAX: none).
    let mut owner = vec![usize::MAX; n];
    for (gi, g) in groups.iter().enumerate() {
        for &k in &g.cells {
            owner[k] = gi;
        }
    }
    let neighbours = |k: usize| {
        let (i, j) = (k as u32 % mw, k as u32 / mw);
        let mut out = [None; 4];
        if i > 0 {
            out[0] = Some(k - 1);
        }
        if i + 1 < mw {
            out[1] = Some(k + 1);
        }
        if j > 0 {
            out[2] = Some(k - mw as usize);
        }
        if j + 1 < mh {
            out[3] = Some(k + mw as usize);
        }
        out
    };
    let mut out = Vec::new();
    for (gi, g) in groups.into_iter().enumerate() {
        let in_g = |k: usize| owner[k] == gi;
        let core: Vec<usize> = g
            .cells
            .iter()
            .copied()
            .filter(|&k| neighbours(k).iter().all(|m| m.is_some_and(in_g)))
            .collect();
        // The core's 4-connected parts of at least min_core cells.
        let mut part = std::collections::HashMap::<usize, usize>::new();
        let mut parts = 0usize;
        let is_core: std::collections::HashSet<usize> = core.iter().copied().collect();
        let mut labelled = std::collections::HashSet::new();
        for &c in &core {
            if labelled.contains(&c) {
                continue;
            }
            let mut comp = vec![c];
            labelled.insert(c);
            let mut i = 0;
            while i < comp.len() {
                for m in neighbours(comp[i]).into_iter().flatten() {
                    if is_core.contains(&m) && labelled.insert(m) {
                        comp.push(m);
                    }
                }
                i += 1;
            }
            if comp.len() >= min_core {
                for k in comp {
                    part.insert(k, parts);
                }
                parts += 1;
            }
        }
        if parts < 2 {
            out.push(g);
            continue;
        }
        // Breadth first from every part at once, in the order the parts were found.
        let mut queue: std::collections::VecDeque<usize> = core
            .iter()
            .copied()
            .filter(|k| part.contains_key(k))
            .collect();
        while let Some(k) = queue.pop_front() {
            let p = part[&k];
            for m in neighbours(k).into_iter().flatten() {
                if in_g(m) && !part.contains_key(&m) {
                    part.insert(m, p);
                    queue.push_back(m);
                }
            }
        }
        let mut cells = vec![Vec::new(); parts];
        for &k in &g.cells {
            cells[part[&k]].push(k);
        }
        out.extend(cells.into_iter().map(|c| Group::of_cells(c, mw)));
    }
    out
}

/// Groups whose cell box lies inside another group's (a label or a print ringed by seams the
/// network drew inside a face: front faces do not overlap, so a face inside a face is a piece
/// of it) left out.
pub fn drop_nested(groups: Vec<Group>) -> Vec<Group> {
    let inside = |a: &Group, b: &Group| {
        a.c0 >= b.c0
            && a.c1 <= b.c1
            && a.r0 >= b.r0
            && a.r1 <= b.r1
            && a.cells.len() < b.cells.len()
    };
    let keep: Vec<bool> = groups
        .iter()
        .map(|g| !groups.iter().any(|o| inside(g, o)))
        .collect();
    groups
        .into_iter()
        .zip(keep)
        .filter_map(|(g, k)| k.then_some(g))
        .collect()
}

/// Whether `(min_share, min_p)` are settings [`cut_at_seam_lines`] can use: a share above 0
/// (above 1 cuts nothing) and a probability within 0..1.
pub fn check_seam_lines((min_share, min_p): (f64, f32)) -> Result<(), String> {
    if min_share > 0.0 && (0.0..=1.0).contains(&min_p) {
        Ok(())
    } else {
        Err(format!(
            "[{min_share}, {min_p}]: the share must be > 0 and P within 0..1"
        ))
    }
}

/// Groups cut along a line the network drew as a seam across them: a row (or column) strictly
/// inside a group's cell box where, over the box's whole width (height), at least `min_share`
/// of the cells are seam cells of the map or cells of the group the network gave P(seam) ≥
/// `min_p` (`seam`), is where two faces the map joined meet; the group is cut there (the line's
/// cells left out), both parts at least `min_cells`, the line with the largest share first, and
/// the parts again (at most 8 deep). `min_share` above 1 cuts nothing.
pub fn cut_at_seam_lines(
    groups: Vec<Group>,
    classes: &[u8],
    mw: u32,
    seam: &[f32],
    (min_share, min_p): (f64, f32),
    min_cells: usize,
) -> Vec<Group> {
    let mut out = Vec::new();
    let mut todo: Vec<(Group, u32)> = groups.into_iter().map(|g| (g, 0)).collect();
    while let Some((g, depth)) = todo.pop() {
        let in_g: std::collections::HashSet<usize> = g.cells.iter().copied().collect();
        let seamy = |k: usize| {
            classes[k] == SEAM || (in_g.contains(&k) && seam.get(k).is_some_and(|p| *p >= min_p))
        };
        let mut best: Option<(f64, bool, u32)> = None;
        for (rows, lo, hi, span) in [
            (true, g.r0, g.r1, (g.c0, g.c1)),
            (false, g.c0, g.c1, (g.r0, g.r1)),
        ] {
            for line in lo + 1..hi {
                let n = span.1 - span.0 + 1;
                let hits = (span.0..=span.1)
                    .filter(|&t| {
                        let (i, j) = if rows { (t, line) } else { (line, t) };
                        seamy((j * mw + i) as usize)
                    })
                    .count();
                let share = hits as f64 / f64::from(n);
                if share >= min_share && best.is_none_or(|b| share > b.0) {
                    best = Some((share, rows, line));
                }
            }
        }
        let parts = best.filter(|_| depth < 8).and_then(|(_, rows, line)| {
            let at = |k: usize| {
                let (i, j) = (k as u32 % mw, k as u32 / mw);
                if rows { j } else { i }
            };
            let a: Vec<usize> = g.cells.iter().copied().filter(|&k| at(k) < line).collect();
            let b: Vec<usize> = g.cells.iter().copied().filter(|&k| at(k) > line).collect();
            (a.len() >= min_cells && b.len() >= min_cells).then_some((a, b))
        });
        match parts {
            Some((a, b)) => {
                todo.push((Group::of_cells(b, mw), depth + 1));
                todo.push((Group::of_cells(a, mw), depth + 1));
            }
            None => out.push(g),
        }
    }
    out
}

/// Groups cut into rectangles: front faces are rectangles, so a group that fills less than
/// `min_fill` of its cell box (an L where a box and the one on it merged across a faint seam)
/// is cut along the row or column that makes its parts fill their boxes best, both parts at
/// least `min_cells`, as long as a cut raises the fill by at least 0.1; the parts likewise.
/// An L can be cut two ways into rectangles: of the cuts within 0.02 of the best fill, the one
/// along which the network saw most seam (`seam`: P(seam) per cell) is taken. A group is cut
/// at most 8 times deep (more than any wall's faces need; deeper parts are kept as they are).
/// `min_fill` 0 cuts nothing.
pub fn split_groups(
    groups: Vec<Group>,
    mw: u32,
    min_fill: f64,
    min_cells: usize,
    seam: &[f32],
) -> Vec<Group> {
    let mut out = Vec::new();
    let mut todo: Vec<(Group, u32)> = groups.into_iter().map(|g| (g, 0)).collect();
    while let Some((g, depth)) = todo.pop() {
        match (g.fill() < min_fill && depth < 8)
            .then(|| best_cut(&g, mw, min_cells, seam))
            .flatten()
        {
            Some((a, b)) => {
                todo.push((b, depth + 1));
                todo.push((a, depth + 1));
            }
            None => out.push(g),
        }
    }
    out
}

/// The cut of `g` (between two rows or two columns) whose parts fill their cell boxes best.
fn best_cut(g: &Group, mw: u32, min_cells: usize, seam: &[f32]) -> Option<(Group, Group)> {
    let at = |k: usize| (k as u32 % mw, k as u32 / mw);
    // (fill, mean P(seam) on the two lines of cells beside the cut, rows?, cut)
    let mut cuts: Vec<(f64, f64, bool, u32)> = Vec::new();
    for (rows, lo, hi) in [(true, g.r0, g.r1), (false, g.c0, g.c1)] {
        for cut in lo..hi {
            let (mut a, mut b) = ([u32::MAX, u32::MAX, 0, 0, 0], [u32::MAX, u32::MAX, 0, 0, 0]);
            let (mut on, mut n_on) = (0.0f64, 0u32);
            for &k in &g.cells {
                let (i, j) = at(k);
                let line = if rows { j } else { i };
                if line == cut || line == cut + 1 {
                    on += f64::from(seam.get(k).copied().unwrap_or(0.0));
                    n_on += 1;
                }
                let side = if rows { j <= cut } else { i <= cut };
                let p = if side { &mut a } else { &mut b };
                (p[0], p[1], p[2], p[3]) = (p[0].min(i), p[1].min(j), p[2].max(i), p[3].max(j));
                p[4] += 1;
            }
            if (a[4] as usize) < min_cells || (b[4] as usize) < min_cells {
                continue;
            }
            let area = |p: &[u32; 5]| f64::from((p[2] - p[0] + 1) * (p[3] - p[1] + 1));
            let fill = g.cells.len() as f64 / (area(&a) + area(&b));
            cuts.push((fill, on / f64::from(n_on.max(1)), rows, cut));
        }
    }
    let top = cuts.iter().map(|c| c.0).fold(f64::NEG_INFINITY, f64::max);
    if top < g.fill() + 0.1 {
        return None;
    }
    let &(_, _, rows, cut) = cuts
        .iter()
        .filter(|c| c.0 >= top - 0.02)
        .max_by(|x, y| x.1.total_cmp(&y.1))?;
    let (a, b): (Vec<usize>, Vec<usize>) = g.cells.iter().partition(|&&k| {
        let (i, j) = at(k);
        if rows { j <= cut } else { i <= cut }
    });
    Some((Group::of_cells(a, mw), Group::of_cells(b, mw)))
}

/// A group's face on the shelf plane through `cam` (cells of `stride` frame pixels): its cell
/// box grown by half a cell into the seam around it; None where the camera does not see the
/// plane there.
pub fn rect_of_group(g: &Group, stride: u32, cam: &Camera) -> Option<FaceRect> {
    let s = f64::from(stride);
    let (u0, v0) = (f64::from(g.c0) * s - s / 2.0, f64::from(g.r0) * s - s / 2.0);
    let (u1, v1) = (
        f64::from(g.c1 + 1) * s + s / 2.0,
        f64::from(g.r1 + 1) * s + s / 2.0,
    );
    let (um, vm) = ((u0 + u1) / 2.0, (v0 + v1) / 2.0);
    let (xl, _) = cam.unproject_front(u0, vm)?;
    let (xr, _) = cam.unproject_front(u1, vm)?;
    let (_, yt) = cam.unproject_front(um, v0)?;
    let (_, yb) = cam.unproject_front(um, v1)?;
    Some(FaceRect {
        id: 0,
        x: xl,
        y: yb,
        w: xr - xl,
        h: yt - yb,
    })
}

/// The faces of a map of cells of `stride` frame pixels: one per group of
/// [`groups_of_maps`] (ids numbered in the order found), on the shelf plane through `cam`.
pub fn faces_of_maps(
    cells: &[u8],
    map: (u32, u32),
    stride: u32,
    cam: &Camera,
    min_cells: usize,
) -> Vec<FaceRect> {
    let mut faces = Vec::new();
    for g in groups_of_maps(cells, map, min_cells) {
        if let Some(mut f) = rect_of_group(&g, stride, cam) {
            f.id = faces.len() as u32;
            faces.push(f);
        }
    }
    faces
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::refine::{RefineConfig, refine_face};
    use crate::score::score_frame;
    use stackpick_capture::aisle::{Look, aisle_camera, render_aisle};
    use stackpick_twin::{PhysicsConfig, complement_faces, generate_scene, generate_skyline};

    /// Hand-made: a box (rows 0–3, columns 0–9) and one on it (rows 4–9, columns 0–3) seen as
    /// one L-shaped group come apart at the row where they meet (the network's faint seam is
    /// there; cut at column 3 the parts would be rectangles too, so the seam decides); a
    /// rectangle with a hole (a label) stays whole; with `min_fill` 0 nothing is cut.
    /// Two blocks joined by a bridge one or two cells wide are parted, every cell kept and
    /// the bridge's cells going to the block they touch first; a block with a notch, a
    /// bridge three cells wide, a face with no core (2 × 2, or 2 cells wide) and `min_core`
    /// 0 stay whole.
    #[test]
    fn groups_joined_by_a_narrow_bridge_are_parted() {
        let (mw, mh) = (20u32, 10u32);
        let map_of = |cells: &[(u32, u32)]| {
            let mut m = vec![BACKGROUND; (mw * mh) as usize];
            for &(i, j) in cells {
                m[(j * mw + i) as usize] = INTERIOR;
            }
            m
        };
        let block = |c0: u32, r0: u32, w: u32, h: u32| {
            (c0..c0 + w).flat_map(move |i| (r0..r0 + h).map(move |j| (i, j)))
        };
        let parted = |cells: Vec<(u32, u32)>, min_core: usize| {
            let m = map_of(&cells);
            let g = groups_of_maps(&m, (mw, mh), 1);
            assert_eq!(g.len(), 1, "one group to start with");
            let mut out = split_bridges(g, (mw, mh), min_core);
            out.sort_by_key(|g| g.c0);
            let total: usize = out.iter().map(|g| g.cells.len()).sum();
            assert_eq!(total, cells.len(), "every cell kept");
            out.iter()
                .map(|g| (g.c0, g.c1, g.r0, g.r1))
                .collect::<Vec<_>>()
        };
        for width in [1u32, 2] {
            // Blocks at columns 1–6 and 9–14, rows 1–6; the bridge over columns 7–8.
            let cells: Vec<_> = block(1, 1, 6, 6)
                .chain(block(9, 1, 6, 6))
                .chain(block(7, 3, 2, width))
                .collect();
            assert_eq!(
                parted(cells.clone(), 4),
                vec![(1, 7, 1, 6), (8, 14, 1, 6)],
                "bridge {width} wide"
            );
            assert_eq!(parted(cells, 0), vec![(1, 14, 1, 6)]);
        }
        let wide: Vec<_> = block(1, 1, 6, 6)
            .chain(block(9, 1, 6, 6))
            .chain(block(7, 2, 2, 3))
            .collect();
        assert_eq!(parted(wide, 4), vec![(1, 14, 1, 6)]);
        let mut notched: Vec<_> = block(1, 1, 8, 6).collect();
        notched.retain(|&(i, j)| !(i == 4 && j <= 3));
        assert_eq!(parted(notched, 4), vec![(1, 8, 1, 6)]);
        assert_eq!(parted(block(3, 3, 2, 2).collect(), 1), vec![(3, 4, 3, 4)]);
        assert_eq!(parted(block(3, 1, 2, 8).collect(), 1), vec![(3, 4, 1, 8)]);
    }

    /// A group inside another's box (a label ringed by seams inside a face) is left out; side
    /// by side groups and a group in the bend of an L (not inside its box) are kept.
    #[test]
    fn a_group_inside_a_face_is_left_out() {
        let g = |c0, r0, c1, r1, n| Group {
            c0,
            r0,
            c1,
            r1,
            cells: (0..n).collect(),
        };
        let face = g(0, 0, 9, 9, 80);
        let label = g(3, 3, 5, 5, 9);
        let beside = g(10, 0, 14, 9, 50);
        let kept = drop_nested(vec![face.clone(), label, beside.clone()]);
        assert_eq!(kept, vec![face, beside]);
    }

    /// Two faces the map joined (a 12 × 6 block of interior cells) are cut at the column
    /// where the network's P(seam) runs across the block (or where seam cells run across its
    /// box), the column's cells left out; a line of high P(seam) over only half the block, or
    /// one at the block's border, cuts nothing; parts under `min_cells` are not made.
    #[test]
    fn groups_are_cut_where_a_seam_line_runs_across_them() {
        let (mw, mh) = (16u32, 8u32);
        let mut classes = vec![BACKGROUND; (mw * mh) as usize];
        for j in 1..7 {
            for i in 1..13 {
                classes[(j * mw + i) as usize] = INTERIOR;
            }
        }
        let groups = || groups_of_maps(&classes, (mw, mh), 1);
        let mut seam = vec![0.0f32; classes.len()];
        for j in 1..7 {
            seam[(j * mw + 6) as usize] = 0.4;
        }
        let boxes = |gs: Vec<Group>| {
            let mut b: Vec<_> = gs.iter().map(|g| (g.c0, g.c1, g.r0, g.r1)).collect();
            b.sort();
            b
        };
        let cut = |s: &[f32], lines: (f64, f32), min_cells: usize| {
            boxes(cut_at_seam_lines(
                groups(),
                &classes,
                mw,
                s,
                lines,
                min_cells,
            ))
        };
        assert_eq!(cut(&seam, (0.8, 0.3), 4), vec![(1, 5, 1, 6), (7, 12, 1, 6)]);
        let whole = vec![(1, 12, 1, 6)];
        assert_eq!(cut(&seam, (1.1, 0.3), 4), whole, "share above 1");
        assert_eq!(cut(&seam, (0.8, 0.5), 4), whole, "P(seam) under min_p");
        assert_eq!(cut(&seam, (0.8, 0.3), 40), whole, "parts too small");
        let mut half = vec![0.0f32; classes.len()];
        let mut border = vec![0.0f32; classes.len()];
        for j in 1..7 {
            border[(j * mw + 1) as usize] = 0.9;
            if j < 4 {
                half[(j * mw + 6) as usize] = 0.9;
            }
        }
        for s in [&half, &border] {
            assert_eq!(cut(s, (0.8, 0.3), 4), whole);
        }
        assert!(check_seam_lines((0.8, 0.3)).is_ok());
        assert!(check_seam_lines((0.0, 0.3)).is_err());
        assert!(check_seam_lines((0.8, 1.5)).is_err());
    }

    #[test]
    fn an_l_shaped_group_is_cut_into_its_two_rectangles() {
        let mw = 12u32;
        let mut cells = vec![BACKGROUND; (mw * 12) as usize];
        for j in 0..10u32 {
            for i in 0..10u32 {
                if j < 4 || i < 4 {
                    cells[(j * mw + i) as usize] = INTERIOR;
                }
            }
        }
        let groups = groups_of_maps(&cells, (mw, 12), 1);
        assert_eq!(groups.len(), 1);
        assert!((groups[0].fill() - 64.0 / 100.0).abs() < 1e-12);
        let mut seam = vec![0.05f32; cells.len()];
        for i in 0..4 {
            seam[(3 * mw + i) as usize] = 0.4;
            seam[(4 * mw + i) as usize] = 0.4;
        }
        let boxes_of = |seam: &[f32]| {
            let mut parts = split_groups(groups.clone(), mw, 0.85, 4, seam);
            parts.sort_by_key(|g| (g.r0, g.c0));
            parts
                .iter()
                .map(|g| [g.c0, g.r0, g.c1, g.r1])
                .collect::<Vec<[u32; 4]>>()
        };
        assert_eq!(boxes_of(&seam), vec![[0, 0, 9, 3], [0, 4, 3, 9]]);
        // With the seam seen down column 3/4 instead, the other cut.
        let mut seam = vec![0.05f32; cells.len()];
        for j in 0..4 {
            seam[(j * mw + 3) as usize] = 0.4;
            seam[(j * mw + 4) as usize] = 0.4;
        }
        assert_eq!(boxes_of(&seam), vec![[0, 0, 3, 9], [4, 0, 9, 3]]);
        assert_eq!(split_groups(groups, mw, 0.0, 4, &seam).len(), 1);
        // A 10 × 10 face with a 4 × 3 label inside (fill 0.88, and a cut helps no part).
        let mut cells = vec![INTERIOR; 100];
        for j in 3..6 {
            for i in 3..7 {
                cells[j * 10 + i] = SEAM;
            }
        }
        let groups = groups_of_maps(&cells, (10, 10), 1);
        assert_eq!(split_groups(groups, 10, 0.95, 4, &[0.3; 100]).len(), 1);
    }

    /// Hand-made: two faces side by side and one apart; the cells where they meet, or meet
    /// the background, are seams.
    #[test]
    fn cells_where_faces_meet_are_seams() {
        let (w, h) = (32u32, 8u32);
        let mut ids = vec![0u16; (w * h) as usize];
        for v in 0..8 {
            for u in 0..32 {
                ids[(v * w + u) as usize] = match u {
                    0..=9 => 1,
                    10..=17 => 2,
                    22..=29 => 3,
                    _ => 0,
                };
            }
        }
        let (mw, mh, m) = maps_of_ids(&ids, w, h, 4);
        assert_eq!((mw, mh), (8, 2));
        // Columns 0..4: cell 0-1 face 1, cell 2 (u 8..11) mixes 1 and 2, cells 3 (12..15) face
        // 2, cell 4 (16..19) mixes 2 and 0, cell 5 (20..23) mixes 0 and 3, 6 face 3, 7 mixes.
        assert_eq!(
            &m[..8],
            &[
                INTERIOR, INTERIOR, SEAM, INTERIOR, SEAM, SEAM, INTERIOR, SEAM
            ]
        );
    }

    /// From the true maps of aisle frames (both generators), at 4 and at 8 frame pixels a
    /// cell (the network at full and at half resolution), the decoded faces match every fully
    /// visible face at IoU ≥ 0.5 but the smallest, and refined on the image they are within a
    /// few millimetres: the contract a network's maps must meet.
    #[test]
    fn true_maps_decode_to_the_faces_and_refine_onto_them() {
        for stride in [4, 8] {
            true_maps_at(stride);
        }
    }

    fn true_maps_at(stride: u32) {
        let (mut truths_n, mut matched, mut edges) = (0, 0, Vec::new());
        for k in 0..4u64 {
            let scene = if k % 2 == 0 {
                generate_scene(31, k, &[1, 2, 3, 4], &PhysicsConfig::default())
            } else {
                generate_skyline(31, k)
            };
            let cam = aisle_camera(&scene.shelf, 1280, 720, 70 + k);
            let look = Look::draw(40 + k);
            let (img, ids) = render_aisle(&scene.shelf, &scene.boxes, &cam, &look).unwrap();
            let (mw, mh, m) = maps_of_ids(&ids, 1280, 720, stride);
            let faces: Vec<FaceRect> = faces_of_maps(&m, (mw, mh), stride, &cam, 1)
                .iter()
                .map(|f| refine_face(&img, &cam, f, &RefineConfig::for_stride(stride)).0)
                .collect();
            // Faces at least 3 cells across each way, wholly in the frame.
            let truths: Vec<FaceRect> = complement_faces(&scene, &[])
                .into_iter()
                .filter(|b| ids.contains(&((b.id + 1) as u16)))
                .filter(|b| {
                    let p0 = cam.project([b.x, b.y, 0.0]).unwrap();
                    let p1 = cam.project([b.x + b.w, b.y + b.h, 0.0]).unwrap();
                    let (du, dv) = ((p1.0 - p0.0).abs(), (p1.1 - p0.1).abs());
                    du >= 3.0 * f64::from(stride)
                        && dv >= 3.0 * f64::from(stride)
                        && p0.0 > 0.0
                        && p1.0 < 1280.0
                        && p1.1 > 0.0
                        && p0.1 < 720.0
                })
                .collect();
            let s = score_frame(&truths, &faces, 0.5);
            truths_n += s.truths;
            matched += s.matched;
            edges.extend(s.edges);
        }
        edges.sort_by(f64::total_cmp);
        let p50 = edges[edges.len() / 2] * 100.0;
        let recall = matched as f64 / truths_n as f64;
        eprintln!(
            "stride {stride}: {truths_n} faces, recall {recall:.4} at IoU 0.5, refined edge p50 \
             {p50:.2} cm"
        );
        assert!(truths_n > 40);
        assert!(recall >= 0.99, "recall {recall}");
        assert!(p50 <= 0.3, "edge p50 {p50:.2} cm");
    }
}
