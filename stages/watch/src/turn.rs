//! A box that turned about the depth axis, seen in the frames before and after a step: the
//! angle of each edge of its face measured on the image gradients of both frames.
//!
//! The rectangles a segmenter gives are upright; a box that turns a few degrees on a corner
//! (its support pulled from under one end) keeps most of its rectangle — one edge grows by
//! `w · sin θ`, under the tolerance a learned segmenter needs for one edge alone
//! ([`crate::Tolerance`]) — but every edge of its face tilts by θ. The frames of one order
//! come from one pose, so an edge whose pixels did not change measures the same angle in both
//! to the last bit, and a neighbour that left does not tilt an edge.

/// Measures of one edge that must hold for its angle to count.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EdgeFit {
    /// Half-height of the band searched on each side of the rectangle's edge (px): the
    /// segmenter's edge error at the rack's distance, and the turn's own reach at the ends.
    pub band_px: u32,
    /// Least brightness step (0–255, the mean of the three channels) across the edge at a
    /// column for the column to count.
    pub min_step: f64,
    /// Least share of an edge's columns that must show a step there, in both frames.
    pub min_share: f64,
    /// Least columns an edge needs (shorter edges say too little of an angle).
    pub min_px: usize,
    /// Most RMS distance (px) of the columns' edge points from the line fitted to them.
    pub max_rms_px: f64,
}

/// The settings the twin uses.
pub const EDGE_FIT: EdgeFit = EdgeFit {
    band_px: 12,
    min_step: 12.0,
    min_share: 0.6,
    min_px: 24,
    max_rms_px: 0.8,
};

/// How many degrees each edge of the face at pixel box `px` (`[u0, v0, u1, v1]`) turned from
/// `before` to `after` (counter-clockwise on the image positive), for the edges that could be
/// measured in both frames: left, right, bottom, top (None where not).
pub fn edge_turns_deg(
    before: &image::RgbImage,
    after: &image::RgbImage,
    px: [f64; 4],
    fit: &EdgeFit,
) -> [Option<f64>; 4] {
    edges(px).map(|e| {
        let a = edge_angle_deg(before, px, e, fit)?;
        let b = edge_angle_deg(after, px, e, fit)?;
        Some(b - a)
    })
}

/// The edges of the face at pixel box `px`: left, right, bottom, top.
fn edges(px: [f64; 4]) -> [Edge; 4] {
    [
        Edge::Vertical(px[0]),
        Edge::Vertical(px[2]),
        Edge::Horizontal(px[3]),
        Edge::Horizontal(px[1]),
    ]
}

/// The turn two or more edges agree on: each of at least two measured edges turned by more
/// than `min_deg`, all of those the same way; the smallest of them (signed), else None.
pub fn agreed_turn_deg(turns: &[Option<f64>; 4], min_deg: f64) -> Option<f64> {
    let measured: Vec<f64> = turns.iter().flatten().copied().collect();
    let beyond: Vec<f64> = measured
        .iter()
        .copied()
        .filter(|t| t.abs() > min_deg)
        .collect();
    let same_way = beyond.iter().all(|t| *t > 0.0) || beyond.iter().all(|t| *t < 0.0);
    (beyond.len() >= 2 && same_way)
        .then(|| {
            beyond
                .into_iter()
                .min_by(|a, b| a.abs().total_cmp(&b.abs()))
        })
        .flatten()
}

/// How far two edges' angles may differ (°) for [`face_angle_deg`] to take them for one
/// box's: over three times the error of one frame's edge fits on a drawn turned rectangle
/// (`tests::a_turned_face_reads_its_angle_in_one_frame`: within 0.3°).
pub const FACE_ANGLE_AGREE_DEG: f64 = 1.0;

/// The angle (°, counter-clockwise on the image) the face at pixel box `px` stands at in one
/// frame: of its edges' angles ([`EdgeFit`], as for their turns), the largest group lying
/// within [`FACE_ANGLE_AGREE_DEG`] of one another, when no other group is as large: their
/// mean. One edge will do (a segmenter's rectangle of a turned box often lies along one of
/// its edges only, the others crossing it); None when no edge shows a step along its line,
/// or edges disagree with none in the majority (a neighbour's edge read for one of them).
pub fn face_angle_deg(img: &image::RgbImage, px: [f64; 4], fit: &EdgeFit) -> Option<f64> {
    let a: Vec<f64> = edges(px)
        .into_iter()
        .filter_map(|e| edge_angle_deg(img, px, e, fit))
        .collect();
    tracing::debug!(?px, angles = ?a, "face angle");
    // Each edge's group: the edges within the agreement of it (every pair of them too).
    let groups: Vec<Vec<f64>> = a
        .iter()
        .map(|x| {
            a.iter()
                .copied()
                .filter(|y| (y - x).abs() <= FACE_ANGLE_AGREE_DEG)
                .collect::<Vec<f64>>()
        })
        .filter(|g| {
            let (lo, hi) = g
                .iter()
                .fold((f64::MAX, f64::MIN), |(l, h), v| (l.min(*v), h.max(*v)));
            hi - lo <= FACE_ANGLE_AGREE_DEG
        })
        .collect();
    let most = groups.iter().map(Vec::len).max()?;
    let mut best: Vec<&Vec<f64>> = Vec::new();
    for g in groups.iter().filter(|g| g.len() == most) {
        if !best.contains(&g) {
            best.push(g);
        }
    }
    (best.len() == 1).then(|| best[0].iter().sum::<f64>() / most as f64)
}

#[derive(Debug, Clone, Copy)]
enum Edge {
    /// A horizontal edge near row `v`.
    Horizontal(f64),
    /// A vertical edge near column `u`.
    Vertical(f64),
}

fn grey(img: &image::RgbImage, u: u32, v: u32) -> f64 {
    let p = img.get_pixel(u, v).0;
    (f64::from(p[0]) + f64::from(p[1]) + f64::from(p[2])) / 3.0
}

/// How far (px) each edge of the face at pixel box `px` moved from `before` to `after`, at
/// the middle of its length, for the edges that could be measured in both frames ([`EdgeFit`]
/// as for their angles): left and right along u (right positive), bottom and top along v
/// (down positive); None where not.
pub fn edge_shifts_px(
    before: &image::RgbImage,
    after: &image::RgbImage,
    px: [f64; 4],
    fit: &EdgeFit,
) -> [Option<f64>; 4] {
    edges(px).map(|e| {
        let mid = match e {
            Edge::Horizontal(_) => (px[0] + px[2]) / 2.0,
            Edge::Vertical(_) => (px[1] + px[3]) / 2.0,
        };
        let a = edge_line(before, px, e, fit, true)?;
        let b = edge_line(after, px, e, fit, true)?;
        Some((b.0 + b.1 * mid) - (a.0 + a.1 * mid))
    })
}

/// The angle (°, counter-clockwise on the image) of the edge `e` of the face at `px` in
/// `img` ([`edge_line`]).
fn edge_angle_deg(img: &image::RgbImage, px: [f64; 4], e: Edge, fit: &EdgeFit) -> Option<f64> {
    let line = edge_line(img, px, e, fit, false)?;
    // A horizontal edge v = c + b u turned counter-clockwise on the image (v down) by θ has
    // b = −tan θ; a vertical one u = c + b v has b = tan θ.
    Some(match e {
        Edge::Horizontal(_) => -line.1.atan().to_degrees(),
        Edge::Vertical(_) => line.1.atan().to_degrees(),
    })
}

/// The line `x = c + b a` (x across the edge, a along it, in pixels: `(c, b)`) of the edge `e`
/// of the face at `px` in `img`: at each column along it (rows for a vertical edge), leaving
/// out a tenth of its length at each end (the corners), the strongest brightness step within
/// `band_px` of it, placed to a fraction of a pixel (with `centroid`, at the centroid of the
/// step and its neighbours, unbiased where an edge is blended over a pixel; else at the peak
/// of the parabola through them, as the committed turn check was chosen with); a line fitted
/// to those points, again without those more than 1.5 px off it. None when too few columns
/// show a step or the points do not lie on a line.
fn edge_line(
    img: &image::RgbImage,
    px: [f64; 4],
    e: Edge,
    fit: &EdgeFit,
    centroid: bool,
) -> Option<(f64, f64)> {
    let (w, h) = (img.width() as i64, img.height() as i64);
    // Along: the edge's own axis; across: the axis the step is searched on.
    let (along0, along1, at, across_len, along_len) = match e {
        Edge::Horizontal(v) => (px[0], px[2], v, h, w),
        Edge::Vertical(u) => (px[1], px[3], u, w, h),
    };
    let len = along1 - along0;
    let inset = (0.1 * len).max(2.0);
    let (a0, a1) = (
        ((along0 + inset).ceil() as i64).max(0),
        ((along1 - inset).floor() as i64).min(along_len - 1),
    );
    if a1 - a0 + 1 < fit.min_px as i64 {
        return None;
    }
    let c = at.round() as i64;
    let band = i64::from(fit.band_px);
    let (c0, c1) = ((c - band).max(0), (c + band).min(across_len - 2));
    if c1 <= c0 + 1 {
        return None;
    }
    let read = |a: i64, x: i64| -> f64 {
        match e {
            Edge::Horizontal(_) => grey(img, a as u32, x as u32),
            Edge::Vertical(_) => grey(img, x as u32, a as u32),
        }
    };
    let mut points: Vec<(f64, f64)> = Vec::new();
    for a in a0..=a1 {
        let steps: Vec<f64> = (c0..c1)
            .map(|x| (read(a, x + 1) - read(a, x)).abs())
            .collect();
        let (k, best) = steps
            .iter()
            .copied()
            .enumerate()
            .fold((0, f64::MIN), |m, (k, s)| if s > m.1 { (k, s) } else { m });
        if best < fit.min_step {
            continue;
        }
        let off = if k > 0 && k + 1 < steps.len() {
            let (l, r) = (steps[k - 1], steps[k + 1]);
            if centroid {
                // The centroid of the step and its two neighbours: an edge blended over a
                // pixel splits its step between two pixel pairs in proportion to where it lies.
                (r - l) / (l + best + r)
            } else {
                // The parabola through the step and its two neighbours.
                let d = l - 2.0 * best + r;
                if d < 0.0 { 0.5 * (l - r) / d } else { 0.0 }
            }
        } else {
            0.0
        };
        points.push((
            a as f64,
            (c0 + k as i64) as f64 + 0.5 + off.clamp(-0.5, 0.5),
        ));
    }
    let columns = (a1 - a0 + 1) as f64;
    let mut line = fit_line(&points)?;
    points.retain(|(a, x)| (x - (line.0 + line.1 * a)).abs() <= 1.5);
    if (points.len() as f64) < fit.min_share * columns {
        return None;
    }
    line = fit_line(&points)?;
    let rms = (points
        .iter()
        .map(|(a, x)| (x - (line.0 + line.1 * a)).powi(2))
        .sum::<f64>()
        / points.len() as f64)
        .sqrt();
    (rms <= fit.max_rms_px).then_some(line)
}

/// Least-squares line `x = c + b a` through the points: (c, b).
fn fit_line(points: &[(f64, f64)]) -> Option<(f64, f64)> {
    if points.len() < 2 {
        return None;
    }
    let n = points.len() as f64;
    let (ma, mx) = (
        points.iter().map(|p| p.0).sum::<f64>() / n,
        points.iter().map(|p| p.1).sum::<f64>() / n,
    );
    let saa: f64 = points.iter().map(|p| (p.0 - ma).powi(2)).sum();
    if saa <= 0.0 {
        return None;
    }
    let sax: f64 = points.iter().map(|p| (p.0 - ma) * (p.1 - mx)).sum();
    let b = sax / saa;
    Some((mx - b * ma, b))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A frame of a grey background with a lighter rectangle `w × h` px centred at (cu, cv),
    /// turned by `deg` counter-clockwise on the image, drawn with 4 × 4 supersampling.
    fn frame(cu: f64, cv: f64, w: f64, h: f64, deg: f64) -> image::RgbImage {
        let (s, c) = deg.to_radians().sin_cos();
        image::RgbImage::from_fn(320, 240, |u, v| {
            let mut inside = 0;
            for i in 0..4 {
                for j in 0..4 {
                    let (x, y) = (
                        f64::from(u) + (f64::from(i) + 0.5) / 4.0 - cu,
                        f64::from(v) + (f64::from(j) + 0.5) / 4.0 - cv,
                    );
                    // Into the box's frame: turn back by −deg (v down: x' = x c − y s …).
                    let (bx, by) = (x * c - y * s, x * s + y * c);
                    if bx.abs() <= w / 2.0 && by.abs() <= h / 2.0 {
                        inside += 1;
                    }
                }
            }
            let g = (60.0 + 140.0 * f64::from(inside) / 16.0) as u8;
            image::Rgb([g, g, g])
        })
    }

    #[test]
    fn an_unchanged_face_turned_nothing() {
        let f = frame(160.0, 120.0, 140.0, 60.0, 0.0);
        let px = [90.0, 90.0, 230.0, 150.0];
        let t = edge_turns_deg(&f, &f, px, &EDGE_FIT);
        assert_eq!(t, [Some(0.0); 4]);
        assert_eq!(agreed_turn_deg(&t, 1.0), None);
    }

    #[test]
    fn a_turned_face_shows_its_angle_on_every_edge() {
        let before = frame(160.0, 120.0, 140.0, 60.0, 0.0);
        // The segmenter's rectangle a few pixels off the true edges.
        let px = [87.0, 93.0, 232.0, 148.0];
        for deg in [-3.0, 2.5, 4.0] {
            let after = frame(160.0, 120.0, 140.0, 60.0, deg);
            let t = edge_turns_deg(&before, &after, px, &EDGE_FIT);
            for e in t {
                let e = e.expect("every edge measured");
                assert!((e - deg).abs() < 0.25, "{deg}°: edge {e}");
            }
            let agreed = agreed_turn_deg(&t, 1.5).expect("a turn");
            assert!((agreed - deg).abs() < 0.25);
        }
    }

    #[test]
    fn a_slide_is_no_turn() {
        let before = frame(160.0, 120.0, 140.0, 60.0, 0.0);
        let after = frame(164.0, 117.0, 140.0, 60.0, 0.0);
        let t = edge_turns_deg(&before, &after, [90.0, 90.0, 230.0, 150.0], &EDGE_FIT);
        for e in t.into_iter().flatten() {
            assert!(e.abs() < 0.1, "edge {e}");
        }
        assert_eq!(agreed_turn_deg(&t, 1.0), None);
    }

    /// A face drawn slid by a fraction of a pixel and more: each edge moves by the slide along
    /// its normal, placed to a tenth of a pixel on the supersampled edges (the segmenter's
    /// rectangle off the true edges by a few pixels), and a turn leaves the edges' middles
    /// where they were.
    #[test]
    fn a_slide_moves_each_edge_by_itself() {
        let before = frame(160.0, 120.0, 140.0, 60.0, 0.0);
        let px = [88.0, 92.0, 231.0, 149.0];
        for (du, dv) in [(1.3, 0.0), (-0.6, 2.25), (3.5, -1.75)] {
            let after = frame(160.0 + du, 120.0 + dv, 140.0, 60.0, 0.0);
            let s = edge_shifts_px(&before, &after, px, &EDGE_FIT);
            let want = [du, du, dv, dv];
            for (got, want) in s.into_iter().zip(want) {
                let got = got.expect("every edge measured");
                assert!((got - want).abs() < 0.1, "({du}, {dv}): {s:?}");
            }
        }
        let turned = frame(160.0, 120.0, 140.0, 60.0, 2.0);
        for got in edge_shifts_px(&before, &turned, px, &EDGE_FIT) {
            assert!(got.expect("every edge measured").abs() < 0.1);
        }
    }

    /// A box standing turned shows its angle on its edges in one frame, and an upright one
    /// reads level (the geometry of the drawn rectangle: its turn, nothing fitted before).
    #[test]
    fn a_turned_face_reads_its_angle_in_one_frame() {
        let px = [86.0, 94.0, 233.0, 147.0];
        for deg in [0.0, -3.0, 2.5, 8.0] {
            let f = frame(160.0, 120.0, 140.0, 60.0, deg);
            let got = face_angle_deg(&f, px, &EDGE_FIT).expect("its edges measured");
            assert!((got - deg).abs() < 0.3, "{deg}°: read {got}°");
        }
        let plain = image::RgbImage::from_pixel(320, 240, image::Rgb([120, 120, 120]));
        assert_eq!(face_angle_deg(&plain, px, &EDGE_FIT), None);
        // A rectangle along the turned box's top edge only (its other edges cross the box's
        // front, where no step lies along them): the one edge says the angle.
        let f = frame(160.0, 120.0, 140.0, 60.0, 8.0);
        let top_only = [120.0, 84.0, 200.0, 140.0];
        let got = face_angle_deg(&f, top_only, &EDGE_FIT).expect("the top edge measured");
        assert!((got - 8.0).abs() < 0.3, "read {got}°");
    }

    #[test]
    fn a_face_with_no_edge_measures_nothing() {
        let plain = image::RgbImage::from_pixel(320, 240, image::Rgb([120, 120, 120]));
        let t = edge_turns_deg(&plain, &plain, [90.0, 90.0, 230.0, 150.0], &EDGE_FIT);
        assert_eq!(t, [None; 4]);
    }

    #[test]
    fn turns_must_agree() {
        assert_eq!(agreed_turn_deg(&[Some(2.0), None, None, None], 1.0), None);
        assert_eq!(
            agreed_turn_deg(&[Some(2.0), Some(-2.0), None, None], 1.0),
            None
        );
        assert_eq!(
            agreed_turn_deg(&[Some(2.0), Some(3.0), Some(0.1), None], 1.0),
            Some(2.0)
        );
        assert_eq!(
            agreed_turn_deg(&[Some(-2.5), None, Some(-3.0), None], 1.0),
            Some(-2.5)
        );
    }
}
