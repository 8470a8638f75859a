//! `stackpick run --config rack.toml`: the pipeline on the simulated rack, every event
//! recorded to MCAP.

use std::path::PathBuf;

use anyhow::Result;
use serde_json::json;

use super::print_json;
use crate::flow::build::stage_id;
use crate::flow::nodes::{run_in_process, run_processes};
use crate::flow::state::{OrderSummary, RunState};
use crate::flow::supervisor::RunOutcome;
use crate::live::RunConfig;
use crate::live::record::read;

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
    /// Fault injection for tests: this stage crashes (a process aborts, a thread ends) when
    /// its input for an order arrives …
    #[arg(long)]
    pub kill_stage: Option<String>,
    /// … for this order (its first attempt).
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

/// Runs a config over stage processes (or threads, `in_process`); returns the outcome and the
/// orders as folded from the recording alone.
pub fn run_config(
    config_path: &std::path::Path,
    c: &RunConfig,
    record: Option<PathBuf>,
    in_process: bool,
    crash: Option<(stackpick_schemas::events::StageId, u64)>,
) -> Result<(RunOutcome, Vec<OrderSummary>)> {
    let path = record.unwrap_or_else(|| c.record.path.clone());
    let r = if in_process {
        run_in_process(c, &path, crash)?
    } else {
        run_processes(config_path, c, &path, crash)?
    };
    // What is printed comes from the recording alone: the state of an order is a fold over
    // its events.
    let out = RunState::fold(&read(&r.recording)?.events).orders();
    Ok((r, out))
}

/// What the rack's boxes did in an order, and whether the twin saw it: empty when nothing moved.
fn harm(s: &OrderSummary) -> String {
    if !s.collapsed {
        return String::new();
    }
    let twin = match s.twin_alarms {
        0 => "the twin did not alarm".to_string(),
        n => format!("the twin alarmed {n} time(s)"),
    };
    format!(
        " — BOXES MOVED on the rack (> 1 cm or > 2°, or off the shelf): {:?}; {twin}",
        s.moved
    )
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
                harm(s)
            ),
        }
    }
}

pub fn run(a: Args) -> Result<()> {
    let mut c = RunConfig::read(&a.config)?;
    if a.rerun.is_some() {
        c.record.rerun = a.rerun.clone();
    }
    let crash = match &a.kill_stage {
        Some(name) => Some((stage_id(name)?, a.kill_at_order.unwrap_or(1))),
        None => None,
    };
    let (r, out) = run_config(&a.config, &c, a.record.clone(), a.in_process, crash)?;
    if r.interrupted {
        eprintln!(
            "stopped by a signal; every stage shut down, the recording is complete up to here"
        );
    }
    if a.json {
        print_json(
            &json!({"orders": out, "recording": r.recording.display().to_string(),
                           "transport": r.transport, "restarts": r.restarts,
                           "rack": r.rack, "pulled": r.pulled}),
        );
    } else {
        print_summary(&out);
        println!("recording: {}", r.recording.display());
    }
    Ok(())
}
