//! The execute node: a plan in, what its steps did out; the robot is the plant, reached
//! through [`Ctx::robot`].

use stackpick_schemas::events::{AckStatus, Body, StageId, StepResult};
use stackpick_schemas::msg::{ExposureGrid, PlanMade, RobotCommand, StepRequest};
use stackpick_schemas::{FaceRect, StepKind};
use stackpick_stage::{Ctx, RobotLink, Stage, StageError};

use crate::{ExecuteError, Executed, Robot, StepDone, execute};

/// The execute stage.
pub struct Execute;

/// A [`Robot`] over the link to the plant, for steps of a plan made from frame `frame`,
/// whose faces are `faces`.
struct Linked<'a> {
    link: &'a mut dyn RobotLink,
    order: u64,
    frame: u64,
    faces: &'a [FaceRect],
    exposure: &'a ExposureGrid,
    /// Faces the plan's steps so far took out, and the index of the next step.
    taken: Vec<u32>,
    step: u32,
    /// Steps in the plan (an alarm after the last one stops nothing: the order is done, and
    /// the alarm stays in the log).
    steps: usize,
}

impl Linked<'_> {
    fn act(&mut self, kind: StepKind, box_id: u32) -> Result<StepDone, ExecuteError> {
        let step = self.step;
        let expected = self
            .faces
            .iter()
            .filter(|f| !self.taken.contains(&f.id))
            .copied()
            .collect();
        let r = self
            .link
            .act(StepRequest {
                command: RobotCommand {
                    frame: self.frame,
                    kind,
                    box_id,
                    face: self.faces.iter().find(|f| f.id == box_id).copied(),
                },
                step,
                expected,
                exposure: self.exposure.clone(),
            })
            .map_err(|e| ExecuteError::Robot(e.message))?;
        if r.status == AckStatus::Done {
            self.taken.push(box_id);
            self.step += 1;
        }
        match r.status {
            AckStatus::Done => match r.alarm {
                Some(reason) if (step as usize) + 1 < self.steps => {
                    Err(ExecuteError::TwinAlarm { step, reason })
                }
                // The robot cannot tell what moved (the rack's own log, `rack_step`, holds the
                // ground truth): what stops an order is the twin's alarm.
                _ => Ok(StepDone {
                    kind,
                    box_id,
                    moved: vec![],
                }),
            },
            AckStatus::TwinRefused => Err(ExecuteError::TwinRefused {
                step,
                reason: r.alarm.unwrap_or_default(),
            }),
            AckStatus::NoSuchBox => Err(ExecuteError::NoSuchBox(box_id)),
            AckStatus::GivenUp => Err(ExecuteError::Robot(format!(
                "refused: this attempt of order {} was given up after a stage crashed, and its \
                 retry is under way",
                self.order
            ))),
            AckStatus::WrongBox => Err(ExecuteError::WrongBox {
                face: box_id,
                found: r.pulled,
            }),
            AckStatus::FaceTooTall => {
                let (w, h) = r.command.face.map_or((0.0, 0.0), |f| (f.w, f.h));
                Err(ExecuteError::FaceTooTall {
                    face: box_id,
                    found: r.pulled,
                    w_cm: w * 100.0,
                    h_cm: h * 100.0,
                })
            }
            AckStatus::Stale => Err(ExecuteError::Stale {
                order: self.order,
                plan_frame: self.frame,
                latest_frame: r.latest_frame,
            }),
        }
    }
}

impl Robot for Linked<'_> {
    fn set_aside(&mut self, id: u32) -> Result<StepDone, ExecuteError> {
        self.act(StepKind::SetAside, id)
    }
    fn pick(&mut self, id: u32) -> Result<StepDone, ExecuteError> {
        self.act(StepKind::Pick, id)
    }
}

impl Stage for Execute {
    type In = PlanMade;
    type Out = Executed;
    const ID: StageId = StageId::Execute;

    fn process(&mut self, ctx: &mut Ctx<'_>, p: &PlanMade) -> Result<Executed, StageError> {
        let order = ctx.order;
        let link = ctx
            .robot
            .as_deref_mut()
            .ok_or_else(|| StageError::new("the execute stage was given no robot"))?;
        let mut robot = Linked {
            link,
            order,
            frame: p.frame,
            faces: &p.faces,
            exposure: &p.exposure,
            taken: vec![],
            step: 0,
            steps: p.plan.steps.len(),
        };
        execute(&mut robot, order, &p.plan).map_err(|e| StageError::new(e.to_string()))
    }

    fn events(&self, x: &Executed) -> Vec<Body> {
        let steps: Vec<StepResult> = x
            .steps
            .iter()
            .map(|s| StepResult {
                kind: s.kind,
                box_id: s.box_id,
                moved: s.moved.clone(),
            })
            .collect();
        let of = |k: StepKind| -> Vec<u32> {
            steps
                .iter()
                .filter(|s| s.kind == k)
                .map(|s| s.box_id)
                .collect()
        };
        let done = Body::OrderDone {
            picked: of(StepKind::Pick),
            set_aside: of(StepKind::SetAside),
        };
        vec![
            Body::Executed {
                steps,
                collapsed_at: x.collapsed_at,
            },
            done,
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use stackpick_schemas::Plan;
    use stackpick_schemas::msg::RobotReply;

    /// A robot whose every command is refused as a face too tall for its box.
    struct TooTall(usize);

    impl RobotLink for TooTall {
        fn act(&mut self, request: StepRequest) -> Result<RobotReply, StageError> {
            self.0 += 1;
            Ok(RobotReply {
                command: request.command,
                status: AckStatus::FaceTooTall,
                pulled: Some(12),
                pulled_size: Some([0.3, 0.2]),
                moved: vec![],
                latest_frame: 0,
                alarm: None,
            })
        }
    }

    /// The robot's refusal of a face too tall ends the order at that step, naming the face,
    /// its size and the box the scanner read; no later step is sent.
    #[test]
    fn a_face_too_tall_for_its_box_stops_the_order_with_the_sizes() {
        let plan: Plan = serde_json::from_str(
            r#"{"planner":"min","targets":[3],"explanation":"",
                "steps":[{"kind":"set_aside","box":7,"reason":"on it"},
                         {"kind":"pick","box":3,"reason":"target"}]}"#,
        )
        .unwrap();
        let faces = vec![
            FaceRect {
                id: 7,
                x: 0.2,
                y: 0.3,
                w: 0.4,
                h: 0.62,
            },
            FaceRect {
                id: 3,
                x: 0.2,
                y: 0.0,
                w: 0.4,
                h: 0.3,
            },
        ];
        let p = PlanMade {
            frame: 0,
            plan,
            faces,
            exposure: ExposureGrid::default(),
        };
        let mut robot = TooTall(0);
        let mut ctx = Ctx {
            order: 1,
            attempt: 1,
            robot: Some(&mut robot),
            plant: None,
        };
        let err = Execute.process(&mut ctx, &p).unwrap_err().message;
        assert!(
            err.contains("face 7 (40 × 62 cm)")
                && err.contains("box 12")
                && err.contains("standing on another"),
            "{err}"
        );
        assert_eq!(robot.0, 1, "the pick after the refused step is never sent");
    }
}
