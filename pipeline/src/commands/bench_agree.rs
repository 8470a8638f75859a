//! `bench agree`: rapier's labels against an independent engine's (the MuJoCo cross-labeller,
//! `scripts/mujoco_label.py`), scene by scene.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::Deserialize;
use serde_json::json;
use stackpick_schemas::Label;
use stackpick_twin::PhysicsConfig;

use super::{load_scenes, print_json};
use crate::output::write_lines_atomic;

/// A wall the reference engine "holds still" moves less than this with nothing removed (m, °).
pub const STILL_M: f64 = 0.005;
pub const STILL_DEG: f64 = 1.0;
/// A clear case: after the removal the reference moves less than [`STILL_M`] / [`STILL_DEG`]
/// (clearly stable) or more than these (clearly collapsing).
pub const COLLAPSE_M: f64 = 0.03;
pub const COLLAPSE_DEG: f64 = 5.0;

/// One line of the reference labels (extra fields are ignored).
#[derive(Debug, Clone, Deserialize)]
pub struct RefLabel {
    pub id: String,
    pub stable: bool,
    pub max_displacement_m: f64,
    pub max_rotation_deg: f64,
    pub settle_displacement_m: f64,
    pub settle_rotation_deg: f64,
    pub still_displacement_m: f64,
    pub still_rotation_deg: f64,
    #[serde(default)]
    pub engine: String,
}

impl RefLabel {
    /// The reference engine holds the wall still with nothing removed.
    pub fn holds(&self) -> bool {
        self.settle_displacement_m < STILL_M
            && self.settle_rotation_deg < STILL_DEG
            && self.still_displacement_m < STILL_M
            && self.still_rotation_deg < STILL_DEG
    }
    /// `Some(stable)` when the removal is a clear case for the reference.
    pub fn clear(&self) -> Option<bool> {
        if self.max_displacement_m < STILL_M && self.max_rotation_deg < STILL_DEG {
            Some(true)
        } else if self.max_displacement_m > COLLAPSE_M || self.max_rotation_deg > COLLAPSE_DEG {
            Some(false)
        } else {
            None
        }
    }
}

/// Reads reference labels, naming file, line and field on a bad line.
pub fn read_reference(path: &Path) -> Result<HashMap<String, RefLabel>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut out = HashMap::new();
    for (n, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let de = &mut serde_json::Deserializer::from_str(line);
        let r: RefLabel = serde_path_to_error::deserialize(de).map_err(|e| {
            anyhow::anyhow!(
                "{}:{}: field `{}`: {}",
                path.display(),
                n + 1,
                e.path(),
                e.inner()
            )
        })?;
        if out.insert(r.id.clone(), r).is_some() {
            bail!("{}:{}: duplicate scene id", path.display(), n + 1);
        }
    }
    Ok(out)
}

#[derive(Debug, Default, Clone, Copy, serde::Serialize)]
pub struct Tally {
    /// Walls the reference holds still with nothing removed (the measuring set).
    pub walls: usize,
    pub agree: usize,
    pub clear: usize,
    pub clear_agree: usize,
    /// The reference collapses clearly, rapier says stable.
    pub false_stable_clear: usize,
    /// Rapier says unstable, the reference clearly stable.
    pub false_unstable_clear: usize,
    /// Rapier moves a box beyond the label thresholds while settling with nothing removed.
    pub moved_in_settle: usize,
}

/// Compares rapier's labels with the reference's over the walls the reference holds still.
pub fn tally(labels: &[Label], reference: &HashMap<String, RefLabel>) -> Tally {
    let mut t = Tally::default();
    for l in labels {
        let Some(r) = reference.get(&l.id) else {
            continue;
        };
        if !r.holds() {
            continue;
        }
        t.walls += 1;
        t.agree += usize::from(l.stable == r.stable);
        t.moved_in_settle += usize::from(!l.base_stable);
        if let Some(stable) = r.clear() {
            t.clear += 1;
            t.clear_agree += usize::from(l.stable == stable);
            t.false_stable_clear += usize::from(l.stable && !stable);
            t.false_unstable_clear += usize::from(!l.stable && stable);
        }
    }
    t
}

/// Solver settings to try instead of the labeller's (a sweep; the defaults are the labeller's).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct PhysicsOverrides {
    /// Steps per second.
    #[arg(long)]
    pub steps_per_s: Option<f64>,
    /// Solver iterations (substeps).
    #[arg(long)]
    pub iterations: Option<usize>,
    /// Contact natural frequency (Hz; box–box and with the floor and uprights alike).
    #[arg(long)]
    pub contact_hz: Option<f64>,
    /// Contact damping ratio.
    #[arg(long)]
    pub damping: Option<f64>,
    /// Coulomb friction (true / false).
    #[arg(long)]
    pub coulomb: Option<bool>,
    /// rapier's stabilization passes per substep (its default 1; 0: none).
    #[arg(long)]
    pub stabilization: Option<usize>,
    /// Contact recycling (true / false).
    #[arg(long)]
    pub recycling: Option<bool>,
    /// Simulate the whole protocol even once a label is decided (complete `moved` lists;
    /// the same stable / unstable answers, slower).
    #[arg(long)]
    pub whole_run: bool,
    /// Keep the label of a wall that rocked while settling as the labeller's solver made it
    /// (by default it is made again with twice the substeps and the contact frequency).
    #[arg(long)]
    pub no_refine: bool,
    /// Keep rapier's contacts between boxes that meet only along an edge or at a corner (by
    /// default the labeller gives them none: `PhysicsConfig::drop_corner_contacts`).
    #[arg(long)]
    pub keep_corner_contacts: bool,
}

impl PhysicsOverrides {
    pub fn apply(&self, mut cfg: PhysicsConfig) -> Result<PhysicsConfig> {
        if let Some(f) = self.steps_per_s {
            anyhow::ensure!(
                f.is_finite() && f >= 10.0,
                "--steps-per-s must be ≥ 10, got {f}"
            );
            cfg.dt = 1.0 / f;
        }
        if let Some(n) = self.stabilization {
            cfg.stabilization_iterations = n;
        }
        if let Some(n) = self.iterations {
            anyhow::ensure!(n >= 1, "--iterations must be ≥ 1");
            cfg.solver_iterations = n;
        }
        if let Some(h) = self.contact_hz {
            anyhow::ensure!(
                h.is_finite() && h > 0.0,
                "--contact-hz must be > 0, got {h}"
            );
            cfg.contact_hz = h;
        }
        if let Some(z) = self.damping {
            anyhow::ensure!(z.is_finite() && z > 0.0, "--damping must be > 0, got {z}");
            cfg.contact_damping = z;
        }
        if let Some(c) = self.coulomb {
            cfg.coulomb_friction = c;
        }
        if let Some(r) = self.recycling {
            cfg.contact_recycling = r;
        }
        if self.whole_run {
            cfg.stop_when_decided = false;
        }
        if self.no_refine {
            cfg.refine_unsettled = false;
        }
        if self.keep_corner_contacts {
            cfg.drop_corner_contacts = false;
        }
        Ok(cfg)
    }
}

pub fn run(
    scenes: PathBuf,
    reference: PathBuf,
    errors: Option<PathBuf>,
    over: PhysicsOverrides,
    json: bool,
) -> Result<()> {
    let scenes = load_scenes(&scenes)?;
    let refs = read_reference(&reference)?;
    let missing: Vec<&str> = scenes
        .iter()
        .filter(|s| !refs.contains_key(&s.id))
        .map(|s| s.id.as_str())
        .collect();
    if !missing.is_empty() {
        bail!(
            "{}: no reference label for {} scene(s), first {}",
            reference.display(),
            missing.len(),
            missing[0]
        );
    }
    let cfg = over.apply(PhysicsConfig::labelling())?;
    let (labels, secs) = super::label::label_all(&scenes, &cfg, "rapier");
    let t = tally(&labels, &refs);
    let engine = refs
        .values()
        .next()
        .map(|r| r.engine.clone())
        .unwrap_or_default();
    let pct = |a: usize, b: usize| 100.0 * a as f64 / b.max(1) as f64;
    if let Some(path) = errors {
        let lines = labels.iter().filter_map(|l| {
            let r = &refs[&l.id];
            (r.holds() && l.stable != r.stable).then(|| {
                json!({"id": l.id, "rapier": l, "reference": {"stable": r.stable,
                    "max_displacement_m": r.max_displacement_m, "max_rotation_deg": r.max_rotation_deg,
                    "clear": r.clear()}})
                .to_string()
            })
        });
        write_lines_atomic(&path, lines)?;
    }
    let result = json!({
        "bench": "agree", "reference": engine, "scenes": scenes.len(),
        "physics": serde_json::to_value(cfg.settings())?,
        "walls_reference_holds": t.walls,
        "agreement": pct(t.agree, t.walls), "agree": t.agree,
        "clear": t.clear, "clear_agreement": pct(t.clear_agree, t.clear), "clear_agree": t.clear_agree,
        "false_stable_clear": t.false_stable_clear, "false_unstable_clear": t.false_unstable_clear,
        "moved_in_settle": t.moved_in_settle,
        "refined": labels.iter().filter(|l| l.refined).count(),
        "rapier_scenes_per_s": scenes.len() as f64 / secs.max(1e-9),
    });
    if json {
        print_json(&result);
    } else {
        println!(
            "{} of {} walls held still by {engine}; rapier agrees on {} ({:.1} %), on the clear cases {} of {} ({:.1} %); false stable against clear collapses {}, false unstable against clearly stable {}; rapier moves {} of those walls while settling",
            t.walls,
            scenes.len(),
            t.agree,
            pct(t.agree, t.walls),
            t.clear_agree,
            t.clear,
            pct(t.clear_agree, t.clear),
            t.false_stable_clear,
            t.false_unstable_clear,
            t.moved_in_settle
        );
    }
    Ok(())
}
