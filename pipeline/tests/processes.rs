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

/// A run being watched: the child, and its events as they are recorded.
struct Watched {
    child: std::process::Child,
    events: std::sync::mpsc::Receiver<serde_json::Value>,
    stderr: std::thread::JoinHandle<String>,
}

/// Starts `run --config cfg` with its recorded events logged to stderr
/// (`RUST_LOG=stackpick::event=debug`), read line by line as they come; the rack's "motion
/// started" traces (`stackpick::robot`) come as events of type `motion_started`.
fn start_watched(cfg: &Path) -> Watched {
    let mut child = bin()
        .current_dir(root())
        .env(
            "RUST_LOG",
            "info,stackpick::event=debug,stackpick::robot=debug",
        )
        .args(["run", "--config", cfg.to_str().unwrap(), "--json"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (tx, events) = std::sync::mpsc::channel();
    let err = child.stderr.take().unwrap();
    let stderr = std::thread::spawn(move || {
        use std::io::BufRead;
        let mut all = String::new();
        for line in std::io::BufReader::new(err).lines() {
            let line = line.unwrap_or_default();
            // `… DEBUG stackpick::event: {json}` (perhaps with colour codes around the target).
            if let (Some(at), Some(brace)) = (line.find("stackpick::event"), line.find("{\"meta\""))
                && brace > at
                && let Ok(v) = serde_json::from_str::<serde_json::Value>(&line[brace..])
            {
                let _ = tx.send(v);
            }
            if line.contains("stackpick::robot") && line.contains("motion started") {
                let _ = tx.send(serde_json::json!({"body": {"type": "motion_started"}}));
            }
            all.push_str(&line);
            all.push('\n');
        }
        all
    });
    Watched {
        child,
        events,
        stderr,
    }
}

impl Watched {
    /// Blocks until an event of this type is recorded (a minute at most: a dead run fails here).
    fn wait_for(&self, kind: &str) -> serde_json::Value {
        loop {
            let e = self
                .events
                .recv_timeout(Duration::from_secs(60))
                .unwrap_or_else(|_| panic!("no {kind} event within a minute"));
            if e["body"]["type"] == kind {
                return e;
            }
        }
    }

    fn stop(&self) {
        unsafe {
            libc::kill(self.child.id() as i32, libc::SIGTERM);
        }
    }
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
    let w = start_watched(&cfg);
    let rec = tmp.path().join("run.mcap.partial");
    // Once the first order is done, ask it to stop.
    w.wait_for("order_done");
    assert!(rec.exists(), "recording while running");
    w.stop();
    let Watched {
        mut child, stderr, ..
    } = w;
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
    let err = stderr.join().unwrap();
    assert!(status.success(), "{err}");
    assert!(err.contains("stopped by a signal"), "{err}");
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
    let f = |k: &str, q: &str| v[k][q].as_f64().unwrap();
    // Quantiles in order, from a positive sample, and the ratio is the one of the medians.
    for k in ["iceoryx2_us", "unix_socket_us"] {
        assert!(0.0 < f(k, "p50") && f(k, "p50") <= f(k, "p99") && f(k, "p99") <= f(k, "max"));
    }
    let ratio = f("unix_socket_us", "p50") / f("iceoryx2_us", "p50");
    assert!((v["ratio_p50"].as_f64().unwrap() - ratio).abs() < 1e-9 * ratio);
    // The frame sent is the 1280 x 720 RGB one.
    assert_eq!(v["frame"]["bytes"], 1280 * 720 * 3);
    let v = json_of(&ok(&["bench", "pipeline", "--walls", "1", "--json"]));
    let f = |k: &str, q: &str| v[k][q].as_f64().unwrap();
    assert_eq!(v["walls"], 1);
    assert!(v["orders"].as_u64().unwrap() >= 1);
    let p = "frame_to_plan_ms";
    assert!(0.0 < f(p, "p50") && f(p, "p50") <= f(p, "p99") && f(p, "p99") <= f(p, "max"));
    // The speed-ups are the ratios of the times reported beside them.
    let (rec, rep) = (
        v["recorded_s"].as_f64().unwrap(),
        v["replay_s"].as_f64().unwrap(),
    );
    let speed = v["replay_speed_vs_recording"].as_f64().unwrap();
    assert!(rec > 0.0 && rep > 0.0 && (speed - rec / rep).abs() < 1e-9 * speed);
    let robot = v["robot_time_s"].as_f64().unwrap();
    let vs_robot = v["replay_speed_vs_robot_time"].as_f64().unwrap();
    assert!(robot > 0.0 && (vs_robot - robot / rep).abs() < 1e-9 * vs_robot);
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
    let w = start_watched(&cfg);
    // The rack has started the one motion, which takes 20 s: stop in it.
    w.wait_for("motion_started");
    w.stop();
    let stop = Instant::now();
    let Watched { child, stderr, .. } = w;
    let out = child.wait_with_output().unwrap();
    let err = stderr.join().unwrap();
    // The stage waiting on the robot heard the stop too (not killed after the 5 s grace).
    assert!(
        stop.elapsed() < Duration::from_secs(4),
        "took {:?} to stop",
        stop.elapsed()
    );
    assert!(out.status.success(), "{err}");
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

/// A wall beyond what the stage messages carry (110 boxes: 11 aligned columns of ten 20 cm
/// boxes on a 2.6 m shelf; a frame's faces message holds 96) is refused over processes before
/// anything starts, naming the limit, instead of being cut; in process the same order runs.
#[test]
fn a_wall_beyond_the_messages_capacity_is_refused_over_processes_not_cut() {
    let tmp = tempfile::tempdir().unwrap();
    let mut boxes = Vec::new();
    for c in 0..11 {
        for r in 0..10 {
            boxes.push(format!(
                "{{\"id\":{},\"x\":{:.3},\"y\":{:.3},\"w\":0.2,\"h\":0.2,\"d\":0.4}}",
                c * 10 + r,
                0.03 + 0.235 * c as f64,
                0.2 * r as f64
            ));
        }
    }
    let scene = format!(
        "{{\"format\":\"stackpick.scene/1\",\"id\":\"columns-110\",\"case\":0,\"shelf\":{{\"width\":2.6,\"height\":2.3,\"depth\":0.6,\"side_walls\":true}},\"friction\":0.5,\"boxes\":[{}],\"targets\":[]}}\n",
        boxes.join(",")
    );
    let scenes = tmp.path().join("wall.jsonl");
    fs::write(&scenes, scene).unwrap();
    let rec = tmp.path().join("run.mcap");
    let cfg = tmp.path().join("rack.toml");
    fs::write(
        &cfg,
        format!(
            "[rack]\nscene_file = \"{}\"\n[camera]\nwidth = 640\nheight = 360\n[stages]\nmembers = [\"statics\"]\n[record]\npath = \"{}\"\n[[orders]]\nid = 1\ntargets = [109]\n",
            scenes.display(),
            rec.display()
        ),
    )
    .unwrap();
    let o = run(&["run", "--config", cfg.to_str().unwrap()]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("110 boxes") && err.contains("MAX_FACES") && err.contains("96"),
        "{err}"
    );
    assert!(!rec.exists() && !tmp.path().join("run.mcap.partial").exists());
    // In process: the top box of the last column is picked directly.
    let v = json_of(&ok(&[
        "run",
        "--config",
        cfg.to_str().unwrap(),
        "--in-process",
        "--json",
    ]));
    assert_eq!(v["orders"][0]["picked"], serde_json::json!([109]), "{v}");
}
