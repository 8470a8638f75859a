//! Scoring a segmenter against the true front faces: rectangles on the shelf plane matched by
//! intersection over union, the error of each matched edge, and whether a frame's every box
//! was found.

use stackpick_schemas::FaceRect;

/// Intersection over union of two rectangles (0 when either is empty).
pub fn iou(a: &FaceRect, b: &FaceRect) -> f64 {
    let w = (a.x + a.w).min(b.x + b.w) - a.x.max(b.x);
    let h = (a.y + a.h).min(b.y + b.h) - a.y.max(b.y);
    if w <= 0.0 || h <= 0.0 {
        return 0.0;
    }
    let inter = w * h;
    let union = a.w * a.h + b.w * b.h - inter;
    if union <= 0.0 { 0.0 } else { inter / union }
}

/// The four edges' errors (m): left, right, bottom, top.
pub fn edge_errors(truth: &FaceRect, seen: &FaceRect) -> [f64; 4] {
    [
        (truth.x - seen.x).abs(),
        ((truth.x + truth.w) - (seen.x + seen.w)).abs(),
        (truth.y - seen.y).abs(),
        ((truth.y + truth.h) - (seen.y + seen.h)).abs(),
    ]
}

/// How one frame's faces compare with the truth at one IoU threshold.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FrameScore {
    pub truths: usize,
    pub seen: usize,
    /// Truths matched by a face at or above the threshold (each face matches one truth).
    pub matched: usize,
    /// Edge errors (m) of the matched pairs.
    pub edges: Vec<f64>,
    /// Why each truth not matched was missed.
    pub misses: Misses,
    /// Whether each truth (in the order given) was matched.
    pub found: Vec<bool>,
    /// What each face seen but matched to no truth lies on.
    pub extras: Extras,
}

/// What the faces seen and matched to no truth lie on: covering the centres of two or more
/// true faces (`merge`), with its centre on a true face it does not cover the centre of (a
/// `piece` of it: a split, a label, tape) or that it covers but too far off (`off`), or with
/// its centre on no true face (`phantom`: shelf, rack, a top or side face).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Extras {
    pub merge: usize,
    pub piece: usize,
    pub off: usize,
    pub phantom: usize,
}

fn extra_of(truths: &[FaceRect], s: &FaceRect, e: &mut Extras) {
    let covers = truths.iter().filter(|t| holds(s, centre(t))).count();
    if covers >= 2 {
        e.merge += 1;
    } else if let Some(t) = truths.iter().find(|t| holds(t, centre(s))) {
        if holds(s, centre(t)) {
            e.off += 1;
        } else {
            e.piece += 1;
        }
    } else {
        e.phantom += 1;
    }
}

/// Why truths were missed: a found face over it that also covers another box's centre
/// (`merged`), two or more found faces with their centres on it (`split`), a face over it but
/// too far off (`off`), or nothing found on it (`none`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Misses {
    pub merged: usize,
    pub split: usize,
    pub off: usize,
    pub none: usize,
}

fn holds(r: &FaceRect, (x, y): (f64, f64)) -> bool {
    (r.x..=r.x + r.w).contains(&x) && (r.y..=r.y + r.h).contains(&y)
}

fn centre(r: &FaceRect) -> (f64, f64) {
    (r.x + r.w / 2.0, r.y + r.h / 2.0)
}

/// Why `truths[i]` was not found among `seen`.
fn miss_of(truths: &[FaceRect], seen: &[FaceRect], i: usize, m: &mut Misses) {
    let c = centre(&truths[i]);
    let merged = seen
        .iter()
        .any(|s| holds(s, c) && truths.iter().filter(|t| holds(s, centre(t))).count() >= 2);
    let split = seen.iter().filter(|s| holds(&truths[i], centre(s))).count() >= 2;
    if merged {
        m.merged += 1;
    } else if split {
        m.split += 1;
    } else if seen.iter().any(|s| iou(s, &truths[i]) > 0.0) {
        m.off += 1;
    } else {
        m.none += 1;
    }
}

impl FrameScore {
    /// Every truth was found.
    pub fn complete(&self) -> bool {
        self.matched == self.truths
    }
}

/// Matches `seen` faces to `truths` greedily, best IoU first, one to one, at IoU ≥ `threshold`.
pub fn score_frame(truths: &[FaceRect], seen: &[FaceRect], threshold: f64) -> FrameScore {
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (i, t) in truths.iter().enumerate() {
        for (j, s) in seen.iter().enumerate() {
            let v = iou(t, s);
            if v >= threshold {
                pairs.push((v, i, j));
            }
        }
    }
    pairs.sort_by(|a, b| b.0.total_cmp(&a.0));
    let (mut used_t, mut used_s) = (vec![false; truths.len()], vec![false; seen.len()]);
    let mut out = FrameScore {
        truths: truths.len(),
        seen: seen.len(),
        ..Default::default()
    };
    for (_, i, j) in pairs {
        if used_t[i] || used_s[j] {
            continue;
        }
        used_t[i] = true;
        used_s[j] = true;
        out.matched += 1;
        out.edges.extend(edge_errors(&truths[i], &seen[j]));
    }
    for i in (0..truths.len()).filter(|&i| !used_t[i]) {
        miss_of(truths, seen, i, &mut out.misses);
    }
    for j in (0..seen.len()).filter(|&j| !used_s[j]) {
        extra_of(truths, &seen[j], &mut out.extras);
    }
    out.found = used_t;
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn r(x: f64, y: f64, w: f64, h: f64) -> FaceRect {
        FaceRect { id: 0, x, y, w, h }
    }

    /// IoU from geometry: the same rectangle 1; half of it shifted by half its width 1/3; apart 0.
    #[test]
    fn iou_is_the_overlap_over_the_union() {
        let a = r(0.0, 0.0, 0.2, 0.1);
        assert!((iou(&a, &a) - 1.0).abs() < 1e-12);
        assert!((iou(&a, &r(0.1, 0.0, 0.2, 0.1)) - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(iou(&a, &r(0.3, 0.0, 0.2, 0.1)), 0.0);
        // A face 1 cm too wide on a 20 × 10 cm box: 0.2·0.1 / 0.21·0.1.
        assert!((iou(&a, &r(0.0, 0.0, 0.21, 0.1)) - 0.2 / 0.21).abs() < 1e-12);
    }

    /// One to one, best first: two faces over one box count once; a stray face lowers only the
    /// precision; a face 1 cm off on its right edge shows that error on that edge alone.
    #[test]
    fn matching_is_one_to_one_and_edges_are_measured() {
        let truths = [r(0.0, 0.0, 0.2, 0.2), r(0.5, 0.0, 0.2, 0.2)];
        let seen = [
            r(0.0, 0.0, 0.21, 0.2),
            r(0.0, 0.0, 0.2, 0.2),
            r(1.5, 1.0, 0.1, 0.1),
        ];
        let s = score_frame(&truths, &seen, 0.5);
        assert_eq!((s.truths, s.seen, s.matched), (2, 3, 1));
        assert!(!s.complete());
        assert!(s.edges.iter().all(|e| *e < 1e-12), "{:?}", s.edges);
        let s = score_frame(&truths[..1], &seen[..1], 0.9);
        assert_eq!(s.matched, 1);
        assert!((s.edges[1] - 0.01).abs() < 1e-12);
        assert_eq!(s.edges.iter().filter(|e| **e > 1e-12).count(), 1);
        // At IoU 0.99 that face is not a match.
        assert_eq!(score_frame(&truths[..1], &seen[..1], 0.99).matched, 0);
    }

    /// Misses by kind, from geometry: one face over two side-by-side boxes is a merge of
    /// both; a box seen as its two halves is a split; a box with nothing on it is `none`; and
    /// the faces matched to nothing, by what they lie on.
    #[test]
    fn misses_are_told_apart() {
        let truths = [
            r(0.0, 0.0, 0.2, 0.2),
            r(0.2, 0.0, 0.2, 0.2),
            r(0.0, 0.2, 0.42, 0.2),
            r(1.0, 0.0, 0.2, 0.2),
        ];
        // (Each a little larger than half, so no IoU reaches 0.5.)
        let seen = [
            r(0.0, 0.0, 0.42, 0.2),
            r(0.0, 0.2, 0.2, 0.2),
            r(0.2, 0.2, 0.2, 0.2),
        ];
        let s = score_frame(&truths, &seen, 0.5);
        assert_eq!(s.matched, 0);
        assert_eq!(s.found, vec![false; 4]);
        assert_eq!(
            s.misses,
            Misses {
                merged: 2,
                split: 1,
                off: 0,
                none: 1
            }
        );
        // The faces matched to nothing: the one over two boxes is a merge; the left half of the
        // wide box a piece of it (its centre on the box, the box's centre not under it); the
        // right half covers the box's centre (0.21) but too little of it: off; one on nothing
        // is a phantom.
        let mut more = seen.to_vec();
        more.push(r(3.0, 3.0, 0.1, 0.1));
        assert_eq!(
            score_frame(&truths, &more, 0.5).extras,
            Extras {
                merge: 1,
                piece: 1,
                off: 1,
                phantom: 1
            }
        );
    }
}
