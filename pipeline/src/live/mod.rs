//! Around the dataflow core ([`crate::flow`]): the run's config, the MCAP recording, replay
//! and the rerun viewer, and where a run's frames come from.

pub mod config;
pub mod record;
pub mod replay;
pub mod viewer;

use anyhow::{Context, Result};
use stackpick_capture::{Camera, Frame, read_dir_frames};
use stackpick_schemas::Shelf;
use stackpick_schemas::events::{Body, FrameSource};

pub use config::RunConfig;

/// Frames of a `dir` or `recording` source.
pub struct LoadedFrames {
    pub source: FrameSource,
    pub frames: Vec<Frame>,
}

/// The frames of the config's source, or None for the simulated rack (`sim`).
pub fn load_frames(c: &RunConfig) -> Result<Option<LoadedFrames>> {
    match c.rack.source.as_str() {
        "recording" => {
            let path = c.rack.path.as_ref().context("[rack] path")?;
            let rec = record::read(path)?;
            Ok(Some(LoadedFrames {
                source: FrameSource::Recording,
                frames: replay::frames_of(&rec)?,
            }))
        }
        "dir" => {
            let scene = c.scene()?;
            // The calibrated camera of `[camera]`, or one facing the shelf as the simulated
            // rack's nominal camera does.
            let cam = c.camera.calibrated().unwrap_or_else(|| {
                Camera::facing(
                    scene.shelf.width,
                    scene.shelf.height,
                    c.camera.width,
                    c.camera.height,
                )
            });
            let dir = c.rack.path.as_ref().context("[rack] path")?;
            Ok(Some(LoadedFrames {
                source: FrameSource::Dir,
                frames: read_dir_frames(dir, cam)?,
            }))
        }
        _ => Ok(None),
    }
}

/// The shelf and friction the decision stages assume: the simulated or configured wall's, or
/// the recording's settings.
pub fn decision_context(c: &RunConfig) -> Result<(Shelf, f64)> {
    if c.rack.source == "recording" {
        let path = c.rack.path.as_ref().context("[rack] path")?;
        return recorded_context(&record::read(path)?);
    }
    let scene = c.scene()?;
    Ok((scene.shelf, scene.friction))
}

/// The shelf and friction a recording's decisions were made with.
fn recorded_context(rec: &record::Recording) -> Result<(Shelf, f64)> {
    let Body::RunStarted {
        shelf, friction, ..
    } = replay::settings(rec)?
    else {
        unreachable!("settings returns run_started")
    };
    Ok((*shelf, *friction))
}
