//! A face whose pixels changed because its box crept: the frame before, shifted by a few
//! pixels, matches the frame after on the face.
//!
//! The pixel check ([`crate::unchanged_pixels_left_out`]) calls a box still when its face's
//! pixels are the same in the frames before and after a step (one camera pose). A box that
//! crept by a few millimetres — a neighbour's pull, the wall settling — changes the rows along
//! its edges, and the segmenter, seeing the seams differently, may then find its face
//! centimetres off, in pieces or not at all. [`best_shift`] registers the face: it looks for
//! the shift of the frame before, within a reach, under which the face's pixels match the
//! frame after (integer shifts first, then quarter pixels around the best, the frame after
//! read bilinearly). A rigid box that slid by `s` matches at `s`; one that moved further,
//! turned, fell, or was covered by something else matches at no shift within the reach.

/// The best match of a face's pixels under a shift of the frame before.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shift {
    /// Pixels right (u) and down (v) the face moved from the frame before to the frame after.
    pub du: f64,
    pub dv: f64,
    /// Pixels still changed under the shift, over the box's shorter side in pixels (as
    /// [`crate::changed_rows`] counts them).
    pub rows: f64,
}

/// What a pixel may move beyond the shift in the pixel check's creep (`best_shift`'s
/// `slack_px`): half a pixel, under which no edge's blend is told from a still box's.
pub const SLACK_PX: f64 = 0.5;

/// Quarter-pixel steps around the best integer shift.
const SUB_STEP: f64 = 0.25;

/// Quarter-pixel steps tried each way around the best integer shift: up to half a pixel, so
/// every quarter pixel between integers is reached from one of them.
const SUB_REACH: i32 = 2;

/// The shift `(du, dv)` with `du² + dv² ≤ reach_px²` under which the pixels of the box `px`
/// (`[u0, v0, u1, v1]`, shrunk by a pixel on each side, as [`crate::changed_rows`]) of
/// `before` best match `after` at `(u + du, v + dv)`, a pixel matching when no channel
/// differs by more than `delta` plus `slack_px` times the steepest step between neighbours in
/// the 3 × 3 around the pixel in `before` (what the pixel shows may move by `slack_px` more,
/// unevenly: a box that turned by a hair, an edge's blend); pixels inside `skip` in either
/// frame are not counted, those
/// whose shifted place leaves the frame count as changed. The zero shift is always tried, so
/// `rows` is never above [`crate::changed_rows_outside`]'s. None for a box with no pixel in the
/// frame.
pub fn best_shift(
    before: &image::RgbImage,
    after: &image::RgbImage,
    px: [f64; 4],
    delta: u8,
    skip: Option<[f64; 4]>,
    reach_px: f64,
    slack_px: f64,
) -> Option<Shift> {
    let (w, h) = (
        before.width().min(after.width()),
        before.height().min(after.height()),
    );
    let [u0, v0, u1, v1] = crate::inner_px(before, after, px)?;
    let side = f64::from((u1 - u0).min(v1 - v0));
    let in_skip = |u: f64, v: f64| {
        skip.is_some_and(|s| (s[0]..s[2]).contains(&(u + 0.5)) && (s[1]..s[3]).contains(&(v + 0.5)))
    };
    // The pixels of the frame before that count, each with the most its channels may differ
    // by in the frame after.
    let slack = |g: u8| f64::from(delta) + slack_px * f64::from(g);
    let pixels: Vec<(f64, f64, [f64; 3], [f64; 3])> = (v0..v1)
        .flat_map(|v| (u0..u1).map(move |u| (u, v)))
        .filter(|&(u, v)| !in_skip(f64::from(u), f64::from(v)))
        .map(|(u, v)| {
            let a = before.get_pixel(u, v).0;
            let g = steepest_near(before, u, v, w, h);
            (f64::from(u), f64::from(v), a.map(f64::from), g.map(slack))
        })
        .collect();
    // Pixels changed under a shift, counted up to one past `bound` (a shift worse than the
    // best so far needs no exact count).
    let changed_at = |du: f64, dv: f64, bound: usize| -> usize {
        let mut changed = 0usize;
        for &(u, v, a, most) in &pixels {
            let (su, sv) = (u + du, v + dv);
            if in_skip(su, sv) {
                continue;
            }
            changed += usize::from(match sample(after, su, sv, w, h) {
                Some(b) => (0..3).any(|c| (a[c] - b[c]).abs() > most[c]),
                None => true,
            });
            if changed > bound {
                break;
            }
        }
        changed
    };
    let reach = reach_px.max(0.0);
    let mut best = ((0.0, 0.0), changed_at(0.0, 0.0, usize::MAX));
    let try_shift = |best: &mut ((f64, f64), usize), du: f64, dv: f64| {
        if du.hypot(dv) > reach {
            return;
        }
        let n = changed_at(du, dv, best.1);
        let ((bu, bv), least) = *best;
        if n < least || (n == least && du.hypot(dv) < f64::hypot(bu, bv)) {
            *best = ((du, dv), n);
        }
    };
    let n = reach.floor() as i32;
    for dv in -n..=n {
        for du in -n..=n {
            if (du, dv) != (0, 0) {
                try_shift(&mut best, f64::from(du), f64::from(dv));
            }
        }
    }
    let (cu, cv) = best.0;
    for j in -SUB_REACH..=SUB_REACH {
        for i in -SUB_REACH..=SUB_REACH {
            if (i, j) != (0, 0) {
                let (du, dv) = (cu + f64::from(i) * SUB_STEP, cv + f64::from(j) * SUB_STEP);
                try_shift(&mut best, du, dv);
            }
        }
    }
    let ((du, dv), least) = best;
    Some(Shift {
        du,
        dv,
        rows: least as f64 / side,
    })
}

/// The steepest step from pixel (u, v) of `img` to one of its four neighbours, per channel:
/// how much the pixel can change when what it shows moves by one pixel.
fn steepest(img: &image::RgbImage, u: u32, v: u32, w: u32, h: u32) -> [u8; 3] {
    let p = img.get_pixel(u, v).0;
    let mut g = [0u8; 3];
    let mut step = |q: [u8; 3]| {
        for c in 0..3 {
            g[c] = g[c].max(p[c].abs_diff(q[c]));
        }
    };
    if u > 0 {
        step(img.get_pixel(u - 1, v).0);
    }
    if u + 1 < w {
        step(img.get_pixel(u + 1, v).0);
    }
    if v > 0 {
        step(img.get_pixel(u, v - 1).0);
    }
    if v + 1 < h {
        step(img.get_pixel(u, v + 1).0);
    }
    g
}

/// [`steepest`] over pixel (u, v) and its eight neighbours: a pixel beside an edge may take
/// the edge's whole step when the edge moves into it.
fn steepest_near(img: &image::RgbImage, u: u32, v: u32, w: u32, h: u32) -> [u8; 3] {
    let mut g = [0u8; 3];
    for q in v.saturating_sub(1)..=(v + 1).min(h - 1) {
        for p in u.saturating_sub(1)..=(u + 1).min(w - 1) {
            let s = steepest(img, p, q, w, h);
            for c in 0..3 {
                g[c] = g[c].max(s[c]);
            }
        }
    }
    g
}

/// `img` at `(u, v)` (pixel corners at integers, as [`image::RgbImage::get_pixel`] indexes),
/// bilinearly between the four pixels around it; None outside the `w × h` frame.
fn sample(img: &image::RgbImage, u: f64, v: f64, w: u32, h: u32) -> Option<[f64; 3]> {
    if u < 0.0 || v < 0.0 || u > f64::from(w - 1) || v > f64::from(h - 1) {
        return None;
    }
    let (iu, iv) = (u.floor() as u32, v.floor() as u32);
    let (fu, fv) = (u - f64::from(iu), v - f64::from(iv));
    if fu == 0.0 && fv == 0.0 {
        return Some(img.get_pixel(iu, iv).0.map(f64::from));
    }
    let (ju, jv) = ((iu + 1).min(w - 1), (iv + 1).min(h - 1));
    let p = |u, v| img.get_pixel(u, v).0.map(f64::from);
    let (a, b, c, d) = (p(iu, iv), p(ju, iv), p(iu, jv), p(ju, jv));
    Some(std::array::from_fn(|k| {
        (a[k] * (1.0 - fu) + b[k] * fu) * (1.0 - fv) + (c[k] * (1.0 - fu) + d[k] * fu) * fv
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A textured face of 40 × 30 px at (50, 40) on a grey ground, drawn with its left edge
    /// at `u0` (fractional: the edge pixel is blended by coverage, as a camera integrates).
    fn face_at(u0: f64) -> image::RgbImage {
        let mut img = image::RgbImage::from_pixel(160, 120, image::Rgb([120, 120, 120]));
        for v in 40..70u32 {
            for u in 0..160u32 {
                let (a, b) = (f64::from(u), f64::from(u) + 1.0);
                let cover = (b.min(u0 + 40.0) - a.max(u0)).clamp(0.0, 1.0);
                if cover <= 0.0 {
                    continue;
                }
                // Kraft with a darker stripe every 7 px of the face's own coordinates.
                let x = a + 0.5 - u0;
                let tone = if (x.rem_euclid(7.0)) < 2.0 {
                    150.0
                } else {
                    200.0
                };
                let g = 120.0 * (1.0 - cover) + tone * cover;
                img.put_pixel(
                    u,
                    v,
                    image::Rgb([g as u8, (g * 0.8) as u8, (g * 0.6) as u8]),
                );
            }
        }
        img
    }

    #[test]
    fn a_face_that_slid_matches_at_its_slide() {
        let before = face_at(50.0);
        let px = [50.0, 40.0, 90.0, 70.0];
        for slide in [1.0, 2.0, 2.5, -1.75] {
            let after = face_at(50.0 + slide);
            let zero = crate::changed_rows(&before, &after, px, 8);
            let s = best_shift(&before, &after, px, 8, None, 3.0, 0.0).expect("in the frame");
            assert!(zero > 0.5, "slide {slide}: the face changed ({zero} rows)");
            assert!(
                // Within half a pixel: the stripes are drawn whole pixels, only the edges blend.
                (s.du - slide).abs() <= 0.5 && s.dv.abs() <= 0.25,
                "slide {slide}: found {s:?}"
            );
            assert!(
                s.rows <= 0.5,
                "slide {slide}: matched under its slide: {s:?}"
            );
        }
    }

    /// [`face_at`] drawn `width` px wide as a camera that samples each pixel at its centre
    /// draws it (the simulated rack's): every pixel wholly the face or the ground.
    fn hard_face_at(u0: f64, width: f64) -> image::RgbImage {
        let mut img = image::RgbImage::from_pixel(160, 120, image::Rgb([120, 120, 120]));
        for v in 40..70u32 {
            for u in 0..160u32 {
                let c = f64::from(u) + 0.5;
                if c < u0 || c >= u0 + width {
                    continue;
                }
                let tone = if (c - u0).rem_euclid(7.0) < 2.0 {
                    150.0
                } else {
                    200.0
                };
                img.put_pixel(
                    u,
                    v,
                    image::Rgb([tone as u8, (tone * 0.8) as u8, (tone * 0.6) as u8]),
                );
            }
        }
        img
    }

    /// A box that crept by a third of a pixel on a camera drawing whole pixels flips its
    /// right edge's column (0.3 px from 90.4: the column at 90.5 is now the face) but not its
    /// left edge's, nor any stripe's: no whole-pixel shift matches, a half-pixel one does
    /// within the half pixel's slack (the frame after read between the two columns).
    #[test]
    fn a_hair_of_a_slide_on_whole_pixels_matches_at_half_a_pixel() {
        let before = hard_face_at(50.0, 40.4);
        let after = hard_face_at(50.3, 40.4);
        // The face's pixel box grown by the pixel the check shrinks it by.
        let px = [49.0, 39.0, 92.0, 71.0];
        let zero = crate::changed_rows(&before, &after, px, 8);
        assert!(zero > 0.5, "the edge's column flipped ({zero} rows)");
        let s = best_shift(&before, &after, px, 8, None, 1.6, SLACK_PX).expect("in the frame");
        assert!(s.rows <= 0.5, "matched between whole pixels: {s:?}");
        assert!(s.du > 0.0 && s.du < 1.0 && s.dv.abs() <= 0.25, "{s:?}");
    }

    #[test]
    fn a_slide_beyond_the_reach_matches_nowhere() {
        let before = face_at(50.0);
        let after = face_at(56.0);
        let s = best_shift(&before, &after, [50.0, 40.0, 90.0, 70.0], 8, None, 3.0, 0.0)
            .expect("in the frame");
        assert!(s.rows > 0.5, "6 px is beyond a reach of 3: {s:?}");
        assert!(s.du.hypot(s.dv) <= 3.0);
    }

    #[test]
    fn an_unchanged_face_matches_where_it_was() {
        let before = face_at(50.0);
        let s = best_shift(
            &before,
            &before,
            [50.0, 40.0, 90.0, 70.0],
            8,
            None,
            3.0,
            0.0,
        )
        .expect("in the frame");
        assert_eq!((s.du, s.dv, s.rows), (0.0, 0.0, 0.0));
        assert_eq!(
            best_shift(
                &before,
                &before,
                [200.0, 40.0, 240.0, 70.0],
                8,
                None,
                3.0,
                0.0
            ),
            None,
            "a box outside the frame has no pixels to match"
        );
    }
}
