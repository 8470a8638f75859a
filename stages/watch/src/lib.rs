//! The live twin: a rapier world of the wall as the camera sees it, kept beside the rack.
//!
//! Before each robot step it predicts the wall after it ([`predict`]: the wall seen before the
//! step rebuilt as a scene, the box pulled out as the robot pulls it, the rest simulated);
//! after the step it compares the prediction with what the camera's frame after the step shows
//! ([`compare`]: faces matched by overlap, each edge's deviation against a [`Tolerance`]
//! derived from the segmenter's measured error). [`stage::Watch`] is the node of the dataflow
//! graph that does this between execute and the plant.

pub mod creep;
pub mod depth;
pub mod stage;
pub mod turn;

use std::collections::{BTreeSet, HashMap};

use stackpick_classify::observed::{near_removal, touch_tol, traced_to_removal};
pub use stackpick_schemas::events::{ChangedRegion, PixelCheck, Unexplained};
use stackpick_schemas::{FaceRect, Shelf};
use stackpick_twin::perceive::{RebuildConfig, rebuild_scene};
use stackpick_twin::physics::BoxPose;
use stackpick_twin::{PhysicsConfig, Pull, Twin};

/// A segmenter's measured edge error on held-out frames (m): its p50 and its largest.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EdgeError {
    pub p50_m: f64,
    pub max_m: f64,
}

/// How far a face may be seen from where it was expected before the twin calls its box moved.
///
/// The rule: `edge_m = min(9 mm, max(2 px at the rack, 3 × the segmenter's p50 edge error))`,
/// and a box is moved when two edges of its face are off by more than `edge_m`, or one edge by
/// more than `single_edge_m = max(edge_m, the segmenter's largest edge error)`. The twin's
/// frames of one order are taken from the same camera pose, so a box that did not move is seen
/// on the same pixels: what remains is a pixel or two where the image next to it changed, and
/// the segmenter's own error (from `seg-eval` on held-out frames: p50 / max 0.09 / 0.95 cm for
/// the oracle's pixel boxes, 0.11 / 59 cm for the model). The ceiling keeps `edge_m` under the
/// 1 cm a box must move to be a surprise. A rigid box that slides moves two opposite edges of
/// its face, one that turns or falls moves all four; one edge alone is also how a learned
/// segmenter answers a neighbour leaving (the seam between them becomes an outline against the
/// shelf, and the edge it finds there moves by centimetres: on the development walls by more
/// than the model's p95 error, 4.1 cm), so a single edge counts only beyond the largest error
/// the segmenter made.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Tolerance {
    pub edge_m: f64,
    pub single_edge_m: f64,
}

impl Tolerance {
    /// Most `edge_m` may be (under the 1 cm of a surprise).
    pub const CEILING_M: f64 = 0.009;

    /// The tolerance for a segmenter with edge error `e`, on frames where one pixel at the
    /// rack's distance is `px_m`.
    pub fn rule(e: EdgeError, px_m: f64) -> Self {
        let edge_m = (2.0 * px_m).max(3.0 * e.p50_m).min(Self::CEILING_M);
        Self {
            edge_m,
            single_edge_m: edge_m.max(e.max_m),
        }
    }
}

/// What differs between two views of a wall.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Compared {
    /// Largest edge deviation of a matched pair (m).
    pub max_deviation_m: f64,
    /// Expected faces seen off by more than the tolerance (the expected side's ids).
    pub moved: Vec<u32>,
    /// Expected faces not seen.
    pub missing: Vec<u32>,
    /// Seen faces not expected (the seen side's ids).
    pub unexpected: Vec<u32>,
    /// Regions of the frame after that changed where no face explains it
    /// ([`unexplained_changes`]). Always written: a `Check` crosses the wire in postcard,
    /// which cannot skip a field.
    #[serde(default)]
    pub unexplained: Vec<ChangedRegion>,
    /// Faces whose front moved in depth between the depth images before and after a step
    /// ([`depth::depth_moves`]; the ids of the faces seen before it). Always written, as
    /// `unexplained`.
    #[serde(default)]
    pub depth_moved: Vec<depth::DepthMove>,
}

impl Compared {
    /// Nothing differs beyond the tolerance.
    pub fn clean(&self) -> bool {
        self.moved.is_empty()
            && self.missing.is_empty()
            && self.unexpected.is_empty()
            && self.unexplained.is_empty()
            && self.depth_moved.is_empty()
    }

    /// One line for a log or an alarm.
    pub fn describe(&self) -> String {
        let mut parts = Vec::new();
        if !self.moved.is_empty() {
            parts.push(format!(
                "moved {:?} (up to {:.1} cm)",
                self.moved,
                self.max_deviation_m * 100.0
            ));
        }
        if !self.missing.is_empty() {
            parts.push(format!("missing {:?}", self.missing));
        }
        if !self.unexpected.is_empty() {
            parts.push(format!("unexpected {:?}", self.unexpected));
        }
        if let Some(r) = self.unexplained.iter().max_by_key(|r| r.area) {
            parts.push(format!(
                "pixels changed where no face explains it in {} region(s), the largest {} px \
                 at {:?}",
                self.unexplained.len(),
                r.area,
                r.px
            ));
        }
        if !self.depth_moved.is_empty() {
            let each: Vec<String> = self
                .depth_moved
                .iter()
                .map(|d| match d.across_m {
                    Some(a) => format!(
                        "{} by {:+.1} cm and {:.1} cm across",
                        d.id,
                        d.dz_m * 100.0,
                        a * 100.0
                    ),
                    None => format!("{} by {:+.1} cm", d.id, d.dz_m * 100.0),
                })
                .collect();
            parts.push(format!(
                "moved in depth (− towards the aisle) {}",
                each.join(", ")
            ));
        }
        if parts.is_empty() {
            "as expected".into()
        } else {
            parts.join(", ")
        }
    }
}

/// Overlap of two rectangles over their union.
pub fn iou(a: &FaceRect, b: &FaceRect) -> f64 {
    let ix = ((a.x + a.w).min(b.x + b.w) - a.x.max(b.x)).max(0.0);
    let iy = ((a.y + a.h).min(b.y + b.h) - a.y.max(b.y)).max(0.0);
    let i = ix * iy;
    let u = a.w * a.h + b.w * b.h - i;
    if u <= 0.0 { 0.0 } else { i / u }
}

/// Largest deviation of the four edges of two rectangles (m).
pub fn edge_deviation(a: &FaceRect, b: &FaceRect) -> f64 {
    edge_deviations(a, b).into_iter().fold(0.0, f64::max)
}

/// How far the left, right, bottom and top edges of `b` lie from those of `a` (m, signed:
/// `b`'s less `a`'s).
pub fn edge_moves(a: &FaceRect, b: &FaceRect) -> [f64; 4] {
    [
        b.x - a.x,
        (b.x + b.w) - (a.x + a.w),
        b.y - a.y,
        (b.y + b.h) - (a.y + a.h),
    ]
}

/// Deviations of the left, right, bottom and top edges of two rectangles (m).
pub fn edge_deviations(a: &FaceRect, b: &FaceRect) -> [f64; 4] {
    edge_moves(a, b).map(f64::abs)
}

/// A box seen off where it was expected, by the [`Tolerance`] rule: two edges of its face
/// beyond `edge_m`, or one beyond `single_edge_m`, or its face slid beyond `edge_m`
/// ([`slide_m`]: a face seen 0.84 cm left and 0.42 cm lower slid 0.94 cm, beyond an
/// `edge_m` of 0.841 cm that none of its edges passed).
pub fn moved_beyond(a: &FaceRect, b: &FaceRect, tol: &Tolerance) -> bool {
    let d = edge_deviations(a, b);
    d.iter().filter(|d| **d > tol.edge_m).count() >= 2
        || d.iter().any(|d| *d > tol.single_edge_m)
        || slide_m(a, b) > tol.edge_m
}

/// How far face `b` lies slid from face `a` on the front plane (m): along each axis the
/// smaller move of its two edges where both moved the same way (a rigid slide moves both
/// alike; edges that moved apart or together are a face seen wider or narrower, not a
/// slide), the two axes together.
pub fn slide_m(a: &FaceRect, b: &FaceRect) -> f64 {
    let along = |lo: f64, hi: f64| {
        if lo * hi > 0.0 {
            lo.abs().min(hi.abs())
        } else {
            0.0
        }
    };
    let [left, right, bottom, top] = edge_moves(a, b);
    along(left, right).hypot(along(bottom, top))
}

/// Least overlap at which an expected and a seen face are taken for the same box (a box that
/// moved a few centimetres still overlaps itself by far more; one that moved by its own size
/// is missing where it was and unexpected where it is).
pub const MATCH_IOU: f64 = 0.3;

/// Matches expected faces with seen ones (greedily, by overlap) and says what differs beyond
/// `tol` ([`moved_beyond`]), less what the segmenter's regrouping of faces explains
/// ([`restructured`]). Seen faces that lie mostly inside `vacated` (where the box the
/// robot took out was) are not unexpected: the sides of its neighbours and the shelf behind
/// it show there now, and a box that fell into the gap is already missing or moved where it
/// was.
pub fn compare_after(
    expected: &[FaceRect],
    seen: &[FaceRect],
    tol: &Tolerance,
    vacated: Option<&FaceRect>,
) -> Compared {
    let mut c = compare(expected, seen, tol);
    restructured(&mut c, expected, seen);
    if let Some(v) = vacated {
        c.unexpected.retain(|id| {
            seen.iter()
                .find(|f| f.id == *id)
                .is_none_or(|f| inside_share(f, v) <= 0.5)
        });
    }
    c
}

/// The check of a step: the wall predicted from `before` against the wall seen after (the
/// pulled face's place vacated), less the faces that went with the commanded box `at`
/// ([`commanded_pieces_left_out`]).
pub fn compare_step(
    before: &[FaceRect],
    prediction: &Prediction,
    observed: &[FaceRect],
    tol: &Tolerance,
    at: Option<&FaceRect>,
) -> Compared {
    compared_and_taken(before, prediction, observed, tol, at).0
}

/// [`compare_step`], and the box the gripper took as the faces show it ([`commanded_box`]).
fn compared_and_taken(
    before: &[FaceRect],
    prediction: &Prediction,
    observed: &[FaceRect],
    tol: &Tolerance,
    at: Option<&FaceRect>,
) -> (Compared, Option<FaceRect>) {
    let mut c = compare_after(
        &prediction.faces,
        observed,
        tol,
        vacated(before, prediction),
    );
    let taken = at.map(|at| {
        commanded_pieces_left_out(&mut c, &prediction.faces, at);
        commanded_box(&mut c, &prediction.faces, at, tol.edge_m)
    });
    (c, taken)
}

/// The box the gripper took, as far as the faces gone after the step show it: the commanded
/// face `at`, joined with each face of `expected` that is now missing and completes it to one
/// rectangle — beside it with the same bottom and top, or under it with the same left and
/// right edge, every edge within `tol_m` —, again and again while one does; those faces are
/// left out of `missing`. A segmenter that draws a seam across a box where it has none (the
/// print, the tape, a crease) gives the plan and the twin two faces of one box, and the gripper
/// takes the box whole; on development seed 35 (`bench twin --orders 300`, 2026-12-24) 8 of
/// the 20 false alarms were faces gone that lay wholly on the pulled box, 6 of them such
/// pieces (false alarms 20 → 15 with this, surprises caught 35 either way). Not above it: a
/// box resting on the pulled one that the pull carries off the shelf leaves the same picture,
/// and the planner's drag rule sets aside whatever a pull could drag, so a face left there is
/// a box of its own. Not a face apart from it by more than `tol_m`: a neighbour that fell
/// leaves a face whose edges are its own. What stays possible is a touching neighbour of the
/// same height (or a box under it of the same width) leaving the shelf whole with the pull;
/// friction on side faces pressed by nothing but the neighbour's give does not carry a box
/// out, and one under the pulled box stays on its own supports (one that tips there most
/// likely stays in view near its place: moved, not missing). With the oracle's faces on
/// seed 35 the rule changed nothing. Returns the rectangle.
pub fn commanded_box(
    c: &mut Compared,
    expected: &[FaceRect],
    at: &FaceRect,
    tol_m: f64,
) -> FaceRect {
    let near = |a: f64, b: f64| (a - b).abs() <= tol_m;
    let mut r = *at;
    loop {
        let joins = |f: &FaceRect| {
            let beside = near(f.y, r.y)
                && near(f.y + f.h, r.y + r.h)
                && (near(f.x, r.x + r.w) || near(f.x + f.w, r.x));
            let under = near(f.x, r.x) && near(f.x + f.w, r.x + r.w) && near(f.y + f.h, r.y);
            beside || under
        };
        let Some(k) = c
            .missing
            .iter()
            .position(|id| expected.iter().find(|f| f.id == *id).is_some_and(joins))
        else {
            return r;
        };
        let id = c.missing.remove(k);
        let f = expected.iter().find(|f| f.id == id).copied().unwrap_or(r);
        r = bounding(&r, &f);
    }
}

/// Leaves out of `missing` the faces that lie inside the commanded face `at` (by
/// [`PIECE_SHARE`] of their area): the plan saw the box the gripper takes as `at`, in a
/// frame of the same pose, and the gripper takes the whole box there; a later frame that shows
/// it in pieces gives the twin one piece to pull ([`face_at`]: the one at `at`'s centre) and
/// the others to expect where they were, and they leave with it. A face of a box of its own
/// lies inside `at` only when the plan's segmenter drew one face over two boxes; with faces
/// that are the boxes' (the oracle's), no other face lies inside the pulled one, so nothing
/// is left out.
pub fn commanded_pieces_left_out(c: &mut Compared, expected: &[FaceRect], at: &FaceRect) {
    c.missing.retain(|id| {
        expected
            .iter()
            .find(|f| f.id == *id)
            .is_none_or(|f| inside_share(f, at) < PIECE_SHARE)
    });
}

/// The face of the wall seen before a step whose place the step vacates (the pulled box's).
pub fn vacated<'a>(before: &'a [FaceRect], prediction: &Prediction) -> Option<&'a FaceRect> {
    prediction
        .face
        .and_then(|id| before.iter().find(|f| f.id == id))
}

/// How much of a face's pixel box `px` (`[u0, v0, u1, v1]`, shrunk by a pixel on each side)
/// changed between two frames of the same size: the pixels whose brightness differs by more
/// than `delta` (0–255, in any of the three channels), over the box's shorter side in pixels —
/// a rigid face that slides by `d` pixels uncovers about `d − 1` such rows or columns of it,
/// so 1 cm (2.5 px at the rack's distance) gives at least 1.5 whatever the face's size. 0 for
/// a box with no pixel inside the frame.
pub fn changed_rows(
    before: &image::RgbImage,
    after: &image::RgbImage,
    px: [f64; 4],
    delta: u8,
) -> f64 {
    changed_rows_outside(before, after, px, delta, None)
}

/// [`changed_rows`], not counting the pixels inside `skip` (a pixel box `[u0, v0, u1, v1]`).
pub fn changed_rows_outside(
    before: &image::RgbImage,
    after: &image::RgbImage,
    px: [f64; 4],
    delta: u8,
    skip: Option<[f64; 4]>,
) -> f64 {
    let Some([u0, v0, u1, v1]) = inner_px(before, after, px) else {
        return 0.0;
    };
    let mut changed = 0usize;
    let skipped = |u: u32, v: u32| {
        skip.is_some_and(|s| {
            let (u, v) = (f64::from(u) + 0.5, f64::from(v) + 0.5);
            (s[0]..s[2]).contains(&u) && (s[1]..s[3]).contains(&v)
        })
    };
    for v in v0..v1 {
        for u in u0..u1 {
            if skipped(u, v) {
                continue;
            }
            changed += usize::from(pixel_changed(before, after, u, v, delta));
        }
    }
    changed as f64 / f64::from((u1 - u0).min(v1 - v0))
}

/// The whole pixels `[u0, v0, u1, v1)` (ends excluded) of the pixel box `px` shrunk by a
/// pixel on each side, within both frames; None when none is left.
pub(crate) fn inner_px(
    before: &image::RgbImage,
    after: &image::RgbImage,
    px: [f64; 4],
) -> Option<[u32; 4]> {
    let (w, h) = (
        before.width().min(after.width()),
        before.height().min(after.height()),
    );
    let u0 = (px[0] + 1.0).max(0.0).floor() as u32;
    let v0 = (px[1] + 1.0).max(0.0).floor() as u32;
    let u1 = ((px[2] - 1.0).ceil().max(0.0) as u32).min(w);
    let v1 = ((px[3] - 1.0).ceil().max(0.0) as u32).min(h);
    (u1 > u0 && v1 > v0).then_some([u0, v0, u1, v1])
}

/// Pixel (u, v) differs by more than `delta` (0–255) in any channel between the two frames.
fn pixel_changed(
    before: &image::RgbImage,
    after: &image::RgbImage,
    u: u32,
    v: u32,
    delta: u8,
) -> bool {
    let (a, b) = (before.get_pixel(u, v).0, after.get_pixel(u, v).0);
    (0..3).any(|c| a[c].abs_diff(b[c]) > delta)
}

/// Leaves out of `c` the faces whose pixels did not change between the frame before the step
/// and the frame after it, taken from the same pose: a box seen as moved, missing or new where
/// the camera shows the same pixels as before did not move — the segmenter found its face
/// differently. `changed` says how much of a face changed ([`changed_rows`]); up to
/// `at_most` is no change.
pub fn unchanged_left_out(
    c: &mut Compared,
    expected: &[FaceRect],
    seen: &[FaceRect],
    changed: impl Fn(&FaceRect) -> f64,
    at_most: f64,
) {
    let still = |faces: &[FaceRect], id: u32| {
        faces
            .iter()
            .find(|f| f.id == id)
            .is_some_and(|f| changed(f) <= at_most)
    };
    c.moved.retain(|&id| !still(expected, id));
    c.missing.retain(|&id| !still(expected, id));
    c.unexpected.retain(|&id| !still(seen, id));
}

/// The least brightness difference that is a change between two frames of one pose: `delta`,
/// raised to 4 standard deviations of the frames' difference where the camera's noise needs
/// more, and to at most 4 × `delta`. The noise is read off the pair itself — the median of
/// the per-channel differences of every 5th pixel, the median of |N(0, σ)| being 0.674 σ —
/// so half the frame may have changed for real before it is misread (a step changes the
/// pulled box and what it moved; a noiseless pair reads 0 and keeps `delta`); a channel of
/// pure noise then passes it about once in 15 000.
pub fn noise_delta(before: &image::RgbImage, after: &image::RgbImage, delta: u8) -> u8 {
    let mut d: Vec<u8> = before
        .pixels()
        .zip(after.pixels())
        .step_by(5)
        .flat_map(|(a, b)| (0..3).map(move |c| a.0[c].abs_diff(b.0[c])))
        .collect();
    if d.is_empty() {
        return delta;
    }
    let q = d.len() / 2;
    let (_, median, _) = d.select_nth_unstable(q);
    let sigma = f64::from(*median) / 0.674;
    let most = f64::from(delta) * 4.0;
    delta.max((4.0 * sigma).ceil().min(most).min(255.0) as u8)
}

/// The gain of each channel from `before` to `after` (two frames of one pose), when a
/// camera's auto exposure changed between them by more than 0.2 %: the median of after /
/// before over every 5th pixel whose channel reads 24–250 in both (darker pixels round too
/// coarsely, brighter may clip) — so half the frame may have changed for real before it is
/// misread. None when no channel's gain is that far from 1 (a pair from a camera that holds
/// its exposure is left exactly as it is) or fewer than 100 pixels can be read.
pub fn exposure_gains(before: &image::RgbImage, after: &image::RgbImage) -> Option<[f64; 3]> {
    median_gains(|| {
        before
            .pixels()
            .zip(after.pixels())
            .step_by(5)
            .map(|(a, b)| (a.0, b.0))
    })
}

/// The gains of [`exposure_gains`] over pairs of pixels (before, after).
fn median_gains<I: Iterator<Item = ([u8; 3], [u8; 3])>>(pairs: impl Fn() -> I) -> Option<[f64; 3]> {
    let mut gains = [1.0; 3];
    for (c, g) in gains.iter_mut().enumerate() {
        let mut r: Vec<f32> = pairs()
            .filter_map(|(a, b)| {
                let (x, y) = (a[c], b[c]);
                ((24..=250).contains(&x) && (24..=250).contains(&y))
                    .then(|| f32::from(y) / f32::from(x))
            })
            .collect();
        if r.len() < 100 {
            return None;
        }
        let q = r.len() / 2;
        let (_, median, _) = r.select_nth_unstable_by(q, f32::total_cmp);
        *g = f64::from(*median);
    }
    gains
        .iter()
        .any(|g| (g - 1.0).abs() > 0.002)
        .then_some(gains)
}

/// `img` with each channel scaled by its gain in `g` (rounded, clipped to 0–255).
fn scaled(img: &image::RgbImage, g: [f64; 3]) -> image::RgbImage {
    let mut m = img.clone();
    for p in m.pixels_mut() {
        for (c, v) in p.0.iter_mut().enumerate() {
            *v = (f64::from(*v) * g[c]).round().clamp(0.0, 255.0) as u8;
        }
    }
    m
}

/// `before` brought to the exposure of `after` ([`exposure_gains`]: each channel scaled by
/// its gain, rounded, clipped to 0–255); None when the exposure did not change.
pub fn exposure_matched(
    before: &image::RgbImage,
    after: &image::RgbImage,
) -> Option<image::RgbImage> {
    exposure_gains(before, after).map(|g| scaled(before, g))
}

/// A plan frame's grid that cannot be read against a frame of the twin.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error(
    "the plan frame's exposure grid is of a {grid_w} × {grid_h} frame (every {grid_step} px), \
     the twin's frame is {w} × {h} (every {step} px)"
)]
pub struct GridMismatch {
    pub grid_w: u32,
    pub grid_h: u32,
    pub grid_step: u32,
    pub w: u32,
    pub h: u32,
    pub step: u32,
}

/// `img`, a frame of the pose of the frame whose grid is `reference`, brought to that
/// frame's exposure, and the gains it was brought by (the frame's over the reference's, as
/// [`exposure_gains`] reads them, on the pixels of the same grid,
/// [`stackpick_capture::exposure_grid`]); None when the exposure is the reference's or the
/// grid is empty (no reference). A grid of another frame size or step is an error. The twin
/// segments its frames so, as the plan's frame was seen: the learned segmenter finds faces
/// differently in a frame of another exposure.
pub fn at_exposure_of(
    reference: &stackpick_schemas::msg::ExposureGrid,
    img: &image::RgbImage,
) -> Result<Option<(image::RgbImage, [f64; 3])>, GridMismatch> {
    if reference.step == 0 {
        return Ok(None);
    }
    let now = stackpick_capture::exposure_grid(img);
    if (now.step, now.width, now.height, now.rgb.len())
        != (
            reference.step,
            reference.width,
            reference.height,
            reference.rgb.len(),
        )
    {
        return Err(GridMismatch {
            grid_w: reference.width,
            grid_h: reference.height,
            grid_step: reference.step,
            w: now.width,
            h: now.height,
            step: now.step,
        });
    }
    let pixel = |c: &[u8]| [c[0], c[1], c[2]];
    let gains = median_gains(|| {
        reference
            .rgb
            .chunks_exact(3)
            .zip(now.rgb.chunks_exact(3))
            .map(|(r, n)| (pixel(r), pixel(n)))
    });
    Ok(gains.map(|g| (scaled(img, g.map(|g| 1.0 / g)), g)))
}

/// Regions of `after` that changed from `before` where no change is expected: the pixels
/// differing by more than `delta` (0–255, in any channel), less those inside the pixel boxes
/// `skip` (`[u0, v0, u1, v1]`), each kept only where the whole square of `2 × erode_px + 1`
/// pixels around it changed, grouped where they touch (four neighbours); those of `min_px`
/// pixels or more, largest first, each with its pixel box grown back by `erode_px`. A box
/// that slides by `d` pixels changes bands `d` pixels wide along its edges, which the
/// erosion leaves out below `2 × erode_px + 1`; one that leaves its place changes its whole
/// face.
pub fn unexplained_changes(
    before: &image::RgbImage,
    after: &image::RgbImage,
    delta: u8,
    skip: &[[f64; 4]],
    u: Unexplained,
) -> Vec<ChangedRegion> {
    let (w, h) = (
        before.width().min(after.width()) as usize,
        before.height().min(after.height()) as usize,
    );
    let r = u.erode_px as usize;
    let side = 2 * r + 1;
    if w < side || h < side {
        return vec![];
    }
    let skipped = |x: usize, y: usize| {
        let (x, y) = (x as f64 + 0.5, y as f64 + 0.5);
        skip.iter()
            .any(|s| (s[0]..s[2]).contains(&x) && (s[1]..s[3]).contains(&y))
    };
    // Summed-area table of the changed pixels: the square around a pixel in four reads.
    let stride = w + 1;
    let mut sums = vec![0u32; stride * (h + 1)];
    for y in 0..h {
        let mut row = 0u32;
        for x in 0..w {
            let changed = pixel_changed(before, after, x as u32, y as u32, delta) && !skipped(x, y);
            row += u32::from(changed);
            sums[(y + 1) * stride + x + 1] = sums[y * stride + x + 1] + row;
        }
    }
    let full = (side * side) as u32;
    let mut kept = vec![false; w * h];
    for y in r..h - r {
        for x in r..w - r {
            let (x0, y0, x1, y1) = (x - r, y - r, x + r + 1, y + r + 1);
            let n = sums[y1 * stride + x1] + sums[y0 * stride + x0]
                - sums[y0 * stride + x1]
                - sums[y1 * stride + x0];
            kept[y * w + x] = n == full;
        }
    }
    let mut out = Vec::new();
    let mut stack = Vec::new();
    for start in 0..w * h {
        if !kept[start] {
            continue;
        }
        kept[start] = false;
        stack.push(start);
        let (mut area, mut bx) = (0u32, [usize::MAX, usize::MAX, 0, 0]);
        while let Some(i) = stack.pop() {
            let (x, y) = (i % w, i / w);
            area += 1;
            bx = [
                bx[0].min(x),
                bx[1].min(y),
                bx[2].max(x + 1),
                bx[3].max(y + 1),
            ];
            let mut visit = |j: usize| {
                if kept[j] {
                    kept[j] = false;
                    stack.push(j);
                }
            };
            if x > 0 {
                visit(i - 1);
            }
            if x + 1 < w {
                visit(i + 1);
            }
            if y > 0 {
                visit(i - w);
            }
            if y + 1 < h {
                visit(i + w);
            }
        }
        if area >= u.min_px {
            out.push(ChangedRegion {
                px: [
                    bx[0].saturating_sub(r) as u32,
                    bx[1].saturating_sub(r) as u32,
                    (bx[2] + r).min(w) as u32,
                    (bx[3] + r).min(h) as u32,
                ],
                area,
            });
        }
    }
    out.sort_by(|a, b| b.area.cmp(&a.area).then(a.px.cmp(&b.px)));
    out
}

/// The pixel check's settings, chosen on development seed 31 (`bench twin --pixel-check`,
/// README "The pixel check"): a pixel changed beyond 8 grey levels; a face unchanged up to
/// half a row of its shorter side (a 1 cm slide uncovers 1.5 rows or more).
pub const PIXEL_CHECK: PixelCheck = PixelCheck {
    delta: 8,
    at_most: 0.5,
    vacated_left_out: true,
    unexplained: Some(UNEXPLAINED),
    match_exposure: true,
    turn_deg: None,
    creep_m: None,
    depth_m: None,
    combined_sigmas: None,
};

/// Turned edges that make a face moved (`PixelCheck::turn_deg`, [`turn`]): two edges of it
/// turned the same way by more than this between the frames before and after a step. Chosen
/// on development seeds 35 and 31 (`bench twin --orders 300`, README "Boxes drawn as they stand, and turned edges"): under
/// the 2° at which a turn is a surprise, over the turns the frames of boxes that did not
/// turn measured.
pub const TURN_DEG: f64 = 1.8;

/// The most a box may have crept in all (shift and slack, [`creep`]) for the pixel check to
/// find it still where the segmenter sees it elsewhere (`PixelCheck::creep_m`). Chosen on
/// development seeds 35 and 31 (`bench twin --orders 300 --creep-m M`, README "A box that
/// crept"): under the 1 cm at which a move is a surprise, over the creeps of the boxes whose
/// seen motion raised false alarms there (up to 1.5 px, 0.6 cm).
pub const CREEP_M: f64 = 0.009;

/// The least change in depth of a face's front that makes its box moved, with depth images
/// (`PixelCheck::depth_m`, [`depth`]): the 1 cm at which a move is a surprise (the reading
/// is unbiased: a face read 1.2 cm out moved by about that). Chosen on development seeds 35
/// and 31 (`bench twin --depth --depth-m M`, README "A box dragged towards the aisle"): at
/// 6 mm the boxes that moved 0.3–0.9 cm in depth raised six false alarms, while no surprise
/// the depth check alone caught read under 1.26 cm.
pub const DEPTH_M: f64 = 0.01;

/// How far in from a face's edges its depth is read (m; at most a quarter of its side): ten
/// times the learned segmenter's p50 edge error (0.11 cm on held-out frames; its p95 is 2.8
/// cm), where a neighbour's front, or what is behind it (the pixels that changed by more than
/// [`depth::GONE_M`] are left out), could be read as this face's. Chosen on development seeds
/// 35 and 31 (`bench twin --depth`, README "A box dragged towards the aisle"): against 2 cm
/// (the p95 error) one more surprise caught on seed 31, the same false alarms.
pub const DEPTH_INSET_M: f64 = 0.01;

/// Change no face explains: kept where a 5 × 5 square changed (a slide under 2 cm, 5 px at
/// the rack's distance, is thinner; a neighbour's creep flips a row of edge pixels), an alarm
/// from 25 pixels left (a 9 × 9 square changed, under 4 cm a side). Chosen on development
/// seeds 31 and 33 (`bench twin --pixel-check`, 100 orders each, README "Change no face
/// explains"): the surprises only this caught left regions of 35 to 12 323 pixels.
pub const UNEXPLAINED: Unexplained = Unexplained {
    erode_px: 2,
    min_px: 25,
};

/// The frames a step's pixel check reads: the camera they were taken through (one pose) and
/// the frames before and after the step.
#[derive(Debug, Clone, Copy)]
pub struct StepFrames<'a> {
    pub cam: &'a stackpick_capture::Camera,
    pub before: &'a image::RgbImage,
    pub after: &'a image::RgbImage,
    /// The two frames' depth images (mm, 0: no reading), of an RGB-D camera.
    pub depth: Option<(&'a [u16], &'a [u16])>,
}

/// A step's check as the twin node makes it and `replay --check` redoes it: [`compare_step`],
/// then, with a pixel check and the step's frames, [`unchanged_pixels_left_out`] (the pulled
/// box and the commanded face with the pieces that left with it, [`commanded_box`], reaching
/// `depth_m` into the shelf).
///
/// With `pulled_size`, the front face of the box the robot took (from the records of the box
/// its scanner read), the pulled face's pixels are left out only where that box can have
/// stood ([`pulled_zone`], [`pulled_part`]: the rest of a face drawn over it and its
/// neighbours must not change), and what that box explains is left out last
/// ([`pulled_box_left_out`]).
#[allow(clippy::too_many_arguments)]
pub fn check_step(
    before: &[FaceRect],
    prediction: &Prediction,
    observed: &[FaceRect],
    tol: &Tolerance,
    at: Option<&FaceRect>,
    pixels: Option<(PixelCheck, StepFrames<'_>)>,
    depth_m: f64,
    pulled_size: Option<[f64; 2]>,
) -> Compared {
    let (mut c, taken) = compared_and_taken(before, prediction, observed, tol, at);
    // Where the pulled box's pixels change: the face the twin pulled, but no farther than the
    // box the scanner read can reach from the commanded face; the rest of that face must
    // not change.
    let (vacated_px, beyond) = match (
        vacated(before, prediction),
        at.zip(pulled_size).map(|(at, size)| pulled_zone(at, size)),
    ) {
        (Some(v), Some(zone)) => pulled_part(v, &zone),
        (v, _) => (v.copied(), vec![]),
    };
    let base = [taken.as_ref(), vacated_px.as_ref()]
        .into_iter()
        .flatten()
        .copied()
        .reduce(|a, b| bounding(&a, &b));
    let mut moved_pixels = Vec::new();
    if let Some((p, f)) = pixels {
        moved_pixels = unchanged_pixels_left_out(
            &mut c,
            &prediction.faces,
            observed,
            f.cam,
            (f.before, f.after),
            p,
            Taken {
                vacated: vacated_px.as_ref(),
                beyond: &beyond,
                at: taken.as_ref(),
                depth_m,
            },
        );
    }
    if let (Some(base), Some(size)) = (base, pulled_size) {
        // How the pulled box stood in the frame before: a box a pull left turned shows its
        // angle on its edges (under a degree it is taken as upright).
        let turned = pixels
            .and_then(|(_, f)| {
                let px = f.cam.px_box(&base)?;
                turn::face_angle_deg(f.before, px, &turn::EDGE_FIT)
            })
            .filter(|deg| deg.abs() >= PULLED_TURN_DEG);
        tracing::debug!(?turned, ?size, "pulled box");
        pulled_box_left_out(
            &mut c,
            &prediction.faces,
            &base,
            size,
            turned,
            pixels.map(|(_, f)| (f.cam, depth_m)),
            &moved_pixels,
        );
    }
    if let Some((p, f)) = pixels
        && let (Some(min_move), Some((d0, d1))) = (p.depth_m, f.depth)
    {
        // The pulled box's front (its face and what went with it, grown by a pixel) changes
        // by design. Not its top and sides as the pixel check leaves them out: where the
        // camera sees them they lie beside or behind other boxes' fronts (a box resting on it
        // hides its top), and what they showed is now deeper by more than `GONE_M`.
        let skip: Vec<[f64; 4]> = base
            .iter()
            .filter_map(|b| f.cam.px_box(b))
            .map(|s| [s[0] - 1.0, s[1] - 1.0, s[2] + 1.0, s[3] + 1.0])
            .collect();
        let changes = depth::depth_changes(
            before,
            f.cam,
            depth::DepthFrames {
                before: d0,
                after: d1,
                width: f.after.width(),
                height: f.after.height(),
            },
            &skip,
            DEPTH_INSET_M,
        );
        c.depth_moved = changes
            .iter()
            .filter(|d| d.beyond(min_move))
            .cloned()
            .collect();
        if let Some(k) = p.combined_sigmas {
            combined_moves(
                &mut c,
                &changes,
                before,
                f.cam,
                (f.before, f.after),
                (min_move, k),
            );
        }
    }
    c
}

/// Standard errors taken off a face's change in depth before it is added to its slide on the
/// front plane ([`combined_moves`]): its change in depth is at least this much (2 of the
/// standard errors the check measures are about 1.6 true ones). Chosen on development seeds
/// 35 and 31 (`bench twin --depth --combined-sigmas K`, README "A box moved under a
/// centimetre each way"): at 1.5 a box that moved 0.98 cm in depth, read 1.34 cm at 6.2
/// errors with a slide of 0.13 cm, was a false alarm; at 2 it is not, and no surprise caught
/// at 1.5 is missed.
pub const COMBINED_SIGMAS: f64 = 2.0;

/// The margin each edge's shift between two frames is shrunk by ([`turn::edge_shifts_px`];
/// px): a blended edge's shift is read to a tenth of a pixel
/// (`turn::tests::a_slide_moves_each_edge_by_itself`), and a quarter leaves room for an
/// edge beside a surface the move uncovers (a box pushed back shows the top of the one it
/// rests on). Not measured beyond that. The rack's camera draws each edge on the pixel its
/// centre falls in, so there an edge's shift reads in whole pixels, up to a pixel short, which
/// this margin does not cover (README "A box moved under a centimetre each way").
pub const EDGE_SHIFT_PX: f64 = 0.25;

/// The most two opposite edges' moves may differ (px, their parallax taken out) for them to
/// be one slide ([`combined_moves`]): the rack's camera draws an edge on the pixel its centre
/// falls in, so two edges of one face that slid by the same amount can read a pixel apart.
/// Asked for by development seeds 35 and 31 (`bench twin --depth --combined-sigmas 0`): with
/// one edge enough for an axis, edges that found another step than before read slides of
/// 1–3.6 cm on faces that did not move, 49 and 63 false alarms where there had been 1 and 6.
pub const EDGE_AGREE_PX: f64 = 1.0;

/// Faces that moved beyond `min_move_m` in all while their change in depth and their slide on
/// the front plane are each under the gates that judge them alone (a box shoved 11 mm
/// sideways and 8.5 mm back moved 1.4 cm; through the push's parallax the segmenter and the
/// creep check see it slid by 7–9 mm, and the depth check reads under 1 cm): added to
/// `c.depth_moved`, with their slide in `across_m`.
///
/// For each face of `faces` (seen before the step through `cam`) in `changes`
/// ([`depth::depth_changes`]) not already moved, missing or moved in depth: its change in
/// depth less `sigmas` (the committed [`COMBINED_SIGMAS`]) of its standard errors, and its
/// slide on the front plane from its edges' shifts between the frames `before` and `after`
/// ([`turn::edge_shifts_px`], each less [`EDGE_SHIFT_PX`]): along x the mean of its left and
/// right edges' where both were measured and agree within [`EDGE_AGREE_PX`] (else no slide
/// along x), along y of its bottom and top edges', each edge's less the parallax of the
/// change in depth (a point `dz` behind the front plane is seen on it at
/// `C + (P − C) · D / (D + dz)`, C the camera's place on the plane, D its distance from it: a
/// face pushed back looks drawn towards the camera's axis).
/// Both together beyond `min_move_m` make it moved; a face with no slide beyond its edges'
/// error is left to the depth check alone. (Where an axis has no two such edges, the face's
/// pixels' registration, as the creep check's, was tried and is not taken: on development
/// seed 35 it read slides of 0.5–0.9 cm on faces that had not slid, three false alarms.)
pub fn combined_moves(
    c: &mut Compared,
    changes: &[depth::DepthMove],
    faces: &[FaceRect],
    cam: &stackpick_capture::Camera,
    (before, after): (&image::RgbImage, &image::RgbImage),
    (min_move_m, sigmas): (f64, f64),
) {
    let dist = -cam.pos[2];
    if dist <= 0.0 {
        return;
    }
    for d in changes {
        if c.moved.contains(&d.id)
            || c.missing.contains(&d.id)
            || c.depth_moved.iter().any(|m| m.id == d.id)
        {
            continue;
        }
        let dz_low = d.dz_m.abs() - sigmas * d.se_m;
        if dz_low <= 0.0 {
            continue;
        }
        let Some(f) = faces
            .iter()
            .find(|f| f.id == d.id && f.w > 0.0 && f.h > 0.0)
        else {
            continue;
        };
        let Some(px) = cam.px_box(f) else {
            continue;
        };
        let (per_u, per_v) = ((px[2] - px[0]) / f.w, (px[3] - px[1]) / f.h);
        let shifts = turn::edge_shifts_px(before, after, px, &turn::EDGE_FIT);
        // Each edge's move on the front plane (m; u right is +x, v down is −y), its parallax
        // taken out, shrunk by its error towards none.
        let edge_slide = |seen_px: f64, per_m: f64, sign: f64, at: f64, cam_at: f64| {
            let seen = sign * seen_px / per_m;
            let m = seen * (dist + d.dz_m) / dist + (at - cam_at) * d.dz_m / dist;
            m.signum() * (m.abs() - EDGE_SHIFT_PX / per_m).max(0.0)
        };
        // A slide along an axis moves both of its edges alike: one edge alone, or two that
        // disagree by more than `EDGE_AGREE_PX` (one found a neighbour's step, or what the
        // move uncovered), say nothing of it.
        let agreed = |a: Option<f64>, b: Option<f64>, per_m: f64| match (a, b) {
            (Some(a), Some(b)) if (a - b).abs() <= EDGE_AGREE_PX / per_m => (a + b) / 2.0,
            _ => 0.0,
        };
        let sx = agreed(
            shifts[0].map(|s| edge_slide(s, per_u, 1.0, f.x, cam.pos[0])),
            shifts[1].map(|s| edge_slide(s, per_u, 1.0, f.x + f.w, cam.pos[0])),
            per_u,
        );
        let sy = agreed(
            shifts[2].map(|s| edge_slide(s, per_v, -1.0, f.y, cam.pos[1])),
            shifts[3].map(|s| edge_slide(s, per_v, -1.0, f.y + f.h, cam.pos[1])),
            per_v,
        );
        let slide = sx.hypot(sy);
        tracing::debug!(
            face = d.id,
            ?shifts,
            slide_cm = slide * 100.0,
            dz_low_cm = dz_low * 100.0,
            "combined"
        );
        // No slide beyond the edges' error: the depth check alone judges it.
        if slide > 0.0 && slide.hypot(dz_low) > min_move_m {
            c.depth_moved.push(depth::DepthMove {
                across_m: Some(slide),
                ..d.clone()
            });
        }
    }
}

/// The rectangle around two rectangles.
pub fn bounding(a: &FaceRect, b: &FaceRect) -> FaceRect {
    let (x0, y0) = (a.x.min(b.x), a.y.min(b.y));
    let (x1, y1) = ((a.x + a.w).max(b.x + b.w), (a.y + a.h).max(b.y + b.h));
    FaceRect {
        x: x0,
        y: y0,
        w: x1 - x0,
        h: y1 - y0,
        ..*a
    }
}

/// The rectangle two rectangles share, if they overlap.
pub fn intersection(a: &FaceRect, b: &FaceRect) -> Option<FaceRect> {
    let (x0, y0) = (a.x.max(b.x), a.y.max(b.y));
    let (x1, y1) = ((a.x + a.w).min(b.x + b.w), (a.y + a.h).min(b.y + b.h));
    (x1 > x0 && y1 > y0).then_some(FaceRect {
        x: x0,
        y: y0,
        w: x1 - x0,
        h: y1 - y0,
        ..*a
    })
}

/// Where the box the robot took can have stood (on the shelf plane): the rectangle around
/// every placement of its front face, `size` (w, h) from the records of the box its scanner
/// read, that holds the commanded face `at` within [`PULLED_SLACK_M`] — or, where `at` is
/// wider or taller than the box (a face the plan's segmenter drew over it and a neighbour),
/// `at`'s centre, where the gripper went. A face the segmenter drew over the pulled box and
/// its neighbours is pulled whole in the twin's world ([`face_at`]), but only the pulled box's
/// pixels change by design: a neighbour under that face that moved changes pixels outside
/// this rectangle. On fresh reporting seed 53 (`bench twin --orders 300 --depth`, order 215)
/// the twin pulled a face 81 cm wide for a box of 25 cm and left out the pixels of a
/// neighbour that moved 1.3 cm and came upright.
pub fn pulled_zone(at: &FaceRect, size: [f64; 2]) -> FaceRect {
    let t = PULLED_SLACK_M;
    // The extent of the box's places along one side, `t` beyond the box's own reach.
    let span = |lo: f64, len: f64, box_len: f64| {
        if len <= box_len + t {
            (lo + len - box_len - t, lo + box_len + t)
        } else {
            let c = lo + len / 2.0;
            (c - box_len - t, c + box_len + t)
        }
    };
    let (x0, x1) = span(at.x, at.w, size[0]);
    let (y0, y1) = span(at.y, at.h, size[1]);
    // It stands on or above the shelf's floor.
    let y0 = y0.max(-t);
    FaceRect {
        x: x0,
        y: y0,
        w: x1 - x0,
        h: y1 - y0,
        ..*at
    }
}

/// The least width and height (m) of a piece of the pulled face beyond the pulled box's reach
/// ([`pulled_part`]) that the pixel check reads: 8 pixels at the rack's distance.
pub const BEYOND_MIN_M: f64 = 0.03;

/// Splits the face the twin pulled, `vacated`, at `zone` (where the pulled box can have
/// stood, [`pulled_zone`]): the part inside it, whose pixels change by design (None where the
/// two do not meet), and the pieces outside it of at least [`BEYOND_MIN_M`] each way — the
/// parts of a face the segmenter drew over the pulled box and its neighbours that are the
/// neighbours', which the pixel check holds to "unchanged" ([`unchanged_pixels_left_out`]).
pub fn pulled_part(vacated: &FaceRect, zone: &FaceRect) -> (Option<FaceRect>, Vec<FaceRect>) {
    let Some(i) = intersection(vacated, zone) else {
        return (None, vec![*vacated]);
    };
    let v = vacated;
    let rect = |x0: f64, x1: f64, y0: f64, y1: f64| FaceRect {
        x: x0,
        y: y0,
        w: x1 - x0,
        h: y1 - y0,
        ..*v
    };
    let pieces = [
        rect(v.x, i.x, v.y, v.y + v.h),
        rect(i.x + i.w, v.x + v.w, v.y, v.y + v.h),
        rect(i.x, i.x + i.w, v.y, i.y),
        rect(i.x, i.x + i.w, i.y + i.h, v.y + v.h),
    ];
    let beyond = pieces
        .into_iter()
        .filter(|p| p.w >= BEYOND_MIN_M && p.h >= BEYOND_MIN_M)
        .collect();
    (Some(i), beyond)
}

/// How far the faces and pixels the pulled box explains may reach beyond its size (m): a
/// centimetre of error in recorded sizes, the pixels a changed region is grown by, and the
/// segmenter's typical edge error on the faces it left.
pub const PULLED_SLACK_M: f64 = 0.03;

/// The least angle (°) the pulled box's face must show in the frame before for
/// [`pulled_box_left_out`] to place it turned: over the spread of an upright face's edge
/// angles ([`turn::FACE_ANGLE_AGREE_DEG`]).
pub const PULLED_TURN_DEG: f64 = 1.0;

/// How far a moved face's changed pixels may lie beyond the pulled box's front face (m): the
/// centimetre of error in recorded sizes.
pub const PULLED_FRONT_SLACK_M: f64 = 0.01;

/// Leaves out of `c` the faces gone (`missing`) and the change no face explains
/// (`unexplained`, with the camera and the shelf's depth to place it) that the box the robot
/// took explains: the robot's scanner read that box at the commanded face, and its records
/// give its front face, `size` (w, h). A box is one rectangle of that size holding `base`
/// (the commanded box and the face the twin pulled, [`bounding`]), standing on or above the
/// shelf's floor; a segmenter that saw it in pieces, or merged a piece of it with a
/// neighbour, leaves those pieces missing and their pixels changed after the pull, and a
/// face drawn over a piece of it and a neighbour is seen elsewhere once the piece left. Each
/// missing face, each changed region and each moved face (`moved`: its changed pixels, from
/// the pixel check) near `base` — within reach of any such rectangle — is left out only when
/// one placement of the box holds all of them (faces on the shelf plane, regions in the frame
/// with the box's top and sides, `capture::Camera::px_box_to_depth`, each within
/// [`PULLED_SLACK_M`]; of a moved face, all its changed pixels but as many as the pixel check
/// lets a still face change, on the box's front face within [`PULLED_FRONT_SLACK_M`]);
/// otherwise none is. A box that stood turned (`turned_deg`: the angle its face's edges
/// showed in the frame before, [`turn::face_angle_deg`]) is placed as the upright rectangle
/// around its turned front (`w cos θ + h sin θ` by `w sin θ + h cos θ`), which holds what it
/// covered and the corners beside it. A neighbour that
/// fell too leaves change beyond the box, so nothing is left out and the twin alarms; what it
/// cannot tell apart is a box wholly inside the pulled one's place, which no box can be.
pub fn pulled_box_left_out(
    c: &mut Compared,
    expected: &[FaceRect],
    base: &FaceRect,
    size: [f64; 2],
    turned_deg: Option<f64>,
    cam: Option<(&stackpick_capture::Camera, f64)>,
    moved: &[FacePixels],
) {
    let t = PULLED_SLACK_M;
    // A box that stands turned by θ covers the upright rectangle around its turned front.
    let (w, h) = match turned_deg {
        Some(deg) => {
            let (sin, cos) = deg.to_radians().abs().sin_cos();
            (size[0] * cos + size[1] * sin, size[0] * sin + size[1] * cos)
        }
        None => (size[0], size[1]),
    };
    if base.w > w + t || base.h > h + t {
        return;
    }
    // Lower-left corners of the placements: x0 in [xa, xb], y0 in [ya, yb].
    let (xa, xb) = (base.x + base.w - w - t, base.x + t);
    let (ya, yb) = ((base.y + base.h - h - t).max(-t), base.y + t);
    if yb < ya {
        return;
    }
    let grown = |x0: f64, y0: f64, ww: f64, hh: f64| FaceRect {
        x: x0 - t,
        y: y0 - t,
        w: ww + 2.0 * t,
        h: hh + 2.0 * t,
        ..*base
    };
    let zone = grown(xa, ya, xb - xa + w, yb - ya + h);
    let px_of = |r: &FaceRect| cam.and_then(|(cam, depth)| cam.px_box_to_depth(r, depth));
    let faces: Vec<FaceRect> = c
        .missing
        .iter()
        .filter_map(|id| expected.iter().find(|f| f.id == *id).copied())
        .filter(|f| inside_share(f, &zone) > 0.0)
        .collect();
    let zone_px = px_of(&zone);
    let regions: Vec<[f64; 4]> = c
        .unexplained
        .iter()
        .map(|r| r.px.map(f64::from))
        .filter(|r| {
            zone_px.is_some_and(|z| r[0] < z[2] && r[2] > z[0] && r[1] < z[3] && r[3] > z[1])
        })
        .collect();
    // Moved faces near the box, with their changed pixels (none without the frames): a face
    // the segmenter drew over a piece of the pulled box and a neighbour is seen elsewhere
    // once the piece left, though only the pulled box's pixels changed.
    let moved: Vec<&FacePixels> = moved
        .iter()
        .filter(|m| c.moved.contains(&m.id))
        .filter(|m| {
            expected
                .iter()
                .find(|f| f.id == m.id)
                .is_some_and(|f| inside_share(f, &zone) > 0.0)
        })
        .collect();
    if faces.is_empty() && regions.is_empty() && moved.is_empty() {
        return;
    }
    let holds = |outer: &FaceRect, f: &FaceRect| {
        f.x >= outer.x
            && f.y >= outer.y
            && f.x + f.w <= outer.x + outer.w
            && f.y + f.h <= outer.y + outer.h
    };
    let within = |outer: &[f64; 4], r: &[f64; 4]| {
        r[0] >= outer[0] && r[1] >= outer[1] && r[2] <= outer[2] && r[3] <= outer[3]
    };
    let step = 0.005;
    let (nx, ny) = (
        ((xb - xa) / step).ceil() as usize,
        ((yb - ya) / step).ceil() as usize,
    );
    let fits = (0..=nx).any(|i| {
        let x0 = (xa + i as f64 * step).min(xb);
        (0..=ny).any(|j| {
            let y0 = (ya + j as f64 * step).min(yb);
            let p = grown(x0, y0, w, h);
            let o = px_of(&p);
            // A moved face's change lies on the box's front face, within the centimetre of
            // its recorded size: a neighbour's own slide changes pixels beside it too.
            let front = cam.and_then(|(cam, _)| {
                cam.px_box(&FaceRect {
                    x: x0 - PULLED_FRONT_SLACK_M,
                    y: y0 - PULLED_FRONT_SLACK_M,
                    w: w + 2.0 * PULLED_FRONT_SLACK_M,
                    h: h + 2.0 * PULLED_FRONT_SLACK_M,
                    ..*base
                })
            });
            faces.iter().all(|f| holds(&p, f))
                && (regions.is_empty() || o.is_some_and(|o| regions.iter().all(|r| within(&o, r))))
                && (moved.is_empty()
                    || front.is_some_and(|o| {
                        moved.iter().all(|m| {
                            let outside = m.changed.iter().filter(|q| {
                                !((o[0]..o[2]).contains(&q[0]) && (o[1]..o[3]).contains(&q[1]))
                            });
                            outside.count() <= m.most
                        })
                    }))
        })
    });
    tracing::debug!(
        fits,
        ?faces,
        ?regions,
        moved = moved.len(),
        "pulled box placed"
    );
    if !fits {
        return;
    }
    let gone: Vec<u32> = faces.iter().map(|f| f.id).collect();
    c.missing.retain(|id| !gone.contains(id));
    c.moved.retain(|id| !moved.iter().any(|m| m.id == *id));
    c.unexplained.retain(|r| {
        let r = r.px.map(f64::from);
        !regions.contains(&r)
    });
}

/// What a step took out, for the pixel check: the face of the wall before it that the twin
/// pulled in its world ([`vacated`]; in [`check_step`] as far as the pulled box can reach,
/// [`pulled_part`], with the pieces beyond it in `beyond`), the commanded face (the plan's,
/// where the gripper went; in [`check_step`] joined with the pieces of it that left,
/// [`commanded_box`]), and how deep a box may reach into the shelf (its depth).
#[derive(Debug, Clone, Copy)]
pub struct Taken<'a> {
    pub vacated: Option<&'a FaceRect>,
    /// The pieces of the face the twin pulled beyond the pulled box's reach ([`pulled_part`]):
    /// their pixels count as any face's, and a piece that changed goes into `unexplained`.
    pub beyond: &'a [FaceRect],
    pub at: Option<&'a FaceRect>,
    pub depth_m: f64,
}

/// [`unchanged_left_out`] for faces on the shelf plane seen through `cam` in the frames
/// `before` and `after` (one pose) — with `p.match_exposure`, `before` first brought to
/// `after`'s exposure ([`exposure_matched`]) —, a change being a difference beyond
/// [`noise_delta`]; with
/// `p.vacated_left_out`, the pixels of the box pulled out are not counted: its face before
/// the step extruded to the shelf's depth ([`stackpick_capture::Camera::px_box_to_depth`]),
/// grown by a pixel — its top and side faces go with it too. With `p.unexplained`, the
/// regions that changed outside the pulled box and the commanded face
/// ([`unexplained_changes`]) go into `c.unexplained`.
pub fn unchanged_pixels_left_out(
    c: &mut Compared,
    expected: &[FaceRect],
    seen: &[FaceRect],
    cam: &stackpick_capture::Camera,
    (before, after): (&image::RgbImage, &image::RgbImage),
    p: PixelCheck,
    taken: Taken<'_>,
) -> Vec<FacePixels> {
    let gains = p
        .match_exposure
        .then(|| exposure_matched(before, after))
        .flatten();
    let before = gains.as_ref().unwrap_or(before);
    let p = PixelCheck {
        delta: noise_delta(before, after, p.delta),
        ..p
    };
    let grown = |f: &FaceRect| {
        cam.px_box_to_depth(f, taken.depth_m)
            .map(|s| [s[0] - 1.0, s[1] - 1.0, s[2] + 1.0, s[3] + 1.0])
    };
    let skip = taken.vacated.filter(|_| p.vacated_left_out).and_then(grown);
    if let Some(u) = p.unexplained {
        // The pulled box's pixels and the commanded face's (the box the gripper took, seen
        // in pieces or not) change by design.
        let boxes: Vec<[f64; 4]> = taken
            .vacated
            .into_iter()
            .chain(taken.at)
            .filter_map(grown)
            .collect();
        c.unexplained = unexplained_changes(before, after, p.delta, &boxes, u);
    }
    let changed = |f: &FaceRect| {
        // Behind the camera: not known to be unchanged.
        cam.px_box(f).map_or(f64::INFINITY, |px| {
            changed_rows_outside(before, after, px, p.delta, skip)
        })
    };
    // With a creep allowed: the face's pixels under the best shift of the frame before within
    // it, less the half pixel each pixel may move beyond the shift (pixels a metre on the
    // shelf plane read off the face's own pixel box).
    let crept = |f: &FaceRect| {
        let zero = changed(f);
        match (p.creep_m, cam.px_box(f)) {
            (Some(m), Some(px)) if zero > p.at_most && f.w > 0.0 => {
                let reach = m * (px[2] - px[0]) / f.w - creep::SLACK_PX;
                let s = creep::best_shift(before, after, px, p.delta, skip, reach, creep::SLACK_PX);
                tracing::debug!(face = f.id, zero, ?s, reach, "creep");
                s.map_or(zero, |s| s.rows)
            }
            _ => zero,
        }
    };
    // A piece of the pulled face beyond the pulled box changed as a face changes (a creep
    // allowed): a neighbour under a face drawn over both moved. Its changed pixels, for the
    // pulled box to explain if it can.
    for b in taken.beyond {
        let Some(px) = cam.px_box(b) else {
            continue;
        };
        let rows = crept(b);
        if rows <= p.at_most {
            continue;
        }
        let (changed, _) = changed_pixels(before, after, px, p.delta, skip);
        if !changed.is_empty() {
            let (u0, v0, u1, v1) = changed.iter().fold(
                (f64::MAX, f64::MAX, f64::MIN, f64::MIN),
                |(a, b, c, d), q| (a.min(q[0]), b.min(q[1]), c.max(q[0]), d.max(q[1])),
            );
            tracing::debug!(
                ?b,
                rows,
                n = changed.len(),
                "pulled face changed beyond the box"
            );
            c.unexplained.push(ChangedRegion {
                px: [
                    u0.floor() as u32,
                    v0.floor() as u32,
                    u1.floor() as u32 + 1,
                    v1.floor() as u32 + 1,
                ],
                area: changed.len() as u32,
            });
        }
    }
    unchanged_left_out(c, expected, seen, crept, p.at_most);
    if let Some(min_deg) = p.turn_deg {
        for e in expected {
            if c.moved.contains(&e.id) || changed(e) <= p.at_most {
                continue;
            }
            // A face seen after the step in pieces (two or more seen faces inside it) was
            // drawn over boxes of their own: its edges are theirs in part (one box's top
            // beside another's, higher), so each piece's edges are read instead.
            let pieces: Vec<&FaceRect> = seen
                .iter()
                .filter(|s| inside_share(s, e) >= PIECE_SHARE)
                .collect();
            let read = if pieces.len() >= 2 { pieces } else { vec![e] };
            let turned = read.iter().any(|r| {
                let Some(px) = cam.px_box(r) else {
                    return false;
                };
                let turns = turn::edge_turns_deg(before, after, px, &turn::EDGE_FIT);
                let agreed = turn::agreed_turn_deg(&turns, min_deg);
                tracing::debug!(face = e.id, read = r.id, ?turns, ?agreed, "edge turns");
                agreed.is_some()
            });
            if turned {
                c.moved.push(e.id);
            }
        }
        c.moved.sort_unstable();
    }
    // The changed pixels of the faces still moved, for what the pulled box explains.
    c.moved
        .iter()
        .filter_map(|id| expected.iter().find(|e| e.id == *id))
        .filter_map(|e| {
            let px = cam.px_box(e)?;
            let (changed, side) = changed_pixels(before, after, px, p.delta, skip);
            Some(FacePixels {
                id: e.id,
                changed,
                most: (p.at_most * side).floor() as usize,
            })
        })
        .collect()
}

/// A face's changed pixels between the frames before and after a step (their centres, as
/// [`changed_rows`] counts them) and how many of them may change for it to count unchanged.
#[derive(Debug, Clone, PartialEq)]
pub struct FacePixels {
    pub id: u32,
    pub changed: Vec<[f64; 2]>,
    pub most: usize,
}

/// The centres of the pixels [`changed_rows_outside`] counts as changed, and the box's
/// shorter side in pixels (0 for a box with no pixel in the frame).
pub fn changed_pixels(
    before: &image::RgbImage,
    after: &image::RgbImage,
    px: [f64; 4],
    delta: u8,
    skip: Option<[f64; 4]>,
) -> (Vec<[f64; 2]>, f64) {
    let Some([u0, v0, u1, v1]) = inner_px(before, after, px) else {
        return (vec![], 0.0);
    };
    let mut out = Vec::new();
    for v in v0..v1 {
        for u in u0..u1 {
            let c = [f64::from(u) + 0.5, f64::from(v) + 0.5];
            let skipped =
                skip.is_some_and(|s| (s[0]..s[2]).contains(&c[0]) && (s[1]..s[3]).contains(&c[1]));
            if !skipped && pixel_changed(before, after, u, v, delta) {
                out.push(c);
            }
        }
    }
    (out, f64::from((u1 - u0).min(v1 - v0)))
}

/// Share of a face inside another above which it is taken for a piece of it.
pub const PIECE_SHARE: f64 = 0.8;

/// Leaves out of `c` what a segmenter's regrouping explains, where no box needs to have moved:
/// a face seen that lies inside an expected one (a box seen in two pieces), an expected face
/// that lies inside one seen (two boxes seen as one), and a face off its place because the
/// face matched to it is such a merge (it holds another expected face too) or a piece (the
/// expected face holds two seen ones). A box that moved stays moved: the face seen of it is its
/// own size and holds no neighbour; one that fell leaves its place empty. (On development seed
/// 31, 100 orders with the model: false alarms 14 → 6 of ~250 steps, surprises caught 12 either
/// way.)
pub fn restructured(c: &mut Compared, expected: &[FaceRect], seen: &[FaceRect]) {
    let of = |faces: &[FaceRect], id: u32| faces.iter().find(|f| f.id == id).copied();
    c.unexpected.retain(|id| {
        of(seen, *id).is_none_or(|s| !expected.iter().any(|e| inside_share(&s, e) >= PIECE_SHARE))
    });
    c.missing.retain(|id| {
        of(expected, *id).is_none_or(|e| !seen.iter().any(|s| inside_share(&e, s) >= PIECE_SHARE))
    });
    c.moved
        .retain(|id| of(expected, *id).is_none_or(|e| !regrouped(&e, expected, seen)));
}

/// The expected face `e` is seen regrouped: inside a seen face that holds another expected
/// face too (a merge), or holding two seen faces (pieces) — its edges then say nothing of
/// where its box is.
pub fn regrouped(e: &FaceRect, expected: &[FaceRect], seen: &[FaceRect]) -> bool {
    let merged = seen.iter().any(|s| {
        inside_share(e, s) >= PIECE_SHARE
            && expected
                .iter()
                .any(|q| q.id != e.id && inside_share(q, s) >= PIECE_SHARE)
    });
    let pieces = seen
        .iter()
        .filter(|s| inside_share(s, e) >= PIECE_SHARE)
        .count();
    merged || pieces >= 2
}

/// Share of `a`'s area inside `b`.
pub fn inside_share(a: &FaceRect, b: &FaceRect) -> f64 {
    let ix = ((a.x + a.w).min(b.x + b.w) - a.x.max(b.x)).max(0.0);
    let iy = ((a.y + a.h).min(b.y + b.h) - a.y.max(b.y)).max(0.0);
    let area = a.w * a.h;
    if area <= 0.0 { 0.0 } else { ix * iy / area }
}

/// Matches expected faces with seen ones (greedily, by overlap) and says what differs beyond
/// `tol` ([`moved_beyond`]).
pub fn compare(expected: &[FaceRect], seen: &[FaceRect], tol: &Tolerance) -> Compared {
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (i, e) in expected.iter().enumerate() {
        for (j, s) in seen.iter().enumerate() {
            let o = iou(e, s);
            if o >= MATCH_IOU {
                pairs.push((o, i, j));
            }
        }
    }
    pairs.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
    let (mut used_e, mut used_s) = (vec![false; expected.len()], vec![false; seen.len()]);
    let mut out = Compared::default();
    for (_, i, j) in pairs {
        if used_e[i] || used_s[j] {
            continue;
        }
        used_e[i] = true;
        used_s[j] = true;
        let d = edge_deviation(&expected[i], &seen[j]);
        out.max_deviation_m = out.max_deviation_m.max(d);
        if moved_beyond(&expected[i], &seen[j], tol) {
            out.moved.push(expected[i].id);
        }
    }
    out.missing = expected
        .iter()
        .zip(&used_e)
        .filter(|(_, u)| !**u)
        .map(|(f, _)| f.id)
        .collect();
    out.unexpected = seen
        .iter()
        .zip(&used_s)
        .filter(|(_, u)| !**u)
        .map(|(f, _)| f.id)
        .collect();
    out.moved.sort_unstable();
    out.missing.sort_unstable();
    out.unexpected.sort_unstable();
    out
}

/// The face of `faces` whose rectangle holds the centre of `at` (where the gripper goes);
/// where the segmenter drew more than one face over that point (a face merged over several
/// boxes beside one of the box alone), the one most like `at` ([`iou`]; the first of equals):
/// the gripper takes the box the plan saw as `at`. Taking the first of them made the twin pull
/// a merged face a metre wide on reporting seed 51 (`bench twin --only 49`, session 35), so the
/// pixel check left that whole face's pixels out as the pulled box's and a box carried off
/// the shelf from on top of the pulled one raised no alarm.
pub fn face_at<'a>(faces: &'a [FaceRect], at: &FaceRect) -> Option<&'a FaceRect> {
    let (cx, cy) = (at.x + at.w / 2.0, at.y + at.h / 2.0);
    faces
        .iter()
        .filter(|f| (f.x..f.x + f.w).contains(&cx) && (f.y..f.y + f.h).contains(&cy))
        .reduce(|best, f| if iou(f, at) > iou(best, at) { f } else { best })
}

/// The least width and height (m) of a piece of the pulled face beyond the commanded one
/// that the twin's world takes for a box of its own ([`split_pulled`]). The generator's
/// smallest face is 15 cm each way; on development seeds 35 and 31 (`bench twin --depth`,
/// session 37) every piece split off at 3 cm (as [`BEYOND_MIN_M`]) that changed a decision was
/// a sliver of 3.0–6.3 cm along the top of the pulled face — the frame before drew the face
/// taller than the plan's frame did — which the twin's world then dropped off the pulled
/// box: six steps refused before them, five of which were taken cleanly without the split.
pub const SPLIT_MIN_M: f64 = 0.10;

/// The wall `before` as the twin's world holds it for pulling its face `id` at the commanded
/// face `at`: that face cut to the commanded one (the box the plan saw there, as the twin
/// holds every face: as seen), and each piece of it beyond, at least [`SPLIT_MIN_M`] each
/// way ([`pulled_part`]), a face of its own, numbered on from the wall's highest id (thinner
/// pieces are left out, as gaps). A face the segmenter drew over the pulled box and its
/// neighbours is then not pulled whole: the neighbours stay in the world, and one resting
/// on the pulled box is dragged there as on the rack. Where no such piece is the wall is as
/// seen. A piece's id is in the prediction's `moved`, `clear` and `fallen` like a face's, but
/// no face of the frame has it. What this gets wrong: where the plan's face was a piece of
/// the box (a seam its print shows) and the frame before is right, the split keeps the rest of
/// the box under what rests on it — reporting seed 55's order 275 (README, session 37), one
/// box carried off that pulling the face whole had refused.
pub fn split_pulled(before: &[FaceRect], id: u32, at: &FaceRect) -> Vec<FaceRect> {
    let Some(pulled) = before.iter().find(|f| f.id == id) else {
        return before.to_vec();
    };
    let (Some(part), mut pieces) = pulled_part(pulled, at) else {
        return before.to_vec();
    };
    pieces.retain(|p| p.w >= SPLIT_MIN_M && p.h >= SPLIT_MIN_M);
    if pieces.is_empty() {
        return before.to_vec();
    }
    tracing::debug!(?pulled, ?at, ?pieces, "pulled face split");
    let next = before.iter().map(|f| f.id).max().unwrap_or(0) + 1;
    before
        .iter()
        .map(|f| if f.id == id { part } else { *f })
        .chain(
            pieces
                .into_iter()
                .zip(next..)
                .map(|(p, id)| FaceRect { id, ..p }),
        )
        .collect()
}

/// What the twin knows of the world besides the faces: the shelf and friction the decisions
/// assume, the edge error faces are rebuilt for, and how the robot takes a box out (a pull at
/// that speed, or at once when None).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorldModel {
    pub shelf: Shelf,
    pub friction: f64,
    pub noise_m: f64,
    pub pull: Option<Pull>,
}

/// The wall the twin expects after a step.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Prediction {
    /// The face of the wall before the step the robot takes out (None: no face there).
    pub face: Option<u32>,
    /// The other faces where the twin expects them: moved as its world moved them when that
    /// is a clear collapse (`clear`), else where they were seen; those it drops are gone.
    pub faces: Vec<FaceRect>,
    /// Faces the twin's world moved beyond the tolerance or turned more than 2° (reported; a
    /// motion under the clear thresholds is within what a world rebuilt from faces seen to
    /// ±5 mm gets wrong, so the wall is expected as seen there).
    pub moved: Vec<u32>,
    /// Faces the twin's world moved clearly (more than 3 cm or 5°, the clear thresholds of the
    /// MuJoCo cross-check) or dropped off the shelf: a collapse it predicts.
    pub clear: Vec<u32>,
    /// Faces the twin's world dropped off the shelf.
    pub fallen: Vec<u32>,
}

/// A motion the twin's world is trusted on: beyond 3 cm or 5°.
pub const CLEAR_DISPLACEMENT_M: f64 = 0.03;
pub const CLEAR_ROTATION_DEG: f64 = 5.0;

/// Predicts the wall after the robot takes out the box at `at` from the wall seen as `before`:
/// the faces, the pulled one split at `at` ([`split_pulled`]), rebuilt into a scene
/// ([`rebuild_scene`], as the physics assessors do) and run
/// twice in rapier for as long as the step takes — once as it is (the null run) and once with
/// the box pulled ([`Twin::pull`]) or removed. What the step does is the difference between the
/// two: each face moves by its box's displacement from the null run where that is a clear
/// collapse (see [`Prediction`]).
///
/// The camera's evidence comes first, as in the planner's rehearsal: the camera saw this wall
/// standing, so what the model of it does on its own (boxes it cannot hold, a grid of small
/// boxes that creeps) is the model's error, not the step's. Boxes the null run moves beyond the
/// thresholds away from the removal are held in place in both runs; motion the twin cannot
/// trace to the removal (through a chain of moving boxes touching the removed one,
/// `stackpick_classify::observed::traced_to_removal`) is expected where it was seen.
pub fn predict(
    before: &[FaceRect],
    at: &FaceRect,
    world: &WorldModel,
    tol: Tolerance,
) -> Prediction {
    let face = face_at(before, at).map(|f| f.id);
    let Some(id) = face else {
        return Prediction {
            face,
            faces: before.to_vec(),
            moved: vec![],
            clear: vec![],
            fallen: vec![],
        };
    };
    // The twin's world: the wall seen, the pulled face split at the commanded face (the box
    // the plan saw there, [`split_pulled`]).
    let world_faces = split_pulled(before, id, at);
    let cfg = PhysicsConfig::execution();
    let rebuild = RebuildConfig::for_noise(world.noise_m);
    let scene = rebuild_scene("twin", &world_faces, world.shelf, world.friction, &rebuild);
    let touch = touch_tol(world.noise_m);
    let removed: BTreeSet<u32> = [id].into();
    let near = near_removal(&scene, &removed, touch);
    // A pull takes about as long as its distance at its speed; the null run spans it too.
    let pull_s = world.pull.map_or(0.0, |p| {
        (world.shelf.depth + p.clear_m + p.lift_m) / p.speed_m_s
    });
    let run = |pinned: &[u32], step: bool| -> HashMap<u32, BoxPose> {
        let mut twin = Twin::with_fixed(&scene, &cfg, |b| pinned.contains(&b));
        twin.simulate(cfg.settle_s);
        if step {
            match world.pull {
                Some(p) => {
                    twin.pull(id, p.speed_m_s, p.clear_m, p.lift_m);
                }
                None => twin.remove(&[id]),
            }
            twin.simulate(cfg.simulate_s);
        } else {
            twin.simulate(cfg.simulate_s + pull_s);
        }
        twin.poses().into_iter().collect()
    };
    // The model on its own: what it cannot hold, away from the removal, is held.
    let spawn: HashMap<u32, BoxPose> = Twin::new(&scene, &cfg).poses().into_iter().collect();
    let free = run(&[], false);
    let pinned: Vec<u32> = free
        .iter()
        .filter(|(b, p)| {
            spawn.get(b).is_some_and(|s| {
                let m = stackpick_twin::physics::motion(**b, s, p);
                m.displacement_m > cfg.displacement_threshold_m
                    || m.rotation_deg > cfg.rotation_threshold_deg
            })
        })
        .map(|(b, _)| *b)
        .filter(|b| !near.contains(b) && *b != id)
        .collect();
    let null = if pinned.is_empty() {
        free
    } else {
        run(&pinned, false)
    };
    let now = run(&pinned, true);
    let off_shelf = |p: &BoxPose| p.centre[2] < 0.0 || p.centre[1] < 0.0;
    // What the step changes beyond the tolerance (or drops), then what of it the removal explains.
    let mut beyond = Vec::new();
    for f in world_faces.iter().filter(|f| f.id != id) {
        let Some(then) = null.get(&f.id) else {
            continue;
        };
        let changed = match now.get(&f.id) {
            None => true,
            Some(p) if off_shelf(p) => true,
            Some(p) => {
                let (dx, dy) = (p.centre[0] - then.centre[0], p.centre[1] - then.centre[1]);
                dx.abs().max(dy.abs()) > tol.edge_m
                    || stackpick_twin::physics::motion(f.id, then, p).rotation_deg
                        > cfg.rotation_threshold_deg
            }
        };
        if changed {
            beyond.push(f.id);
        }
    }
    let traced = traced_to_removal(&scene, &removed, &beyond, touch);
    let (mut faces, mut moved, mut clear, mut fallen) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for f in world_faces.iter().filter(|f| f.id != id) {
        // A piece of the pulled face beyond the commanded one is in the twin's world, not
        // among the faces expected (the pixel check holds it unchanged, [`pulled_part`]).
        let seen = before.iter().any(|b| b.id == f.id);
        let then = null.get(&f.id);
        let (Some(then), true) = (then, traced.contains(&f.id)) else {
            // Not changed, not in the rebuilt world (clipped away), or changed on the model's
            // own account: expected where it was seen.
            if seen {
                faces.push(*f);
            }
            continue;
        };
        match now.get(&f.id) {
            Some(p) if !off_shelf(p) => {
                let (dx, dy) = (p.centre[0] - then.centre[0], p.centre[1] - then.centre[1]);
                let m = stackpick_twin::physics::motion(f.id, then, p);
                moved.push(f.id);
                if m.displacement_m > CLEAR_DISPLACEMENT_M || m.rotation_deg > CLEAR_ROTATION_DEG {
                    clear.push(f.id);
                    if seen {
                        faces.push(FaceRect {
                            x: f.x + dx,
                            y: f.y + dy,
                            ..*f
                        });
                    }
                } else if seen {
                    faces.push(*f);
                }
            }
            _ => {
                fallen.push(f.id);
                clear.push(f.id);
            }
        }
    }
    Prediction {
        face,
        faces,
        moved,
        clear,
        fallen,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn f(id: u32, x: f64, y: f64, w: f64, h: f64) -> FaceRect {
        FaceRect { id, x, y, w, h }
    }

    /// The twin's prediction for pulling `before[0]`: the others where they are.
    fn first_pulled(before: &[FaceRect]) -> Prediction {
        pulled(before, before[0].id)
    }

    /// The twin's prediction for pulling face `id` of `before`: the others where they are.
    fn pulled(before: &[FaceRect], id: u32) -> Prediction {
        Prediction {
            face: Some(id),
            faces: before.iter().filter(|f| f.id != id).copied().collect(),
            moved: vec![],
            clear: vec![],
            fallen: vec![],
        }
    }

    /// [`check_step`] for pulling face `id` of `before` at the commanded face `at`, on two
    /// drawn frames of the rack camera `cam` (one pose), with the pixel check `p` and the
    /// pulled box's recorded size; an 8 mm tolerance (5 cm for one edge), the rack's depth.
    #[allow(clippy::too_many_arguments)]
    fn check_drawn(
        before: &[FaceRect],
        id: u32,
        observed: &[FaceRect],
        at: &FaceRect,
        cam: &stackpick_capture::Camera,
        (before_img, after_img): (&image::RgbImage, &image::RgbImage),
        p: PixelCheck,
        size: Option<[f64; 2]>,
    ) -> Compared {
        let tol = Tolerance {
            edge_m: 0.008,
            single_edge_m: 0.05,
        };
        let frames = StepFrames {
            cam,
            before: before_img,
            after: after_img,
            depth: None,
        };
        check_step(
            before,
            &pulled(before, id),
            observed,
            &tol,
            Some(at),
            Some((p, frames)),
            rack_shelf().depth,
            size,
        )
    }

    /// Two frames of one pose: a grey wall with a 40 × 40 px box that slides 3 px to the right
    /// in the second. Its pixel box sees the slide (its trailing edge uncovers 3 columns of the
    /// wall, 2 of them inside the box shrunk by a pixel: 2 rows of its shorter side; a textured
    /// face would change inside too), a box elsewhere sees nothing; one pixel of noise
    /// under `delta` is no change. So a face seen moved where nothing changed is left out of the
    /// check, and one whose pixels changed stays, as do missing and new faces alike.
    /// The box the robot took, 16 × 57.4 cm by its records, seen as three faces: the commanded
    /// one at its top (19 cm), two side by side under it, and its lowest part merged with a
    /// neighbour (a face that stays, its pixels changed where the box was). After the pull the
    /// two pieces are missing and the lowest part's pixels changed: one placement of the box
    /// holds them all, so none of it is an alarm; a face far off stays missing. A box that
    /// fell from on top of it too (a face gone above its top) is more than one box holds:
    /// nothing is left out. A box smaller than the faces taken explains nothing.
    #[test]
    fn what_the_pulled_box_explains() {
        let cam = stackpick_capture::Camera::facing(2.6, 2.2, 1280, 720);
        let at = f(5, 0.951, 0.386, 0.16, 0.189);
        let pieces = [
            f(6, 0.951, 0.189, 0.07, 0.197),
            f(7, 1.021, 0.205, 0.091, 0.181),
        ];
        let far = f(9, 2.0, 1.2, 0.3, 0.2);
        let above = f(8, 0.951, 0.575, 0.16, 0.2);
        let lowest = cam
            .px_box(&f(0, 0.952, 0.0, 0.16, 0.19))
            .map(|p| p.map(|v| v.round() as u32))
            .unwrap();
        let expected: Vec<FaceRect> = pieces.iter().copied().chain([far, above]).collect();
        let gone = |missing: Vec<u32>| Compared {
            missing,
            unexplained: vec![ChangedRegion {
                px: lowest,
                area: 3000,
            }],
            ..Compared::default()
        };
        let size = [0.16, 0.574];
        let mut c = gone(vec![6, 7, 9]);
        pulled_box_left_out(&mut c, &expected, &at, size, None, Some((&cam, 0.4)), &[]);
        assert_eq!((c.missing, c.unexplained.len()), (vec![9], 0));
        let mut c = gone(vec![6, 7, 8]);
        pulled_box_left_out(&mut c, &expected, &at, size, None, Some((&cam, 0.4)), &[]);
        assert_eq!((c.missing, c.unexplained.len()), (vec![6, 7, 8], 1));
        let mut c = gone(vec![6, 7]);
        pulled_box_left_out(
            &mut c,
            &expected,
            &at,
            [0.1, 0.15],
            None,
            Some((&cam, 0.4)),
            &[],
        );
        assert_eq!((c.missing, c.unexplained.len()), (vec![6, 7], 1));
        // Without the frames the faces alone: the pieces left out, the region left as it is.
        let mut c = gone(vec![6, 7]);
        pulled_box_left_out(&mut c, &expected, &at, size, None, None, &[]);
        assert_eq!(c.missing, Vec::<u32>::new());
    }

    /// A box that stood turned: 0.6 × 0.16 m, turned 8° about its centre (1.3, 0.6), its
    /// ends at 0.48 and 0.72 m — more than its upright height and slack (0.22 m) apart. The
    /// pieces of its two ends gone are what it explains only as it stood (its upright
    /// rectangle around the turned front is 0.616 × 0.242 m); a face beyond that is not.
    #[test]
    fn what_a_pulled_box_that_stood_turned_explains() {
        let at = f(5, 1.1, 0.52, 0.4, 0.16);
        let ends = [f(6, 1.5, 0.62, 0.09, 0.09), f(7, 1.0, 0.48, 0.09, 0.09)];
        let above = f(8, 1.2, 0.75, 0.2, 0.2);
        let far = f(9, 2.0, 1.2, 0.3, 0.2);
        let expected: Vec<FaceRect> = ends.iter().copied().chain([above, far]).collect();
        let gone = |missing: Vec<u32>| Compared {
            missing,
            ..Compared::default()
        };
        let size = [0.6, 0.16];
        let mut c = gone(vec![6, 7, 9]);
        pulled_box_left_out(&mut c, &expected, &at, size, None, None, &[]);
        assert_eq!(c.missing, vec![6, 7, 9], "upright it cannot hold both ends");
        let mut c = gone(vec![6, 7, 9]);
        pulled_box_left_out(&mut c, &expected, &at, size, Some(8.0), None, &[]);
        assert_eq!(c.missing, vec![9], "turned as it stood it holds them");
        let mut c = gone(vec![6, 7, 8]);
        pulled_box_left_out(&mut c, &expected, &at, size, Some(-8.0), None, &[]);
        assert_eq!(
            c.missing,
            vec![6, 7, 8],
            "a face above it is more than it holds"
        );
    }

    /// The shelf of the rendered tests: 2.6 × 2.2 m, 0.6 m deep.
    pub(crate) fn rack_shelf() -> Shelf {
        Shelf {
            width: 2.6,
            height: 2.2,
            depth: 0.6,
            side_walls: true,
        }
    }

    /// A box 0.4 m deep of no recorded mass.
    pub(crate) fn spec(id: u32, x: f64, y: f64, w: f64, h: f64) -> stackpick_schemas::BoxSpec {
        stackpick_schemas::BoxSpec {
            id,
            x,
            y,
            w,
            h,
            d: 0.4,
            mass: None,
        }
    }

    /// Frames of the simulated camera (one pose): the robot pulls box 1 (0.3 × 0.5 m), which
    /// the segmenter saw as its top part (the commanded face) and its lower part merged with
    /// its neighbour, box 2, into one face. After the pull the merged face is seen as box 2
    /// alone: moved, though only box 1's pixels changed. With the pulled box's recorded size
    /// one placement of it holds every changed pixel of the merged face, and the step is clean;
    /// without the size the face is moved. When box 2 also slid 2 cm (a surprise) its pixels
    /// changed beyond any placement of box 1, and it stays moved.
    #[test]
    fn a_face_merged_with_the_pulled_box_is_no_alarm() {
        use stackpick_capture::{Camera, render};
        let shelf = rack_shelf();
        let b = spec;
        let wall = [
            b(1, 1.0, 0.0, 0.3, 0.5),
            b(2, 1.3, 0.0, 0.4, 0.3),
            b(3, 0.4, 0.0, 0.5, 0.4),
        ];
        let cam = Camera::facing(shelf.width, shelf.height, 1280, 720);
        let (before_img, _) = render(&shelf, &wall, &cam, 7);
        let top = f(10, 1.0, 0.3, 0.3, 0.2);
        let merged = f(11, 1.0, 0.0, 0.7, 0.3);
        let other = f(12, 0.4, 0.0, 0.5, 0.4);
        let before = vec![top, merged, other];
        let prediction = Prediction {
            face: Some(10),
            faces: vec![merged, other],
            moved: vec![],
            clear: vec![],
            fallen: vec![],
        };
        let tol = Tolerance {
            edge_m: 0.008,
            single_edge_m: 0.05,
        };
        let check = |shift_2: f64, size: Option<[f64; 2]>| {
            let after_wall = [b(2, 1.3 + shift_2, 0.0, 0.4, 0.3), b(3, 0.4, 0.0, 0.5, 0.4)];
            let (after_img, _) = render(&shelf, &after_wall, &cam, 7);
            let observed = vec![
                f(20, 1.3 + shift_2, 0.0, 0.4, 0.3),
                f(21, 0.4, 0.0, 0.5, 0.4),
            ];
            let frames = StepFrames {
                cam: &cam,
                before: &before_img,
                after: &after_img,
                depth: None,
            };
            let c = check_step(
                &before,
                &prediction,
                &observed,
                &tol,
                Some(&top),
                Some((
                    PixelCheck {
                        creep_m: Some(CREEP_M),
                        ..PIXEL_CHECK
                    },
                    frames,
                )),
                shelf.depth,
                size,
            );
            (c.moved, c.missing, c.unexpected, c.unexplained.len())
        };
        let none = (vec![], vec![], vec![], 0);
        assert_eq!(check(0.0, Some([0.3, 0.5])), none);
        assert_eq!(check(0.0, None).0, vec![11]);
        assert_eq!(check(0.02, Some([0.3, 0.5])).0, vec![11]);
    }

    /// The segmenter drew one face over a box and the lower part of the box beside it and
    /// another over the pulled box alone, both holding the point the gripper goes to (reporting
    /// seed 51, order 49, in small). The pulled face is the one most like the commanded face,
    /// whichever comes first. Frames of the simulated camera (one pose): box 1 is pulled and
    /// box 2, resting on it, leaves the shelf with it. Pulling the right face, the pixels box 2
    /// left are change no face explains, and the twin alarms; had it pulled the merged face
    /// instead, their pixels would be the pulled box's and the step would read clean. A pull
    /// that leaves box 2 on the shelf (here: drawn where it was) is no alarm.
    #[test]
    fn the_pulled_face_is_the_one_most_like_the_commanded_face() {
        use stackpick_capture::{Camera, render};
        let shelf = rack_shelf();
        let b = spec;
        let wall = [
            b(1, 1.0, 0.0, 0.4, 0.3),
            b(2, 0.95, 0.3, 0.45, 0.3),
            b(3, 0.3, 0.0, 0.6, 0.6),
            b(4, 1.8, 0.0, 0.3, 0.3),
        ];
        let cam = Camera::facing(shelf.width, shelf.height, 1280, 720);
        let (before_img, _) = render(&shelf, &wall, &cam, 7);
        let merged = f(10, 0.3, 0.1, 1.1, 0.5);
        let pulled = f(11, 1.0, 0.0, 0.4, 0.3);
        let other = f(12, 1.8, 0.0, 0.3, 0.3);
        let before = vec![merged, pulled, other];
        let at = f(30, 1.003, 0.002, 0.395, 0.297);
        assert_eq!(face_at(&before, &at).map(|f| f.id), Some(11));
        assert_eq!(face_at(&[merged], &at).map(|f| f.id), Some(10));
        let check =
            |face: u32, after_wall: &[stackpick_schemas::BoxSpec], size: Option<[f64; 2]>| {
                let (after_img, _) = render(&shelf, after_wall, &cam, 7);
                // The segmenter after the step: what it saw before, less the face pulled.
                let observed: Vec<FaceRect> = before
                    .iter()
                    .filter(|f| f.id != face)
                    .map(|f| FaceRect {
                        id: f.id + 10,
                        ..*f
                    })
                    .collect();
                let frames = (&before_img, &after_img);
                check_drawn(
                    &before,
                    face,
                    &observed,
                    &at,
                    &cam,
                    frames,
                    PIXEL_CHECK,
                    size,
                )
            };
        let carried_off = [wall[2], wall[3]];
        let size = Some([0.4, 0.3]);
        let right = check(11, &carried_off, size);
        assert!(!right.unexplained.is_empty(), "{right:?}");
        // Pulling the merged face with no size of the pulled box known leaves its whole place
        // out: the box carried off goes unseen (the defect). With the scanner's size, the part
        // of the merged face beyond the pulled box's reach changed ([`pulled_part`]).
        let wrong = check(10, &carried_off, None);
        assert!(wrong.unexplained.is_empty(), "{wrong:?}");
        let wrong = check(10, &carried_off, size);
        assert!(!wrong.unexplained.is_empty(), "{wrong:?}");
        for face in [11, 10] {
            let stays = check(face, &[wall[1], wall[2], wall[3]], size);
            assert!(stays.clean(), "{face}: {stays:?}");
        }
    }

    /// Where the pulled box can have stood: placements of its recorded size holding the
    /// commanded face within the slack, or, for a commanded face wider than the box, its centre.
    #[test]
    fn the_pulled_zone_is_the_box_size_around_the_commanded_face() {
        let t = PULLED_SLACK_M;
        let near = |a: f64, b: f64| (a - b).abs() < 1e-12;
        // The commanded face is the box: it reaches the slack beyond it each way (not below
        // the shelf's floor by more than the slack).
        let z = pulled_zone(&f(1, 1.0, 0.0, 0.25, 0.3), [0.25, 0.3]);
        assert!(near(z.x, 1.0 - t) && near(z.x + z.w, 1.25 + t), "{z:?}");
        assert!(near(z.y, -t) && near(z.y + z.h, 0.3 + t), "{z:?}");
        // A piece of the box (10 cm of its 25): the box may reach 15 cm either way.
        let z = pulled_zone(&f(1, 1.0, 0.5, 0.1, 0.3), [0.25, 0.3]);
        assert!(
            near(z.x, 1.1 - 0.25 - t) && near(z.x + z.w, 1.0 + 0.25 + t),
            "{z:?}"
        );
        assert!(near(z.y, 0.5 - t) && near(z.y + z.h, 0.8 + t), "{z:?}");
        // A commanded face 80 cm wide over a 25 cm box: the box holds its centre (1.4).
        let z = pulled_zone(&f(1, 1.0, 0.0, 0.8, 0.3), [0.25, 0.3]);
        assert!(
            near(z.x, 1.4 - 0.25 - t) && near(z.x + z.w, 1.4 + 0.25 + t),
            "{z:?}"
        );
        // Splitting a face 81 cm wide at the zone of a 25 cm box at its left: one piece
        // beyond, to the right, from the zone's edge to the face's.
        let v = f(2, 0.98, 0.0, 0.81, 0.33);
        let zone = pulled_zone(&f(6, 1.0, 0.0, 0.25, 0.33), [0.25, 0.33]);
        let (inside, beyond) = pulled_part(&v, &zone);
        let inside = inside.unwrap();
        assert!(
            near(inside.x, 0.98) && near(inside.x + inside.w, 1.25 + t),
            "{inside:?}"
        );
        assert_eq!(beyond.len(), 1, "{beyond:?}");
        assert!(near(beyond[0].x, 1.25 + t) && near(beyond[0].x + beyond[0].w, 1.79));
        assert!(near(beyond[0].y, 0.0) && near(beyond[0].h, 0.33));
        // A face the zone holds has nothing beyond; one apart from it is all beyond.
        assert!(pulled_part(&f(3, 1.0, 0.0, 0.25, 0.33), &zone).1.is_empty());
        let far = f(4, 2.0, 0.0, 0.3, 0.3);
        assert_eq!(pulled_part(&far, &zone), (None, vec![far]));
    }

    /// Seed 53's order 215 drawn: the segmenter drew one face over the pulled box (25 cm) and
    /// the neighbour beside it, and the twin pulled that face. The neighbour, standing turned,
    /// slid 1.3 cm and came upright with the pull: its pixels beyond the pulled box's reach
    /// changed, and the twin alarms. A pull that leaves the neighbour where it was is clean.
    #[test]
    fn a_neighbour_under_the_pulled_face_that_moved_alarms() {
        use stackpick_capture::{Camera, render_posed};
        use stackpick_schemas::msg::BoxTilt;
        let shelf = rack_shelf();
        let b = spec;
        let wall = [
            b(1, 1.0, 0.0, 0.25, 0.33),
            b(2, 1.25, 0.0, 0.25, 0.33),
            b(3, 0.3, 0.0, 0.6, 0.4),
            b(4, 1.8, 0.0, 0.3, 0.3),
        ];
        let half = (1.2f64.to_radians() / 2.0).sin_cos();
        let turned = [BoxTilt {
            id: 2,
            dz: 0.0,
            rotation: [0.0, 0.0, half.0, half.1],
        }];
        let cam = Camera::facing(shelf.width, shelf.height, 1280, 720);
        let (before_img, _) = render_posed(&shelf, &wall, &turned, &cam, 7);
        let merged = f(10, 1.0, 0.0, 0.5, 0.33);
        let before = vec![merged, f(11, 0.3, 0.0, 0.6, 0.4), f(12, 1.8, 0.0, 0.3, 0.3)];
        let at = f(30, 1.002, 0.001, 0.247, 0.328);
        assert_eq!(face_at(&before, &at).map(|f| f.id), Some(10));
        let check = |n: stackpick_schemas::BoxSpec, tilts: &[BoxTilt], creep_m: Option<f64>| {
            let (after_img, _) = render_posed(&shelf, &[n, wall[2], wall[3]], tilts, &cam, 7);
            // After the step the segmenter sees the neighbour on its own.
            let mut observed: Vec<FaceRect> = before[1..].to_vec();
            observed.push(f(20, n.x, n.y, n.w, n.h));
            let p = PixelCheck {
                creep_m,
                ..PIXEL_CHECK
            };
            let frames = (&before_img, &after_img);
            check_drawn(
                &before,
                10,
                &observed,
                &at,
                &cam,
                frames,
                p,
                Some([0.25, 0.33]),
            )
        };
        let mut slid = wall[1];
        slid.x += 0.013;
        for creep_m in [None, Some(CREEP_M)] {
            let c = check(slid, &[], creep_m);
            assert!(!c.unexplained.is_empty(), "{creep_m:?}: {c:?}");
            let c = check(wall[1], &turned, creep_m);
            assert!(c.clean(), "{creep_m:?}: {c:?}");
        }
        // A neighbour that crept 2 mm (still turned) changes a column of pixels or so along
        // its edges: read as a face is, with a creep allowed, that is no alarm.
        let mut crept = wall[1];
        crept.x += 0.002;
        let c = check(crept, &turned, Some(CREEP_M));
        assert!(c.clean(), "{c:?}");
    }

    /// Frames of the simulated camera (one pose): boxes 2 (17 cm tall) and 3 (20 cm) stand
    /// side by side, and the segmenter drew one face over both, 16.5 cm tall; after the step
    /// it sees them apart. Box 3 crept 4 mm (its pixels changed; no surprise): its top, 3.5 cm
    /// above the face drawn over both, and box 2's below it read no turn of the merged face,
    /// as each piece's edges are read; box 3 turned 3° is caught on its own edges.
    #[test]
    fn a_face_seen_in_pieces_is_turned_by_its_pieces_edges() {
        use stackpick_capture::{Camera, render_posed};
        use stackpick_schemas::msg::BoxTilt;
        let shelf = rack_shelf();
        let b = spec;
        let wall = [
            b(2, 1.0, 0.0, 0.3, 0.17),
            b(3, 1.3, 0.0, 0.39, 0.2),
            b(4, 1.9, 0.0, 0.3, 0.3),
            b(5, 0.3, 0.0, 0.3, 0.3),
        ];
        let cam = Camera::facing(shelf.width, shelf.height, 1280, 720);
        let (before_img, _) = render_posed(&shelf, &wall, &[], &cam, 7);
        let expected = vec![f(10, 1.0, 0.0, 0.69, 0.165), f(12, 1.9, 0.0, 0.3, 0.3)];
        let check = |box3: stackpick_schemas::BoxSpec, tilts: &[BoxTilt]| {
            let (after_img, _) = render_posed(&shelf, &[wall[0], box3, wall[2]], tilts, &cam, 7);
            let seen = vec![
                f(20, 1.0, 0.0, 0.3, 0.17),
                f(21, box3.x, 0.0, 0.39, 0.2),
                f(12, 1.9, 0.0, 0.3, 0.3),
            ];
            let tol = Tolerance {
                edge_m: 0.008,
                single_edge_m: 0.05,
            };
            let mut c = compare_after(&expected, &seen, &tol, None);
            unchanged_pixels_left_out(
                &mut c,
                &expected,
                &seen,
                &cam,
                (&before_img, &after_img),
                PixelCheck {
                    unexplained: None,
                    turn_deg: Some(TURN_DEG),
                    creep_m: Some(CREEP_M),
                    ..PIXEL_CHECK
                },
                Taken {
                    vacated: None,
                    beyond: &[],
                    at: None,
                    depth_m: shelf.depth,
                },
            );
            c
        };
        let mut crept = wall[1];
        crept.x += 0.004;
        let c = check(crept, &[]);
        assert!(c.moved.is_empty(), "{c:?}");
        let half = (3f64.to_radians() / 2.0).sin_cos();
        let turned = [BoxTilt {
            id: 3,
            dz: 0.0,
            rotation: [0.0, 0.0, half.0, half.1],
        }];
        let c = check(wall[1], &turned);
        assert_eq!(c.moved, vec![10], "{c:?}");
    }

    /// Frames of the simulated camera (one pose): box 2 crept 4 mm, box 4 slid 12 mm (a
    /// surprise: over 1 cm). The segmenter is made to see box 2 3 cm off and a new face
    /// inside it, box 4 where it now is. Without the creep check both boxes are moved and
    /// the new face is new (their pixels changed); with it, box 2's pixels match under a shift
    /// within `CREEP_M` and it is neither moved nor the new face new, while box 4's match under
    /// none (12 mm is beyond 9 mm in all) and it stays moved.
    #[test]
    fn a_box_that_crept_is_not_moved() {
        use stackpick_capture::{Camera, render};
        let shelf = rack_shelf();
        let b = spec;
        let boxes = [
            b(1, 0.4, 0.0, 0.5, 0.3),
            b(2, 1.0, 0.0, 0.4, 0.3),
            b(3, 0.5, 0.3, 0.6, 0.25),
            b(4, 1.8, 0.0, 0.3, 0.4),
        ];
        let cam = Camera::facing(shelf.width, shelf.height, 1280, 720);
        let (before, _) = render(&shelf, &boxes, &cam, 7);
        let mut after_boxes = boxes;
        after_boxes[1].x += 0.004;
        after_boxes[3].x += 0.012;
        let (after, _) = render(&shelf, &after_boxes, &cam, 7);
        let expected: Vec<FaceRect> = boxes.iter().map(|b| f(b.id, b.x, b.y, b.w, b.h)).collect();
        let mut seen = expected.clone();
        seen[1].x += 0.03;
        seen[3].x += 0.012;
        seen.push(f(9, 1.1, 0.1, 0.1, 0.1));
        let tol = Tolerance {
            edge_m: 0.008,
            single_edge_m: 0.3,
        };
        let check = |creep_m| {
            let mut c = compare(&expected, &seen, &tol);
            unchanged_pixels_left_out(
                &mut c,
                &expected,
                &seen,
                &cam,
                (&before, &after),
                PixelCheck {
                    unexplained: None,
                    creep_m,
                    ..PIXEL_CHECK
                },
                Taken {
                    vacated: None,
                    beyond: &[],
                    at: None,
                    depth_m: shelf.depth,
                },
            );
            (c.moved, c.unexpected)
        };
        assert_eq!(check(None), (vec![2, 4], vec![9]));
        assert_eq!(check(Some(CREEP_M)), (vec![4], vec![]));
    }

    /// Frames and depth images of the simulated RGB-D camera (one pose; a RealSense D415's
    /// reading, each frame its own noise): the robot pulls box 1 from under box 3, which also
    /// rests on box 2, and friction drags box 3 1.5 cm towards the aisle. Its picture barely
    /// changes (0.6 % larger) and the faces seen after the step are those expected: without
    /// depth images the step is clean. With them the depth check finds box 3's front 1.5 cm
    /// nearer and nothing else moved; when box 3 stays put the step is clean with them too.
    #[test]
    fn a_box_dragged_towards_the_aisle_is_seen_in_depth() {
        use stackpick_capture::{Camera, DepthSensor, depth_reading, render_posed_depth};
        use stackpick_schemas::msg::BoxTilt;
        let shelf = rack_shelf();
        let b = spec;
        let boxes = [
            b(1, 0.6, 0.0, 0.5, 0.3),
            b(2, 1.1, 0.0, 0.4, 0.3),
            b(3, 0.8, 0.3, 0.6, 0.25),
            b(4, 1.9, 0.0, 0.3, 0.4),
        ];
        let cam = Camera::facing(shelf.width, shelf.height, 1280, 720);
        let sensor = DepthSensor::default();
        let shot = |bx: &[stackpick_schemas::BoxSpec], tilts: &[BoxTilt], seq: u64| {
            let (img, _, z) = render_posed_depth(&shelf, bx, tilts, &cam, 7, true);
            let mm = depth_reading(&z.unwrap(), cam.width, cam.height, &sensor, 7, seq);
            (img, mm)
        };
        let (before_img, before_mm) = shot(&boxes, &[], 0);
        let dragged = [BoxTilt {
            id: 3,
            dz: -0.015,
            rotation: [0.0, 0.0, 0.0, 1.0],
        }];
        let faces: Vec<FaceRect> = boxes.iter().map(|b| f(b.id, b.x, b.y, b.w, b.h)).collect();
        let prediction = first_pulled(&faces);
        let tol = Tolerance {
            edge_m: 0.008,
            single_edge_m: 0.3,
        };
        let p = PixelCheck {
            turn_deg: Some(TURN_DEG),
            creep_m: Some(CREEP_M),
            depth_m: Some(DEPTH_M),
            ..PIXEL_CHECK
        };
        let check = |tilts: &[BoxTilt], with_depth: bool| {
            let (after_img, after_mm) = shot(&boxes[1..], tilts, 1);
            let frames = StepFrames {
                cam: &cam,
                before: &before_img,
                after: &after_img,
                depth: with_depth.then_some((before_mm.as_slice(), after_mm.as_slice())),
            };
            check_step(
                &faces,
                &prediction,
                &faces[1..],
                &tol,
                Some(&faces[0]),
                Some((p, frames)),
                shelf.depth,
                Some([0.5, 0.3]),
            )
        };
        let unseen = check(&dragged, false);
        assert!(unseen.clean(), "{}", unseen.describe());
        let seen = check(&dragged, true);
        let ids: Vec<u32> = seen.depth_moved.iter().map(|d| d.id).collect();
        assert_eq!(ids, vec![3], "{}", seen.describe());
        let d = &seen.depth_moved[0];
        assert!((d.dz_m + 0.015).abs() < 0.003, "{d:?}");
        assert!(!seen.clean());
        let still = check(&[], true);
        assert!(still.clean(), "{}", still.describe());
    }

    /// A box that turned 3° on the rack, in frames of the simulated camera (one pose) whose
    /// segmenter still gives its upright rectangle: the turn check finds every edge of it
    /// turned and calls it moved; its neighbour, which slid 3 mm (its pixels changed, its
    /// edges did not turn), and a box that did not move stay as the faces say. Without the
    /// turn check nothing is moved.
    #[test]
    fn a_turned_box_is_moved_by_its_edges() {
        use stackpick_capture::{Camera, render, render_posed};
        use stackpick_schemas::msg::BoxTilt;
        let shelf = rack_shelf();
        let b = spec;
        let boxes = [
            b(1, 0.8, 0.0, 0.5, 0.3),
            b(2, 1.3, 0.0, 0.4, 0.3),
            b(3, 0.9, 0.3, 0.6, 0.25),
            b(4, 1.9, 0.0, 0.3, 0.4),
        ];
        let cam = Camera::facing(shelf.width, shelf.height, 1280, 720);
        let (before, _) = render(&shelf, &boxes, &cam, 7);
        let half = (3f64.to_radians() / 2.0).sin_cos();
        let mut after_boxes = boxes;
        after_boxes[1].x += 0.003;
        let (after, _) = render_posed(
            &shelf,
            &after_boxes,
            &[BoxTilt {
                id: 3,
                dz: 0.0,
                rotation: [0.0, 0.0, half.0, half.1],
            }],
            &cam,
            7,
        );
        let faces: Vec<FaceRect> = boxes.iter().map(|b| f(b.id, b.x, b.y, b.w, b.h)).collect();
        let tol = Tolerance {
            edge_m: 0.008,
            single_edge_m: 0.3,
        };
        let check = |turn_deg| {
            let mut c = compare(&faces, &faces, &tol);
            assert!(c.clean());
            unchanged_pixels_left_out(
                &mut c,
                &faces,
                &faces,
                &cam,
                (&before, &after),
                PixelCheck {
                    unexplained: None,
                    turn_deg,
                    ..PIXEL_CHECK
                },
                Taken {
                    vacated: None,
                    beyond: &[],
                    at: None,
                    depth_m: shelf.depth,
                },
            );
            c.moved
        };
        assert_eq!(check(Some(TURN_DEG)), vec![3]);
        assert_eq!(check(None), Vec::<u32>::new());
    }

    #[test]
    fn unchanged_pixels_are_not_motion() {
        let mut a = image::RgbImage::from_pixel(200, 100, image::Rgb([90, 90, 90]));
        let mut b = a.clone();
        for v in 30..70 {
            for u in 20..60 {
                a.put_pixel(u, v, image::Rgb([200, 150, 60]));
            }
            for u in 23..63 {
                b.put_pixel(u, v, image::Rgb([200, 150, 60]));
            }
        }
        b.put_pixel(150, 50, image::Rgb([93, 90, 90]));
        let slid = changed_rows(&a, &b, [20.0, 30.0, 60.0, 70.0], 8);
        assert!((slid - 2.0).abs() < 1e-9, "{slid}");
        assert_eq!(changed_rows(&a, &b, [120.0, 20.0, 190.0, 80.0], 8), 0.0);
        assert_eq!(
            changed_rows(&a, &b, [120.0, 20.0, 190.0, 80.0], 2),
            1.0 / 58.0
        );
        assert_eq!(changed_rows(&a, &b, [300.0, 0.0, 400.0, 50.0], 8), 0.0);
        // Faces 1 (the box that slid) and 2 (still) seen moved, 3 (still) missing, 4 new where
        // the box slid to.
        let mut c = Compared {
            moved: vec![1, 2],
            missing: vec![3],
            unexpected: vec![4],
            max_deviation_m: 0.03,
            ..Compared::default()
        };
        let expected = [
            f(1, 0.0, 0.0, 1.0, 1.0),
            f(2, 5.0, 0.0, 1.0, 1.0),
            f(3, 6.0, 0.0, 1.0, 1.0),
        ];
        let seen = [f(4, 0.0, 0.0, 1.0, 1.0)];
        // Pixel boxes stand in by their x: 0 the box that slid, else still.
        let px = |r: &FaceRect| {
            if r.x == 0.0 {
                [20.0, 30.0, 60.0, 70.0]
            } else {
                [120.0, 20.0, 190.0, 80.0]
            }
        };
        unchanged_left_out(
            &mut c,
            &expected,
            &seen,
            |r| changed_rows(&a, &b, px(r), 8),
            0.5,
        );
        assert_eq!(
            (c.moved, c.missing, c.unexpected),
            (vec![1], vec![], vec![4])
        );
    }

    /// The pulled box's pixels are left out of a face's count, and nothing else: frame `a`
    /// has the pulled box (u 20–60) and a still neighbour (u 60–100), frame `b` only the
    /// neighbour, and a second neighbour below slid 3 px. A face seen over both boxes (a
    /// merge) changed by the pulled box's 39 columns inside its own box shrunk by a pixel (39
    /// rows of its 38-pixel side); outside the pulled box's pixel box grown by a pixel, by
    /// none. The slid neighbour changed by 2 rows either way. And the pixel box of the whole
    /// pulled box, from geometry; a record made before the setting reads it off.
    #[test]
    fn the_pulled_boxs_pixels_are_not_counted() {
        // A pixel check recorded before the setting existed counted them.
        let old: PixelCheck = serde_json::from_str(r#"{"delta": 8, "at_most": 0.5}"#).unwrap();
        assert!(!old.vacated_left_out);
        // The box behind a face reaching into the shelf: from a camera above and left of it,
        // its top face shows above its front (the back edges project nearer the image centre)
        // and its left side beside it; nothing shows below or right of the front face.
        let cam = stackpick_capture::Camera::facing(3.0, 2.2, 1280, 720);
        let low_right = f(0, 2.0, 0.2, 0.4, 0.3);
        let (front, whole) = (
            cam.px_box(&low_right).unwrap(),
            cam.px_box_to_depth(&low_right, 0.6).unwrap(),
        );
        assert!(
            whole[1] < front[1] - 5.0 && whole[0] < front[0] - 5.0,
            "{whole:?} {front:?}"
        );
        assert!((whole[2] - front[2]).abs() < 1e-9 && (whole[3] - front[3]).abs() < 1e-9);
        assert_eq!(cam.px_box_to_depth(&low_right, 0.0), Some(front));
        let grey = image::Rgb([90, 90, 90]);
        let mut a = image::RgbImage::from_pixel(200, 120, grey);
        for v in 30..70 {
            for u in 20..100 {
                a.put_pixel(u, v, image::Rgb([200, 150, 60]));
            }
        }
        let mut b = a.clone();
        for v in 30..70 {
            for u in 20..60 {
                b.put_pixel(u, v, grey);
            }
        }
        for v in 75..115 {
            for u in 20..60 {
                a.put_pixel(u, v, image::Rgb([60, 150, 200]));
            }
            for u in 23..63 {
                b.put_pixel(u, v, image::Rgb([60, 150, 200]));
            }
        }
        let merged = [20.0, 30.0, 100.0, 70.0];
        let pulled = [19.0, 29.0, 61.0, 71.0];
        assert!((changed_rows(&a, &b, merged, 8) - 38.0 * 39.0 / 38.0).abs() < 1e-9);
        assert_eq!(changed_rows_outside(&a, &b, merged, 8, Some(pulled)), 0.0);
        let slid = [20.0, 75.0, 60.0, 115.0];
        assert!((changed_rows(&a, &b, slid, 8) - 2.0).abs() < 1e-9);
        assert!((changed_rows_outside(&a, &b, slid, 8, Some(pulled)) - 2.0).abs() < 1e-9);
    }

    /// Change no face explains, from drawn frames: a 40 × 40 px box that leaves is one region
    /// (its square eroded by 2 px: 36 × 36 pixels; its pixel box grown back is the box's); one
    /// that slides 3 px changes bands 3 px wide, thinner than the 5 px square, and is left out,
    /// one that slides 6 px leaves two bands of 2 × 36 pixels; a row of flipped edge pixels is
    /// nothing; a box that leaves inside a pixel box to skip (the pulled box's) is nothing; a
    /// region under `min_px` is not reported.
    #[test]
    fn change_no_face_explains() {
        let grey = image::Rgb([90, 90, 90]);
        let paint =
            |img: &mut image::RgbImage, u: std::ops::Range<u32>, v: std::ops::Range<u32>, c| {
                for y in v {
                    for x in u.clone() {
                        img.put_pixel(x, y, c);
                    }
                }
            };
        let kraft = image::Rgb([200, 150, 60]);
        let mut a = image::RgbImage::from_pixel(300, 200, grey);
        paint(&mut a, 20..60, 30..70, kraft);
        paint(&mut a, 100..140, 30..70, kraft);
        paint(&mut a, 200..240, 30..70, kraft);
        paint(&mut a, 20..60, 120..160, kraft);
        let mut b = image::RgbImage::from_pixel(300, 200, grey);
        // The first box left; the second slid 3 px, the third 6 px, the fourth stayed with
        // a row of its edge pixels a shade brighter.
        paint(&mut b, 103..143, 30..70, kraft);
        paint(&mut b, 206..246, 30..70, kraft);
        paint(&mut b, 20..60, 120..160, kraft);
        paint(&mut b, 20..60, 159..160, image::Rgb([220, 170, 80]));
        let u = Unexplained {
            erode_px: 2,
            min_px: 1,
        };
        let r = unexplained_changes(&a, &b, 8, &[], u);
        assert_eq!(
            r,
            vec![
                ChangedRegion {
                    px: [20, 30, 60, 70],
                    area: 36 * 36
                },
                ChangedRegion {
                    px: [200, 30, 206, 70],
                    area: 2 * 36
                },
                ChangedRegion {
                    px: [240, 30, 246, 70],
                    area: 2 * 36
                },
            ]
        );
        // The box that left is the pulled one: its pixel box is skipped.
        let skipped = unexplained_changes(&a, &b, 8, &[[19.0, 29.0, 61.0, 71.0]], u);
        assert_eq!(
            skipped.iter().map(|r| r.area).collect::<Vec<_>>(),
            vec![72, 72]
        );
        let big = Unexplained { min_px: 100, ..u };
        assert_eq!(unexplained_changes(&a, &b, 8, &[], big).len(), 1);
        assert!(unexplained_changes(&a, &a, 8, &[], u).is_empty());
        // An alarm names it.
        let c = Compared {
            unexplained: r,
            ..Compared::default()
        };
        assert!(!c.clean());
        assert!(
            c.describe().contains("3 region(s), the largest 1296 px"),
            "{}",
            c.describe()
        );
    }

    /// The change threshold follows the camera's noise, read off the pair: a noiseless pair
    /// keeps `delta`, also with 40 % of it changed for real; a pair with noise σ = 3 in each
    /// frame (σ √2 ≈ 4.2 in their difference) gets about 4 × 4.2 ≈ 17, under which a channel
    /// of pure noise stays nearly always; heavy noise stops at 4 × `delta`.
    #[test]
    fn the_change_threshold_follows_the_noise() {
        let a = image::RgbImage::from_pixel(320, 200, image::Rgb([90, 120, 150]));
        let mut b = a.clone();
        for y in 0..80 {
            for x in 0..320 {
                b.put_pixel(x, y, image::Rgb([200, 30, 30]));
            }
        }
        assert_eq!(noise_delta(&a, &a, 8), 8);
        assert_eq!(noise_delta(&a, &b, 8), 8);
        let noisy = |sigma, seq| {
            let mut n = a.clone();
            stackpick_capture::sensor_noise(&mut n, sigma, 5, seq);
            n
        };
        let (n1, n2) = (noisy(3.0, 1), noisy(3.0, 2));
        let d = noise_delta(&n1, &n2, 8);
        assert!((14..=21).contains(&d), "{d}");
        let passed = n1
            .pixels()
            .zip(n2.pixels())
            .flat_map(|(p, q)| (0..3).map(move |c| p.0[c].abs_diff(q.0[c])))
            .filter(|x| *x > d)
            .count();
        assert!(passed * 1000 < 320 * 200 * 3, "{passed} channels over {d}");
        assert_eq!(noise_delta(&noisy(20.0, 1), &noisy(20.0, 2), 8), 32);
    }

    /// Auto exposure: a frame 6 % brighter than the one before it, where nothing moved, reads
    /// a gain of 1.06 in each channel and, matched, changes nowhere — unmatched, every pixel
    /// brighter than 8 / 0.06 ≈ 133 differs by more than the 8 grey levels of a change, so
    /// change no face explains would cover the bright half of the frame. A box that left
    /// (a 40 × 40 square) is still its own region after matching, and with 40 % of the frame
    /// changed for real the gain is still read right (the median); a camera that holds its
    /// exposure leaves the pair as it is.
    #[test]
    fn the_frames_exposure_is_matched() {
        let a = image::RgbImage::from_fn(320, 200, |x, y| {
            let v = |k: u32| (40 + (x * 7 + y * 3 + k * 50) % 200) as u8;
            image::Rgb([v(0), v(1), v(2)])
        });
        assert_eq!(exposure_gains(&a, &a), None);
        assert!(exposure_matched(&a, &a).is_none());
        let b = scaled(&a, [1.06; 3]);
        let g = exposure_gains(&a, &b).expect("the exposure changed");
        assert!(g.iter().all(|g| (g - 1.06).abs() < 0.005), "{g:?}");
        let u = UNEXPLAINED;
        let unmatched = unexplained_changes(&a, &b, 8, &[], u);
        let area: u32 = unmatched.iter().map(|r| r.area).sum();
        assert!(area > 320 * 200 / 10, "{area} px changed unmatched");
        let m = exposure_matched(&a, &b).unwrap();
        assert_eq!(unexplained_changes(&m, &b, 8, &[], u), vec![]);
        // A box that left: its 40 × 40 pixels show the back of the shelf.
        let mut left = b.clone();
        for y in 60..100 {
            for x in 100..140 {
                left.put_pixel(x, y, image::Rgb([20, 22, 26]));
            }
        }
        let m = exposure_matched(&a, &left).unwrap();
        let found = unexplained_changes(&m, &left, 8, &[], u);
        assert_eq!(found.len(), 1, "{found:?}");
        assert!(found[0].px[0] <= 100 && found[0].px[2] >= 140, "{found:?}");
        // 40 % of the frame changed for real, the rest 6 % brighter.
        let mut much = b.clone();
        for y in 0..80 {
            for x in 0..320 {
                much.put_pixel(x, y, image::Rgb([200, 30, 30]));
            }
        }
        let g = exposure_gains(&a, &much).expect("the exposure changed");
        assert!(g.iter().all(|g| (g - 1.06).abs() < 0.01), "{g:?}");
    }

    /// The twin's frame brought to the plan's frame's exposure from the plan frame's grid
    /// alone: a frame 10 % darker comes back within a grey level or two of the plan's frame
    /// (the gain read within 0.5 %), also when 40 % of it changed for real; the plan's own
    /// exposure, an empty grid, or a grid of another frame size leave the frame as it is.
    #[test]
    fn a_frame_is_seen_at_the_plan_frames_exposure() {
        let plan = image::RgbImage::from_fn(320, 200, |x, y| {
            let v = |k: u32| (40 + (x * 7 + y * 3 + k * 50) % 200) as u8;
            image::Rgb([v(0), v(1), v(2)])
        });
        let grid = stackpick_capture::exposure_grid(&plan);
        assert_eq!(grid.rgb.len(), 3 * (320 / 8) * (200 / 8));
        let darker = |img: &image::RgbImage| scaled(img, [0.9; 3]);
        assert_eq!(at_exposure_of(&grid, &plan), Ok(None));
        assert_eq!(
            at_exposure_of(&Default::default(), &darker(&plan)),
            Ok(None)
        );
        let e = at_exposure_of(&grid, &image::RgbImage::new(200, 320)).unwrap_err();
        assert!(e.to_string().contains("320 × 200 frame") && e.to_string().contains("200 × 320"));
        let (seen, g) = at_exposure_of(&grid, &darker(&plan))
            .unwrap()
            .expect("another exposure");
        assert!(g.iter().all(|g| (g - 0.9).abs() < 0.0045), "{g:?}");
        let diffs: Vec<i32> = seen
            .as_raw()
            .iter()
            .zip(plan.as_raw())
            .map(|(&a, &b)| (i32::from(a) - i32::from(b)).abs())
            .collect();
        assert!(diffs.iter().all(|&d| d <= 2), "{:?}", diffs.iter().max());
        let mean = diffs.iter().sum::<i32>() as f64 / diffs.len() as f64;
        assert!(mean < 0.6, "{mean}");
        // 40 % of the frame changed for real (boxes gone, the back of the shelf there).
        let mut changed = darker(&plan);
        for y in 0..80 {
            for x in 0..320 {
                changed.put_pixel(x, y, image::Rgb([30, 32, 36]));
            }
        }
        let (_, g) = at_exposure_of(&grid, &changed)
            .unwrap()
            .expect("another exposure");
        assert!(g.iter().all(|g| (g - 0.9).abs() < 0.01), "{g:?}");
    }

    /// Matching and deviations from geometry: a face 2 cm to the right (two edges off) is
    /// matched and moved by 2 cm; one whose right edge alone is 2 cm off is not moved (a
    /// segmenter's answer to a neighbour leaving); one gone is missing; a new one is
    /// unexpected; a face that moved by its own width does not overlap itself and is both.
    #[test]
    fn comparing_views_of_a_wall() {
        let expected = [
            f(0, 0.0, 0.0, 0.4, 0.3),
            f(1, 0.5, 0.0, 0.4, 0.3),
            f(2, 1.0, 0.0, 0.2, 0.2),
            f(3, 1.5, 0.0, 0.1, 0.1),
        ];
        let seen = [
            f(10, 0.02, 0.0, 0.4, 0.3),
            f(11, 0.5, 0.0, 0.42, 0.3),
            f(13, 1.6, 0.0, 0.1, 0.1),
            f(14, 2.0, 0.0, 0.3, 0.3),
        ];
        let tol = Tolerance {
            edge_m: 0.005,
            single_edge_m: 0.03,
        };
        let c = compare(&expected, &seen, &tol);
        assert_eq!(c.moved, vec![0]);
        assert!((c.max_deviation_m - 0.02).abs() < 1e-9);
        assert_eq!(c.missing, vec![2, 3]);
        assert_eq!(c.unexpected, vec![13, 14]);
        assert!(!c.clean());
        // Face 14 lies where a box was taken out: not unexpected there.
        let vacated = f(99, 1.95, 0.0, 0.4, 0.35);
        let c = compare_after(&expected, &seen, &tol, Some(&vacated));
        assert_eq!(c.unexpected, vec![13]);
        // An oracle's tolerance: one edge 2 cm off is a move.
        let exact = Tolerance {
            edge_m: 0.005,
            single_edge_m: 0.005,
        };
        assert_eq!(compare(&expected, &seen, &exact).moved, vec![0, 1]);
        let zero = Tolerance {
            edge_m: 0.0,
            single_edge_m: 0.0,
        };
        let same = compare(&expected, &expected, &zero);
        assert!(same.clean(), "{same:?}");
    }

    /// A box seen in two pieces, two boxes seen as one: regrouping, not motion; a box that slid
    /// 3 cm is still moved.
    #[test]
    fn regrouped_faces_are_not_motion() {
        let tol = Tolerance {
            edge_m: 0.005,
            single_edge_m: 0.5,
        };
        let expected = [
            f(0, 0.0, 0.0, 0.4, 0.3),
            f(1, 0.4, 0.0, 0.4, 0.3),
            f(2, 1.0, 0.0, 0.6, 0.3),
            f(3, 2.0, 0.0, 0.3, 0.3),
        ];
        let seen = [
            // 0 and 1 as one face.
            f(10, 0.0, 0.0, 0.8, 0.3),
            // 2 in two pieces.
            f(12, 1.0, 0.0, 0.3, 0.3),
            f(13, 1.3, 0.0, 0.3, 0.3),
            // 3 slid 3 cm.
            f(14, 2.03, 0.0, 0.3, 0.3),
        ];
        let raw = compare(&expected, &seen, &tol);
        assert!(!raw.clean());
        let c = compare_after(&expected, &seen, &tol, None);
        assert_eq!(c.moved, vec![3], "{c:?}");
        assert!(c.missing.is_empty() && c.unexpected.is_empty(), "{c:?}");
    }

    /// The plan saw one box where the twin's frame before the step shows two pieces: the
    /// gripper takes the box at the commanded face's centre whole, so the piece it was not
    /// aimed at is gone too and not missing; a face gone that lies outside the commanded one
    /// (a neighbour that fell), or only partly inside it, still is.
    #[test]
    fn pieces_of_the_commanded_box_leave_with_it() {
        let tol = Tolerance {
            edge_m: 0.005,
            single_edge_m: 0.05,
        };
        // The plan's face of the box, a little taller than the box (the plan's frame's error).
        let at = f(7, 1.0, 0.0, 0.6, 0.34);
        let before = [
            // The commanded box in two pieces; the gripper aims at 1.3, inside piece 1.
            f(1, 1.0, 0.0, 0.35, 0.3),
            f(2, 1.35, 0.0, 0.25, 0.3),
            // A neighbour that stays, one beside it that falls, one on top of it that falls
            // (the commanded face reaches 3 of its 20 cm).
            f(3, 0.5, 0.0, 0.45, 0.3),
            f(4, 1.65, 0.0, 0.3, 0.3),
            f(5, 1.1, 0.31, 0.3, 0.2),
        ];
        assert_eq!(face_at(&before, &at).map(|f| f.id), Some(1));
        let prediction = first_pulled(&before);
        let seen = [f(13, 0.5, 0.0, 0.45, 0.3)];
        let raw = compare_step(&before, &prediction, &seen, &tol, None);
        assert_eq!(raw.missing, vec![2, 4, 5]);
        let c = compare_step(&before, &prediction, &seen, &tol, Some(&at));
        assert_eq!(c.missing, vec![4, 5], "{c:?}");
        // Faces that are the boxes (an oracle's): none lies inside another, none left out.
        let whole = [f(1, 1.0, 0.0, 0.6, 0.3), before[2], before[3]];
        let p = Prediction {
            faces: whole[1..].to_vec(),
            ..prediction
        };
        let c = compare_step(&whole, &p, &[], &tol, Some(&whole[0]));
        assert_eq!(c.missing, vec![3, 4]);
    }

    /// A box seen in pieces beside each other or one under another leaves whole with the
    /// gripper: the faces gone that complete the commanded face to one rectangle (edges within
    /// the tolerance) are not missing. A face on top of it (a box the pull carried off), one
    /// of another height beside it and one a gap away are, and so is a piece whose edges are
    /// off by more than the tolerance.
    #[test]
    fn faces_that_complete_the_commanded_box_leave_with_it() {
        let tol = Tolerance {
            edge_m: 0.008,
            single_edge_m: 0.05,
        };
        let at = f(9, 1.0, 0.3, 0.4, 0.3);
        let before = [
            f(1, 1.0, 0.3, 0.4, 0.3),
            // Two pieces to its right (the second 4 mm off the first's top and bottom), one
            // under it: together with it the box 1.0..1.9 × 0.0..0.6.
            f(2, 1.4, 0.3, 0.3, 0.3),
            f(3, 1.7, 0.304, 0.2, 0.296),
            f(4, 1.005, 0.0, 0.89, 0.3),
            // On top of it; beside it but lower; beside it a gap of 3 cm away.
            f(5, 1.0, 0.6, 0.4, 0.2),
            f(6, 0.7, 0.3, 0.3, 0.2),
            f(7, 1.93, 0.3, 0.3, 0.3),
        ];
        let prediction = first_pulled(&before);
        let raw = compare_step(&before, &prediction, &[], &tol, None);
        assert_eq!(raw.missing, vec![2, 3, 4, 5, 6, 7]);
        let c = compare_step(&before, &prediction, &[], &tol, Some(&at));
        assert_eq!(c.missing, vec![5, 6, 7], "{c:?}");
        let mut c = raw.clone();
        let r = commanded_box(&mut c, &prediction.faces, &at, tol.edge_m);
        let want = [1.0, 0.0, 0.9, 0.6];
        for (got, want) in [r.x, r.y, r.w, r.h].into_iter().zip(want) {
            assert!((got - want).abs() < 1e-9, "{r:?}");
        }
        // With a tolerance under the second piece's 4 mm it stays missing, and so does the
        // piece under, whose left edge is 5 mm off and whose right edge is the second's.
        let mut c = raw;
        commanded_box(&mut c, &prediction.faces, &at, 0.003);
        assert_eq!(c.missing, vec![3, 4, 5, 6, 7], "{c:?}");
    }

    /// The rule's arithmetic: the pixel floor, the segmenter's error, the ceiling, the single
    /// edge at the largest error.
    #[test]
    fn the_tolerance_rule() {
        let e = |p50_m, max_m| EdgeError { p50_m, max_m };
        let t = Tolerance::rule(e(0.0009, 0.0095), 0.0024);
        assert!((t.edge_m - 0.0048).abs() < 1e-12 && (t.single_edge_m - 0.0095).abs() < 1e-12);
        assert!((Tolerance::rule(e(0.002, 0.003), 0.0024).edge_m - 0.006).abs() < 1e-12);
        let m = Tolerance::rule(e(0.04, 0.59), 0.0024);
        assert_eq!((m.edge_m, m.single_edge_m), (Tolerance::CEILING_M, 0.59));
    }

    /// A face moved by (dx, dy) without changing size slid hypot(dx, dy): 7 mm right and
    /// 7 mm down is 9.9 mm, beyond an 8 mm tolerance though no edge moved 8 mm; 5 mm each
    /// way (7.1 mm) is not. A face seen 7 mm wider on each side and 7 mm taller on each
    /// side moved no edge the same way as its opposite: no slide, and with no edge beyond
    /// the tolerance, not moved. One edge moved alone is no slide either.
    #[test]
    fn a_face_slid_on_a_diagonal_moved_as_far_as_the_diagonal() {
        let tol = Tolerance {
            edge_m: 0.008,
            single_edge_m: 0.05,
        };
        let a = FaceRect {
            id: 0,
            x: 1.0,
            y: 0.5,
            w: 0.3,
            h: 0.2,
        };
        let slid = |dx: f64, dy: f64| FaceRect {
            x: a.x + dx,
            y: a.y + dy,
            ..a
        };
        assert!((slide_m(&a, &slid(0.007, -0.007)) - 0.007 * 2f64.sqrt()).abs() < 1e-12);
        assert!(moved_beyond(&a, &slid(0.007, -0.007), &tol));
        assert!(!moved_beyond(&a, &slid(0.005, 0.005), &tol));
        let grown = FaceRect {
            x: a.x - 0.007,
            y: a.y - 0.007,
            w: a.w + 0.014,
            h: a.h + 0.014,
            ..a
        };
        assert_eq!(slide_m(&a, &grown), 0.0);
        assert!(!moved_beyond(&a, &grown, &tol));
        let one_edge = FaceRect { w: a.w + 0.03, ..a };
        assert_eq!(slide_m(&a, &one_edge), 0.0);
        assert!(!moved_beyond(&a, &one_edge, &tol));
    }

    /// The twin's world for a pull, the wall rebuilt with the rack's shelf and a pick's pull.
    fn world() -> WorldModel {
        WorldModel {
            shelf: tests::rack_shelf(),
            friction: 0.5,
            noise_m: 0.005,
            pull: Some(stackpick_twin::Pull::picking(0.4)),
        }
    }

    /// A face the segmenter drew over the pulled box and its neighbour is cut at the
    /// commanded face: the part the plan commanded, and the rest a face of its own, numbered
    /// on; a face within a centimetre of the commanded one, or reaching 6 cm beyond it (a
    /// sliver no box is), is as seen.
    #[test]
    fn the_pulled_face_is_split_at_the_commanded_one() {
        let a = f(0, 0.2, 0.0, 0.3, 0.3);
        let wall = [f(4, 0.2, 0.0, 0.6, 0.3), f(7, 1.5, 0.0, 0.3, 0.3)];
        let split = split_pulled(&wall, 4, &a);
        let want = [
            f(4, 0.2, 0.0, 0.3, 0.3),
            f(7, 1.5, 0.0, 0.3, 0.3),
            f(8, 0.5, 0.0, 0.3, 0.3),
        ];
        assert_eq!(split.len(), want.len(), "{split:?}");
        for (s, w) in split.iter().zip(&want) {
            assert!(s.id == w.id && edge_deviation(s, w) < 1e-9, "{split:?}");
        }
        let near = [f(4, 0.19, 0.0, 0.32, 0.31), wall[1]];
        assert_eq!(split_pulled(&near, 4, &a), near.to_vec());
        // A face drawn 6 cm taller than the plan's: a sliver, no box (under SPLIT_MIN_M).
        let taller = [f(4, 0.2, 0.0, 0.3, 0.36), wall[1]];
        assert_eq!(split_pulled(&taller, 4, &a), taller.to_vec());
    }

    /// Box 1 rests on box 0 alone, and the segmenter drew one face over both (60 cm tall):
    /// pulling box 0 drags box 1 off with it, which the twin predicts only with the face
    /// split at the commanded one (pulled whole, box 1 leaves as part of the pulled box).
    /// Beside it, box 3 rests on box 2 alone, and one face was drawn over box 2 and the
    /// pulled box 0' beside it: pulled whole, box 3 loses its support; split, box 2 stays and
    /// box 3 on it. Geometry decides both: a box resting on the one pulled goes with it, one
    /// resting on a box that stays does not.
    #[test]
    fn a_face_drawn_over_the_pulled_box_and_its_neighbours_is_not_pulled_whole() {
        let tol = Tolerance {
            edge_m: 0.008,
            single_edge_m: 0.05,
        };
        // On top of the pulled box.
        let at = f(0, 0.2, 0.0, 0.4, 0.3);
        let wall = [f(10, 0.2, 0.0, 0.4, 0.6), f(5, 1.8, 0.0, 0.3, 0.3)];
        let p = predict(&wall, &at, &world(), tol);
        assert_eq!(p.face, Some(10));
        assert!(p.clear.contains(&11), "{p:?}");
        assert_eq!(p.faces, vec![wall[1]], "the piece is in the world only");
        let whole = predict(&wall, &f(0, 0.2, 0.0, 0.4, 0.6), &world(), tol);
        assert!(whole.clear.is_empty(), "{whole:?}");
        // On top of a neighbour under the pulled face.
        let at = f(0, 0.2, 0.0, 0.3, 0.3);
        let wall = [f(10, 0.2, 0.0, 0.6, 0.3), f(3, 0.5, 0.3, 0.3, 0.3)];
        let p = predict(&wall, &at, &world(), tol);
        assert!(p.clear.is_empty() && p.moved.is_empty(), "{p:?}");
        assert_eq!(p.faces, vec![wall[1]]);
        let whole = predict(&wall, &f(0, 0.2, 0.0, 0.6, 0.3), &world(), tol);
        assert!(whole.clear.contains(&3), "{whole:?}");
    }
}
