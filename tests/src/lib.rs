//! Helpers for the workspace-level tests: the hand-built scenes of `tests/scenes/` and the
//! answers written beside them.

use std::path::PathBuf;

use stackpick_schemas::Scene;

/// Path of a file under `tests/scenes/`.
pub fn scene_file(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("scenes")
        .join(name)
}

/// A hand-built scene with the answer geometry gives (`expect_stable`, an extra field that
/// scene readers ignore) and the reason (`why`).
pub struct Handmade {
    pub scene: Scene,
    pub expect_stable: bool,
    pub why: String,
}

/// Every scene of `tests/scenes/handmade.jsonl`, read through the real scene reader.
pub fn handmade() -> Vec<Handmade> {
    let path = scene_file("handmade.jsonl");
    let scenes = stackpick_twin::read_scenes(&path).expect("handmade scenes are valid");
    let text = std::fs::read_to_string(&path).expect("readable");
    let extras: Vec<serde_json::Value> = text
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| serde_json::from_str(l).expect("json"))
        .collect();
    scenes
        .into_iter()
        .zip(extras)
        .map(|(scene, v)| Handmade {
            scene,
            expect_stable: v["expect_stable"].as_bool().expect("expect_stable"),
            why: v["why"].as_str().unwrap_or_default().to_owned(),
        })
        .collect()
}

/// The hand-built scene with this id.
pub fn handmade_scene(id: &str) -> Scene {
    handmade()
        .into_iter()
        .find(|h| h.scene.id == id)
        .unwrap_or_else(|| panic!("no hand-built scene {id}"))
        .scene
}
