//! The twin assessor: the complement rebuilt from what perception sees and simulated in the
//! rapier twin with the labeller's protocol and thresholds.
//!
//! On exact geometry this repeats the labeller's own simulation (its clean score proves
//! little); with perception noise it is what the live twin can do.

use stackpick_twin::perceive::{RebuildConfig, rebuild_scene};
use stackpick_twin::{PhysicsConfig, label_removal};

use crate::{AssessError, Assessment, Complement, Explanation, StabilityAssessor};

#[derive(Debug, Clone)]
pub struct TwinAssessor {
    pub physics: PhysicsConfig,
}

impl Default for TwinAssessor {
    /// The labeller's solver and thresholds; the complement is spawned as seen (there are no
    /// targets to settle with first), so motion is measured from the spawn over the label's
    /// whole simulated time (0.5 s + 2 s).
    fn default() -> Self {
        let label = PhysicsConfig::default();
        Self {
            physics: PhysicsConfig {
                settle_s: 0.0,
                simulate_s: label.settle_s + label.simulate_s,
                ..label
            },
        }
    }
}

impl StabilityAssessor for TwinAssessor {
    fn name(&self) -> &str {
        "twin"
    }

    fn assess(&self, c: &Complement) -> Result<Assessment, AssessError> {
        let scene = rebuild_scene(
            "complement",
            &c.faces,
            c.shelf,
            c.friction,
            &RebuildConfig::for_noise(c.noise_m),
        );
        let l = label_removal(&scene, &[], &self.physics);
        // How far past (or short of) the thresholds the decisive motion went.
        let m = (l.max_displacement_m / self.physics.displacement_threshold_m)
            .max(l.max_rotation_deg / self.physics.rotation_threshold_deg);
        let p_stable = 1.0 / (1.0 + (4.0 * (m - 1.0)).exp());
        let mut moved = l.moved_in_settle.clone();
        moved.extend(&l.moved);
        moved.sort_unstable();
        moved.dedup();
        Ok(Assessment {
            p_stable,
            stable: l.stable,
            explanation: (!moved.is_empty()).then(|| Explanation {
                reason: format!(
                    "in simulation box(es) {moved:?} move (largest {:.3} m, {:.1}°)",
                    l.max_displacement_m, l.max_rotation_deg
                ),
                boxes: moved,
            }),
        })
    }
}
