//! The physics-based assessors on hand-built scenes (answers from geometry) and on generated
//! complements, and the ensemble policy.

use stackpick_classify::ensemble::{Ensemble, Policy};
use stackpick_classify::statics::StaticsAssessor;
use stackpick_classify::twin::TwinAssessor;
use stackpick_classify::{AssessError, Assessment, Complement, StabilityAssessor};
use stackpick_schemas::{FaceRect, Scene};
use stackpick_tests::handmade;
use stackpick_twin::{PhysicsConfig, complement_faces, generate_scene, label_scene};

/// The complement with its targets' faces: the wall it is cut from was seen standing.
fn complement(s: &Scene) -> Complement {
    let all = complement_faces(s, &[]);
    Complement {
        removed: all
            .iter()
            .filter(|f| s.targets.contains(&f.id))
            .copied()
            .collect(),
        ..complement_alone(s)
    }
}

/// The complement judged alone.
fn complement_alone(s: &Scene) -> Complement {
    Complement {
        faces: complement_faces(s, &s.targets),
        removed: Vec::new(),
        shelf: s.shelf,
        friction: s.friction,
        noise_m: 0.0,
        image: None,
    }
}

#[test]
fn statics_and_twin_answer_every_handmade_scene_as_geometry_does() {
    let statics = StaticsAssessor::default();
    let twin = TwinAssessor::default();
    for h in handmade() {
        for (c, a) in [complement(&h.scene), complement_alone(&h.scene)]
            .into_iter()
            .flat_map(|c| [(c.clone(), &statics as &dyn StabilityAssessor), (c, &twin)])
        {
            let r = a.assess(&c).unwrap();
            assert_eq!(
                r.stable,
                h.expect_stable,
                "{} on {}: {r:?} ({})",
                a.name(),
                h.scene.id,
                h.why
            );
            if !r.stable {
                let e = r.explanation.expect("an unstable verdict explains itself");
                assert!(!e.boxes.is_empty() && !e.reason.is_empty());
            }
            assert!((0.0..=1.0).contains(&r.p_stable));
            assert_eq!(
                r.stable,
                r.p_stable >= 0.5,
                "{}: p and verdict agree",
                a.name()
            );
        }
    }
}

#[test]
fn statics_names_the_boxes_that_cannot_be_balanced() {
    let s = handmade()
        .into_iter()
        .find(|h| h.scene.id == "cantilever-counterweight-removed")
        .unwrap()
        .scene;
    let r = StaticsAssessor::default().assess(&complement(&s)).unwrap();
    assert_eq!(r.explanation.unwrap().boxes, vec![2], "the plank");
    let s = handmade()
        .into_iter()
        .find(|h| h.scene.id == "tower-second")
        .unwrap()
        .scene;
    let e = StaticsAssessor::default()
        .assess(&complement(&s))
        .unwrap()
        .explanation
        .unwrap();
    assert!(
        e.reason.contains("nothing under box(es) [2]"),
        "{}",
        e.reason
    );
}

fn leaning_scene(neighbour_x: f64) -> Scene {
    let line = format!(
        r#"{{"format":"stackpick.scene/1","id":"lean","shelf":{{"width":1.5,"height":1.2,"depth":0.6}},"boxes":[{{"id":0,"x":0.1,"y":0.0,"w":0.3,"h":0.3,"d":0.4}},{{"id":1,"x":0.32,"y":0.3,"w":0.18,"h":0.3,"d":0.4}},{{"id":2,"x":{neighbour_x},"y":0.0,"w":0.3,"h":0.7,"d":0.4}}],"targets":[]}}"#
    );
    stackpick_twin::scene::parse_scene_line(std::path::Path::new("lean"), 1, &line).unwrap()
}

/// Box 1's centre is 1 cm beyond the edge of box 0 under it. With a tall neighbour 4 mm away it
/// leans on it (under a degree) and stays: a side contact balances it. Without the neighbour
/// it tips. Statics (side contacts within its gap) and the twin agree with each other and
/// with the labeller.
#[test]
fn side_contacts_hold_a_leaning_box() {
    let cfg = PhysicsConfig::default();
    let statics = StaticsAssessor::default();
    let twin = TwinAssessor::default();
    let near = leaning_scene(0.504);
    let far = leaning_scene(1.0);
    assert!(label_scene(&near, &cfg).stable);
    assert!(!label_scene(&far, &cfg).stable);
    for a in [&statics as &dyn StabilityAssessor, &twin] {
        assert!(
            a.assess(&complement(&near)).unwrap().stable,
            "{} near",
            a.name()
        );
        let r = a.assess(&complement(&far)).unwrap();
        assert!(!r.stable, "{} far", a.name());
        assert!(r.explanation.unwrap().boxes.contains(&1));
    }
}

/// On exact geometry both agree with the labels on nearly every generated complement.
#[test]
fn physics_assessors_agree_with_labels_on_generated_scenes() {
    let cfg = PhysicsConfig::default();
    let statics = StaticsAssessor::default();
    let twin = TwinAssessor::default();
    let (mut n, mut statics_ok, mut twin_ok) = (0, 0, 0);
    for i in 0..80 {
        let s = generate_scene(123, i, &[1, 2, 3, 4], &cfg);
        let truth = label_scene(&s, &cfg).stable;
        let c = complement(&s);
        n += 1;
        statics_ok += (statics.assess(&c).unwrap().stable == truth) as usize;
        twin_ok += (twin.assess(&c).unwrap().stable == truth) as usize;
    }
    assert!(statics_ok * 100 >= n * 92, "statics {statics_ok}/{n}");
    assert!(twin_ok * 100 >= n * 95, "twin {twin_ok}/{n}");
}

struct Fixed(&'static str, f64);

impl StabilityAssessor for Fixed {
    fn name(&self) -> &str {
        self.0
    }
    fn assess(&self, _: &Complement) -> Result<Assessment, AssessError> {
        Ok(Assessment {
            p_stable: self.1,
            stable: self.1 >= 0.5,
            explanation: None,
        })
    }
}

struct Failing;

impl StabilityAssessor for Failing {
    fn name(&self) -> &str {
        "failing"
    }
    fn assess(&self, _: &Complement) -> Result<Assessment, AssessError> {
        Err(AssessError::NoImage {
            assessor: "failing",
        })
    }
}

#[test]
fn ensemble_policies_lean_to_unstable() {
    let c = complement(&handmade()[0].scene);
    let e = Ensemble::new(
        vec![Box::new(Fixed("a", 0.9)), Box::new(Fixed("b", 0.3))],
        Policy::Unanimous,
    );
    let r = e.assess(&c).unwrap();
    assert!(!r.stable);
    assert_eq!(r.p_stable, 0.3);
    assert!(r.explanation.unwrap().reason.contains("b: unstable"));
    let e = Ensemble::new(
        vec![Box::new(Fixed("a", 0.9)), Box::new(Fixed("b", 0.7))],
        Policy::Unanimous,
    );
    assert!(e.assess(&c).unwrap().stable);
    let e = Ensemble::new(
        vec![Box::new(Fixed("a", 0.9)), Box::new(Fixed("b", 0.3))],
        Policy::Mean { threshold: 0.5 },
    );
    assert!(e.assess(&c).unwrap().stable, "mean 0.6 ≥ 0.5");
    let e = Ensemble::new(
        vec![Box::new(Fixed("a", 0.9)), Box::new(Fixed("b", 0.3))],
        Policy::Mean { threshold: 0.7 },
    );
    assert!(!e.assess(&c).unwrap().stable);
    // A failing member fails the ensemble: it never decides without it.
    let e = Ensemble::new(
        vec![Box::new(Fixed("a", 0.9)), Box::new(Failing)],
        Policy::Unanimous,
    );
    assert!(e.assess(&c).is_err());
    // Unanimous stops at the first "unstable": the members after it are not asked (here one
    // that would fail), and the verdict is the same as if they had been.
    let e = Ensemble::new(
        vec![Box::new(Fixed("b", 0.3)), Box::new(Failing)],
        Policy::Unanimous,
    );
    let r = e.assess(&c).unwrap();
    assert!(!r.stable);
    assert!(!r.explanation.unwrap().reason.contains("failing"));
}

/// A box balanced 3 mm inside its support's edge is refused by statics' 5 mm margin, also in
/// the wall seen standing. Removing a box far from it, the observation excuses it; removing the
/// box on top of it (which held its centre of gravity well inside the edge) it counts.
#[test]
fn the_wall_seen_standing_excuses_only_what_the_removal_did_not_touch() {
    let f = |id, x, y, w, h| FaceRect { id, x, y, w, h };
    let support = f(0, 0.10, 0.0, 0.30, 0.30);
    // Centre at 0.397: 3 mm inside the support's right edge (0.40), nothing else under it.
    let marginal = f(1, 0.247, 0.30, 0.30, 0.20);
    let far = f(2, 1.20, 0.0, 0.30, 0.30);
    let shelf = stackpick_schemas::Shelf {
        width: 2.0,
        height: 1.5,
        depth: 0.6,
        side_walls: true,
    };
    let judge = |faces: Vec<FaceRect>, removed: Vec<FaceRect>| {
        StaticsAssessor::default()
            .assess(&Complement {
                faces,
                removed,
                shelf,
                friction: 0.5,
                noise_m: 0.0,
                image: None,
            })
            .unwrap()
    };
    // Alone, the complement without the far box fails on the marginal one.
    let alone = judge(vec![support, marginal], vec![]);
    assert!(!alone.stable);
    assert_eq!(alone.explanation.unwrap().boxes, vec![1]);
    // With the far box as removed from a wall seen standing: excused.
    let seen = judge(vec![support, marginal], vec![far]);
    assert!(seen.stable, "{seen:?}");
    assert!(seen.explanation.unwrap().reason.contains("[1]"));
    // A box on the marginal one, its centre 5 cm left of the edge, brings the pair's centre of
    // gravity (weights 0.06 and 0.01 by face area) to 0.390, 1 cm inside: the whole wall balances, so removing it leaves a box that fails
    // where it did not before, next to the removal.
    let on_top = f(3, 0.30, 0.50, 0.10, 0.10);
    let whole = judge(vec![support, marginal, far, on_top], vec![]);
    assert!(whole.stable, "{whole:?}");
    let lifted = judge(vec![support, marginal, far], vec![on_top]);
    assert!(!lifted.stable, "{lifted:?}");
    assert_eq!(lifted.explanation.unwrap().boxes, vec![1]);
}

/// A box held only by friction between two neighbours it touches (nothing under it): with the
/// geometry known statics lets the touching faces carry friction and balances it; seen within
/// ±1 cm the faces may not touch at all, no pre-stress between them can be assumed, and it falls.
#[test]
fn seen_through_noise_touching_neighbours_wedge_nothing_in() {
    let f = |id, x, y, w, h| FaceRect { id, x, y, w, h };
    let faces = vec![
        f(0, 0.10, 0.0, 0.30, 0.50),
        f(1, 0.40, 0.20, 0.20, 0.30),
        f(2, 0.60, 0.0, 0.30, 0.50),
    ];
    let judge = |noise_m: f64| {
        StaticsAssessor::default()
            .assess(&Complement {
                faces: faces.clone(),
                removed: Vec::new(),
                shelf: stackpick_schemas::Shelf {
                    width: 2.0,
                    height: 1.5,
                    depth: 0.6,
                    side_walls: true,
                },
                friction: 0.5,
                noise_m,
                image: None,
            })
            .unwrap()
    };
    assert!(judge(0.0).stable, "{:?}", judge(0.0));
    let seen = judge(0.01);
    assert!(!seen.stable, "{seen:?}");
    assert_eq!(seen.explanation.unwrap().boxes, vec![1]);
}
