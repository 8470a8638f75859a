//! The digital twin of one rack shelf: the scene model and its validation, the Table-1 scene
//! generator (and a second, skyline generator for measuring), the rapier3d physics world and labeller, and the support graph.
//!
//! A library with no IPC: the stages and the pipeline call it.

pub mod generate;
pub mod perceive;
pub mod physics;
pub mod scene;
pub mod skyline;
pub mod support;

pub use generate::{case_spec, generate_scene, scene_id};
pub use physics::{
    BoxTruth, DECIDED_FACTOR_DEG, DECIDED_FACTOR_M, Execution, PhysicsConfig, Pull, Twin,
    execute_removals, execute_removals_in, execute_removals_judged, label_removal,
    label_removal_pinned, label_scene,
};
pub use scene::{DENSITY_KG_M3, box_mass, complement_faces, read_scenes, validate};
pub use skyline::{generate_skyline, skyline_id};
pub use support::{Support, SupportGraph};
