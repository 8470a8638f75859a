//! The look of a real aisle, for training and testing a segmenter on frames unlike the
//! simulated rack's plain ones: camera distance, height and small turns; lighting level,
//! gradients and vignetting; box looks (kraft, white, printed, tape, shipping labels, and runs
//! of same-looking neighbours with no visible seam); rack uprights and beams; blur, sensor
//! noise and JPEG artefacts. Every choice comes from a seed ([`Look::draw`]), so a frame is
//! reproducible from it. The instance ids still mark front faces only.

use image::{Rgb, RgbImage};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::Serialize;
use stackpick_schemas::{BoxSpec, Shelf};

use stackpick_schemas::Scene;
use stackpick_twin::generate::mix_seed;
use stackpick_twin::{PhysicsConfig, generate_scene, generate_skyline};

use crate::{Camera, CaptureError, Quad, bay_quads, box_quads, draw_all, palette_colour, shade};

/// How one frame of the aisle looks.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Look {
    /// Seed of the box looks.
    pub seed: u64,
    /// Overall light level (1 = the plain renderer's).
    pub light: f64,
    /// Brightness change across the frame, left to right and top to bottom (fractions).
    pub gradient: [f64; 2],
    /// Darkening at the corners (fraction).
    pub vignetting: f64,
    /// Share of boxes that take the look of the box before them (seamless runs of neighbours).
    pub same_look: f64,
    /// Share of boxes with a shipping label; share printed.
    pub labels: f64,
    pub printed: f64,
    /// Rack uprights and beams in front of the bay.
    pub rack: bool,
    /// Gaussian blur (pixels, 0: none).
    pub blur_px: f32,
    /// Sensor noise (standard deviation, 0–255 units).
    pub noise: f64,
    /// JPEG quality the frame went through (None: lossless).
    pub jpeg_quality: Option<u8>,
}

impl Look {
    /// The plain renderer's look (what `render` draws).
    pub fn plain(seed: u64) -> Self {
        Self {
            seed,
            light: 1.0,
            gradient: [0.0, 0.0],
            vignetting: 0.0,
            same_look: 0.0,
            labels: 0.0,
            printed: 0.0,
            rack: false,
            blur_px: 0.0,
            noise: 0.0,
            jpeg_quality: None,
        }
    }

    /// A look drawn from `seed`.
    pub fn draw(seed: u64) -> Self {
        let mut r = Pcg64Mcg::seed_from_u64(seed);
        Self {
            seed: r.random(),
            light: r.random_range(0.55..1.35),
            gradient: [r.random_range(-0.35..0.35), r.random_range(-0.25..0.25)],
            vignetting: r.random_range(0.0..0.45),
            same_look: if r.random_bool(0.4) {
                r.random_range(0.3..0.8)
            } else {
                0.0
            },
            labels: r.random_range(0.0..0.8),
            printed: r.random_range(0.0..0.5),
            rack: r.random_bool(0.7),
            blur_px: if r.random_bool(0.5) {
                r.random_range(0.3..1.4)
            } else {
                0.0
            },
            noise: r.random_range(0.0..7.0),
            jpeg_quality: r.random_bool(0.5).then(|| r.random_range(45..95)),
        }
    }
}

/// A camera somewhere in the aisle facing the bay: `dist` metres from the front plane, up or
/// down by `dy`, turned by `yaw` and tilted by `pitch`, its focal length fitting the shelf.
pub fn aisle_camera(shelf: &Shelf, width: u32, height: u32, seed: u64) -> Camera {
    let mut r = Pcg64Mcg::seed_from_u64(seed);
    let mut c = Camera::facing(shelf.width, shelf.height, width, height);
    let dist = r.random_range(2.0..3.4);
    // The same framing from another distance: the focal length scales with it, a little wider
    // or tighter.
    c.f_px *= dist / -c.pos[2] * r.random_range(0.9..1.1);
    c.pos = [
        c.pos[0] + r.random_range(-0.15..0.15),
        c.pos[1] + r.random_range(-0.3..0.3),
        -dist,
    ];
    c.yaw = r.random_range(-0.04..0.04);
    c.pitch = r.random_range(-0.04..0.04);
    c
}

fn box_colour(look: &Look, id: u32) -> [f64; 3] {
    palette_colour(
        &[
            [176.0, 134.0, 88.0],
            [196.0, 158.0, 108.0],
            [150.0, 112.0, 72.0],
            [222.0, 220.0, 212.0],
            [236.0, 236.0, 230.0],
            [120.0, 140.0, 160.0],
            [170.0, 60.0, 50.0],
            [60.0, 90.0, 60.0],
        ],
        look.seed,
        id,
    )
}

/// Uprights either side of the bay and beams above and below its front, in front of
/// everything but the boxes' faces (which they never cover).
fn rack_quads(s: &Shelf) -> Vec<Quad> {
    let steel = [200.0, 90.0, 30.0];
    let beam = |y0: f64, y1: f64| Quad {
        corners: [
            [-0.1, y0, -0.01],
            [s.width + 0.1, y0, -0.01],
            [s.width + 0.1, y1, -0.01],
            [-0.1, y1, -0.01],
        ],
        normal: [0.0, 0.0, -1.0],
        colour: steel,
        id: None,
        tape: false,
        depth: 0.5,
    };
    let upright = |x0: f64, x1: f64| Quad {
        corners: [
            [x0, -0.12, -0.01],
            [x1, -0.12, -0.01],
            [x1, s.height + 0.12, -0.01],
            [x0, s.height + 0.12, -0.01],
        ],
        normal: [0.0, 0.0, -1.0],
        colour: [70.0, 90.0, 150.0],
        id: None,
        tape: false,
        depth: 0.5,
    };
    vec![
        beam(-0.12, -0.005),
        beam(s.height + 0.01, s.height + 0.12),
        upright(-0.09, -0.005),
        upright(s.width + 0.005, s.width + 0.09),
    ]
}

/// A label or print on a front face: an axis-aligned patch in the face's (a, b) coordinates.
struct Patch {
    id: u32,
    a: (f64, f64),
    b: (f64, f64),
    colour: [f64; 3],
}

fn patches(look: &Look, boxes: &[BoxSpec]) -> Vec<Patch> {
    let mut out = Vec::new();
    for b in boxes {
        let mut r = Pcg64Mcg::seed_from_u64(stackpick_twin::generate::mix_seed(
            look.seed ^ 0x1abe1,
            u64::from(b.id),
        ));
        if r.random_bool(look.labels) {
            let (a0, b0) = (r.random_range(0.1..0.6), r.random_range(0.1..0.6));
            out.push(Patch {
                id: b.id,
                a: (a0, a0 + r.random_range(0.15..0.35)),
                b: (b0, b0 + r.random_range(0.1..0.3)),
                colour: [245.0, 245.0, 240.0],
            });
        }
        if r.random_bool(look.printed) {
            let ink = [r.random_range(10.0..80.0), r.random_range(10.0..80.0), 90.0];
            for _ in 0..r.random_range(1..4) {
                let (a0, b0) = (r.random_range(0.05..0.7), r.random_range(0.05..0.8));
                out.push(Patch {
                    id: b.id,
                    a: (a0, a0 + r.random_range(0.1..0.3)),
                    b: (b0, b0 + r.random_range(0.03..0.12)),
                    colour: ink,
                });
            }
        }
    }
    out
}

/// Each box's colour in `look`: its own, or the one before it (a seamless run of neighbours).
pub fn box_colours(look: &Look, boxes: &[BoxSpec]) -> std::collections::HashMap<u32, [f64; 3]> {
    let mut r = Pcg64Mcg::seed_from_u64(look.seed ^ 0x5a3e);
    let mut colours = std::collections::HashMap::new();
    let mut last = None;
    for b in boxes {
        let c = match last {
            Some(c) if r.random_bool(look.same_look) => c,
            _ => box_colour(look, b.id),
        };
        colours.insert(b.id, c);
        last = Some(c);
    }
    colours
}

/// The boxes whose front face touches a neighbour's of the same colour (edges within 5 mm,
/// overlapping along them by more than 1 cm): where the image may show no seam between two
/// faces, so that no segmenter can be asked to part them.
pub fn seamless_boxes(look: &Look, boxes: &[BoxSpec]) -> std::collections::BTreeSet<u32> {
    let colours = box_colours(look, boxes);
    let mut out = std::collections::BTreeSet::new();
    let overlap = |a0: f64, a1: f64, b0: f64, b1: f64| a1.min(b1) - a0.max(b0) > 0.01;
    for (i, a) in boxes.iter().enumerate() {
        for b in &boxes[i + 1..] {
            if colours[&a.id] != colours[&b.id] {
                continue;
            }
            let side = ((a.x + a.w - b.x).abs() < 0.005 || (b.x + b.w - a.x).abs() < 0.005)
                && overlap(a.y, a.y + a.h, b.y, b.y + b.h);
            let stacked = ((a.y + a.h - b.y).abs() < 0.005 || (b.y + b.h - a.y).abs() < 0.005)
                && overlap(a.x, a.x + a.w, b.x, b.x + b.w);
            if side || stacked {
                out.insert(a.id);
                out.insert(b.id);
            }
        }
    }
    out
}

/// The frame and its instance ids (front faces only, box id + 1) in `look`.
pub fn render_aisle(
    shelf: &Shelf,
    boxes: &[BoxSpec],
    cam: &Camera,
    look: &Look,
) -> Result<(RgbImage, Vec<u16>), CaptureError> {
    let (w, h) = (cam.width, cam.height);
    let mut img = RgbImage::from_pixel(w, h, Rgb([38, 40, 46]));
    let mut ids = vec![0u16; (w * h) as usize];
    let mut quads = bay_quads(shelf);
    if look.rack {
        quads.extend(rack_quads(shelf));
    }
    let colours = box_colours(look, boxes);
    let (faces, fronts) = box_quads(boxes, &[], cam, &|id| colours[&id]);
    quads.extend(faces);
    draw_all(&mut img, &mut ids, None, cam, quads, fronts);
    draw_patches(&mut img, &ids, cam, boxes, &patches(look, boxes));
    finish(&mut img, look)?;
    Ok((img, ids))
}

/// Labels and prints, drawn over the pixels of their box's front face only.
fn draw_patches(img: &mut RgbImage, ids: &[u16], cam: &Camera, boxes: &[BoxSpec], ps: &[Patch]) {
    let w = cam.width;
    for p in ps {
        let Some(b) = boxes.iter().find(|b| b.id == p.id) else {
            continue;
        };
        let corner = |a: f64, t: f64| cam.project([b.x + a * b.w, b.y + (1.0 - t) * b.h, 0.0]);
        let (Some(p0), Some(p1)) = (corner(p.a.0, p.b.0), corner(p.a.1, p.b.1)) else {
            continue;
        };
        let (u0, u1) = (
            p0.0.min(p1.0).max(0.0) as u32,
            p0.0.max(p1.0).max(0.0) as u32,
        );
        let (v0, v1) = (
            p0.1.min(p1.1).max(0.0) as u32,
            p0.1.max(p1.1).max(0.0) as u32,
        );
        let want = (p.id + 1).min(u32::from(u16::MAX)) as u16;
        for v in v0..v1.min(cam.height) {
            for u in u0..u1.min(w) {
                if ids[(v * w + u) as usize] == want {
                    // Lit as a front face is (the look's light comes after).
                    let lit = shade([0.0, 0.0, -1.0]);
                    img.put_pixel(u, v, Rgb(p.colour.map(|c| (c * lit) as u8)));
                }
            }
        }
    }
}

/// Light level, gradient, vignetting, blur, noise, JPEG.
fn finish(img: &mut RgbImage, look: &Look) -> Result<(), CaptureError> {
    let (w, h) = (img.width() as f64, img.height() as f64);
    let mut r = Pcg64Mcg::seed_from_u64(look.seed ^ 0x0015e);
    for (u, v, p) in img.enumerate_pixels_mut() {
        let (x, y) = (u as f64 / w - 0.5, v as f64 / h - 0.5);
        let g = look.light * (1.0 + look.gradient[0] * x + look.gradient[1] * y);
        let vig = 1.0 - look.vignetting * (x * x + y * y) * 2.0;
        for c in p.0.iter_mut() {
            // Sum of two uniforms: a noise with the given standard deviation.
            let n = if look.noise > 0.0 {
                look.noise * 2.449 * (r.random::<f64>() + r.random::<f64>() - 1.0)
            } else {
                0.0
            };
            *c = (f64::from(*c) * g * vig + n).clamp(0.0, 255.0) as u8;
        }
    }
    if look.blur_px > 0.0 {
        *img = image::imageops::blur(img, look.blur_px);
    }
    if let Some(quality) = look.jpeg_quality {
        let err = |e: image::ImageError| CaptureError::Jpeg {
            quality,
            error: e.to_string(),
        };
        let mut buf = Vec::new();
        let enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut buf, quality);
        img.write_with_encoder(enc).map_err(err)?;
        *img = image::load_from_memory(&buf).map_err(err)?.to_rgb8();
    }
    Ok(())
}

/// Wall `k` of a dataset: the Table-1 generator's and the skyline generator's in turn.
pub fn wall(seed: u64, k: u64) -> Scene {
    if k.is_multiple_of(2) {
        generate_scene(seed, k / 2, &[1, 2, 3, 4], &PhysicsConfig::default())
    } else {
        generate_skyline(seed, k / 2)
    }
}

/// Frame `k` of `seed` as drawn: the wall, the camera, the look, the image and the ids.
pub struct AisleFrame {
    pub scene: Scene,
    pub camera: Camera,
    pub look: Look,
    pub image: RgbImage,
    pub ids: Vec<u16>,
}

/// Draws frame `k` of `seed`.
pub fn aisle_frame(seed: u64, k: u64, width: u32, height: u32) -> Result<AisleFrame, CaptureError> {
    let scene = wall(seed, k);
    let camera = aisle_camera(&scene.shelf, width, height, mix_seed(seed ^ 0x00ca_3e4a, k));
    let look = Look::draw(mix_seed(seed ^ 0x100c, k));
    let (image, ids) = render_aisle(&scene.shelf, &scene.boxes, &camera, &look)?;
    Ok(AisleFrame {
        scene,
        camera,
        look,
        image,
        ids,
    })
}
