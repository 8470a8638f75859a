//! The JSON Schema of the scene file stays in step with the Rust types that read and write it.

use std::collections::BTreeSet;

use stackpick_tests::handmade_scene;

fn schema() -> serde_json::Value {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../schemas/scene.schema.json");
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn keys(v: &serde_json::Value) -> BTreeSet<String> {
    v.as_object().unwrap().keys().cloned().collect()
}

fn required(s: &serde_json::Value) -> BTreeSet<String> {
    s["required"]
        .as_array()
        .unwrap()
        .iter()
        .map(|k| k.as_str().unwrap().to_owned())
        .collect()
}

#[test]
fn schema_describes_every_field_the_writer_emits() {
    let s = schema();
    assert_eq!(
        s["properties"]["format"]["const"],
        stackpick_schemas::SCENE_FORMAT_V1
    );
    let mut scene = handmade_scene("cantilever-held");
    let written = serde_json::to_value(&scene).unwrap();
    let props = keys(&s["properties"]);
    assert!(
        keys(&written).is_subset(&props),
        "{:?} vs {props:?}",
        keys(&written)
    );
    assert!(required(&s).is_subset(&keys(&written)));
    assert_eq!(
        keys(&written["shelf"]),
        keys(&s["properties"]["shelf"]["properties"])
    );
    let item = &s["properties"]["boxes"]["items"];
    // Box 3 has an explicit mass: every box property appears.
    assert_eq!(keys(&written["boxes"][3]), keys(&item["properties"]));
    assert!(required(item).is_subset(&keys(&written["boxes"][0])));
    // Optional fields in the schema are optional to the reader too.
    scene.boxes[3].mass = None;
    let mut v = serde_json::to_value(&scene).unwrap();
    for k in keys(&s["properties"]).difference(&required(&s)) {
        v.as_object_mut().unwrap().remove(k);
    }
    let back: stackpick_schemas::Scene = serde_json::from_value(v).unwrap();
    assert_eq!(
        back.friction,
        s["properties"]["friction"]["default"].as_f64().unwrap()
    );
    assert_eq!(back.case, 0);
    assert!(back.targets.is_empty());
}
