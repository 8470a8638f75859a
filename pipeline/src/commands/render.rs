use std::path::PathBuf;

use anyhow::{Context, Result};
use rayon::prelude::*;
use serde_json::json;
use stackpick_complement::{Face, render_complement};
use stackpick_twin::complement_faces;

use super::{load_scenes, print_json};
use crate::output::{StagedDir, fnv1a, progress, safe_name};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scene file (JSON Lines).
    #[arg(long)]
    pub scenes: PathBuf,
    /// Folder for the PNGs, one per scene, named after the scene id.
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub scale: super::ScaleArg,
    /// Replace --out if it exists.
    #[arg(long)]
    pub force: bool,
    /// Print a machine-readable summary on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: Args) -> Result<()> {
    let cfg = a.scale.render_config()?;
    let scenes = load_scenes(&a.scenes)?;
    let staged = StagedDir::new(&a.out, a.force)?;
    let dir = staged.path().to_path_buf();
    let pb = progress(scenes.len() as u64, "render");
    scenes.par_iter().try_for_each(|s| -> Result<()> {
        let faces: Vec<Face> = complement_faces(s, &s.targets)
            .into_iter()
            .map(Face::from)
            .collect();
        let img = render_complement(&faces, &cfg, fnv1a(&s.id));
        let path = dir.join(format!("{}.png", safe_name(&s.id)));
        img.save(&path)
            .with_context(|| format!("writing {}", path.display()))?;
        pb.inc(1);
        Ok(())
    })?;
    pb.finish_and_clear();
    staged.commit()?;
    let summary = json!({
        "count": scenes.len(), "px_per_m": cfg.px_per_m,
        "image_width": cfg.width_px(), "image_height": cfg.height_px(),
        "out": a.out.display().to_string(),
    });
    if a.json {
        print_json(&summary);
    } else {
        eprintln!(
            "rendered {} complement images ({}×{} px) to {}",
            scenes.len(),
            cfg.width_px(),
            cfg.height_px(),
            a.out.display()
        );
    }
    Ok(())
}
