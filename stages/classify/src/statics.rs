//! Rigid-block static equilibrium of the wall (the front plane: boxes are one deep).
//!
//! The complement stands iff contact forces exist that balance every remaining box: at both
//! ends of every contact interval a normal force ≥ 0 and a friction force within ±μ × normal;
//! contacts are box-on-box and box-on-floor supports, side contacts between neighbours closer
//! than `side_gap_m`, and side contacts with the uprights. A side contact across a clearance
//! (the faces do not touch) carries a normal force only: a box can lean on its neighbour, but
//! it cannot be wedged in by friction, since no pre-stress exists across a gap. For each box the forces, its weight
//! and the moments about its centre must sum to zero. That is a linear feasibility problem
//! (the centre-of-gravity-over-support rule is the special case of one box on one support).
//!
//! It is solved with slack on every equilibrium equation, minimising the total slack (simplex,
//! `microlp`): a box whose equations need slack cannot be balanced, and is named. Contact
//! intervals are shortened by `edge_margin_m` (plus the perception noise) at each end first, so
//! a box balanced only right at an edge counts as unbalanced: when unsure, lean to "unstable".

use good_lp::{Expression, ProblemVariables, Solution, SolverModel, Variable, microlp, variable};
use stackpick_schemas::Scene;
use stackpick_twin::scene::box_mass;

use crate::observed::{Observed, excused};
use crate::{AssessError, Assessment, Complement, Explanation, StabilityAssessor};

/// Settings of the statics assessor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StaticsConfig {
    /// Contact intervals are shortened by this much at each end (m), plus the noise.
    pub edge_margin_m: f64,
    /// Vertical faces closer than this touch (m), plus twice the noise.
    pub side_gap_m: f64,
    /// Faces within this of each other vertically touch (m), after rebuilding.
    pub contact_tolerance_m: f64,
    /// Residual (in units of the box's weight) above which a box counts as unbalanced.
    pub residual_tolerance: f64,
}

impl Default for StaticsConfig {
    fn default() -> Self {
        Self {
            edge_margin_m: 0.005,
            side_gap_m: 0.005,
            contact_tolerance_m: 1e-6,
            residual_tolerance: 1e-6,
        }
    }
}

/// Result of one equilibrium check.
#[derive(Debug, Clone, PartialEq)]
pub struct Equilibrium {
    /// Boxes that cannot be balanced, ascending.
    pub unbalanced: Vec<u32>,
    /// Boxes with no contact below them at all, ascending.
    pub unsupported: Vec<u32>,
    /// Total residual, in box weights.
    pub residual: f64,
}

#[derive(Clone, Copy)]
struct Point {
    /// Body the normal points into (receives +force), or None for the floor/upright.
    a: Option<usize>,
    /// Body receiving −force.
    b: Option<usize>,
    p: (f64, f64),
    n: (f64, f64),
    t: (f64, f64),
    /// Friction coefficient at this point (0 across a clearance).
    mu: f64,
}

/// The contact points of every box of `scene`: supports (floor, boxes below), side
/// neighbours within `side_gap`, uprights; each contact interval shortened by `edge_margin` at
/// both ends. Also which boxes have a support at all.
fn contact_points(
    scene: &Scene,
    mu: f64,
    side_mu: f64,
    edge_margin: f64,
    side_gap: f64,
    tol: f64,
) -> (Vec<Point>, Vec<bool>) {
    let boxes = &scene.boxes;
    let n = boxes.len();
    let mut points: Vec<Point> = Vec::new();
    let mut has_support = vec![false; n];
    let push_interval = |points: &mut Vec<Point>,
                         a: Option<usize>,
                         b: Option<usize>,
                         lo: f64,
                         hi: f64,
                         at: f64,
                         horizontal: bool,
                         mu: f64| {
        // Shorten by the margin; a contact shorter than twice the margin acts at its middle.
        let (lo, hi) = if hi - lo > 2.0 * edge_margin {
            (lo + edge_margin, hi - edge_margin)
        } else {
            let m = (lo + hi) / 2.0;
            (m, m)
        };
        for s in [lo, hi] {
            let (p, nrm, t) = if horizontal {
                ((s, at), (0.0, 1.0), (1.0, 0.0))
            } else {
                ((at, s), (1.0, 0.0), (0.0, 1.0))
            };
            points.push(Point {
                a,
                b,
                p,
                n: nrm,
                t,
                mu,
            });
        }
    };
    for (i, u) in boxes.iter().enumerate() {
        // Supports: the floor and boxes whose top meets this box's bottom.
        if u.y.abs() <= tol {
            push_interval(&mut points, Some(i), None, u.x, u.x + u.w, 0.0, true, mu);
            has_support[i] = true;
        }
        for (j, l) in boxes.iter().enumerate() {
            if i == j || (u.y - (l.y + l.h)).abs() > tol {
                continue;
            }
            let lo = u.x.max(l.x);
            let hi = (u.x + u.w).min(l.x + l.w);
            if hi - lo > tol {
                push_interval(&mut points, Some(i), Some(j), lo, hi, u.y, true, mu);
                has_support[i] = true;
            }
        }
        // Side neighbours to the right: the normal points from i (left) into j (right).
        for (j, r) in boxes.iter().enumerate() {
            let gap = r.x - (u.x + u.w);
            if i == j || !(-tol..=side_gap).contains(&gap) {
                continue;
            }
            let lo = u.y.max(r.y);
            let hi = (u.y + u.h).min(r.y + r.h);
            if hi - lo > tol {
                let at = u.x + u.w + gap / 2.0;
                // Across a clearance a box must turn to touch its neighbour: it can lean on
                // it (normal force) but not be wedged in by friction (no pre-stress exists).
                let m = if gap <= tol { side_mu } else { 0.0 };
                push_interval(&mut points, Some(j), Some(i), lo, hi, at, false, m);
            }
        }
        // Uprights.
        if scene.shelf.side_walls {
            let top = scene.shelf.height;
            if u.x <= side_gap {
                let m = if u.x <= tol { side_mu } else { 0.0 };
                push_interval(
                    &mut points,
                    Some(i),
                    None,
                    u.y,
                    (u.y + u.h).min(top),
                    0.0,
                    false,
                    m,
                );
            }
            if scene.shelf.width - (u.x + u.w) <= side_gap {
                // Normal into the box from the right upright points left: flip by making the
                // box the "b" side of a normal pointing right.
                let m = if scene.shelf.width - (u.x + u.w) <= tol {
                    side_mu
                } else {
                    0.0
                };
                push_interval(
                    &mut points,
                    None,
                    Some(i),
                    u.y,
                    (u.y + u.h).min(top),
                    scene.shelf.width,
                    false,
                    m,
                );
            }
        }
    }
    (points, has_support)
}

/// Checks static equilibrium of every box of `scene` (its targets already removed or empty).
/// `side_mu` is the friction at side contacts between faces that touch (neighbours and
/// uprights): `mu` when the geometry is known, 0 when touching faces were only seen within the
/// noise of each other (no pre-stress between them can be assumed, so nothing is wedged in).
#[allow(clippy::too_many_arguments)]
pub fn equilibrium(
    scene: &Scene,
    mu: f64,
    side_mu: f64,
    edge_margin: f64,
    side_gap: f64,
    tol: f64,
    residual_tolerance: f64,
) -> Result<Equilibrium, AssessError> {
    let boxes = &scene.boxes;
    let n = boxes.len();
    if n == 0 {
        return Ok(Equilibrium {
            unbalanced: vec![],
            unsupported: vec![],
            residual: 0.0,
        });
    }
    let mean_mass = boxes.iter().map(box_mass).sum::<f64>() / n as f64;
    let weight: Vec<f64> = boxes.iter().map(|b| box_mass(b) / mean_mass).collect();
    let (points, has_support) = contact_points(scene, mu, side_mu, edge_margin, side_gap, tol);
    let mut vars = ProblemVariables::new();
    let fnv: Vec<Variable> = points.iter().map(|_| vars.add(variable().min(0))).collect();
    let ftv: Vec<Variable> = points.iter().map(|_| vars.add(variable())).collect();
    let slack: Vec<[Variable; 6]> = (0..n)
        .map(|_| std::array::from_fn(|_| vars.add(variable().min(0))))
        .collect();
    let size: Vec<f64> = boxes.iter().map(|b| b.w.max(b.h)).collect();
    let mut objective = Expression::from(0.0);
    for i in 0..n {
        let s = &slack[i];
        objective += (s[0] + s[1] + s[2] + s[3]) * (1.0 / weight[i]);
        objective += (s[4] + s[5]) * (1.0 / (weight[i] * size[i]));
    }
    let mut fx: Vec<Expression> = vec![Expression::from(0.0); n];
    let mut fy: Vec<Expression> = vec![Expression::from(0.0); n];
    let mut mz: Vec<Expression> = vec![Expression::from(0.0); n];
    for (k, pt) in points.iter().enumerate() {
        for (body, sign) in [(pt.a, 1.0), (pt.b, -1.0)] {
            let Some(i) = body else { continue };
            let (cx, cy) = (boxes[i].x + boxes[i].w / 2.0, boxes[i].y + boxes[i].h / 2.0);
            let (rx, ry) = (pt.p.0 - cx, pt.p.1 - cy);
            // F = fn n + ft t; on body i: sign × F.
            let fxk = sign * pt.n.0 * fnv[k] + sign * pt.t.0 * ftv[k];
            let fyk = sign * pt.n.1 * fnv[k] + sign * pt.t.1 * ftv[k];
            fx[i] += fxk.clone();
            fy[i] += fyk.clone();
            mz[i] += rx * fyk - ry * fxk;
        }
    }
    let mut model = vars.minimise(objective).using(microlp);
    for (k, pt) in points.iter().enumerate() {
        model.add_constraint((ftv[k] - pt.mu * fnv[k]).leq(0.0));
        model.add_constraint((-1.0 * ftv[k] - pt.mu * fnv[k]).leq(0.0));
    }
    for i in 0..n {
        let s = &slack[i];
        model.add_constraint((fx[i].clone() + s[0] - s[1]).eq(0.0));
        model.add_constraint((fy[i].clone() + s[2] - s[3]).eq(weight[i]));
        model.add_constraint((mz[i].clone() + s[4] - s[5]).eq(0.0));
    }
    let sol = model
        .solve()
        .map_err(|e| AssessError::Solver(e.to_string()))?;
    let mut unbalanced = Vec::new();
    let mut residual = 0.0;
    for i in 0..n {
        let s = &slack[i];
        let r = (sol.value(s[0]) + sol.value(s[1]) + sol.value(s[2]) + sol.value(s[3])) / weight[i]
            + (sol.value(s[4]) + sol.value(s[5])) / (weight[i] * size[i]);
        residual += r;
        if r > residual_tolerance {
            unbalanced.push(boxes[i].id);
        }
    }
    unbalanced.sort_unstable();
    let mut unsupported: Vec<u32> = (0..n)
        .filter(|i| !has_support[*i])
        .map(|i| boxes[i].id)
        .collect();
    unsupported.sort_unstable();
    Ok(Equilibrium {
        unbalanced,
        unsupported,
        residual,
    })
}

/// The statics assessor.
#[derive(Debug, Clone, Default)]
pub struct StaticsAssessor {
    pub cfg: StaticsConfig,
}

impl StaticsAssessor {
    /// The scene the check runs on: the faces made consistent for their noise (with the
    /// removed faces, when given, so the complement is cut out of the whole wall).
    pub fn scene_of(c: &Complement) -> Scene {
        Observed::of(c).complement
    }
}

impl StabilityAssessor for StaticsAssessor {
    fn name(&self) -> &str {
        "statics"
    }

    fn assess(&self, c: &Complement) -> Result<Assessment, AssessError> {
        let o = Observed::of(c);
        let cfg = &self.cfg;
        let side_gap = cfg.side_gap_m + 2.0 * c.noise_m;
        // Faces seen touching within the noise may not touch: no friction across them.
        let side_mu = if c.noise_m > 0.0 { 0.0 } else { c.friction };
        let check = |scene: &Scene, margin: f64| {
            equilibrium(
                scene,
                c.friction,
                side_mu,
                margin,
                side_gap,
                cfg.contact_tolerance_m,
                cfg.residual_tolerance,
            )
        };
        // Boxes the whole wall, seen standing, cannot balance either, far from the removal,
        // are excused (see `observed`).
        let affected = o.conditioned().then(|| o.affected(side_gap));
        let mut excused_boxes: Vec<u32> = Vec::new();
        let mut judged = |margin: f64| -> Result<Equilibrium, AssessError> {
            let mut e = check(&o.complement, margin)?;
            if let (Some(a), false) = (&affected, e.unbalanced.is_empty()) {
                let whole = check(&o.whole, margin)?;
                let ex = excused(&e.unbalanced, &whole.unbalanced, a);
                e.unbalanced.retain(|b| !ex.contains(b));
                e.unsupported.retain(|b| !ex.contains(b));
                excused_boxes.extend(ex);
            }
            Ok(e)
        };
        let safe = judged(cfg.edge_margin_m + c.noise_m)?;
        if safe.unbalanced.is_empty() {
            excused_boxes.sort_unstable();
            excused_boxes.dedup();
            return Ok(Assessment {
                p_stable: if excused_boxes.is_empty() { 0.97 } else { 0.9 },
                stable: true,
                explanation: (!excused_boxes.is_empty()).then(|| Explanation {
                    boxes: Vec::new(),
                    reason: format!(
                        "box(es) {excused_boxes:?} cannot be balanced in the model of the wall \
                         seen standing either, and nothing near them was removed"
                    ),
                }),
            });
        }
        // Unbalanced with the margin: is it at least balanced right at the edges?
        let exact = judged(0.0)?;
        let p_stable = if exact.unbalanced.is_empty() {
            0.4
        } else {
            0.02
        };
        let mut reason = String::new();
        if !safe.unsupported.is_empty() {
            reason.push_str(&format!("nothing under box(es) {:?}; ", safe.unsupported));
        }
        if exact.unbalanced.is_empty() {
            reason.push_str(&format!(
                "box(es) {:?} balance only within {:.3} m of a support edge",
                safe.unbalanced,
                cfg.edge_margin_m + c.noise_m
            ));
        } else {
            reason.push_str(&format!(
                "no contact forces can balance box(es) {:?} (residual {:.3} box weights)",
                exact.unbalanced, exact.residual
            ));
        }
        Ok(Assessment {
            p_stable,
            stable: false,
            explanation: Some(Explanation {
                boxes: safe.unbalanced,
                reason,
            }),
        })
    }
}
