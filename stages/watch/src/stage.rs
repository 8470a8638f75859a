//! The twin node: between execute and the plant. For each step it is asked to carry out it
//! looks at the wall (or keeps what it saw after the last step of the same attempt), refuses
//! the step if that wall is not the one the plan was made on, predicts the wall after the step,
//! has the plant carry it out, looks again, and compares. Its reply to execute carries the
//! alarm that stops the order before its next step.

use std::time::Instant;

use stackpick_capture::CameraConfig;
use stackpick_capture::stage::{Capture, Captured, Pictures};
use stackpick_schemas::events::{AckStatus, Body, Order, StageId};
use stackpick_schemas::msg::{ExposureGrid, PlantRequest, RobotReply, Shot, StepRequest, View};
use stackpick_schemas::{FaceRect, StepKind};
use stackpick_segment::Segmenter;
use stackpick_stage::{Ctx, PlantLink, Stage, StageError};

use crate::{
    Compared, EdgeError, PixelCheck, Prediction, Tolerance, WorldModel, check_step, compare,
    predict,
};

/// The twin's check of one step.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Check {
    pub step: u32,
    pub kind: StepKind,
    pub box_id: u32,
    /// The commanded face.
    pub at: Option<FaceRect>,
    pub prediction: Prediction,
    pub compared: Compared,
    pub tolerance: Tolerance,
    pub frame_before: u64,
    pub frame_after: u64,
    /// The plan's frame, whose camera pose the twin's frames are taken from.
    pub camera_frame: u64,
    pub pull_m_s: f64,
    pub observed: Vec<FaceRect>,
    pub check_ms: f64,
    /// The pixel check the comparison was made with.
    pub pixel_check: Option<PixelCheck>,
    /// The twin's frames were brought to the exposure of the plan's frame before it
    /// segmented them ([`crate::at_exposure_of`]).
    pub plan_exposure: bool,
    /// The front face (w, h) of the box the robot took, from the records of the box its
    /// scanner read ([`crate::pulled_box_left_out`]; None: not known).
    pub pulled_size: Option<[f64; 2]>,
}

impl Check {
    /// Nothing the twin did not expect, and no collapse it expected.
    ///
    /// A motion its world makes under the clear thresholds (`prediction.moved` less `clear`)
    /// is not an alarm on its own: the twin expects the wall as seen there (its world of a wall
    /// rebuilt from faces gets such motions wrong), so whether the box moved is the camera's
    /// to say, and a box seen off its place is already in `compared`. (Until session 17 it
    /// was an alarm: on development seed 31 it raised one false alarm and caught nothing the
    /// comparison missed.)
    pub fn ok(&self) -> bool {
        self.compared.clean()
            && self.prediction.clear.is_empty()
            && self.prediction.fallen.is_empty()
    }

    /// Why the twin stops the order (None when the check passed).
    pub fn alarm(&self) -> Option<String> {
        if self.ok() {
            return None;
        }
        let mut why = Vec::new();
        if !self.compared.clean() {
            why.push(format!(
                "seen against predicted: {}",
                self.compared.describe()
            ));
        }
        if !self.prediction.clear.is_empty() {
            why.push(format!(
                "its world collapsed {:?} (dropped {:?})",
                self.prediction.clear, self.prediction.fallen
            ));
        }
        let moved: Vec<u32> = self
            .prediction
            .moved
            .iter()
            .copied()
            .filter(|b| !self.prediction.clear.contains(b))
            .collect();
        if !moved.is_empty() {
            why.push(format!(
                "its world moved {moved:?} beyond the tolerance ({:.1} cm) or turned them more \
                 than 2°, under the clear thresholds",
                self.tolerance.edge_m * 100.0
            ));
        }
        Some(why.join("; "))
    }
}

/// What the twin hands back to execute for one step.
#[derive(Debug, Clone)]
pub struct Checked {
    pub reply: RobotReply,
    pub step: u32,
    /// The check of a step carried out (None: not checked — a dry run, a refused command, or
    /// checking switched off).
    pub check: Option<Check>,
    /// Why the twin refused the step before it.
    pub refused: Option<String>,
    /// The first look of an order differs from the mirror of the last.
    pub rack_changed: Option<Compared>,
    /// The frames the twin took (recorded by the supervisor).
    pub frames: Vec<Captured>,
}

/// The wall the twin holds: what it saw last, for which attempt of which order.
#[derive(Debug, Clone)]
struct Mirror {
    key: (u64, u32),
    faces: Vec<FaceRect>,
    frame: u64,
    tol: Tolerance,
    /// The frame's pixels as the twin saw them (at the plan's exposure, with
    /// `plan_exposure`), with `pixel_check`.
    image: Option<image::RgbImage>,
    /// The frame's depth image (an RGB-D camera's), with `pixel_check`.
    depth: Option<Vec<u16>>,
}

/// A frame the twin took (recorded as taken) and, when it was brought to the plan's
/// exposure, the frame it segmented.
struct Seen {
    cap: Captured,
    matched: Option<image::RgbImage>,
}

impl Seen {
    /// The pixels the twin saw.
    fn image(&self) -> &image::RgbImage {
        self.matched.as_ref().unwrap_or(&self.cap.frame.image)
    }
}

/// The twin stage.
pub struct Watch {
    /// The camera, drawn as the capture node draws it.
    pub capture: Capture,
    /// The segmenter, the segment node's.
    pub segmenter: Segmenter,
    pub world: WorldModel,
    /// The segmenter's measured edge error, for the tolerance rule.
    pub edge: EdgeError,
    /// False: steps are passed to the plant unchecked (for measuring what the check is worth).
    pub check: bool,
    /// Refuse a step the twin's world says moves or drops boxes, before it is carried out.
    pub veto: bool,
    /// A face whose pixels did not change between the frames before and after a step (the
    /// same pose) is not moved, missing or new ([`crate::unchanged_pixels_left_out`]); None:
    /// off.
    pub pixel_check: Option<PixelCheck>,
    /// Bring each frame to the exposure of the plan's frame before segmenting it
    /// ([`crate::at_exposure_of`], from the plan's [`ExposureGrid`]).
    pub plan_exposure: bool,
    /// Leave out what the box the robot took explains, by the size its records give
    /// ([`crate::pulled_box_left_out`]; the reply's `pulled_size`).
    pub pulled_box: bool,
    mirror: Option<Mirror>,
}

impl Watch {
    pub fn new(
        camera: CameraConfig,
        seed: u64,
        segmenter: Segmenter,
        world: WorldModel,
        edge: EdgeError,
        check: bool,
    ) -> Self {
        Self {
            capture: Capture {
                pictures: Pictures::Sim {
                    camera,
                    seed,
                    point_targets: false,
                },
            },
            segmenter,
            world,
            edge,
            check,
            veto: true,
            pixel_check: None,
            plan_exposure: false,
            pulled_box: true,
            mirror: None,
        }
    }

    /// As built, leaving out (`true`) or not what the box the robot took explains by its
    /// recorded size.
    pub fn with_pulled_box(mut self, on: bool) -> Self {
        self.pulled_box = on;
        self
    }

    /// As built, with a face whose pixels did not change left out of the check's differences.
    pub fn with_pixel_check(mut self, p: Option<PixelCheck>) -> Self {
        self.pixel_check = p;
        self
    }

    /// As built, bringing (`true`) or not its frames to the plan's frame's exposure before
    /// segmenting them.
    pub fn with_plan_exposure(mut self, on: bool) -> Self {
        self.plan_exposure = on;
        self
    }

    /// As built, refusing (`true`) or carrying out (`false`) a step its world says moves or
    /// drops boxes (the check after it stands either way).
    pub fn with_veto(mut self, veto: bool) -> Self {
        self.veto = veto;
        self
    }

    /// The pixel check and the frames it reads for a step of attempt `key` whose frame after
    /// is `after` (None: the check is off, or the twin holds no frame before the step).
    fn step_pixels<'a>(
        &'a self,
        key: (u64, u32),
        after: &'a Seen,
    ) -> Option<(PixelCheck, crate::StepFrames<'a>)> {
        let before = self
            .mirror
            .as_ref()
            .filter(|m| m.key == key)
            .and_then(|m| m.image.as_ref())?;
        let depth_before = self.mirror.as_ref().and_then(|m| m.depth.as_deref());
        let frames = crate::StepFrames {
            cam: &after.cap.frame.camera,
            before,
            after: after.image(),
            depth: depth_before.zip(after.cap.frame.depth_mm.as_deref()),
        };
        self.pixel_check.map(|p| (p, frames))
    }

    /// Frame `frame` of `view`, from the pose of frame `pose`, as seen (at the exposure of
    /// the plan's frame, whose grid is `reference`, with `plan_exposure`), and its faces; the
    /// tolerance of that frame.
    fn observe(
        &mut self,
        ctx: &mut Ctx<'_>,
        view: View,
        (frame, pose): (u64, u64),
        reference: &ExposureGrid,
    ) -> Result<(Seen, Vec<FaceRect>, Tolerance, f64), StageError> {
        let shot = Shot {
            order: Order {
                id: ctx.order,
                targets: vec![],
                pixels: vec![],
            },
            frame,
            view: Some(view),
            pose_frame: Some(pose),
        };
        let cap = self.capture.process(ctx, &shot)?;
        let t = Instant::now();
        let matched = match self.plan_exposure {
            true => crate::at_exposure_of(reference, &cap.frame.image)
                .map_err(|e| StageError::new(format!("twin: frame {frame}: {e}")))?
                .map(|(image, _)| image),
            false => None,
        };
        let seg = match &matched {
            Some(image) => self.segmenter.segment(&stackpick_capture::Frame {
                seq: cap.frame.seq,
                image: image.clone(),
                instance_ids: cap.frame.instance_ids.clone(),
                depth_mm: None,
                camera: cap.frame.camera,
            }),
            None => self.segmenter.segment(&cap.frame),
        }
        .map_err(|e| StageError::new(format!("twin: {e}")))?;
        let faces = seg.detections.iter().map(|d| d.face).collect();
        let cam = &cap.frame.camera;
        // One pixel on the front plane at the camera's distance.
        let px_m = (-cam.pos[2]).max(0.1) / cam.f_px;
        let tol = Tolerance::rule(self.edge, px_m);
        Ok((
            Seen { cap, matched },
            faces,
            tol,
            t.elapsed().as_secs_f64() * 1e3,
        ))
    }
    /// The first look of an attempt: the wall now, compared with the mirror of the last order
    /// (`rack_changed`) and with the wall the plan was made on (a stale plan is refused, `out`
    /// says so). None when `out` is the answer already (refused, or a dry run passed on).
    fn first_look(
        &mut self,
        ctx: &mut Ctx<'_>,
        req: &StepRequest,
        out: &mut Checked,
    ) -> Result<Option<(Vec<FaceRect>, u64, Tolerance)>, StageError> {
        let command = req.command;
        let key = (ctx.order, ctx.attempt);
        let go = PlantRequest {
            command,
            look: false,
        };
        let look = plant_of(ctx)?.send(PlantRequest {
            command,
            look: true,
        })?;
        let Some(view) = look.view else {
            // A dry run: no rack to look at; the step is passed on unchecked.
            out.reply = plant_of(ctx)?.send(go)?.reply;
            return Ok(None);
        };
        let (seen, faces, tol, _) =
            self.observe(ctx, view, (look.frame, command.frame), &req.exposure)?;
        let image = self.pixel_check.map(|_| seen.image().clone());
        let depth = self
            .pixel_check
            .and_then(|_| seen.cap.frame.depth_mm.clone());
        out.frames.push(seen.cap);
        if let Some(m) = &self.mirror {
            let c = compare(&m.faces, &faces, &tol);
            if !c.clean() {
                out.rack_changed = Some(c);
            }
        }
        // The plan's wall against the wall now, less what the segmenter's regrouping explains
        // (two frames of a still wall can be segmented apart, by the camera's noise): a plan
        // made on another wall is stale.
        let mut stale = compare(&req.expected, &faces, &tol);
        crate::restructured(&mut stale, &req.expected, &faces);
        self.mirror = Some(Mirror {
            key,
            faces: faces.clone(),
            frame: look.frame,
            tol,
            image,
            depth,
        });
        if !stale.clean() {
            let why = format!(
                "the wall is not the one the plan was made on (frame {}): {}",
                command.frame,
                stale.describe()
            );
            out.reply.status = AckStatus::TwinRefused;
            out.reply.alarm = Some(why.clone());
            out.refused = Some(why);
            return Ok(None);
        }
        Ok(Some((faces, look.frame, tol)))
    }
}

impl Stage for Watch {
    type In = StepRequest;
    type Out = Checked;
    const ID: StageId = StageId::Twin;

    fn process(&mut self, ctx: &mut Ctx<'_>, req: &StepRequest) -> Result<Checked, StageError> {
        let command = req.command;
        let mut out = Checked {
            reply: RobotReply {
                command,
                status: AckStatus::Done,
                pulled: None,
                pulled_size: None,
                moved: vec![],
                latest_frame: 0,
                alarm: None,
            },
            step: req.step,
            check: None,
            refused: None,
            rack_changed: None,
            frames: vec![],
        };
        let go = PlantRequest {
            command,
            look: false,
        };
        let key = (ctx.order, ctx.attempt);
        let fresh = self.mirror.as_ref().is_none_or(|m| m.key != key);
        if !self.check {
            let plant = plant_of(ctx)?;
            out.reply = plant.send(go)?.reply;
            return Ok(out);
        }
        // The wall before the step: a look at the first step of an attempt, else what the
        // twin saw after the last step.
        let (before, frame_before, tol) = if fresh {
            match self.first_look(ctx, req, &mut out)? {
                Some(seen) => seen,
                None => return Ok(out),
            }
        } else {
            let m = self.mirror.as_ref().expect("a mirror of this attempt");
            (m.faces.clone(), m.frame, m.tol)
        };
        let at = command
            .face
            .or_else(|| before.iter().find(|f| f.id == command.box_id).copied());
        let prediction = match at {
            Some(at) => predict(&before, &at, &self.world, tol),
            None => Prediction {
                face: None,
                faces: before.clone(),
                moved: vec![],
                clear: vec![],
                fallen: vec![],
            },
        };
        if self.veto && !prediction.clear.is_empty() {
            let why = format!(
                "its world of the wall seen before the step collapses {:?} (drops {:?}) when \
                 face {} is taken out",
                prediction.clear,
                prediction.fallen,
                prediction
                    .face
                    .map_or_else(|| "?".to_owned(), |f| f.to_string())
            );
            out.reply.status = AckStatus::TwinRefused;
            out.reply.alarm = Some(why.clone());
            out.refused = Some(why);
            return Ok(out);
        }
        let done = plant_of(ctx)?.send(go)?;
        out.reply = done.reply;
        let Some(view) = done.view.filter(|_| out.reply.status == AckStatus::Done) else {
            return Ok(out);
        };
        let (seen, observed, _, seg_ms) =
            self.observe(ctx, view, (done.frame, command.frame), &req.exposure)?;
        let t = Instant::now();
        let compared = check_step(
            &before,
            &prediction,
            &observed,
            &tol,
            at.as_ref(),
            self.step_pixels(key, &seen),
            self.world.shelf.depth,
            out.reply.pulled_size.filter(|_| self.pulled_box),
        );
        let pixel_check = self.pixel_check;
        let check = Check {
            step: req.step,
            kind: command.kind,
            box_id: out.reply.pulled.unwrap_or(command.box_id),
            at,
            prediction,
            compared,
            tolerance: tol,
            frame_before,
            frame_after: done.frame,
            camera_frame: command.frame,
            pull_m_s: self.world.pull.map_or(0.0, |p| p.speed_m_s),
            observed: observed.clone(),
            check_ms: seg_ms + t.elapsed().as_secs_f64() * 1e3,
            pixel_check,
            plan_exposure: self.plan_exposure,
            pulled_size: out.reply.pulled_size.filter(|_| self.pulled_box),
        };
        let image = self.pixel_check.map(|_| seen.image().clone());
        let depth = self
            .pixel_check
            .and_then(|_| seen.cap.frame.depth_mm.clone());
        out.frames.push(seen.cap);
        out.reply.alarm = check.alarm();
        out.check = Some(check);
        self.mirror = Some(Mirror {
            key,
            faces: observed,
            frame: done.frame,
            tol,
            image,
            depth,
        });
        Ok(out)
    }

    fn events(&self, c: &Checked) -> Vec<Body> {
        let mut out = Vec::new();
        if let Some(r) = &c.rack_changed {
            out.push(Body::RackChanged {
                moved: r.moved.clone(),
                missing: r.missing.clone(),
                unexpected: r.unexpected.clone(),
                max_deviation_m: r.max_deviation_m,
            });
        }
        if let Some(why) = &c.refused {
            out.push(Body::TwinAlarm {
                step: c.step,
                before: true,
                reason: why.clone(),
            });
        }
        if let Some(k) = &c.check {
            out.push(checked_event(k));
            if let Some(why) = k.alarm() {
                out.push(Body::TwinAlarm {
                    step: k.step,
                    before: false,
                    reason: why,
                });
            }
        }
        out
    }
}

/// The `pick_checked` event of a check.
pub fn checked_event(k: &Check) -> Body {
    Body::PickChecked {
        step: k.step,
        kind: k.kind,
        box_id: k.box_id,
        face: k.prediction.face,
        at: k.at,
        ok: k.ok(),
        max_deviation_m: k.compared.max_deviation_m,
        tolerance_m: k.tolerance.edge_m,
        single_edge_tolerance_m: k.tolerance.single_edge_m,
        moved: k.compared.moved.clone(),
        missing: k.compared.missing.clone(),
        unexpected: k.compared.unexpected.clone(),
        unexplained: k.compared.unexplained.clone(),
        predicted_moved: k.prediction.moved.clone(),
        predicted_collapse: k.prediction.clear.clone(),
        frame_before: k.frame_before,
        frame_after: k.frame_after,
        camera_frame: k.camera_frame,
        pull_m_s: k.pull_m_s,
        predicted: k.prediction.faces.clone(),
        observed: k.observed.clone(),
        check_ms: k.check_ms,
        pixel_check: k.pixel_check,
        plan_exposure: k.plan_exposure,
        pulled_size: k.pulled_size,
    }
}

fn plant_of<'a>(ctx: &'a mut Ctx<'_>) -> Result<&'a mut dyn PlantLink, StageError> {
    match ctx.plant.as_deref_mut() {
        Some(p) => Ok(p),
        None => Err(StageError::new("the twin stage was given no plant")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Compared, Prediction, Tolerance};

    fn check(moved: Vec<u32>, clear: Vec<u32>, compared: Compared) -> Check {
        Check {
            step: 0,
            kind: StepKind::Pick,
            box_id: 1,
            at: None,
            prediction: Prediction {
                face: Some(1),
                faces: vec![],
                moved,
                clear,
                fallen: vec![],
            },
            compared,
            tolerance: Tolerance {
                edge_m: 0.008,
                single_edge_m: 0.59,
            },
            frame_before: 0,
            frame_after: 1,
            camera_frame: 0,
            pull_m_s: 0.4,
            observed: vec![],
            check_ms: 0.0,
            pixel_check: None,
            plan_exposure: false,
            pulled_size: None,
        }
    }

    /// Every alarm says why (a check once failed with an empty reason); a clean check gives
    /// none, and neither does one whose only difference is a motion the twin's world made
    /// under the clear thresholds while the wall was seen as it was.
    #[test]
    fn every_alarm_says_why() {
        let clean = check(vec![], vec![], Compared::default());
        assert!(clean.ok() && clean.alarm().is_none());
        let moved = check(vec![7], vec![], Compared::default());
        assert!(moved.ok() && moved.alarm().is_none());
        let seen = check(
            vec![7],
            vec![],
            Compared {
                moved: vec![7],
                max_deviation_m: 0.02,
                ..Compared::default()
            },
        );
        let why = seen.alarm().unwrap();
        assert!(why.contains("moved [7] (up to 2.0 cm)"), "{why}");
        assert!(
            why.contains("its world moved [7]") && why.contains("0.8 cm"),
            "{why}"
        );
        let collapsed = check(vec![9], vec![9], Compared::default());
        let why = collapsed.alarm().unwrap();
        assert!(why.contains("collapsed [9]"), "{why}");
        let both = check(
            vec![7, 9],
            vec![9],
            Compared {
                missing: vec![4],
                ..Compared::default()
            },
        );
        let why = both.alarm().unwrap();
        assert!(why.contains("missing [4]"), "{why}");
        assert!(why.contains("collapsed [9]"), "{why}");
        assert!(why.contains("moved [7]"), "{why}");
    }
}
