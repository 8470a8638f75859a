//! The execute stage: carries out a plan through a [`Robot`], one step at a time.
//!
//! A real robot driver implements [`Robot`]; [`SimRobot`] acts on the simulated rack. The stage
//! refuses a plan made from an observation older than the latest one (the wall may have
//! changed since), and stops at the first step after which boxes moved.

use std::sync::{Arc, Mutex};

use stackpick_capture::SimRack;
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

/// A simulated robot on a simulated rack.
pub struct SimRobot {
    pub rack: Arc<Mutex<SimRack>>,
}

impl SimRobot {
    fn take(&mut self, kind: StepKind, id: u32) -> Result<StepDone, ExecuteError> {
        let mut rack = self
            .rack
            .lock()
            .map_err(|_| ExecuteError::Robot("the rack's lock is poisoned".into()))?;
        let o = rack.remove(id).ok_or(ExecuteError::NoSuchBox(id))?;
        Ok(StepDone {
            kind,
            box_id: id,
            moved: o.moved,
        })
    }
}

impl Robot for SimRobot {
    fn set_aside(&mut self, id: u32) -> Result<StepDone, ExecuteError> {
        self.take(StepKind::SetAside, id)
    }
    fn pick(&mut self, id: u32) -> Result<StepDone, ExecuteError> {
        self.take(StepKind::Pick, id)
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

/// Executes `plan` (made from frame `plan_frame`) if no newer frame than it has been seen.
pub fn execute(
    robot: &mut dyn Robot,
    order: u64,
    plan: &Plan,
    plan_frame: u64,
    latest_frame: u64,
) -> Result<Executed, ExecuteError> {
    if plan_frame < latest_frame {
        return Err(ExecuteError::Stale {
            order,
            plan_frame,
            latest_frame,
        });
    }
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

/// No robot: for frames from a folder or a recording, where nothing can be moved. Every step
/// is accepted and reported as moving nothing.
pub struct DryRun;

impl Robot for DryRun {
    fn set_aside(&mut self, id: u32) -> Result<StepDone, ExecuteError> {
        Ok(StepDone {
            kind: StepKind::SetAside,
            box_id: id,
            moved: vec![],
        })
    }
    fn pick(&mut self, id: u32) -> Result<StepDone, ExecuteError> {
        Ok(StepDone {
            kind: StepKind::Pick,
            box_id: id,
            moved: vec![],
        })
    }
}
