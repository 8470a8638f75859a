//! The paper's Algorithm 1.

use std::collections::BTreeSet;
use std::sync::Arc;

use stackpick_classify::{Assessment, StabilityAssessor};
use stackpick_schemas::{Plan, PlanStep, StepKind};

use crate::{
    PlanError, Planner, Wall, assess_without, check_targets, support_graph, top_down, verdict,
};

/// The paper's Algorithm 1, applied to the targets one at a time, top-down: if the assessor
/// calls the wall without the target stable, pick it directly; otherwise graph G for it.
pub struct Paper {
    pub assessor: Arc<dyn StabilityAssessor>,
}

impl Planner for Paper {
    fn name(&self) -> &str {
        "paper"
    }

    fn plan(&self, wall: &Wall, targets: &[u32]) -> Result<Plan, PlanError> {
        self.plan_given(wall, targets, None)
    }

    fn plan_given(
        &self,
        wall: &Wall,
        targets: &[u32],
        given: Option<&Assessment>,
    ) -> Result<Plan, PlanError> {
        let targets = check_targets(wall, targets)?;
        let all: BTreeSet<u32> = targets.iter().copied().collect();
        let g = support_graph(wall);
        let mut removed: BTreeSet<u32> = BTreeSet::new();
        let mut steps = Vec::new();
        let mut parts = Vec::new();
        let mut assessments = 0;
        for t in top_down(wall, targets.iter().copied()) {
            let mut without = removed.clone();
            without.insert(t);
            let a = match given {
                Some(a) if without == all => a.clone(),
                _ => assess_without(self.assessor.as_ref(), wall, &without)?,
            };
            assessments += 1;
            if a.stable {
                parts.push(format!("target {t}: complement stable, picked directly"));
                steps.push(PlanStep {
                    kind: StepKind::Pick,
                    box_id: t,
                    reason: format!(
                        "the wall without it is stable ({}: {})",
                        self.assessor.name(),
                        verdict(&a)
                    ),
                });
            } else {
                let above: Vec<u32> = top_down(
                    wall,
                    g.above(t).into_iter().filter(|b| !removed.contains(b)),
                );
                parts.push(format!(
                    "target {t}: complement unstable, graph G sets aside {}",
                    above.len()
                ));
                for &b in &above {
                    steps.push(PlanStep {
                        kind: StepKind::SetAside,
                        box_id: b,
                        reason: format!(
                            "rests on target {t}, whose removal the {} assessor calls unsafe \
                             ({}); graph G",
                            self.assessor.name(),
                            verdict(&a)
                        ),
                    });
                    removed.insert(b);
                }
                steps.push(PlanStep {
                    kind: StepKind::Pick,
                    box_id: t,
                    reason: "target; everything resting on it has been set aside".to_owned(),
                });
            }
            removed.insert(t);
        }
        Ok(Plan {
            planner: "paper".to_owned(),
            targets,
            steps,
            explanation: format!("Algorithm 1 per target: {}", parts.join("; ")),
            fallback: false,
            refused: false,
            assessments,
        })
    }
}
