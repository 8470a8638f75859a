//! The pipeline as real processes on iceoryx2 (each run in its own iceoryx2 prefix): same
//! outcomes as in process, a stage killed with SIGKILL mid-order, SIGTERM shutdown.

mod common;

use common::*;
use std::collections::BTreeMap;
use std::fs;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Box 13 (the top box: direct), box 4 (box 9 rests on it: set-asides), a box that is not
/// there, and a box by pixel (bottom row).
const ORDERS: &str = "[[orders]]\nid = 1\ntargets = [13]\n[[orders]]\nid = 2\ntargets = [4]\n[[orders]]\nid = 3\ntargets = [99]\n[[orders]]\nid = 4\npixels = [[640, 600]]\n";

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
        // The rack logs one step per box, the twin one check per step: key those by both.
        let t = if t == "rack_step" {
            format!("rack_step:{}:{}", e["body"]["box"], e["body"]["accepted"])
        } else if t == "pick_checked" {
            format!("pick_checked:{}:{}", e["body"]["step"], e["body"]["box"])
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
        #[allow(unsafe_code)]
        // SAFETY: kill(2) with the child's pid and SIGTERM touches no memory of ours.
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
    // Every stage started once (the seven nodes); every event of an order once.
    let counts = event_counts(&b.path().join("run.mcap"));
    assert_eq!(counts[&(0, 0, "stage_ready".to_owned())], 7);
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
        config_still(clean.path(), ORDERS).to_str().unwrap(),
        "--in-process",
        "--json",
    ]));
    // Over processes each of three stages; in process (threads) one: the same supervisor.
    for (stage, threads) in [
        ("classify", false),
        ("segment", false),
        ("execute", false),
        ("twin", false),
        ("plan", true),
        ("twin", true),
    ] {
        let cfg = config_still(tmp.path(), ORDERS);
        let mut args = vec![
            "run",
            "--config",
            cfg.to_str().unwrap(),
            "--kill-stage",
            stage,
            "--kill-at-order",
            "2",
            "--json",
        ];
        if threads {
            args.push("--in-process");
        }
        let v = json_of(&ok(&args));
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
        // The stage starts: the 7 nodes, plus the restarted one (the twin's caller, execute,
        // waiting on it for a reply, is restarted with it).
        let restarted = if stage == "twin" { 2 } else { 1 };
        assert_eq!(counts[&(0, 0, "stage_ready".to_owned())], 7 + restarted);
        // The twin checked every step the rack carried out, once: nothing checked twice, no
        // step of the retry unchecked.
        let steps: usize = counts
            .iter()
            .filter(|((o, _, t), _)| *o > 0 && t.starts_with("rack_step:") && t.ends_with(":true"))
            .map(|(_, n)| n)
            .sum();
        let checks: usize = counts
            .iter()
            .filter(|((o, _, t), _)| *o > 0 && t.starts_with("pick_checked:"))
            .map(|(_, n)| n)
            .sum();
        assert_eq!(checks, steps, "{stage}: {counts:?}");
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

/// `bench twin` reports the figures the issue names, consistent with each other and with its
/// list of alarms and surprises; without the check only the run without it; no orders is
/// refused by name.
#[test]
fn the_twin_benchmark_reports_its_figures() {
    let d = tempfile::tempdir().unwrap();
    let list = d.path().join("alarms.jsonl");
    let v = json_of(&ok(&[
        "bench",
        "twin",
        "--orders",
        "4",
        "--seed",
        "31",
        "--segmenter",
        "sim-truth",
        "--alarms",
        list.to_str().unwrap(),
        "--json",
    ]));
    for k in [
        "orders",
        "steps",
        "surprises",
        "caught",
        "false_alarms",
        "false_alarm_rate",
        "fallen_per_1000_with_check",
        "fallen_per_1000_without_check",
        "check_ms_p50",
        "check_ms_p99",
    ] {
        assert!(!v[k].is_null(), "{k} missing: {v}");
    }
    let n = |k: &str| v[k].as_u64().unwrap();
    assert_eq!(n("orders"), 4);
    assert!(n("steps") > 0 && n("caught") <= n("surprises"), "{v}");
    let rate = v["false_alarm_rate"].as_f64().unwrap();
    assert!((rate - n("false_alarms") as f64 / n("steps") as f64).abs() < 1e-12);
    let (p50, p99) = (
        v["check_ms_p50"].as_f64().unwrap(),
        v["check_ms_p99"].as_f64().unwrap(),
    );
    assert!(0.0 < p50 && p50 <= p99, "{v}");
    // One line per step that alarmed (caught, false, refused before) or surprised uncaught.
    let lines = fs::read_to_string(&list).unwrap().lines().count() as u64;
    assert_eq!(
        lines,
        n("false_alarms") + n("refused_before_a_step") + n("surprises")
    );
    let v = json_of(&ok(&[
        "bench",
        "twin",
        "--orders",
        "2",
        "--seed",
        "31",
        "--segmenter",
        "sim-truth",
        "--no-check",
        "--json",
    ]));
    assert!(
        v["caught"].is_null() && !v["fallen_per_1000_without_check"].is_null(),
        "{v}"
    );
    let o = run(&["bench", "twin", "--orders", "0"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--orders"));
}

/// The robot's face-height check on a wall where the segmenter draws two stacked boxes as one
/// face (development seed 35, order 53: the face the plan sets aside is two boxes tall): with
/// the check the pull is refused and no box leaves the shelf; without it the robot pulls the
/// lower box and the one on it falls off the shelf (the rack's ground truth, no twin check).
#[test]
fn the_face_height_check_refuses_a_face_of_two_stacked_boxes() {
    let twin = |extra: &[&str]| {
        let mut args = vec![
            "bench",
            "twin",
            "--orders",
            "300",
            "--seed",
            "35",
            "--only",
            "53",
            "--no-check",
            "--json",
        ];
        args.extend_from_slice(extra);
        json_of(&ok(&args))
    };
    let tmp = tempfile::tempdir().unwrap();
    let faces = tmp.path().join("faces.jsonl");
    let with = twin(&["--faces", faces.to_str().unwrap()]);
    assert_eq!(with["faces_too_tall_without_check"], 1, "{with}");
    assert_eq!(with["fallen_per_1000_without_check"], 0.0, "{with}");
    let tol = with["face_height_check_m"].as_f64().unwrap();
    assert!((0.03..0.1).contains(&tol), "{with}");
    // `--faces`: the refused step's face is taller than the box found at its centre by more
    // than the tolerance, and no step after it was sent.
    let lines: Vec<serde_json::Value> = fs::read_to_string(&faces)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let last = lines.last().unwrap();
    assert_eq!(last["status"], "face_too_tall", "{last}");
    let (face_h, box_h) = (
        last["face_cm"][1].as_f64().unwrap(),
        last["box_cm"][1].as_f64().unwrap(),
    );
    assert!(face_h > box_h + 100.0 * tol, "{last}");
    assert!(
        lines[..lines.len() - 1]
            .iter()
            .all(|l| l["status"] == "done"),
        "{lines:?}"
    );
    let without = twin(&["--no-face-height-check"]);
    assert_eq!(without["faces_too_tall_without_check"], 0, "{without}");
    assert!(without["face_height_check_m"].is_null(), "{without}");
    assert_eq!(
        without["fallen_per_1000_without_check"], 1000.0,
        "{without}"
    );
}

/// A box a pull turns on a corner (development seed 31, order 73: the box its lower
/// neighbour's pull leaves resting on one end turns 3.2° about the depth axis and moves
/// 0.5 cm on the front plane — a surprise by its turn alone) is drawn turned by the
/// simulated camera, and the twin sees it move in the frame after the step.
#[test]
fn a_box_a_pull_turns_is_seen_turned() {
    let tmp = tempfile::tempdir().unwrap();
    let alarms = tmp.path().join("alarms.jsonl");
    let v = json_of(&ok(&[
        "bench",
        "twin",
        "--orders",
        "300",
        "--seed",
        "31",
        "--only",
        "73",
        "--alarms",
        alarms.to_str().unwrap(),
        "--json",
    ]));
    assert_eq!(v["surprises"], 1, "{v}");
    assert_eq!(v["caught"], 1, "{v}");
    assert_eq!(v["false_alarms"], 0, "{v}");
    let lines: Vec<serde_json::Value> = fs::read_to_string(&alarms)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let s: Vec<&serde_json::Value> = lines.iter().filter(|l| l["surprise"] == true).collect();
    assert_eq!(s.len(), 1, "{lines:?}");
    let motion = &s[0]["seen_motion_cm_deg"][0];
    let (cm, deg) = (motion[1].as_f64().unwrap(), motion[2].as_f64().unwrap());
    assert!(cm < 1.0 && deg > 2.0, "{motion}: a surprise by its turn");
    let alarm = s[0]["alarm"].as_str().expect("the twin alarmed");
    assert!(alarm.contains("moved"), "{alarm}");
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
        "[robot]\ntimed = true\nspeed = 25.0\n[[orders]]\nid = 1\ntargets = [4]\n",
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
        "events/plant",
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
    // 11, bottom left, boxes stacked on it) needs set-asides, or, where the segmenter saw it
    // merged with the box on it, the robot finds no box at the merged face's centre and the
    // order stops there, safely; the box chosen by pixel (bottom row) is picked; the box that
    // is not there fails at capture (nobody can point at it), alone.
    assert!(orders[0]["set_aside"].as_array().unwrap().is_empty(), "{v}");
    assert_eq!(orders[0]["picked"].as_array().unwrap().len(), 1, "{v}");
    match orders[1]["failed"].as_str() {
        None => assert!(
            !orders[1]["set_aside"].as_array().unwrap().is_empty(),
            "{v}"
        ),
        Some(f) => assert!(
            f.starts_with("execute") && f.contains("not on the shelf"),
            "{v}"
        ),
    }
    assert!(orders[1]["picked"].as_array().unwrap().len() <= 1, "{v}");
    // The box chosen by pixel (bottom row) has a box resting on it that a pull drags out (the
    // default rack pulls boxes, and its masses differ from the twin's): picked, or refused by
    // the twin before the step (its world drops what rests on it).
    match orders[2]["failed"].as_str() {
        None => assert_eq!(orders[2]["picked"].as_array().unwrap().len(), 1, "{v}"),
        Some(f) => assert!(f.starts_with("execute: the twin refused"), "{v}"),
    }
    // The rack hides masses, centres of mass and frictions from the twin, and a pull drags
    // what rests on the pulled box by friction: a step may move a box (the rack's ground
    // truth). Every step that did is followed by the twin's alarm after it, before the order's
    // next step; and the order's summary names the boxes.
    let events = events_of(&rec);
    // The robot pulls boxes out, so the planner sets aside what a pull would drag
    // (`DRAG_SHARE`), and the recording says so for replay.
    let started = events
        .iter()
        .find(|e| e["body"]["type"] == "run_started")
        .unwrap();
    assert_eq!(
        started["body"]["drag_share"].as_f64(),
        Some(stackpick_plan::DRAG_SHARE),
        "{started}"
    );
    // ... and its budget of rehearsal simulations, which replay plans under.
    assert_eq!(
        started["body"]["max_simulations"].as_u64(),
        Some(stackpick_plan::MAX_SIMULATIONS as u64),
        "{started}"
    );
    let mut surprises = 0;
    for (i, e) in events.iter().enumerate() {
        let b = &e["body"];
        if b["type"] != "rack_step" || b["moved"].as_array().is_none_or(|m| m.is_empty()) {
            continue;
        }
        surprises += 1;
        let (order, attempt) = (&e["meta"]["order"], &e["meta"]["attempt"]);
        let later = events[i + 1..]
            .iter()
            .filter(|l| l["meta"]["order"] == *order && l["meta"]["attempt"] == *attempt);
        let mut alarmed = false;
        for l in later {
            match l["body"]["type"].as_str() {
                Some("twin_alarm") if l["body"]["before"] == false => {
                    alarmed = true;
                    break;
                }
                Some("rack_step") => break,
                _ => {}
            }
        }
        assert!(alarmed, "a step moved {} unseen: {v}", b["moved"]);
        let summary = orders.iter().find(|o| o["order"] == *order).unwrap();
        assert_eq!(summary["collapsed"], true, "{v}");
        for m in b["moved"].as_array().unwrap() {
            assert!(summary["moved"].as_array().unwrap().contains(m), "{v}");
        }
    }
    let flagged = orders.iter().filter(|o| o["collapsed"] == true).count();
    assert!(flagged <= surprises, "{v}");
    assert_eq!(flagged == 0, surprises == 0, "{v}");
    assert!(
        orders[3]["failed"].as_str().unwrap().starts_with("capture"),
        "{v}"
    );
    let rrd = d.path().join("demo.rrd");
    assert_eq!(v["rerun"], rrd.to_str().unwrap());
    let ent = rrd_entities(&rrd);
    assert!(ent.contains_key("camera/frame/faces"), "{:?}", ent.keys());
    // The twin's checks are drawn: its predicted wall (ghosts) against the one it saw.
    assert!(ent.contains_key("twin/predicted"), "{:?}", ent.keys());
    assert!(ent.contains_key("twin/observed"), "{:?}", ent.keys());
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

/// A grid wall: `cols` aligned columns of `rows` square boxes of side `side` (m), 2 cm apart,
/// box id = row × cols + column (row 0 on the shelf floor), as one scene line.
fn grid_wall(dir: &Path, cols: u32, rows: u32, side: f64) -> std::path::PathBuf {
    let gap = 0.02;
    let width = 2.6;
    let x0 = (width - (f64::from(cols) * side + f64::from(cols - 1) * gap)) / 2.0;
    let boxes: Vec<serde_json::Value> = (0..rows)
        .flat_map(|r| {
            (0..cols).map(move |c| {
                serde_json::json!({"id": r * cols + c, "x": x0 + f64::from(c) * (side + gap),
                    "y": f64::from(r) * side, "w": side, "h": side, "d": 0.4})
            })
        })
        .collect();
    let scene = serde_json::json!({"format": "stackpick.scene/1", "id": "grid", "case": 0,
        "shelf": {"width": width, "height": 2.2, "depth": 0.6, "side_walls": true},
        "friction": 0.5, "boxes": boxes, "targets": []});
    let p = dir.join("grid.jsonl");
    fs::write(&p, format!("{scene}\n")).unwrap();
    p
}

/// A run of `scene` with `orders` over one transport; its JSON and recording's events.
fn grid_run(scene: &Path, stages: &str, orders: &str, in_process: bool) -> serde_json::Value {
    let dir = scene
        .parent()
        .unwrap()
        .join(if in_process { "threads" } else { "procs" });
    fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("rack.toml");
    fs::write(
        &cfg,
        format!(
            "[rack]\nscene_file = \"{}\"\nscene_id = \"grid\"\nvariation = \"none\"\n[camera]\nwidth = 1280\nheight = 720\n[stages]\n{stages}\n[robot]\npull_m_s = 0.0\n[record]\npath = \"{}\"\n{orders}",
            scene.display(),
            dir.join("run.mcap").display()
        ),
    )
    .unwrap();
    let mut args = vec!["run", "--config", cfg.to_str().unwrap(), "--json"];
    if in_process {
        args.push("--in-process");
    }
    json_of(&ok(&args))
}

/// The wall of 110 boxes that the fixed-size messages used to cut at 96 faces (an order for
/// box 104 failed "not in frame", the next one set aside only box 93 above box 60 and
/// collapsed the wall): both transports now see every face and decide alike, and box 60
/// comes out with the four boxes above it set aside, nothing moving.
#[test]
fn a_wall_of_110_boxes_is_decided_alike_over_both_transports() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = grid_wall(tmp.path(), 11, 10, 0.2);
    let orders = "[[orders]]\nid = 1\ntargets = [104]\n[[orders]]\nid = 2\ntargets = [60]\n";
    // Ids of a generated grid, exactly: the oracle (what is under test is the messages'
    // sizes and the transports, not seeing; the learned segmenter's figures are seg-eval's).
    let stages = "segmenter = \"sim-truth\"\nmembers = [\"statics\", \"twin\"]";
    let threads = grid_run(&scene, stages, orders, true);
    let procs = grid_run(&scene, stages, orders, false);
    assert_eq!(outcomes(&threads), outcomes(&procs));
    let o = &procs["orders"];
    assert_eq!(o[0]["picked"], serde_json::json!([104]), "{procs}");
    assert_eq!(o[1]["picked"], serde_json::json!([60]), "{procs}");
    // Column 5 above box 60: rows 6–8 (box 104, row 9, went with order 1).
    let mut aside: Vec<u64> = o[1]["set_aside"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect();
    aside.sort_unstable();
    assert_eq!(aside, vec![71, 82, 93], "{procs}");
    for v in [&threads, &procs] {
        for o in v["orders"].as_array().unwrap() {
            assert_eq!(o["collapsed"], false, "{v}");
            assert!(o["failed"].is_null(), "{v}");
        }
        // 110 boxes, 1 + 4 pulled out.
        assert_eq!(v["rack"].as_array().unwrap().len(), 105);
    }
}

/// A wall of 400 boxes (20 columns of twenty 10 cm boxes) goes over both transports whole:
/// every face reaches the planner, and the same boxes come out.
#[test]
fn a_wall_of_400_boxes_is_carried_whole_over_both_transports() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = grid_wall(tmp.path(), 20, 20, 0.1);
    // The top boxes of columns 3 and 19 (row 19).
    let orders = "[[orders]]\nid = 1\ntargets = [383]\n[[orders]]\nid = 2\ntargets = [399]\n";
    // 5 cm faces: below what the learned segmenter resolves (seg-eval finds few under 10 cm),
    // and not what is under test here; the oracle gives the grid's ids.
    let stages = "segmenter = \"sim-truth\"\nassessor = \"statics\"\nplanner = \"graph-g\"";
    let threads = grid_run(&scene, stages, orders, true);
    let procs = grid_run(&scene, stages, orders, false);
    assert_eq!(outcomes(&threads), outcomes(&procs));
    let o = &procs["orders"];
    assert_eq!(o[0]["picked"], serde_json::json!([383]), "{procs}");
    assert_eq!(o[1]["picked"], serde_json::json!([399]), "{procs}");
    for v in [&threads, &procs] {
        assert_eq!(v["rack"].as_array().unwrap().len(), 398, "{v}");
    }
    // The segmenter saw all 400 faces in the first frame, over processes too.
    let rec = tmp.path().join("procs/run.mcap");
    let faces = events(&rec)
        .into_iter()
        .find(|(_, e)| e["body"]["type"] == "segmented")
        .map(|(_, e)| e["body"]["faces"].as_array().unwrap().len());
    assert_eq!(faces, Some(400));
}

/// Every event of a recording with what depends on the transport taken out (sequence numbers,
/// stamps, parents, process ids): order 0's events as a sorted list, each order's in order.
fn transport_free_events(rec: &Path) -> (Vec<String>, BTreeMap<u64, Vec<serde_json::Value>>) {
    let mut setup = Vec::new();
    let mut orders: BTreeMap<u64, Vec<serde_json::Value>> = BTreeMap::new();
    let mut all: Vec<serde_json::Value> = events(rec).into_iter().map(|(_, e)| e).collect();
    all.sort_by_key(|e| e["meta"]["seq"].as_u64().unwrap());
    for mut e in all {
        let order = e["meta"]["order"].as_u64().unwrap();
        let meta = e["meta"].as_object_mut().unwrap();
        for k in ["seq", "stamp_ns", "parents"] {
            meta.remove(k);
        }
        if let Some(b) = e["body"].as_object_mut() {
            // A process id, and the twin's check time: the machine's, not the run's.
            b.remove("pid");
            b.remove("check_ms");
        }
        if order == 0 {
            setup.push(e.to_string());
        } else {
            orders.entry(order).or_default().push(e);
        }
    }
    setup.sort();
    (setup, orders)
}

/// The same config gives the same events over both transports, field by field: the stage
/// that wrote each, its order and attempt, and its whole body (faces, verdicts, plans with
/// their reasons, the rack's steps with every box's pose).
#[test]
fn both_transports_record_the_same_events_field_by_field() {
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    let run = |dir: &Path, in_process: bool| {
        let cfg = config(dir, ORDERS);
        let mut args = vec!["run", "--config", cfg.to_str().unwrap(), "--json"];
        if in_process {
            args.push("--in-process");
        }
        json_of(&ok(&args));
        transport_free_events(&dir.join("run.mcap"))
    };
    let (threads_setup, threads) = run(a.path(), true);
    let (procs_setup, procs) = run(b.path(), false);
    // The run's settings (the scene, the camera), the rack settled, seven nodes ready.
    assert_eq!(threads_setup, procs_setup);
    assert_eq!(threads_setup.len(), 9, "{threads_setup:#?}");
    assert_eq!(threads.len(), 4);
    for (order, t) in &threads {
        let p = &procs[order];
        assert_eq!(t.len(), p.len(), "order {order}: {t:#?}\n{p:#?}");
        for (x, y) in t.iter().zip(p) {
            assert_eq!(x, y, "order {order}");
        }
    }
    // The rack logged its steps with poses in process too.
    let steps = threads[&2]
        .iter()
        .filter(|e| e["body"]["type"] == "rack_step")
        .count();
    assert!(steps >= 2, "{:#?}", threads[&2]);
}

/// `stackpick state` rebuilds the rack of a run with a crash and a retry from its recording
/// alone, and it is the rack the supervisor's plant holds at the end (the ground truth).
#[test]
fn the_rack_is_rebuilt_from_the_recording_of_a_run_with_a_crash() {
    let tmp = tempfile::tempdir().unwrap();
    let run = json_of(&ok(&[
        "run",
        "--config",
        config(tmp.path(), ORDERS).to_str().unwrap(),
        "--kill-stage",
        "execute",
        "--kill-at-order",
        "2",
        "--json",
    ]));
    assert_eq!(run["restarts"], 1);
    let rec = tmp.path().join("run.mcap");
    let s = json_of(&ok(&["state", rec.to_str().unwrap(), "--json"]));
    assert_eq!(s["poses_from"], "rack");
    let truth: BTreeMap<u64, &serde_json::Value> = run["rack"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| (b["id"].as_u64().unwrap(), b))
        .collect();
    let folded = s["boxes"].as_array().unwrap();
    assert_eq!(folded.len(), truth.len());
    for b in folded {
        let t = truth[&b["id"].as_u64().unwrap()];
        for k in ["x", "y", "w", "h", "angle_deg"] {
            let (x, y) = (b[k].as_f64().unwrap(), t[k].as_f64().unwrap());
            assert!((x - y).abs() < 1e-9, "box {}: {k} {x} vs {y}", b["id"]);
        }
    }
    // What was pulled out: the picked and the buffer, in the rack's order.
    let mut pulled: Vec<u64> = s["picked"]
        .as_array()
        .unwrap()
        .iter()
        .chain(s["buffer"].as_array().unwrap())
        .map(|v| v.as_u64().unwrap())
        .collect();
    let mut truth_pulled: Vec<u64> = run["pulled"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect();
    pulled.sort_unstable();
    truth_pulled.sort_unstable();
    assert_eq!(pulled, truth_pulled);
    assert!(!pulled.is_empty());
    // Every order has its status; order 2 finished on its second attempt.
    let orders = s["orders"].as_array().unwrap();
    assert_eq!(orders.len(), 4);
    assert_eq!(orders[1]["attempt"], 2);
    assert_eq!(orders[1]["status"], "done");
    // Mid-way (right after the rack settled) every box is still there.
    let first = events(&rec)
        .into_iter()
        .find(|(_, e)| e["body"]["type"] == "rack_settled")
        .map(|(_, e)| e["meta"]["seq"].as_u64().unwrap())
        .unwrap();
    let at = json_of(&ok(&[
        "state",
        rec.to_str().unwrap(),
        "--at",
        &first.to_string(),
        "--json",
    ]));
    assert_eq!(
        at["boxes"].as_array().unwrap().len(),
        folded.len() + pulled.len()
    );
    assert!(at["picked"].as_array().unwrap().is_empty());
}
