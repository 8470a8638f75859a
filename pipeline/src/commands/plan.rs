//! `stackpick plan`: plan the targets of every scene of a scene file, and optionally execute
//! each plan in the scene's own physics world.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use serde_json::json;
use stackpick_twin::{PhysicsConfig, execute_removals};

use super::eval::AssessorOpts;
use super::load_scenes;
use super::plan_bench::{MinArgs, removal_order, wall_for};
use crate::output::{progress, write_lines_atomic};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// graph-g, paper or min.
    #[arg(long, default_value = "min")]
    pub planner: String,
    /// Assessor of the `paper` and `min` planners.
    #[arg(long, default_value = "ensemble")]
    pub assessor: String,
    /// Scene file (JSON Lines); each scene's `targets` are the order.
    #[arg(long)]
    pub scenes: PathBuf,
    /// Perturb each face edge by up to ± this (m) first, as segmentation error would.
    #[arg(long, default_value_t = 0.0)]
    pub noise: f64,
    /// Also execute every plan in the physics world of the scene's true geometry.
    #[arg(long)]
    pub execute: bool,
    #[command(flatten)]
    pub opts: AssessorOpts,
    #[command(flatten)]
    pub min: MinArgs,
    /// Output file (JSON Lines); stdout if absent.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Also write, as a scene file, every wall as the planner's twin rebuilt it from the faces
    /// it was given (the same id and targets; one assumed depth, supports snapped, neighbours
    /// seen within the noise pushed together): what it believed, for execution elsewhere
    /// (e.g. `scripts/mujoco_execute.py`).
    #[arg(long)]
    pub seen_out: Option<PathBuf>,
    /// With `--seen-out`, also write after each wall the first N walls the same faces could
    /// have been seen from, as the min planner's rehearsals draw and rebuild them
    /// (`--variant-draw`; ids `<id>~v<k>`, k from 0): the walls its fallback is judged on.
    #[arg(long, default_value_t = 0, requires = "seen_out")]
    pub seen_variants: usize,
    /// Also write the faces every wall was seen as, before the twin rebuilt them (one line a
    /// scene: `{"id","noise_m","faces":[{"id","x","y","w","h"}]}`): the sight itself.
    #[arg(long)]
    pub sight_out: Option<PathBuf>,
}

pub fn run(a: Args) -> Result<()> {
    anyhow::ensure!(
        a.noise.is_finite() && (0.0..=0.1).contains(&a.noise),
        "--noise must be within [0, 0.1] m, got {}",
        a.noise
    );
    let scenes = load_scenes(&a.scenes)?;
    let assessor = Arc::from(a.opts.build(&a.assessor)?);
    let min_cfg = a.min.config(0.0)?;
    let Some(planner) = stackpick_plan::planner(&a.planner, assessor, min_cfg) else {
        bail!(
            "unknown planner {:?}; choose one of {:?}",
            a.planner,
            stackpick_plan::PLANNERS
        );
    };
    let cfg = PhysicsConfig::execution();
    let mut lines = Vec::with_capacity(scenes.len());
    let mut seen = Vec::new();
    let mut sights = Vec::new();
    let pb = progress(scenes.len() as u64, "plan");
    for (i, s) in scenes.iter().enumerate() {
        pb.inc(1);
        let wall = wall_for(s, 0, i as u64, a.noise);
        if a.seen_out.is_some() {
            // A rebuilt wall under the scene's id (or a variant's) with its targets and case.
            let named = |id: String, rebuilt: stackpick_schemas::Scene| stackpick_schemas::Scene {
                id,
                targets: s.targets.clone(),
                case: s.case,
                ..rebuilt
            };
            let believed = named(s.id.clone(), stackpick_plan::rebuilt(&wall));
            seen.push(serde_json::to_string(&believed)?);
            for k in 0..a.seen_variants {
                let drawn = wall.could_be_scene(k, min_cfg.variant_draw);
                seen.push(serde_json::to_string(&named(
                    format!("{}~v{k}", s.id),
                    drawn,
                ))?);
            }
        }
        if a.sight_out.is_some() {
            sights.push(json!({"id": s.id, "noise_m": a.noise, "faces": wall.faces}).to_string());
        }
        if s.targets.is_empty() {
            lines.push(json!({"id": s.id, "plan": null, "skipped": "the scene names no targets"}));
            continue;
        }
        let plan = planner.plan(&wall, &s.targets).with_context(|| {
            format!(
                "{}: line {}, scene {:?}, field \"targets\"",
                a.scenes.display(),
                i + 1,
                s.id
            )
        })?;
        let mut line = json!({"id": s.id, "plan": plan});
        if a.execute {
            let e = execute_removals(s, &removal_order(&plan), &cfg);
            line["executed"] = json!({
                "collapsed_at": e.collapsed_at,
                "drifted_at": e.drifted_at,
                "moved": e.steps.last().map(|s| s.moved.clone()).unwrap_or_default(),
                "steps": e.steps.len(),
            });
        }
        lines.push(line);
    }
    pb.finish_and_clear();
    if let Some(path) = &a.seen_out {
        write_lines_atomic(path, seen)?;
    }
    if let Some(path) = &a.sight_out {
        write_lines_atomic(path, sights)?;
    }
    match &a.out {
        Some(path) => write_lines_atomic(path, lines.iter().map(|l| l.to_string()))?,
        None => {
            for l in &lines {
                println!("{l}");
            }
        }
    }
    Ok(())
}
