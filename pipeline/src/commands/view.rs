//! `stackpick view REC.mcap`: a recording as a rerun stream (an `.rrd` file for the viewer, or
//! a running viewer), drawn from its events exactly as `run --rerun` draws a live run.

use std::path::PathBuf;

use anyhow::{Result, bail};
use serde_json::json;
use stackpick_schemas::events::Body;

use super::print_json;
use crate::live::record::{Topic, read};
use crate::live::viewer::Viewer;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The recording.
    pub recording: PathBuf,
    /// Where to: a `.rrd` file (default: the recording's name with `.rrd`) or the address of a
    /// running viewer (`rerun+http://127.0.0.1:9876/proxy`).
    #[arg(long)]
    pub rerun: Option<String>,
    /// Print what was written as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: Args) -> Result<()> {
    let rec = read(&a.recording)?;
    if rec.events.is_empty() {
        bail!("{}: the recording holds no events", a.recording.display());
    }
    let target = a.rerun.clone().unwrap_or_else(|| {
        a.recording
            .with_extension("rrd")
            .to_string_lossy()
            .into_owned()
    });
    let name = a
        .recording
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "recording".into());
    let mut v = Viewer::open(&target, &name)?;
    let (mut frames, mut complements, mut depths) = (0usize, 0usize, 0usize);
    for e in &rec.events {
        match &e.body {
            Body::FrameCaptured { frame, .. } => {
                if let Some(img) = rec.frames.get(frame) {
                    v.image(Topic::Frame, *frame, e.meta.stamp_ns, img)?;
                    frames += 1;
                    if let Some(mm) = rec.depth.get(frame) {
                        v.depth(*frame, e.meta.stamp_ns, img.width(), img.height(), mm)?;
                        depths += 1;
                    }
                }
            }
            Body::ComplementMade { frame, .. } => {
                if let Some(img) = rec.complements.get(frame) {
                    v.image(Topic::Complement, *frame, e.meta.stamp_ns, img)?;
                    complements += 1;
                }
            }
            _ => {}
        }
        v.event(e)?;
    }
    let logged = v.logged();
    v.finish()?;
    if a.json {
        print_json(
            &json!({"recording": a.recording.display().to_string(), "rerun": target,
            "events": rec.events.len(), "frames": frames, "complements": complements,
            "depth_images": depths,
            "logged": logged, "truncated": rec.truncated}),
        );
    } else {
        println!(
            "{}: {} events, {frames} frames, {complements} complement images → {target}{}",
            a.recording.display(),
            rec.events.len(),
            if rec.truncated {
                " (the recording was cut off; what it holds is shown)"
            } else {
                ""
            }
        );
    }
    Ok(())
}
