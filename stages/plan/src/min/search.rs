//! One candidate plan of [`super::Min`] checked: the free support-graph test, the assessor on
//! every wall on the way (answers cached), and the rehearsal in the twin of the perceived wall.

use std::collections::{BTreeSet, HashMap};

use stackpick_classify::observed::{near_removal, touch_tol, traced_to_removal};
use stackpick_classify::{Assessment, StabilityAssessor};
use stackpick_schemas::Scene;
use stackpick_twin::{
    PhysicsConfig, Support, SupportGraph, execute_removals_judged, label_removal,
};

use crate::{PlanError, Wall, assess_without, list, top_down, verdict};

/// Outcome of checking one candidate set of set-asides.
pub(super) enum Check {
    Valid,
    /// The wall after removing `order[step]` is not stable: `moving` boxes named.
    Invalid {
        step: usize,
        moving: Vec<u32>,
        why: String,
    },
    OutOfBudget,
}

pub(super) struct Search<'a> {
    pub(super) wall: &'a Wall,
    pub(super) assessor: &'a dyn StabilityAssessor,
    pub(super) g: &'a SupportGraph,
    pub(super) targets: &'a [u32],
    pub(super) memo: HashMap<Vec<u32>, Assessment>,
    pub(super) budget: usize,
    pub(super) scene: &'a Scene,
    pub(super) physics: PhysicsConfig,
    pub(super) rehearsed: HashMap<Vec<u32>, Option<(usize, Vec<u32>)>>,
    pub(super) max_rehearsals: usize,
    /// The classify stage's verdict on the wall without exactly the targets (sorted), used in
    /// place of asking the assessor again.
    pub(super) given: Option<(Vec<u32>, Assessment)>,
}

impl Search<'_> {
    fn assess(&mut self, removed: &BTreeSet<u32>) -> Result<Option<Assessment>, PlanError> {
        let key: Vec<u32> = removed.iter().copied().collect();
        if let Some(a) = self.memo.get(&key) {
            return Ok(Some(a.clone()));
        }
        if self.memo.len() >= self.budget {
            return Ok(None);
        }
        let a = match &self.given {
            Some((k, a)) if *k == key => a.clone(),
            _ => assess_without(self.assessor, self.wall, removed)?,
        };
        self.memo.insert(key, a.clone());
        Ok(Some(a))
    }

    pub(super) fn order(&self, set: &BTreeSet<u32>) -> Vec<u32> {
        top_down(
            self.wall,
            set.iter().copied().chain(self.targets.iter().copied()),
        )
    }

    /// A box still on the wall whose every support has been removed: it falls for sure.
    fn falls(&self, removed: &BTreeSet<u32>) -> Option<u32> {
        self.wall.faces.iter().map(|f| f.id).find(|&b| {
            if removed.contains(&b) {
                return false;
            }
            let sup = self.g.supports_of(b);
            !sup.is_empty()
                && sup.iter().all(|(s, _)| match s {
                    Support::Floor => false,
                    Support::Box(i) => removed.contains(i),
                })
        })
    }

    pub(super) fn check(&mut self, set: &BTreeSet<u32>) -> Result<Check, PlanError> {
        let order = self.order(set);
        let prefixes: Vec<BTreeSet<u32>> = (1..=order.len())
            .map(|k| order[..k].iter().copied().collect())
            .collect();
        // Free: a box left resting only on removed boxes.
        for (k, r) in prefixes.iter().enumerate() {
            if let Some(b) = self.falls(r) {
                return Ok(Check::Invalid {
                    step: k,
                    moving: vec![b],
                    why: format!("box {b} would rest only on removed boxes"),
                });
            }
        }
        // The final wall first (it rules out most candidates), then the steps in order.
        let n = order.len();
        for k in std::iter::once(n - 1).chain(0..n - 1) {
            match self.assess(&prefixes[k])? {
                None => return Ok(Check::OutOfBudget),
                Some(a) if a.stable => {}
                Some(a) => {
                    return Ok(Check::Invalid {
                        step: k,
                        moving: a
                            .explanation
                            .as_ref()
                            .map(|e| e.boxes.clone())
                            .unwrap_or_default(),
                        why: format!("{}: {}", self.assessor.name(), verdict(&a)),
                    });
                }
            }
        }
        if self.max_rehearsals == 0 {
            return Ok(Check::Valid);
        }
        match self.rehearse(&order) {
            None => Ok(Check::OutOfBudget),
            Some(None) => Ok(Check::Valid),
            Some(Some((k, moving))) => Ok(Check::Invalid {
                step: k,
                why: format!(
                    "rehearsed in the twin: removing box {} moves box(es) {}",
                    order[k],
                    list(&moving)
                ),
                moving,
            }),
        }
    }

    /// The plan executed in the twin of the perceived wall: the first step that moves (or
    /// lets creep) a box, with those boxes; None when out of rehearsals.
    pub(super) fn rehearse(&mut self, order: &[u32]) -> Option<Option<(usize, Vec<u32>)>> {
        if let Some(r) = self.rehearsed.get(order) {
            return Some(r.clone());
        }
        if self.rehearsed.len() >= self.max_rehearsals {
            return None;
        }
        let bad = rehearse_on(self.scene, order, &self.physics, self.wall.noise_m);
        self.rehearsed.insert(order.to_vec(), bad.clone());
        Some(bad)
    }
}

/// `order` executed in the twin of `scene`: the first step that moves (or lets creep) a box,
/// with those boxes. The camera saw the wall standing, so motion the twin cannot trace to a box
/// the plan has removed (through a chain of moving boxes touching it) is its model's error and
/// does not count (`stackpick_classify::observed::traced_to_removal`). (Also excusing boxes the
/// twin moves with nothing removed, far from the removals, refused as many orders on the
/// development walls and costs a simulation more.)
pub(super) fn rehearse_on(
    scene: &Scene,
    order: &[u32],
    physics: &PhysicsConfig,
    noise_m: f64,
) -> Option<(usize, Vec<u32>)> {
    let tol = touch_tol(noise_m);
    // Boxes the twin moves with nothing removed, over as long as the plan takes, that the plan
    // neither removes nor comes near: held in place, so their fall does not start a collapse the camera
    // would not see.
    let all: BTreeSet<u32> = order.iter().copied().collect();
    let near = near_removal(scene, &all, tol);
    let null = label_removal(
        scene,
        &[],
        &PhysicsConfig {
            simulate_s: physics.simulate_s * order.len() as f64,
            ..*physics
        },
    );
    let pinned: Vec<u32> = null
        .moved
        .iter()
        .copied()
        .filter(|b| !near.contains(b) && !all.contains(b))
        .collect();
    let counts = |removed: &[u32], moved: Vec<u32>| {
        let removed: BTreeSet<u32> = removed.iter().copied().collect();
        traced_to_removal(scene, &removed, &moved, tol)
    };
    let e = execute_removals_judged(scene, order, physics, &pinned, &counts);
    e.collapsed_at.or(e.drifted_at).map(|k| {
        let s = &e.steps[k];
        let mut v: Vec<u32> = s.moved.iter().chain(&s.drifted).copied().collect();
        v.sort_unstable();
        v.dedup();
        (k, v)
    })
}
