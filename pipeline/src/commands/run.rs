//! `stackpick run --config rack.toml`: the pipeline on the simulated rack, every event
//! recorded to MCAP.

use std::path::PathBuf;

use anyhow::Result;
use serde_json::json;
use stackpick_capture::{CameraConfig, SimRack};

use super::print_json;
use crate::live::record::{Recorder, read};
use crate::live::{
    OrderSummary, RunConfig, Source, build_steps, fold, load_frames, run_in_process, run_started,
};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The rack, stages, orders and recording (TOML; see `recordings/*.toml`).
    #[arg(long)]
    pub config: PathBuf,
    /// Write the recording here instead of the config's `[record] path`.
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Run the stages as threads of this process over crossbeam channels instead of one
    /// iceoryx2 process each (the default: supervised, restarted on a crash).
    #[arg(long)]
    pub in_process: bool,
    /// Fault injection for tests (processes only): SIGKILL this stage mid-order …
    #[arg(long, conflicts_with = "in_process")]
    pub kill_stage: Option<String>,
    /// … during this order.
    #[arg(long, requires = "kill_stage")]
    pub kill_at_order: Option<u64>,
    /// Also stream to rerun: a `.rrd` file to open in the viewer, or the address of a running
    /// viewer (`rerun+http://127.0.0.1:9876/proxy`); overrides `[record] rerun`.
    #[arg(long)]
    pub rerun: Option<String>,
    /// Print the orders' outcomes as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Runs a config; returns the outcomes and where the recording went.
pub fn run_config(c: &RunConfig, record: Option<PathBuf>) -> Result<(Vec<OrderSummary>, PathBuf)> {
    let (source, shelf, friction) = match load_frames(c)? {
        Some(f) => (
            Source::Frames {
                name: f.name,
                frames: f.frames,
            },
            f.shelf,
            f.friction,
        ),
        None => {
            let scene = c.scene()?;
            let rack = SimRack::new(
                &scene,
                CameraConfig {
                    width: c.camera.width,
                    height: c.camera.height,
                    jitter_m: c.camera.jitter_m,
                    jitter_rad: c.camera.jitter_rad,
                },
                c.rack.camera_seed,
            );
            (
                Source::Sim(Box::new(rack), c.robot.motion()),
                scene.shelf,
                scene.friction,
            )
        }
    };
    let steps = build_steps(
        &c.stages.segmenter,
        &c.stages.assessor,
        &c.stages.members,
        &c.stages.planner,
        c.stages.noise_m,
        shelf,
        friction,
    )?;
    let path = record.unwrap_or_else(|| c.record.path.clone());
    let recorder = Recorder::for_run(&path, c.record.rerun.as_deref())?;
    let started = run_started(c, shelf, friction);
    let live = run_in_process(source, steps, started, c.orders.clone(), recorder)?;
    // What is printed comes from the recording alone: the state of an order is a fold over
    // its events.
    let out = fold(&read(&path)?.events);
    anyhow::ensure!(
        out.len() == live.len(),
        "the recording holds {} orders, the run made {}",
        out.len(),
        live.len()
    );
    Ok((out, path))
}

/// Prints one line per order.
pub fn print_summary(out: &[OrderSummary]) {
    for s in out {
        match &s.failed {
            Some(f) => println!("order {}: FAILED at {f}", s.order),
            None if !s.finished => println!("order {}: INCOMPLETE (stopped mid-order)", s.order),
            None => println!(
                "order {}: targets {:?}; complement {} (p {:.2}); {}; set aside {:?}, picked {:?}{}",
                s.order,
                s.targets,
                match s.stable {
                    Some(true) => "stable",
                    Some(false) => "unstable",
                    None => "?",
                },
                s.p_stable.unwrap_or(f64::NAN),
                if s.refused {
                    "REFUSED (needs a person)"
                } else {
                    "plan executed"
                },
                s.set_aside,
                s.picked,
                if s.collapsed { " — COLLAPSE" } else { "" }
            ),
        }
    }
}

pub fn run(a: Args) -> Result<()> {
    let mut c = RunConfig::read(&a.config)?;
    if a.rerun.is_some() {
        c.record.rerun = a.rerun.clone();
    }
    let mut restarts = 0;
    let processes = !a.in_process;
    let (out, path) = if processes {
        let path = a.record.clone().unwrap_or_else(|| c.record.path.clone());
        let chaos = a.kill_stage.clone().map(|stage| crate::ipc::Chaos {
            stage,
            order: a.kill_at_order.unwrap_or(1),
        });
        let r = crate::ipc::run_processes(&a.config, &c, &path, chaos)?;
        restarts = r.restarts;
        if r.interrupted {
            eprintln!(
                "stopped by a signal; every stage shut down, the recording is complete up to here"
            );
        }
        (fold(&read(&r.recording)?.events), r.recording)
    } else {
        run_config(&c, a.record)?
    };
    if a.json {
        print_json(
            &json!({"orders": out, "recording": path.display().to_string(),
                           "transport": if processes { "iceoryx2" } else { "crossbeam" },
                           "restarts": restarts}),
        );
    } else {
        print_summary(&out);
        println!("recording: {}", path.display());
    }
    Ok(())
}
