//! Seams the network's map missed, found in the full-resolution image: a face the network saw
//! as one that is two boxes of different looks (a blue box standing on a red one, two boxes
//! side by side of the same height) is cut where the image steps straight across it.
//!
//! For each direction the face's pixel box is reduced to a profile — the median colour of each
//! row (for a cut across, between boxes one above the other) or of each column (between boxes
//! side by side) over the middle 80 % of the face. A median ignores what covers less than half
//! of a row: a strip of tape along the other direction, a label, a print. A cut at `k` is taken
//! when the two parts it leaves (each at least `min_part_m` on the shelf plane) differ in their
//! median colours by at least `min_diff` in some channel, the profile steps by at least half
//! that across `k`, and the image steps across `k` along at least `min_straight` of its length
//! (a seam between two boxes runs from one side of the face to the other; the edge of a label
//! does not). Where both directions cut, the one with the larger step is taken; each part is
//! refined and cut again, up to [`MAX_CUTS`] times a face. Same-looking neighbours have no
//! step to find, so they stay merged: this adds no seam the image does not show.

use image::RgbImage;
use serde::{Deserialize, Serialize};
use stackpick_capture::Camera;
use stackpick_schemas::FaceRect;

use crate::refine::{RefineConfig, refine_face};

/// The settings of [`split_face`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SeamSplit {
    /// Least difference of the two parts' median colours (0–255, the channel that differs
    /// most).
    pub min_diff: f64,
    /// Smallest part a cut may leave (m on the shelf plane, along the cut's normal).
    pub min_part_m: f64,
    /// Least share of the cut's length along which the image steps by half of `min_diff`.
    pub min_straight: f64,
    /// Least mean P(interior) of the network's cells inside a part for the part to be kept
    /// as a face (a cut that separates a box from the shelf behind it, or from its own top
    /// face, trims the face to the box).
    pub min_score: f64,
}

/// Most cuts made in one face (three boxes stacked seen as one need two).
pub const MAX_CUTS: usize = 3;

/// Where a face is cut: across (rows; `at` a frame row) or along (columns; a frame column).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Cut {
    Rows { at: f64, step: f64 },
    Cols { at: f64, step: f64 },
}

impl Cut {
    fn step(&self) -> f64 {
        match self {
            Cut::Rows { step, .. } | Cut::Cols { step, .. } => *step,
        }
    }
}

fn colour(img: &RgbImage, u: u32, v: u32) -> [f64; 3] {
    let p = img.get_pixel(u, v).0;
    [f64::from(p[0]), f64::from(p[1]), f64::from(p[2])]
}

fn median(mut xs: Vec<f64>) -> f64 {
    xs.sort_by(f64::total_cmp);
    let n = xs.len();
    if n == 0 {
        return 0.0;
    }
    if n % 2 == 1 {
        xs[n / 2]
    } else {
        (xs[n / 2 - 1] + xs[n / 2]) / 2.0
    }
}

fn median3(rows: &[[f64; 3]]) -> [f64; 3] {
    let mut out = [0.0; 3];
    for (c, o) in out.iter_mut().enumerate() {
        *o = median(rows.iter().map(|r| r[c]).collect());
    }
    out
}

fn diff3(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|c| (a[c] - b[c]).abs()).fold(0.0, f64::max)
}

fn mean3(rows: &[[f64; 3]]) -> [f64; 3] {
    let n = rows.len().max(1) as f64;
    let mut out = [0.0; 3];
    for r in rows {
        for c in 0..3 {
            out[c] += r[c] / n;
        }
    }
    out
}

/// The best cut of a profile (one median colour per line of the face, in order): the index
/// where the second part starts and the profile's step there. `min_part` is the smallest part
/// in lines; `straight(k)` the share of the cut's length where the image steps across line `k`.
fn best_cut(
    profile: &[[f64; 3]],
    min_part: usize,
    s: &SeamSplit,
    straight: impl Fn(usize) -> f64,
) -> Option<(usize, f64)> {
    let n = profile.len();
    let (gap, win) = (2usize, 2usize);
    let lo = min_part.max(gap + win + 1);
    if n < 2 * lo {
        return None;
    }
    // Candidates by their step, largest first; the first whose parts differ and whose seam
    // runs straight is the cut (the parts' medians are worked out only for those tried).
    let mut steps: Vec<(usize, f64)> = (lo..=n - lo)
        .map(|k| {
            let step = diff3(
                mean3(&profile[k - 1 - win..k - 1]),
                mean3(&profile[k + 1..k + 1 + win]),
            );
            (k, step)
        })
        .filter(|(_, step)| *step >= s.min_diff / 2.0)
        .collect();
    steps.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    let best = steps.into_iter().find(|&(k, _)| {
        diff3(median3(&profile[..k - gap]), median3(&profile[k + gap..])) >= s.min_diff
            && straight(k) >= s.min_straight
    });
    // The seam between the two lines that differ most near the step.
    best.map(|(k, step)| {
        let k = (k - 1..=k + 1)
            .max_by(|&a, &b| {
                diff3(profile[a - 1], profile[a]).total_cmp(&diff3(profile[b - 1], profile[b]))
            })
            .unwrap_or(k);
        (k, step)
    })
}

/// The best cut of the face whose pixel box is `px`, or None.
fn find_cut(img: &RgbImage, px: [f64; 4], face: &FaceRect, s: &SeamSplit) -> Option<Cut> {
    let (w, h) = (img.width(), img.height());
    let u0 = (px[0].ceil().max(0.0) as u32 + 1).min(w);
    let u1 = (px[2].floor().max(0.0) as u32).saturating_sub(1).min(w);
    let v0 = (px[1].ceil().max(0.0) as u32 + 1).min(h);
    let v1 = (px[3].floor().max(0.0) as u32).saturating_sub(1).min(h);
    if u1 <= u0 + 8 || v1 <= v0 + 8 {
        return None;
    }
    let middle = |a: u32, b: u32| {
        let m = (b - a) / 10;
        (a + m)..(b - m)
    };
    // Across (between boxes one above the other): a median colour per row; along (side by
    // side): per column.
    let rows = cut_along(v0..v1, middle(u0, u1), |v, u| colour(img, u, v), face.h, s)
        .map(|(at, step)| Cut::Rows { at, step });
    let cols = cut_along(u0..u1, middle(v0, v1), |u, v| colour(img, u, v), face.w, s)
        .map(|(at, step)| Cut::Cols { at, step });
    rows.into_iter()
        .chain(cols)
        .max_by(|a, b| a.step().total_cmp(&b.step()))
}

/// The best cut between the `lines` of a face (frame rows or columns), each seen over the
/// positions `across` (`at(line, position)` a pixel's colour), the face `size_m` long along the
/// lines' normal: the frame line where the cut falls and the profile's step there.
fn cut_along(
    lines: std::ops::Range<u32>,
    across: std::ops::Range<u32>,
    at: impl Fn(u32, u32) -> [f64; 3],
    size_m: f64,
    s: &SeamSplit,
) -> Option<(f64, f64)> {
    let profile: Vec<[f64; 3]> = lines
        .clone()
        .map(|l| median3(&across.clone().map(|p| at(l, p)).collect::<Vec<_>>()))
        .collect();
    let per_m = f64::from(lines.end - lines.start) / size_m.max(1e-9);
    let straight = |k: usize| {
        let (a, b) = (lines.start + k as u32 - 2, lines.start + k as u32 + 1);
        let n = across.len().max(1) as f64;
        across
            .clone()
            .filter(|&p| diff3(at(a, p), at(b, p)) >= s.min_diff / 2.0)
            .count() as f64
            / n
    };
    best_cut(
        &profile,
        (s.min_part_m * per_m).ceil() as usize,
        s,
        straight,
    )
    .map(|(k, step)| (f64::from(lines.start) + k as f64, step))
}

/// The two faces `face` is cut into at `cut`, on the shelf plane through `cam`.
fn cut_face(face: &FaceRect, cut: Cut, cam: &Camera, px: [f64; 4]) -> Option<[FaceRect; 2]> {
    let (um, vm) = ((px[0] + px[2]) / 2.0, (px[1] + px[3]) / 2.0);
    match cut {
        Cut::Rows { at, .. } => {
            let (_, y) = cam.unproject_front(um, at)?;
            (y > face.y && y < face.y + face.h).then_some([
                FaceRect {
                    h: y - face.y,
                    ..*face
                },
                FaceRect {
                    y,
                    h: face.y + face.h - y,
                    ..*face
                },
            ])
        }
        Cut::Cols { at, .. } => {
            let (x, _) = cam.unproject_front(at, vm)?;
            (x > face.x && x < face.x + face.w).then_some([
                FaceRect {
                    w: x - face.x,
                    ..*face
                },
                FaceRect {
                    x,
                    w: face.x + face.w - x,
                    ..*face
                },
            ])
        }
    }
}

/// `face` cut at the seams the image shows inside it (see the module), each part refined; the
/// face itself when there is none.
pub fn split_face(
    img: &RgbImage,
    cam: &Camera,
    face: &FaceRect,
    s: &SeamSplit,
    refine: &RefineConfig,
) -> Vec<FaceRect> {
    let mut done = Vec::new();
    let mut todo = vec![*face];
    let mut cuts = 0;
    while let Some(f) = todo.pop() {
        let cut = if cuts < MAX_CUTS {
            cam.px_box(&f)
                .and_then(|px| find_cut(img, px, &f, s).and_then(|c| cut_face(&f, c, cam, px)))
        } else {
            None
        };
        // Each part refined; one the refinement shrinks under the smallest part is not a
        // box's face (a strip of shelf or shadow beside the box), and is dropped.
        let parts = cut.map(|parts| {
            parts
                .map(|p| refine_face(img, cam, &p, refine).0)
                .into_iter()
                .filter(|p| p.w.min(p.h) >= s.min_part_m)
                .collect::<Vec<_>>()
        });
        match parts {
            Some(parts) if !parts.is_empty() => {
                cuts += 1;
                todo.extend(parts);
            }
            _ => done.push(f),
        }
    }
    done
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Rgb;

    fn paint(img: &mut RgbImage, cam: &Camera, f: &FaceRect, c: [u8; 3]) {
        let px = cam.px_box(f).unwrap();
        for v in px[1].round() as u32..px[3].round() as u32 {
            for u in px[0].round() as u32..px[2].round() as u32 {
                img.put_pixel(u, v, Rgb(c));
            }
        }
    }

    fn rect(x: f64, y: f64, w: f64, h: f64) -> FaceRect {
        FaceRect { id: 0, x, y, w, h }
    }

    const S: SeamSplit = SeamSplit {
        min_diff: 24.0,
        min_part_m: 0.06,
        min_straight: 0.8,
        min_score: 0.5,
    };

    /// Faces drawn as exact rectangles on a shelf seen by the nominal camera (267 px a metre):
    /// a blue box standing on a red one seen as one face is cut where they meet, both parts
    /// within a pixel of the truth; so are a kraft and a white box side by side of one height.
    /// Not cut: one box with a strip of tape down its middle and a label over a third of its
    /// width (neither runs straight across it with the same colour on both sides), and two
    /// boxes of one look (no step in the image to find).
    #[test]
    fn faces_are_cut_at_the_seams_the_image_shows_and_nowhere_else() {
        let cam = Camera::facing(3.0, 2.2, 1280, 720);
        let px_m = 1.0
            / (cam.px_box(&rect(0.0, 0.0, 1.0, 1.0)).unwrap()[2]
                - cam.px_box(&rect(0.0, 0.0, 1.0, 1.0)).unwrap()[0]);
        let mut img = RgbImage::from_pixel(1280, 720, Rgb([40, 40, 46]));
        let refine = RefineConfig::for_stride(8);
        // Blue on red.
        let (red, blue) = (rect(0.2, 0.0, 0.5, 0.3), rect(0.2, 0.3, 0.5, 0.25));
        paint(&mut img, &cam, &red, [170, 60, 50]);
        paint(&mut img, &cam, &blue, [120, 140, 160]);
        // Kraft beside white.
        let (kraft, white) = (rect(1.0, 0.0, 0.4, 0.3), rect(1.4, 0.0, 0.35, 0.3));
        paint(&mut img, &cam, &kraft, [176, 134, 88]);
        paint(&mut img, &cam, &white, [222, 220, 212]);
        // One box, tape down its middle and a label.
        let taped = rect(2.0, 0.0, 0.6, 0.4);
        paint(&mut img, &cam, &taped, [150, 112, 72]);
        paint(&mut img, &cam, &rect(2.27, 0.0, 0.06, 0.4), [205, 185, 140]);
        paint(
            &mut img,
            &cam,
            &rect(2.05, 0.15, 0.2, 0.12),
            [236, 236, 230],
        );
        // Two of one look, one on the other.
        let (low, high) = (rect(0.2, 0.8, 0.5, 0.3), rect(0.2, 1.1, 0.5, 0.3));
        paint(&mut img, &cam, &low, [196, 158, 108]);
        paint(&mut img, &cam, &high, [196, 158, 108]);
        let near = |a: &FaceRect, b: &FaceRect| {
            [
                a.x - b.x,
                a.y - b.y,
                (a.x + a.w) - (b.x + b.w),
                (a.y + a.h) - (b.y + b.h),
            ]
            .iter()
            .all(|d| d.abs() <= 1.0 * px_m + 1e-9)
        };
        let sorted = |mut v: Vec<FaceRect>| {
            v.sort_by(|a, b| a.y.total_cmp(&b.y).then(a.x.total_cmp(&b.x)));
            v
        };
        let cut = sorted(split_face(
            &img,
            &cam,
            &rect(0.2, 0.0, 0.5, 0.55),
            &S,
            &refine,
        ));
        assert_eq!(cut.len(), 2, "{cut:?}");
        assert!(near(&cut[0], &red) && near(&cut[1], &blue), "{cut:?}");
        let cut = sorted(split_face(
            &img,
            &cam,
            &rect(1.0, 0.0, 0.75, 0.3),
            &S,
            &refine,
        ));
        assert_eq!(cut.len(), 2, "{cut:?}");
        assert!(near(&cut[0], &kraft) && near(&cut[1], &white), "{cut:?}");
        assert_eq!(split_face(&img, &cam, &taped, &S, &refine), vec![taped]);
        let same = rect(0.2, 0.8, 0.5, 0.6);
        assert_eq!(split_face(&img, &cam, &same, &S, &refine), vec![same]);
    }
}
