//! `stackpick demo`: the main job — the pipeline on the simulated rack, a handful of orders
//! end to end, each decision printed, a recording written and replayed.

use std::path::PathBuf;

use anyhow::Result;
use serde_json::json;
use stackpick_capture::Camera;
use stackpick_schemas::events::Order;

use super::print_json;
use super::run::{print_summary, run_config};
use crate::live::RunConfig;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Where to write the recording.
    #[arg(long, default_value = "out/demo.mcap")]
    pub record: PathBuf,
    /// Seed of the generated wall (not 1: that seed made the CNN's training data).
    #[arg(long, default_value_t = 11)]
    pub seed: u64,
    /// Run the stages as threads of this process instead of one process each.
    #[arg(long)]
    pub in_process: bool,
    /// Also stream to rerun: a `.rrd` file (default: the recording's name with `.rrd`), or a
    /// running viewer's `rerun+http://…/proxy`.
    #[arg(long, conflicts_with = "no_rerun")]
    pub rerun: Option<String>,
    /// Write no rerun file.
    #[arg(long)]
    pub no_rerun: bool,
    /// Let the simulated robot take its modelled motion times (10 s a motion) divided by
    /// this speed-up, instead of moving instantly.
    #[arg(long)]
    pub robot_speed: Option<f64>,
    /// A rack as the scene says, boxes vanishing when taken (`[rack] variation = "none"`,
    /// `[robot] pull_m_s = 0`), instead of the default: a rack that differs from the twin
    /// (hidden mass, centre of mass and friction per box) and pulls boxes out at 0.4 m/s, with
    /// the live twin watching.
    #[arg(long)]
    pub plain: bool,
    /// An RGB camera only, instead of the default RGB-D one (`[camera] depth = false`: no
    /// depth image beside each frame, no depth check by the twin).
    #[arg(long)]
    pub rgb: bool,
    /// Print the outcomes as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: Args) -> Result<()> {
    let mut c = RunConfig::generated(a.seed, 1, a.record.clone());
    c.record.rerun = if a.no_rerun {
        None
    } else {
        Some(a.rerun.clone().unwrap_or_else(|| {
            a.record
                .with_extension("rrd")
                .to_string_lossy()
                .into_owned()
        }))
    };
    if a.plain {
        c.rack.variation = "none".into();
        c.robot.pull_m_s = 0.0;
    }
    c.camera.depth = !a.rgb;
    if let Some(speed) = a.robot_speed {
        c.robot.timed = true;
        c.robot.speed = speed;
    }
    c.check()?;
    // Orders on this wall: the highest box (nothing rests on it), the generator's first target,
    // a box chosen by pixel (the middle of its front face on the nominal camera), and a box
    // that is not there.
    let scene = c.scene()?;
    let top = RunConfig::top_box(&scene);
    let first = scene.targets.first().copied().unwrap_or(0);
    let cam = Camera::facing(
        scene.shelf.width,
        scene.shelf.height,
        c.camera.width,
        c.camera.height,
    );
    let by_pixel = scene
        .boxes
        .iter()
        .filter(|b| b.y == 0.0 && b.id != first && b.id != top)
        .max_by(|x, y| x.w.total_cmp(&y.w))
        .and_then(|b| cam.project([b.x + b.w / 2.0, b.y + b.h / 2.0, 0.0]))
        .map(|(u, v)| [u as u32, v as u32]);
    c.orders.push(Order {
        id: 1,
        targets: vec![top],
        pixels: vec![],
    });
    c.orders.push(Order {
        id: 2,
        targets: vec![first],
        pixels: vec![],
    });
    if let Some(p) = by_pixel {
        c.orders.push(Order {
            id: 3,
            targets: vec![],
            pixels: vec![p],
        });
    }
    c.orders.push(Order {
        id: 4,
        targets: vec![999],
        pixels: vec![],
    });
    // The stage processes read the config, so it is written down (in process too: one way).
    std::fs::create_dir_all(a.record.parent().unwrap_or(std::path::Path::new(".")))?;
    let cfg_path = a.record.with_extension("toml");
    std::fs::write(&cfg_path, c.to_toml()?)?;
    let (r, out) = run_config(&cfg_path, &c, Some(a.record.clone()), a.in_process, None)?;
    let path = r.recording;
    if a.json {
        print_json(
            &json!({"orders": out, "recording": path.display().to_string(),
            "rerun": c.record.rerun}),
        );
    } else {
        println!(
            "simulated rack: wall {} ({} boxes, case {}; {}), camera {}×{}{}, segmenter {}, assessor ensemble (statics, cnn, twin), planner min, the live twin checking every step, stages as {}",
            scene.id,
            scene.boxes.len(),
            scene.case,
            if c.rack.variation == "warehouse" && c.robot.pull_m_s > 0.0 {
                format!(
                    "hidden masses, centres of mass and friction; boxes pulled at {} m/s",
                    c.robot.pull_m_s
                )
            } else {
                "as the scene says; boxes vanish when taken".to_owned()
            },
            c.camera.width,
            c.camera.height,
            if c.camera.depth {
                " RGB-D (a RealSense D415's depth)"
            } else {
                " RGB"
            },
            if c.stages.segmenter.starts_with("model") {
                format!(
                    "{} (the learned one: pixels only; the rack points at id targets by pixel)",
                    c.stages.segmenter
                )
            } else {
                c.stages.segmenter.clone()
            },
            if a.in_process {
                "threads (crossbeam)"
            } else {
                "processes (iceoryx2)"
            }
        );
        print_summary(&out);
        println!(
            "recording: {} (replay: cargo run --release -- replay {} --check)",
            path.display(),
            path.display()
        );
        match &c.record.rerun {
            Some(r) if r.ends_with(".rrd") => {
                println!("rerun: {r} (open it in the rerun viewer: rerun {r})")
            }
            Some(r) => println!("rerun: streamed to the viewer at {r}"),
            None => {}
        }
    }
    Ok(())
}
