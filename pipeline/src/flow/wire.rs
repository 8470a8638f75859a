//! One fallible encode and decode per message, for the iceoryx2 transport: a message is its
//! fields (postcard; events as JSON) followed by its bulk bytes (pixels, instance ids), of any
//! size, so a wall, plan or order is carried whole or, if it cannot be read back, refused with
//! an error naming the topic and the field. In process, messages pass as Rust values and never
//! meet this module.

use std::borrow::Cow;

use image::RgbImage;
use serde::{Deserialize, Serialize};
use stackpick_capture::Camera;
use stackpick_capture::stage::Captured;
use stackpick_classify::stage::Classified;
use stackpick_complement::stage::Complemented;
use stackpick_execute::plant::PlantStep;
use stackpick_execute::{Executed, StepDone};
use stackpick_schemas::events::{BoxState, Event, FrameSource, Order};
use stackpick_schemas::msg::{
    ExposureGrid, PlanMade, PlantRequest, RobotReply, Segmented, Shot, StepRequest, View,
};
use stackpick_schemas::{FaceRect, StepKind};
use stackpick_watch::Compared;
use stackpick_watch::stage::{Check, Checked};

use super::Topic;

#[cfg(target_endian = "big")]
compile_error!("instance ids travel as little-endian u16: a big-endian host needs a byte swap");

/// A message that cannot be encoded or read back.
#[derive(Debug, thiserror::Error)]
#[error("{topic} message: {field}: {what}")]
pub struct WireError {
    pub topic: &'static str,
    pub field: &'static str,
    pub what: String,
}

fn err(topic: Topic, field: &'static str, what: impl ToString) -> WireError {
    WireError {
        topic: topic.name(),
        field,
        what: what.to_string(),
    }
}

/// A message of the graph.
pub trait Wire: Sized + Send + Sync + 'static {
    /// The topic that carries it (one topic per type).
    const TOPIC: Topic;
    /// Bytes of a typical message (the first shared-memory allocation; it grows as needed).
    const TYPICAL_LEN: usize = 4096;
    /// Its fields, and its bulk bytes in order.
    fn encode(&self) -> Result<(Vec<u8>, Vec<&[u8]>), WireError>;
    /// Reads it back from its fields and its bulk.
    fn decode(meta: &[u8], bulk: &[u8]) -> Result<Self, WireError>;
}

fn to_meta<T: Serialize>(topic: Topic, v: &T) -> Result<Vec<u8>, WireError> {
    postcard::to_stdvec(v).map_err(|e| err(topic, "fields", e))
}

fn from_meta<'a, T: Deserialize<'a>>(topic: Topic, b: &'a [u8]) -> Result<T, WireError> {
    postcard::from_bytes(b).map_err(|e| err(topic, "fields", e))
}

/// Messages that are plain data: fields only.
macro_rules! plain {
    ($t:ty, $topic:expr) => {
        impl Wire for $t {
            const TOPIC: Topic = $topic;
            fn encode(&self) -> Result<(Vec<u8>, Vec<&[u8]>), WireError> {
                Ok((to_meta(Self::TOPIC, self)?, vec![]))
            }
            fn decode(meta: &[u8], bulk: &[u8]) -> Result<Self, WireError> {
                no_bulk(Self::TOPIC, bulk)?;
                from_meta(Self::TOPIC, meta)
            }
        }
    };
}

fn no_bulk(topic: Topic, bulk: &[u8]) -> Result<(), WireError> {
    if bulk.is_empty() {
        Ok(())
    } else {
        Err(err(
            topic,
            "bulk",
            format!("{} bytes where none belong", bulk.len()),
        ))
    }
}

/// A box as a shot carries it (`BoxSpec` skips an absent mass in JSON, which postcard
/// cannot read back).
type BoxFields = (u32, [f64; 5], Option<f64>);

type ViewFields = (
    stackpick_schemas::Shelf,
    Vec<BoxFields>,
    Vec<stackpick_schemas::msg::BoxTilt>,
);

fn view_fields(v: &View) -> ViewFields {
    let boxes = v
        .boxes
        .iter()
        .map(|b| (b.id, [b.x, b.y, b.w, b.h, b.d], b.mass))
        .collect();
    (v.shelf, boxes, v.tilts.clone())
}

fn view_of((shelf, boxes, tilts): ViewFields) -> View {
    View {
        shelf,
        tilts,
        boxes: boxes
            .into_iter()
            .map(|(id, [x, y, w, h, d], mass)| stackpick_schemas::BoxSpec {
                id,
                x,
                y,
                w,
                h,
                d,
                mass,
            })
            .collect(),
    }
}

#[derive(Serialize, Deserialize)]
struct ShotFields<'a> {
    order: Cow<'a, Order>,
    frame: u64,
    view: Option<ViewFields>,
    pose_frame: Option<u64>,
}

impl Wire for Shot {
    const TOPIC: Topic = Topic::Shots;

    fn encode(&self) -> Result<(Vec<u8>, Vec<&[u8]>), WireError> {
        let fields = ShotFields {
            order: Cow::Borrowed(&self.order),
            frame: self.frame,
            view: self.view.as_ref().map(view_fields),
            pose_frame: self.pose_frame,
        };
        Ok((to_meta(Self::TOPIC, &fields)?, vec![]))
    }

    fn decode(meta: &[u8], bulk: &[u8]) -> Result<Self, WireError> {
        no_bulk(Self::TOPIC, bulk)?;
        let m: ShotFields = from_meta(Self::TOPIC, meta)?;
        Ok(Shot {
            order: m.order.into_owned(),
            frame: m.frame,
            view: m.view.map(view_of),
            pose_frame: m.pose_frame,
        })
    }
}

plain!(Segmented, Topic::Faces);
plain!(Classified, Topic::Verdicts);
plain!(PlanMade, Topic::Plans);
plain!(StepRequest, Topic::RobotCmd);
plain!(PlantRequest, Topic::PlantCmd);

/// An image from its bulk bytes, checked against its size.
fn image_of(topic: Topic, w: u32, h: u32, rgb: &[u8]) -> Result<RgbImage, WireError> {
    let want = w as usize * h as usize * 3;
    if rgb.len() != want {
        return Err(err(
            topic,
            "pixels",
            format!(
                "{} bytes for a {w}×{h} RGB image ({want} expected)",
                rgb.len()
            ),
        ));
    }
    RgbImage::from_raw(w, h, rgb.to_vec()).ok_or_else(|| err(topic, "pixels", "not an image"))
}

#[derive(Serialize, Deserialize)]
struct CapturedFields<'a> {
    order: Cow<'a, Order>,
    source: FrameSource,
    seq: u64,
    width: u32,
    height: u32,
    f_px: f64,
    pos: [f64; 3],
    yaw: f64,
    pitch: f64,
    /// u16 instance ids after the pixels.
    ids: bool,
    /// u16 depth (mm) after the ids.
    #[serde(default)]
    depth: bool,
}

impl Wire for Captured {
    const TOPIC: Topic = Topic::Frames;
    const TYPICAL_LEN: usize = 1280 * 720 * 7;

    fn encode(&self) -> Result<(Vec<u8>, Vec<&[u8]>), WireError> {
        let f = &self.frame;
        let c = f.camera;
        let meta = to_meta(
            Self::TOPIC,
            &CapturedFields {
                order: Cow::Borrowed(&self.order),
                source: self.source,
                seq: f.seq,
                width: f.image.width(),
                height: f.image.height(),
                f_px: c.f_px,
                pos: c.pos,
                yaw: c.yaw,
                pitch: c.pitch,
                ids: f.instance_ids.is_some(),
                depth: f.depth_mm.is_some(),
            },
        )?;
        let mut bulk = vec![f.image.as_raw().as_slice()];
        if let Some(ids) = &f.instance_ids {
            bulk.push(bytemuck::cast_slice(ids));
        }
        if let Some(d) = &f.depth_mm {
            bulk.push(bytemuck::cast_slice(d));
        }
        Ok((meta, bulk))
    }

    fn decode(meta: &[u8], bulk: &[u8]) -> Result<Self, WireError> {
        let m: CapturedFields = from_meta(Self::TOPIC, meta)?;
        let n = m.width as usize * m.height as usize;
        let (rgb, rest) = bulk.split_at(bulk.len().min(n * 3));
        let image = image_of(Self::TOPIC, m.width, m.height, rgb)?;
        let planes = usize::from(m.ids) + usize::from(m.depth);
        if rest.len() != planes * n * 2 {
            let what = match (m.ids, m.depth) {
                (true, true) => "instance ids and depth",
                (true, false) => "instance ids",
                (false, true) => "depth",
                (false, false) => "nothing after the pixels",
            };
            return Err(err(
                Self::TOPIC,
                what,
                format!(
                    "{} bytes after the pixels for {n} pixels ({} expected)",
                    rest.len(),
                    planes * n * 2
                ),
            ));
        }
        let u16s = |b: &[u8]| -> Vec<u16> {
            b.chunks_exact(2)
                .map(|c| u16::from_le_bytes([c[0], c[1]]))
                .collect()
        };
        let (ids, depth) = rest.split_at(if m.ids { n * 2 } else { 0 });
        let instance_ids = m.ids.then(|| u16s(ids));
        let depth_mm = m.depth.then(|| u16s(depth));
        Ok(Captured {
            order: m.order.into_owned(),
            source: m.source,
            frame: stackpick_capture::Frame {
                seq: m.seq,
                image,
                instance_ids,
                depth_mm,
                camera: Camera {
                    width: m.width,
                    height: m.height,
                    f_px: m.f_px,
                    pos: m.pos,
                    yaw: m.yaw,
                    pitch: m.pitch,
                },
            },
        })
    }
}

#[derive(Serialize, Deserialize)]
struct ComplementFields<'a> {
    frame: u64,
    faces: Cow<'a, [FaceRect]>,
    targets: Cow<'a, [u32]>,
    width: u32,
    height: u32,
    exposure: Cow<'a, ExposureGrid>,
}

impl Wire for Complemented {
    const TOPIC: Topic = Topic::Complement;
    const TYPICAL_LEN: usize = 1 << 20;

    fn encode(&self) -> Result<(Vec<u8>, Vec<&[u8]>), WireError> {
        let meta = to_meta(
            Self::TOPIC,
            &ComplementFields {
                frame: self.frame,
                faces: Cow::Borrowed(&self.faces),
                targets: Cow::Borrowed(&self.targets),
                width: self.image.width(),
                height: self.image.height(),
                exposure: Cow::Borrowed(&self.exposure),
            },
        )?;
        Ok((meta, vec![self.image.as_raw().as_slice()]))
    }

    fn decode(meta: &[u8], bulk: &[u8]) -> Result<Self, WireError> {
        let m: ComplementFields = from_meta(Self::TOPIC, meta)?;
        Ok(Complemented {
            frame: m.frame,
            faces: m.faces.into_owned(),
            targets: m.targets.into_owned(),
            image: image_of(Self::TOPIC, m.width, m.height, bulk)?,
            exposure: m.exposure.into_owned(),
        })
    }
}

type PlantStepFields = (
    RobotReply,
    Option<Vec<BoxState>>,
    Option<ViewFields>,
    u64,
    bool,
);

impl Wire for PlantStep {
    const TOPIC: Topic = Topic::PlantAck;

    fn encode(&self) -> Result<(Vec<u8>, Vec<&[u8]>), WireError> {
        let fields = (
            &self.reply,
            &self.boxes,
            self.view.as_ref().map(view_fields),
            self.frame,
            self.look,
        );
        Ok((to_meta(Self::TOPIC, &fields)?, vec![]))
    }

    fn decode(meta: &[u8], bulk: &[u8]) -> Result<Self, WireError> {
        no_bulk(Self::TOPIC, bulk)?;
        let (reply, boxes, view, frame, look): PlantStepFields = from_meta(Self::TOPIC, meta)?;
        Ok(PlantStep {
            reply,
            boxes,
            view: view.map(view_of),
            frame,
            look,
        })
    }
}

#[derive(Serialize, Deserialize)]
struct CheckedFields<'a> {
    reply: Cow<'a, RobotReply>,
    step: u32,
    check: Option<Cow<'a, Check>>,
    refused: Option<Cow<'a, str>>,
    rack_changed: Option<Cow<'a, Compared>>,
    /// Each frame's fields and the bytes of its bulk.
    frames: Vec<(Vec<u8>, u64)>,
}

impl Wire for Checked {
    const TOPIC: Topic = Topic::RobotAck;
    const TYPICAL_LEN: usize = 1280 * 720 * 7;

    fn encode(&self) -> Result<(Vec<u8>, Vec<&[u8]>), WireError> {
        let mut frames = Vec::with_capacity(self.frames.len());
        let mut bulk = Vec::new();
        for f in &self.frames {
            let (meta, b) = f.encode()?;
            let len: usize = b.iter().map(|x| x.len()).sum();
            frames.push((meta, len as u64));
            bulk.extend(b);
        }
        let fields = CheckedFields {
            reply: Cow::Borrowed(&self.reply),
            step: self.step,
            check: self.check.as_ref().map(Cow::Borrowed),
            refused: self.refused.as_deref().map(Cow::Borrowed),
            rack_changed: self.rack_changed.as_ref().map(Cow::Borrowed),
            frames,
        };
        Ok((to_meta(Self::TOPIC, &fields)?, bulk))
    }

    fn decode(meta: &[u8], bulk: &[u8]) -> Result<Self, WireError> {
        let m: CheckedFields = from_meta(Self::TOPIC, meta)?;
        let mut rest = bulk;
        let mut frames = Vec::with_capacity(m.frames.len());
        for (fm, len) in &m.frames {
            let len = usize::try_from(*len).unwrap_or(usize::MAX);
            if len > rest.len() {
                return Err(err(
                    Self::TOPIC,
                    "frames",
                    format!("a frame of {len} bytes where {} are left", rest.len()),
                ));
            }
            let (one, more) = rest.split_at(len);
            frames.push(Captured::decode(fm, one)?);
            rest = more;
        }
        no_bulk(Self::TOPIC, rest)?;
        Ok(Checked {
            reply: m.reply.into_owned(),
            step: m.step,
            check: m.check.map(Cow::into_owned),
            refused: m.refused.map(Cow::into_owned),
            rack_changed: m.rack_changed.map(Cow::into_owned),
            frames,
        })
    }
}

type StepFields = (StepKind, u32, Vec<u32>);

impl Wire for Executed {
    const TOPIC: Topic = Topic::Done;

    fn encode(&self) -> Result<(Vec<u8>, Vec<&[u8]>), WireError> {
        let steps: Vec<StepFields> = self
            .steps
            .iter()
            .map(|s| (s.kind, s.box_id, s.moved.clone()))
            .collect();
        let fields = (self.order, steps, self.collapsed_at.map(|k| k as u64));
        Ok((to_meta(Self::TOPIC, &fields)?, vec![]))
    }

    fn decode(meta: &[u8], bulk: &[u8]) -> Result<Self, WireError> {
        no_bulk(Self::TOPIC, bulk)?;
        let (order, steps, collapsed_at): (u64, Vec<StepFields>, Option<u64>) =
            from_meta(Self::TOPIC, meta)?;
        Ok(Executed {
            order,
            steps: steps
                .into_iter()
                .map(|(kind, box_id, moved)| StepDone {
                    kind,
                    box_id,
                    moved,
                })
                .collect(),
            collapsed_at: collapsed_at.map(|k| k as usize),
        })
    }
}

impl Wire for Event {
    const TOPIC: Topic = Topic::Events;

    fn encode(&self) -> Result<(Vec<u8>, Vec<&[u8]>), WireError> {
        let json = serde_json::to_vec(self).map_err(|e| err(Self::TOPIC, "event", e))?;
        Ok((json, vec![]))
    }

    fn decode(meta: &[u8], bulk: &[u8]) -> Result<Self, WireError> {
        no_bulk(Self::TOPIC, bulk)?;
        serde_json::from_slice(meta).map_err(|e| err(Self::TOPIC, "event", e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use stackpick_capture::{CameraConfig, SimRack};
    use stackpick_classify::Assessment;
    use stackpick_schemas::events::AckStatus;
    use stackpick_schemas::msg::RobotCommand;
    use stackpick_schemas::{Plan, PlanStep};

    fn round<T: Wire>(m: &T) -> T {
        let (meta, bulk) = m.encode().unwrap();
        let bulk: Vec<u8> = bulk.concat();
        T::decode(&meta, &bulk).unwrap()
    }

    fn faces(n: u32) -> Vec<FaceRect> {
        (0..n)
            .map(|i| FaceRect {
                id: i,
                x: f64::from(i) * 0.05,
                y: 0.1,
                w: 0.05,
                h: 0.05,
            })
            .collect()
    }

    /// Every message comes back as it went, whatever its size (a 400-face wall, a 300-step
    /// plan, an order of 20 targets: nothing is cut).
    #[test]
    fn every_message_round_trips_at_any_size() {
        let order = Order {
            id: 9,
            targets: (0..20).collect(),
            pixels: vec![[3, 4]; 20],
        };
        let scene = stackpick_twin::generate_scene(
            5,
            0,
            &[1, 2, 3, 4],
            &stackpick_twin::PhysicsConfig::default(),
        );
        let rack = SimRack::new(&scene, CameraConfig::default(), 7);
        let mut rack = rack;
        let shot = Shot {
            order: order.clone(),
            frame: 3,
            view: Some(stackpick_schemas::msg::View {
                shelf: scene.shelf,
                boxes: rack.current_boxes(),
                tilts: rack.tilts(),
            }),
            pose_frame: Some(1),
        };
        assert_eq!(round(&shot), shot);
        let frame = rack.capture();
        let c = Captured {
            order: order.clone(),
            source: FrameSource::Sim,
            frame,
        };
        let back = round(&c);
        assert_eq!(back.frame.image, c.frame.image);
        assert_eq!(back.frame.instance_ids, c.frame.instance_ids);
        assert_eq!(back.frame.camera, c.frame.camera);
        assert_eq!(back.order, c.order);
        let grid = stackpick_capture::exposure_grid(&c.frame.image);
        assert_eq!(grid.rgb.len(), 3 * 160 * 90, "a 1280 × 720 frame's grid");
        let seg = Segmented {
            frame: 3,
            segmenter: "sim-truth".into(),
            oracle: true,
            faces: faces(400),
            targets: (0..20).collect(),
            exposure: grid.clone(),
        };
        assert_eq!(round(&seg), seg);
        let comp = Complemented {
            frame: 3,
            faces: faces(400),
            targets: vec![1, 2],
            image: RgbImage::from_pixel(160, 120, image::Rgb([1, 2, 3])),
            exposure: grid.clone(),
        };
        let back = round(&comp);
        assert_eq!((back.faces, back.targets), (comp.faces, comp.targets));
        assert_eq!(back.image, comp.image);
        assert_eq!(back.exposure, grid);
        let cls = Classified {
            frame: 3,
            faces: faces(400),
            targets: vec![7],
            assessor: "ensemble".into(),
            assessment: Assessment {
                p_stable: 0.25,
                stable: false,
                explanation: None,
            },
            exposure: grid.clone(),
        };
        assert_eq!(round(&cls), cls);
        let step = PlantStep {
            reply: RobotReply {
                command: RobotCommand {
                    frame: 3,
                    kind: StepKind::Pick,
                    box_id: 4,
                    face: Some(faces(5)[4]),
                },
                status: AckStatus::Stale,
                pulled: Some(9),
                pulled_size: Some([0.3, 0.2]),
                moved: (0..400).collect(),
                latest_frame: 5,
                alarm: Some("why".into()),
            },
            boxes: Some(rack.box_states()),
            view: Some(stackpick_schemas::msg::View {
                shelf: scene.shelf,
                boxes: rack.current_boxes(),
                tilts: rack.tilts(),
            }),
            frame: 8,
            look: false,
        };
        assert_eq!(round(&step), step);
    }

    /// A plan of 300 steps and a step request, each with its frame's exposure grid (43 kB
    /// of a 1280 × 720 frame), come back whole.
    #[test]
    fn plans_and_steps_round_trip_with_their_frames_grid() {
        let grid = stackpick_capture::exposure_grid(&RgbImage::from_fn(1280, 720, |x, y| {
            image::Rgb([(x % 251) as u8, (y % 241) as u8, ((x + y) % 239) as u8])
        }));
        let plan = PlanMade {
            frame: 3,
            plan: Plan {
                planner: "min".into(),
                targets: vec![7],
                steps: (0..300)
                    .map(|i| PlanStep {
                        kind: if i % 2 == 0 {
                            StepKind::SetAside
                        } else {
                            StepKind::Pick
                        },
                        box_id: i,
                        reason: format!("reason {i}"),
                    })
                    .collect(),
                explanation: "how".into(),
                fallback: true,
                refused: false,
                assessments: 12,
            },
            faces: (0..300)
                .map(|i| FaceRect {
                    id: i,
                    x: 0.01 * f64::from(i),
                    y: 0.2,
                    w: 0.3,
                    h: 0.25,
                })
                .collect(),
            exposure: grid.clone(),
        };
        assert_eq!(round(&plan), plan);
        let req = StepRequest {
            command: RobotCommand {
                frame: 3,
                kind: StepKind::SetAside,
                box_id: 7,
                face: Some(faces(8)[7]),
            },
            step: 2,
            expected: faces(300),
            exposure: grid,
        };
        assert_eq!(round(&req), req);
    }

    /// The twin's reply to execute comes back whole, with its frames (pixels and instance ids).
    #[test]
    fn the_twins_reply_round_trips_with_its_frames() {
        let scene = stackpick_twin::generate_scene(
            5,
            0,
            &[1, 2, 3, 4],
            &stackpick_twin::PhysicsConfig::default(),
        );
        let mut rack = SimRack::new(&scene, CameraConfig::default(), 7);
        let c = Captured {
            order: Order {
                id: 2,
                targets: vec![],
                pixels: vec![],
            },
            source: FrameSource::Sim,
            frame: rack.capture(),
        };

        let step = PlantStep {
            reply: RobotReply {
                command: RobotCommand {
                    frame: 3,
                    kind: StepKind::Pick,
                    box_id: 4,
                    face: None,
                },
                status: AckStatus::Done,
                pulled: Some(9),
                pulled_size: Some([0.3, 0.2]),
                moved: vec![],
                latest_frame: 5,
                alarm: None,
            },
            boxes: None,
            view: None,
            frame: 8,
            look: false,
        };
        // The twin's reply, with its two frames.
        let checked = Checked {
            reply: step.reply.clone(),
            step: 2,
            check: None,
            refused: Some("stale".into()),
            rack_changed: Some(Compared {
                max_deviation_m: 0.04,
                moved: vec![3],
                missing: vec![],
                unexpected: vec![9],
                unexplained: vec![],
                depth_moved: vec![],
            }),
            frames: vec![c.clone(), c.clone()],
        };
        let back = round(&checked);
        assert_eq!(back.reply, checked.reply);
        assert_eq!(back.rack_changed, checked.rack_changed);
        assert_eq!(back.refused, checked.refused);
        assert_eq!(back.frames.len(), 2);
        assert_eq!(back.frames[1].frame.image, c.frame.image);
        assert_eq!(back.frames[1].frame.instance_ids, c.frame.instance_ids);
        // A check crosses whole, whatever its optional parts hold (postcard cannot skip a
        // field, so none may be left out when empty or off).
        for (pixel_check, unexplained) in [
            (None, vec![]),
            (
                Some(stackpick_watch::PixelCheck {
                    delta: 8,
                    at_most: 0.5,
                    vacated_left_out: false,
                    unexplained: None,
                    match_exposure: false,
                    turn_deg: None,
                    creep_m: None,
                    depth_m: Some(0.006),
                    combined_sigmas: Some(1.5),
                }),
                vec![],
            ),
            (
                Some(stackpick_watch::PIXEL_CHECK),
                vec![stackpick_watch::ChangedRegion {
                    px: [1, 2, 30, 40],
                    area: 99,
                }],
            ),
        ] {
            let check = stackpick_watch::stage::Check {
                step: 2,
                kind: StepKind::Pick,
                box_id: 9,
                at: Some(faces(1)[0]),
                prediction: stackpick_watch::Prediction {
                    face: Some(0),
                    faces: faces(3),
                    moved: vec![],
                    clear: vec![],
                    fallen: vec![],
                },
                compared: Compared {
                    unexplained,
                    ..Compared::default()
                },
                tolerance: stackpick_watch::Tolerance {
                    edge_m: 0.008,
                    single_edge_m: 0.59,
                },
                frame_before: 7,
                frame_after: 8,
                camera_frame: 5,
                pull_m_s: 0.4,
                observed: faces(2),
                check_ms: 31.0,
                pixel_check,
                plan_exposure: pixel_check.is_some(),
                pulled_size: pixel_check.map(|_| [0.3, 0.2]),
            };
            let with = Checked {
                check: Some(check.clone()),
                rack_changed: None,
                ..checked.clone()
            };
            assert_eq!(round(&with).check, Some(check));
        }
    }

    /// A message whose bytes do not add up is refused, naming the topic and the field.
    /// An RGB-D camera's frame crosses with its depth image after its ids, beside an RGB
    /// camera's frame, in the twin's reply with a check that saw a box move in depth; a frame
    /// whose depth image is cut short is refused naming both planes and the byte counts.
    #[test]
    fn an_rgbd_frame_crosses_with_its_depth() {
        let scene = stackpick_twin::generate_scene(
            5,
            0,
            &[1, 2, 3, 4],
            &stackpick_twin::PhysicsConfig::default(),
        );
        let rgbd = CameraConfig {
            depth: Some(stackpick_capture::DepthSensor::default()),
            ..CameraConfig::default()
        };
        let shot = |camera| Captured {
            order: Order {
                id: 2,
                targets: vec![],
                pixels: vec![],
            },
            source: FrameSource::Sim,
            frame: SimRack::new(&scene, camera, 7).capture(),
        };
        let (c, d) = (shot(CameraConfig::default()), shot(rgbd));
        assert!(d.frame.depth_mm.is_some() && c.frame.depth_mm.is_none());
        let back = round(&d);
        assert_eq!(back.frame.depth_mm, d.frame.depth_mm);
        assert_eq!(back.frame.instance_ids, d.frame.instance_ids);
        let moved = Compared {
            depth_moved: vec![stackpick_watch::depth::DepthMove {
                id: 3,
                dz_m: -0.012,
                se_m: 0.001,
                cells: 30,
                across_m: Some(0.004),
            }],
            ..Compared::default()
        };
        let checked = Checked {
            reply: RobotReply {
                command: RobotCommand {
                    frame: 3,
                    kind: StepKind::Pick,
                    box_id: 4,
                    face: None,
                },
                status: AckStatus::Done,
                pulled: Some(4),
                pulled_size: None,
                moved: vec![],
                latest_frame: 5,
                alarm: None,
            },
            step: 0,
            check: None,
            refused: None,
            rack_changed: Some(moved),
            frames: vec![c.clone(), d.clone()],
        };
        let back = round(&checked);
        assert_eq!(back.rack_changed, checked.rack_changed);
        assert_eq!(back.frames[0].frame.depth_mm, None);
        assert_eq!(back.frames[1].frame.depth_mm, d.frame.depth_mm);
        let (meta, bulk) = d.encode().unwrap();
        let bulk = bulk.concat();
        let e = Captured::decode(&meta, &bulk[..bulk.len() - 2])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("instance ids and depth") && e.contains("3686398 bytes"),
            "{e}"
        );
    }

    #[test]
    fn a_damaged_message_is_refused_naming_topic_and_field() {
        let comp = Complemented {
            frame: 1,
            faces: faces(3),
            targets: vec![1],
            image: RgbImage::new(10, 10),
            exposure: ExposureGrid::default(),
        };
        let (meta, bulk) = comp.encode().unwrap();
        let short = &bulk.concat()[..299];
        let e = Complemented::decode(&meta, short).unwrap_err().to_string();
        assert!(
            e.contains("complement") && e.contains("pixels") && e.contains("299"),
            "{e}"
        );
        let e = Segmented::decode(&meta[..3], &[]).unwrap_err().to_string();
        assert!(e.contains("faces") && e.contains("fields"), "{e}");
    }
}
