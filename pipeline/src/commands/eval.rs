use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use rayon::prelude::*;
use serde_json::json;
use stackpick_classify::{Complement, StabilityAssessor};
use stackpick_complement::{Face, RenderConfig, render_complement};
use stackpick_schemas::{Label, Scene};
use stackpick_twin::complement_faces;
use stackpick_twin::generate::mix_seed;
use stackpick_twin::perceive::perturb_faces;

use super::dataset::balanced;
use super::{CasesArg, print_json};
use crate::assessors;
use crate::output::{progress, write_lines_atomic};
use crate::perception::{Perception, PerceptionKind, Seen};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// cnn, statics, twin or ensemble.
    #[arg(long)]
    pub assessor: String,
    /// Size of the balanced test set (half stable, half unstable, evenly over the cases).
    #[arg(long, default_value_t = 10_000)]
    pub count: usize,
    /// Seed of the test set; must differ from the seed the CNN was trained on.
    #[arg(long)]
    pub seed: u64,
    /// Each front-face edge the assessor sees moves by up to ± this (m); labels stay those of
    /// the true geometry.
    #[arg(long, default_value_t = 0.0)]
    pub noise: f64,
    /// Where the faces come from: `noise` (the true faces ± `--noise`) or `model` (the learned
    /// segmenter on a rendered frame of the wall; `--noise` is then the error the faces are
    /// declared to carry, not added) or `model-fine` (the same with its full-resolution pass
    /// for small faces).
    #[arg(long, value_enum, default_value = "noise")]
    pub perception: PerceptionKind,
    /// The learned segmenter's ONNX file, for `--perception model`.
    #[arg(long)]
    pub segmenter_model: Option<PathBuf>,
    #[command(flatten)]
    pub cases: CasesArg,
    #[command(flatten)]
    pub opts: AssessorOpts,
    /// Confusion-matrix PNG to write (default out/eval/confusion-<assessor>-noise<M>.png).
    #[arg(long)]
    pub confusion: Option<PathBuf>,
    /// Write every misclassified scene (JSON Lines) here, for analysis.
    #[arg(long)]
    pub errors: Option<PathBuf>,
    /// Folder where generated test sets are kept for reuse.
    #[arg(long, default_value = "out/cache")]
    pub cache: PathBuf,
    /// Print the result as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Options shared by `assess` and `eval` that choose and configure the assessor.
#[derive(Debug, Clone, clap::Args)]
pub struct AssessorOpts {
    /// The ONNX model of the CNN (default: the committed one).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Members of the ensemble.
    #[arg(long, value_delimiter = ',', default_value = "statics,cnn,twin")]
    pub members: Vec<String>,
    /// Ensemble policy: `unanimous` (stable only if all agree) or `mean:THRESHOLD`.
    #[arg(long, default_value = "unanimous")]
    pub policy: String,
}

impl AssessorOpts {
    pub fn build(&self, name: &str) -> Result<Box<dyn StabilityAssessor>> {
        assessors::make(
            name,
            self.model.as_deref(),
            &self.members,
            assessors::parse_policy(&self.policy)?,
        )
    }
}

/// The balanced test set of `seed`, from the cache or generated (and cached); the cache's
/// file name carries the physics it was made with ([`super::dataset::balanced_physics_key`]).
pub fn test_set(
    cache: &Path,
    count: usize,
    seed: u64,
    cases: &[u8],
) -> Result<Vec<(Scene, Label)>> {
    let tag: Vec<String> = cases.iter().map(|c| c.to_string()).collect();
    let path = cache.join(format!(
        "balanced-s{seed}-n{count}-c{}-p{}.jsonl",
        tag.join(""),
        super::dataset::balanced_physics_key()
    ));
    if let Ok(text) = std::fs::read_to_string(&path) {
        let parsed: Result<Vec<(Scene, Label)>, _> = text
            .lines()
            .map(serde_json::from_str::<(Scene, Label)>)
            .collect();
        match parsed {
            Ok(v) if v.len() == count => return Ok(v),
            _ => tracing::warn!(path = %path.display(), "cached test set unreadable; regenerating"),
        }
    }
    let (set, _) = balanced(count, seed, cases, true)?;
    write_lines_atomic(
        &path,
        set.iter().map(|p| serde_json::to_string(p).expect("json")),
    )
    .with_context(|| format!("caching the test set in {}", path.display()))?;
    Ok(set)
}

/// What perception gives the assessor for test scene `i`: noisy faces and, if needed, the image.
pub fn complement_for(
    scene: &Scene,
    seed: u64,
    i: usize,
    noise: f64,
    with_image: bool,
) -> Complement {
    let faces = perturb_faces(
        &complement_faces(scene, &scene.targets),
        noise,
        mix_seed(seed, i as u64),
    );
    let image = with_image.then(|| {
        let f: Vec<Face> = faces.iter().copied().map(Face::from).collect();
        render_complement(
            &f,
            &RenderConfig::default(),
            mix_seed(seed ^ 0x5eed, i as u64),
        )
    });
    // The targets as seen too (the wall stood with them; their edges drawn apart from the
    // complement's, which keep the draws they had before the targets were given).
    let removed = perturb_faces(
        &complement_faces(scene, &[])
            .into_iter()
            .filter(|f| scene.targets.contains(&f.id))
            .collect::<Vec<_>>(),
        noise,
        mix_seed(seed ^ 0x7a26e7, i as u64),
    );
    Complement {
        faces,
        removed,
        shelf: scene.shelf,
        friction: scene.friction,
        noise_m: noise,
        image,
    }
}

/// What the segmenter's faces give the assessor for a scene (`--perception model`): the
/// faces seen but the targets', and the targets' as removed; None when a target was not seen
/// (the order is refused).
pub fn complement_seen(
    scene: &Scene,
    seen: &Seen,
    noise: f64,
    with_image: bool,
    image_seed: u64,
) -> Option<Complement> {
    if !seen.sees(&scene.targets) {
        return None;
    }
    let (removed, faces): (Vec<_>, Vec<_>) = seen
        .faces
        .iter()
        .partition(|f| scene.targets.contains(&f.id));
    let image = with_image.then(|| {
        let f: Vec<Face> = faces.iter().copied().map(Face::from).collect();
        render_complement(&f, &RenderConfig::default(), image_seed)
    });
    Some(Complement {
        faces,
        removed,
        shelf: scene.shelf,
        friction: scene.friction,
        noise_m: noise,
        image,
    })
}

#[derive(Default, Clone, Copy)]
struct Counts {
    /// [truth stable?][said stable?]
    m: [[usize; 2]; 2],
}

impl Counts {
    fn add(&mut self, truth: bool, said: bool) {
        self.m[usize::from(!truth)][usize::from(!said)] += 1;
    }
    fn json(&self) -> serde_json::Value {
        let [[ss, su], [us, uu]] = self.m;
        let n = (ss + su + us + uu).max(1) as f64;
        let r = |a: usize, b: usize| {
            if a + b == 0 {
                0.0
            } else {
                a as f64 / (a + b) as f64
            }
        };
        json!({
            "count": ss + su + us + uu,
            "accuracy": (ss + uu) as f64 / n,
            "stable_recall": r(ss, su),
            "unstable_recall": r(uu, us),
            "false_stable_rate": r(us, uu),
            "confusion": {"stable_said_stable": ss, "stable_said_unstable": su,
                          "unstable_said_stable": us, "unstable_said_unstable": uu},
        })
    }
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let k = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[k]
}

/// What an assessor said of a scene: stable, P(stable), ms, its reason.
type Said = (bool, f64, f64, Option<String>);

/// Test scene `i` as perception gives it to the assessor, and what the assessor says (None:
/// refused, its target not seen), with the boxes missed and the phantom faces.
fn assess_one(
    a: &Args,
    perception: &Perception,
    assessor: &dyn StabilityAssessor,
    with_image: bool,
    i: usize,
    scene: &Scene,
) -> Result<(Option<Said>, usize, usize)> {
    let (c, missed, phantoms) = match perception {
        Perception::Noise(n) => (Some(complement_for(scene, a.seed, i, *n, with_image)), 0, 0),
        Perception::Model { .. } => {
            let seen = perception
                .see(scene, mix_seed(a.seed ^ 0x5e6, i as u64))
                .with_context(|| format!("segmenting scene {}", scene.id))?;
            let c = complement_seen(
                scene,
                &seen,
                a.noise,
                with_image,
                mix_seed(a.seed ^ 0x5eed, i as u64),
            );
            (c, seen.missed.len(), seen.phantoms)
        }
    };
    let said = match c {
        Some(c) => {
            let t = Instant::now();
            let r = assessor
                .assess(&c)
                .with_context(|| format!("assessing scene {}", scene.id))?;
            let ms = t.elapsed().as_secs_f64() * 1e3;
            Some((r.stable, r.p_stable, ms, r.explanation.map(|e| e.reason)))
        }
        None => None,
    };
    Ok((said, missed, phantoms))
}

pub fn run(a: Args) -> Result<()> {
    anyhow::ensure!(
        a.noise.is_finite() && (0.0..=0.1).contains(&a.noise),
        "--noise must be within [0, 0.1] m, got {}",
        a.noise
    );
    let assessor = a.opts.build(&a.assessor)?;
    crate::cnn::refuse_training_seed(&a.assessor, &a.opts, a.seed)?;
    let set = test_set(&a.cache, a.count, a.seed, &a.cases.cases)?;
    let with_image = assessor.needs_image();
    let perception = Perception::new(a.perception, a.noise, a.segmenter_model.as_deref())?;
    let pb = progress(set.len() as u64, "assess");
    let results: Vec<(Option<Said>, usize, usize)> = set
        .par_iter()
        .enumerate()
        .map(|(i, (scene, _))| {
            let r = assess_one(&a, &perception, assessor.as_ref(), with_image, i, scene);
            pb.inc(1);
            r
        })
        .collect::<Result<_>>()?;
    pb.finish_and_clear();
    let mut all = Counts::default();
    let mut per_case: BTreeMap<u8, Counts> = BTreeMap::new();
    let mut errors = Vec::new();
    let (mut refused, mut missed, mut phantoms) = (0usize, 0usize, 0usize);
    for ((scene, label), (said, m, ph)) in set.iter().zip(&results) {
        missed += m;
        phantoms += ph;
        let Some((said, p, _, why)) = said else {
            refused += 1;
            continue;
        };
        all.add(label.stable, *said);
        per_case
            .entry(scene.case)
            .or_default()
            .add(label.stable, *said);
        if *said != label.stable {
            errors.push(
                json!({"id": scene.id, "case": scene.case, "truth_stable": label.stable,
                "said_stable": said, "p_stable": p, "explanation": why,
                "label": label}),
            );
        }
    }
    let mut lat: Vec<f64> = results
        .iter()
        .filter_map(|r| r.0.as_ref().map(|s| s.2))
        .collect();
    lat.sort_by(f64::total_cmp);
    let m = all.json();
    let mut out = json!({
        "assessor": a.assessor, "count": set.len(), "seed": a.seed, "noise_m": a.noise,
        "accuracy": m["accuracy"], "stable_recall": m["stable_recall"],
        "unstable_recall": m["unstable_recall"], "false_stable_rate": m["false_stable_rate"],
        "confusion": m["confusion"],
        "per_case": per_case.iter().map(|(c, k)| (c.to_string(), k.json())).collect::<serde_json::Map<_, _>>(),
        "latency_ms_p50": percentile(&lat, 0.5), "latency_ms_p99": percentile(&lat, 0.99),
        "threads": rayon::current_num_threads(),
        "perception": a.perception.name(),
        "refused": refused, "refused_rate": refused as f64 / set.len() as f64,
        "boxes_missed": missed, "phantom_faces": phantoms,
    });
    if a.assessor == "ensemble" {
        out["members"] = json!(a.opts.members);
        out["policy"] = json!(a.opts.policy);
    }
    let png = a.confusion.clone().unwrap_or_else(|| {
        PathBuf::from(format!(
            "out/eval/confusion-{}-noise{}.png",
            a.assessor, a.noise
        ))
    });
    if let Some(dir) = png.parent() {
        std::fs::create_dir_all(dir).ok();
    }
    crate::plots::confusion_png(
        &png,
        &format!(
            "{} · {} scenes · noise ±{} m · accuracy {:.2} %",
            a.assessor,
            set.len(),
            a.noise,
            100.0 * m["accuracy"].as_f64().unwrap_or(0.0)
        ),
        all.m,
    )?;
    out["confusion_png"] = json!(png.display().to_string());
    if let Some(path) = &a.errors {
        write_lines_atomic(path, errors.iter().map(|e| e.to_string()))?;
    }
    if a.json {
        print_json(&out);
    } else {
        println!(
            "{}: accuracy {:.2} %, stable recall {:.2} %, unstable recall {:.2} %, false-stable rate {:.2} % over {} scenes (noise ±{} m); latency p50 {:.2} ms, p99 {:.2} ms; {}",
            a.assessor,
            100.0 * m["accuracy"].as_f64().unwrap_or(0.0),
            100.0 * m["stable_recall"].as_f64().unwrap_or(0.0),
            100.0 * m["unstable_recall"].as_f64().unwrap_or(0.0),
            100.0 * m["false_stable_rate"].as_f64().unwrap_or(0.0),
            set.len(),
            a.noise,
            percentile(&lat, 0.5),
            percentile(&lat, 0.99),
            png.display()
        );
    }
    Ok(())
}
