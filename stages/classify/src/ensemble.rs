//! The decision policy over several assessors.
//!
//! Safety first: a false "stable" drops boxes, an unneeded set-aside costs seconds. The default
//! policy, [`Policy::Unanimous`], calls a complement stable only when every member does;
//! P(stable) is the smallest member's. Members are asked in the order given and the ensemble
//! stops at the first that says unstable (the verdict cannot change), so put cheap members
//! first: a planner asks about many intermediate walls, most of them unstable. [`Policy::Mean`] averages P(stable) and compares it with
//! a threshold (default 0.5). A member that fails (a missing image, a solver error) makes the
//! ensemble fail rather than decide without it.

use crate::{AssessError, Assessment, Complement, Explanation, StabilityAssessor};

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Policy {
    /// Stable only if all members say stable.
    Unanimous,
    /// Stable if the mean P(stable) is at least the threshold.
    Mean { threshold: f64 },
}

pub struct Ensemble {
    pub members: Vec<Box<dyn StabilityAssessor>>,
    pub policy: Policy,
    name: String,
}

impl Ensemble {
    pub fn new(members: Vec<Box<dyn StabilityAssessor>>, policy: Policy) -> Self {
        Self {
            members,
            policy,
            name: "ensemble".to_owned(),
        }
    }
}

impl StabilityAssessor for Ensemble {
    fn name(&self) -> &str {
        &self.name
    }

    fn needs_image(&self) -> bool {
        self.members.iter().any(|m| m.needs_image())
    }

    fn assess(&self, c: &Complement) -> Result<Assessment, AssessError> {
        let mut answers: Vec<(String, Assessment)> = Vec::with_capacity(self.members.len());
        for m in &self.members {
            let a = m.assess(c)?;
            let stop = self.policy == Policy::Unanimous && !a.stable;
            answers.push((m.name().to_owned(), a));
            if stop {
                break;
            }
        }
        let (p_stable, stable) = match self.policy {
            Policy::Unanimous => (
                answers.iter().map(|(_, a)| a.p_stable).fold(1.0, f64::min),
                answers.iter().all(|(_, a)| a.stable),
            ),
            Policy::Mean { threshold } => {
                let p = answers.iter().map(|(_, a)| a.p_stable).sum::<f64>()
                    / answers.len().max(1) as f64;
                (p, p >= threshold)
            }
        };
        let mut boxes: Vec<u32> = Vec::new();
        let mut parts = Vec::new();
        for (name, a) in &answers {
            parts.push(format!(
                "{name}: {} (p {:.2}){}",
                if a.stable { "stable" } else { "unstable" },
                a.p_stable,
                a.explanation
                    .as_ref()
                    .map(|e| format!(" — {}", e.reason))
                    .unwrap_or_default()
            ));
            if let Some(e) = &a.explanation {
                boxes.extend(&e.boxes);
            }
        }
        boxes.sort_unstable();
        boxes.dedup();
        Ok(Assessment {
            p_stable,
            stable,
            explanation: Some(Explanation {
                boxes,
                reason: parts.join("; "),
            }),
        })
    }
}
