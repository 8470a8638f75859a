//! The segmenter's data: `seg-dataset` frames and their front-face labels.

mod common;

use common::*;
use std::fs;
use std::path::Path;

/// Pixel of a shelf point through a frame's camera, from its recorded parameters (a second
/// implementation of the pinhole model: yaw about y, then pitch about x; image rows down).
fn project(cam: &serde_json::Value, p: [f64; 3]) -> (f64, f64) {
    let g = |k: &str| cam[k].as_f64().unwrap();
    let pos: Vec<f64> = cam["pos"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let v = [p[0] - pos[0], p[1] - pos[1], p[2] - pos[2]];
    let (cy, sy) = (g("yaw").cos(), g("yaw").sin());
    let (cp, sp) = (g("pitch").cos(), g("pitch").sin());
    let x = cy * v[0] - sy * v[2];
    let z = sy * v[0] + cy * v[2];
    let y = cp * v[1] - sp * z;
    let z = sp * v[1] + cp * z;
    let f = g("f_px");
    (g("width") / 2.0 + f * x / z, g("height") / 2.0 - f * y / z)
}

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    for sub in ["", "images", "masks"] {
        let d = dir.join(sub);
        let mut names: Vec<_> = fs::read_dir(&d)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.is_file())
            .collect();
        names.sort();
        for p in names {
            out.push((p.display().to_string(), fs::read(&p).unwrap()));
        }
    }
    out
}

/// A face line's rectangle `(x0, y0, x1, y1)` on the shelf plane.
fn rect(f: &serde_json::Value) -> (f64, f64, f64, f64) {
    let g = |k: &str| f[k].as_f64().unwrap();
    (g("x"), g("y"), g("x") + g("w"), g("y") + g("h"))
}

fn iou(a: (f64, f64, f64, f64), b: (f64, f64, f64, f64)) -> f64 {
    let w = (a.2.min(b.2) - a.0.max(b.0)).max(0.0);
    let h = (a.3.min(b.3) - a.1.max(b.1)).max(0.0);
    let i = w * h;
    i / ((a.2 - a.0) * (a.3 - a.1) + (b.2 - b.0) * (b.3 - b.1) - i)
}

/// The true faces of a `seg-dataset` line that the frame shows whole.
fn visible_truths(line: &serde_json::Value) -> Vec<(f64, f64, f64, f64)> {
    let cam = &line["camera"];
    let (w, h) = (
        cam["width"].as_f64().unwrap(),
        cam["height"].as_f64().unwrap(),
    );
    line["faces"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|f| {
            let px: Vec<f64> = f["px"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect();
            px[0] > 0.0 && px[1] > 0.0 && px[2] < w && px[3] < h
        })
        .map(rect)
        .collect()
}

/// `[camera]` keys of a `seg-dataset` line's camera.
fn camera_keys(cam: &serde_json::Value) -> String {
    format!(
        "[camera]\nwidth = {}\nheight = {}\nf_px = {}\npos = {}\nyaw = {}\npitch = {}\n",
        cam["width"], cam["height"], cam["f_px"], cam["pos"], cam["yaw"], cam["pitch"]
    )
}

const SHELF_KEYS: &str = "[shelf]\nwidth = 2.6\nheight = 2.2\ndepth = 0.6\nside_walls = true\n";

/// The same seed writes the same bytes; the labels are the front faces where the camera
/// puts them (within 2 px, from the recorded camera through a second projection), the masks
/// hold exactly the labelled pixels, and the looks vary from frame to frame.
#[test]
fn seg_dataset_is_reproducible_and_labels_the_front_faces_only() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    for d in [&a, &b] {
        ok(&[
            "seg-dataset",
            "--out",
            d.to_str().unwrap(),
            "--count",
            "6",
            "--seed",
            "91",
            "--width",
            "480",
            "--height",
            "270",
        ]);
    }
    let (fa, fb) = (files(&a), files(&b));
    assert_eq!(fa.len(), 6 + 6 + 2);
    for ((_, x), (n, y)) in fa.iter().zip(&fb) {
        assert!(x == y, "{n} differs between two runs of one seed");
    }
    let text = fs::read_to_string(a.join("frames.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 6);
    let mut lights = Vec::new();
    for l in &lines {
        lights.push(l["look"]["light"].as_f64().unwrap());
        let cam = &l["camera"];
        let faces = l["faces"].as_array().unwrap();
        assert!(!faces.is_empty(), "{l}");
        let mask = image::open(a.join("masks").join(l["frame"].as_str().unwrap()))
            .unwrap()
            .into_luma16();
        let labelled = mask.pixels().filter(|p| p[0] != 0).count() as u64;
        let area: u64 = faces.iter().map(|f| f["area_px"].as_u64().unwrap()).sum();
        assert_eq!(labelled, area);
        for f in faces {
            let g = |k: &str| f[k].as_f64().unwrap();
            let (x0, y0, x1, y1) = (g("x"), g("y"), g("x") + g("w"), g("y") + g("h"));
            let px: Vec<u64> = f["px"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_u64().unwrap())
                .collect();
            // A fully visible face: its mask's pixel box is the projected front rectangle.
            let full = (g("w") * g("h")) > 0.0 && f["area_px"].as_u64().unwrap() > 50;
            if !full {
                continue;
            }
            let (ul, vt) = project(cam, [x0, y1, 0.0]);
            let (ur, vb) = project(cam, [x1, y0, 0.0]);
            let (w, h) = (
                cam["width"].as_f64().unwrap(),
                cam["height"].as_f64().unwrap(),
            );
            if ul < 0.0 || vt < 0.0 || ur > w || vb > h {
                continue; // cut by the frame's edge
            }
            let near = |a: f64, b: u64| (a - b as f64).abs() <= 2.0;
            assert!(
                near(ul, px[0]) && near(vt, px[1]) && near(ur, px[2]) && near(vb, px[3]),
                "box {}: mask {px:?}, projected ({ul:.1}, {vt:.1}, {ur:.1}, {vb:.1})",
                f["id"]
            );
            // Just above the front face's top edge the mask is not this box: its top face
            // (seen from above) is not labelled.
            let (uc, _) = project(cam, [(x0 + x1) / 2.0, y1, 0.0]);
            let v_above = vt - 3.0;
            if v_above >= 0.0 && cam["pos"][1].as_f64().unwrap() > y1 {
                let id = mask.get_pixel(uc as u32, v_above as u32)[0];
                assert_ne!(u64::from(id), f["id"].as_u64().unwrap() + 1, "{l}");
            }
        }
    }
    lights.sort_by(f64::total_cmp);
    lights.dedup();
    assert_eq!(lights.len(), 6, "every frame its own light level");
    // An existing folder is refused, and left as it was.
    let o = run(&[
        "seg-dataset",
        "--out",
        a.to_str().unwrap(),
        "--count",
        "1",
        "--seed",
        "1",
    ]);
    assert!(!o.status.success());
    assert_eq!(files(&a).len(), 14);
}

/// `seg-eval` scores the instance-id oracle on fresh frames: it finds every fully visible face
/// (the ids are exact), adds none, and its edges are off by pixel quantisation only (about a
/// pixel: ≤ 1.2 cm at 480 × 270, where a pixel is ~1 cm on the front plane).
#[test]
fn seg_eval_scores_the_oracle_as_its_pixels_allow() {
    let v = json_of(&ok(&[
        "seg-eval",
        "--count",
        "4",
        "--seed",
        "1001",
        "--width",
        "480",
        "--height",
        "270",
        "--segmenter",
        "sim-truth",
        "--json",
    ]));
    for k in [
        "frames",
        "recall_50",
        "precision_50",
        "recall_90",
        "precision_90",
        "edge_cm_p50",
        "edge_cm_p95",
        "edge_cm_max",
        "frames_complete",
        "ms_p50",
        "ms_p99",
    ] {
        assert!(v[k].is_number(), "{k}: {v}");
    }
    assert_eq!(v["oracle"], true);
    assert!(v["faces"].as_u64().unwrap() > 20, "{v}");
    assert_eq!(v["recall_50"], 1.0, "{v}");
    assert_eq!(v["precision_50"], 1.0, "{v}");
    assert_eq!(v["frames_complete"], 1.0, "{v}");
    let f = |k: &str| v[k].as_f64().unwrap();
    assert!(f("edge_cm_p50") <= f("edge_cm_p95") && f("edge_cm_p95") <= f("edge_cm_max"));
    assert!(f("edge_cm_max") <= 2.4, "{v}");
    assert!(f("ms_p50") > 0.0 && f("ms_p50") <= f("ms_p99"));
}

/// `stackpick segment` on a folder of frames with the committed model: one line a frame in
/// name order, the faces on the shelf plane where the frame's true faces are (the camera of
/// CAMERA.toml is the one that drew them; `seg-dataset` wrote the truth), scores in (0, 1];
/// a frame of another size, a camera file without `[shelf]` and the oracle are refused naming
/// what is wrong, and no output is left behind.
#[test]
fn segment_turns_a_folder_of_frames_into_faces_on_the_shelf() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    ok(&[
        "seg-dataset",
        "--out",
        data.to_str().unwrap(),
        "--count",
        "1",
        "--seed",
        "4243",
    ]);
    let line: serde_json::Value = serde_json::from_str(
        fs::read_to_string(data.join("frames.jsonl"))
            .unwrap()
            .lines()
            .next()
            .unwrap(),
    )
    .unwrap();
    let cam = &line["camera"];
    let frames = tmp.path().join("frames");
    fs::create_dir_all(&frames).unwrap();
    let img = image::open(data.join("images/000000.png"))
        .unwrap()
        .to_rgb8();
    img.save(frames.join("b.png")).unwrap();
    img.save(frames.join("a.jpg")).unwrap();
    fs::write(frames.join("notes.txt"), "not a frame").unwrap();
    let camera = tmp.path().join("camera.toml");
    let cam_text = camera_keys(cam);
    fs::write(&camera, format!("{cam_text}{SHELF_KEYS}")).unwrap();
    let out = tmp.path().join("faces.jsonl");
    let args = |cam: &Path, out: &Path| {
        vec![
            "segment".to_owned(),
            "--frames".into(),
            frames.display().to_string(),
            "--camera".into(),
            cam.display().to_string(),
            "--out".into(),
            out.display().to_string(),
        ]
    };
    let a = args(&camera, &out);
    ok(&a.iter().map(String::as_str).collect::<Vec<_>>());
    let lines: Vec<serde_json::Value> = fs::read_to_string(&out)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let names: Vec<&str> = lines.iter().map(|l| l["frame"].as_str().unwrap()).collect();
    assert_eq!(names, vec!["a.jpg", "b.png"]);
    // The PNG frame: the fully visible true faces are found at IoU ≥ 0.5 on the shelf plane as
    // often as the committed model finds faces (51 % of held-out faces, README; 31 of 44 on
    // this frame when it was committed): under 40 % means the folder path feeds the model
    // wrongly (camera, scale, decoding), not that the model is weak.
    let found = lines[1]["faces"].as_array().unwrap();
    let truths = visible_truths(&line);
    assert!(truths.len() >= 10, "{line}");
    let hit = truths
        .iter()
        .filter(|t| found.iter().any(|f| iou(**t, rect(f)) >= 0.5))
        .count();
    assert!(
        hit as f64 >= 0.4 * truths.len() as f64,
        "{hit} of {} true faces found: {found:?}",
        truths.len()
    );
    for f in found {
        let s = f["score"].as_f64().unwrap();
        assert!(s > 0.0 && s <= 1.0, "{f}");
    }
    refusals(tmp.path(), &frames, &camera, &cam_text, &args);
}

/// `segment --segmenter model-fine`: the model's faces, then the small ones its full-resolution
/// pass adds. A frame of a skyline wall (seed 4243, frame 3: 20 of its 35 whole faces under
/// 12 cm on a side) whose small faces the first pass misses: the pass must add faces, and some
/// of them must lie on true faces (IoU ≥ 0.5, on the shelf plane) — a tile placed wrongly in
/// the frame (by its width or height, a metre or more on the shelf) would put every face it adds
/// away from its box. (On this frame 2 of the 8 added faces match, the others lie on no whole
/// front face; on the held-out frames of the README about two in three of those added do.)
/// Segments frame 3 of seed 4243's aisle frames (a skyline wall) with each segmenter named:
/// their faces, and the frame's visible whole front faces.
type FacesAndTruths = (Vec<Vec<serde_json::Value>>, Vec<(f64, f64, f64, f64)>);

fn skyline_frame_faces(segmenters: &[&str]) -> FacesAndTruths {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    let d = data.display().to_string();
    ok(&["seg-dataset", "--out", &d, "--count", "4", "--seed", "4243"]);
    let text = fs::read_to_string(data.join("frames.jsonl")).unwrap();
    let line: serde_json::Value = serde_json::from_str(text.lines().nth(3).unwrap()).unwrap();
    let frames = tmp.path().join("frames");
    fs::create_dir_all(&frames).unwrap();
    fs::copy(data.join("images/000003.png"), frames.join("f.png")).unwrap();
    let camera = tmp.path().join("camera.toml");
    fs::write(
        &camera,
        format!("{}{SHELF_KEYS}", camera_keys(&line["camera"])),
    )
    .unwrap();
    let run = |segmenter: &str| -> Vec<serde_json::Value> {
        let out = tmp.path().join(format!("{segmenter}.jsonl"));
        let (f, c, o) = (
            frames.display().to_string(),
            camera.display().to_string(),
            out.display().to_string(),
        );
        ok(&[
            "segment",
            "--frames",
            &f,
            "--camera",
            &c,
            "--out",
            &o,
            "--segmenter",
            segmenter,
        ]);
        let l: serde_json::Value =
            serde_json::from_str(fs::read_to_string(&out).unwrap().lines().next().unwrap())
                .unwrap();
        l["faces"].as_array().unwrap().clone()
    };
    (
        segmenters.iter().map(|s| run(s)).collect(),
        visible_truths(&line),
    )
}

#[test]
fn the_full_resolution_pass_adds_small_faces_on_true_faces() {
    let (faces, truths) = skyline_frame_faces(&["model", "model-fine"]);
    let (found, fine) = (faces[0].clone(), faces[1].clone());
    assert_eq!(
        &fine[..found.len()],
        &found[..],
        "the first pass's faces come first, unchanged"
    );
    let added = &fine[found.len()..];
    let small_missed = truths
        .iter()
        .filter(|t| (t.2 - t.0).min(t.3 - t.1) < 0.12)
        .filter(|t| !found.iter().any(|f| iou(**t, rect(f)) >= 0.5))
        .count();
    assert!(
        small_missed > 0,
        "the frame has no small face the first pass misses"
    );
    assert!(
        !added.is_empty(),
        "{small_missed} small faces missed, none added"
    );
    let on_truth = added
        .iter()
        .filter(|f| truths.iter().any(|t| iou(*t, rect(f)) >= 0.5))
        .count();
    assert!(
        on_truth >= 2,
        "{on_truth} of {} added faces on a true face: {added:?}",
        added.len()
    );
}

/// `--segmenter model-4` (the committed network whose map has a cell every 4 frame pixels
/// instead of 8): on the same skyline frame it finds more of the faces under 12 cm on a side
/// (IoU ≥ 0.5 on the shelf plane) than `model` does, as cells half the size let a face of
/// 13–27 pixels have interior cells at all; its card says so (cells of 4 pixels, trained from
/// the stride-4 network's checkpoint and then on from its own).
#[test]
fn the_model_with_finer_cells_finds_more_small_faces() {
    let (faces, truths) = skyline_frame_faces(&["model", "model-4"]);
    let small: Vec<_> = truths
        .iter()
        .filter(|t| (t.2 - t.0).min(t.3 - t.1) < 0.12)
        .collect();
    let found = |fs: &[serde_json::Value]| {
        small
            .iter()
            .filter(|t| fs.iter().any(|f| iou(***t, rect(f)) >= 0.5))
            .count()
    };
    let (coarse, fine) = (found(&faces[0]), found(&faces[1]));
    assert!(
        fine > coarse,
        "{} small faces: model found {coarse}, model-4 {fine}",
        small.len()
    );
    let card: serde_json::Value = serde_json::from_str(
        &fs::read_to_string(root().join("stages/segment/models/seg4.onnx.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(card["shape"]["stride"], 2);
    assert_eq!(card["shape"]["scale"], 2);
    // Trained in three stages: the fine head from the stride-4 network's finished run, then
    // on from that network whole, twice; the card's command is the last stage's, each stage
    // starts from the one before's last checkpoint, and each of those is committed.
    let stages = card["stages"].as_array().unwrap();
    assert_eq!(stages.len(), 3, "{card}");
    assert!(
        stages[0]["command"]
            .as_str()
            .unwrap()
            .contains("--init stages/segment/models/seg-train-checkpoint/step-004000.model.bpk"),
        "{card}"
    );
    let last = card["command"].as_str().unwrap();
    assert_eq!(stages[2]["command"].as_str(), Some(last));
    let second = "stages/segment/models/seg4-train-checkpoint/step-001500.model.bpk";
    let third = "stages/segment/models/seg4b-train-checkpoint/step-001200.model.bpk";
    assert!(
        stages[1]["command"]
            .as_str()
            .unwrap()
            .contains(&format!("--init {second}")),
        "{card}"
    );
    assert!(last.contains(&format!("--init {third}")), "{card}");
    for f in [
        second,
        third,
        "stages/segment/models/seg4c-train-checkpoint/step-001200.model.bpk",
        "stages/segment/models/seg-train-checkpoint/step-004000.model.bpk",
    ] {
        assert!(root().join(f).is_file(), "{f}");
    }
}

/// `segment`'s refusals: each names its file or field, and leaves no output.
fn refusals(
    tmp: &Path,
    frames: &Path,
    camera: &Path,
    cam_text: &str,
    args: &dyn Fn(&Path, &Path) -> Vec<String>,
) {
    // Refusals: each names its file or field, and leaves no output.
    let bad_out = tmp.join("bad.jsonl");
    let no_shelf = tmp.join("no-shelf.toml");
    fs::write(&no_shelf, cam_text).unwrap();
    let o = run(&args(&no_shelf, &bad_out)
        .iter()
        .map(String::as_str)
        .collect::<Vec<_>>());
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("no-shelf.toml") && err.contains("shelf"),
        "{err}"
    );
    image::RgbImage::new(64, 64)
        .save(frames.join("c.png"))
        .unwrap();
    let o = run(&args(camera, &bad_out)
        .iter()
        .map(String::as_str)
        .collect::<Vec<_>>());
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("c.png") && err.contains("64×64"), "{err}");
    let mut oracle = args(camera, &bad_out);
    oracle.extend(["--segmenter".into(), "sim-truth".into()]);
    let o = run(&oracle.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("instance ids"));
    assert!(!bad_out.exists());
    assert!(!tmp.join("bad.jsonl.partial").exists());
}

/// `train-seg` refuses a stride the network has no head for and an `--init` file that is not
/// there, naming them, before it trains or writes anything; `seg-eval --card` is refused
/// before any frame for a segmenter with no card, as are a card's malformed or out-of-range
/// decode settings and a `--seam-lines` out of range.
#[test]
fn train_seg_and_seg_eval_refuse_what_they_cannot_do() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("m.onnx");
    let ck = tmp.path().join("ck");
    let (o, c) = (out.display().to_string(), ck.display().to_string());
    let train = |extra: &[&str]| {
        let mut args = vec![
            "train-seg",
            "--steps",
            "1",
            "--checkpoints",
            &c,
            "--out",
            &o,
        ];
        args.extend_from_slice(extra);
        let bad = run(&args);
        assert!(!bad.status.success(), "{extra:?}");
        String::from_utf8_lossy(&bad.stderr).into_owned()
    };
    let err = train(&["--stride", "3"]);
    assert!(err.contains("--stride 3"), "{err}");
    let missing = tmp.path().join("no-such.model.bpk");
    let err = train(&["--stride", "2", "--init", missing.to_str().unwrap()]);
    assert!(err.contains("no-such.model.bpk"), "{err}");
    assert!(!out.exists() && !ck.exists(), "nothing written");
    // `seg-eval` on one development frame, with `extra`.
    let one_frame = |extra: &[&str]| -> Vec<String> {
        ["seg-eval", "--count", "1", "--seed", "9101"]
            .iter()
            .chain(extra)
            .map(|a| a.to_string())
            .collect()
    };
    let args = one_frame(&["--segmenter", "sim-truth", "--card"]);
    let bad = run(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(!bad.status.success());
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(err.contains("--card"), "{err}");
    // A card whose seam-line cut is not [share, p], and a cut out of range, are refused.
    let model = tmp.path().join("seg4.onnx");
    fs::copy(root().join("stages/segment/models/seg4.onnx"), &model).unwrap();
    let mut card: serde_json::Value = serde_json::from_str(
        &fs::read_to_string(root().join("stages/segment/models/seg4.onnx.json")).unwrap(),
    )
    .unwrap();
    card["decode"]["seam_lines"] = serde_json::json!("wide");
    fs::write(tmp.path().join("seg4.onnx.json"), card.to_string()).unwrap();
    let m = model.display().to_string();
    let eval = |extra: &[&str]| {
        let args = one_frame(extra);
        let bad = run(&args.iter().map(String::as_str).collect::<Vec<_>>());
        assert!(!bad.status.success(), "{extra:?}");
        String::from_utf8_lossy(&bad.stderr).into_owned()
    };
    let err = eval(&["--segmenter-model", &m]);
    assert!(err.contains("decode.seam_lines"), "{err}");
    // Out of range in the card, or another decode setting of the wrong kind: refused too,
    // naming the field (never read as the default).
    for (field, value) in [
        ("seam_lines", serde_json::json!([0.8, 2.0])),
        ("min_core", serde_json::json!("eight")),
        ("drop_nested", serde_json::json!(1)),
    ] {
        let mut c = card.clone();
        c["decode"]["seam_lines"] = serde_json::json!([0.8, 0.3]);
        c["decode"][field] = value;
        fs::write(tmp.path().join("seg4.onnx.json"), c.to_string()).unwrap();
        let err = eval(&["--segmenter-model", &m]);
        assert!(err.contains(&format!("decode.{field}")), "{err}");
    }
    let err = eval(&["--segmenter", "model-4", "--seam-lines", "0.8,2"]);
    assert!(err.contains("--seam-lines 0.8,2"), "{err}");
    // `--card` writes the run's figures into the card beside the model, with the command
    // that made them — the look included (the twin's tolerance is read from them).
    let good = tmp.path().join("good");
    fs::create_dir_all(&good).unwrap();
    let model = good.join("seg4.onnx");
    fs::copy(root().join("stages/segment/models/seg4.onnx"), &model).unwrap();
    fs::copy(
        root().join("stages/segment/models/seg4.onnx.json"),
        good.join("seg4.onnx.json"),
    )
    .unwrap();
    let m = model.display().to_string();
    let args = one_frame(&[
        "--segmenter",
        "model-4",
        "--segmenter-model",
        &m,
        "--look",
        "rack",
        "--card",
    ]);
    ok(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let card: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(good.join("seg4.onnx.json")).unwrap()).unwrap();
    let metrics = &card["metrics"];
    assert_eq!(metrics["frames"], 1, "{metrics}");
    assert_eq!(metrics["look"], "rack", "{metrics}");
    let command = metrics["command"].as_str().unwrap();
    assert!(
        command.contains("--count 1 --seed 9101") && command.contains("--look rack"),
        "{command}"
    );
}
