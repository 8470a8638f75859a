//! When the assessor accepts no plan: graph G's, if its rehearsal in the twin passes on the
//! wall as seen and on `fallback_variants` other walls the same faces could be (each edge moved
//! again within the noise); otherwise the order is refused and goes to a person.

use stackpick_schemas::{Plan, StepKind};
use stackpick_twin::SupportGraph;
use stackpick_twin::perceive::perturb_faces;

use super::Min;
use super::search::{Search, rehearse_on};
use crate::graph_g::GraphG;
use crate::{Wall, list, rebuilt};

/// Graph G's plan as the fallback, or a refusal; `how` is what the search tried.
pub(super) fn graph_g_or_refuse(
    min: &Min,
    s: &mut Search<'_>,
    wall: &Wall,
    targets: &[u32],
    g: &SupportGraph,
    how: &[String],
) -> Plan {
    let mut p = GraphG.plan_with(wall, targets, g);
    let order: Vec<u32> = p.steps.iter().map(|st| st.box_id).collect();
    // The first step that fails, with the boxes it moves; None when every rehearsal passed.
    let rehearsal = if min.cfg.max_rehearsals > 0 {
        s.max_rehearsals = usize::MAX;
        let mut bad = s.rehearse(&order).flatten();
        for v in 0..min.cfg.fallback_variants {
            if bad.is_some() || wall.noise_m <= 0.0 {
                break;
            }
            let variant = Wall {
                faces: perturb_faces(&wall.faces, wall.noise_m, 0xfa11 + v as u64),
                ..wall.clone()
            };
            bad = rehearse_on(&rebuilt(&variant), &order, &s.physics, wall.noise_m);
        }
        bad
    } else {
        None
    };
    let searched = if how.is_empty() {
        "greedy repair did not converge".to_owned()
    } else {
        how.join(", ")
    };
    p.planner = "min".to_owned();
    p.assessments = s.memo.len();
    let assessor = min.assessor.name();
    let budget = min.cfg.max_assessments;
    match rehearsal {
        None => {
            p.fallback = true;
            p.explanation = format!(
                "min: no plan the {assessor} assessor accepts within {budget} assessments \
                 ({searched}); fell back to graph G{} — {}",
                if min.cfg.max_rehearsals > 0 {
                    ", whose rehearsal in the twin passed"
                } else {
                    ""
                },
                p.explanation
            );
        }
        Some((k, moving)) => {
            p.refused = true;
            p.explanation = format!(
                "min: refused — no plan the {assessor} assessor accepts within {budget} \
                 assessments ({searched}), and graph G's plan fails its rehearsal in the twin \
                 (removing box {} moves box(es) {}); the order needs a person",
                order[k],
                list(&moving)
            );
            p.steps.clear();
        }
    }
    debug_assert!(p.refused || p.steps.iter().any(|s| s.kind == StepKind::Pick));
    p
}
