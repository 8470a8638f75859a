//! `stackpick state REC.mcap [--at SEQ]`: the rack and the orders as folded from a recording
//! alone, at its end or just after event `SEQ`.

use std::path::PathBuf;

use anyhow::{Result, bail};
use serde_json::json;

use super::print_json;
use crate::flow::state::RunState;
use crate::live::record::read;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The recording.
    pub recording: PathBuf,
    /// Fold the events up to and including this sequence number (default: all).
    #[arg(long)]
    pub at: Option<u64>,
    /// Print the state as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    /// Print the recorded events themselves (up to `--at`), one JSON line each, instead of
    /// the state.
    #[arg(long, conflicts_with = "json")]
    pub events: bool,
}

pub fn run(a: Args) -> Result<()> {
    let rec = read(&a.recording)?;
    if let Some(at) = a.at
        && !rec.events.iter().any(|e| e.meta.seq == at)
    {
        bail!(
            "{}: --at {at}: no event has that sequence number (the events run from {} to {})",
            a.recording.display(),
            rec.events.iter().map(|e| e.meta.seq).min().unwrap_or(0),
            rec.events.iter().map(|e| e.meta.seq).max().unwrap_or(0)
        );
    }
    if a.events {
        for e in rec
            .events
            .iter()
            .filter(|e| a.at.is_none_or(|at| e.meta.seq <= at))
        {
            println!("{}", serde_json::to_string(e)?);
        }
        return Ok(());
    }
    let s = match a.at {
        Some(at) => RunState::fold_until(&rec.events, at),
        None => RunState::fold(&rec.events),
    };
    let boxes: Vec<_> = s
        .boxes
        .values()
        .map(|b| json!({"id": b.id, "x": b.x, "y": b.y, "w": b.w, "h": b.h, "angle_deg": b.angle_deg}))
        .collect();
    let orders: Vec<_> = s
        .orders()
        .iter()
        .map(|o| {
            json!({"id": o.order, "status": o.status(), "attempt": o.attempt,
                        "picked": o.picked, "set_aside": o.set_aside})
        })
        .collect();
    let out = json!({
        "recording": a.recording.display().to_string(),
        "seq": s.seq,
        "poses_from": if s.rack_known { "rack" } else { "camera" },
        "boxes": boxes, "picked": s.picked, "buffer": s.buffer, "orders": orders,
        "twin": {"checks": s.twin_checks, "alarms": s.twin_alarms, "wall": s.twin_wall},
        "truncated": rec.truncated,
    });
    if a.json {
        print_json(&out);
        return Ok(());
    }
    println!(
        "{} at event {}: {} boxes on the shelf (poses from the {}), picked {:?}, set aside {:?}",
        a.recording.display(),
        s.seq,
        s.boxes.len(),
        if s.rack_known { "rack" } else { "camera" },
        s.picked,
        s.buffer
    );
    for b in s.boxes.values() {
        println!(
            "  box {:>3}: x {:.3} y {:.3} ({:.3} × {:.3} m), {:+.1}°",
            b.id, b.x, b.y, b.w, b.h, b.angle_deg
        );
    }
    for o in s.orders() {
        println!(
            "  order {}: {} (attempt {})",
            o.order,
            o.status(),
            o.attempt
        );
    }
    Ok(())
}
