//! The rapier3d twin of one shelf and the physics labeller.
//!
//! Label protocol (see [`PhysicsConfig`] for the numbers):
//! 1. spawn every box of the scene where the file puts it (touching, no drops), sleeping off;
//! 2. settle for `settle_s`; a box that moves beyond the thresholds here makes the scene
//!    `base_stable: false` (and the label unstable);
//! 3. record the settled poses, remove the targets, simulate `simulate_s`;
//! 4. the complement is **unstable** iff a remaining box moved more than
//!    `displacement_threshold_m` or turned more than `rotation_threshold_deg` from its settled
//!    pose by the end.
//!
//! The world is stepped single-threaded, so the same scene gives a bit-identical label on one
//! machine whatever the thread count of the caller.

use std::collections::HashMap;

use rapier3d::prelude::*;
use stackpick_schemas::{BoxSpec, Label, PhysicsSettings, Scene};

use crate::scene::{DENSITY_KG_M3, box_mass};
use crate::support::Support;

/// Thickness of the shelf floor and of the uprights in the physics world (m).
const SLAB_M: f32 = 0.05;
/// Contacts with the floor and the uprights get this times the box–box natural frequency.
/// rapier's default doubles it; at our 240 Hz and 16 substeps, 480 Hz (ω·dt ≈ 3.1 per
/// substep) made floor contacts jitter, and a box on a narrow support walked 1.3 cm in 5 s
/// with nothing pushing it (found by the generator's 5-s property test).
const STATIC_FACTOR: f32 = 1.0;

/// Solver and protocol settings of the labeller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhysicsConfig {
    /// Time step (s). Rapier's default 1/60.
    pub dt: f64,
    /// Settling time with every box present (s).
    pub settle_s: f64,
    /// Simulated time after the targets are removed (s); at least 2 s for labels.
    pub simulate_s: f64,
    /// Rapier solver iterations: substeps of each time step (rapier's default 4; ours 16).
    pub solver_iterations: usize,
    /// rapier's stabilization (unbiased relax) passes per substep (rapier's default 1).
    pub stabilization_iterations: usize,
    /// Natural frequency of contacts (Hz), box–box and box–floor/upright alike.
    /// Rapier's default is 30; ours 240, with 16 substeps (ω·dt per substep ≈ 1.6; beyond
    /// about 2 the contacts jitter).
    pub contact_hz: f64,
    /// Damping ratio of contacts (rapier's default 10).
    pub contact_damping: f64,
    /// Coulomb friction at every contact point instead of rapier's simplified model (one
    /// friction constraint per manifold plus a twist constraint).
    pub coulomb_friction: bool,
    /// Let rapier keep a contact pair's points while the pair moved less than its recycle
    /// distance (rapier's default: on, 5 cm).
    pub contact_recycling: bool,
    pub displacement_threshold_m: f64,
    pub rotation_threshold_deg: f64,
    pub gravity_m_s2: f64,
    /// Stop a label's run as soon as its answer is decided: a box has moved more than
    /// [`DECIDED_FACTOR_M`] × the displacement threshold or [`DECIDED_FACTOR_DEG`] × the
    /// rotation threshold from its pose at the start of the phase (settle or after the
    /// removal), so the label is "unstable" whatever the rest of the run does (no box that went
    /// that far came back under the thresholds on the development walls; `bench label` counts
    /// the labels it changes). `moved` then lists the boxes beyond the thresholds at that
    /// moment and the largest motion is the one at that moment. Off by default: the generator,
    /// the twin assessor and the planner's rehearsal need the whole run's `moved`.
    pub stop_when_decided: bool,
    /// A label whose wall moves a box beyond the thresholds while settling with every box
    /// present, but none as far as [`DECIDED_FACTOR_M`] / [`DECIDED_FACTOR_DEG`] times them
    /// (it rocks or sinks; it does not fall), is made again with [`PhysicsConfig::finer`]
    /// (twice the substeps and twice the contact frequency: contacts half as soft under the
    /// same load, the same ω·dt per substep), and that label is the answer
    /// ([`Label::refined`]). A stack's contacts compress under what they carry, and a slender
    /// box or one balanced near its support's edge can rock past the thresholds in the softer
    /// world while a stiffer one (MuJoCo's) holds it. Only such walls pay for it. Off by
    /// default: the generator, the twin assessor and the planner's rehearsal keep one solver.
    pub refine_unsettled: bool,
    /// Two boxes whose faces meet only along an edge or a corner — their extents overlap by
    /// less than [`CORNER_OVERLAP_M`] both across the wall (x) and up it (y) — get no contact.
    /// rapier's box–box contacts are computed from a separating axis, and where two boxes
    /// meet edge to edge (a box beside another's top corner, pushed together with nothing
    /// between them) the vertical axis can win, so a box pulled down past a neighbour's
    /// top edge comes to rest on a support of no width and hangs there (a jam MuJoCo does not
    /// make). On everywhere since session 34: labels, the generator's check, the twin
    /// assessor, the rehearsal, execution and the simulated rack (`false`: rapier's contacts,
    /// `bench agree --keep-corner-contacts`).
    pub drop_corner_contacts: bool,
}

/// Two boxes whose extents overlap by less than this both across and up the wall meet at an
/// edge only ([`PhysicsConfig::drop_corner_contacts`]): half the scene format's millimetre, so
/// the narrowest contact a scene can state (1 mm) is kept and a touch (0 mm) is not.
pub const CORNER_OVERLAP_M: f32 = 0.0005;

/// Boxes whose extents are within this of touching are near one another for the corner filter
/// (a box spawned a millimetre above a neighbour's top, as the scene format rounds, is).
pub const CORNER_NEAR_M: f32 = 0.002;

/// A box that moved this many times the displacement threshold decides a label (3 cm at 1 cm).
/// On the development walls (Table-1 seed 31, skyline seed 101) no box of a wall labelled
/// stable by the whole run ever moved more than 2 cm or turned more than 4°.
pub const DECIDED_FACTOR_M: f64 = 3.0;
/// A box that turned this many times the rotation threshold decides a label (10° at 2°), once
/// its centre is past the displacement threshold too ([`PhysicsConfig::decides`]).
pub const DECIDED_FACTOR_DEG: f64 = 5.0;

impl Default for PhysicsConfig {
    fn default() -> Self {
        Self {
            dt: 1.0 / 60.0,
            settle_s: 0.5,
            simulate_s: 2.0,
            solver_iterations: 16,
            stabilization_iterations: 1,
            contact_hz: 240.0,
            contact_damping: 10.0,
            coulomb_friction: false,
            contact_recycling: true,
            displacement_threshold_m: 0.01,
            rotation_threshold_deg: 2.0,
            gravity_m_s2: 9.81,
            stop_when_decided: false,
            refine_unsettled: false,
            drop_corner_contacts: true,
        }
    }
}

impl PhysicsConfig {
    /// The world plans are executed in (and rehearsed in): the labeller's. (Until the MuJoCo
    /// cross-check it had 8 solver iterations against the labeller's 4, since a wall left
    /// alone crept with 4; at the labeller's 16 substeps and 240 Hz contacts nothing creeps.)
    pub fn execution() -> Self {
        Self::default()
    }

    /// The labeller of datasets and of `stackpick label`: the default protocol, stopping each
    /// run once its answer is decided (see [`PhysicsConfig::stop_when_decided`]).
    pub fn labelling() -> Self {
        Self {
            stop_when_decided: true,
            refine_unsettled: true,
            ..Self::default()
        }
    }

    /// Whether a box that moved this far (m) and turned this far (degrees) decides a label
    /// "unstable": beyond [`DECIDED_FACTOR_M`] × the displacement threshold, or beyond
    /// [`DECIDED_FACTOR_DEG`] × the rotation threshold with its centre past the displacement
    /// threshold too. A box that turned without its centre going a centimetre is rocking on
    /// an edge where it stands (a box that falls takes its centre with it), and it can come
    /// back: a 5 × 8 cm box of skyline wall k204-000016 rocked to 10.9° with its centre 6.6 mm
    /// away while settling and came back to 0.1°.
    pub fn decides(&self, displacement_m: f64, rotation_deg: f64) -> bool {
        displacement_m > DECIDED_FACTOR_M * self.displacement_threshold_m
            || (rotation_deg > DECIDED_FACTOR_DEG * self.rotation_threshold_deg
                && displacement_m > self.displacement_threshold_m)
    }

    /// The solver a label is made again with when its wall rocked while settling
    /// ([`PhysicsConfig::refine_unsettled`]): twice the substeps and twice the contact
    /// frequency, everything else as it was (no further refinement).
    pub fn finer(&self) -> Self {
        Self {
            solver_iterations: 2 * self.solver_iterations,
            contact_hz: 2.0 * self.contact_hz,
            refine_unsettled: false,
            ..*self
        }
    }

    /// The settings as written next to a dataset.
    pub fn settings(&self) -> PhysicsSettings {
        PhysicsSettings {
            dt: self.dt,
            settle_s: self.settle_s,
            simulate_s: self.simulate_s,
            solver_iterations: self.solver_iterations,
            stabilization_iterations: self.stabilization_iterations,
            contact_hz: self.contact_hz,
            contact_damping: self.contact_damping,
            coulomb_friction: self.coulomb_friction,
            contact_recycling: self.contact_recycling,
            displacement_threshold_m: self.displacement_threshold_m,
            rotation_threshold_deg: self.rotation_threshold_deg,
            density_kg_m3: DENSITY_KG_M3,
            gravity_m_s2: self.gravity_m_s2,
            stop_when_decided: self.stop_when_decided,
            refine_unsettled: self.refine_unsettled,
            drop_corner_contacts: self.drop_corner_contacts,
        }
    }

    fn steps(&self, seconds: f64) -> usize {
        (seconds / self.dt).round() as usize
    }
}

/// The contact filter of [`PhysicsConfig::drop_corner_contacts`]: no contact between two
/// colliders whose extents (as they stand now) overlap by less than [`CORNER_OVERLAP_M`] both
/// across (x) and up (y) the wall.
struct CornerFilter;

/// How far two extents overlap along axis `k` (negative: the gap between them).
fn overlap(a: &Aabb, b: &Aabb, k: usize) -> f32 {
    a.maxs[k].min(b.maxs[k]) - a.mins[k].max(b.mins[k])
}

impl PhysicsHooks for CornerFilter {
    fn filter_contact_pair(&self, context: &PairFilterContext) -> Option<SolverFlags> {
        let a = context.colliders[context.collider1].compute_aabb();
        let b = context.colliders[context.collider2].compute_aabb();
        if overlap(&a, &b, 0) < CORNER_OVERLAP_M && overlap(&a, &b, 1) < CORNER_OVERLAP_M {
            None
        } else {
            Some(SolverFlags::default())
        }
    }
}

/// Pose of one box: centre (m) and orientation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxPose {
    pub centre: [f64; 3],
    /// Unit quaternion `[x, y, z, w]`.
    pub rotation: [f64; 4],
}

/// How far one box went between two poses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Motion {
    pub id: u32,
    pub displacement_m: f64,
    pub rotation_deg: f64,
}

/// What a real box is that a scene does not say (and the decision side never sees): its mass,
/// where its centre of mass lies (offset from the box's centre, metres, in the box's frame) and
/// the friction of its faces.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxTruth {
    pub mass_kg: f64,
    pub com_offset_m: [f64; 3],
    pub friction: f64,
}

/// The rapier world of one shelf with its boxes.
pub struct Twin {
    world: PhysicsWorld,
    bodies: Vec<(u32, RigidBodyHandle)>,
    /// What each collider is: the floor or a box (uprights are left out).
    colliders: HashMap<ColliderHandle, Support>,
    index: HashMap<u32, usize>,
    cfg: PhysicsConfig,
    steps_done: usize,
    /// The scene's friction (floor, uprights, and boxes without a hidden truth).
    mu: f32,
}

impl Twin {
    /// Builds the world: floor, uprights (if the shelf has them) and every box of the scene,
    /// in the order of the file.
    pub fn new(scene: &Scene, cfg: &PhysicsConfig) -> Self {
        Self::with_fixed(scene, cfg, |_| false)
    }

    /// As [`Twin::new`], with the boxes for which `fixed(id)` holds made immovable (the rest
    /// of a wall that a check does not need to simulate). Fixed boxes report no motion.
    pub fn with_fixed(scene: &Scene, cfg: &PhysicsConfig, fixed: impl Fn(u32) -> bool) -> Self {
        Self::build(scene, cfg, &fixed, &HashMap::new())
    }

    /// As [`Twin::new`], each box in `truth` with its own mass, centre of mass and friction
    /// (a contact's friction is the mean of its two faces'; the floor and uprights keep the
    /// scene's). Boxes not in `truth` are as the scene says.
    pub fn with_truth(scene: &Scene, cfg: &PhysicsConfig, truth: &HashMap<u32, BoxTruth>) -> Self {
        Self::build(scene, cfg, &|_| false, truth)
    }

    fn build(
        scene: &Scene,
        cfg: &PhysicsConfig,
        fixed: &dyn Fn(u32) -> bool,
        truth: &HashMap<u32, BoxTruth>,
    ) -> Self {
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, -(cfg.gravity_m_s2 as f32), 0.0);
        world.integration_parameters.dt = cfg.dt as f32;
        world.integration_parameters.num_solver_iterations = cfg.solver_iterations;
        world
            .integration_parameters
            .num_internal_stabilization_iterations = cfg.stabilization_iterations;
        // Much stiffer contacts than rapier's default (30 Hz), with the substeps to carry them:
        // soft contacts let stacks sink and rock while settling, and walls MuJoCo holds still
        // (slender boxes, small boxes, centres of mass near a support edge) moved beyond the
        // thresholds (see the README's MuJoCo cross-check).
        let hz = cfg.contact_hz as f32;
        world
            .integration_parameters
            .contact_softness
            .natural_frequency = hz;
        world
            .integration_parameters
            .static_contact_softness
            .natural_frequency = STATIC_FACTOR * hz;
        let zeta = cfg.contact_damping as f32;
        world.integration_parameters.contact_softness.damping_ratio = zeta;
        world
            .integration_parameters
            .static_contact_softness
            .damping_ratio = zeta;
        world.integration_parameters.friction_model = if cfg.coulomb_friction {
            FrictionModel::Coulomb
        } else {
            FrictionModel::Simplified
        };
        world.integration_parameters.contact_recycling = cfg.contact_recycling;
        let mu = scene.friction as f32;
        let s = scene.shelf;
        let (w, h, d) = (s.width as f32, s.height as f32, s.depth as f32);
        let mut colliders = HashMap::new();
        // Floor: top face at y = 0, spanning the shelf.
        let (_, floor) = world.insert(
            RigidBodyBuilder::fixed().translation(Vector::new(w / 2.0, -SLAB_M / 2.0, d / 2.0)),
            ColliderBuilder::cuboid(w / 2.0, SLAB_M / 2.0, d / 2.0)
                .friction(mu)
                .restitution(0.0),
        );
        colliders.insert(floor, Support::Floor);
        if s.side_walls {
            for x in [-SLAB_M / 2.0, w + SLAB_M / 2.0] {
                world.insert(
                    RigidBodyBuilder::fixed().translation(Vector::new(x, h / 2.0, d / 2.0)),
                    ColliderBuilder::cuboid(SLAB_M / 2.0, h / 2.0, d / 2.0)
                        .friction(mu)
                        .restitution(0.0),
                );
            }
        }
        let mut twin = Self {
            world,
            bodies: Vec::with_capacity(scene.boxes.len()),
            colliders,
            index: HashMap::with_capacity(scene.boxes.len()),
            cfg: *cfg,
            steps_done: 0,
            mu,
        };
        for b in &scene.boxes {
            twin.insert_box(b, fixed(b.id), truth.get(&b.id));
        }
        twin
    }

    /// Puts box `b` into the world where its scene line says (fixed, or with its hidden truth).
    fn insert_box(&mut self, b: &BoxSpec, fixed: bool, truth: Option<&BoxTruth>) {
        let centre = Vector::new(
            (b.x + b.w / 2.0) as f32,
            (b.y + b.h / 2.0) as f32,
            (b.d / 2.0) as f32,
        );
        let half = Vector::new((b.w / 2.0) as f32, (b.h / 2.0) as f32, (b.d / 2.0) as f32);
        let shape = ColliderBuilder::cuboid(half.x, half.y, half.z).restitution(0.0);
        let shape = match truth {
            Some(t) => {
                let m = t.mass_kg as f32;
                // A solid box's inertia about its centre of mass (the offset moves the
                // centre; the spread of mass is kept).
                let sq = half * half * 4.0;
                let inertia = Vector::new(sq.y + sq.z, sq.x + sq.z, sq.x + sq.y) * (m / 12.0);
                let com = Vector::new(
                    t.com_offset_m[0] as f32,
                    t.com_offset_m[1] as f32,
                    t.com_offset_m[2] as f32,
                );
                shape
                    .mass_properties(MassProperties::new(com, m, inertia))
                    .friction(t.friction as f32)
            }
            None => shape.mass(box_mass(b) as f32).friction(self.mu),
        };
        let body = if fixed {
            RigidBodyBuilder::fixed()
        } else {
            RigidBodyBuilder::dynamic()
        };
        let (handle, collider) = self
            .world
            .insert(body.translation(centre).can_sleep(false), shape);
        self.colliders.insert(collider, Support::Box(b.id));
        self.index.insert(b.id, self.bodies.len());
        self.bodies.push((b.id, handle));
    }

    /// Puts a new box on the shelf (someone placed it there); false if its id is taken.
    pub fn add_box(&mut self, b: &BoxSpec, truth: Option<&BoxTruth>) -> bool {
        if self.index.contains_key(&b.id) {
            return false;
        }
        self.insert_box(b, false, truth);
        true
    }

    /// Moves box `id` by `(dx, dy)` on the front plane and `dz` in depth (positive: into the
    /// shelf) at once (someone shoved it); false for an unknown id.
    pub fn shift(&mut self, id: u32, dx: f64, dy: f64, dz: f64) -> bool {
        let Some(&i) = self.index.get(&id) else {
            return false;
        };
        let body = &mut self.world.bodies[self.bodies[i].1];
        let at = body.translation();
        body.set_translation(at + Vector::new(dx as f32, dy as f32, dz as f32), true);
        true
    }

    /// Advances the world by `seconds` (rounded to whole steps).
    pub fn simulate(&mut self, seconds: f64) {
        for _ in 0..self.cfg.steps(seconds) {
            self.step_world();
            self.steps_done += 1;
        }
    }

    /// Advances the world by `seconds` (rounded to whole steps), stopping early once a box has
    /// moved from its pose in `reference` far enough to decide a label (when the config says
    /// so, see [`PhysicsConfig::stop_when_decided`]). True if it stopped early.
    pub fn simulate_until_decided(&mut self, seconds: f64, reference: &[(u32, BoxPose)]) -> bool {
        if !self.cfg.stop_when_decided {
            self.simulate(seconds);
            return false;
        }
        for _ in 0..self.cfg.steps(seconds) {
            self.step_world();
            self.steps_done += 1;
            if self
                .motions_since(reference)
                .iter()
                .any(|m| self.cfg.decides(m.displacement_m, m.rotation_deg))
            {
                return true;
            }
        }
        false
    }

    /// Steps taken so far.
    pub fn steps_done(&self) -> usize {
        self.steps_done
    }

    /// One step of the world, with the corner filter where the config asks for it.
    fn step_world(&mut self) {
        if self.cfg.drop_corner_contacts {
            self.mark_corner_pairs();
            self.world.step_with_events(&CornerFilter, &());
        } else {
            self.world.step();
        }
    }

    /// Puts the corner filter on exactly the boxes that meet another box at a corner now
    /// (extents within [`CORNER_NEAR_M`] of touching, and overlapping by less than
    /// [`CORNER_OVERLAP_M`], both across and up the wall) where fewer than four boxes meet;
    /// a box keeps it for the rest of the run (a pair on the edge of "near" would otherwise
    /// switch it on and off from step to step, and a box whose contacts are switched between
    /// the two ways of solving them was seen to jump 1.7 cm). rapier keeps a resting pair's
    /// contacts from step to step ("contact recycling") only for colliders without a hook, and
    /// solving a wall without it moves boxes more (a grid of 400 small boxes then drifts 6.5 mm
    /// in 2.5 s), so the filter is put only where a box can catch on a corner: at a joint of
    /// four boxes, as in a grid, each rests on or beside a neighbour with its whole face, and
    /// the corners carry nothing.
    fn mark_corner_pairs(&mut self) {
        let boxes: Vec<(ColliderHandle, Aabb)> = self
            .colliders
            .iter()
            .filter(|(_, s)| matches!(s, Support::Box(_)))
            .filter_map(|(&h, _)| Some((h, self.world.colliders.get(h)?.compute_aabb())))
            .collect();
        let mut near = vec![false; boxes.len()];
        let touching = |o: f32| o > -CORNER_NEAR_M && o < CORNER_OVERLAP_M;
        let contains = |b: &Aabb, p: [f32; 2]| {
            (0..2).all(|k| p[k] > b.mins[k] - CORNER_NEAR_M && p[k] < b.maxs[k] + CORNER_NEAR_M)
        };
        for i in 0..boxes.len() {
            for j in i + 1..boxes.len() {
                let (a, b) = (&boxes[i].1, &boxes[j].1);
                if !(touching(overlap(a, b, 0)) && touching(overlap(a, b, 1))) {
                    continue;
                }
                // Where they meet; a joint of four boxes (a grid's) has two more there.
                let mid = |k: usize| (a.mins[k].max(b.mins[k]) + a.maxs[k].min(b.maxs[k])) / 2.0;
                let p = [mid(0), mid(1)];
                let others = (0..boxes.len())
                    .filter(|&k| k != i && k != j && contains(&boxes[k].1, p))
                    .count();
                if others < 2 {
                    near[i] = true;
                    near[j] = true;
                }
            }
        }
        for (k, (h, _)) in boxes.iter().enumerate() {
            let c = &mut self.world.colliders[*h];
            if near[k] && c.active_hooks().is_empty() {
                c.set_active_hooks(ActiveHooks::FILTER_CONTACT_PAIRS);
            }
        }
    }

    /// Removes boxes from the world (as a robot pulling them out instantly would). Unknown ids
    /// are ignored.
    pub fn remove(&mut self, ids: &[u32]) {
        for id in ids {
            if let Some(i) = self.index.remove(id) {
                let (_, handle) = self.bodies[i];
                self.world.remove_body(handle);
            }
        }
        let index = &self.index;
        self.bodies.retain(|(id, _)| index.contains_key(id));
        self.index = self
            .bodies
            .iter()
            .enumerate()
            .map(|(i, (id, _))| (*id, i))
            .collect();
    }

    /// A robot pulls box `id` out towards the aisle (−z) at `speed_m_s`, as a kinematic motion
    /// (so friction drags what rests on it or leans on it), stepping the world until the box's
    /// back face is `clear_m` in front of the front plane; then the box leaves the world. It
    /// first lifts the box by `lift_m` (at the same speed), as a picking robot does so as not
    /// to drag the box it stands on. Returns the seconds the pull took, or None for an unknown
    /// id (or a speed that is not positive).
    pub fn pull(&mut self, id: u32, speed_m_s: f64, clear_m: f64, lift_m: f64) -> Option<f64> {
        let &i = self.index.get(&id)?;
        if speed_m_s <= 0.0 || !speed_m_s.is_finite() {
            return None;
        }
        let (_, handle) = self.bodies[i];
        let half_d = {
            let c = self.world.bodies[handle].colliders()[0];
            self.world.colliders[c]
                .shape()
                .as_cuboid()
                .map_or(0.0, |q| f64::from(q.half_extents.z))
        };
        self.world.bodies[handle].set_body_type(RigidBodyType::KinematicPositionBased, true);
        let step = (speed_m_s * self.cfg.dt) as f32;
        let mut t = 0.0;
        // Whole steps of the lift (the last one shorter), counted, so rounding cannot stall it.
        let lift_steps = (lift_m.max(0.0) / (speed_m_s * self.cfg.dt)).ceil() as usize;
        for k in 0..lift_steps {
            let done = (k as f64 * speed_m_s * self.cfg.dt).min(lift_m);
            let dy = ((speed_m_s * self.cfg.dt).min(lift_m - done)) as f32;
            let body = &mut self.world.bodies[handle];
            let at = body.translation();
            body.set_next_kinematic_translation(at + Vector::new(0.0, dy, 0.0));
            self.step_world();
            self.steps_done += 1;
            t += self.cfg.dt;
        }
        // At most the steps the distance takes, and a few more for rounding.
        let start_z = f64::from(self.world.bodies[handle].translation().z);
        let max_steps =
            ((start_z + half_d + clear_m) / (speed_m_s * self.cfg.dt)).ceil() as usize + 4;
        for _ in 0..max_steps {
            let body = &mut self.world.bodies[handle];
            let at = body.translation();
            if f64::from(at.z) + half_d < -clear_m {
                break;
            }
            body.set_next_kinematic_translation(at - Vector::new(0.0, 0.0, step));
            self.step_world();
            self.steps_done += 1;
            t += self.cfg.dt;
        }
        self.remove(&[id]);
        Some(t)
    }

    /// The load-bearing contacts of the last step: `(upper, lower, impulse)` for every pair of
    /// floor/box colliders pressed together mostly vertically (the impulse within 25° of the
    /// vertical) with a normal impulse above `min_impulse` (N·s). Contacts with the uprights
    /// are left out. Sorted, so the graph of "what rests on what" can be compared with
    /// [`crate::SupportGraph`].
    pub fn resting_contacts(&self, min_impulse: f64) -> Vec<(Support, Support, f64)> {
        let mut out = Vec::new();
        for pair in self.world.narrow_phase.contact_pairs() {
            let (Some(a), Some(b)) = (
                self.colliders.get(&pair.collider1),
                self.colliders.get(&pair.collider2),
            ) else {
                continue;
            };
            let j = pair.total_impulse();
            let mag = j.length() as f64;
            if mag <= min_impulse || (j.y.abs() as f64) < mag * 25f64.to_radians().cos() {
                continue;
            }
            // The impulse pushes collider 2 along +normal: upward means collider 2 is on top.
            let (upper, lower) = if j.y > 0.0 { (*b, *a) } else { (*a, *b) };
            out.push((upper, lower, mag));
        }
        out.sort_by_key(|x| (x.0, x.1));
        out
    }

    /// Ids of the boxes still in the world, in insertion order.
    pub fn box_ids(&self) -> Vec<u32> {
        self.bodies.iter().map(|(id, _)| *id).collect()
    }

    /// Current pose of every box still in the world.
    pub fn poses(&self) -> Vec<(u32, BoxPose)> {
        self.bodies
            .iter()
            .map(|(id, h)| {
                let body = &self.world.bodies[*h];
                let t = body.translation();
                let r = body.rotation();
                (
                    *id,
                    BoxPose {
                        centre: [t.x as f64, t.y as f64, t.z as f64],
                        rotation: [r.x as f64, r.y as f64, r.z as f64, r.w as f64],
                    },
                )
            })
            .collect()
    }

    /// Motion of every box still in the world relative to `reference` (boxes missing there are
    /// skipped).
    pub fn motions_since(&self, reference: &[(u32, BoxPose)]) -> Vec<Motion> {
        let refs: HashMap<u32, &BoxPose> = reference.iter().map(|(id, p)| (*id, p)).collect();
        self.poses()
            .into_iter()
            .filter_map(|(id, now)| refs.get(&id).map(|then| motion(id, then, &now)))
            .collect()
    }
}

/// Displacement of the centre and angle of the relative rotation between two poses.
pub fn motion(id: u32, then: &BoxPose, now: &BoxPose) -> Motion {
    let d = [
        now.centre[0] - then.centre[0],
        now.centre[1] - then.centre[1],
        now.centre[2] - then.centre[2],
    ];
    let displacement_m = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    let dot = then
        .rotation
        .iter()
        .zip(now.rotation.iter())
        .map(|(a, b)| a * b)
        .sum::<f64>()
        .abs()
        .min(1.0);
    let rotation_deg = (2.0 * dot.acos()).to_degrees();
    Motion {
        id,
        displacement_m,
        rotation_deg,
    }
}

/// Summary of a set of motions against the thresholds.
fn judge(motions: &[Motion], cfg: &PhysicsConfig) -> (f64, f64, Vec<u32>) {
    let mut max_d: f64 = 0.0;
    let mut max_r: f64 = 0.0;
    let mut moved = Vec::new();
    for m in motions {
        max_d = max_d.max(m.displacement_m);
        max_r = max_r.max(m.rotation_deg);
        if m.displacement_m > cfg.displacement_threshold_m
            || m.rotation_deg > cfg.rotation_threshold_deg
        {
            moved.push(m.id);
        }
    }
    moved.sort_unstable();
    (max_d, max_r, moved)
}

/// Physics label of the complement of `scene` without `removed` (normally the scene's
/// targets). The scene is assumed valid (see [`crate::scene::validate`]).
pub fn label_removal(scene: &Scene, removed: &[u32], cfg: &PhysicsConfig) -> Label {
    label_removal_pinned(scene, removed, cfg, &[])
}

/// [`label_removal`] with the boxes of `pinned` fixed where they are (a twin holds the boxes
/// its model cannot keep still in a wall the camera saw standing).
pub fn label_removal_pinned(
    scene: &Scene,
    removed: &[u32],
    cfg: &PhysicsConfig,
    pinned: &[u32],
) -> Label {
    let mut twin = Twin::with_fixed(scene, cfg, |id| pinned.contains(&id));
    let spawn = twin.poses();
    let fell = twin.simulate_until_decided(cfg.settle_s, &spawn);
    let (d0, r0, moved_in_settle) = judge(&twin.motions_since(&spawn), cfg);
    let base_stable = moved_in_settle.is_empty();
    // Rocked or sank, did not fall (no box went as far as decides a label: such a box never
    // came back under the thresholds on the development walls): the finer solver answers.
    if !base_stable && cfg.refine_unsettled && !cfg.decides(d0, r0) {
        return Label {
            refined: true,
            ..label_removal_pinned(scene, removed, &cfg.finer(), pinned)
        };
    }
    let (max_d, max_r, moved) = if fell {
        // Decided while settling: the wall does not stand even with every box present.
        (d0, r0, Vec::new())
    } else {
        let settled = twin.poses();
        twin.remove(removed);
        twin.simulate_until_decided(cfg.simulate_s, &settled);
        judge(&twin.motions_since(&settled), cfg)
    };
    Label {
        id: scene.id.clone(),
        case: scene.case,
        stable: base_stable && moved.is_empty(),
        max_displacement_m: max_d,
        max_rotation_deg: max_r,
        moved,
        base_stable,
        moved_in_settle,
        refined: false,
    }
}

/// Physics label of a scene: its targets removed.
pub fn label_scene(scene: &Scene, cfg: &PhysicsConfig) -> Label {
    label_removal(scene, &scene.targets, cfg)
}

/// One removal executed in a world: what moved because of it.
#[derive(Debug, Clone, PartialEq)]
pub struct ExecutedStep {
    pub removed: u32,
    /// Boxes still in the world that moved beyond the thresholds during this step, from their
    /// pose before it (the label's rule, applied to one removal), ascending.
    pub moved: Vec<u32>,
    /// Boxes that are beyond the thresholds from their settled pose by the end of this step
    /// although no single step moved them that far (creep over several steps), ascending.
    pub drifted: Vec<u32>,
    /// Largest motion during this step (m, degrees).
    pub max_displacement_m: f64,
    pub max_rotation_deg: f64,
    /// Largest motion from the settled pose by the end of this step (m, degrees).
    pub max_drift_m: f64,
    pub max_drift_deg: f64,
}

/// A sequence of removals executed in the physics world of a scene.
#[derive(Debug, Clone, PartialEq)]
pub struct Execution {
    /// Boxes that moved while settling, before anything was removed.
    pub moved_in_settle: Vec<u32>,
    /// The steps executed, up to and including the first that moved a box.
    pub steps: Vec<ExecutedStep>,
    /// Index of the step during which boxes not being moved moved beyond the thresholds (a
    /// collapse), if any.
    pub collapsed_at: Option<usize>,
    /// Index of the first step after which a box had crept beyond the thresholds from its
    /// settled pose without any one step moving it that far, if any.
    pub drifted_at: Option<usize>,
}

/// Executes `order` (box ids, removed one at a time as a robot pulling them out would) in the
/// world of `scene`: settle `settle_s`, then for every removal simulate `simulate_s` and judge
/// every remaining box against the thresholds from its pose before the step (a collapse) and
/// from its settled pose (drift). Stops at the first collapse. Unknown ids are removed as
/// no-ops.
pub fn execute_removals(scene: &Scene, order: &[u32], cfg: &PhysicsConfig) -> Execution {
    execute_removals_judged(scene, order, cfg, &[], &|_, moved| moved)
}

/// Which boxes beyond the thresholds count: given the boxes removed so far and those that moved.
pub type MotionFilter<'a> = dyn Fn(&[u32], Vec<u32>) -> Vec<u32> + 'a;

/// [`execute_removals`] with the boxes of `pinned` fixed where they are, and where
/// `counts(removed so far, boxes beyond the thresholds)` says which of the boxes that moved in
/// a step (or crept) count; the others are not reported and the execution goes on (a rehearsal
/// in a twin pins the boxes its model cannot hold still with nothing removed, and excuses motion
/// it cannot trace to the removals).
pub fn execute_removals_judged(
    scene: &Scene,
    order: &[u32],
    cfg: &PhysicsConfig,
    pinned: &[u32],
    counts: &MotionFilter<'_>,
) -> Execution {
    let twin = Twin::with_fixed(scene, cfg, |id| pinned.contains(&id));
    execute_in(twin, order, cfg, counts, None)
}

/// How a robot takes a box out when it pulls rather than lifts it away: the speed towards the
/// aisle (m/s), how far in front of the front plane the box's back face goes (m), and how far
/// it is lifted first (m) — see [`Twin::pull`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pull {
    pub speed_m_s: f64,
    pub clear_m: f64,
    pub lift_m: f64,
}

impl Pull {
    /// A picking robot's pull at `speed_m_s`: lifted 5 mm first (off the box it stands on,
    /// which a flat pull would drag and tip by friction), gone once its back face is 2 cm in
    /// front of the front plane.
    pub fn picking(speed_m_s: f64) -> Self {
        Self {
            speed_m_s,
            clear_m: 0.02,
            lift_m: 0.005,
        }
    }
}

/// [`execute_removals`] in a world that differs from the scene: the boxes of `truth` with
/// their own mass, centre of mass and friction ([`Twin::with_truth`]), each removal a
/// [`Pull`] when `pull` is given (what rests on a pulled box is carried by friction).
pub fn execute_removals_in(
    scene: &Scene,
    order: &[u32],
    cfg: &PhysicsConfig,
    truth: &HashMap<u32, BoxTruth>,
    pull: Option<Pull>,
) -> Execution {
    let twin = Twin::with_truth(scene, cfg, truth);
    execute_in(twin, order, cfg, &|_, moved| moved, pull)
}

fn execute_in(
    mut twin: Twin,
    order: &[u32],
    cfg: &PhysicsConfig,
    counts: &MotionFilter<'_>,
    pull: Option<Pull>,
) -> Execution {
    let spawn = twin.poses();
    twin.simulate(cfg.settle_s);
    let (_, _, moved_in_settle) = judge(&twin.motions_since(&spawn), cfg);
    let settled = twin.poses();
    let mut steps = Vec::with_capacity(order.len());
    let (mut collapsed_at, mut drifted_at) = (None, None);
    for (k, &id) in order.iter().enumerate() {
        let before = twin.poses();
        match pull {
            Some(p) => {
                twin.pull(id, p.speed_m_s, p.clear_m, p.lift_m);
            }
            None => twin.remove(&[id]),
        }
        twin.simulate(cfg.simulate_s);
        let (d1, r1, moved) = judge(&twin.motions_since(&before), cfg);
        let (d2, r2, crept) = judge(&twin.motions_since(&settled), cfg);
        let (moved, crept) = (counts(&order[..=k], moved), counts(&order[..=k], crept));
        let drifted: Vec<u32> = crept.into_iter().filter(|b| !moved.contains(b)).collect();
        if drifted_at.is_none() && !drifted.is_empty() {
            drifted_at = Some(k);
        }
        let collapsed = !moved.is_empty();
        steps.push(ExecutedStep {
            removed: id,
            moved,
            drifted,
            max_displacement_m: d1,
            max_rotation_deg: r1,
            max_drift_m: d2,
            max_drift_deg: r2,
        });
        if collapsed {
            collapsed_at = Some(k);
            break;
        }
    }
    Execution {
        moved_in_settle,
        steps,
        collapsed_at,
        drifted_at,
    }
}
