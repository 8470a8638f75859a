//! `stackpick seg-dataset --out DIR --count N --seed S`: frames of walls seen the way a real
//! aisle shows them (`capture::aisle`), with their front-face labels, for training and testing
//! a segmenter. Reproducible from its seed: the same command writes the same bytes.
//!
//! Layout: `images/NNNNNN.png` (the frame, after any JPEG round trip the look drew),
//! `masks/NNNNNN.png` (16-bit: box id + 1 of the front face each pixel shows, 0 elsewhere —
//! front faces only, as the paper labelled), `frames.jsonl` (per frame: the scene, camera, look
//! and every visible front face: shelf rectangle, pixel box, pixel count), `summary.json`.

use std::path::PathBuf;

use anyhow::{Context, Result};
use image::{ImageBuffer, Luma};
use rayon::prelude::*;
use serde_json::json;
use stackpick_capture::aisle::{AisleFrame, aisle_frame};

use super::print_json;
use crate::output::{StagedDir, progress};

/// The format string of a segmentation dataset's `summary.json`.
pub const SEG_DATASET_FORMAT_V1: &str = "stackpick.seg-dataset/1";

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Folder to write (refused if it exists, unless --force).
    #[arg(long)]
    pub out: PathBuf,
    /// Frames.
    #[arg(long, default_value_t = 100)]
    pub count: u64,
    /// Seed of the walls, cameras and looks.
    #[arg(long)]
    pub seed: u64,
    #[arg(long, default_value_t = 1280)]
    pub width: u32,
    #[arg(long, default_value_t = 720)]
    pub height: u32,
    /// Replace --out if it exists.
    #[arg(long)]
    pub force: bool,
    /// Print the summary as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

/// One frame: the image, the mask and its line of `frames.jsonl`.
pub fn frame(
    seed: u64,
    k: u64,
    width: u32,
    height: u32,
) -> Result<(image::RgbImage, Vec<u16>, serde_json::Value)> {
    let AisleFrame {
        scene,
        camera: cam,
        look,
        image: img,
        ids,
    } = aisle_frame(seed, k, width, height).with_context(|| format!("frame {k} of seed {seed}"))?;
    // Every visible front face: its pixel box and count, from the mask.
    let seen = stackpick_segment::pixel_boxes(&ids, width);
    let faces: Vec<serde_json::Value> = seen
        .iter()
        .filter_map(|(&id, &[u0, v0, u1, v1, n])| {
            let b = scene.boxes.iter().find(|b| b.id + 1 == u32::from(id))?;
            Some(json!({"id": b.id, "x": b.x, "y": b.y, "w": b.w, "h": b.h,
                        "px": [u0, v0, u1, v1], "area_px": n}))
        })
        .collect();
    let line = json!({
        "frame": format!("{k:06}.png"), "scene": scene.id, "boxes": scene.boxes.len(),
        "shelf": scene.shelf,
        "camera": {"width": cam.width, "height": cam.height, "f_px": cam.f_px,
                   "pos": cam.pos, "yaw": cam.yaw, "pitch": cam.pitch},
        "look": look, "faces": faces,
    });
    Ok((img, ids, line))
}

pub fn run(a: Args) -> Result<()> {
    anyhow::ensure!(a.count > 0, "--count must be at least 1");
    anyhow::ensure!(
        (64..=4096).contains(&a.width) && (64..=4096).contains(&a.height),
        "--width and --height must be within [64, 4096] px, got {}×{}",
        a.width,
        a.height
    );
    let staged = StagedDir::new(&a.out, a.force)?;
    let dir = staged.path().to_path_buf();
    for sub in ["images", "masks"] {
        std::fs::create_dir_all(dir.join(sub))
            .with_context(|| format!("creating {}", dir.join(sub).display()))?;
    }
    let pb = progress(a.count, "frames");
    let lines: Vec<(String, usize)> = (0..a.count)
        .into_par_iter()
        .map(|k| -> Result<(String, usize)> {
            let (img, ids, line) = frame(a.seed, k, a.width, a.height)?;
            let name = format!("{k:06}.png");
            let p = dir.join("images").join(&name);
            img.save(&p)
                .with_context(|| format!("writing {}", p.display()))?;
            let mask: ImageBuffer<Luma<u16>, Vec<u16>> =
                ImageBuffer::from_raw(a.width, a.height, ids).context("mask size")?;
            let p = dir.join("masks").join(&name);
            mask.save(&p)
                .with_context(|| format!("writing {}", p.display()))?;
            pb.inc(1);
            let faces = line["faces"].as_array().map_or(0, Vec::len);
            Ok((line.to_string(), faces))
        })
        .collect::<Result<_>>()?;
    pb.finish_and_clear();
    let faces: usize = lines.iter().map(|l| l.1).sum();
    let text: Vec<&str> = lines.iter().map(|l| l.0.as_str()).collect();
    std::fs::write(dir.join("frames.jsonl"), text.join("\n") + "\n")
        .context("writing frames.jsonl")?;
    let summary = json!({
        "format": SEG_DATASET_FORMAT_V1, "seed": a.seed, "frames": a.count, "faces": faces,
        "width": a.width, "height": a.height,
        "command": format!("stackpick seg-dataset --out DIR --count {} --seed {} --width {} --height {}",
                           a.count, a.seed, a.width, a.height),
        "walls": "even frames: Table-1 generator (cases 1-4), odd: skyline generator, index k/2",
    });
    std::fs::write(
        dir.join("summary.json"),
        serde_json::to_string_pretty(&summary)? + "\n",
    )
    .context("writing summary.json")?;
    staged.commit()?;
    if a.json {
        print_json(&summary);
    } else {
        eprintln!(
            "{} frames ({faces} front faces) to {}",
            a.count,
            a.out.display()
        );
    }
    Ok(())
}
