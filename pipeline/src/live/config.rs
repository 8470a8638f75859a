//! `rack.toml`: what `stackpick run` starts.
//!
//! ```toml
//! [rack]            # the simulated rack: generated wall `index` of `seed` …
//! seed = 11
//! index = 0
//! # scene_file = "tests/scenes/handmade.jsonl"   # … or a scene from a file
//! # scene_id = "pyramid-corner"
//! variation = "warehouse"      # hidden mass, centre of mass, friction per box; "none": as the scene says
//! [camera]
//! width = 1280
//! height = 720
//! noise = 0.0                  # the simulated camera's sensor noise (standard deviation, 0–255 units; 0–30)
//! exposure = 0.0               # its auto exposure: each frame's gain within 1 ± exposure (0–0.3)
//! depth = false                # true: an RGB-D camera, a depth image beside each frame (the simulated rack)
//! # depth_rms_at_1m = 0.00145  # its per-pixel RMS error at 1 m (m; grows with the square of the distance)
//! # depth_dropout = 0.02       # its share of pixels without reading
//! # f_px = 1067.0             # source = "dir": a calibrated camera (focal length in px,
//! # pos = [1.3, 1.2, -2.6]    # centre of projection, z < 0; yaw and pitch in radians)
//! [stages]
//! segmenter = "model-4"        # the learned one (default: cells of 4 frame pixels); "model" (the first, cells of 8); "model-fine" (model with its full-resolution pass for small faces); "yolo" (your export); "sim-truth" (test oracle)
//! # segmenter_model = "my.onnx" # the learned model's ONNX (default: the committed one); yolo's export
//! assessor = "ensemble"        # cnn, statics, twin, ensemble
//! members = ["statics", "cnn", "twin"]
//! planner = "min"              # graph-g, paper, min
//! noise_m = 0.005              # error expected on each face edge
//! [robot]           # the simulated robot (optional)
//! timed = false                # true: each motion takes pick_s / set_aside_s ÷ speed
//! pick_s = 10.0
//! set_aside_s = 10.0
//! speed = 1.0
//! pull_m_s = 0.4               # boxes are pulled towards the aisle at this speed (and min sets
//!                              # aside first what a pull would drag); 0: they vanish
//! face_height_check = true     # refuse to pull a face taller than the box the gripper's scanner
//!                              # reads at its centre (a box standing on another seen as one face)
//! [twin]            # the live twin between execute and the rack (optional)
//! check = true                 # false: steps go to the rack unchecked (measuring only)
//! replans = 1                  # fresh plans after a twin alarm before the order goes to a person
//! veto = true                  # refuse a step the twin's world says moves or drops boxes
//! pixel_check = true           # a face whose pixels did not change in a step is not moved, missing or new
//! unexplained = true           # with the pixel check: change where no face explains it is an alarm
//! match_exposure = true        # with the pixel check: the frames' exposure matched before they are compared
//! depth_check = true           # with the pixel check and an RGB-D camera: a face whose front moved in depth is moved
//! combined_check = true        # with the depth check: a slide and a move in depth, each under its gate, together a move
//! plan_exposure = false        # true: the twin's frames brought to the plan's frame's exposure before it segments them
//! [record]
//! path = "out/run.mcap"
//! # rerun = "out/run.rrd"      # also stream to rerun (a file, or rerun+http://…/proxy)
//! [[orders]]
//! id = 1
//! targets = [3]
//! [[orders]]
//! id = 2
//! pixels = [[640, 400]]        # the box seen at this pixel of the frame
//! ```

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use stackpick_execute::Motion;
use stackpick_schemas::Scene;
use stackpick_schemas::events::Order;
use stackpick_twin::{PhysicsConfig, generate_scene, read_scenes};

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    pub rack: RackConfig,
    #[serde(default)]
    pub camera: CameraSection,
    #[serde(default)]
    pub stages: StagesConfig,
    #[serde(default)]
    pub robot: RobotConfig,
    #[serde(default)]
    pub record: RecordConfig,
    #[serde(default)]
    pub twin: TwinConfig,
    #[serde(default)]
    pub orders: Vec<Order>,
    /// What people do to the simulated rack between orders.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub disturb: Vec<DisturbConfig>,
}

/// `[[disturb]]`: after order `after_order` (its id), box `box` is shoved by `shift = [dx, dy]`
/// or `[dx, dy, dz]` (m; dz positive into the shelf), taken away (`remove = true`), or a box is put down (`add = { x, y, w, h, d }`, with id
/// `box`). Exactly one of the three.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DisturbConfig {
    pub after_order: u64,
    #[serde(rename = "box")]
    pub box_id: u32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shift: Option<Vec<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub remove: Option<bool>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub add: Option<AddBox>,
}

/// A box put down by a person: its front face's lower-left corner, size and depth (m).
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AddBox {
    pub x: f64,
    pub y: f64,
    pub w: f64,
    pub h: f64,
    pub d: f64,
}

impl DisturbConfig {
    /// The disturbance, checked; `k` is its place in the file (for the error).
    pub fn disturbance(&self, k: usize) -> Result<stackpick_capture::Disturbance> {
        use stackpick_capture::Disturbance;
        let id = self.box_id;
        match (self.shift.as_deref(), self.remove, self.add) {
            (Some(s @ ([_, _] | [_, _, _])), None, None) if s.iter().all(|v| v.is_finite()) => {
                Ok(Disturbance::Shift {
                    id,
                    dx: s[0],
                    dy: s[1],
                    dz: s.get(2).copied().unwrap_or(0.0),
                })
            }
            (None, Some(true), None) => Ok(Disturbance::Remove { id }),
            (None, None, Some(a))
                if [a.x, a.y].iter().all(|v| v.is_finite() && *v >= 0.0)
                    && [a.w, a.h, a.d].iter().all(|v| v.is_finite() && *v > 0.0) =>
            {
                Ok(Disturbance::Add(stackpick_schemas::BoxSpec {
                    id,
                    x: a.x,
                    y: a.y,
                    w: a.w,
                    h: a.h,
                    d: a.d,
                    mass: None,
                }))
            }
            _ => bail!(
                "[[disturb]] #{} (box {id}): give exactly one of shift = [dx, dy] or [dx, dy, dz], remove = true, \
                 add = {{ x, y, w, h, d }} (finite; sizes above 0)",
                k + 1
            ),
        }
    }
}

/// `[twin]`: the live twin's check of every robot step.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TwinConfig {
    /// Check every step (look, predict, compare); false passes steps to the rack unchecked.
    #[serde(default = "yes")]
    pub check: bool,
    /// Fresh plans an order gets after the twin stopped it, before it goes to a person.
    #[serde(default = "one_replan")]
    pub replans: u32,
    /// Refuse a step the twin's world says moves or drops boxes, before it is carried out.
    #[serde(default = "yes")]
    pub veto: bool,
    /// A face whose pixels did not change between the frames before and after a step is not
    /// moved, missing or new (`stackpick_watch::PIXEL_CHECK`); on by default (off until
    /// session 19).
    #[serde(default = "yes")]
    pub pixel_check: bool,
    /// With the pixel check: pixels that changed where no face explains it are an alarm
    /// (`stackpick_watch::UNEXPLAINED`); on by default.
    #[serde(default = "yes")]
    pub unexplained: bool,
    /// With the pixel check: the frame before a step brought to the exposure of the frame
    /// after it before they are compared (`stackpick_watch::exposure_matched`); on by default.
    #[serde(default = "yes")]
    pub match_exposure: bool,
    /// With the pixel check: a face whose edges turned between the frames before and after
    /// a step by more than `stackpick_watch::TURN_DEG` (two edges the same way, measured on
    /// the image gradients) is moved; on by default (session 27).
    #[serde(default = "yes")]
    pub turn_check: bool,
    /// With the pixel check: a face whose pixels changed is no move, loss or new box when the
    /// frame before, shifted by up to `stackpick_watch::CREEP_M` in all, matches the frame
    /// after on it (`stackpick_watch::creep`: a box that crept by less than a surprise, which
    /// the segmenter found differently); on by default (session 28).
    #[serde(default = "yes")]
    pub creep_check: bool,
    /// With the pixel check and an RGB-D camera (`[camera] depth = true`): a face whose front
    /// moved in depth by more than `stackpick_watch::DEPTH_M` and beyond the readings' noise
    /// is moved (`stackpick_watch::depth`: a box dragged towards the aisle); on by default
    /// (session 29).
    #[serde(default = "yes")]
    pub depth_check: bool,
    /// With the depth check: a face whose slide on the front plane (its edges' shifts) and
    /// change in depth are each under the gates that judge them alone, but together move it
    /// beyond `stackpick_watch::DEPTH_M`, is moved (`stackpick_watch::combined_moves`); on by
    /// default (session 30).
    #[serde(default = "yes")]
    pub combined_check: bool,
    /// What the box the robot took explains is no alarm: the faces gone and the pixels
    /// changed that one rectangle of its recorded size holds (`stackpick_watch::
    /// pulled_box_left_out`, from the size the plant's reply gives); on by default (session
    /// 27).
    #[serde(default = "yes")]
    pub pulled_box: bool,
    /// Each of the twin's frames brought to the exposure of the plan's frame before it is
    /// segmented (`stackpick_watch::at_exposure_of`); off by default (session 20: on
    /// development seed 31 it cut the stale-plan refusals at ±15 % exposure, 10 → 4, and
    /// not at ±5 %, 12 → 14; README "Session 20").
    #[serde(default)]
    pub plan_exposure: bool,
}

impl TwinConfig {
    /// The pixel check these settings ask for (None: off), for a camera with (`depth`) or
    /// without depth images (the depth check only with them).
    pub fn pixel_check(&self, depth: bool) -> Option<stackpick_watch::PixelCheck> {
        pixel_check(
            self.pixel_check,
            self.unexplained,
            self.match_exposure,
            self.turn_check,
            self.creep_check,
            self.depth_check && depth,
            self.combined_check,
        )
    }
}

/// The committed pixel check when `on`, with change no face explains an alarm or not, the
/// frames' exposure matched or not, turned edges a move or not, a creep no move or not, and
/// (with depth images) a move in depth a move or not, and with it a slide and a move in depth
/// that together are one.
pub fn pixel_check(
    on: bool,
    unexplained: bool,
    match_exposure: bool,
    turn_check: bool,
    creep_check: bool,
    depth_check: bool,
    combined_check: bool,
) -> Option<stackpick_watch::PixelCheck> {
    on.then_some(stackpick_watch::PixelCheck {
        unexplained: unexplained.then_some(stackpick_watch::UNEXPLAINED),
        match_exposure,
        turn_deg: turn_check.then_some(stackpick_watch::TURN_DEG),
        creep_m: creep_check.then_some(stackpick_watch::CREEP_M),
        depth_m: depth_check.then_some(stackpick_watch::DEPTH_M),
        combined_sigmas: (depth_check && combined_check)
            .then_some(stackpick_watch::COMBINED_SIGMAS),
        ..stackpick_watch::PIXEL_CHECK
    })
}

fn yes() -> bool {
    true
}
fn one_replan() -> u32 {
    1
}

impl Default for TwinConfig {
    fn default() -> Self {
        Self {
            check: true,
            replans: one_replan(),
            veto: true,
            pixel_check: true,
            unexplained: true,
            match_exposure: true,
            turn_check: true,
            creep_check: true,
            depth_check: true,
            combined_check: true,
            pulled_box: true,
            plan_exposure: false,
        }
    }
}

/// `[robot]`: how long the simulated robot's motions take (`stackpick_execute::Motion`).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    #[serde(default)]
    pub timed: bool,
    #[serde(default = "default_motion_s")]
    pub pick_s: f64,
    #[serde(default = "default_motion_s")]
    pub set_aside_s: f64,
    #[serde(default = "default_speed")]
    pub speed: f64,
    /// Speed (m/s) the simulated robot pulls a box towards the aisle (friction drags what
    /// rests on it); 0: the box vanishes at once, as in the label protocol.
    #[serde(default = "default_pull_m_s")]
    pub pull_m_s: f64,
    /// The face-height check (simulated rack): before a pull the gripper's scanner reads the
    /// box at the commanded face's centre, and a face taller than that box (its size from the
    /// warehouse's records) by more than the segmenter's error allows is refused — it holds a
    /// box standing on another. On by default; the tolerance is derived
    /// (`build::face_height_check`).
    #[serde(default = "default_face_height_check")]
    pub face_height_check: bool,
}

fn default_face_height_check() -> bool {
    true
}

fn default_pull_m_s() -> f64 {
    // 0.4 m/s pulls a 40 cm box out in about a second; the live twin watches what it drags.
    0.4
}

fn default_motion_s() -> f64 {
    10.0
}
fn default_speed() -> f64 {
    1.0
}

impl Default for RobotConfig {
    fn default() -> Self {
        Self {
            timed: false,
            pick_s: default_motion_s(),
            set_aside_s: default_motion_s(),
            speed: default_speed(),
            pull_m_s: default_pull_m_s(),
            face_height_check: default_face_height_check(),
        }
    }
}

impl RobotConfig {
    pub fn motion(&self) -> Motion {
        Motion {
            timed: self.timed,
            pick_s: self.pick_s,
            set_aside_s: self.set_aside_s,
            speed: self.speed,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RackConfig {
    #[serde(default)]
    pub seed: Option<u64>,
    #[serde(default)]
    pub index: u64,
    #[serde(default)]
    pub scene_file: Option<PathBuf>,
    #[serde(default)]
    pub scene_id: Option<String>,
    /// Seed of the camera-pose jitter and textures.
    #[serde(default = "default_camera_seed")]
    pub camera_seed: u64,
    /// Where frames come from: `sim` (the simulated rack, default), `dir` (PNG frames from
    /// the folder `path`, one per order; the shelf from `seed`/`scene_file`) or `recording`
    /// (the frames of the MCAP file `path`). Only `sim` has a robot; the others are dry runs.
    #[serde(default = "default_source")]
    pub source: String,
    #[serde(default)]
    pub path: Option<PathBuf>,
    /// How the simulated rack's boxes differ from what the stages assume: `warehouse` (the
    /// default: hidden mass, centre of mass and friction per box, drawn from `camera_seed`) or
    /// `none` (as the scene says: the golden recordings and the label protocol).
    #[serde(default = "default_variation")]
    pub variation: String,
}

fn default_variation() -> String {
    "warehouse".into()
}

fn default_source() -> String {
    "sim".into()
}

fn default_camera_seed() -> u64 {
    7
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSection {
    pub width: u32,
    pub height: u32,
    #[serde(default = "default_jitter_m")]
    pub jitter_m: f64,
    #[serde(default = "default_jitter_rad")]
    pub jitter_rad: f64,
    /// The simulated camera's sensor noise (standard deviation, 0–255 units), drawn afresh
    /// for each frame (0: none, the default).
    #[serde(default)]
    pub noise: f64,
    /// The simulated camera's auto exposure: each frame's brightness scaled by a gain drawn
    /// from `[1 − exposure, 1 + exposure]` (0: none, the default).
    #[serde(default)]
    pub exposure: f64,
    /// The simulated camera is an RGB-D one: a depth image beside each frame
    /// (`stackpick_capture::depth`; false: an RGB camera, the default) …
    #[serde(default)]
    pub depth: bool,
    /// … whose per-pixel RMS error at 1 m is this (m; default: a RealSense D415's,
    /// `stackpick_capture::DepthSensor`) …
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth_rms_at_1m: Option<f64>,
    /// … and whose share of pixels without reading is this (default 0.02).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth_dropout: Option<f64>,
    /// A calibrated camera for frames from a folder (`[rack] source = "dir"`): focal length
    /// in pixels (square pixels, principal point at the image centre) …
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub f_px: Option<f64>,
    /// … centre of projection in shelf coordinates (z < 0: the aisle) …
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pos: Option<[f64; 3]>,
    /// … and turn and tilt (radians, as `capture::Camera`; 0 when absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub yaw: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pitch: Option<f64>,
}

impl CameraSection {
    /// The simulated depth camera these settings ask for (None: an RGB camera).
    pub fn depth_sensor(&self) -> Option<stackpick_capture::DepthSensor> {
        let d = stackpick_capture::DepthSensor::default();
        self.depth.then(|| stackpick_capture::DepthSensor {
            rms_at_1m: self.depth_rms_at_1m.unwrap_or(d.rms_at_1m),
            dropout: self.depth_dropout.unwrap_or(d.dropout),
            ..d
        })
    }

    /// The calibrated camera, when `f_px` and `pos` are given.
    pub fn calibrated(&self) -> Option<stackpick_capture::Camera> {
        Some(stackpick_capture::Camera {
            width: self.width,
            height: self.height,
            f_px: self.f_px?,
            pos: self.pos?,
            yaw: self.yaw.unwrap_or(0.0),
            pitch: self.pitch.unwrap_or(0.0),
        })
    }

    /// Checks the keys given for frames of `source` (`sim`, `dir`, `recording`).
    pub fn check(&self, source: &str) -> Result<()> {
        let given =
            self.f_px.is_some() || self.pos.is_some() || self.yaw.is_some() || self.pitch.is_some();
        if given && source != "dir" {
            bail!(
                "[camera] f_px / pos / yaw / pitch: a calibrated camera is for frames from a folder \
                 (source = \"dir\"); the simulated rack places its own"
            );
        }
        match (self.f_px, self.pos) {
            (Some(_), None) => bail!("[camera] pos: give it with f_px (the camera's position)"),
            (None, Some(_)) => bail!("[camera] f_px: give it with pos (the focal length)"),
            (None, None) if given => bail!("[camera] f_px, pos: yaw and pitch need them"),
            _ => {}
        }
        if let Some(f) = self.f_px
            && !(f.is_finite() && f > 0.0)
        {
            bail!("[camera] f_px: {f} must be a positive number of pixels");
        }
        if let Some(p) = self.pos
            && !(p.iter().all(|v| v.is_finite()) && p[2] < 0.0)
        {
            bail!("[camera] pos: {p:?} must be finite with z < 0 (in the aisle, facing the shelf)");
        }
        if !(self.noise.is_finite() && (0.0..=MAX_NOISE).contains(&self.noise)) {
            bail!(
                "[camera] noise: {} must be a standard deviation from 0 to {MAX_NOISE} (0–255 units)",
                self.noise
            );
        }
        if !(self.exposure.is_finite() && (0.0..=MAX_EXPOSURE).contains(&self.exposure)) {
            bail!(
                "[camera] exposure: {} must be a share of brightness from 0 to {MAX_EXPOSURE} \
                 (each frame's gain within 1 ± exposure)",
                self.exposure
            );
        }
        if (self.depth_rms_at_1m.is_some() || self.depth_dropout.is_some()) && !self.depth {
            bail!(
                "[camera] depth_rms_at_1m / depth_dropout: settings of a depth camera; set depth = true"
            );
        }
        if self.depth && source != "sim" {
            bail!(
                "[camera] depth: the depth camera is the simulated rack's (source = \"sim\"); \
                 frames from a folder or a recording bring their own"
            );
        }
        if let Some(r) = self.depth_rms_at_1m
            && !(r.is_finite() && r > 0.0 && r <= MAX_DEPTH_RMS_M)
        {
            bail!(
                "[camera] depth_rms_at_1m: {r} must be a positive error in metres up to \
                 {MAX_DEPTH_RMS_M} (a depth camera's RMS error at 1 m)"
            );
        }
        if let Some(d) = self.depth_dropout
            && !(d.is_finite() && (0.0..=0.5).contains(&d))
        {
            bail!("[camera] depth_dropout: {d} must be a share of pixels from 0 to 0.5");
        }
        for (k, v) in [("yaw", self.yaw), ("pitch", self.pitch)] {
            if let Some(v) = v
                && !(v.is_finite() && v.abs() < 0.5)
            {
                bail!("[camera] {k}: {v} rad is not a small turn (|{k}| < 0.5)");
            }
        }
        Ok(())
    }
}

/// Most sensor noise the simulated camera takes (standard deviation, 0–255 units).
pub const MAX_NOISE: f64 = 30.0;

/// Most RMS error at 1 m the simulated depth camera takes (m).
pub const MAX_DEPTH_RMS_M: f64 = 0.02;

/// Most auto-exposure change the simulated camera takes (each frame's gain within 1 ± it).
pub const MAX_EXPOSURE: f64 = 0.3;

fn default_jitter_m() -> f64 {
    0.01
}
fn default_jitter_rad() -> f64 {
    0.004
}

impl Default for CameraSection {
    fn default() -> Self {
        Self {
            width: 1280,
            height: 720,
            jitter_m: default_jitter_m(),
            jitter_rad: default_jitter_rad(),
            noise: 0.0,
            exposure: 0.0,
            depth: false,
            depth_rms_at_1m: None,
            depth_dropout: None,
            f_px: None,
            pos: None,
            yaw: None,
            pitch: None,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StagesConfig {
    /// `model-4` (the default: the learned segmenter), `model`, `model-fine`, `yolo` or
    /// `sim-truth` (the test oracle).
    #[serde(default)]
    pub segmenter: String,
    /// The segmenter's ONNX file: the learned model's (default: the committed one) or `yolo`'s
    /// (needed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub segmenter_model: Option<PathBuf>,
    #[serde(default = "default_assessor")]
    pub assessor: String,
    #[serde(default = "default_members")]
    pub members: Vec<String>,
    #[serde(default = "default_planner")]
    pub planner: String,
    #[serde(default = "default_noise")]
    pub noise_m: f64,
}

fn default_segmenter() -> String {
    "model-4".into()
}
fn default_assessor() -> String {
    "ensemble".into()
}
fn default_members() -> Vec<String> {
    vec!["statics".into(), "cnn".into(), "twin".into()]
}
fn default_planner() -> String {
    "min".into()
}
fn default_noise() -> f64 {
    0.005
}

impl Default for StagesConfig {
    fn default() -> Self {
        Self {
            // Unset: `read` picks it for the frames' source.
            segmenter: String::new(),
            segmenter_model: None,
            assessor: default_assessor(),
            members: default_members(),
            planner: default_planner(),
            noise_m: default_noise(),
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordConfig {
    pub path: PathBuf,
    /// Also stream to rerun: a `.rrd` file or a `rerun+http://…/proxy` viewer address.
    #[serde(default)]
    pub rerun: Option<String>,
}

impl Default for RecordConfig {
    fn default() -> Self {
        Self {
            path: PathBuf::from("out/run.mcap"),
            rerun: None,
        }
    }
}

impl RunConfig {
    /// Wall `index` of generator seed `seed`, default camera and stages, no orders yet.
    pub fn generated(seed: u64, index: u64, record: PathBuf) -> Self {
        Self {
            rack: RackConfig {
                seed: Some(seed),
                index,
                scene_file: None,
                scene_id: None,
                camera_seed: default_camera_seed(),
                source: default_source(),
                path: None,
                variation: default_variation(),
            },
            camera: CameraSection::default(),
            twin: TwinConfig::default(),
            stages: StagesConfig {
                segmenter: default_segmenter(),
                ..StagesConfig::default()
            },
            robot: RobotConfig::default(),
            record: RecordConfig {
                path: record,
                rerun: None,
            },
            orders: vec![],
            disturb: vec![],
        }
    }

    /// The config as TOML (what the supervisor hands its stage processes).
    pub fn to_toml(&self) -> Result<String> {
        toml::to_string(self).context("writing the config as TOML")
    }

    /// Reads and checks a config file; errors name the file, the line and the field.
    pub fn read(path: &Path) -> Result<Self> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let mut c: RunConfig =
            toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        if c.stages.segmenter.is_empty() {
            c.stages.segmenter = default_segmenter();
        }
        c.check()
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        Ok(c)
    }

    /// `[stages] segmenter` against the frames' source: folder frames have no instance ids
    /// (the oracle cannot read them); orders name boxes by id only where the simulated rack's
    /// warehouse system can point at them in the frame.
    fn check_segmenter(&self) -> Result<()> {
        let (seg, source) = (self.stages.segmenter.as_str(), self.rack.source.as_str());
        match (seg, source) {
            ("sim-truth" | "model" | "model-fine" | "model-4" | "yolo", _) => {}
            (other, _) => bail!(
                "[stages] segmenter: {other:?} is not one of model, model-fine, model-4, yolo, sim-truth (the test oracle)"
            ),
        }
        if seg == "yolo" && self.stages.segmenter_model.is_none() {
            bail!(
                "[stages] segmenter_model: segmenter \"yolo\" needs the path of the YOLOv8-seg export"
            );
        }
        if seg == "sim-truth" && self.stages.segmenter_model.is_some() {
            bail!("[stages] segmenter_model: the sim-truth oracle has no model");
        }
        if seg == "sim-truth" && source == "dir" {
            bail!(
                "[stages] segmenter: folder frames carry no instance ids for the sim-truth \
                 oracle; use \"model\" (or \"yolo\")"
            );
        }
        if seg != "sim-truth"
            && source != "sim"
            && let Some(o) = self.orders.iter().find(|o| !o.targets.is_empty())
        {
            bail!(
                "[[orders]] id {}: targets: a segmenter that sees pixels numbers the faces it \
                 finds itself, and frames from a folder or a recording have nobody to point at \
                 box ids, so an order names its box by a pixel of the frame (pixels = [[u, v]])",
                o.id
            );
        }
        Ok(())
    }

    /// The simulated rack's settings (`[rack] variation`, `[robot] pull_m_s`).
    pub fn rack_settings(&self) -> Result<stackpick_capture::RackSettings> {
        let variation = match self.rack.variation.as_str() {
            "none" => stackpick_capture::Variation::None,
            "warehouse" => stackpick_capture::Variation::Warehouse,
            other => bail!("[rack] variation: {other:?} is not one of none, warehouse"),
        };
        Ok(stackpick_capture::RackSettings {
            variation,
            pull_m_s: self.robot.pull_m_s,
        })
    }

    pub fn check(&self) -> Result<()> {
        match self.rack.source.as_str() {
            "sim" | "dir" => {
                if self.rack.seed.is_none() && self.rack.scene_file.is_none() {
                    bail!("[rack]: give `seed` (a generated wall) or `scene_file`");
                }
            }
            "recording" => {}
            other => bail!("[rack] source: {other:?} is not one of sim, dir, recording"),
        }
        if self.rack.source != "sim" && self.rack.path.is_none() {
            bail!(
                "[rack] path: source {:?} needs the folder or file to read",
                self.rack.source
            );
        }
        if self.camera.width < 64 || self.camera.height < 64 || self.camera.width > 8192 {
            bail!(
                "[camera]: {}×{} is not a usable frame size",
                self.camera.width,
                self.camera.height
            );
        }
        self.camera.check(&self.rack.source)?;
        if !(0.0..=0.1).contains(&self.stages.noise_m) {
            bail!(
                "[stages] noise_m: {} is outside [0, 0.1] m",
                self.stages.noise_m
            );
        }
        let r = &self.robot;
        for (field, v) in [("pick_s", r.pick_s), ("set_aside_s", r.set_aside_s)] {
            if !(0.0..=600.0).contains(&v) {
                bail!("[robot] {field}: {v} s is outside [0, 600]");
            }
        }
        if !(r.speed > 0.0 && r.speed <= 1e6) {
            bail!(
                "[robot] speed: {} must be above 0 (1 = the modelled robot)",
                r.speed
            );
        }
        if !(0.0..=5.0).contains(&r.pull_m_s) {
            bail!(
                "[robot] pull_m_s: {} m/s is outside [0, 5] (0: boxes vanish at once)",
                r.pull_m_s
            );
        }
        self.rack_settings()?;
        for (k, d) in self.disturb.iter().enumerate() {
            d.disturbance(k)?;
            if !self.orders.iter().any(|o| o.id == d.after_order) {
                bail!(
                    "[[disturb]] #{} (box {}): after_order = {} is no order's id (it would \
                     never happen)",
                    k + 1,
                    d.box_id,
                    d.after_order
                );
            }
            if self.rack.source != "sim" {
                bail!(
                    "[[disturb]] #{}: frames from a folder or a recording have no rack to disturb",
                    k + 1
                );
            }
        }
        self.check_segmenter()?;
        for (i, o) in self.orders.iter().enumerate() {
            if o.targets.is_empty() && o.pixels.is_empty() {
                bail!(
                    "[[orders]] #{} (id {}): give `targets` or `pixels`",
                    i + 1,
                    o.id
                );
            }
        }
        Ok(())
    }

    /// The box of `scene` whose top is highest (nothing rests on it): an order that needs no
    /// set-aside, used by the demo and the pipeline bench.
    pub fn top_box(scene: &Scene) -> u32 {
        scene
            .boxes
            .iter()
            .max_by(|x, y| (x.y + x.h).total_cmp(&(y.y + y.h)))
            .map(|b| b.id)
            .unwrap_or(0)
    }

    /// The wall the simulated rack holds.
    pub fn scene(&self) -> Result<Scene> {
        if let Some(file) = &self.rack.scene_file {
            let scenes = read_scenes(file)?;
            return match &self.rack.scene_id {
                Some(id) => scenes.into_iter().find(|s| &s.id == id).with_context(|| {
                    format!("[rack] scene_id: no scene {id:?} in {}", file.display())
                }),
                None => scenes
                    .into_iter()
                    .next()
                    .with_context(|| format!("{} holds no scene", file.display())),
            };
        }
        let seed = self.rack.seed.expect("checked");
        Ok(generate_scene(
            seed,
            self.rack.index,
            &[1, 2, 3, 4],
            &PhysicsConfig::default(),
        ))
    }
}
