//! The pipeline as real processes on iceoryx2 (each run in its own iceoryx2 prefix): same
//! outcomes as in process, a stage killed with SIGKILL mid-order, SIGTERM shutdown.

mod common;

use common::*;
use std::collections::BTreeMap;
use std::fs;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const ORDERS: &str = "[[orders]]\nid = 1\ntargets = [13]\n[[orders]]\nid = 2\ntargets = [0]\n[[orders]]\nid = 3\ntargets = [99]\n[[orders]]\nid = 4\npixels = [[320, 300]]\n";

fn outcomes(v: &serde_json::Value) -> Vec<(u64, String, String, String)> {
    v["orders"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| {
            (
                o["order"].as_u64().unwrap(),
                o["picked"].to_string(),
                o["set_aside"].to_string(),
                // The stage that failed, not the message (frame numbers move with a retry).
                o["failed"]
                    .as_str()
                    .map(|f| f.split(':').next().unwrap_or("").to_owned())
                    .unwrap_or_default(),
            )
        })
        .collect()
}

/// Events of a recording counted by (order, attempt, type), read through `replay`'s reader
/// (the independent reader is exercised in `pipeline.rs`).
fn event_counts(rec: &Path) -> BTreeMap<(u64, u64, String), usize> {
    let bytes = fs::read(rec).unwrap();
    let mut out = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if !m.channel.topic.starts_with("/events/") {
            continue;
        }
        let e: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        let t = e["body"]["type"].as_str().unwrap();
        // The rack logs one step per box: key those by box.
        let t = if t == "rack_step" {
            format!("rack_step:{}:{}", e["body"]["box"], e["body"]["accepted"])
        } else {
            t.to_owned()
        };
        let k = (
            e["meta"]["order"].as_u64().unwrap(),
            e["meta"]["attempt"].as_u64().unwrap(),
            t,
        );
        *out.entry(k).or_default() += 1;
    }
    out
}

/// Starts `run --config cfg` (recording into `dir`) and returns once its recording exists.
fn start_recording(cfg: &Path, dir: &Path) -> std::process::Child {
    let child = bin()
        .current_dir(root())
        .args(["run", "--config", cfg.to_str().unwrap(), "--json"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let partial = dir.join("run.mcap.partial");
    let t = Instant::now();
    while !partial.exists() && t.elapsed() < Duration::from_secs(30) {
        std::thread::sleep(Duration::from_millis(20));
    }
    child
}

#[test]
fn processes_decide_as_the_in_process_pipeline_does() {
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    let inproc = json_of(&ok(&[
        "run",
        "--config",
        config(a.path(), ORDERS).to_str().unwrap(),
        "--in-process",
        "--json",
    ]));
    let procs = json_of(&ok(&[
        "run",
        "--config",
        config(b.path(), ORDERS).to_str().unwrap(),
        "--json",
    ]));
    assert_eq!(procs["transport"], "iceoryx2");
    assert_eq!(inproc["transport"], "crossbeam");
    assert_eq!(outcomes(&inproc), outcomes(&procs));
    assert!(
        !procs["orders"][1]["set_aside"]
            .as_array()
            .unwrap()
            .is_empty()
    );
    // The process recording replays (in process) without a difference.
    let r = json_of(&ok(&[
        "replay",
        b.path().join("run.mcap").to_str().unwrap(),
        "--check",
        "--json",
    ]));
    assert_eq!(r["diffs"].as_array().unwrap().len(), 0, "{r}");
    assert_eq!(r["orders"], 4);
    // Every stage started once; every event of an order once.
    let counts = event_counts(&b.path().join("run.mcap"));
    assert_eq!(counts[&(0, 0, "stage_ready".to_owned())], 6);
    for ((order, _, t), n) in &counts {
        if *order > 0 {
            assert_eq!(*n, 1, "order {order}: {t} recorded {n} times");
        }
    }
}

#[test]
fn a_stage_killed_mid_order_is_restarted_and_the_order_completes_once() {
    let tmp = tempfile::tempdir().unwrap();
    let clean = tempfile::tempdir().unwrap();
    let baseline = json_of(&ok(&[
        "run",
        "--config",
        config(clean.path(), ORDERS).to_str().unwrap(),
        "--in-process",
        "--json",
    ]));
    for stage in ["classify", "segment", "execute"] {
        let v = json_of(&ok(&[
            "run",
            "--config",
            config(tmp.path(), ORDERS).to_str().unwrap(),
            "--kill-stage",
            stage,
            "--kill-at-order",
            "2",
            "--json",
        ]));
        assert_eq!(v["restarts"], 1, "{stage}: {v}");
        // Nothing lost: every order ends as without the crash.
        assert_eq!(outcomes(&v), outcomes(&baseline), "{stage}");
        let counts = event_counts(&tmp.path().join("run.mcap"));
        assert_eq!(
            counts.get(&(2, 2, "stage_restarted".to_owned())),
            Some(&1),
            "{stage}: {counts:?}"
        );
        // Every event exactly once; order 2 executed once (attempt 2), never by attempt 1.
        for ((order, attempt, t), n) in &counts {
            if *order > 0 {
                assert_eq!(*n, 1, "{stage}: order {order} attempt {attempt}: {t} × {n}");
            }
        }
        assert_eq!(counts.get(&(2, 2, "executed".to_owned())), Some(&1));
        assert_eq!(
            counts.get(&(2, 1, "executed".to_owned())),
            None,
            "{stage}: {counts:?}"
        );
        assert_eq!(counts.get(&(2, 2, "order_done".to_owned())), Some(&1));
        // The recording of a run with a crash replays too (its orders' last attempts).
        let r = json_of(&ok(&[
            "replay",
            tmp.path().join("run.mcap").to_str().unwrap(),
            "--check",
            "--json",
        ]));
        assert_eq!(r["diffs"].as_array().unwrap().len(), 0, "{stage}: {r}");
        // The 7 stage starts: 6, plus the restarted one.
        assert_eq!(counts[&(0, 0, "stage_ready".to_owned())], 7);
    }
}

#[test]
fn sigterm_stops_every_process_and_finalises_the_recording() {
    let tmp = tempfile::tempdir().unwrap();
    let mut orders = String::new();
    for i in 1..=40 {
        orders.push_str(&format!("[[orders]]\nid = {i}\ntargets = [{}]\n", i % 14));
    }
    let cfg = config(tmp.path(), &orders);
    let mut child = start_recording(&cfg, tmp.path());
    let rec = tmp.path().join("run.mcap.partial");
    // Let it get going, then ask it to stop.
    std::thread::sleep(Duration::from_millis(400));
    unsafe {
        libc::kill(child.id() as i32, libc::SIGTERM);
    }
    let t = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            t.elapsed() < Duration::from_secs(20),
            "did not stop within 20 s of SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    let out = child.wait_with_output().unwrap();
    assert!(status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stderr).contains("stopped by a signal"));
    // Finalised (no longer .partial) and complete: it replays.
    let done = tmp.path().join("run.mcap");
    assert!(done.exists() && !rec.exists());
    let r = json_of(&ok(&[
        "replay",
        done.to_str().unwrap(),
        "--check",
        "--json",
    ]));
    assert_eq!(r["truncated"], false);
    assert!(
        r["orders"].as_u64().unwrap() < 40,
        "stopped before the end: {r}"
    );
    // No stage process of this run is left.
    let ps = Command::new("ps").args(["-eo", "args"]).output().unwrap();
    let ps = String::from_utf8_lossy(&ps.stdout);
    assert!(
        !ps.lines()
            .any(|l| l.contains("stackpick stage") && l.contains(cfg.to_str().unwrap())),
        "stage processes left behind"
    );
}

#[test]
fn the_ipc_and_pipeline_benchmarks_run_and_report_their_figures() {
    let v = json_of(&ok(&["bench", "ipc", "--frames", "20", "--json"]));
    assert_eq!(v["received"]["iceoryx2"], 20);
    assert_eq!(v["received"]["unix_socket"], 20);
    assert!(v["iceoryx2_us"]["p99"].as_f64().unwrap() > 0.0);
    assert!(v["unix_socket_us"]["p50"].as_f64().unwrap() > 0.0);
    let v = json_of(&ok(&["bench", "pipeline", "--walls", "1", "--json"]));
    assert!(v["orders"].as_u64().unwrap() >= 1);
    assert!(v["frame_to_plan_ms"]["p50"].as_f64().unwrap() > 0.0);
    assert!(v["replay_speed_vs_recording"].as_f64().unwrap() > 0.0);
}

/// (stamp s, body) of every event of a recording, in stamp order.
fn events(rec: &Path) -> Vec<(f64, serde_json::Value)> {
    let bytes = fs::read(rec).unwrap();
    let mut out = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.topic.starts_with("/events/") {
            let e: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            out.push((e["meta"]["stamp_ns"].as_f64().unwrap() / 1e9, e));
        }
    }
    out.sort_by(|a, b| a.0.total_cmp(&b.0));
    out
}

#[test]
fn a_timed_robot_paces_the_rack_and_the_run_streams_to_rerun() {
    let d = tempfile::tempdir().unwrap();
    // 10 s a motion at 25× speed: 0.4 s each.
    let cfg = config(
        d.path(),
        "[robot]\ntimed = true\nspeed = 25.0\n[[orders]]\nid = 1\ntargets = [0]\n",
    );
    let rrd = d.path().join("run.rrd");
    let v = json_of(&ok(&[
        "run",
        "--config",
        cfg.to_str().unwrap(),
        "--rerun",
        rrd.to_str().unwrap(),
        "--json",
    ]));
    assert_eq!(v["transport"], "iceoryx2");
    let o = &v["orders"][0];
    let motions = o["picked"].as_array().unwrap().len() + o["set_aside"].as_array().unwrap().len();
    assert!(motions >= 2, "{o}");
    let ev = events(&d.path().join("run.mcap"));
    let planned = ev
        .iter()
        .find(|(_, e)| e["body"]["type"] == "planned")
        .map(|(t, _)| *t)
        .unwrap();
    let steps: Vec<f64> = ev
        .iter()
        .filter(|(_, e)| e["body"]["type"] == "rack_step" && e["body"]["accepted"] == true)
        .map(|(t, _)| *t)
        .collect();
    assert_eq!(steps.len(), motions, "the rack logs each action once");
    // Each action ends a motion after the one before it (the first after the plan).
    let mut prev = planned;
    for t in &steps {
        assert!(
            t - prev >= 0.39,
            "an action ended {:.3} s after the last",
            t - prev
        );
        prev = *t;
    }
    let ent = rrd_entities(&rrd);
    for path in [
        "camera/frame",
        "camera/frame/faces",
        "twin/boxes",
        "events/rack",
    ] {
        assert!(ent.contains_key(path), "{path} missing: {:?}", ent.keys());
    }
}

#[test]
fn the_main_job_runs_its_orders_end_to_end_and_writes_a_recording_and_a_rerun_file() {
    let d = tempfile::tempdir().unwrap();
    let rec = d.path().join("demo.mcap");
    let v = json_of(&ok(&["demo", "--record", rec.to_str().unwrap(), "--json"]));
    let orders = v["orders"].as_array().unwrap();
    assert_eq!(orders.len(), 4, "{v}");
    // The top box comes out directly; the generator's first target (box 0 of wall 1 of seed
    // 11, bottom left, two boxes stacked on it) needs set-asides; the box chosen by pixel
    // (bottom row) is picked; the box that is not there fails at segmentation, alone.
    assert!(orders[0]["set_aside"].as_array().unwrap().is_empty(), "{v}");
    assert_eq!(orders[0]["picked"].as_array().unwrap().len(), 1, "{v}");
    assert!(orders[1]["failed"].is_null(), "{v}");
    assert!(
        !orders[1]["set_aside"].as_array().unwrap().is_empty(),
        "{v}"
    );
    assert!(orders[2]["failed"].is_null(), "{v}");
    assert_eq!(orders[2]["picked"].as_array().unwrap().len(), 1, "{v}");
    assert!(orders.iter().all(|o| o["collapsed"] != true), "{v}");
    assert!(
        orders[3]["failed"].as_str().unwrap().starts_with("segment"),
        "{v}"
    );
    let rrd = d.path().join("demo.rrd");
    assert_eq!(v["rerun"], rrd.to_str().unwrap());
    let ent = rrd_entities(&rrd);
    assert!(ent.contains_key("camera/frame/faces"), "{:?}", ent.keys());
    let r = json_of(&ok(&["replay", rec.to_str().unwrap(), "--check", "--json"]));
    assert_eq!(r["diffs"].as_array().unwrap().len(), 0, "{r}");
    assert_eq!(r["orders"], 4);
}

#[test]
fn a_stop_during_a_robot_motion_still_logs_the_action_the_rack_took() {
    let d = tempfile::tempdir().unwrap();
    // One direct pick whose motion takes 20 s (10 s at half speed); the stop comes in it.
    let cfg = config(
        d.path(),
        "[robot]\ntimed = true\nspeed = 0.5\n[[orders]]\nid = 1\ntargets = [13]\n",
    );
    let child = start_recording(&cfg, d.path());
    // Deciding takes well under a second; the motion runs from then for 20 s.
    std::thread::sleep(Duration::from_secs(5));
    unsafe {
        libc::kill(child.id() as i32, libc::SIGTERM);
    }
    let stop = Instant::now();
    let out = child.wait_with_output().unwrap();
    // The stage waiting on the robot heard the stop too (not killed after the 5 s grace).
    assert!(
        stop.elapsed() < Duration::from_secs(4),
        "took {:?} to stop",
        stop.elapsed()
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let ev = events(&d.path().join("run.mcap"));
    let steps: Vec<_> = ev
        .iter()
        .filter(|(_, e)| e["body"]["type"] == "rack_step")
        .collect();
    assert_eq!(steps.len(), 1, "{steps:?}");
    assert_eq!(steps[0].1["body"]["box"], 13);
    assert_eq!(steps[0].1["body"]["accepted"], true);
    assert!(ev.iter().all(|(_, e)| e["body"]["type"] != "order_done"));
}
