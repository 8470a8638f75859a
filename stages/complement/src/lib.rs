//! The complement stage: a front-view image of the structure that remains once the targets are
//! gone.
//!
//! [`render_complement`] draws front-face rectangles (shelf coordinates, metres) at a fixed
//! scale in pixels per metre on a plain background, so box sizes compare between images. The
//! canvas covers `canvas_w_m` × `canvas_h_m` from the shelf's lower-left corner (x = 0, y = 0
//! at the image's bottom-left). Each face is filled either with its own pixel patch (a crop from
//! a camera frame, resized to the rectangle) or with a synthetic cardboard look — base colour
//! from a palette of kraft, white and printed cartons, fibre noise, packing tape, a shipping
//! label — chosen from `style_seed` and the box id, so colour says nothing about stability.
//!
//! Training images and live input both come through this one function. [`stage::Complement`]
//! is the complement node of the dataflow graph.

pub mod stage;

use image::{Rgb, RgbImage, imageops};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use stackpick_schemas::FaceRect;

/// Scale and canvas of complement images.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderConfig {
    pub px_per_m: f64,
    /// Canvas width in metres of shelf (the widest generated shelf is 3.0 m).
    pub canvas_w_m: f64,
    /// Canvas height in metres of shelf (the tallest generated envelope is 2.2 m).
    pub canvas_h_m: f64,
    pub background: [u8; 3],
}

impl Default for RenderConfig {
    fn default() -> Self {
        Self {
            px_per_m: 50.0,
            canvas_w_m: 3.2,
            canvas_h_m: 2.4,
            background: [24, 24, 28],
        }
    }
}

impl RenderConfig {
    pub fn width_px(&self) -> u32 {
        (self.canvas_w_m * self.px_per_m).round() as u32
    }
    pub fn height_px(&self) -> u32 {
        (self.canvas_h_m * self.px_per_m).round() as u32
    }
}

/// One face to draw: its rectangle and, optionally, the pixels seen of it on camera.
#[derive(Debug, Clone, Copy)]
pub struct Face<'a> {
    pub rect: FaceRect,
    pub patch: Option<&'a RgbImage>,
}

impl From<FaceRect> for Face<'static> {
    fn from(rect: FaceRect) -> Self {
        Face { rect, patch: None }
    }
}

/// Pixel rectangle `[x0, x1) × [y0, y1)` (image rows from the top) of a face, clipped to the
/// canvas; `None` if nothing of it is on the canvas.
pub fn pixel_rect(r: &FaceRect, cfg: &RenderConfig) -> Option<(u32, u32, u32, u32)> {
    let s = cfg.px_per_m;
    let (wp, hp) = (cfg.width_px() as f64, cfg.height_px() as f64);
    let x0 = (r.x * s).round().clamp(0.0, wp);
    let x1 = ((r.x + r.w) * s).round().clamp(0.0, wp);
    let y0 = (hp - (r.y + r.h) * s).round().clamp(0.0, hp);
    let y1 = (hp - r.y * s).round().clamp(0.0, hp);
    (x1 > x0 && y1 > y0).then_some((x0 as u32, y0 as u32, x1 as u32, y1 as u32))
}

/// Draws the complement image of `faces` (the boxes that remain).
pub fn render_complement(faces: &[Face<'_>], cfg: &RenderConfig, style_seed: u64) -> RgbImage {
    let mut img = RgbImage::from_pixel(cfg.width_px(), cfg.height_px(), Rgb(cfg.background));
    for face in faces {
        let Some((x0, y0, x1, y1)) = pixel_rect(&face.rect, cfg) else {
            continue;
        };
        let (w, h) = (x1 - x0, y1 - y0);
        match face.patch {
            Some(patch) => {
                let resized = imageops::resize(patch, w, h, imageops::FilterType::Triangle);
                imageops::replace(&mut img, &resized, x0 as i64, y0 as i64);
            }
            None => {
                let tile = cardboard(w, h, mix(style_seed, face.rect.id as u64));
                imageops::replace(&mut img, &tile, x0 as i64, y0 as i64);
            }
        }
    }
    img
}

fn mix(a: u64, b: u64) -> u64 {
    let mut z = a ^ b.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn hsv(h: f64, s: f64, v: f64) -> [f64; 3] {
    let c = v * s;
    let hp = (h / 60.0).rem_euclid(6.0);
    let x = c * (1.0 - (hp % 2.0 - 1.0).abs());
    let (r, g, b) = match hp as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    [(r + m) * 255.0, (g + m) * 255.0, (b + m) * 255.0]
}

fn px(c: [f64; 3]) -> Rgb<u8> {
    Rgb([
        c[0].round().clamp(0.0, 255.0) as u8,
        c[1].round().clamp(0.0, 255.0) as u8,
        c[2].round().clamp(0.0, 255.0) as u8,
    ])
}

fn scale(c: [f64; 3], k: f64) -> [f64; 3] {
    [c[0] * k, c[1] * k, c[2] * k]
}

fn blend(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

/// A synthetic carton front of `w` × `h` pixels.
fn cardboard(w: u32, h: u32, seed: u64) -> RgbImage {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let kind: f64 = rng.random();
    let base = if kind < 0.70 {
        // Kraft brown.
        hsv(
            rng.random_range(22.0..40.0),
            rng.random_range(0.35..0.65),
            rng.random_range(0.45..0.85),
        )
    } else if kind < 0.85 {
        // White or grey carton.
        let v = rng.random_range(0.70..0.95);
        hsv(rng.random_range(0.0..360.0), rng.random_range(0.0..0.08), v)
    } else {
        // Printed brand carton.
        hsv(
            rng.random_range(0.0..360.0),
            rng.random_range(0.3..0.8),
            rng.random_range(0.35..0.85),
        )
    };
    let grain = rng.random_range(0.02..0.08);
    let horizontal_fibres: bool = rng.random_bool(0.5);
    let mut img = RgbImage::new(w, h);
    // Fibre streaks: one brightness offset per row or column, plus per-pixel noise.
    let lines = if horizontal_fibres { h } else { w };
    let streak: Vec<f64> = (0..lines)
        .map(|_| rng.random_range(-grain..grain))
        .collect();
    for y in 0..h {
        for x in 0..w {
            let s = streak[if horizontal_fibres { y } else { x } as usize];
            let n = rng.random_range(-grain..grain);
            img.put_pixel(x, y, px(scale(base, 1.0 + s + n)));
        }
    }
    // Packing tape: a band across the middle, horizontal or vertical.
    if rng.random_bool(0.65) {
        let tape = if rng.random_bool(0.6) {
            blend(base, [200.0, 170.0, 120.0], 0.55)
        } else {
            blend(base, [235.0, 235.0, 230.0], 0.75)
        };
        let vertical = rng.random_bool(0.5);
        let (len, across) = if vertical { (h, w) } else { (w, h) };
        let band = ((across as f64) * rng.random_range(0.08..0.18)).max(1.0) as u32;
        let start = (across.saturating_sub(band)) / 2;
        for a in start..(start + band).min(across) {
            for l in 0..len {
                let (x, y) = if vertical { (a, l) } else { (l, a) };
                let n = rng.random_range(-0.03..0.03);
                img.put_pixel(x, y, px(scale(tape, 1.0 + n)));
            }
        }
    }
    // Shipping label: a white rectangle with a few dark bars (barcode, text).
    if rng.random_bool(0.6) && w >= 6 && h >= 6 {
        let lw = ((w as f64) * rng.random_range(0.18..0.38)).max(3.0) as u32;
        let lh = ((h as f64) * rng.random_range(0.15..0.35)).max(3.0) as u32;
        let lx = rng.random_range(1..=(w - lw).max(1));
        let ly = rng.random_range(1..=(h - lh).max(1));
        let paper = [
            rng.random_range(225.0..250.0),
            rng.random_range(225.0..250.0),
            rng.random_range(220.0..245.0),
        ];
        for y in ly..(ly + lh).min(h - 1) {
            let bar_row = (y - ly) % 3 == 1 && y + 1 < ly + lh;
            for x in lx..(lx + lw).min(w - 1) {
                let c = if bar_row && (x - lx) % 2 == 0 && x > lx {
                    [40.0, 40.0, 45.0]
                } else {
                    paper
                };
                img.put_pixel(x, y, px(c));
            }
        }
    }
    // Edges: a darker one-pixel outline, so neighbouring faces stay apart.
    let edge = px(scale(base, 0.55));
    for x in 0..w {
        img.put_pixel(x, 0, edge);
        img.put_pixel(x, h - 1, edge);
    }
    for y in 0..h {
        img.put_pixel(0, y, edge);
        img.put_pixel(w - 1, y, edge);
    }
    img
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rect(id: u32, x: f64, y: f64, w: f64, h: f64) -> FaceRect {
        FaceRect { id, x, y, w, h }
    }

    #[test]
    fn fixed_scale_puts_faces_where_the_geometry_says() {
        let cfg = RenderConfig::default();
        let img = render_complement(&[rect(0, 1.0, 0.0, 0.4, 0.2).into()], &cfg, 1);
        assert_eq!((img.width(), img.height()), (160, 120));
        // 1.0 m → column 50; 0.4 m → 20 px; bottom row is y = 0 m.
        assert_eq!(
            pixel_rect(&rect(0, 1.0, 0.0, 0.4, 0.2), &cfg),
            Some((50, 110, 70, 120))
        );
        assert_eq!(*img.get_pixel(10, 115), Rgb(cfg.background));
        assert_ne!(*img.get_pixel(60, 115), Rgb(cfg.background));
        assert_eq!(*img.get_pixel(60, 100), Rgb(cfg.background));
    }

    #[test]
    fn same_seed_same_pixels_other_seed_other_look() {
        let cfg = RenderConfig::default();
        let faces = [rect(3, 0.2, 0.0, 0.6, 0.5).into()];
        let a = render_complement(&faces, &cfg, 7);
        let b = render_complement(&faces, &cfg, 7);
        let c = render_complement(&faces, &cfg, 8);
        assert_eq!(a.as_raw(), b.as_raw());
        assert_ne!(a.as_raw(), c.as_raw());
    }

    #[test]
    fn faces_get_varied_colours() {
        let cfg = RenderConfig::default();
        let faces: Vec<Face> = (0..20)
            .map(|i| rect(i, 0.1 + 0.15 * i as f64, 0.0, 0.14, 0.5).into())
            .collect();
        let img = render_complement(&faces, &cfg, 42);
        let mut means = Vec::new();
        for f in &faces {
            let (x0, y0, x1, y1) = pixel_rect(&f.rect, &cfg).unwrap();
            let mut sum = [0f64; 3];
            for y in y0..y1 {
                for x in x0..x1 {
                    let p = img.get_pixel(x, y);
                    for k in 0..3 {
                        sum[k] += p[k] as f64;
                    }
                }
            }
            means.push(sum[0] + sum[1] + sum[2]);
        }
        let lo = means.iter().cloned().fold(f64::MAX, f64::min);
        let hi = means.iter().cloned().fold(f64::MIN, f64::max);
        assert!(hi > lo * 1.2, "face brightness should vary: {lo} .. {hi}");
    }

    #[test]
    fn patches_are_drawn_resized_into_their_rectangle() {
        let cfg = RenderConfig::default();
        let patch = RgbImage::from_pixel(7, 3, Rgb([200, 10, 10]));
        let face = Face {
            rect: rect(0, 0.0, 0.0, 0.4, 0.2),
            patch: Some(&patch),
        };
        let img = render_complement(&[face], &cfg, 1);
        assert_eq!(*img.get_pixel(5, 115), Rgb([200, 10, 10]));
        assert_eq!(*img.get_pixel(25, 115), Rgb(cfg.background));
    }
}
