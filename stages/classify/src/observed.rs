//! The wall the camera saw standing, as evidence.
//!
//! A complement is judged as what is left of a wall that was seen *standing*. A model of that
//! wall (rebuilt from faces off by up to the noise, one assumed depth, no side friction beyond
//! what touches) may call some of its boxes unbalanced although the camera shows them at rest:
//! they are held by something the model lost (a contact narrower than the noise, a neighbour
//! pressed against them). Such a box is *excused* in the complement when the removal did not
//! change anything around it: it is not in contact with a removed box, not in contact with a box
//! that is, and not resting, directly or through others, on either. A box that fails in the
//! complement and not in the whole wall, or that is near a removal, counts as before.
//!
//! With no removed faces given ([`Complement::removed`] empty) nothing is excused.

use std::collections::BTreeSet;

use stackpick_schemas::{BoxSpec, FaceRect, Scene};
use stackpick_twin::perceive::{RebuildConfig, rebuild_scene};

use crate::Complement;

/// Faces this close (m), plus twice the edge error, touch — for what counts as near a removal
/// and what motion is traced to one (the statics assessor's default side gap).
pub const TOUCH_TOL_M: f64 = 0.005;

/// [`TOUCH_TOL_M`] widened by the error of two edges.
pub fn touch_tol(noise_m: f64) -> f64 {
    TOUCH_TOL_M + 2.0 * noise_m
}

/// The rebuilt whole wall (remaining and removed faces together, so both are made consistent
/// the same way), the complement cut out of it, and the removed ids.
pub struct Observed {
    pub whole: Scene,
    pub complement: Scene,
    pub removed: BTreeSet<u32>,
}

impl Observed {
    /// The rebuilt complement alone when nothing removed is known, else the whole wall too.
    pub fn of(c: &Complement) -> Self {
        let cfg = RebuildConfig::for_noise(c.noise_m);
        let all: Vec<FaceRect> = c.faces.iter().chain(&c.removed).copied().collect();
        let whole = rebuild_scene("wall", &all, c.shelf, c.friction, &cfg);
        let removed: BTreeSet<u32> = c.removed.iter().map(|f| f.id).collect();
        let complement = if removed.is_empty() {
            whole.clone()
        } else {
            Scene {
                id: "complement".to_owned(),
                boxes: whole
                    .boxes
                    .iter()
                    .filter(|b| !removed.contains(&b.id))
                    .copied()
                    .collect(),
                ..whole.clone()
            }
        };
        Self {
            whole,
            complement,
            removed,
        }
    }

    /// Whether there is a whole wall to compare with.
    pub fn conditioned(&self) -> bool {
        !self.removed.is_empty()
    }

    /// Boxes of the complement near the removal ([`near_removal`]).
    pub fn affected(&self, tol: f64) -> BTreeSet<u32> {
        near_removal(&self.whole, &self.removed, tol)
    }
}

/// Boxes of `whole` not in `removed` that are near the removal (see the module documentation):
/// touching a removed box, touching a box that does, or resting, directly or through others, on
/// one of those; `tol` is how far apart two faces may be and still touch (m).
pub fn near_removal(whole: &Scene, removed: &BTreeSet<u32>, tol: f64) -> BTreeSet<u32> {
    let boxes = &whole.boxes;
    let touch = |a: &BoxSpec, b: &BoxSpec| touching(a, b, tol);
    let gone: Vec<&BoxSpec> = boxes.iter().filter(|b| removed.contains(&b.id)).collect();
    let left: Vec<&BoxSpec> = boxes.iter().filter(|b| !removed.contains(&b.id)).collect();
    let mut near: BTreeSet<u32> = left
        .iter()
        .filter(|b| gone.iter().any(|r| touch(b, r)))
        .map(|b| b.id)
        .collect();
    let first: Vec<&BoxSpec> = left
        .iter()
        .copied()
        .filter(|b| near.contains(&b.id))
        .collect();
    for b in &left {
        if first.iter().any(|f| f.id != b.id && touch(b, f)) {
            near.insert(b.id);
        }
    }
    loop {
        let grown: Vec<u32> = left
            .iter()
            .filter(|b| !near.contains(&b.id))
            .filter(|b| {
                left.iter().any(|s| {
                    near.contains(&s.id)
                        && (b.y - (s.y + s.h)).abs() <= tol
                        && b.x.max(s.x) < (b.x + b.w).min(s.x + s.w)
                })
            })
            .map(|b| b.id)
            .collect();
        if grown.is_empty() {
            break;
        }
        near.extend(grown);
    }
    near
}

/// The boxes of `moved` (moving in a simulation of `whole` after `removed` went) whose motion
/// can be traced to the removal: near it ([`near_removal`]) or touching, through a chain of
/// moving boxes, one that is. The rest moved on their own, in a model of a wall the camera saw
/// standing: the model's error, not the removal's effect. Ascending.
pub fn traced_to_removal(
    whole: &Scene,
    removed: &BTreeSet<u32>,
    moved: &[u32],
    tol: f64,
) -> Vec<u32> {
    if moved.is_empty() {
        return Vec::new();
    }
    let near = near_removal(whole, removed, tol);
    let of = |id: u32| whole.boxes.iter().find(|b| b.id == id);
    let mut traced: BTreeSet<u32> = moved.iter().copied().filter(|b| near.contains(b)).collect();
    loop {
        let grown: Vec<u32> = moved
            .iter()
            .copied()
            .filter(|b| !traced.contains(b))
            .filter(|&b| {
                let Some(a) = of(b) else { return true };
                traced
                    .iter()
                    .filter_map(|&t| of(t))
                    .any(|t| touching(a, t, tol))
            })
            .collect();
        if grown.is_empty() {
            break;
        }
        traced.extend(grown);
    }
    traced.into_iter().collect()
}

/// Two boxes' faces are within `tol` of each other along one axis and overlap along the other.
fn touching(a: &BoxSpec, b: &BoxSpec, tol: f64) -> bool {
    let ox = a.x.max(b.x) - (a.x + a.w).min(b.x + b.w); // gap (< 0: overlap)
    let oy = a.y.max(b.y) - (a.y + a.h).min(b.y + b.h);
    (ox <= tol && oy < 0.0) || (oy <= tol && ox < 0.0)
}

/// The boxes of `failing` (judged in the complement) that the observation excuses: they fail in
/// the whole wall too (`failing_whole`) and are not in `affected`.
pub fn excused(failing: &[u32], failing_whole: &[u32], affected: &BTreeSet<u32>) -> Vec<u32> {
    failing
        .iter()
        .copied()
        .filter(|b| failing_whole.contains(b) && !affected.contains(b))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use stackpick_schemas::Shelf;

    fn f(id: u32, x: f64, y: f64, w: f64, h: f64) -> FaceRect {
        FaceRect { id, x, y, w, h }
    }

    fn complement(faces: Vec<FaceRect>, removed: Vec<FaceRect>) -> Complement {
        Complement {
            faces,
            removed,
            shelf: Shelf {
                width: 3.0,
                height: 2.0,
                depth: 0.6,
                side_walls: true,
            },
            friction: 0.5,
            noise_m: 0.0,
            image: None,
        }
    }

    #[test]
    fn near_means_touching_a_removal_or_a_box_that_does_and_what_rests_on_them() {
        // Floor row 0..4 pushed together, 5 on 1, 6 on 5, 7 far right on the floor.
        let faces = vec![
            f(0, 0.0, 0.0, 0.3, 0.3),
            f(2, 0.6, 0.0, 0.3, 0.3),
            f(3, 0.9, 0.0, 0.3, 0.3),
            f(4, 1.2, 0.0, 0.3, 0.3),
            f(5, 0.3, 0.3, 0.3, 0.3),
            f(6, 0.3, 0.6, 0.3, 0.3),
            f(7, 2.5, 0.0, 0.3, 0.3),
        ];
        let o = Observed::of(&complement(faces, vec![f(1, 0.3, 0.0, 0.3, 0.3)]));
        assert!(o.conditioned());
        let a = o.affected(0.005);
        // 0, 2 and 5 touch 1; 3 touches 2; 6 rests on 5; 4 and 7 are farther.
        assert_eq!(a.into_iter().collect::<Vec<_>>(), vec![0, 2, 3, 5, 6]);
        assert!(!o.complement.boxes.iter().any(|b| b.id == 1));
        assert_eq!(o.whole.boxes.len(), 8);
    }

    #[test]
    fn motion_counts_when_a_chain_of_moving_boxes_leads_to_the_removal() {
        // A column 0 (floor) - 1 - 2 - 3 (top), removed 1; box 5 far away on the floor with 6 on
        // it; 7 on the floor beside the column's foot.
        let faces = vec![
            f(0, 0.0, 0.0, 0.3, 0.3),
            f(2, 0.0, 0.6, 0.3, 0.3),
            f(3, 0.0, 0.9, 0.3, 0.3),
            f(5, 2.0, 0.0, 0.3, 0.3),
            f(6, 2.0, 0.3, 0.3, 0.3),
            f(7, 0.3, 0.0, 0.3, 0.2),
        ];
        let o = Observed::of(&complement(faces, vec![f(1, 0.0, 0.3, 0.3, 0.3)]));
        let t = |moved: &[u32]| traced_to_removal(&o.whole, &o.removed, moved, 0.005);
        // 3 rests on 2, which rested on the removed 1: near. 6 and 5 move on their own.
        assert_eq!(t(&[3, 5, 6]), vec![3]);
        assert!(t(&[5, 6]).is_empty());
        assert!(t(&[]).is_empty());
        // 7 touches 0, which touched 1 (second ring).
        assert_eq!(t(&[7]), vec![7]);
    }

    #[test]
    fn only_boxes_failing_in_the_whole_wall_and_far_from_the_removal_are_excused() {
        let affected: BTreeSet<u32> = [2, 3].into();
        assert_eq!(excused(&[1, 2, 5], &[1, 2], &affected), vec![1]);
        assert!(excused(&[5], &[], &affected).is_empty());
    }

    #[test]
    fn nothing_removed_known_nothing_conditioned() {
        let o = Observed::of(&complement(vec![f(0, 0.0, 0.0, 0.3, 0.3)], vec![]));
        assert!(!o.conditioned());
        assert!(o.affected(0.005).is_empty());
    }
}
