//! What the pipeline's integration tests share: the binary run from the repository root, and
//! a small run config on generated wall 1 of seed 11, seen by the learned segmenter (the
//! pipeline's default) at the 1280 × 720 it was trained for.
#![allow(dead_code)]

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_stackpick"))
}

pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

pub fn run(args: &[&str]) -> Output {
    bin().current_dir(root()).args(args).output().expect("runs")
}

pub fn ok(args: &[&str]) -> Output {
    let o = run(args);
    assert!(
        o.status.success(),
        "{args:?} failed: {}\n{}",
        String::from_utf8_lossy(&o.stderr),
        String::from_utf8_lossy(&o.stdout)
    );
    o
}

/// The events of a recording, in order, as `stackpick state REC --events` prints them.
pub fn events_of(rec: &Path) -> Vec<serde_json::Value> {
    String::from_utf8(ok(&["state", rec.to_str().unwrap(), "--events"]).stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

pub fn json_of(o: &Output) -> serde_json::Value {
    serde_json::from_slice(&o.stdout).expect("stdout is one JSON object")
}

/// A run's config for the pipeline's mechanics: wall 1 of seed 11, the rack as the scene says
/// and boxes vanishing (the warehouse rack and its pulls, the default, are the demo's test and
/// the twin's).
pub fn config(dir: &Path, orders: &str) -> PathBuf {
    // Boxes vanish: `pull_m_s = 0` in the `[robot]` table (the caller's, if it brings one).
    let robot = if orders.contains("[robot]\n") {
        orders.replacen("[robot]\n", "[robot]\npull_m_s = 0.0\n", 1)
    } else {
        format!("[robot]\npull_m_s = 0.0\n{orders}")
    };
    let p = dir.join("rack.toml");
    fs::write(
        &p,
        format!(
            "[rack]\nseed = 11\nindex = 1\nvariation = \"none\"\n[camera]\nwidth = 1280\nheight = 720\n[stages]\nmembers = [\"statics\", \"twin\"]\n[record]\npath = \"{}\"\n{robot}",
            dir.join("run.mcap").display()
        ),
    )
    .unwrap();
    p
}

/// [`config`] with a camera that holds still: every frame of the same rack is the same
/// picture. A retry after a crash shoots a new frame; with the default jitter (±1 cm, ±0.2°)
/// the learned segmenter's faces move by a pixel or so and its plan may differ, which a
/// retry is entitled to (it decides afresh) but which would hide what a crash test checks.
pub fn config_still(dir: &Path, orders: &str) -> PathBuf {
    let p = config(dir, orders);
    let text = fs::read_to_string(&p).unwrap();
    fs::write(
        &p,
        text.replace(
            "height = 720\n",
            "height = 720\njitter_m = 0.0\njitter_rad = 0.0\n",
        ),
    )
    .unwrap();
    p
}

/// What a rerun `.rrd` file holds: for each entity path, the text of its chunks (the chunk
/// tables as rerun prints them: components, labels, values). Decoded with rerun's own decoder.
pub fn rrd_entities(path: &Path) -> BTreeMap<String, Vec<String>> {
    let f = std::io::BufReader::new(fs::File::open(path).expect("the .rrd file exists"));
    let mut out: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for msg in re_log_encoding::DecoderApp::decode_lazy(f) {
        let msg = msg.expect("a valid rrd message");
        if let re_log_types::LogMsg::ArrowMsg(_, a) = msg {
            let chunk = re_chunk::Chunk::from_arrow_msg(&a).expect("a valid chunk");
            let path = chunk.entity_path().to_string();
            out.entry(path.trim_start_matches('/').to_owned())
                .or_default()
                .push(format!("{chunk}"));
        }
    }
    out
}
