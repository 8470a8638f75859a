//! The capture stage: frames of the rack.
//!
//! - [`SimRack`] — a simulated rack: a ground-truth rapier world holding a wall (separate from
//!   anything the decision side sees), viewed by a perspective [`Camera`] facing the shelf from
//!   the aisle, a little above its middle, so front, top and side faces show; Lambert lighting,
//!   a cardboard texture per box, and a slight camera-pose variation per frame. Next to the
//!   picture it renders the simulator's instance ids (which box each pixel shows, front faces
//!   only): the input of the `sim-truth` segmenter, a test oracle. A simulated robot acts on
//!   the same world ([`SimRack::remove`]).
//! - [`read_dir_frames`] — frames from a folder of PNG images.
//!
//! Frames from a recording are read by the pipeline (it owns MCAP). [`stage::Capture`] is the
//! capture node of the dataflow graph. [`aisle`] draws frames with the variety of a real aisle
//! (the segmenter's training and test frames).

pub mod aisle;
pub mod depth;
pub mod stage;

pub use depth::{DepthSensor, depth_reading};

use std::path::{Path, PathBuf};

use image::{Rgb, RgbImage};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use stackpick_schemas::msg::BoxTilt;
use stackpick_schemas::{BoxSpec, Scene, Shelf};
use stackpick_twin::generate::mix_seed;
use stackpick_twin::physics::{BoxPose, motion};
use stackpick_twin::{PhysicsConfig, Twin};

/// A pinhole camera looking into the rack (+z), image rows downwards.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    pub width: u32,
    pub height: u32,
    /// Focal length in pixels.
    pub f_px: f64,
    /// Centre of projection in shelf coordinates (m); z < 0 is the aisle.
    pub pos: [f64; 3],
    /// Turn about the vertical axis and tilt about the horizontal one (radians).
    pub yaw: f64,
    pub pitch: f64,
}

impl Camera {
    /// The nominal camera for a shelf: 2.6 m in front of it, centred, 0.15 m above its middle,
    /// with a focal length that fits the shelf's front plus 0.2 m on each side and 0.2 m above
    /// and below (a 3 m × 2.4 m bay at 1280 × 720: 267 px per metre, 3.7 mm per pixel, as a
    /// camera at rack distance sees).
    pub fn facing(shelf_w: f64, shelf_h: f64, width: u32, height: u32) -> Self {
        let dist = 2.6;
        let f_px = (width as f64 * dist / (shelf_w + 0.4))
            .min(height as f64 * dist / (shelf_h + 0.3 + 0.4));
        Self {
            width,
            height,
            f_px,
            pos: [shelf_w / 2.0, shelf_h / 2.0 + 0.15, -dist],
            yaw: 0.0,
            pitch: 0.0,
        }
    }

    fn rot(&self, v: [f64; 3]) -> [f64; 3] {
        // World → camera axes (x right, y down, z forward): yaw about y, then pitch about x.
        let (cy, sy) = (self.yaw.cos(), self.yaw.sin());
        let (cp, sp) = (self.pitch.cos(), self.pitch.sin());
        let x = cy * v[0] - sy * v[2];
        let z = sy * v[0] + cy * v[2];
        let y = cp * v[1] - sp * z;
        let z = sp * v[1] + cp * z;
        [x, -y, z]
    }

    fn rot_inv(&self, c: [f64; 3]) -> [f64; 3] {
        let (cy, sy) = (self.yaw.cos(), self.yaw.sin());
        let (cp, sp) = (self.pitch.cos(), self.pitch.sin());
        let (x, y, z) = (c[0], -c[1], c[2]);
        let y2 = cp * y + sp * z;
        let z2 = -sp * y + cp * z;
        [cy * x + sy * z2, y2, -sy * x + cy * z2]
    }

    /// Pixel of a point in shelf coordinates, or None behind the camera.
    pub fn project(&self, p: [f64; 3]) -> Option<(f64, f64)> {
        let c = self.rot([p[0] - self.pos[0], p[1] - self.pos[1], p[2] - self.pos[2]]);
        (c[2] > 1e-6).then(|| {
            (
                self.width as f64 / 2.0 + self.f_px * c[0] / c[2],
                self.height as f64 / 2.0 + self.f_px * c[1] / c[2],
            )
        })
    }

    /// Pixel box `[u0, v0, u1, v1]` of a face on the shelf front plane (its top-left and
    /// bottom-right corners projected), or None when either is behind the camera.
    pub fn px_box(&self, face: &stackpick_schemas::FaceRect) -> Option<[f64; 4]> {
        let (u0, v0) = self.project([face.x, face.y + face.h, 0.0])?;
        let (u1, v1) = self.project([face.x + face.w, face.y, 0.0])?;
        Some([u0.min(u1), v0.min(v1), u0.max(u1), v0.max(v1)])
    }

    /// Pixel box `[u0, v0, u1, v1]` of a box behind `face` reaching `depth_m` into the shelf:
    /// its front face and what the camera sees of its top and sides (the eight corners
    /// projected), or None when a corner is behind the camera. At depth 0, [`Camera::px_box`].
    pub fn px_box_to_depth(
        &self,
        face: &stackpick_schemas::FaceRect,
        depth_m: f64,
    ) -> Option<[f64; 4]> {
        let mut b = [
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ];
        for x in [face.x, face.x + face.w] {
            for y in [face.y, face.y + face.h] {
                for z in [0.0, depth_m] {
                    let (u, v) = self.project([x, y, z])?;
                    b = [b[0].min(u), b[1].min(v), b[2].max(u), b[3].max(v)];
                }
            }
        }
        Some(b)
    }

    /// Where the ray through pixel (u, v) meets the shelf front plane z = 0 (shelf x, y).
    pub fn unproject_front(&self, u: f64, v: f64) -> Option<(f64, f64)> {
        let d = self.rot_inv([
            (u - self.width as f64 / 2.0) / self.f_px,
            (v - self.height as f64 / 2.0) / self.f_px,
            1.0,
        ]);
        if d[2] <= 1e-9 {
            return None;
        }
        let t = -self.pos[2] / d[2];
        Some((self.pos[0] + t * d[0], self.pos[1] + t * d[1]))
    }
}

/// One picture of the rack, with what the simulator knows of it.
#[derive(Debug, Clone)]
pub struct Frame {
    pub seq: u64,
    pub image: RgbImage,
    /// Box id + 1 shown by each pixel's front face (0: none), row-major; simulated frames only.
    pub instance_ids: Option<Vec<u16>>,
    /// An RGB-D camera's depth image: millimetres along the camera's axis per pixel,
    /// row-major, 0 where the sensor has no reading ([`depth_reading`]); None: an RGB camera.
    pub depth_mm: Option<Vec<u16>>,
    pub camera: Camera,
}

/// Errors of the capture stage.
#[derive(Debug, thiserror::Error)]
pub enum CaptureError {
    #[error("{path}: {source}")]
    Image {
        path: PathBuf,
        source: image::ImageError,
    },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("a frame through JPEG at quality {quality}: {error}")]
    Jpeg { quality: u8, error: String },
    #[error("{path}: frame is {got_w}×{got_h}, the camera is {want_w}×{want_h}")]
    WrongSize {
        path: PathBuf,
        got_w: u32,
        got_h: u32,
        want_w: u32,
        want_h: u32,
    },
}

/// Settings of the simulated camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraConfig {
    pub width: u32,
    pub height: u32,
    /// Largest random offset of the camera position per frame (m).
    pub jitter_m: f64,
    /// Largest random turn / tilt per frame (radians).
    pub jitter_rad: f64,
    /// Sensor noise (standard deviation, 0–255 units), drawn afresh for each frame (0: none).
    pub noise: f64,
    /// Auto exposure: each frame's brightness scaled by its own gain, drawn from
    /// `[1 − exposure, 1 + exposure]` (0: every frame as rendered).
    pub exposure: f64,
    /// An RGB-D camera: a depth image beside each frame, read by this sensor (None: an RGB
    /// camera, the default).
    pub depth: Option<DepthSensor>,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            width: 1280,
            height: 720,
            jitter_m: 0.01,
            jitter_rad: 0.004,
            noise: 0.0,
            exposure: 0.0,
            depth: None,
        }
    }
}

/// What a removal did in the ground-truth world.
#[derive(Debug, Clone, PartialEq)]
pub struct RemovalOutcome {
    pub removed: u32,
    /// Boxes that moved beyond the label thresholds (a collapse), those that left the shelf
    /// with them included.
    pub moved: Vec<u32>,
    /// Boxes that left the shelf during the step (dragged out past the front plane, or fallen
    /// below its floor): gone from the rack.
    pub fallen: Vec<u32>,
    pub max_displacement_m: f64,
}

/// How the simulated rack's boxes differ from what the twin (and the scene) assume.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Variation {
    /// As the scene says: uniform density, the centre of mass at the centre, one friction.
    None,
    /// What warehouses have, drawn per wall from the rack's seed and never shown to the stages:
    /// density 40–400 kg/m³ (log-uniform: light and heavy boxes of one size), the centre of
    /// mass up to ±15 % of each side off the centre, friction 0.35–0.7 per box.
    Warehouse,
}

/// The hidden truth of `scene`'s boxes under `variation` (empty for `None`), from `seed`.
pub fn draw_truth(
    scene: &Scene,
    variation: Variation,
    seed: u64,
) -> std::collections::HashMap<u32, stackpick_twin::BoxTruth> {
    if variation == Variation::None {
        return Default::default();
    }
    scene
        .boxes
        .iter()
        .map(|b| {
            let mut r = Pcg64Mcg::seed_from_u64(mix_seed(seed ^ 0x7a0e, u64::from(b.id)));
            let density = (r.random_range(40f64.ln()..400f64.ln())).exp();
            let off = |r: &mut Pcg64Mcg, side: f64| side * r.random_range(-0.15..=0.15);
            let com_offset_m = [off(&mut r, b.w), off(&mut r, b.h), off(&mut r, b.d)];
            let truth = stackpick_twin::BoxTruth {
                mass_kg: density * b.w * b.h * b.d,
                com_offset_m,
                friction: r.random_range(0.35..=0.7),
            };
            (b.id, truth)
        })
        .collect()
}

/// A change made to the rack by a person, between orders.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Disturbance {
    /// Box `id` shoved by `(dx, dy)` metres on the front plane and `dz` in depth (positive:
    /// into the shelf).
    Shift { id: u32, dx: f64, dy: f64, dz: f64 },
    /// Box `id` taken away.
    Remove { id: u32 },
    /// A box put down where its spec says.
    Add(BoxSpec),
}

/// Most draws of a hidden truth tried before a wall that stands with it is found.
pub const TRUTH_TRIES: u64 = 16;

/// A hidden truth under which `scene`'s wall stands (a wall standing in a warehouse stands
/// with its real masses): draws from `seed` until one settles with no box beyond the label
/// thresholds over `settle_s + simulate_s`, at most [`TRUTH_TRIES`]; returns it and whether it
/// stands (the last draw when none does).
pub fn draw_standing_truth(
    scene: &Scene,
    variation: Variation,
    seed: u64,
    physics: &PhysicsConfig,
) -> (
    std::collections::HashMap<u32, stackpick_twin::BoxTruth>,
    bool,
) {
    let mut last = Default::default();
    for attempt in 0..TRUTH_TRIES {
        let truth = draw_truth(scene, variation, mix_seed(seed, attempt));
        if truth.is_empty() {
            return (truth, true);
        }
        let mut twin = Twin::with_truth(scene, physics, &truth);
        let spawn = twin.poses();
        twin.simulate(physics.settle_s + physics.simulate_s);
        let still = twin.motions_since(&spawn).iter().all(|m| {
            m.displacement_m <= physics.displacement_threshold_m
                && m.rotation_deg <= physics.rotation_threshold_deg
        });
        if still {
            return (truth, true);
        }
        last = truth;
    }
    (last, false)
}

/// How the simulated rack is built and how its robot takes boxes out.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RackSettings {
    pub variation: Variation,
    /// Speed (m/s) the robot pulls a box towards the aisle; 0: the box vanishes at once (the
    /// label protocol's removal).
    pub pull_m_s: f64,
}

impl Default for RackSettings {
    /// The label protocol's world: no variation, boxes vanish.
    fn default() -> Self {
        Self {
            variation: Variation::None,
            pull_m_s: 0.0,
        }
    }
}

/// The simulated rack: ground-truth physics and a camera.
pub struct SimRack {
    scene: Scene,
    twin: Twin,
    spawn: Vec<(u32, BoxPose)>,
    physics: PhysicsConfig,
    camera: CameraConfig,
    seed: u64,
    frames: u64,
    settings: RackSettings,
}

impl SimRack {
    /// A rack holding `scene`'s wall (its targets are ignored), settled; boxes as the scene
    /// says, removed by vanishing.
    pub fn new(scene: &Scene, camera: CameraConfig, seed: u64) -> Self {
        Self::with_settings(scene, camera, seed, RackSettings::default())
    }

    /// As [`SimRack::new`], its boxes' hidden truth drawn from `seed` under `settings`, one
    /// under which the wall stands ([`draw_standing_truth`]).
    pub fn with_settings(
        scene: &Scene,
        camera: CameraConfig,
        seed: u64,
        settings: RackSettings,
    ) -> Self {
        let physics = PhysicsConfig::execution();
        let (truth, _) = draw_standing_truth(scene, settings.variation, seed, &physics);
        Self::with_truth(scene, camera, seed, settings, &truth)
    }

    /// As [`SimRack::with_settings`], with a hidden truth given box by box (hand-built racks:
    /// a heavy box under a light one); `settings.variation` is only used for boxes added later.
    pub fn with_truth(
        scene: &Scene,
        camera: CameraConfig,
        seed: u64,
        settings: RackSettings,
        truth: &std::collections::HashMap<u32, stackpick_twin::BoxTruth>,
    ) -> Self {
        let physics = PhysicsConfig::execution();
        let mut twin = Twin::with_truth(scene, &physics, truth);
        let spawn = twin.poses();
        twin.simulate(physics.settle_s);
        Self {
            scene: scene.clone(),
            twin,
            spawn,
            physics,
            camera,
            seed,
            frames: 0,
            settings,
        }
    }

    /// How the rack was built.
    pub fn settings(&self) -> RackSettings {
        self.settings
    }

    /// What a person does to the rack while the robot is away: shoves a box, takes one, puts
    /// one down (drawn with its own hidden truth under the rack's variation); then the rack
    /// settles. Errors name the box.
    pub fn disturb(&mut self, d: &Disturbance) -> Result<(), String> {
        match d {
            Disturbance::Shift { id, dx, dy, dz } => {
                if !self.twin.shift(*id, *dx, *dy, *dz) {
                    return Err(format!("box {id} is not on the shelf"));
                }
            }
            Disturbance::Remove { id } => {
                if !self.twin.box_ids().contains(id) {
                    return Err(format!("box {id} is not on the shelf"));
                }
                self.twin.remove(&[*id]);
            }
            Disturbance::Add(b) => {
                if self.scene.boxes.iter().any(|x| x.id == b.id) {
                    return Err(format!("box id {} is taken", b.id));
                }
                let mut one = self.scene.clone();
                one.boxes = vec![*b];
                let truth = draw_truth(&one, self.settings.variation, self.seed);
                self.twin.add_box(b, truth.get(&b.id));
                self.scene.boxes.push(*b);
                if let Some(p) = self.twin.poses().into_iter().find(|(i, _)| *i == b.id) {
                    self.spawn.push(p);
                }
            }
        }
        self.twin.simulate(self.physics.settle_s);
        Ok(())
    }

    /// The ground truth (tests and the bench only; the decision side never sees it).
    pub fn truth(&self) -> &Scene {
        &self.scene
    }

    /// Box ids still on the shelf.
    pub fn box_ids(&self) -> Vec<u32> {
        self.twin.box_ids()
    }

    /// Boxes where the physics world has them now (moved by their centre's displacement).
    pub fn current_boxes(&self) -> Vec<BoxSpec> {
        self.box_states()
            .into_iter()
            .filter_map(|st| {
                let b = self.scene.boxes.iter().find(|b| b.id == st.id)?;
                Some(BoxSpec {
                    x: st.x,
                    y: st.y,
                    ..*b
                })
            })
            .collect()
    }

    /// Every box on the shelf now: where it was placed, moved by its centre's displacement,
    /// and its turn about the depth axis.
    pub fn box_states(&self) -> Vec<stackpick_schemas::events::BoxState> {
        let spawn: std::collections::HashMap<u32, BoxPose> = self.spawn.iter().copied().collect();
        self.twin
            .poses()
            .into_iter()
            .filter_map(|(id, now)| {
                let b = self.scene.boxes.iter().find(|b| b.id == id)?;
                let s = spawn.get(&id)?;
                Some(stackpick_schemas::events::BoxState {
                    id,
                    x: b.x + now.centre[0] - s.centre[0],
                    y: b.y + now.centre[1] - s.centre[1],
                    w: b.w,
                    h: b.h,
                    d: b.d,
                    angle_deg: turn_about_z_deg(s.rotation, now.rotation),
                })
            })
            .collect()
    }

    /// The robot pulls box `id` out; the world runs `simulate_s` and reports what moved.
    pub fn remove(&mut self, id: u32) -> Option<RemovalOutcome> {
        if !self.twin.box_ids().contains(&id) {
            return None;
        }
        let before = self.twin.poses();
        if self.settings.pull_m_s > 0.0 {
            let p = stackpick_twin::Pull::picking(self.settings.pull_m_s);
            self.twin.pull(id, p.speed_m_s, p.clear_m, p.lift_m);
        } else {
            self.twin.remove(&[id]);
        }
        self.twin.simulate(self.physics.simulate_s);
        // Off the shelf: more than half in front of the front plane, or below its floor.
        let fallen: Vec<u32> = self
            .twin
            .poses()
            .into_iter()
            .filter(|(_, p)| p.centre[2] < 0.0 || p.centre[1] < 0.0)
            .map(|(id, _)| id)
            .collect();
        let now = self.twin.poses();
        self.twin.remove(&fallen);
        let mut moved = Vec::new();
        let mut max_d: f64 = 0.0;
        for (bid, p) in &now {
            if let Some((_, b)) = before.iter().find(|(i, _)| i == bid) {
                let m = motion(*bid, b, p);
                max_d = max_d.max(m.displacement_m);
                if m.displacement_m > self.physics.displacement_threshold_m
                    || m.rotation_deg > self.physics.rotation_threshold_deg
                {
                    moved.push(*bid);
                }
            }
        }
        Some(RemovalOutcome {
            removed: id,
            moved,
            fallen,
            max_displacement_m: max_d,
        })
    }

    /// The camera of frame `seq`.
    pub fn camera_for(&self, seq: u64) -> Camera {
        camera_for(&self.scene.shelf, &self.camera, self.seed, seq)
    }

    /// How every box on the shelf stands beyond its upright place ([`SimRack::current_boxes`]):
    /// its depth and turn from where it was placed, for the camera to draw it as it stands.
    pub fn tilts(&self) -> Vec<BoxTilt> {
        let spawn: std::collections::HashMap<u32, BoxPose> = self.spawn.iter().copied().collect();
        self.twin
            .poses()
            .into_iter()
            .filter_map(|(id, now)| {
                let s = spawn.get(&id)?;
                Some(BoxTilt {
                    id,
                    dz: now.centre[2] - s.centre[2],
                    rotation: rotation_between(s.rotation, now.rotation),
                })
            })
            .collect()
    }

    /// The camera settings.
    pub fn camera_config(&self) -> CameraConfig {
        self.camera
    }

    /// Seed of the camera jitter and textures.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Takes a picture.
    pub fn capture(&mut self) -> Frame {
        let seq = self.frames;
        self.frames += 1;
        let camera = self.camera_for(seq);
        let boxes = self.current_boxes();
        let (mut image, ids, depth) = render_posed_depth(
            &self.scene.shelf,
            &boxes,
            &self.tilts(),
            &camera,
            self.seed,
            self.camera.depth.is_some(),
        );
        sensor_response(&mut image, &self.camera, self.seed, seq);
        Frame {
            seq,
            image,
            instance_ids: Some(ids),
            depth_mm: depth_image(depth.as_deref(), &self.camera, self.seed, seq),
            camera,
        }
    }
}

/// The turn from rotation `a` to rotation `b` about the z axis (degrees, counter-clockwise seen
/// from the aisle), of unit quaternions `[x, y, z, w]`.
fn turn_about_z_deg(a: [f64; 4], b: [f64; 4]) -> f64 {
    // The z turn of r = b · a⁻¹ is 2·atan2(r_z, r_w) (exact for a turn about z alone).
    let [_, _, rz, rw] = rotation_between(a, b);
    let mut deg = 2.0 * rz.atan2(rw).to_degrees();
    if deg > 180.0 {
        deg -= 360.0;
    } else if deg < -180.0 {
        deg += 360.0;
    }
    deg
}

/// The rotation `r = b · a⁻¹` that takes orientation `a` to orientation `b` (unit quaternions
/// `[x, y, z, w]`).
fn rotation_between(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    let [ax, ay, az, aw] = [-a[0], -a[1], -a[2], a[3]];
    let [bx, by, bz, bw] = b;
    [
        bw * ax + bx * aw + by * az - bz * ay,
        bw * ay - bx * az + by * aw + bz * ax,
        bw * az + bx * ay - by * ax + bz * aw,
        bw * aw - bx * ax - by * ay - bz * az,
    ]
}

/// The camera of frame `seq`: the nominal pose for the shelf plus a seeded jitter.
pub fn camera_for(shelf: &Shelf, cfg: &CameraConfig, seed: u64, seq: u64) -> Camera {
    let mut c = Camera::facing(shelf.width, shelf.height, cfg.width, cfg.height);
    let mut rng = Pcg64Mcg::seed_from_u64(mix_seed(seed, seq));
    let j = cfg.jitter_m;
    let r = cfg.jitter_rad;
    if j > 0.0 {
        for p in &mut c.pos {
            *p += rng.random_range(-j..=j);
        }
    }
    if r > 0.0 {
        c.yaw = rng.random_range(-r..=r);
        c.pitch = rng.random_range(-r..=r);
    }
    c
}

fn hash(a: u64, b: u64) -> f64 {
    (mix_seed(a, b) >> 11) as f64 / (1u64 << 53) as f64
}

/// Base colour of a box: kraft, white or printed cartons.
fn box_colour(seed: u64, id: u32) -> [f64; 3] {
    palette_colour(
        &[
            [176.0, 134.0, 88.0],
            [196.0, 158.0, 108.0],
            [150.0, 112.0, 72.0],
            [222.0, 220.0, 212.0],
            [120.0, 140.0, 160.0],
            [170.0, 60.0, 50.0],
        ],
        seed,
        id,
    )
}

/// One colour of `palette` for box `id`, chosen and lightened ±10 % from `seed`.
fn palette_colour(palette: &[[f64; 3]], seed: u64, id: u32) -> [f64; 3] {
    let k = (hash(seed, id as u64) * palette.len() as f64) as usize % palette.len();
    let v = 0.9 + 0.2 * hash(seed ^ 7, id as u64);
    palette[k].map(|c| c * v)
}

struct Quad {
    corners: [[f64; 3]; 4],
    normal: [f64; 3],
    colour: [f64; 3],
    /// Box id for the instance buffer (front faces only).
    id: Option<u32>,
    /// Tape across the face (fraction of its width), for front and top faces of boxes.
    tape: bool,
    depth: f64,
}

/// What the sensor makes of a rendered frame: its auto exposure's gain ([`exposure_gain`]),
/// then its noise ([`sensor_noise`]), both drawn from `seed` and the frame's number `seq`.
pub fn sensor_response(img: &mut RgbImage, cam: &CameraConfig, seed: u64, seq: u64) {
    exposure_gain(img, cam.exposure, seed, seq);
    sensor_noise(img, cam.noise, seed, seq);
}

/// Scales every channel of `img` by one gain drawn uniformly from `[1 − e, 1 + e]` for the
/// frame `seq` of `seed` (rounded, clipped to 0–255) — what a camera's auto exposure does
/// between two frames of a scene that did not change. Nothing for `e` 0.
pub fn exposure_gain(img: &mut RgbImage, e: f64, seed: u64, seq: u64) {
    if e <= 0.0 {
        return;
    }
    let mut r = Pcg64Mcg::seed_from_u64(mix_seed(seed ^ 0xe4_905e, seq));
    let g = 1.0 + e * (2.0 * r.random::<f64>() - 1.0);
    for c in img.pixels_mut().flat_map(|p| p.0.iter_mut()) {
        *c = (f64::from(*c) * g).round().clamp(0.0, 255.0) as u8;
    }
}

/// Pixels between two points of an [`exposure_grid`]: 8, a 160 × 90 grid of a 1280 × 720 frame
/// (14 400 pixels, 43 kB).
pub const EXPOSURE_GRID_STEP: u32 = 8;

/// `img`'s pixels on a grid of [`EXPOSURE_GRID_STEP`] (from half a step in, row by row): what
/// a later frame of the same pose is brought to the exposure of.
pub fn exposure_grid(img: &RgbImage) -> stackpick_schemas::msg::ExposureGrid {
    let step = EXPOSURE_GRID_STEP;
    let mut rgb = Vec::new();
    for y in (step / 2..img.height()).step_by(step as usize) {
        for x in (step / 2..img.width()).step_by(step as usize) {
            rgb.extend_from_slice(&img.get_pixel(x, y).0);
        }
    }
    stackpick_schemas::msg::ExposureGrid {
        step,
        width: img.width(),
        height: img.height(),
        rgb,
    }
}

/// Adds sensor noise of standard deviation `sigma` (0–255 units; a sum of two uniforms, as
/// the aisle frames' noise) to every channel of `img`, drawn from `seed` and the frame's
/// number `seq` (each frame its own). Nothing for `sigma` 0.
pub fn sensor_noise(img: &mut RgbImage, sigma: f64, seed: u64, seq: u64) {
    if sigma <= 0.0 {
        return;
    }
    let mut r = Pcg64Mcg::seed_from_u64(mix_seed(seed ^ 0x5e_2503, seq));
    for c in img.pixels_mut().flat_map(|p| p.0.iter_mut()) {
        let n = sigma * 2.449 * (r.random::<f64>() + r.random::<f64>() - 1.0);
        *c = (f64::from(*c) + n).round().clamp(0.0, 255.0) as u8;
    }
}

/// Renders the picture and the instance ids: shelf (back wall, floor, uprights), then every
/// box's visible top and side faces far to near, then the front faces (which never overlap).
pub fn render(shelf: &Shelf, boxes: &[BoxSpec], cam: &Camera, seed: u64) -> (RgbImage, Vec<u16>) {
    render_posed(shelf, boxes, &[], cam, seed)
}

/// [`render`], the boxes in `tilts` drawn turned and out of the front plane as they stand
/// (a rack's boxes after a pull: a box turned on a corner shows every edge tilted, one dragged
/// towards the aisle stands in front of its neighbours).
pub fn render_posed(
    shelf: &Shelf,
    boxes: &[BoxSpec],
    tilts: &[BoxTilt],
    cam: &Camera,
    seed: u64,
) -> (RgbImage, Vec<u16>) {
    let (img, ids, _) = render_posed_depth(shelf, boxes, tilts, cam, seed, false);
    (img, ids)
}

/// [`render_posed`], with (`depth`) the exact depth of what each pixel shows: metres along
/// the camera's axis to the face the picture shows there (row-major; 0: nothing, outside the
/// bay).
pub fn render_posed_depth(
    shelf: &Shelf,
    boxes: &[BoxSpec],
    tilts: &[BoxTilt],
    cam: &Camera,
    seed: u64,
    depth: bool,
) -> (RgbImage, Vec<u16>, Option<Vec<f32>>) {
    let (w, h) = (cam.width, cam.height);
    let mut img = RgbImage::from_pixel(w, h, Rgb([38, 40, 46]));
    let mut ids = vec![0u16; (w * h) as usize];
    let mut z = depth.then(|| vec![0f32; (w * h) as usize]);
    let mut quads = bay_quads(shelf);
    let (faces, fronts) = box_quads(boxes, tilts, cam, &|id| box_colour(seed, id));
    quads.extend(faces);
    draw_all(&mut img, &mut ids, z.as_deref_mut(), cam, quads, fronts);
    (img, ids, z)
}

/// The depth sensor's reading of `truth` for frame `seq` (None without a depth sensor or
/// without a depth rendered).
pub fn depth_image(
    truth: Option<&[f32]>,
    cam: &CameraConfig,
    seed: u64,
    seq: u64,
) -> Option<Vec<u16>> {
    let (t, s) = (truth?, cam.depth?);
    Some(depth_reading(t, cam.width, cam.height, &s, seed, seq))
}

/// Draws `quads` far to near (the faces that can overlap), then the front faces; with
/// `depth`, each pixel's depth of the face drawn there last.
fn draw_all(
    img: &mut RgbImage,
    ids: &mut [u16],
    mut depth: Option<&mut [f32]>,
    cam: &Camera,
    mut quads: Vec<Quad>,
    fronts: Vec<Quad>,
) {
    quads.sort_by(|a, b| b.depth.total_cmp(&a.depth));
    // Front faces far to near too: all on the shelf plane (depth 0) but those of boxes that
    // came out of it (the sort is stable: upright ones keep their order).
    let mut fronts = fronts;
    fronts.sort_by(|a, b| b.depth.total_cmp(&a.depth));
    quads.extend(fronts);
    for q in &quads {
        draw_quad(img, ids, depth.as_deref_mut(), cam, q);
    }
}

/// Lambert shade of a face with normal `n` under the one light (up, left, towards the aisle),
/// over an ambient 0.35.
fn shade(n: [f64; 3]) -> f64 {
    let l: [f64; 3] = [-0.35, 0.8, -0.5];
    let len = (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]).sqrt();
    let l = l.map(|v| v / len);
    let lambert = (n[0] * l[0] + n[1] * l[1] + n[2] * l[2]).max(0.0);
    0.35 + 0.65 * lambert
}

/// The bay: back wall, floor, uprights.
fn bay_quads(shelf: &Shelf) -> Vec<Quad> {
    let mut quads: Vec<Quad> = Vec::new();
    let s = *shelf;
    let grey = [110.0, 112.0, 118.0];
    // Back wall, floor and ceiling of the bay, uprights.
    quads.push(Quad {
        corners: [
            [0.0, 0.0, s.depth],
            [s.width, 0.0, s.depth],
            [s.width, s.height, s.depth],
            [0.0, s.height, s.depth],
        ],
        normal: [0.0, 0.0, -1.0],
        colour: [70.0, 72.0, 80.0],
        id: None,
        tape: false,
        depth: 1e3,
    });
    quads.push(Quad {
        corners: [
            [-0.1, 0.0, 0.0],
            [s.width + 0.1, 0.0, 0.0],
            [s.width + 0.1, 0.0, s.depth],
            [-0.1, 0.0, s.depth],
        ],
        normal: [0.0, 1.0, 0.0],
        colour: grey,
        id: None,
        tape: false,
        depth: 999.0,
    });
    if s.side_walls {
        for x in [0.0, s.width] {
            quads.push(Quad {
                corners: [
                    [x, 0.0, 0.0],
                    [x, 0.0, s.depth],
                    [x, s.height, s.depth],
                    [x, s.height, 0.0],
                ],
                normal: [if x == 0.0 { 1.0 } else { -1.0 }, 0.0, 0.0],
                colour: [60.0, 90.0, 150.0],
                id: None,
                tape: false,
                depth: 998.0,
            });
        }
    }
    quads
}

/// The boxes' top and side faces the camera sees, and their front faces; the boxes in
/// `tilts` posed as they stand ([`posed_quads`]).
fn box_quads(
    boxes: &[BoxSpec],
    tilts: &[BoxTilt],
    cam: &Camera,
    colour: &dyn Fn(u32) -> [f64; 3],
) -> (Vec<Quad>, Vec<Quad>) {
    let mut quads = Vec::new();
    let mut fronts = Vec::new();
    for b in boxes {
        let c = colour(b.id);
        if let Some(t) = tilts.iter().find(|t| t.id == b.id) {
            let (sides, front) = posed_quads(b, t, cam, c);
            quads.extend(sides);
            fronts.push(front);
            continue;
        }
        let (x0, x1, y0, y1, d) = (b.x, b.x + b.w, b.y, b.y + b.h, b.d);
        if cam.pos[1] > y1 {
            quads.push(Quad {
                corners: [[x0, y1, 0.0], [x1, y1, 0.0], [x1, y1, d], [x0, y1, d]],
                normal: [0.0, 1.0, 0.0],
                colour: c,
                id: None,
                tape: true,
                depth: d / 2.0 + (cam.pos[1] - y1) * 0.01,
            });
        }
        let side = if cam.pos[0] < x0 {
            Some(x0)
        } else if cam.pos[0] > x1 {
            Some(x1)
        } else {
            None
        };
        if let Some(x) = side {
            quads.push(Quad {
                corners: [[x, y0, 0.0], [x, y0, d], [x, y1, d], [x, y1, 0.0]],
                normal: [if x == x0 { -1.0 } else { 1.0 }, 0.0, 0.0],
                colour: c,
                id: None,
                tape: false,
                depth: d / 2.0 + (cam.pos[0] - x).abs() * 0.01,
            });
        }
        fronts.push(Quad {
            corners: [[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]],
            normal: [0.0, 0.0, -1.0],
            colour: c,
            id: Some(b.id),
            tape: true,
            depth: 0.0,
        });
    }
    (quads, fronts)
}

/// Rotates `v` by the unit quaternion `q` (`[x, y, z, w]`).
fn rotate(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let [x, y, z, w] = q;
    // v' = v + 2w (u × v) + 2 u × (u × v), u = (x, y, z).
    let t = [
        2.0 * (y * v[2] - z * v[1]),
        2.0 * (z * v[0] - x * v[2]),
        2.0 * (x * v[1] - y * v[0]),
    ];
    [
        v[0] + w * t[0] + (y * t[2] - z * t[1]),
        v[1] + w * t[1] + (z * t[0] - x * t[2]),
        v[2] + w * t[2] + (x * t[1] - y * t[0]),
    ]
}

/// The faces of box `b` posed by `t`: its upright corners turned about its centre by
/// `t.rotation` and moved `t.dz` in depth; the top and the side faces whose outside faces the
/// camera (as for an upright box: a top seen from above, a side from beside), and the front
/// (drawn in front of its neighbours' when it came out of the shelf plane).
fn posed_quads(b: &BoxSpec, t: &BoxTilt, cam: &Camera, colour: [f64; 3]) -> (Vec<Quad>, Quad) {
    let centre = [b.x + b.w / 2.0, b.y + b.h / 2.0, b.d / 2.0];
    let at = |p: [f64; 3]| {
        let r = rotate(
            t.rotation,
            [p[0] - centre[0], p[1] - centre[1], p[2] - centre[2]],
        );
        [r[0] + centre[0], r[1] + centre[1], r[2] + centre[2] + t.dz]
    };
    let (x0, x1, y0, y1, d) = (b.x, b.x + b.w, b.y, b.y + b.h, b.d);
    let quad = |corners: [[f64; 3]; 4], normal: [f64; 3], tape: bool, id: Option<u32>| {
        // Drawn in the order of the upright box's faces (`box_quads`), which a turn of a few
        // degrees does not change: two faces at nearly the same depth must not swap places
        // between two frames because one of them moved a fraction of a millimetre.
        let upright_mid = corners.iter().fold([0.0; 3], |m, c| {
            [m[0] + c[0] / 4.0, m[1] + c[1] / 4.0, m[2] + c[2] / 4.0]
        });
        let order = if normal[1] > 0.0 {
            d / 2.0 + (cam.pos[1] - y1) * 0.01
        } else if normal[0] != 0.0 {
            d / 2.0 + (cam.pos[0] - upright_mid[0]).abs() * 0.01
        } else {
            0.0
        };
        let corners = corners.map(at);
        let mid = corners.iter().fold([0.0; 3], |m, c| {
            [m[0] + c[0] / 4.0, m[1] + c[1] / 4.0, m[2] + c[2] / 4.0]
        });
        let normal = rotate(t.rotation, normal);
        let towards = [
            cam.pos[0] - mid[0],
            cam.pos[1] - mid[1],
            cam.pos[2] - mid[2],
        ];
        let facing = normal[0] * towards[0] + normal[1] * towards[1] + normal[2] * towards[2];
        let q = Quad {
            corners,
            normal,
            colour,
            id,
            tape,
            // A front by how far it came out (fronts never overlap unless one stands in front
            // of another); the others as upright, never by a depth that creeps.
            depth: if id.is_some() { t.dz } else { order },
        };
        (q, facing > 0.0)
    };
    let mut sides = Vec::new();
    for (corners, normal, tape) in [
        (
            [[x0, y1, 0.0], [x1, y1, 0.0], [x1, y1, d], [x0, y1, d]],
            [0.0, 1.0, 0.0],
            true,
        ),
        (
            [[x0, y0, 0.0], [x0, y0, d], [x0, y1, d], [x0, y1, 0.0]],
            [-1.0, 0.0, 0.0],
            false,
        ),
        (
            [[x1, y0, 0.0], [x1, y0, d], [x1, y1, d], [x1, y1, 0.0]],
            [1.0, 0.0, 0.0],
            false,
        ),
    ] {
        let (q, seen) = quad(corners, normal, tape, None);
        if seen {
            sides.push(q);
        }
    }
    let (front, _) = quad(
        [[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]],
        [0.0, 0.0, -1.0],
        true,
        Some(b.id),
    );
    (sides, front)
}

/// Draws one quad (and, for a front face, its box's instance id; with `depth`, the depth of
/// its plane along each pixel's ray).
fn draw_quad(
    img: &mut RgbImage,
    ids: &mut [u16],
    depth: Option<&mut [f32]>,
    cam: &Camera,
    q: &Quad,
) {
    let (w, h) = (cam.width, cam.height);
    let Some(px): Option<Vec<(f64, f64)>> = q.corners.iter().map(|c| cam.project(*c)).collect()
    else {
        return;
    };
    let shade = shade(q.normal);
    let (umin, umax) = px
        .iter()
        .fold((f64::MAX, f64::MIN), |a, p| (a.0.min(p.0), a.1.max(p.0)));
    let (vmin, vmax) = px
        .iter()
        .fold((f64::MAX, f64::MIN), |a, p| (a.0.min(p.1), a.1.max(p.1)));
    let u0 = umin.floor().max(0.0) as u32;
    let u1 = (umax.ceil().min(w as f64)).max(0.0) as u32;
    let v0 = vmin.floor().max(0.0) as u32;
    let v1 = (vmax.ceil().min(h as f64)).max(0.0) as u32;
    let id = q.id.map(|i| (i + 1).min(u16::MAX as u32) as u16);
    // The plane n·p = n·c0: along the ray o + t·r(u, v), whose camera-axis component is 1, it
    // is met at t = n·(c0 − o) / n·r, and t is the depth; n·r = rot(n)·[(u − w/2)/f, (v −
    // h/2)/f, 1] (the rotation keeps dot products).
    let c0 = q.corners[0];
    let reach = q.normal[0] * (c0[0] - cam.pos[0])
        + q.normal[1] * (c0[1] - cam.pos[1])
        + q.normal[2] * (c0[2] - cam.pos[2]);
    let nc = cam.rot(q.normal);
    let mut depth = depth;
    for v in v0..v1 {
        for u in u0..u1 {
            let (pu, pv) = (u as f64 + 0.5, v as f64 + 0.5);
            let Some((a, b)) = quad_coords(&px, pu, pv) else {
                continue;
            };
            let mut col = q.colour;
            // Cardboard fibre: faint stripes along the face.
            let fibre = 1.0 + 0.04 * ((b * 90.0).sin() * (a * 7.0).cos());
            if q.tape && (a - 0.5).abs() < 0.06 {
                col = [200.0, 180.0, 140.0];
            }
            let rgb = col.map(|c| (c * shade * fibre).clamp(0.0, 255.0) as u8);
            img.put_pixel(u, v, Rgb(rgb));
            let k = (v * w + u) as usize;
            ids[k] = id.unwrap_or(0);
            if let Some(d) = depth.as_deref_mut() {
                let along = nc[0] * (pu - w as f64 / 2.0) / cam.f_px
                    + nc[1] * (pv - h as f64 / 2.0) / cam.f_px
                    + nc[2];
                d[k] = if along.abs() > 1e-12 {
                    (reach / along).max(0.0) as f32
                } else {
                    0.0
                };
            }
        }
    }
}

/// Coordinates (a along edge 0→1, b along edge 0→3) of a pixel inside a convex quad, or None.
fn quad_coords(p: &[(f64, f64)], u: f64, v: f64) -> Option<(f64, f64)> {
    // Inside test: same side of all four edges.
    let mut sign = 0.0;
    for i in 0..4 {
        let (ax, ay) = p[i];
        let (bx, by) = p[(i + 1) % 4];
        let cross = (bx - ax) * (v - ay) - (by - ay) * (u - ax);
        if cross.abs() < 1e-12 {
            continue;
        }
        if sign == 0.0 {
            sign = cross.signum();
        } else if cross.signum() != sign {
            return None;
        }
    }
    // Approximate bilinear coordinates from the parallelogram of edges 0→1 and 0→3.
    let (ox, oy) = p[0];
    let (ex, ey) = (p[1].0 - ox, p[1].1 - oy);
    let (fx, fy) = (p[3].0 - ox, p[3].1 - oy);
    let det = ex * fy - ey * fx;
    if det.abs() < 1e-12 {
        return None;
    }
    let (dx, dy) = (u - ox, v - oy);
    Some(((dx * fy - dy * fx) / det, (ex * dy - ey * dx) / det))
}

/// Frames from a folder: every `.png` in name order, each checked against the camera size.
pub fn read_dir_frames(dir: &Path, camera: Camera) -> Result<Vec<Frame>, CaptureError> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|source| CaptureError::Io {
            path: dir.to_path_buf(),
            source,
        })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "png"))
        .collect();
    paths.sort();
    paths
        .into_iter()
        .enumerate()
        .map(|(i, path)| {
            let image = image::open(&path)
                .map_err(|source| CaptureError::Image {
                    path: path.clone(),
                    source,
                })?
                .to_rgb8();
            if image.width() != camera.width || image.height() != camera.height {
                return Err(CaptureError::WrongSize {
                    path,
                    got_w: image.width(),
                    got_h: image.height(),
                    want_w: camera.width,
                    want_h: camera.height,
                });
            }
            Ok(Frame {
                seq: i as u64,
                image,
                instance_ids: None,
                depth_mm: None,
                camera,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn one_box() -> (Shelf, BoxSpec, Camera) {
        let shelf = Shelf {
            width: 2.6,
            height: 2.2,
            depth: 0.6,
            side_walls: true,
        };
        let b = BoxSpec {
            id: 4,
            x: 1.0,
            y: 0.9,
            w: 0.5,
            h: 0.2,
            d: 0.4,
            mass: None,
        };
        (
            shelf,
            b,
            Camera::facing(shelf.width, shelf.height, 1280, 720),
        )
    }

    /// Pixels of box `id`'s front face in an instance buffer.
    fn pixels_of(ids: &[u16], id: u32) -> Vec<(u32, u32)> {
        ids.iter()
            .enumerate()
            .filter(|(_, v)| u32::from(**v) == id + 1)
            .map(|(k, _)| ((k % 1280) as u32, (k / 1280) as u32))
            .collect()
    }

    /// A box drawn posed with no turn and no depth is drawn as upright: the same front face,
    /// pixel for pixel but for rounding on its outline.
    #[test]
    fn an_untilted_pose_draws_the_upright_box() {
        let (shelf, b, cam) = one_box();
        let (_, up) = render(&shelf, &[b], &cam, 3);
        let still = BoxTilt {
            id: b.id,
            dz: 0.0,
            rotation: [0.0, 0.0, 0.0, 1.0],
        };
        let (_, posed) = render_posed(&shelf, &[b], &[still], &cam, 3);
        let differ = up.iter().zip(&posed).filter(|(a, b)| a != b).count();
        assert!(!pixels_of(&up, b.id).is_empty());
        assert!(differ <= 2, "{differ} pixels differ");
    }

    /// A box turned by θ about the depth axis shows its front face turned by θ: the lowest
    /// pixel of its outline under the corner that went down, and the outline's height grown
    /// by w·sin θ (geometry of the turned rectangle through the camera).
    #[test]
    fn a_turned_box_is_drawn_turned() {
        let (shelf, b, cam) = one_box();
        let deg: f64 = 4.0;
        let half = (deg.to_radians() / 2.0).sin_cos();
        let turned = BoxTilt {
            id: b.id,
            dz: 0.0,
            rotation: [0.0, 0.0, half.0, half.1],
        };
        let (_, ids) = render_posed(&shelf, &[b], &[turned], &cam, 3);
        let px = pixels_of(&ids, b.id);
        let (vmin, vmax) = px
            .iter()
            .fold((u32::MAX, 0), |m, p| (m.0.min(p.1), m.1.max(p.1)));
        // The face's height on the image, upright and turned (counter-clockwise seen from
        // the aisle: the right end up, the left end down).
        let (_, v_top) = cam.project([b.x + b.w / 2.0, b.y + b.h, 0.0]).unwrap();
        let (_, v_bottom) = cam.project([b.x + b.w / 2.0, b.y, 0.0]).unwrap();
        let upright = v_bottom - v_top;
        let (s, c) = deg.to_radians().sin_cos();
        let expect = upright * c + (b.w * s) * (upright / b.h);
        let seen = f64::from(vmax - vmin + 1);
        assert!(
            (seen - expect).abs() <= 2.0,
            "seen {seen} px, expected {expect:.1}"
        );
        // The lowest pixels lie at the left end.
        let low: Vec<u32> = px.iter().filter(|p| p.1 == vmax).map(|p| p.0).collect();
        let (u_left, _) = cam.project([b.x, b.y, 0.0]).unwrap();
        let (u_right, _) = cam.project([b.x + b.w, b.y, 0.0]).unwrap();
        let mid = (u_left + u_right) / 2.0;
        assert!(low.iter().all(|u| f64::from(*u) < mid), "{low:?}");
    }

    /// A box dragged towards the aisle stands in front of its neighbour's front face.
    /// The depth drawn at a pixel is the camera-axis distance to the face the picture shows
    /// there, as the projection places it: a box's front on the shelf plane (where the ray
    /// through the pixel meets z = 0, `unproject_front`), the same box 2 cm out towards the
    /// aisle 2 cm nearer, the back wall behind it where no box is — with the camera turned.
    #[test]
    fn the_depth_drawn_is_the_distance_along_the_camera_axis() {
        let (shelf, b, cam) = one_box();
        let cam = Camera {
            yaw: 0.012,
            pitch: -0.009,
            ..cam
        };
        let axis =
            |p: [f64; 3]| cam.rot([p[0] - cam.pos[0], p[1] - cam.pos[1], p[2] - cam.pos[2]])[2];
        let (_, ids, z) = render_posed_depth(&shelf, &[b], &[], &cam, 3, true);
        let z = z.expect("a depth asked for");
        let on_box = pixels_of(&ids, b.id);
        assert!(on_box.len() > 1000);
        for &(u, v) in on_box.iter().step_by(97) {
            let (x, y) = cam.unproject_front(u as f64 + 0.5, v as f64 + 0.5).unwrap();
            let want = axis([x, y, 0.0]);
            let got = f64::from(z[(v * cam.width + u) as usize]);
            assert!((got - want).abs() < 1e-5, "({u}, {v}): {got} vs {want}");
        }
        let out = [BoxTilt {
            id: b.id,
            dz: -0.02,
            rotation: [0.0, 0.0, 0.0, 1.0],
        }];
        let (_, _, z_out) = render_posed_depth(&shelf, &[b], &out, &cam, 3, true);
        let z_out = z_out.unwrap();
        // The middle of the front: 2 cm nearer along a ray whose axis part is ~1.
        let (mu, mv) = cam
            .project([b.x + b.w / 2.0, b.y + b.h / 2.0, 0.0])
            .unwrap();
        let k = (mv as u32 * cam.width + mu as u32) as usize;
        assert!(
            (f64::from(z[k] - z_out[k]) - 0.02).abs() < 2e-4,
            "{} {}",
            z[k],
            z_out[k]
        );
        // Beside the box, low on the back wall: the wall's depth.
        let (wu, wv) = cam.project([0.3, 0.3, shelf.depth]).unwrap();
        let k = (wv as u32 * cam.width + wu as u32) as usize;
        assert_eq!(ids[k], 0);
        let want = axis([0.3, 0.3, shelf.depth]);
        assert!((f64::from(z[k]) - want).abs() < 0.01, "{} vs {want}", z[k]);
        // The picture and the ids are those of `render_posed`.
        let (img, ids2) = render_posed(&shelf, &[b], &[], &cam, 3);
        let (img_d, _, _) = render_posed_depth(&shelf, &[b], &[], &cam, 3, true);
        assert_eq!((img, ids2), (img_d, ids));
    }

    #[test]
    fn a_box_out_of_the_front_plane_hides_what_is_behind_it() {
        let (shelf, b, cam) = one_box();
        // Its neighbour on the right, turned so that its corner reaches over the first box's
        // front: drawn behind it when the first box came 5 cm out.
        let n = BoxSpec {
            id: 5,
            x: b.x + b.w,
            ..b
        };
        let half = (10f64.to_radians() / 2.0).sin_cos();
        let tilts = [
            BoxTilt {
                id: b.id,
                dz: -0.05,
                rotation: [0.0, 0.0, 0.0, 1.0],
            },
            BoxTilt {
                id: n.id,
                dz: 0.0,
                rotation: [0.0, 0.0, half.0, half.1],
            },
        ];
        // The neighbour listed after it, so drawn after it were order by depth not kept.
        let (_, front) = render_posed(&shelf, &[b, n], &tilts, &cam, 3);
        let (_, upright) = render(&shelf, &[b], &cam, 3);
        let shows_neighbour = |ids: &[u16]| {
            pixels_of(&upright, b.id)
                .into_iter()
                .filter(|(u, v)| u32::from(ids[(v * 1280 + u) as usize]) == n.id + 1)
                .count()
        };
        // With the first box on the shelf plane, the turned neighbour's corner lies over it.
        let flat = [
            BoxTilt {
                dz: 0.0,
                ..tilts[0]
            },
            tilts[1],
        ];
        let (_, level) = render_posed(&shelf, &[b, n], &flat, &cam, 3);
        assert!(
            shows_neighbour(&level) > 10,
            "the corner must reach over the box"
        );
        // Come out 5 cm, it hides that corner: none of its pixels shows the neighbour.
        assert_eq!(shows_neighbour(&front), 0);
    }

    #[test]
    fn projection_and_unprojection_agree_on_the_front_plane() {
        let mut c = Camera::facing(2.8, 2.2, 1280, 720);
        c.yaw = 0.004;
        c.pitch = -0.003;
        c.pos[0] += 0.01;
        for p in [[0.1, 0.2], [1.4, 1.1], [2.7, 2.0]] {
            let (u, v) = c.project([p[0], p[1], 0.0]).unwrap();
            let (x, y) = c.unproject_front(u, v).unwrap();
            assert!((x - p[0]).abs() < 1e-9 && (y - p[1]).abs() < 1e-9);
        }
        // 2–5 mm per pixel on the front plane.
        let (u0, _) = c.project([1.0, 1.0, 0.0]).unwrap();
        let (u1, _) = c.project([2.0, 1.0, 0.0]).unwrap();
        assert!((200.0..500.0).contains(&(u1 - u0)), "{}", u1 - u0);
        // The whole shelf is in view.
        for p in [[0.0, 0.0, 0.0], [2.8, 2.2, 0.0], [0.0, 2.2, 0.6]] {
            let (u, v) = c.project(p).unwrap();
            assert!(
                (0.0..1280.0).contains(&u) && (0.0..720.0).contains(&v),
                "{p:?} at {u},{v}"
            );
        }
    }

    /// Auto exposure scales a frame by one gain within 1 ± e (a pixel of 200 reads 200 × g,
    /// every channel alike), the same frame number the same gain, frames their own; 0
    /// leaves the frame as rendered.
    #[test]
    fn each_frame_has_its_own_exposure() {
        let img = RgbImage::from_pixel(8, 8, image::Rgb([200, 100, 50]));
        let gain = |e: f64, seq: u64| {
            let mut m = img.clone();
            exposure_gain(&mut m, e, 7, seq);
            m
        };
        assert_eq!(gain(0.0, 1), img);
        let mut seen = Vec::new();
        for seq in 0..20 {
            let m = gain(0.1, seq);
            assert_eq!(m, gain(0.1, seq));
            assert!(m.pixels().all(|p| p == m.get_pixel(0, 0)));
            let g = f64::from(m.get_pixel(0, 0).0[0]) / 200.0;
            assert!((0.895..=1.105).contains(&g), "gain {g}");
            let [_, gg, gb] = m.get_pixel(0, 0).0;
            assert!(
                (f64::from(gg) - 100.0 * g).abs() <= 1.0 && (f64::from(gb) - 50.0 * g).abs() <= 1.0
            );
            seen.push(m.get_pixel(0, 0).0[0]);
        }
        seen.sort_unstable();
        seen.dedup();
        assert!(seen.len() >= 10, "{seen:?}");
    }
}

#[cfg(test)]
mod dir_tests {
    use super::*;

    #[test]
    fn a_frame_of_the_wrong_size_is_refused_naming_the_file() {
        let tmp = std::env::temp_dir().join(format!("stackpick-frames-{}", std::process::id()));
        std::fs::create_dir_all(&tmp).unwrap();
        let cam = Camera::facing(2.0, 2.0, 64, 48);
        RgbImage::new(64, 48).save(tmp.join("a.png")).unwrap();
        assert_eq!(read_dir_frames(&tmp, cam).unwrap().len(), 1);
        RgbImage::new(32, 48).save(tmp.join("b.png")).unwrap();
        let e = read_dir_frames(&tmp, cam).unwrap_err().to_string();
        assert!(
            e.contains("b.png") && e.contains("32×48") && e.contains("64×48"),
            "{e}"
        );
        std::fs::remove_dir_all(&tmp).ok();
    }
}
