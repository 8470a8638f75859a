//! The YOLOv8-seg decoder against ultralytics' own predictions for the same ONNX files and
//! image (`tests/fixtures/yolo`, made once by `scripts/yolo-fixture/make_fixture.py`; see its
//! FIXTURE.md): a 2-class model with a rectangular imgsz (192 × 256) on a 300 × 200 image (the
//! letterbox pads), exported raw and with `nms=True`.
//!
//! Tolerances: ultralytics resizes with OpenCV's fixed-point bilinear filter, this decoder in
//! floating point, which moves input values by ±1 on ~11 % of them (FIXTURE.md measured up to
//! 1e-3 on the scores and 0.03 px on the boxes); scores are held to 5e-3, boxes to 0.25 px,
//! masks to 0.5 % of each mask's pixels.

use std::path::Path;

use stackpick_segment::yolo::{Layout, YoloSegmenter};

fn fixture() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/yolo"))
}

fn rle_decode(m: &serde_json::Value) -> Vec<bool> {
    let n = (m["height"].as_u64().unwrap() * m["width"].as_u64().unwrap()) as usize;
    let mut out = Vec::with_capacity(n);
    let mut val = false;
    for r in m["rle"].as_array().unwrap() {
        out.extend(std::iter::repeat_n(val, r.as_u64().unwrap() as usize));
        val = !val;
    }
    assert_eq!(out.len(), n, "the run lengths cover the mask");
    out
}

fn parity(kind: &str, layout: Layout) {
    let exp: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(fixture().join(format!("expected_{kind}.json"))).unwrap(),
    )
    .unwrap();
    let model = YoloSegmenter::load(&fixture().join(exp["model"].as_str().unwrap()), 2).unwrap();
    assert_eq!(model.meta.layout, layout);
    assert_eq!(model.meta.imgsz, [192, 256]);
    assert_eq!(model.meta.stride, 32);
    assert_eq!(model.meta.names.len(), 2);
    assert_eq!(model.meta.names[&1], exp["names"]["1"].as_str().unwrap());
    let img = image::open(fixture().join("image.png")).unwrap().to_rgb8();
    let mut m = model;
    m.conf = exp["conf"].as_f64().unwrap() as f32;
    m.iou = exp["iou"].as_f64().unwrap() as f32;
    let got = m.detect(&img).unwrap();
    let want = exp["detections"].as_array().unwrap();
    assert!(want.len() >= 3, "the fixture has detections to compare");
    assert_eq!(got.len(), want.len(), "{kind}: detections");
    let (mut ds, mut db, mut dm) = (0f32, 0f32, 0usize);
    for (g, w) in got.iter().zip(want) {
        assert_eq!(
            u64::from(g.class),
            w["class"].as_u64().unwrap(),
            "{kind}: class"
        );
        let ws = w["score"].as_f64().unwrap() as f32;
        assert!(
            (g.score - ws).abs() <= 5e-3,
            "{kind}: score {} vs {ws}",
            g.score
        );
        ds = ds.max((g.score - ws).abs());
        for (a, b) in g.box_xyxy.iter().zip(w["box_xyxy"].as_array().unwrap()) {
            let b = b.as_f64().unwrap() as f32;
            assert!(
                (a - b).abs() <= 0.25,
                "{kind}: box {:?} vs {}",
                g.box_xyxy,
                w["box_xyxy"]
            );
            db = db.max((a - b).abs());
        }
        let wm = rle_decode(&w["mask"]);
        assert_eq!(g.mask.len(), wm.len());
        let differ = g.mask.iter().zip(&wm).filter(|(a, b)| a != b).count();
        let area = wm.iter().filter(|x| **x).count();
        assert!(area > 100, "a real mask");
        dm = dm.max(differ);
        assert!(
            differ as f64 <= 0.005 * area as f64,
            "{kind}: {differ} of {area} mask pixels differ"
        );
    }
    eprintln!(
        "{kind}: {} detections; largest differences: score {ds:.2e}, box {db:.3} px, {dm} mask pixels",
        got.len()
    );
}

#[test]
fn the_raw_export_decodes_as_ultralytics_predicts() {
    parity("raw", Layout::Raw);
}

#[test]
fn the_nms_export_decodes_as_ultralytics_predicts() {
    parity("nms", Layout::Nms);
}

/// A file that is not a segmentation export is refused, naming the file.
#[test]
fn a_model_that_is_not_a_yolo_export_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("junk.onnx");
    std::fs::write(&p, b"not onnx").unwrap();
    let e = YoloSegmenter::load(&p, 1).err().unwrap().to_string();
    assert!(e.contains("junk.onnx"), "{e}");
    let e = YoloSegmenter::load(&dir.path().join("none.onnx"), 1)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("none.onnx"), "{e}");
}
