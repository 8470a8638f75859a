//! The twin on hand-built racks: where it must alarm (a heavy box pulled from under a light one
//! drags it; a box shoved while the robot works), where it must not (clean picks), and the stale
//! plan it must refuse after a disturbance. Answers from the rack's ground truth (what moved)
//! and geometry (where the boxes are), never from the twin's own last output.

use std::collections::HashMap;

use stackpick_capture::{CameraConfig, Disturbance, RackSettings, SimRack, Variation};
use stackpick_execute::Motion;
use stackpick_execute::plant::Plant;
use stackpick_schemas::events::{AckStatus, Body, Order};
use stackpick_schemas::msg::{ExposureGrid, PlantReply, PlantRequest, RobotCommand, StepRequest};
use stackpick_schemas::{FaceRect, Scene, Shelf, StepKind};
use stackpick_segment::Segmenter;
use stackpick_stage::{Ctx, PlantLink, Stage, StageError};
use stackpick_twin::{BoxTruth, Pull};
use stackpick_watch::stage::{Checked, Watch};
use stackpick_watch::{EdgeError, WorldModel};

const SEED: u64 = 5;

/// Box 0 (40 × 30 cm) on the floor with box 1 (40 × 30 cm) on it; box 2 (30 × 25 cm) alone
/// 50 cm to the right; box 3 (30 × 20 cm) alone further right. All 40 cm deep.
fn scene() -> Scene {
    serde_json::from_str(
        r#"{"format":"stackpick.scene/1","id":"hand","shelf":{"width":2.6,"height":2.2,"depth":0.6},
        "boxes":[{"id":0,"x":0.2,"y":0.0,"w":0.4,"h":0.3,"d":0.4},
                 {"id":1,"x":0.2,"y":0.3,"w":0.4,"h":0.3,"d":0.4},
                 {"id":2,"x":1.1,"y":0.0,"w":0.3,"h":0.25,"d":0.4},
                 {"id":3,"x":1.8,"y":0.0,"w":0.3,"h":0.2,"d":0.4}]}"#,
    )
    .unwrap()
}

const PULL_M_S: f64 = 0.4;

fn camera() -> CameraConfig {
    CameraConfig {
        jitter_m: 0.0,
        jitter_rad: 0.0,
        ..CameraConfig::default()
    }
}

/// The rack: box 0 heavy (20 kg), box 1 on it light (0.4 kg) with grippy faces, pulled out
/// at `PULL_M_S`.
fn rack() -> SimRack {
    let truth: HashMap<u32, BoxTruth> = [
        (
            0,
            BoxTruth {
                mass_kg: 20.0,
                com_offset_m: [0.0; 3],
                friction: 0.7,
            },
        ),
        (
            1,
            BoxTruth {
                mass_kg: 0.4,
                com_offset_m: [0.0; 3],
                friction: 0.7,
            },
        ),
    ]
    .into();
    let settings = RackSettings {
        variation: Variation::None,
        pull_m_s: PULL_M_S,
    };
    SimRack::with_truth(&scene(), camera(), SEED, settings, &truth)
}

fn watch() -> Watch {
    let s = scene();
    let world = WorldModel {
        shelf: Shelf { ..s.shelf },
        friction: 0.5,
        noise_m: 0.005,
        pull: Some(Pull::picking(PULL_M_S)),
    };
    // The oracle's measured edge error (README: seg-eval --segmenter sim-truth).
    let edge = EdgeError {
        p50_m: 0.0009,
        max_m: 0.0095,
    };
    Watch::new(camera(), SEED, Segmenter::SimTruth, world, edge, true)
}

/// The committed pixel check with its turn, creep and depth checks, and the combined check
/// at `combined_sigmas` (None: off).
fn depth_pixel_check(combined_sigmas: Option<f64>) -> stackpick_watch::PixelCheck {
    stackpick_watch::PixelCheck {
        turn_deg: Some(stackpick_watch::TURN_DEG),
        creep_m: Some(stackpick_watch::CREEP_M),
        depth_m: Some(stackpick_watch::DEPTH_M),
        combined_sigmas,
        ..stackpick_watch::PIXEL_CHECK
    }
}

/// [`watch`] with a pixel check, its frames from the rack's camera with a depth sensor or none.
fn watch_with(
    pixel_check: stackpick_watch::PixelCheck,
    depth: Option<stackpick_capture::DepthSensor>,
) -> Watch {
    let mut w = watch().with_pixel_check(Some(pixel_check));
    w.capture = stackpick_capture::stage::Capture {
        pictures: stackpick_capture::stage::Pictures::Sim {
            camera: CameraConfig { depth, ..camera() },
            seed: SEED,
            point_targets: false,
        },
    };
    w
}

/// The plant reached directly (as the pipeline's link does over a transport), with what a
/// person does to the rack while a step is under way.
struct Direct<'a> {
    plant: &'a mut Plant,
    during: Option<Disturbance>,
}

impl PlantLink for Direct<'_> {
    fn send(&mut self, r: PlantRequest) -> Result<PlantReply, StageError> {
        let mut ctx = Ctx {
            order: 1,
            attempt: 1,
            robot: None,
            plant: None,
        };
        let mut out = self.plant.process(&mut ctx, &r)?;
        if !r.look
            && let Some(d) = self.during.take()
        {
            let rack = self.plant.rack.as_mut().unwrap();
            rack.disturb(&d).unwrap();
            out.view = self.plant.view();
            out.boxes = self.plant.boxes();
        }
        Ok(out)
    }
}

/// A plant for order 1 with a frame shot; the faces the camera shows in it (the plan's wall).
fn plant_with_plan(rack: SimRack, watch: &mut Watch) -> (Plant, u64, Vec<FaceRect>) {
    let mut plant = Plant::new(Some(rack), Motion::instant());
    plant.begin(1, 1);
    let order = Order {
        id: 1,
        targets: vec![0, 1, 2, 3],
        pixels: vec![],
    };
    let frame = plant.take_frame();
    let shot = plant.shot(&order, frame);
    let mut ctx = Ctx {
        order: 1,
        attempt: 1,
        robot: None,
        plant: None,
    };
    let cap = watch.capture.process(&mut ctx, &shot).unwrap();
    let faces = watch
        .segmenter
        .segment(&cap.frame)
        .unwrap()
        .detections
        .iter()
        .map(|d| d.face)
        .collect();
    (plant, frame, faces)
}

fn step(
    watch: &mut Watch,
    plant: &mut Plant,
    during: Option<Disturbance>,
    frame: u64,
    k: u32,
    (kind, id): (StepKind, u32),
    expected: &[FaceRect],
) -> Checked {
    let mut link = Direct { plant, during };
    let mut ctx = Ctx {
        order: 1,
        attempt: 1,
        robot: None,
        plant: Some(&mut link),
    };
    let req = StepRequest {
        command: RobotCommand {
            frame,
            kind,
            box_id: id,
            face: expected.iter().find(|f| f.id == id).copied(),
        },
        step: k,
        expected: expected.to_vec(),
        exposure: ExposureGrid::default(),
    };
    watch.process(&mut ctx, &req).unwrap()
}

fn alarms(watch: &Watch, c: &Checked) -> Vec<bool> {
    watch
        .events(c)
        .into_iter()
        .filter_map(|b| match b {
            Body::TwinAlarm { before, .. } => Some(before),
            _ => None,
        })
        .collect()
}

/// Clean picks of boxes nothing rests on: a box alone, then the light box off the heavy one
/// (lifted first, so it does not drag what it stands on): no alarm, the prediction is the
/// wall seen after, within the tolerance.
#[test]
fn a_clean_pick_does_not_alarm() {
    let mut w = watch();
    let (mut plant, frame, faces) = plant_with_plan(rack(), &mut w);
    assert_eq!(faces.len(), 4, "the oracle sees the four boxes");
    let c = step(
        &mut w,
        &mut plant,
        None,
        frame,
        0,
        (StepKind::Pick, 2),
        &faces,
    );
    assert_eq!(c.reply.status, AckStatus::Done);
    let k = c.check.as_ref().expect("a step carried out is checked");
    assert!(k.ok(), "{:?}", k.alarm());
    assert!(c.reply.alarm.is_none() && alarms(&w, &c).is_empty());
    assert!(k.compared.max_deviation_m <= k.tolerance.edge_m);
    assert_eq!(k.observed.len(), 3);
    let left: Vec<FaceRect> = faces.iter().filter(|f| f.id != 2).copied().collect();
    let c = step(
        &mut w,
        &mut plant,
        None,
        frame,
        1,
        (StepKind::Pick, 1),
        &left,
    );
    let k = c.check.as_ref().unwrap();
    assert!(k.ok(), "{:?}", k.alarm());
    // The ground truth agrees: nothing moved in either step.
    assert!(c.reply.moved.is_empty());
}

/// The heavy box pulled out from under the light one drags it along. The twin's world sees it
/// coming (box 1 carried off the shelf) and refuses the step before it, nothing pulled; with
/// the veto off the step is carried out, the rack's ground truth says box 1 was dragged, and
/// the twin alarms after the step.
#[test]
fn a_heavy_box_pulled_from_under_a_light_one_alarms() {
    let mut w = watch();
    let (mut plant, frame, faces) = plant_with_plan(rack(), &mut w);
    let c = step(
        &mut w,
        &mut plant,
        None,
        frame,
        0,
        (StepKind::SetAside, 0),
        &faces,
    );
    assert_eq!(c.reply.status, AckStatus::TwinRefused);
    assert!(
        c.refused.as_deref().unwrap().contains("collapses"),
        "{:?}",
        c.refused
    );
    assert_eq!(alarms(&w, &c), vec![true]);
    assert_eq!(
        plant.rack.as_ref().unwrap().box_ids().len(),
        4,
        "nothing pulled"
    );

    let mut w = watch().with_veto(false);
    let (mut plant, frame, faces) = plant_with_plan(rack(), &mut w);
    let c = step(
        &mut w,
        &mut plant,
        None,
        frame,
        0,
        (StepKind::SetAside, 0),
        &faces,
    );
    assert_eq!(c.reply.status, AckStatus::Done);
    assert!(
        c.reply.moved.contains(&1) || !plant.rack.as_ref().unwrap().box_ids().contains(&1),
        "the ground truth: box 1 was dragged ({:?})",
        c.reply.moved
    );
    let k = c.check.as_ref().unwrap();
    assert!(!k.ok());
    assert!(c.reply.alarm.is_some());
    assert_eq!(alarms(&w, &c), vec![false]);
}

/// A person shoves box 3 by 4 cm while the robot picks box 2: the frame after the step shows
/// box 3 4 cm from where the twin expects it, and the twin alarms.
#[test]
fn a_box_shoved_during_a_step_alarms() {
    let mut w = watch();
    let (mut plant, frame, faces) = plant_with_plan(rack(), &mut w);
    let shove = Disturbance::Shift {
        id: 3,
        dx: 0.04,
        dy: 0.0,
        dz: 0.0,
    };
    let c = step(
        &mut w,
        &mut plant,
        Some(shove),
        frame,
        0,
        (StepKind::Pick, 2),
        &faces,
    );
    let k = c.check.as_ref().unwrap();
    assert!(!k.ok());
    assert_eq!(k.compared.moved, vec![3]);
    assert!((k.compared.max_deviation_m - 0.04).abs() < 0.006);
    assert!(c.reply.alarm.as_deref().unwrap().contains("moved [3]"));
}

/// A person pushes box 1 (40 × 30 cm, on box 0) 1.5 cm back into the shelf while the robot
/// picks box 2. The rack's ground truth says box 1 went 1.5 cm deeper (beyond the 1 cm of a
/// surprise) and nothing else moved in depth. Seen from the aisle its front shrinks towards
/// the camera's axis: 0.65–1.1 m off it, its edges move by 0.65–1.1 m × 1.5 cm / 2.6 m = 0.4–
/// 0.6 cm, under the twin's 2 px (0.8 cm). Through the RGB camera (with the pixel check) the
/// twin sees nothing; through an RGB-D camera (a RealSense D415's reading) its depth check
/// finds box 1's front 1.5 cm deeper, and it alarms naming box 1 alone.
#[test]
fn a_box_pushed_into_the_shelf_is_seen_by_the_depth_camera_only() {
    let pixel_check = depth_pixel_check(None);
    let push = Disturbance::Shift {
        id: 1,
        dx: 0.0,
        dy: 0.0,
        dz: 0.015,
    };
    let mut seen = Vec::new();
    for depth in [None, Some(stackpick_capture::DepthSensor::default())] {
        let mut w = watch_with(pixel_check, depth);
        let (mut plant, frame, faces) = plant_with_plan(rack(), &mut w);
        let z_before = plant.depth_offsets().unwrap();
        let c = step(
            &mut w,
            &mut plant,
            Some(push),
            frame,
            0,
            (StepKind::Pick, 2),
            &faces,
        );
        // The rack's truth: box 1 went 1.5 cm deeper (the push; it stays there), nothing else
        // moved in depth.
        let z_after = plant.depth_offsets().unwrap();
        for (id, z) in &z_after {
            let was = z_before.iter().find(|b| b.0 == *id).unwrap().1;
            let want = if *id == 1 { 0.015 } else { 0.0 };
            assert!((z - was - want).abs() < 0.002, "box {id}: {was} → {z}");
        }
        let k = c.check.unwrap();
        let face_1 = faces
            .iter()
            .find(|f| (f.x - 0.2).abs() < 0.01 && (f.y - 0.3).abs() < 0.01)
            .unwrap()
            .id;
        seen.push((k.ok(), k.compared.clone(), face_1));
    }
    let (rgb_ok, rgb, _) = &seen[0];
    assert!(rgb_ok, "{}", rgb.describe());
    let (rgbd_ok, rgbd, face_1) = &seen[1];
    assert!(!rgbd_ok);
    assert_eq!(rgbd.depth_moved.len(), 1, "{}", rgbd.describe());
    let d = &rgbd.depth_moved[0];
    assert_eq!(d.id, *face_1);
    // Within 3 of its standard errors.
    assert!((d.dz_m - 0.015).abs() < 3.0 * d.se_m, "{d:?}");
    assert!(rgbd.moved.is_empty() && rgbd.missing.is_empty() && rgbd.unexplained.is_empty());
}

/// Box 1 shoved during a step 11 mm sideways and 8.5 mm back, 1.39 cm in all: a surprise.
/// Seen through the camera the push draws its face 3–4 mm back towards the camera's axis, so
/// its front looks slid by 7–9 mm, under the segmenter's tolerance and the creep check's
/// 0.9 cm, and its depth reads under 1 cm: every check of one part passes it (the step passes
/// without the combined check). The combined check takes the parallax out of its edges'
/// shifts and catches it, its slide and depth read near the truth. A shove of 5 mm and 5 mm
/// (0.7 cm in all) raises nothing.
#[test]
fn a_box_moved_under_a_centimetre_each_way_but_over_in_all_is_caught() {
    let check = |combined: bool, dx: f64, dz: f64| {
        let combined = combined.then_some(stackpick_watch::COMBINED_SIGMAS);
        let mut w = watch_with(
            depth_pixel_check(combined),
            Some(stackpick_capture::DepthSensor::default()),
        );
        let (mut plant, frame, faces) = plant_with_plan(rack(), &mut w);
        let shove = Disturbance::Shift {
            id: 1,
            dx,
            dy: 0.0,
            dz,
        };
        let c = step(
            &mut w,
            &mut plant,
            Some(shove),
            frame,
            0,
            (StepKind::Pick, 2),
            &faces,
        );
        let face_1 = faces
            .iter()
            .find(|f| (f.x - 0.2).abs() < 0.01 && (f.y - 0.3).abs() < 0.01)
            .unwrap()
            .id;
        let k = c.check.unwrap();
        (k.ok(), k.compared.clone(), face_1)
    };
    let (ok, c, face_1) = check(true, -0.011, 0.0085);
    assert!(!ok);
    assert_eq!(c.depth_moved.len(), 1, "{}", c.describe());
    let d = &c.depth_moved[0];
    assert_eq!(d.id, face_1);
    let across = d
        .across_m
        .unwrap_or_else(|| panic!("a slide with the move in depth: {d:?}"));
    eprintln!("read: {d:?}");
    // The camera draws each edge on the pixel its centre falls in (4 mm here), and each
    // edge's move is shrunk by a quarter pixel (1 mm); the depth within 3 of its errors.
    assert!((across - 0.011).abs() < 0.003, "{d:?}");
    assert!((d.dz_m - 0.0085).abs() < 3.0 * d.se_m, "{d:?}");
    assert!(
        c.moved.is_empty() && c.missing.is_empty(),
        "{}",
        c.describe()
    );
    let (ok, c, _) = check(false, -0.011, 0.0085);
    assert!(ok, "each part alone passes: {}", c.describe());
    let (ok, c, _) = check(true, -0.005, 0.005);
    assert!(ok, "0.7 cm in all: {}", c.describe());
}

/// A plan made on the wall before a person shoved box 3 by 5 cm is refused before its first
/// step (nothing is pulled); a plan made on the wall as it is now is carried out.
#[test]
fn a_stale_plan_after_a_disturbance_is_refused() {
    let mut w = watch();
    let (mut plant, frame, faces) = plant_with_plan(rack(), &mut w);
    let rack = plant.rack.as_mut().unwrap();
    rack.disturb(&Disturbance::Shift {
        id: 3,
        dx: 0.05,
        dy: 0.0,
        dz: 0.0,
    })
    .unwrap();
    let c = step(
        &mut w,
        &mut plant,
        None,
        frame,
        0,
        (StepKind::Pick, 2),
        &faces,
    );
    assert_eq!(c.reply.status, AckStatus::TwinRefused);
    assert!(c.check.is_none());
    assert_eq!(alarms(&w, &c), vec![true]);
    assert_eq!(
        plant.rack.as_ref().unwrap().box_ids().len(),
        4,
        "nothing pulled"
    );
    // The fresh plan: a new frame of the wall as it is now (a new attempt).
    let (mut plant2, frame2, faces2) = {
        let mut p = plant;
        p.begin(1, 1);
        let order = Order {
            id: 1,
            targets: vec![2],
            pixels: vec![],
        };
        let f = p.take_frame();
        let shot = p.shot(&order, f);
        let mut ctx = Ctx {
            order: 1,
            attempt: 1,
            robot: None,
            plant: None,
        };
        let cap = w.capture.process(&mut ctx, &shot).unwrap();
        let faces: Vec<FaceRect> = w
            .segmenter
            .segment(&cap.frame)
            .unwrap()
            .detections
            .iter()
            .map(|d| d.face)
            .collect();
        (p, f, faces)
    };
    let box3 = faces2.iter().find(|f| f.id == 3).unwrap();
    assert!(
        (box3.x - 1.85).abs() < 0.01,
        "box 3 seen where it was shoved"
    );
    let mut fresh = watch();
    let c = step(
        &mut fresh,
        &mut plant2,
        None,
        frame2,
        0,
        (StepKind::Pick, 2),
        &faces2,
    );
    assert_eq!(c.reply.status, AckStatus::Done);
    assert!(c.check.as_ref().unwrap().ok());
}
