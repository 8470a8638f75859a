//! Scene files: reading, validation, writing.
//!
//! A scene file is JSON Lines: one [`Scene`] per line, documented by
//! `schemas/scene.schema.json`. Every error names the file, the line, the scene id (where it
//! could be read) and the field.

use std::collections::HashSet;
use std::fmt;
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};

use stackpick_schemas::{BoxSpec, FaceRect, SCENE_FORMAT_V1, Scene};

/// Density of a box without an explicit mass (kg/m³): a carton of mixed goods. The scene-format
/// example (0.4 × 0.3 × 0.4 m, 7.2 kg) uses it.
pub const DENSITY_KG_M3: f64 = 150.0;

/// Two boxes whose interiors overlap by more than this in both x and y overlap (m).
pub const OVERLAP_TOLERANCE_M: f64 = 1e-6;

/// Mass of a box: its own `mass`, else density × volume.
pub fn box_mass(b: &BoxSpec) -> f64 {
    b.mass.unwrap_or(DENSITY_KG_M3 * b.w * b.h * b.d)
}

/// Front-face rectangles of the boxes of `scene` that are not in `removed`.
pub fn complement_faces(scene: &Scene, removed: &[u32]) -> Vec<FaceRect> {
    scene
        .boxes
        .iter()
        .filter(|b| !removed.contains(&b.id))
        .map(|b| FaceRect {
            id: b.id,
            x: b.x,
            y: b.y,
            w: b.w,
            h: b.h,
        })
        .collect()
}

/// What is wrong with a scene, and where inside it.
#[derive(Debug, Clone, PartialEq)]
pub struct Invalid {
    /// Path of the offending field, e.g. `boxes[3].w`.
    pub field: String,
    pub message: String,
}

impl fmt::Display for Invalid {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "field `{}`: {}", self.field, self.message)
    }
}

fn invalid(field: impl Into<String>, message: impl Into<String>) -> Invalid {
    Invalid {
        field: field.into(),
        message: message.into(),
    }
}

fn positive(field: String, v: f64) -> Result<(), Invalid> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(invalid(
            field,
            format!("must be a finite number > 0 (got {v})"),
        ))
    }
}

fn finite(field: String, v: f64) -> Result<(), Invalid> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(invalid(field, format!("must be finite (got {v})")))
    }
}

/// Checks everything a physics engine or an external tool needs to rebuild the scene: format,
/// positive sizes, boxes inside the shelf, no overlapping boxes, unique ids, targets that exist.
pub fn validate(scene: &Scene) -> Result<(), Invalid> {
    if scene.format != SCENE_FORMAT_V1 {
        return Err(invalid(
            "format",
            format!(
                "unknown format {:?}, expected {SCENE_FORMAT_V1:?}",
                scene.format
            ),
        ));
    }
    if scene.id.is_empty() {
        return Err(invalid("id", "must not be empty"));
    }
    if scene.case > 4 {
        return Err(invalid(
            "case",
            format!("must be 0 (hand-made) or 1–4 (got {})", scene.case),
        ));
    }
    let s = &scene.shelf;
    positive("shelf.width".into(), s.width)?;
    positive("shelf.height".into(), s.height)?;
    positive("shelf.depth".into(), s.depth)?;
    if !(scene.friction.is_finite() && scene.friction >= 0.0) {
        return Err(invalid(
            "friction",
            format!("must be a finite number ≥ 0 (got {})", scene.friction),
        ));
    }
    let eps = OVERLAP_TOLERANCE_M;
    let mut ids = HashSet::new();
    for (i, b) in scene.boxes.iter().enumerate() {
        let f = |name: &str| format!("boxes[{i}].{name}");
        if !ids.insert(b.id) {
            return Err(invalid(f("id"), format!("duplicate box id {}", b.id)));
        }
        finite(f("x"), b.x)?;
        finite(f("y"), b.y)?;
        positive(f("w"), b.w)?;
        positive(f("h"), b.h)?;
        positive(f("d"), b.d)?;
        if let Some(m) = b.mass {
            positive(f("mass"), m)?;
        }
        if b.x < -eps {
            return Err(invalid(
                f("x"),
                format!("box {} starts left of the shelf (x = {} < 0)", b.id, b.x),
            ));
        }
        if b.x + b.w > s.width + eps {
            return Err(invalid(
                f("w"),
                format!(
                    "box {} ends right of the shelf (x + w = {} > shelf.width = {})",
                    b.id,
                    b.x + b.w,
                    s.width
                ),
            ));
        }
        if b.y < -eps {
            return Err(invalid(
                f("y"),
                format!("box {} is below the shelf floor (y = {} < 0)", b.id, b.y),
            ));
        }
        if b.y + b.h > s.height + eps {
            return Err(invalid(
                f("h"),
                format!(
                    "box {} is taller than the shelf (y + h = {} > shelf.height = {})",
                    b.id,
                    b.y + b.h,
                    s.height
                ),
            ));
        }
        if b.d > s.depth + eps {
            return Err(invalid(
                f("d"),
                format!(
                    "box {} is deeper than the shelf (d = {} > shelf.depth = {})",
                    b.id, b.d, s.depth
                ),
            ));
        }
    }
    for (i, a) in scene.boxes.iter().enumerate() {
        for (j, b) in scene.boxes.iter().enumerate().skip(i + 1) {
            let ox = (a.x + a.w).min(b.x + b.w) - a.x.max(b.x);
            let oy = (a.y + a.h).min(b.y + b.h) - a.y.max(b.y);
            if ox > eps && oy > eps {
                return Err(invalid(
                    format!("boxes[{j}]"),
                    format!(
                        "box {} overlaps box {} (boxes[{i}]) by {:.4} m × {:.4} m",
                        b.id, a.id, ox, oy
                    ),
                ));
            }
        }
    }
    let mut seen = HashSet::new();
    for (k, t) in scene.targets.iter().enumerate() {
        if !ids.contains(t) {
            return Err(invalid(
                format!("targets[{k}]"),
                format!("target {t} is not a box of this scene"),
            ));
        }
        if !seen.insert(*t) {
            return Err(invalid(
                format!("targets[{k}]"),
                format!("target {t} is listed twice"),
            ));
        }
    }
    Ok(())
}

/// An error reading a scene file: file, line, scene and field.
#[derive(Debug, thiserror::Error)]
pub enum SceneFileError {
    #[error("{}: cannot read: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: line {line}{}: {message}", path.display(), scene_label(scene))]
    Bad {
        path: PathBuf,
        line: usize,
        scene: Option<String>,
        field: Option<String>,
        message: String,
    },
    #[error("{}: holds no scene", path.display())]
    Empty { path: PathBuf },
}

fn scene_label(scene: &Option<String>) -> String {
    match scene {
        Some(id) => format!(" (scene {id:?})"),
        None => String::new(),
    }
}

/// Parses one line of a scene file and validates it. `path` and `line` (1-based) only name the
/// place in errors.
pub fn parse_scene_line(path: &Path, line: usize, text: &str) -> Result<Scene, SceneFileError> {
    let bad = |scene: Option<String>, field: Option<String>, message: String| SceneFileError::Bad {
        path: path.to_path_buf(),
        line,
        scene,
        field,
        message,
    };
    // The scene id, if the line is JSON at all, names the scene in errors.
    let value: serde_json::Value =
        serde_json::from_str(text).map_err(|e| bad(None, None, format!("malformed JSON: {e}")))?;
    let id = value.get("id").and_then(|v| v.as_str()).map(str::to_owned);
    let scene: Scene = serde_path_to_error::deserialize(&value).map_err(|e| {
        let field = e.path().to_string();
        bad(
            id.clone(),
            Some(field.clone()),
            format!("field `{field}`: {}", e.inner()),
        )
    })?;
    validate(&scene).map_err(|e| bad(id, Some(e.field.clone()), e.to_string()))?;
    Ok(scene)
}

/// Reads and validates every scene of a `.jsonl` file. Blank lines are skipped. Scene ids must
/// be unique within the file. Fails on the first bad line.
pub fn read_scenes(path: &Path) -> Result<Vec<Scene>, SceneFileError> {
    let file = std::fs::File::open(path).map_err(|source| SceneFileError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    read_scenes_from(path, file)
}

/// As [`read_scenes`], from any reader; `path` names the source in errors.
pub fn read_scenes_from(path: &Path, reader: impl Read) -> Result<Vec<Scene>, SceneFileError> {
    let mut scenes = Vec::new();
    let mut ids = HashSet::new();
    for (i, line) in BufReader::new(reader).lines().enumerate() {
        let line = line.map_err(|source| SceneFileError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        if line.trim().is_empty() {
            continue;
        }
        let scene = parse_scene_line(path, i + 1, &line)?;
        if !ids.insert(scene.id.clone()) {
            return Err(SceneFileError::Bad {
                path: path.to_path_buf(),
                line: i + 1,
                scene: Some(scene.id.clone()),
                field: Some("id".into()),
                message: format!("field `id`: scene id {:?} appears twice", scene.id),
            });
        }
        scenes.push(scene);
    }
    if scenes.is_empty() {
        return Err(SceneFileError::Empty {
            path: path.to_path_buf(),
        });
    }
    Ok(scenes)
}

/// One scene as one line of JSON (no trailing newline).
pub fn scene_to_line(scene: &Scene) -> String {
    serde_json::to_string(scene).expect("a scene always serialises")
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"{"format":"stackpick.scene/1","id":"s1","case":1,"shelf":{"width":2.6,"height":2.1,"depth":0.6,"side_walls":true},"friction":0.5,"boxes":[{"id":0,"x":0.0,"y":0.0,"w":0.4,"h":0.3,"d":0.4,"mass":7.2},{"id":1,"x":0.0,"y":0.3,"w":0.4,"h":0.3,"d":0.4}],"targets":[0]}"#;

    fn err(text: &str) -> String {
        parse_scene_line(Path::new("walls.jsonl"), 7, text)
            .expect_err("must be refused")
            .to_string()
    }

    fn with(f: impl FnOnce(&mut serde_json::Value)) -> String {
        let mut v: serde_json::Value = serde_json::from_str(GOOD).unwrap();
        f(&mut v);
        v.to_string()
    }

    #[test]
    fn the_format_example_parses_with_defaults_and_extra_fields() {
        let s = parse_scene_line(Path::new("x"), 1, GOOD).unwrap();
        assert_eq!(s.boxes.len(), 2);
        assert_eq!(box_mass(&s.boxes[0]), 7.2);
        assert!(
            (box_mass(&s.boxes[1]) - 7.2).abs() < 1e-9,
            "density × volume"
        );
        let extra = with(|v| {
            v["note"] = "hand-made".into();
            v["boxes"][0]["colour"] = "brown".into();
            v.as_object_mut().unwrap().remove("friction");
            v["shelf"].as_object_mut().unwrap().remove("side_walls");
        });
        let s = parse_scene_line(Path::new("x"), 1, &extra).unwrap();
        assert_eq!(s.friction, 0.5);
        assert!(s.shelf.side_walls);
    }

    #[test]
    fn malformed_json_names_file_and_line() {
        let e = err("{\"format\": ");
        assert!(e.starts_with("walls.jsonl: line 7: malformed JSON"), "{e}");
    }

    #[test]
    fn a_missing_or_mistyped_field_is_named_with_its_path() {
        let e = err(&with(|v| {
            v["boxes"][1].as_object_mut().unwrap().remove("w");
        }));
        assert!(
            e.contains("line 7 (scene \"s1\")") && e.contains("boxes[1]"),
            "{e}"
        );
        assert!(e.contains("missing field `w`"), "{e}");
        let e = err(&with(|v| v["shelf"]["width"] = "wide".into()));
        assert!(e.contains("shelf.width"), "{e}");
    }

    #[test]
    fn bad_geometry_is_refused_with_the_field() {
        let e = err(&with(|v| v["boxes"][1]["y"] = 0.2.into()));
        assert!(
            e.contains("field `boxes[1]`") && e.contains("overlaps box 0"),
            "{e}"
        );
        let e = err(&with(|v| v["boxes"][0]["x"] = 2.4.into()));
        assert!(
            e.contains("field `boxes[0].w`") && e.contains("right of the shelf"),
            "{e}"
        );
        let e = err(&with(|v| v["boxes"][0]["x"] = (-0.1).into()));
        assert!(
            e.contains("field `boxes[0].x`") && e.contains("left of the shelf"),
            "{e}"
        );
        let e = err(&with(|v| v["boxes"][1]["y"] = 1.9.into()));
        assert!(
            e.contains("field `boxes[1].h`") && e.contains("taller than the shelf"),
            "{e}"
        );
        let e = err(&with(|v| v["boxes"][0]["h"] = (-0.3).into()));
        assert!(e.contains("field `boxes[0].h`") && e.contains("> 0"), "{e}");
        let e = err(&with(|v| v["boxes"][0]["d"] = 0.0.into()));
        assert!(e.contains("field `boxes[0].d`"), "{e}");
        let e = err(&with(|v| v["boxes"][0]["d"] = 0.9.into()));
        assert!(e.contains("deeper than the shelf"), "{e}");
        let e = err(&with(|v| v["boxes"][0]["mass"] = (-1.0).into()));
        assert!(e.contains("field `boxes[0].mass`"), "{e}");
        let e = err(&with(|v| v["boxes"][1]["id"] = 0.into()));
        assert!(e.contains("duplicate box id 0"), "{e}");
    }

    #[test]
    fn targets_formats_and_shelves_are_checked() {
        let e = err(&with(|v| v["targets"] = serde_json::json!([0, 5])));
        assert!(
            e.contains("field `targets[1]`") && e.contains("target 5 is not a box"),
            "{e}"
        );
        let e = err(&with(|v| v["targets"] = serde_json::json!([1, 1])));
        assert!(e.contains("listed twice"), "{e}");
        let e = err(&with(|v| v["format"] = "stackpick.scene/9".into()));
        assert!(e.contains("field `format`"), "{e}");
        let e = err(&with(|v| v["shelf"]["depth"] = (-0.6).into()));
        assert!(e.contains("field `shelf.depth`"), "{e}");
        let e = err(&with(|v| v["friction"] = (-0.1).into()));
        assert!(e.contains("field `friction`"), "{e}");
        let e = err(&with(|v| v["case"] = 7.into()));
        assert!(e.contains("field `case`"), "{e}");
    }

    #[test]
    fn files_name_the_line_and_refuse_duplicate_ids() {
        let text = format!("{GOOD}\n\n{GOOD}\n");
        let e = read_scenes_from(Path::new("two.jsonl"), text.as_bytes())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("two.jsonl: line 3") && e.contains("appears twice"),
            "{e}"
        );
        let e = read_scenes_from(Path::new("empty.jsonl"), &b"\n"[..])
            .unwrap_err()
            .to_string();
        assert!(e.contains("holds no scene"), "{e}");
        let e = read_scenes(Path::new("/nonexistent/x.jsonl"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("/nonexistent/x.jsonl: cannot read"), "{e}");
    }

    #[test]
    fn touching_boxes_do_not_overlap() {
        // Box 1 sits exactly on box 0: allowed.
        assert!(parse_scene_line(Path::new("x"), 1, GOOD).is_ok());
    }
}
