//! `stackpick seg-eval --count N --seed S [--segmenter NAME] --json`: a segmenter on freshly
//! drawn aisle frames (`seg-dataset`'s, of a seed of your choice: use one no model was trained
//! on), scored against the true front faces on the shelf plane.

use std::time::Instant;

use anyhow::{Context, Result};
use serde_json::json;
use stackpick_capture::Frame;
use stackpick_schemas::FaceRect;
use stackpick_segment::score::score_frame;
use stackpick_twin::complement_faces;

use super::print_json;
use crate::output::progress;
use stackpick_capture::aisle::{AisleFrame, aisle_frame, seamless_boxes};

#[derive(Debug, clap::Args)]
pub struct Args {
    #[arg(long, default_value_t = 100)]
    pub count: u64,
    #[arg(long)]
    pub seed: u64,
    /// The segmenter: `model-4` (the learned one, the default), `model` (the first one, cells
    /// of 8 frame pixels), `model-fine` (`model` with its full-resolution pass for small faces),
    /// `yolo` (with --segmenter-model) or `sim-truth` (the instance-id oracle).
    #[arg(long, default_value = "model-4")]
    pub segmenter: String,
    /// The learned segmenter's ONNX file (its card beside it).
    #[arg(long)]
    pub segmenter_model: Option<std::path::PathBuf>,
    #[arg(long, default_value_t = 1280)]
    pub width: u32,
    #[arg(long, default_value_t = 720)]
    pub height: u32,
    #[arg(long)]
    pub json: bool,
    /// The learned segmenter's seam bias and smallest group (decode settings; default: the
    /// card's). Choose them on development seeds.
    #[arg(long)]
    pub seam_bias: Option<f32>,
    #[arg(long)]
    pub min_cells: Option<usize>,
    /// The learned segmenter's smallest fill of a group's box before it is cut into
    /// rectangles (decode setting; default: the card's).
    #[arg(long)]
    pub min_fill: Option<f64>,
    /// The learned segmenter's parting of groups joined by a narrow bridge: the smallest core
    /// part (decode setting `min_core`; 0: off; default: the card's).
    #[arg(long)]
    pub min_core: Option<usize>,
    /// The learned segmenter leaves out groups inside another's box (decode setting
    /// `drop_nested`; default: the card's).
    #[arg(long)]
    pub drop_nested: Option<bool>,
    /// The learned segmenter's cut along seam lines across a group: `SHARE,P` (decode
    /// setting `seam_lines`), or `off`.
    #[arg(long)]
    pub seam_lines: Option<String>,
    /// The learned segmenter's cut at seams inside faces (decode setting; default: the
    /// card's): `off`, or `MIN_DIFF,MIN_PART_M,MIN_STRAIGHT,MIN_SCORE` (see `segment::seams`).
    #[arg(long)]
    pub seams: Option<String>,
    /// Write these figures into the learned model's card (`metrics`, with the command), for
    /// `--segmenter model` on held-out seeds.
    #[arg(long)]
    pub card: bool,
    /// How the frames look: `aisle` (a real aisle's variety, as the model was trained on) or
    /// `rack` (the simulated rack's plain frames, as `stackpick run` and `demo` draw them).
    #[arg(long, default_value = "aisle")]
    pub look: String,
}

/// Frame `k` of `seed` in `look`: an aisle frame, or the same wall as the simulated rack's
/// camera draws it (its nominal pose with its jitter, the plain renderer).
fn frame_of(look: &str, seed: u64, k: u64, width: u32, height: u32) -> Result<AisleFrame> {
    let f = aisle_frame(seed, k, width, height)
        .map_err(|e| anyhow::anyhow!("frame {k} of seed {seed}: {e}"))?;
    match look {
        "aisle" => Ok(f),
        "rack" => {
            let cfg = stackpick_capture::CameraConfig {
                width,
                height,
                ..Default::default()
            };
            let camera = stackpick_capture::camera_for(&f.scene.shelf, &cfg, seed, k);
            let (image, ids) =
                stackpick_capture::render(&f.scene.shelf, &f.scene.boxes, &camera, seed);
            Ok(AisleFrame {
                camera,
                look: stackpick_capture::aisle::Look::plain(seed),
                image,
                ids,
                scene: f.scene,
            })
        }
        other => anyhow::bail!("--look {other:?}: choose aisle or rack"),
    }
}

/// Lower ends (cm) of the bins of a face's smaller side that recall is also reported in.
const SIZE_BINS_CM: [f64; 4] = [0.0, 10.0, 20.0, 30.0];

fn pct(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

/// The true faces a segmenter is asked for (visible, and wholly inside the frame), and the
/// visible ones the frame's edge cuts.
fn truths(f: &AisleFrame) -> (Vec<FaceRect>, Vec<FaceRect>) {
    let (w, h) = (f64::from(f.camera.width), f64::from(f.camera.height));
    let visible: std::collections::BTreeSet<u16> = f.ids.iter().copied().collect();
    let hidden: Vec<u32> = f
        .scene
        .boxes
        .iter()
        .map(|b| b.id)
        .filter(|id| !u16::try_from(id + 1).is_ok_and(|i| visible.contains(&i)))
        .collect();
    complement_faces(&f.scene, &hidden)
        .into_iter()
        .partition(|b| {
            [
                (b.x, b.y),
                (b.x + b.w, b.y),
                (b.x, b.y + b.h),
                (b.x + b.w, b.y + b.h),
            ]
            .iter()
            .all(|&(x, y)| {
                f.camera
                    .project([x, y, 0.0])
                    .is_some_and(|(u, v)| (0.0..=w).contains(&u) && (0.0..=h).contains(&v))
            })
        })
}

/// Whether a face found lies on a face the frame's edge cuts (its centre inside it): such
/// finds are neither asked for nor held against the segmenter, whichever it is.
fn on_cut(face: &FaceRect, cut: &[FaceRect]) -> bool {
    let (cx, cy) = (face.x + face.w / 2.0, face.y + face.h / 2.0);
    cut.iter()
        .any(|c| (c.x..=c.x + c.w).contains(&cx) && (c.y..=c.y + c.h).contains(&cy))
}

/// The segmenter asked for, with the decode settings given on the command line.
fn segmenter_of(a: &Args) -> Result<stackpick_segment::Segmenter> {
    let mut segmenter = crate::flow::build::segmenter(&a.segmenter, a.segmenter_model.as_deref())?;
    if let stackpick_segment::Segmenter::Model(m) = &mut segmenter
        && (a.seam_bias.is_some()
            || a.min_cells.is_some()
            || a.min_fill.is_some()
            || a.min_core.is_some()
            || a.drop_nested.is_some()
            || a.seam_lines.is_some()
            || a.seams.is_some())
    {
        let m = std::sync::Arc::get_mut(m).context("the segmenter is shared")?;
        m.seam_bias = a.seam_bias.unwrap_or(m.seam_bias);
        m.min_cells = a.min_cells.unwrap_or(m.min_cells);
        m.min_fill = a.min_fill.unwrap_or(m.min_fill);
        m.min_core = a.min_core.unwrap_or(m.min_core);
        m.drop_nested = a.drop_nested.unwrap_or(m.drop_nested);
        if let Some(spec) = &a.seam_lines {
            m.seam_lines = match spec.as_str() {
                "off" => None,
                s => {
                    let v: Vec<&str> = s.split(',').collect();
                    anyhow::ensure!(v.len() == 2, "--seam-lines {s}: SHARE,P or off");
                    let share: f64 = v[0].parse().context("--seam-lines SHARE")?;
                    let p: f32 = v[1].parse().context("--seam-lines P")?;
                    stackpick_segment::maps::check_seam_lines((share, p))
                        .map_err(|e| anyhow::anyhow!("--seam-lines {s}: {e}"))?;
                    Some((share, p))
                }
            };
        }
        if let Some(spec) = &a.seams {
            m.seams = seams_of(spec)?;
        }
    }
    Ok(segmenter)
}

/// `--seams`: `off`, or `MIN_DIFF,MIN_PART_M,MIN_STRAIGHT,MIN_SCORE`.
fn seams_of(spec: &str) -> Result<Option<stackpick_segment::seams::SeamSplit>> {
    if spec == "off" {
        return Ok(None);
    }
    let v: Vec<f64> = spec
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("--seams {spec:?}: expected off or four numbers"))?;
    let [min_diff, min_part_m, min_straight, min_score] = v[..] else {
        anyhow::bail!(
            "--seams {spec:?}: expected off or four numbers, got {}",
            v.len()
        );
    };
    anyhow::ensure!(
        min_diff > 0.0
            && min_part_m > 0.0
            && (0.0..=1.0).contains(&min_straight)
            && (0.0..=1.0).contains(&min_score),
        "--seams {spec:?}: MIN_DIFF and MIN_PART_M must be positive, MIN_STRAIGHT and \
         MIN_SCORE in 0..=1"
    );
    Ok(Some(stackpick_segment::seams::SeamSplit {
        min_diff,
        min_part_m,
        min_straight,
        min_score,
    }))
}

/// Adds each truth to its size bin (by its smaller side): (faces, found).
fn tally_sizes(truths: &[FaceRect], found: &[bool], by_size: &mut [(usize, usize)]) {
    for (b, f) in truths.iter().zip(found) {
        let bin = SIZE_BINS_CM
            .iter()
            .rposition(|&lo| b.w.min(b.h) * 100.0 >= lo)
            .unwrap_or(0);
        by_size[bin].0 += 1;
        by_size[bin].1 += usize::from(*f);
    }
}

pub fn run(a: Args) -> Result<()> {
    anyhow::ensure!(a.count > 0, "--count must be at least 1");
    card_segmenter(a.card, &a.segmenter)?;
    let segmenter = segmenter_of(&a)?;
    if let stackpick_segment::Segmenter::Model(m) = &segmenter {
        let trained = m
            .card
            .extra
            .get("train")
            .and_then(|t| t["config"]["seed"].as_u64());
        anyhow::ensure!(
            trained != Some(a.seed),
            "--seed {}: the model {} was trained on the frames of this seed; evaluate on another",
            a.seed,
            m.path.display()
        );
    }
    let pb = progress(a.count, "frames");
    let (mut s50, mut s90) = (Vec::new(), Vec::new());
    let (mut seam50, mut all50) = (Vec::new(), Vec::new());
    let (mut ms, mut cut) = (Vec::new(), 0usize);
    // (faces, found at IoU 0.5) by the face's smaller side.
    let mut by_size = [(0usize, 0usize); SIZE_BINS_CM.len()];
    for k in 0..a.count {
        let f = frame_of(&a.look, a.seed, k, a.width, a.height)?;
        let (t, c) = truths(&f);
        cut += c.len();
        let frame = Frame {
            seq: k,
            image: f.image.clone(),
            instance_ids: Some(f.ids.clone()),
            depth_mm: None,
            camera: f.camera,
        };
        let started = Instant::now();
        let seg = segmenter.segment(&frame)?;
        ms.push(started.elapsed().as_secs_f64() * 1e3);
        let seen: Vec<FaceRect> = seg
            .detections
            .iter()
            .map(|d| d.face)
            .filter(|x| !on_cut(x, &c))
            .collect();
        // Faces with a touching neighbour of the same look are scored apart (the image may
        // show no seam between them), with the finds that lie on them.
        let seamless = seamless_boxes(&f.look, &f.scene.boxes);
        let (t_seam, t_rest): (Vec<FaceRect>, Vec<FaceRect>) =
            t.iter().partition(|b| seamless.contains(&b.id));
        let (seen_seam, seen_rest): (Vec<FaceRect>, Vec<FaceRect>) =
            seen.iter().partition(|x| on_cut(x, &t_seam));
        let sc = score_frame(&t_rest, &seen_rest, 0.5);
        tally_sizes(&t_rest, &sc.found, &mut by_size);
        s50.push(sc);
        s90.push(score_frame(&t_rest, &seen_rest, 0.9));
        seam50.push(score_frame(&t_seam, &seen_seam, 0.5));
        all50.push(score_frame(&t, &seen, 0.5));
        pb.inc(1);
    }
    pb.finish_and_clear();
    let sum = |v: &[stackpick_segment::score::FrameScore],
               f: fn(&stackpick_segment::score::FrameScore) -> usize|
     -> f64 { v.iter().map(f).sum::<usize>() as f64 };
    let ratio = |n: f64, d: f64| if d > 0.0 { n / d } else { f64::NAN };
    let mut edges: Vec<f64> = s50
        .iter()
        .flat_map(|s| s.edges.iter().map(|e| e * 100.0))
        .collect();
    edges.sort_by(f64::total_cmp);
    ms.sort_by(f64::total_cmp);
    let out = json!({
        "frames": a.count, "seed": a.seed, "segmenter": segmenter.name(),
        "oracle": segmenter.is_oracle(),
        "faces": s50.iter().map(|s| s.truths).sum::<usize>(), "faces_cut_by_the_frame": cut,
        "recall_50": ratio(sum(&s50, |s| s.matched), sum(&s50, |s| s.truths)),
        "precision_50": ratio(sum(&s50, |s| s.matched), sum(&s50, |s| s.seen)),
        "recall_90": ratio(sum(&s90, |s| s.matched), sum(&s90, |s| s.truths)),
        "precision_90": ratio(sum(&s90, |s| s.matched), sum(&s90, |s| s.seen)),
        "edge_cm_p50": pct(&edges, 0.5), "edge_cm_p95": pct(&edges, 0.95),
        "edge_cm_max": edges.last().copied().unwrap_or(f64::NAN),
        "frames_complete": s50.iter().filter(|s| s.complete()).count() as f64 / a.count as f64,
        "ms_p50": pct(&ms, 0.5), "ms_p99": pct(&ms, 0.99),
        "seamless": {"faces": seam50.iter().map(|s| s.truths).sum::<usize>(),
                     "recall_50": ratio(sum(&seam50, |s| s.matched), sum(&seam50, |s| s.truths)),
                     "precision_50": ratio(sum(&seam50, |s| s.matched), sum(&seam50, |s| s.seen))},
        "all_faces": {"recall_50": ratio(sum(&all50, |s| s.matched), sum(&all50, |s| s.truths)),
                      "precision_50": ratio(sum(&all50, |s| s.matched), sum(&all50, |s| s.seen)),
                      "frames_complete": all50.iter().filter(|s| s.complete()).count() as f64 / a.count as f64},
        "recall_50_by_smaller_side_cm": SIZE_BINS_CM.iter().zip(&by_size).map(|(lo, (n, f))| {
            json!({"from_cm": lo, "faces": n, "recall": ratio(*f as f64, *n as f64)})
        }).collect::<Vec<_>>(),
        "misses_50": misses_json(&s50),
        "extras_50": extras_json(&s50),
        "width": a.width, "height": a.height, "look": a.look,
        "decode": match &segmenter {
            stackpick_segment::Segmenter::Model(m) => json!({"seam_bias": m.seam_bias, "min_cells": m.min_cells, "min_fill": m.min_fill, "min_core": m.min_core, "drop_nested": m.drop_nested, "seam_lines": m.seam_lines, "fine": m.fine, "seams": m.seams}),
            _ => json!(null),
        },
    });
    if a.card {
        write_card_metrics(&a, &out)?;
    }
    if a.json {
        print_json(&out);
    } else {
        println!(
            "{} on {} frames (seed {}): recall {:.4} / precision {:.4} at IoU 0.5, {:.4} / {:.4} at 0.9; edge error p50 {:.2} cm, p95 {:.2} cm, max {:.2} cm; every box found in {:.1} % of frames; {:.1} ms a frame (p50)",
            out["segmenter"].as_str().unwrap_or("?"),
            a.count,
            a.seed,
            out["recall_50"].as_f64().unwrap_or(f64::NAN),
            out["precision_50"].as_f64().unwrap_or(f64::NAN),
            out["recall_90"].as_f64().unwrap_or(f64::NAN),
            out["precision_90"].as_f64().unwrap_or(f64::NAN),
            out["edge_cm_p50"].as_f64().unwrap_or(f64::NAN),
            out["edge_cm_p95"].as_f64().unwrap_or(f64::NAN),
            out["edge_cm_max"].as_f64().unwrap_or(f64::NAN),
            100.0 * out["frames_complete"].as_f64().unwrap_or(f64::NAN),
            out["ms_p50"].as_f64().unwrap_or(f64::NAN),
        );
    }
    Ok(())
}

/// The misses by kind, summed over the frames.
fn misses_json(s: &[stackpick_segment::score::FrameScore]) -> serde_json::Value {
    let sum = |f: fn(&stackpick_segment::score::Misses) -> usize| {
        s.iter().map(|s| f(&s.misses)).sum::<usize>()
    };
    json!({"merged": sum(|m| m.merged), "split": sum(|m| m.split),
           "off": sum(|m| m.off), "none": sum(|m| m.none)})
}

/// What the faces matched to nothing lie on, summed over the frames.
fn extras_json(s: &[stackpick_segment::score::FrameScore]) -> serde_json::Value {
    let sum = |f: fn(&stackpick_segment::score::Extras) -> usize| {
        s.iter().map(|s| f(&s.extras)).sum::<usize>()
    };
    json!({"merge": sum(|e| e.merge), "piece": sum(|e| e.piece),
           "off": sum(|e| e.off), "phantom": sum(|e| e.phantom)})
}

/// With `--card`, only the committed learned segmenters have a card to write to.
fn card_segmenter(card: bool, segmenter: &str) -> Result<()> {
    anyhow::ensure!(
        !card || matches!(segmenter, "model" | "model-4"),
        "--card: only the learned segmenters (--segmenter model or model-4) have a card"
    );
    Ok(())
}

/// Puts `out` into the card of the model evaluated, as `metrics` (atomically).
fn write_card_metrics(a: &Args, out: &serde_json::Value) -> Result<()> {
    card_segmenter(true, &a.segmenter)?;
    let model = crate::flow::build::learned_model_path(&a.segmenter, a.segmenter_model.as_deref());
    let card = stackpick_segment::model::card_path(&model);
    let text = std::fs::read_to_string(&card)
        .map_err(|e| anyhow::anyhow!("reading {}: {e}", card.display()))?;
    let mut v: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| anyhow::anyhow!("{}: not a card: {e}", card.display()))?;
    let mut m = out.clone();
    m["command"] = json!(format!(
        "stackpick seg-eval --count {} --seed {} --width {} --height {}{}{} --card",
        a.count,
        a.seed,
        a.width,
        a.height,
        if a.segmenter == "model-4" {
            String::new()
        } else {
            format!(" --segmenter {}", a.segmenter)
        },
        if a.look == "aisle" {
            String::new()
        } else {
            format!(" --look {}", a.look)
        }
    ));
    v["metrics"] = m;
    let tmp = card.with_extension("json.partial");
    std::fs::write(&tmp, serde_json::to_string_pretty(&v)? + "\n")?;
    std::fs::rename(&tmp, &card)?;
    Ok(())
}
