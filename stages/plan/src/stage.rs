//! The plan node: the verdict on the complement (and the wall it was made of) in, a plan out.

use stackpick_classify::stage::Classified;
use stackpick_schemas::Shelf;
use stackpick_schemas::events::{Body, StageId};
use stackpick_schemas::msg::PlanMade;
use stackpick_stage::{Ctx, Stage, StageError};

use crate::{Planner, Wall};

/// The plan stage: plans on the wall as seen, taking the classify stage's verdict instead of
/// asking its assessor about the same complement again.
pub struct Plan {
    pub planner: Box<dyn Planner>,
    pub shelf: Shelf,
    pub friction: f64,
    /// Error expected on each face edge (m).
    pub noise_m: f64,
}

impl Stage for Plan {
    type In = Classified;
    type Out = PlanMade;
    const ID: StageId = StageId::Plan;

    fn process(&mut self, _ctx: &mut Ctx<'_>, c: &Classified) -> Result<PlanMade, StageError> {
        let wall = Wall {
            faces: c.faces.clone(),
            shelf: self.shelf,
            friction: self.friction,
            noise_m: self.noise_m,
        };
        let plan = self
            .planner
            .plan_given(&wall, &c.targets, Some(&c.assessment))
            .map_err(|e| StageError::new(e.to_string()))?;
        Ok(PlanMade {
            frame: c.frame,
            plan,
            faces: c.faces.clone(),
            exposure: c.exposure.clone(),
        })
    }

    fn events(&self, p: &PlanMade) -> Vec<Body> {
        vec![Body::Planned {
            frame: p.frame,
            plan: p.plan.clone(),
        }]
    }
}
