//! `stackpick segment --frames DIR --camera CAMERA.toml [--segmenter NAME] --out faces.jsonl`:
//! every PNG / JPEG in DIR (sorted by name) through a segmenter, one JSON line a frame with the
//! front faces on the shelf plane (metres, lower-left corner, as the scene format).
//!
//! CAMERA.toml holds `[camera]` (width, height, f_px, pos, yaw, pitch: the calibrated camera)
//! and `[shelf]` (width, height, depth, side_walls). A frame of another size than the camera's,
//! an unreadable image, or a folder with no frames is an error naming the file; the output is
//! written to a temporary file and renamed when every frame is done, so nothing half-written
//! is left.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::Deserialize;
use serde_json::json;
use stackpick_capture::{Camera, Frame};
use stackpick_schemas::Shelf;

use crate::live::config::CameraSection;
use crate::output::progress;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Folder of PNG / JPEG frames.
    #[arg(long)]
    pub frames: PathBuf,
    /// The camera and the shelf (`[camera]`, `[shelf]`).
    #[arg(long)]
    pub camera: PathBuf,
    /// `model-4` (the learned segmenter, cells of 4 frame pixels: the default), `model` (the
    /// first one, cells of 8), `model-fine` (`model` with its full-resolution pass for small
    /// faces), `yolo` (with --segmenter-model) or `sim-truth` (needs instance ids: not for
    /// folders).
    #[arg(long, default_value = "model-4")]
    pub segmenter: String,
    /// The learned segmenter's ONNX file (its card beside it).
    #[arg(long)]
    pub segmenter_model: Option<PathBuf>,
    /// The JSON-lines output.
    #[arg(long)]
    pub out: PathBuf,
    /// Print a summary as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

/// CAMERA.toml.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraFile {
    pub camera: CameraSection,
    pub shelf: Shelf,
}

/// Reads and checks CAMERA.toml: the camera must be calibrated (f_px and pos).
pub fn read_camera_file(path: &Path) -> Result<(Camera, Shelf)> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let f: CameraFile =
        toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    f.camera
        .check("dir")
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let Some(cam) = f.camera.calibrated() else {
        bail!(
            "{}: [camera] f_px, pos: a calibrated camera is needed to put faces on the shelf",
            path.display()
        );
    };
    let s = f.shelf;
    if ![s.width, s.height, s.depth]
        .iter()
        .all(|v| v.is_finite() && *v > 0.0)
    {
        bail!(
            "{}: [shelf] width, height, depth must be positive metres, got {} × {} × {}",
            path.display(),
            s.width,
            s.height,
            s.depth
        );
    }
    Ok((cam, s))
}

/// The frames of `dir`: its .png / .jpg / .jpeg files, sorted by name.
pub fn frame_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut out: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading the folder {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_file()
                && p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                    matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg")
                })
        })
        .collect();
    out.sort();
    if out.is_empty() {
        bail!("{}: no .png or .jpg frames in the folder", dir.display());
    }
    Ok(out)
}

pub fn run(a: Args) -> Result<()> {
    let (cam, _shelf) = read_camera_file(&a.camera)?;
    let files = frame_files(&a.frames)?;
    let segmenter = crate::flow::build::segmenter(&a.segmenter, a.segmenter_model.as_deref())?;
    if segmenter.is_oracle() {
        bail!(
            "--segmenter {}: the oracle reads the simulator's instance ids, which frames from a \
             folder do not have; use `model`",
            a.segmenter
        );
    }
    let tmp = a.out.with_extension("jsonl.partial");
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let mut w = std::io::BufWriter::new(
        std::fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?,
    );
    let pb = progress(files.len() as u64, "frames");
    let mut faces_total = 0usize;
    for (k, path) in files.iter().enumerate() {
        let result = (|| -> Result<usize> {
            let image = image::open(path)
                .with_context(|| format!("{}: not a readable image", path.display()))?
                .to_rgb8();
            if (image.width(), image.height()) != (cam.width, cam.height) {
                bail!(
                    "{}: the frame is {}×{}, the camera's [camera] width × height is {}×{}",
                    path.display(),
                    image.width(),
                    image.height(),
                    cam.width,
                    cam.height
                );
            }
            let frame = Frame {
                seq: k as u64,
                image,
                instance_ids: None,
                depth_mm: None,
                camera: cam,
            };
            let seg = segmenter
                .segment(&frame)
                .with_context(|| format!("{}", path.display()))?;
            let name = path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            let faces: Vec<serde_json::Value> = seg
                .detections
                .iter()
                .map(|d| {
                    json!({"x": d.face.x, "y": d.face.y, "w": d.face.w, "h": d.face.h,
                           "score": d.score})
                })
                .collect();
            serde_json::to_writer(&mut w, &json!({"frame": name, "faces": faces}))?;
            w.write_all(b"\n")?;
            Ok(faces.len())
        })();
        match result {
            Ok(n) => faces_total += n,
            Err(e) => {
                drop(w);
                std::fs::remove_file(&tmp).ok();
                return Err(e);
            }
        }
        pb.inc(1);
    }
    pb.finish_and_clear();
    w.flush()?;
    drop(w);
    std::fs::rename(&tmp, &a.out)
        .with_context(|| format!("renaming {} to {}", tmp.display(), a.out.display()))?;
    let summary = json!({"frames": files.len(), "faces": faces_total, "out": a.out.display().to_string(),
                         "segmenter": segmenter.name()});
    if a.json {
        super::print_json(&summary);
    } else {
        println!(
            "{} frames, {faces_total} faces → {}",
            files.len(),
            a.out.display()
        );
    }
    Ok(())
}
