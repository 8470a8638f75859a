//! `stackpick`: the command line of the project.

mod assessors;
mod cnn;
mod commands;
mod flow;
mod live;
mod output;
mod perception;
mod plots;

use anyhow::Result;
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "stackpick",
    version,
    about = "Pick boxes out of walls of boxes without knocking the rest down"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Generate scenes after the paper's Table 1 (settled stable, with targets chosen).
    Scenes(commands::scenes::Args),
    /// Physics labels (rapier) for every scene of a scene file: is the complement stable?
    Label(commands::label::Args),
    /// Complement images (PNG) of every scene of a scene file.
    Render(commands::render::Args),
    /// A balanced labelled image dataset: images, labels.jsonl, scenes.jsonl, summary.json.
    Dataset(commands::dataset::Args),
    /// Judge the complement of every scene of a scene file with an assessor.
    Assess(commands::assess::Args),
    /// Train the CNN on a dataset and export it to ONNX (with its card and curves).
    Train(commands::train::Args),
    /// Score an assessor on a balanced test set generated from held-out seeds.
    Eval(commands::eval::Args),
    /// Plan the targets of every scene of a scene file (graph-g, paper or min), optionally
    /// executing each plan in physics.
    Plan(commands::plan::Args),
    /// Every planner on generated structures, every plan executed in the true physics.
    PlanBench(commands::plan_bench::Args),
    /// The pipeline on the simulated rack (capture → segment → complement → classify → plan →
    /// execute), every event recorded to MCAP.
    Run(commands::run::Args),
    /// The receiving process of `bench ipc`.
    #[command(hide = true)]
    BenchPeer(commands::bench_ipc::PeerArgs),
    /// One stage process of `run --processes` (started by the supervisor).
    Stage(flow::nodes::StageArgs),
    /// Frames of generated walls as a real aisle shows them (cameras, lighting, box looks,
    /// rack steel, blur, noise, JPEG) with front-face masks: a segmenter's training data.
    SegDataset(commands::seg_dataset::Args),
    /// A segmenter on fresh aisle frames: recall and precision at IoU 0.5 and 0.9, edge
    /// errors, frames with every box found, time per frame.
    SegEval(commands::seg_eval::Args),
    /// Every PNG / JPEG of a folder through a segmenter: one JSON line of front faces (shelf
    /// metres) a frame.
    Segment(commands::segment::Args),
    /// Train the learned segmenter (checkpoints, resumable) and export it to ONNX with its card.
    TrainSeg(commands::train_seg::Args),
    /// The rack (boxes with poses, picked, set aside) and each order's status, folded from a
    /// recording alone (at its end, or at `--at SEQ`).
    State(commands::state::Args),
    /// Recorded frames and orders through the current stages; `--check` compares every
    /// decision with the recording.
    Replay(commands::replay::Args),
    /// A recording as a rerun stream (an .rrd file or a running viewer): frames with the
    /// segmented faces and the plan drawn on them, complement images, the twin's wall in 3-D.
    View(commands::view::Args),
    /// Benchmarks (medians over repeats, printed as a table or JSON).
    Bench(commands::bench::Args),
    /// The main job: the pipeline on the simulated rack, a handful of orders end to end, each
    /// decision printed, a recording written.
    Demo(commands::demo::Args),
    /// Generate, label and render a small dataset and judge it with every assessor.
    DemoDataset(commands::demo_dataset::Args),
}

fn main() {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .init();
    if let Err(e) = run(Cli::parse()) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Scenes(a) => commands::scenes::run(a),
        Command::Label(a) => commands::label::run(a),
        Command::Render(a) => commands::render::run(a),
        Command::Dataset(a) => commands::dataset::run(a),
        Command::Assess(a) => commands::assess::run(a),
        Command::Eval(a) => commands::eval::run(a),
        Command::Train(a) => commands::train::run(a),
        Command::Plan(a) => commands::plan::run(a),
        Command::Run(a) => commands::run::run(a),
        Command::Stage(a) => flow::nodes::run_stage(a),
        Command::State(a) => commands::state::run(a),
        Command::SegDataset(a) => commands::seg_dataset::run(a),
        Command::SegEval(a) => commands::seg_eval::run(a),
        Command::Segment(a) => commands::segment::run(a),
        Command::TrainSeg(a) => commands::train_seg::run(a),
        Command::BenchPeer(a) => commands::bench_ipc::peer(a),
        Command::Replay(a) => commands::replay::run(a),
        Command::PlanBench(a) => commands::plan_bench::run(a),
        Command::View(a) => commands::view::run(a),
        Command::Bench(a) => commands::bench::run(a),
        Command::Demo(a) => commands::demo::run(a),
        Command::DemoDataset(a) => commands::demo_dataset::run(a),
    }
}
