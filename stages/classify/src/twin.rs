//! The twin assessor: the complement rebuilt from what perception sees and simulated in the
//! rapier twin with the labeller's protocol and thresholds.
//!
//! When the removed faces are known ([`Complement::removed`]) it runs the labeller's protocol on
//! the wall as seen: the whole wall settles, the removed boxes go, 2 s. The camera saw that wall
//! standing ([`crate::observed`]): boxes that move that far in it with nothing removed, away
//! from the removal, are held in place, and motion not traced to the removal through a chain of
//! moving boxes does not count. Otherwise the complement is spawned as seen and
//! its motion measured from the spawn over the label's whole time (0.5 s + 2 s).
//!
//! On exact geometry this repeats the labeller's own simulation (its clean score proves
//! little); with perception noise it is what the live twin can do.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use stackpick_twin::{PhysicsConfig, label_removal, label_removal_pinned};

use crate::observed::{Observed, touch_tol, traced_to_removal};
use crate::{AssessError, Assessment, Complement, Explanation, StabilityAssessor};

/// Whole walls simulated with nothing removed kept per assessor (a planner asks about many
/// complements of one wall).
const NULL_RUNS_KEPT: usize = 64;

#[derive(Debug, Clone)]
pub struct TwinAssessor {
    /// Solver and thresholds; `settle_s`/`simulate_s` are those of the complement spawned as
    /// seen. The whole-wall protocol uses the labeller's times.
    pub physics: PhysicsConfig,
    /// Boxes that move in a whole wall with nothing removed, by the wall's geometry.
    null_runs: Arc<Mutex<HashMap<Vec<u64>, Vec<u32>>>>,
}

impl TwinAssessor {
    pub fn new(physics: PhysicsConfig) -> Self {
        Self {
            physics,
            null_runs: Arc::default(),
        }
    }
}

impl Default for TwinAssessor {
    /// The labeller's solver and thresholds; a complement alone is spawned as seen (there are
    /// no targets to settle with first), so motion is measured from the spawn over the label's
    /// whole simulated time (0.5 s + 2 s).
    fn default() -> Self {
        let label = PhysicsConfig::default();
        Self::new(PhysicsConfig {
            settle_s: 0.0,
            simulate_s: label.settle_s + label.simulate_s,
            ..label
        })
    }
}

impl StabilityAssessor for TwinAssessor {
    fn name(&self) -> &str {
        "twin"
    }

    fn assess(&self, c: &Complement) -> Result<Assessment, AssessError> {
        let o = Observed::of(c);
        let label = PhysicsConfig::default();
        let (l, excused_boxes) = if o.conditioned() {
            let cfg = PhysicsConfig {
                settle_s: label.settle_s,
                simulate_s: label.simulate_s,
                ..self.physics
            };
            let removed: Vec<u32> = o.removed.iter().copied().collect();
            // Boxes the twin cannot hold still with nothing removed, far from the removal, are
            // held where they are; motion not traced to the removal does not count.
            let tol = touch_tol(c.noise_m);
            let null = self.null_run(&o, &cfg);
            let near = o.affected(tol);
            let pinned: Vec<u32> = null.iter().copied().filter(|b| !near.contains(b)).collect();
            let mut l = label_removal_pinned(&o.whole, &removed, &cfg, &pinned);
            l.moved_in_settle.clear();
            let traced = traced_to_removal(&o.whole, &o.removed, &l.moved, tol);
            let mut ex = pinned;
            ex.extend(l.moved.iter().filter(|b| !traced.contains(b)));
            ex.sort_unstable();
            l.moved = traced;
            l.stable = l.moved.is_empty();
            (l, ex)
        } else {
            (label_removal(&o.complement, &[], &self.physics), Vec::new())
        };
        // How far past (or short of) the thresholds the decisive motion went.
        let m = (l.max_displacement_m / self.physics.displacement_threshold_m)
            .max(l.max_rotation_deg / self.physics.rotation_threshold_deg);
        let mut p_stable = 1.0 / (1.0 + (4.0 * (m - 1.0)).exp());
        if l.stable && !excused_boxes.is_empty() {
            // The largest motion was an excused box's.
            p_stable = p_stable.max(0.9);
        }
        let mut moved = l.moved_in_settle.clone();
        moved.extend(&l.moved);
        moved.sort_unstable();
        moved.dedup();
        let explanation = if !moved.is_empty() {
            Some(Explanation {
                reason: format!(
                    "in simulation box(es) {moved:?} move (largest {:.3} m, {:.1}°)",
                    l.max_displacement_m, l.max_rotation_deg
                ),
                boxes: moved,
            })
        } else if !excused_boxes.is_empty() {
            Some(Explanation {
                boxes: Vec::new(),
                reason: format!(
                    "box(es) {excused_boxes:?} move in the twin of the wall seen standing too, \
                     and nothing near them was removed"
                ),
            })
        } else {
            None
        };
        Ok(Assessment {
            p_stable,
            stable: l.stable,
            explanation,
        })
    }
}

impl TwinAssessor {
    /// Boxes that move beyond the thresholds in the whole wall with nothing removed.
    fn null_run(&self, o: &Observed, cfg: &PhysicsConfig) -> Vec<u32> {
        let key: Vec<u64> = o
            .whole
            .boxes
            .iter()
            .flat_map(|b| {
                [
                    b.id as u64,
                    b.x.to_bits(),
                    b.y.to_bits(),
                    b.w.to_bits(),
                    b.h.to_bits(),
                ]
            })
            .collect();
        if let Some(v) = self.null_runs.lock().expect("null-run cache").get(&key) {
            return v.clone();
        }
        let v = label_removal(&o.whole, &[], cfg).moved;
        let mut cache = self.null_runs.lock().expect("null-run cache");
        if cache.len() >= NULL_RUNS_KEPT {
            cache.clear();
        }
        cache.insert(key, v.clone());
        v
    }
}
