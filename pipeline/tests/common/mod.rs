//! What the pipeline's integration tests share: the binary run from the repository root, and
//! a small run config on generated wall 1 of seed 11.
#![allow(dead_code)]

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

pub fn json_of(o: &Output) -> serde_json::Value {
    serde_json::from_slice(&o.stdout).expect("stdout is one JSON object")
}

pub fn config(dir: &Path, orders: &str) -> PathBuf {
    let p = dir.join("rack.toml");
    fs::write(
        &p,
        format!(
            "[rack]\nseed = 11\nindex = 1\n[camera]\nwidth = 640\nheight = 360\n[stages]\nmembers = [\"statics\", \"twin\"]\n[record]\npath = \"{}\"\n{orders}",
            dir.join("run.mcap").display()
        ),
    )
    .unwrap();
    p
}
