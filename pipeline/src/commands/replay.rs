//! `stackpick replay REC.mcap --check`: recorded frames and orders through the current stages,
//! every decision compared with the recording.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Result, bail};
use serde_json::json;

use super::print_json;
use crate::live::record::read;
use crate::live::replay::{decision_settings, replay};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The recording.
    pub recording: PathBuf,
    /// Compare every decision with the recording; exit 1 on any difference.
    #[arg(long)]
    pub check: bool,
    /// Replay with this planner instead of the recorded one (what would it have done?).
    #[arg(long)]
    pub planner: Option<String>,
    /// Replay with this assessor instead of the recorded one.
    #[arg(long)]
    pub assessor: Option<String>,
    /// Print the result as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: Args) -> Result<()> {
    let t = Instant::now();
    let rec = read(&a.recording)?;
    let settings = decision_settings(&rec, a.planner.as_deref(), a.assessor.as_deref())?;
    let report = replay(&rec, &settings)?;
    let wall = t.elapsed().as_secs_f64();
    let recorded_s = rec.events.last().map(|e| e.meta.stamp_ns).unwrap_or(0) as f64 / 1e9;
    let out = json!({
        "recording": a.recording.display().to_string(),
        "orders": report.orders,
        "decisions": report.decisions,
        "diffs": report.diffs.iter().map(|d| json!({"order": d.order, "stage": d.stage,
            "fields": d.fields, "recorded": d.recorded, "now": d.now})).collect::<Vec<_>>(),
        "truncated": rec.truncated,
        "incomplete_orders": report.incomplete_orders,
        "replay_s": wall,
        "recorded_s": recorded_s,
        "speed_vs_real_time": if wall > 0.0 { recorded_s / wall } else { f64::NAN },
    });
    if a.json {
        print_json(&out);
    } else {
        println!(
            "{}: {} orders, {} decisions replayed in {:.2} s (recorded over {:.2} s){}",
            a.recording.display(),
            report.orders,
            report.decisions,
            wall,
            recorded_s,
            if rec.truncated {
                " — the file was cut off; replayed up to its last complete chunk"
            } else {
                ""
            }
        );
        for d in &report.diffs {
            println!(
                "order {} · stage {} differs (recorded → now):",
                d.order, d.stage
            );
            for f in d.fields.iter().take(12) {
                println!("  {f}");
            }
            if d.fields.len() > 12 {
                println!("  … {} more", d.fields.len() - 12);
            }
        }
    }
    if a.check && !report.diffs.is_empty() {
        bail!(
            "{} decision(s) differ from the recording",
            report.diffs.len()
        );
    }
    Ok(())
}
