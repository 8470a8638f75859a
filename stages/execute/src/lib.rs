//! The execute stage: carries out a plan through a [`Robot`], one step at a time, and stops at
//! the first step after which boxes moved.
//!
//! [`stage::Execute`] is the execute node of the dataflow graph: its robot is a link to the
//! plant node ([`plant::Plant`]: the rack and its robot, simulated, or none for a dry run),
//! which refuses a step of a plan made from a frame older than the latest one (the wall may
//! have changed since) or of an attempt given up after a crash.

pub mod plant;
pub mod stage;

use std::time::Duration;

use stackpick_schemas::{Plan, StepKind};

/// What one robot action did, as the robot (or the rack's sensors) report it.
#[derive(Debug, Clone, PartialEq)]
pub struct StepDone {
    pub kind: StepKind,
    pub box_id: u32,
    /// Boxes that moved although nobody was moving them (a collapse), if the robot can tell.
    pub moved: Vec<u32>,
}

#[derive(Debug, thiserror::Error)]
pub enum ExecuteError {
    #[error(
        "plan for order {order} was made from frame {plan_frame}, but frame {latest_frame} is newer: replan"
    )]
    Stale {
        order: u64,
        plan_frame: u64,
        latest_frame: u64,
    },
    #[error("the robot could not take box {0}: it is not on the shelf")]
    NoSuchBox(u32),
    #[error(
        "the robot did not pick face {face}: the gripper's scanner read box {}, which is not one of the order's targets",
        found.map_or_else(|| "?".to_owned(), |b| b.to_string())
    )]
    WrongBox { face: u32, found: Option<u32> },
    #[error(
        "the robot did not pull face {face} ({w_cm:.0} × {h_cm:.0} cm): box {} that the gripper's scanner read at its centre is shorter than it by more than the face-height check allows, so the face holds a box standing on another; nothing was pulled",
        found.map_or_else(|| "?".to_owned(), |b| b.to_string())
    )]
    FaceTooTall {
        face: u32,
        found: Option<u32>,
        w_cm: f64,
        h_cm: f64,
    },
    #[error("the twin stopped the order after step {step}: {reason}")]
    TwinAlarm { step: u32, reason: String },
    #[error("the twin refused step {step} before it: {reason}")]
    TwinRefused { step: u32, reason: String },
    #[error("robot: {0}")]
    Robot(String),
}

/// A robot at the rack.
pub trait Robot {
    /// Pulls box `id` out and puts it in the buffer.
    fn set_aside(&mut self, id: u32) -> Result<StepDone, ExecuteError>;
    /// Pulls target `id` out for the order.
    fn pick(&mut self, id: u32) -> Result<StepDone, ExecuteError>;
}

/// How long the robot's motions take. `instant` (the default for simulation) moves at once;
/// `timed` takes the modelled seconds per motion divided by `speed`, so the simulated rack runs
/// on a robot's clock (cycle times, supervision and recordings as beside a real rack).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Motion {
    pub timed: bool,
    /// Seconds to pull a target out and hand it over.
    pub pick_s: f64,
    /// Seconds to pull a box out and put it in the buffer.
    pub set_aside_s: f64,
    /// 1 = the modelled robot; 10 = ten times as fast (demos, tests).
    pub speed: f64,
}

impl Default for Motion {
    fn default() -> Self {
        Self::instant()
    }
}

impl Motion {
    pub const fn instant() -> Self {
        Self {
            timed: false,
            pick_s: 10.0,
            set_aside_s: 10.0,
            speed: 1.0,
        }
    }

    /// The time one action takes (zero when instant).
    pub fn duration(&self, kind: StepKind) -> Duration {
        if !self.timed || self.speed <= 0.0 {
            return Duration::ZERO;
        }
        let s = match kind {
            StepKind::Pick => self.pick_s,
            StepKind::SetAside => self.set_aside_s,
        };
        Duration::from_secs_f64((s / self.speed).max(0.0))
    }
}

/// Outcome of executing one plan.
#[derive(Debug, Clone, PartialEq)]
pub struct Executed {
    pub order: u64,
    pub steps: Vec<StepDone>,
    /// Index of the step after which boxes moved, if any (execution stopped there).
    pub collapsed_at: Option<usize>,
}

/// Executes `plan` step by step, stopping after the first step after which boxes moved. (A
/// plan made from an old frame is refused by the robot's side: the plant knows the latest
/// frame, and its refusal comes back as [`ExecuteError::Stale`].)
pub fn execute(robot: &mut dyn Robot, order: u64, plan: &Plan) -> Result<Executed, ExecuteError> {
    let mut steps = Vec::with_capacity(plan.steps.len());
    let mut collapsed_at = None;
    for (k, s) in plan.steps.iter().enumerate() {
        let done = match s.kind {
            StepKind::SetAside => robot.set_aside(s.box_id)?,
            StepKind::Pick => robot.pick(s.box_id)?,
        };
        let moved = !done.moved.is_empty();
        steps.push(done);
        if moved {
            collapsed_at = Some(k);
            break;
        }
    }
    Ok(Executed {
        order,
        steps,
        collapsed_at,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn motion_times_follow_the_model_and_the_speed() {
        let m = Motion {
            timed: true,
            pick_s: 10.0,
            set_aside_s: 20.0,
            speed: 4.0,
        };
        assert_eq!(m.duration(StepKind::Pick), Duration::from_millis(2500));
        assert_eq!(m.duration(StepKind::SetAside), Duration::from_secs(5));
        assert_eq!(Motion::instant().duration(StepKind::Pick), Duration::ZERO);
        let paused = Motion { speed: 0.0, ..m };
        assert_eq!(paused.duration(StepKind::SetAside), Duration::ZERO);
    }
}
