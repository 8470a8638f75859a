//! Development probe behind the labeller's "stop once decided" factors: every label run of
//! `COUNT` walls stepped one step at a time under the whole protocol (settle, remove the
//! targets, 2 s), and how far its boxes went when. Prints one JSON summary:
//! - `stable_peak_m` / `stable_peak_deg`: the largest motion any box of a wall the whole run
//!   calls stable reached at any moment (a decision factor must lie above these);
//! - `decided`, `decided_step_p50` / `_p90`: unstable walls in which a box passed the decision
//!   factors ([`DECIDED_FACTOR_M`] / [`DECIDED_FACTOR_DEG`] × the thresholds) after the removal,
//!   and the step (1-based, 1/60 s) at which it did; `not_decided`: the others;
//! - `latest_first_crossing_s`: the latest moment after the removal at which an unstable wall
//!   first passed the thresholds; `stable_end_peak_m`: the largest motion at the end of a stable
//!   wall's run (its creep).
//!
//! Usage: `cargo run --release -p stackpick-twin --example label_profile -- table|skyline SEED COUNT`

use stackpick_twin::physics::BoxPose;
use stackpick_twin::{
    DECIDED_FACTOR_DEG, DECIDED_FACTOR_M, PhysicsConfig, Twin, generate_scene, generate_skyline,
};

/// Largest displacement and rotation of any box since `reference`.
fn peak(twin: &Twin, reference: &[(u32, BoxPose)]) -> (f64, f64) {
    twin.motions_since(reference)
        .iter()
        .fold((0.0f64, 0.0f64), |(d, r), m| {
            (d.max(m.displacement_m), r.max(m.rotation_deg))
        })
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let usage = "usage: label_profile table|skyline SEED COUNT";
    let (Some(which), Some(seed), Some(count)) = (
        args.get(1).map(String::as_str),
        args.get(2).and_then(|s| s.parse::<u64>().ok()),
        args.get(3).and_then(|s| s.parse::<u64>().ok()),
    ) else {
        eprintln!("{usage}");
        std::process::exit(2);
    };
    if which != "table" && which != "skyline" {
        eprintln!("{usage} (got generator {which:?})");
        std::process::exit(2);
    }
    let cfg = PhysicsConfig::default();
    let steps = |s: f64| (s / cfg.dt).round() as usize;
    let (dm, dr) = (cfg.displacement_threshold_m, cfg.rotation_threshold_deg);
    let (far_m, far_deg) = (DECIDED_FACTOR_M * dm, DECIDED_FACTOR_DEG * dr);
    let (mut fell, mut stable, mut not_decided) = (0usize, 0usize, 0usize);
    let (mut stable_peak, mut stable_end, mut latest_cross) = ((0.0f64, 0.0f64), 0.0f64, 0usize);
    let mut decided_at = Vec::new();
    for i in 0..count {
        let scene = if which == "skyline" {
            generate_skyline(seed, i)
        } else {
            generate_scene(seed, i, &[1, 2, 3, 4], &cfg)
        };
        let mut twin = Twin::new(&scene, &cfg);
        let spawn = twin.poses();
        twin.simulate(cfg.settle_s);
        let (d, r) = peak(&twin, &spawn);
        if d > dm || r > dr {
            fell += 1;
            continue;
        }
        let settled = twin.poses();
        twin.remove(&scene.targets);
        let mut trace = Vec::new();
        for _ in 0..steps(cfg.simulate_s) {
            twin.simulate(cfg.dt);
            trace.push(peak(&twin, &settled));
        }
        let (d_end, r_end) = *trace.last().expect("2 s of steps");
        if d_end <= dm && r_end <= dr {
            stable += 1;
            stable_end = stable_end.max(d_end);
            for (d, r) in &trace {
                stable_peak = (stable_peak.0.max(*d), stable_peak.1.max(*r));
            }
            continue;
        }
        if let Some(k) = trace.iter().position(|(d, r)| *d > dm || *r > dr) {
            latest_cross = latest_cross.max(k + 1);
        }
        match trace.iter().position(|(d, r)| *d > far_m || *r > far_deg) {
            Some(k) => decided_at.push(k + 1),
            None => not_decided += 1,
        }
    }
    decided_at.sort_unstable();
    let pct = |p: f64| decided_at.get(((decided_at.len() as f64 - 1.0) * p).round() as usize);
    println!(
        "{}",
        serde_json::json!({
            "generator": which, "seed": seed, "walls": count, "fell_while_settling": fell,
            "stable": stable, "unstable": decided_at.len() + not_decided,
            "stable_peak_m": stable_peak.0, "stable_peak_deg": stable_peak.1,
            "stable_end_peak_m": stable_end,
            "decision_m": far_m, "decision_deg": far_deg,
            "decided": decided_at.len(), "not_decided": not_decided,
            "decided_step_p50": pct(0.5), "decided_step_p90": pct(0.9),
            "latest_first_crossing_s": latest_cross as f64 * cfg.dt,
        })
    );
}
