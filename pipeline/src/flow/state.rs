//! The one fold: [`RunState::apply`] takes events in sequence order and keeps the rack (every
//! box's pose, what was picked, what is in the set-aside buffer) and each order's status.
//! `run`'s summary, `replay`, `state` and the viewer all read a log through it.

use std::collections::BTreeMap;

use serde::Serialize;
use stackpick_schemas::StepKind;
use stackpick_schemas::events::{Body, BoxState, Event};

/// The summary of one order, as printed by `run` and `demo`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct OrderSummary {
    pub order: u64,
    /// The rack's ids of the targets (an order by pixel: the ids of the faces they showed).
    pub targets: Vec<u32>,
    pub stable: Option<bool>,
    pub p_stable: Option<f64>,
    pub set_aside: Vec<u32>,
    pub picked: Vec<u32>,
    pub refused: bool,
    /// The rack moved a box beyond the label thresholds (> 1 cm or > 2°) or dropped one
    /// during the order (its ground truth): `moved` names them.
    pub collapsed: bool,
    /// The rack's boxes that moved so, in the order their steps moved them (once each).
    pub moved: Vec<u32>,
    /// The twin's alarms in this order, of any attempt (after a step, or before it).
    pub twin_alarms: u32,
    pub failed: Option<String>,
    pub explanation: Option<String>,
    /// The order reached its end (done or failed).
    pub finished: bool,
    /// The attempt that counts (the latest; earlier ones were given up after a crash).
    #[serde(skip)]
    pub attempt: u32,
    /// The rack logged this order's actions (then `picked` / `set_aside` are the rack's).
    #[serde(skip)]
    rack_logged: bool,
}

impl OrderSummary {
    fn new(order: u64, attempt: u32) -> Self {
        Self {
            order,
            targets: vec![],
            stable: None,
            p_stable: None,
            set_aside: vec![],
            picked: vec![],
            refused: false,
            collapsed: false,
            moved: vec![],
            twin_alarms: 0,
            failed: None,
            explanation: None,
            finished: false,
            attempt,
            rack_logged: false,
        }
    }

    /// Its status in one word: `done`, `refused`, `collapsed`, `failed`, `running`.
    pub fn status(&self) -> &'static str {
        match (self.finished, &self.failed) {
            (_, Some(_)) => "failed",
            (false, None) => "running",
            (true, None) if self.collapsed => "collapsed",
            (true, None) if self.refused => "refused",
            (true, None) => "done",
        }
    }
}

/// The rack and the orders, as the log says up to some event.
#[derive(Debug, Clone, Default)]
pub struct RunState {
    /// Sequence number of the last event applied.
    pub seq: u64,
    /// Boxes on the shelf with their poses (from the rack's own log; for a dry run, from the
    /// latest segmentation, at angle 0).
    pub boxes: BTreeMap<u32, BoxState>,
    /// The boxes' poses come from the rack (ground truth), not from the camera.
    pub rack_known: bool,
    /// Targets pulled out, in order.
    pub picked: Vec<u32>,
    /// Boxes set aside (in the buffer; the simulated robot does not put them back).
    pub buffer: Vec<u32>,
    /// The twin's mirror: the wall its last check saw (the faces of its frame after the step).
    pub twin_wall: Option<Vec<stackpick_schemas::FaceRect>>,
    /// Steps the twin checked, and its alarms (after a step, or before it).
    pub twin_checks: usize,
    pub twin_alarms: usize,
    orders: BTreeMap<u64, OrderSummary>,
}

impl RunState {
    /// Every event of a log, in sequence order.
    pub fn fold<'a>(events: impl IntoIterator<Item = &'a Event>) -> Self {
        let mut sorted: Vec<&Event> = events.into_iter().collect();
        sorted.sort_by_key(|e| e.meta.seq);
        let mut s = Self::default();
        for e in sorted {
            s.apply(e);
        }
        s
    }

    /// The state after the events up to and including sequence number `at`.
    pub fn fold_until<'a>(events: impl IntoIterator<Item = &'a Event>, at: u64) -> Self {
        Self::fold(events.into_iter().filter(|e| e.meta.seq <= at))
    }

    /// Every order, by id.
    pub fn orders(&self) -> Vec<OrderSummary> {
        self.orders.values().cloned().collect()
    }

    /// Order `id`.
    pub fn order(&self, id: u64) -> Option<&OrderSummary> {
        self.orders.get(&id)
    }

    /// Applies one event (events must come in sequence order).
    pub fn apply(&mut self, e: &Event) {
        self.seq = self.seq.max(e.meta.seq);
        let (id, attempt) = (e.meta.order, e.meta.attempt);
        match &e.body {
            Body::RackSettled { boxes } | Body::RackDisturbed { boxes, .. } => {
                self.rack_poses(boxes);
            }
            Body::RackStep {
                kind,
                box_id,
                accepted,
                boxes,
                moved,
                ..
            } => {
                if let Some(b) = boxes {
                    self.rack_poses(b);
                }
                if *accepted {
                    self.boxes.remove(box_id);
                    match kind {
                        StepKind::Pick => self.picked.push(*box_id),
                        StepKind::SetAside => self.buffer.push(*box_id),
                    }
                    // Every accepted action counts, of any attempt: the rack did it.
                    if let Some(s) = self.orders.get_mut(&id) {
                        if !s.rack_logged {
                            s.rack_logged = true;
                            s.picked.clear();
                            s.set_aside.clear();
                        }
                        match kind {
                            StepKind::Pick => s.picked.push(*box_id),
                            StepKind::SetAside => s.set_aside.push(*box_id),
                        }
                        // The rack's ground truth: boxes moved beyond the label thresholds.
                        if !moved.is_empty() {
                            s.collapsed = true;
                        }
                        for b in moved {
                            if !s.moved.contains(b) {
                                s.moved.push(*b);
                            }
                        }
                    }
                }
            }
            Body::OrderReceived { order } => {
                let mut s = OrderSummary::new(id, attempt.max(1));
                s.targets = order.targets.clone();
                self.orders.insert(id, s);
            }
            Body::PickChecked { observed, .. } => {
                self.twin_checks += 1;
                self.twin_wall = Some(observed.clone());
            }
            Body::TwinAlarm { .. } => {
                self.twin_alarms += 1;
                if let Some(s) = self.orders.get_mut(&id) {
                    s.twin_alarms += 1;
                }
            }
            Body::StageRestarted { retry_attempt, .. }
            | Body::OrderReplanned { retry_attempt, .. } => {
                if let Some(s) = self.orders.get_mut(&id) {
                    // The retry starts afresh; what the rack did stays.
                    let mut fresh = OrderSummary::new(id, *retry_attempt);
                    fresh.targets = s.targets.clone();
                    fresh.picked = std::mem::take(&mut s.picked);
                    fresh.set_aside = std::mem::take(&mut s.set_aside);
                    fresh.rack_logged = s.rack_logged;
                    // What the rack's boxes did stays too.
                    fresh.collapsed = s.collapsed;
                    fresh.moved = std::mem::take(&mut s.moved);
                    fresh.twin_alarms = s.twin_alarms;
                    *s = fresh;
                }
            }
            body => self.decision(id, attempt, body),
        }
    }

    fn rack_poses(&mut self, boxes: &[BoxState]) {
        self.rack_known = true;
        self.boxes = boxes.iter().map(|b| (b.id, *b)).collect();
    }

    /// An event of the decision side, for the attempt that counts.
    fn decision(&mut self, id: u64, attempt: u32, body: &Body) {
        if let Body::Segmented { faces, .. } = body
            && !self.rack_known
        {
            self.boxes = faces
                .iter()
                .map(|f| {
                    let b = BoxState {
                        id: f.id,
                        x: f.x,
                        y: f.y,
                        w: f.w,
                        h: f.h,
                        d: 0.0,
                        angle_deg: 0.0,
                    };
                    (f.id, b)
                })
                .collect();
        }
        let Some(s) = self.orders.get_mut(&id) else {
            return;
        };
        if attempt < s.attempt {
            return;
        }
        match body {
            // The order's own box ids where it named them (a pixel segmenter's ids are its
            // faces', not the rack's); else the boxes its pixels showed.
            Body::Segmented {
                targets, oracle, ..
            } if *oracle || s.targets.is_empty() => s.targets = targets.clone(),
            Body::Classified {
                stable, p_stable, ..
            } => {
                s.stable = Some(*stable);
                s.p_stable = Some(*p_stable);
            }
            Body::Planned { plan, .. } => {
                s.refused = plan.refused;
                s.explanation = Some(plan.explanation.clone());
            }
            // Recordings before the rack logged its steps; newer ones say it in `rack_step`.
            Body::Executed { collapsed_at, .. } => s.collapsed |= collapsed_at.is_some(),
            Body::OrderDone { picked, set_aside } => {
                if !s.rack_logged {
                    // A recording with no rack log (schema 1, in process): the stage's account.
                    s.picked = picked.clone();
                    s.set_aside = set_aside.clone();
                }
                s.finished = true;
            }
            Body::OrderFailed { stage, error } => {
                s.failed = Some(format!("{stage}: {error}"));
                s.finished = true;
            }
            _ => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use stackpick_schemas::events::{EVENT_SCHEMA_VERSION, Meta, Order, StageId};

    fn ev(seq: u64, order: u64, attempt: u32, stage: StageId, body: Body) -> Event {
        Event {
            meta: Meta {
                schema_version: EVENT_SCHEMA_VERSION,
                seq,
                stamp_ns: seq,
                order,
                attempt,
                parents: vec![],
                stage,
            },
            body,
        }
    }

    fn b(id: u32, x: f64) -> BoxState {
        BoxState {
            id,
            x,
            y: 0.0,
            w: 0.2,
            h: 0.2,
            d: 0.4,
            angle_deg: 0.0,
        }
    }

    fn step(kind: StepKind, id: u32, accepted: bool, boxes: Vec<BoxState>) -> Body {
        Body::RackStep {
            kind,
            box_id: id,
            face: None,
            moved: vec![],
            accepted,
            status: None,
            boxes: Some(boxes),
        }
    }

    /// A crash and a retry: the rack's log is what counts (an action of the given-up attempt
    /// refused, the retry's accepted), events out of order are put in order, and `fold_until`
    /// shows the rack as it was mid-way.
    #[test]
    fn the_fold_follows_the_rack_through_a_retry() {
        let order = Order {
            id: 1,
            targets: vec![2],
            pixels: vec![],
        };
        let ready = vec![b(1, 0.0), b(2, 0.2), b(3, 0.4)];
        let events = vec![
            ev(
                9,
                1,
                2,
                StageId::Plant,
                step(StepKind::SetAside, 3, true, vec![b(1, 0.0), b(2, 0.21)]),
            ),
            ev(
                1,
                0,
                0,
                StageId::Plant,
                Body::RackSettled {
                    boxes: ready.clone(),
                },
            ),
            ev(
                2,
                1,
                1,
                StageId::Orders,
                Body::OrderReceived {
                    order: order.clone(),
                },
            ),
            ev(
                3,
                1,
                1,
                StageId::Plant,
                step(StepKind::Pick, 2, false, ready.clone()),
            ),
            ev(
                4,
                1,
                2,
                StageId::Pipeline,
                Body::StageRestarted {
                    stage: StageId::Execute,
                    status: "signal: 6".into(),
                    retry_attempt: 2,
                    retry: order,
                },
            ),
            ev(
                10,
                1,
                2,
                StageId::Plant,
                step(StepKind::Pick, 2, true, vec![b(1, 0.0)]),
            ),
            ev(
                11,
                1,
                2,
                StageId::Execute,
                Body::OrderDone {
                    picked: vec![2],
                    set_aside: vec![3],
                },
            ),
        ];
        let s = RunState::fold(&events);
        assert_eq!(s.seq, 11);
        assert_eq!(s.picked, vec![2]);
        assert_eq!(s.buffer, vec![3]);
        assert_eq!(s.boxes.keys().copied().collect::<Vec<_>>(), vec![1]);
        let o = s.order(1).unwrap();
        assert_eq!((o.picked.clone(), o.set_aside.clone()), (vec![2], vec![3]));
        assert_eq!((o.status(), o.attempt), ("done", 2));
        // Mid-way: box 3 set aside, box 2 moved 1 cm, still on the shelf; the order running.
        let mid = RunState::fold_until(&events, 9);
        assert_eq!(mid.boxes.keys().copied().collect::<Vec<_>>(), vec![1, 2]);
        assert!((mid.boxes[&2].x - 0.21).abs() < 1e-12);
        assert_eq!(mid.order(1).unwrap().status(), "running");
    }
}
