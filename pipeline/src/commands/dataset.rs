use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail, ensure};
use rayon::prelude::*;
use stackpick_complement::{Face, RenderConfig, render_complement};
use stackpick_schemas::{
    CaseCount, DATASET_FORMAT_V1, DatasetRecord, DatasetSummary, Label, Scene,
};
use stackpick_twin::generate::mix_seed;
use stackpick_twin::scene::scene_to_line;
use stackpick_twin::{PhysicsConfig, complement_faces, generate_scene, label_scene};

use super::{CasesArg, print_json};
use crate::output::{StagedDir, progress, write_lines_atomic};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Number of images (even): half stable, half unstable, spread evenly over the cases.
    #[arg(long)]
    pub count: usize,
    /// Seed; the same seed gives a byte-identical dataset.
    #[arg(long)]
    pub seed: u64,
    #[command(flatten)]
    pub cases: CasesArg,
    /// Dataset folder to write.
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub scale: super::ScaleArg,
    /// Replace --out if it exists.
    #[arg(long)]
    pub force: bool,
    /// Print the summary as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Images wanted for (case index, stable?).
fn quota(count: usize, ncases: usize, case_idx: usize) -> usize {
    let half = count / 2;
    half / ncases + usize::from(case_idx < half % ncases)
}

/// A short key of the physics a balanced set is made with (the generator's and the
/// labeller's settings), so a set cached under one labeller is not read back under another.
pub fn balanced_physics_key() -> String {
    physics_key(&PhysicsConfig::default(), &PhysicsConfig::labelling())
}

fn physics_key(generator: &PhysicsConfig, labeller: &PhysicsConfig) -> String {
    let text = serde_json::to_string(&(generator.settings(), labeller.settings()))
        .expect("settings serialise");
    // FNV-1a, 64 bits: stable across builds and toolchains (std's hasher is not).
    let hash = text.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    });
    format!("{hash:016x}")
}

/// A balanced set: `count / 2` stable and `count / 2` unstable scenes, spread evenly over
/// `cases`, taken in index order from scenes 0, 1, 2, … of `seed` (generated and labelled in
/// parallel batches, accepted in order, so the result does not depend on the thread count).
/// Returns the scenes with their labels and the number of candidates labelled.
pub fn balanced(
    count: usize,
    seed: u64,
    cases: &[u8],
    show_progress: bool,
) -> Result<(Vec<(Scene, Label)>, usize)> {
    ensure!(
        count >= 2 && count.is_multiple_of(2),
        "--count must be an even number ≥ 2 (half stable, half unstable), got {count}"
    );
    // Walls are generated under the whole protocol (the generator takes out what moves) and
    // labelled by the labeller that stops once decided.
    let cfg = PhysicsConfig::default();
    let labeller = PhysicsConfig::labelling();
    let nc = cases.len();
    // need[case_idx][stable as usize]
    let mut need: Vec<[usize; 2]> = (0..nc)
        .map(|i| [quota(count, nc, i), quota(count, nc, i)])
        .collect();
    let mut accepted: Vec<(Scene, Label)> = Vec::with_capacity(count);
    let pb = progress(count as u64, "balanced");
    if !show_progress {
        pb.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    tracing::info!(count, seed, ?cases, "generating a balanced set");
    let mut next: u64 = 0;
    let chunk: u64 = 128;
    let limit = (count as u64).saturating_mul(200).max(10_000);
    while accepted.len() < count {
        if next >= limit {
            bail!(
                "after {next} candidate scenes the set is still short of {} scenes; \
                 some case rarely gives one of the classes",
                count - accepted.len()
            );
        }
        let batch: Vec<(Scene, Label)> = (next..next + chunk)
            .into_par_iter()
            .map(|i| {
                let s = generate_scene(seed, i, cases, &cfg);
                let l = label_scene(&s, &labeller);
                (s, l)
            })
            .collect();
        next += chunk;
        tracing::debug!(
            candidates = next,
            accepted = accepted.len(),
            "batch labelled"
        );
        for (s, l) in batch {
            let ci = cases.iter().position(|c| *c == s.case).expect("case");
            let slot = &mut need[ci][usize::from(l.stable)];
            if *slot > 0 && accepted.len() < count {
                *slot -= 1;
                accepted.push((s, l));
                pb.inc(1);
            }
        }
    }
    pb.finish_and_clear();
    Ok((accepted, next as usize))
}

pub struct Built {
    pub summary: DatasetSummary,
    pub seconds: f64,
}

/// Builds the dataset into `dir` (which must exist and be empty).
pub fn build(
    dir: &Path,
    count: usize,
    seed: u64,
    cases: &[u8],
    render: &RenderConfig,
    show_progress: bool,
) -> Result<Built> {
    ensure!(
        count >= 2 && count.is_multiple_of(2),
        "--count must be an even number ≥ 2 (half stable, half unstable), got {count}"
    );
    let t0 = Instant::now();
    let (accepted, next) = balanced(count, seed, cases, show_progress)?;
    let images = dir.join("images");
    std::fs::create_dir_all(&images).with_context(|| format!("creating {}", images.display()))?;
    let records: Vec<DatasetRecord> = accepted
        .par_iter()
        .enumerate()
        .map(|(i, (s, l))| -> Result<DatasetRecord> {
            let faces: Vec<Face> = complement_faces(s, &s.targets)
                .into_iter()
                .map(Face::from)
                .collect();
            let img = render_complement(&faces, render, mix_seed(seed ^ 0x5eed, i as u64));
            let name = format!("images/{i:06}.png");
            let path = dir.join(&name);
            img.save(&path)
                .with_context(|| format!("writing {}", path.display()))?;
            Ok(DatasetRecord {
                image: name,
                scene_id: s.id.clone(),
                case: s.case,
                stable: l.stable,
                max_displacement_m: l.max_displacement_m,
                max_rotation_deg: l.max_rotation_deg,
                boxes: faces.len(),
                targets: s.targets.clone(),
            })
        })
        .collect::<Result<_>>()?;
    write_lines_atomic(
        &dir.join("labels.jsonl"),
        records
            .iter()
            .map(|r| serde_json::to_string(r).expect("json")),
    )?;
    write_lines_atomic(
        &dir.join("scenes.jsonl"),
        accepted.iter().map(|(s, _)| scene_to_line(s)),
    )?;
    let per_case = cases
        .iter()
        .map(|c| CaseCount {
            case: *c,
            stable: records.iter().filter(|r| r.case == *c && r.stable).count(),
            unstable: records.iter().filter(|r| r.case == *c && !r.stable).count(),
        })
        .collect();
    let stable = records.iter().filter(|r| r.stable).count();
    let summary = DatasetSummary {
        format: DATASET_FORMAT_V1.to_owned(),
        seed,
        count: records.len(),
        stable,
        unstable: records.len() - stable,
        cases: cases.to_vec(),
        per_case,
        candidates_labelled: next,
        px_per_m: render.px_per_m,
        image_width: render.width_px(),
        image_height: render.height_px(),
        physics: PhysicsConfig::labelling().settings(),
        scenes_file: "scenes.jsonl".into(),
        labels_file: "labels.jsonl".into(),
    };
    let text = serde_json::to_string_pretty(&summary)? + "\n";
    std::fs::write(dir.join("summary.json"), text)?;
    Ok(Built {
        summary,
        seconds: t0.elapsed().as_secs_f64(),
    })
}

pub fn run(a: Args) -> Result<()> {
    let render = a.scale.render_config()?;
    let staged = StagedDir::new(&a.out, a.force)?;
    let built = build(
        staged.path(),
        a.count,
        a.seed,
        &a.cases.cases,
        &render,
        true,
    )?;
    staged.commit()?;
    report(&built, &a.out, a.json);
    Ok(())
}

pub fn report(built: &Built, out: &Path, json: bool) {
    let s = &built.summary;
    if json {
        let mut v = serde_json::to_value(s).expect("json");
        v["out"] = out.display().to_string().into();
        v["seconds"] = built.seconds.into();
        print_json(&v);
    } else {
        println!(
            "dataset {}: {} images ({} stable, {} unstable) from {} labelled candidates in {:.1} s",
            out.display(),
            s.count,
            s.stable,
            s.unstable,
            s.candidates_labelled,
            built.seconds
        );
        for c in &s.per_case {
            println!(
                "  case {}: {} stable, {} unstable",
                c.case, c.stable, c.unstable
            );
        }
        println!(
            "  images {}×{} px at {} px/m; labels: settle {} s, simulate {} s, thresholds {} m / {}°",
            s.image_width,
            s.image_height,
            s.px_per_m,
            s.physics.settle_s,
            s.physics.simulate_s,
            s.physics.displacement_threshold_m,
            s.physics.rotation_threshold_deg
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A test set cached under one labeller is not read back under another: the cache key
    /// follows every physics setting (here the corner filter), and is the same run to run.
    #[test]
    fn the_cache_key_follows_the_physics() {
        let generator = PhysicsConfig::default();
        let lab = PhysicsConfig::labelling();
        let other = PhysicsConfig {
            drop_corner_contacts: !lab.drop_corner_contacts,
            ..lab
        };
        assert_ne!(
            physics_key(&generator, &lab),
            physics_key(&generator, &other)
        );
        assert_ne!(physics_key(&generator, &lab), physics_key(&lab, &lab));
        assert_eq!(balanced_physics_key(), physics_key(&generator, &lab));
        assert_eq!(balanced_physics_key().len(), 16);
    }
}
