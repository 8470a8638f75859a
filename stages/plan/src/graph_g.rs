//! Graph G, the reference paper's fallback: everything resting on a target is set aside.

use stackpick_schemas::{Plan, PlanStep, StepKind};
use stackpick_twin::SupportGraph;

use crate::{PlanError, Planner, Wall, boxes_above, check_targets, list, support_graph, top_down};

/// Graph G: set aside everything above the targets, top-down, then pick the targets.
#[derive(Debug, Clone, Default)]
pub struct GraphG;

impl GraphG {
    pub(crate) fn plan_with(&self, wall: &Wall, targets: &[u32], g: &SupportGraph) -> Plan {
        let above = boxes_above(g, targets);
        let steps = top_down(wall, above.iter().copied().chain(targets.iter().copied()))
            .into_iter()
            .map(|id| {
                if targets.contains(&id) {
                    PlanStep {
                        kind: StepKind::Pick,
                        box_id: id,
                        reason: "target; everything resting on it has been set aside".to_owned(),
                    }
                } else {
                    let under: Vec<u32> = targets
                        .iter()
                        .copied()
                        .filter(|&t| g.above(t).contains(&id))
                        .collect();
                    PlanStep {
                        kind: StepKind::SetAside,
                        box_id: id,
                        reason: format!(
                            "rests on target {} directly or through other boxes (graph G)",
                            list(&under)
                        ),
                    }
                }
            })
            .collect();
        Plan {
            planner: "graph-g".to_owned(),
            targets: targets.to_vec(),
            steps,
            explanation: format!(
                "graph G: {} box(es) rest on the target(s) in the support graph; all are set \
                 aside top-down, then the target(s) are picked",
                above.len()
            ),
            fallback: false,
            refused: false,
            assessments: 0,
        }
    }
}

impl Planner for GraphG {
    fn name(&self) -> &str {
        "graph-g"
    }

    fn plan(&self, wall: &Wall, targets: &[u32]) -> Result<Plan, PlanError> {
        let targets = check_targets(wall, targets)?;
        Ok(self.plan_with(wall, &targets, &support_graph(wall)))
    }
}
