//! The support graph: which box rests on which, from the geometry of the front faces.
//!
//! Box `a` rests on box `b` when `a`'s bottom face lies within `tolerance` of `b`'s top face and
//! their x-ranges overlap by more than `tolerance`; the contact interval is the overlap
//! `[x0, x1]`. A box whose bottom is within `tolerance` of y = 0 rests on the floor. Edges point
//! from the carried box to its support (upper → lower).

use std::collections::{BTreeSet, HashMap};

use petgraph::Direction;
use petgraph::graph::{DiGraph, NodeIndex};
use petgraph::visit::EdgeRef;
use stackpick_schemas::{FaceRect, Scene};

/// Default tolerance for "touching" (m): exact geometry from a scene file.
pub const DEFAULT_CONTACT_TOLERANCE_M: f64 = 1e-3;

/// A node of the support graph.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Support {
    Floor,
    Box(u32),
}

/// A support contact: the x-interval along which the upper box rests on the lower one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Contact {
    pub x0: f64,
    pub x1: f64,
}

impl Contact {
    pub fn length(&self) -> f64 {
        self.x1 - self.x0
    }
}

/// Support graph of one wall (petgraph `DiGraph`, edges upper → lower).
#[derive(Debug, Clone)]
pub struct SupportGraph {
    pub graph: DiGraph<Support, Contact>,
    nodes: HashMap<Support, NodeIndex>,
}

impl SupportGraph {
    /// Builds the graph of the given front faces.
    pub fn from_faces(faces: &[FaceRect], tolerance: f64) -> Self {
        let mut graph = DiGraph::new();
        let mut nodes = HashMap::new();
        nodes.insert(Support::Floor, graph.add_node(Support::Floor));
        for f in faces {
            nodes.insert(Support::Box(f.id), graph.add_node(Support::Box(f.id)));
        }
        for a in faces {
            let na = nodes[&Support::Box(a.id)];
            if a.y.abs() <= tolerance {
                graph.add_edge(
                    na,
                    nodes[&Support::Floor],
                    Contact {
                        x0: a.x,
                        x1: a.x + a.w,
                    },
                );
            }
            for b in faces {
                if a.id == b.id || (a.y - (b.y + b.h)).abs() > tolerance {
                    continue;
                }
                let x0 = a.x.max(b.x);
                let x1 = (a.x + a.w).min(b.x + b.w);
                if x1 - x0 > tolerance {
                    graph.add_edge(na, nodes[&Support::Box(b.id)], Contact { x0, x1 });
                }
            }
        }
        Self { graph, nodes }
    }

    /// The graph of a whole scene (targets included).
    pub fn from_scene(scene: &Scene) -> Self {
        let faces = crate::scene::complement_faces(scene, &[]);
        Self::from_faces(&faces, DEFAULT_CONTACT_TOLERANCE_M)
    }

    fn node(&self, s: Support) -> Option<NodeIndex> {
        self.nodes.get(&s).copied()
    }

    /// What box `id` rests on, with the contact intervals, in insertion order.
    pub fn supports_of(&self, id: u32) -> Vec<(Support, Contact)> {
        let Some(n) = self.node(Support::Box(id)) else {
            return Vec::new();
        };
        let mut v: Vec<_> = self
            .graph
            .edges_directed(n, Direction::Outgoing)
            .map(|e| (self.graph[e.target()], *e.weight()))
            .collect();
        v.reverse();
        v
    }

    /// The boxes resting directly on `s`, ascending.
    pub fn carried_by(&self, s: Support) -> Vec<u32> {
        let Some(n) = self.node(s) else {
            return Vec::new();
        };
        let mut v: Vec<u32> = self
            .graph
            .neighbors_directed(n, Direction::Incoming)
            .filter_map(|m| match self.graph[m] {
                Support::Box(id) => Some(id),
                Support::Floor => None,
            })
            .collect();
        v.sort_unstable();
        v.dedup();
        v
    }

    /// Every box resting directly or transitively on box `id`, ascending.
    pub fn above(&self, id: u32) -> Vec<u32> {
        let mut out = BTreeSet::new();
        let mut stack = vec![id];
        while let Some(b) = stack.pop() {
            for c in self.carried_by(Support::Box(b)) {
                if out.insert(c) {
                    stack.push(c);
                }
            }
        }
        out.into_iter().collect()
    }

    /// Boxes with no support at all (floating in the geometry), ascending.
    pub fn unsupported(&self) -> Vec<u32> {
        let mut v: Vec<u32> = self
            .graph
            .node_indices()
            .filter_map(|n| match self.graph[n] {
                Support::Box(id)
                    if self
                        .graph
                        .edges_directed(n, Direction::Outgoing)
                        .next()
                        .is_none() =>
                {
                    Some(id)
                }
                _ => None,
            })
            .collect();
        v.sort_unstable();
        v
    }

    /// Number of supports (boxes or floor) under box `id`.
    pub fn support_count(&self, id: u32) -> usize {
        self.supports_of(id).len()
    }
}
