//! Sub-pixel refinement of a front face's edges on the full-resolution image: a segmenter's
//! rough rectangle (a network's at ¼ resolution, or a YOLOv8-seg box) is the seed; each edge
//! moves to where the image steps across it.
//!
//! For each edge, samples between 15 % and 85 % of its length (clear of the corners) each look
//! along the edge's normal in the image, within ±`search_px`, for the strongest change of
//! brightness (central differences on bilinear samples, the peak placed to a sub-pixel by a
//! parabola); the edge takes the median of the samples' positions, mapped back onto the shelf
//! plane through the camera. Where the median peak is weaker than `min_step` (a seamless
//! neighbour of the same look, a face against a background of its brightness), the edge stays
//! where the seed put it: a step that is not in the image is not invented.

use image::RgbImage;
use stackpick_capture::Camera;
use stackpick_schemas::FaceRect;

/// Settings of the refinement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefineConfig {
    /// How far each side of the seed's edge to look (pixels).
    pub search_px: f64,
    /// Weakest brightness step taken for an edge (0–255 units per pixel).
    pub min_step: f64,
    /// Samples along each edge.
    pub samples: usize,
}

impl RefineConfig {
    /// The settings for a seed from a map of cells of `stride` frame pixels: its edges lie
    /// within a cell and a half of the true ones.
    pub fn for_stride(stride: u32) -> Self {
        Self {
            search_px: (1.5 * f64::from(stride)).max(6.0),
            ..Self::default()
        }
    }
}

impl Default for RefineConfig {
    fn default() -> Self {
        Self {
            search_px: 6.0,
            min_step: 6.0,
            samples: 15,
        }
    }
}

/// Luminance at a sub-pixel position (bilinear), or None outside the image.
fn luma(img: &RgbImage, u: f64, v: f64) -> Option<f64> {
    let (w, h) = (img.width() as f64, img.height() as f64);
    if u < 0.5 || v < 0.5 || u > w - 1.5 || v > h - 1.5 {
        return None;
    }
    let (x, y) = (u - 0.5, v - 0.5);
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let at = |i: f64, j: f64| {
        let p = img.get_pixel(i as u32, j as u32);
        0.299 * f64::from(p[0]) + 0.587 * f64::from(p[1]) + 0.114 * f64::from(p[2])
    };
    Some(
        at(x0, y0) * (1.0 - fx) * (1.0 - fy)
            + at(x0 + 1.0, y0) * fx * (1.0 - fy)
            + at(x0, y0 + 1.0) * (1.0 - fx) * fy
            + at(x0 + 1.0, y0 + 1.0) * fx * fy,
    )
}

/// Where along the normal `(nu, nv)` through `(u, v)` the brightness steps most: the offset
/// (pixels) and the step's size, or None near the image's border.
fn strongest_step(
    img: &RgbImage,
    (u, v): (f64, f64),
    (nu, nv): (f64, f64),
    c: &RefineConfig,
) -> Option<(f64, f64)> {
    let step = 0.5;
    let n = (c.search_px / step).round() as i64;
    let profile: Vec<f64> = (-n - 1..=n + 1)
        .map(|k| luma(img, u + nu * k as f64 * step, v + nv * k as f64 * step))
        .collect::<Option<_>>()?;
    // Central differences at k = -n..=n, per pixel.
    let d: Vec<f64> = (1..profile.len() - 1)
        .map(|i| ((profile[i + 1] - profile[i - 1]) / (2.0 * step)).abs())
        .collect();
    let (i, &peak) = d.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1))?;
    let mut off = (i as f64 - n as f64) * step;
    if i > 0 && i + 1 < d.len() {
        let (a, b, cc) = (d[i - 1], d[i], d[i + 1]);
        let den = a - 2.0 * b + cc;
        if den.abs() > 1e-9 {
            off += 0.5 * (a - cc) / den * step;
        }
    }
    Some((off, peak))
}

/// An edge on the shelf plane: its end points, and whether it is vertical (sets x).
type Edge = ((f64, f64), (f64, f64), bool);

fn median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(v[v.len() / 2])
}

/// The face with each edge moved to the image's step across it (shelf metres), and which of
/// the four edges (left, right, bottom, top) moved.
pub fn refine_face(
    img: &RgbImage,
    cam: &Camera,
    face: &FaceRect,
    c: &RefineConfig,
) -> (FaceRect, [bool; 4]) {
    let (x0, x1, y0, y1) = (face.x, face.x + face.w, face.y, face.y + face.h);
    // Each edge: two end points on the shelf plane, and whether it sets x (else y).
    let edges: [Edge; 4] = [
        ((x0, y0), (x0, y1), true),
        ((x1, y0), (x1, y1), true),
        ((x0, y0), (x1, y0), false),
        ((x0, y1), (x1, y1), false),
    ];
    let mut out = [x0, x1, y0, y1];
    let mut moved = [false; 4];
    for (e, &(p, q, vertical)) in edges.iter().enumerate() {
        let (Some(pp), Some(qq)) = (cam.project([p.0, p.1, 0.0]), cam.project([q.0, q.1, 0.0]))
        else {
            continue;
        };
        let (du, dv) = (qq.0 - pp.0, qq.1 - pp.1);
        let len = (du * du + dv * dv).sqrt();
        if len < 4.0 {
            continue;
        }
        let normal = (-dv / len, du / len);
        let (mut coords, mut peaks) = (Vec::new(), Vec::new());
        for s in 0..c.samples {
            let t = 0.15 + 0.7 * s as f64 / (c.samples.max(2) - 1) as f64;
            let (u, v) = (pp.0 + du * t, pp.1 + dv * t);
            let Some((off, peak)) = strongest_step(img, (u, v), normal, c) else {
                continue;
            };
            let Some((x, y)) = cam.unproject_front(u + normal.0 * off, v + normal.1 * off) else {
                continue;
            };
            coords.push(if vertical { x } else { y });
            peaks.push(peak);
        }
        if coords.len() * 2 < c.samples {
            continue;
        }
        if median(&mut peaks).is_some_and(|p| p >= c.min_step)
            && let Some(m) = median(&mut coords)
        {
            out[e] = m;
            moved[e] = true;
        }
    }
    let [l, r, b, t] = out;
    let refined = FaceRect {
        id: face.id,
        x: l,
        y: b,
        w: (r - l).max(0.0),
        h: (t - b).max(0.0),
    };
    (refined, moved)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;
    use stackpick_capture::aisle::{Look, aisle_camera, render_aisle};
    use stackpick_twin::{PhysicsConfig, complement_faces, generate_scene};

    /// Seeds ±1.5 cm off on every edge (about 4 pixels) come back to the true edges — the
    /// renderer draws each face as an exact quad, so the step is where the geometry says —
    /// through the aisle's light, blur, noise and JPEG; an edge with no step to find (a
    /// seamless neighbour) stays where the seed put it, so nothing gets worse than the seed.
    #[test]
    fn refined_edges_land_on_the_steps_the_geometry_puts_in_the_image() {
        let mut r = Pcg64Mcg::seed_from_u64(5);
        let (mut before, mut after) = (Vec::new(), Vec::new());
        for k in 0..4u64 {
            let scene = generate_scene(77, k, &[1, 2, 3, 4], &PhysicsConfig::default());
            let cam = aisle_camera(&scene.shelf, 1280, 720, 900 + k);
            let look = Look::draw(500 + k);
            let (img, _) = render_aisle(&scene.shelf, &scene.boxes, &cam, &look).unwrap();
            for truth in complement_faces(&scene, &[]) {
                let b = &truth;
                let mut off = || r.random_range(-0.015..0.015);
                let (dl, dr, db, dt) = (off(), off(), off(), off());
                let seed = FaceRect {
                    x: b.x + dl,
                    y: b.y + db,
                    w: b.w + dr - dl,
                    h: b.h + dt - db,
                    ..truth
                };
                let (got, _) = refine_face(&img, &cam, &seed, &RefineConfig::default());
                before.extend(crate::score::edge_errors(&truth, &seed));
                after.extend(crate::score::edge_errors(&truth, &got));
            }
        }
        before.sort_by(f64::total_cmp);
        after.sort_by(f64::total_cmp);
        let q = |v: &[f64], p: f64| v[((v.len() - 1) as f64 * p) as usize] * 100.0;
        let (b50, a50, a90) = (q(&before, 0.5), q(&after, 0.5), q(&after, 0.9));
        eprintln!(
            "{} edges: seeds p50 {b50:.2} cm; refined p50 {a50:.2}, p90 {a90:.2}, p95 {:.2} cm",
            after.len(),
            q(&after, 0.95)
        );
        assert!(after.len() > 100);
        assert!(a50 <= 0.3, "median {a50:.2} cm (seeds {b50:.2} cm)");
        assert!(a50 < b50 / 2.0, "median {a50:.2} cm vs seeds {b50:.2} cm");
        assert!(a90 <= 1.5, "p90 {a90:.2} cm");
    }
}
