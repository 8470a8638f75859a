//! The pipeline end to end (in process): runs on the simulated rack, golden recordings
//! replayed as regression tests, an independent MCAP reader, and bad input.

mod common;

use common::*;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

const GOLDEN: [&str; 3] = ["direct", "set-aside", "multi-target"];

#[test]
fn golden_recordings_replay_without_a_difference() {
    for g in GOLDEN {
        let path = format!("recordings/{g}.mcap");
        let v = json_of(&ok(&["replay", &path, "--check", "--json"]));
        assert_eq!(v["orders"], 1, "{g}: {v}");
        assert!(v["decisions"].as_u64().unwrap() >= 4, "{g}: {v}");
        assert_eq!(v["diffs"].as_array().unwrap().len(), 0, "{g}: {v}");
        assert_eq!(v["truncated"], false);
    }
}

#[test]
fn the_goldens_show_what_they_are_named_for() {
    let fold = |g: &str| -> serde_json::Value {
        let tmp = tempfile::tempdir().unwrap();
        let rec = tmp.path().join("r.mcap");
        let v = json_of(&ok(&[
            "run",
            "--config",
            &format!("recordings/{g}.toml"),
            "--record",
            rec.to_str().unwrap(),
            "--json",
        ]));
        v["orders"][0].clone()
    };
    let d = fold("direct");
    assert_eq!(d["stable"], true);
    assert!(d["set_aside"].as_array().unwrap().is_empty());
    let s = fold("set-aside");
    assert_eq!(s["stable"], false);
    assert!(!s["set_aside"].as_array().unwrap().is_empty());
    assert_eq!(s["collapsed"], false);
    let m = fold("multi-target");
    assert_eq!(m["picked"].as_array().unwrap().len(), 2);
}

#[test]
fn a_replay_names_the_order_and_stage_that_changed() {
    let o = run(&[
        "replay",
        "recordings/set-aside.mcap",
        "--check",
        "--planner",
        "graph-g",
    ]);
    assert!(!o.status.success());
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("order 1 · stage plan differs"), "{out}");
    assert!(out.contains("plan.planner: \"min\" → \"graph-g\""), "{out}");
}

fn python_mcap() -> Option<PathBuf> {
    // The independent reader: the PyPI `mcap` package, installed next to the build.
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("pymcap");
    if !dir.join("mcap").exists() {
        let st = Command::new("python3")
            .args([
                "-m",
                "pip",
                "install",
                "--quiet",
                "--disable-pip-version-check",
                "--target",
            ])
            .arg(&dir)
            .arg("mcap==1.2.2")
            .status()
            .ok()?;
        if !st.success() {
            return None;
        }
    }
    Some(dir)
}

#[test]
fn recordings_open_with_an_independent_reader() {
    let dir = python_mcap().expect("pip install mcap (PyPI) for the independent reader");
    let script = r#"
import json, sys
from mcap.reader import make_reader
with open(sys.argv[1], 'rb') as f:
    r = make_reader(f)
    s = r.get_summary()
    chans = {c.topic: (c.message_encoding, s.schemas[c.schema_id].name) for c in s.channels.values()}
    types = []
    for schema, channel, message in r.iter_messages():
        if channel.topic.startswith('/events/'):
            types.append(json.loads(message.data)['body']['type'])
    print(json.dumps({"channels": chans, "types": types}))
"#;
    for g in GOLDEN {
        let o = Command::new("python3")
            .env("PYTHONPATH", &dir)
            .arg("-c")
            .arg(script)
            .arg(root().join(format!("recordings/{g}.mcap")))
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        let ch = &v["channels"];
        assert_eq!(ch["/rack/frame"][0], "protobuf");
        assert_eq!(ch["/rack/frame"][1], "foxglove.RawImage");
        assert_eq!(ch["/complement/image"][1], "foxglove.RawImage");
        assert_eq!(ch["/events/plan"][0], "json");
        let types: Vec<&str> = v["types"]
            .as_array()
            .unwrap()
            .iter()
            .map(|t| t.as_str().unwrap())
            .collect();
        for t in [
            "run_started",
            "order_received",
            "frame_captured",
            "segmented",
            "complement_made",
            "classified",
            "planned",
            "executed",
            "order_done",
        ] {
            assert_eq!(
                types.iter().filter(|x| **x == t).count(),
                1,
                "{g}: {t} in {types:?}"
            );
        }
    }
}

#[test]
fn an_order_for_a_missing_box_fails_alone_and_is_recorded() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = config(
        tmp.path(),
        "[[orders]]\nid = 1\ntargets = [13]\n[[orders]]\nid = 2\ntargets = [99]\n[[orders]]\nid = 3\npixels = [[640, 600]]\n[[orders]]\nid = 4\npixels = [[2, 2]]\n",
    );
    let v = json_of(&ok(&["run", "--config", cfg.to_str().unwrap(), "--json"]));
    let orders = v["orders"].as_array().unwrap();
    assert_eq!(orders.len(), 4);
    assert!(orders[0]["failed"].is_null());
    assert_eq!(orders[0]["picked"], serde_json::json!([13]));
    let f = orders[1]["failed"].as_str().unwrap();
    // The rack's warehouse system cannot point at a box it does not hold.
    assert!(
        f.contains("capture") && f.contains("99") && f.contains("not on the shelf"),
        "{f}"
    );
    // The next order still runs: through every decision to the robot. The pixel falls on
    // rack box 2 (bottom row), which the oracle's faces pick directly (`targets = [2]` with
    // `segmenter = "sim-truth"`), and so must the learned segmenter's. (An earlier model saw
    // two boxes here as one face, and the twin then refused the pick.)
    assert!(orders[2]["failed"].is_null(), "{}", orders[2]);
    assert_eq!(orders[2]["picked"], serde_json::json!([2]), "{}", orders[2]);
    let f = orders[3]["failed"].as_str().unwrap();
    assert!(
        f.contains("pixel (2, 2)") && f.contains("shows no box"),
        "{f}"
    );
    // The recording replays, failures included.
    let rec = tmp.path().join("run.mcap");
    let r = json_of(&ok(&["replay", rec.to_str().unwrap(), "--check", "--json"]));
    assert_eq!(r["orders"], 4);
    assert_eq!(r["diffs"].as_array().unwrap().len(), 0, "{r}");
}

/// The pixel check (on by default since session 19), with a camera whose frames carry sensor
/// noise and auto exposure (`[camera] noise = 3`, `exposure = 0.05`): the run's camera says
/// both, every `pick_checked` says the pixel check it was made with (the committed settings,
/// exposure matched), and `replay --check` redoes each check with it on the recorded frames —
/// no difference (the gains and the threshold read off the frames, the regions no face
/// explains, as recorded). With `[twin] pixel_check = false` the events carry no such field,
/// as the recordings made before it. A noise or an exposure out of range is refused, naming
/// the key.
/// (Whether the check leaves anything out on this wall is not asserted; what it leaves out
/// is `stackpick-watch`'s unit tests, on drawn frames.)
#[test]
fn the_pixel_check_is_recorded_and_replayed() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = config(
        tmp.path(),
        "[twin]\nplan_exposure = true\n[[orders]]\nid = 1\ntargets = [13]\n",
    );
    let text = fs::read_to_string(&cfg).unwrap();
    fs::write(
        &cfg,
        text.replace(
            "height = 720\n",
            "height = 720\nnoise = 3.0\nexposure = 0.05\n",
        ),
    )
    .unwrap();
    ok(&["run", "--config", cfg.to_str().unwrap()]);
    let rec = tmp.path().join("run.mcap");
    let events = events_of(&rec);
    let started = events
        .iter()
        .find(|e| e["body"]["type"] == "run_started")
        .expect("a run_started event");
    assert_eq!(started["body"]["camera"]["noise"], 3.0, "{started}");
    assert_eq!(started["body"]["camera"]["exposure"], 0.05, "{started}");
    // Every check of a recording says the pixel check it was made with.
    let all_made_with = |events: &[serde_json::Value], pixel_check: serde_json::Value| {
        let checks: Vec<&serde_json::Value> = events
            .iter()
            .filter(|e| e["body"]["type"] == "pick_checked")
            .collect();
        assert!(!checks.is_empty(), "the twin checked no step");
        for c in checks {
            assert_eq!(c["body"]["pixel_check"], pixel_check, "{c}");
        }
    };
    all_made_with(
        &events,
        serde_json::json!({"delta": 8, "at_most": 0.5, "vacated_left_out": true,
            "unexplained": {"erode_px": 2, "min_px": 25}, "match_exposure": true,
            "turn_deg": 1.8, "creep_m": 0.009, "depth_m": null, "combined_sigmas": null}),
    );
    // The twin saw its frames at the plan's frame's exposure (replay redoes that from the
    // recorded plan frame).
    let plan_exposure = |events: &[serde_json::Value]| -> Vec<serde_json::Value> {
        events
            .iter()
            .filter(|e| e["body"]["type"] == "pick_checked")
            .map(|e| e["body"]["plan_exposure"].clone())
            .collect()
    };
    assert!(plan_exposure(&events).iter().all(|p| p == true));
    let r = json_of(&ok(&["replay", rec.to_str().unwrap(), "--check", "--json"]));
    assert_eq!(r["diffs"].as_array().unwrap().len(), 0, "{r}");
    // Off: no field.
    let off = tmp.path().join("off");
    fs::create_dir_all(&off).unwrap();
    let cfg = config(
        &off,
        "[twin]\npixel_check = false\n[[orders]]\nid = 1\ntargets = [13]\n",
    );
    ok(&["run", "--config", cfg.to_str().unwrap()]);
    let events = ok(&["state", off.join("run.mcap").to_str().unwrap(), "--events"]);
    let text = String::from_utf8(events.stdout).unwrap();
    assert!(text.contains("pick_checked") && !text.contains("pixel_check"));
    // The pixel check without its search for change no face explains.
    let part = tmp.path().join("part");
    fs::create_dir_all(&part).unwrap();
    let cfg_part = config(
        &part,
        "[twin]\nunexplained = false\nmatch_exposure = false\nturn_check = false\ncreep_check = false\n[[orders]]\nid = 1\ntargets = [13]\n",
    );
    ok(&["run", "--config", cfg_part.to_str().unwrap()]);
    let part_events = events_of(&part.join("run.mcap"));
    assert!(
        plan_exposure(&part_events)
            .iter()
            .all(serde_json::Value::is_null)
    );
    all_made_with(
        &part_events,
        serde_json::json!({"delta": 8, "at_most": 0.5, "vacated_left_out": true,
            "unexplained": null, "match_exposure": false, "turn_deg": null, "creep_m": null,
            "depth_m": null, "combined_sigmas": null}),
    );
    let good = fs::read_to_string(&cfg).unwrap();
    for (line, key, value) in [
        ("noise = 99.0", "[camera] noise", "99"),
        ("exposure = 0.5", "[camera] exposure", "0.5"),
    ] {
        let bad = good.replace("height = 720\n", &format!("height = 720\n{line}\n"));
        refused_naming(&cfg, &bad, &[key, value]);
    }
}

/// `run --config CFG` with CFG holding `text` fails, and its error names each of `says`.
fn refused_naming(cfg: &Path, text: &str, says: &[&str]) {
    fs::write(cfg, text).unwrap();
    let o = run(&["run", "--config", cfg.to_str().unwrap()]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(says.iter().all(|s| err.contains(s)), "{says:?}: {err}");
}

/// An RGB-D camera (`[camera] depth = true`): every frame of the run is recorded with its
/// depth image on `/rack/depth` (`16UC1`, millimetres, the frame's size, one per frame), every
/// reading lies between the rack's front and its back wall (2.6–3.25 m from a camera 2.6 m
/// out, give or take 6 × the noise there: 2.4–3.4 m),
/// every `pick_checked` says the depth check it was made with, and `replay --check` redoes
/// each check on the recorded frames and depth images — no difference. Depth settings without
/// a depth camera, or out of range, are refused naming the key.
#[test]
fn an_rgbd_camera_records_its_depth_and_the_twin_reads_it() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = config(tmp.path(), "[[orders]]\nid = 1\ntargets = [13]\n");
    let good = fs::read_to_string(&cfg)
        .unwrap()
        .replace("height = 720\n", "height = 720\ndepth = true\n");
    fs::write(&cfg, &good).unwrap();
    ok(&["run", "--config", cfg.to_str().unwrap()]);
    let rec = tmp.path().join("run.mcap");
    let bytes = fs::read(&rec).unwrap();
    let (mut frames, mut depths) = (Vec::new(), Vec::new());
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        match m.channel.topic.as_str() {
            "/rack/frame" => frames.push(m.sequence),
            "/rack/depth" => {
                depths.push(m.sequence);
                assert_eq!(m.channel.schema.as_ref().unwrap().name, "foxglove.RawImage");
                // The protobuf's data field (number 6) holds the frame's 1280 × 720 u16
                // readings, and only its frame_id (number 7, "camera") comes after it.
                let data = &m.data[..];
                assert!(data.len() > 1280 * 720 * 2 + 8);
                let (rest, id) = data.split_at(data.len() - 8);
                assert_eq!(id, b"\x3a\x06camera");
                let tail = &rest[rest.len() - 1280 * 720 * 2..];
                let mm: Vec<u16> = tail
                    .chunks_exact(2)
                    .map(|c| u16::from_le_bytes([c[0], c[1]]))
                    .collect();
                // Outside the bay nothing is drawn, and nothing reads there.
                let read: Vec<u16> = mm.into_iter().filter(|&z| z > 0).collect();
                assert!(read.len() > 1280 * 720 / 4, "{} readings", read.len());
                let out = read
                    .iter()
                    .filter(|&&z| !(2400..=3400).contains(&z))
                    .count();
                assert_eq!(out, 0, "readings off the rack");
            }
            _ => {}
        }
    }
    frames.sort_unstable();
    depths.sort_unstable();
    assert!(!frames.is_empty());
    assert_eq!(frames, depths, "one depth image per frame");
    let events = events_of(&rec);
    let checks: Vec<&serde_json::Value> = events
        .iter()
        .filter(|e| e["body"]["type"] == "pick_checked")
        .collect();
    assert!(!checks.is_empty(), "the twin checked no step");
    for c in checks {
        assert_eq!(c["body"]["pixel_check"]["depth_m"], 0.01, "{c}");
        assert_eq!(c["body"]["pixel_check"]["combined_sigmas"], 2.0, "{c}");
    }
    let r = json_of(&ok(&["replay", rec.to_str().unwrap(), "--check", "--json"]));
    assert_eq!(r["diffs"].as_array().unwrap().len(), 0, "{r}");
    // rerun shows each depth image beside its frame.
    let rrd = tmp.path().join("run.rrd");
    let v = json_of(&ok(&[
        "view",
        rec.to_str().unwrap(),
        "--rerun",
        rrd.to_str().unwrap(),
        "--json",
    ]));
    assert_eq!(v["depth_images"], v["frames"], "{v}");
    assert!(rrd_entities(&rrd).contains_key("camera/depth"));
    for (line, key, value) in [
        ("depth_rms_at_1m = 0.5", "[camera] depth_rms_at_1m", "0.5"),
        ("depth_dropout = 0.9", "[camera] depth_dropout", "0.9"),
    ] {
        let bad = good.replace("depth = true\n", &format!("depth = true\n{line}\n"));
        refused_naming(&cfg, &bad, &[key, value]);
    }
    let bad = good.replace("depth = true\n", "depth_rms_at_1m = 0.002\n");
    refused_naming(&cfg, &bad, &["depth_rms_at_1m", "depth = true"]);
}

#[test]
fn cut_off_and_corrupt_recordings_are_reported_clearly() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = config(
        tmp.path(),
        "[[orders]]\nid = 1\ntargets = [13]\n[[orders]]\nid = 2\ntargets = [0]\n[[orders]]\nid = 3\ntargets = [12]\n",
    );
    ok(&["run", "--config", cfg.to_str().unwrap()]);
    let full = fs::read(tmp.path().join("run.mcap")).unwrap();
    // Cut off as a crash would leave it: everything up to the last complete chunk reads.
    let cut = tmp.path().join("cut.mcap");
    fs::write(&cut, &full[..full.len() * 7 / 10]).unwrap();
    let v = json_of(&ok(&["replay", cut.to_str().unwrap(), "--json"]));
    assert_eq!(v["truncated"], true, "{v}");
    assert!(v["orders"].as_u64().unwrap() >= 1, "{v}");
    // Not an MCAP file at all.
    let bad = tmp.path().join("bad.mcap");
    fs::write(&bad, b"this is not a recording").unwrap();
    let o = run(&["replay", bad.to_str().unwrap(), "--check"]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("bad.mcap") && err.contains("not an MCAP file"),
        "{err}"
    );
    // Garbage in the middle of a good one: 64 bytes at each tenth of the file from 30 % to
    // 70 %, so that some land inside a compressed chunk wherever the chunks fall (a single
    // spot can land in an index record, which replay does not need).
    let mut broken = full.clone();
    for k in 3..=7 {
        let at = broken.len() * k / 10;
        for b in &mut broken[at..at + 64] {
            *b = 0xA5;
        }
    }
    let p = tmp.path().join("broken.mcap");
    fs::write(&p, &broken).unwrap();
    let o = run(&["replay", p.to_str().unwrap(), "--check"]);
    assert!(
        !o.status.success(),
        "a corrupted recording must not replay as good"
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("broken.mcap"), "{err}");
}

#[test]
fn bad_configs_name_the_file_and_the_field() {
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("rack.toml");
    // Each config names where its recording would go, so "nothing half-written" is checked
    // where the run would have written.
    let rec = tmp.path().join("run.mcap");
    let record = format!("[record]\npath = \"{}\"\n", rec.display());
    let write = |body: &str| fs::write(&p, format!("{body}{record}")).unwrap();
    write("[rack]\nseed = 11\ncolour = 3\n");
    let o = run(&["run", "--config", p.to_str().unwrap()]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("rack.toml") && err.contains("colour"), "{err}");
    write("[rack]\nseed = 11\n[stages]\nnoise_m = 2.0\n");
    let err =
        String::from_utf8_lossy(&run(&["run", "--config", p.to_str().unwrap()]).stderr).to_string();
    assert!(err.contains("noise_m"), "{err}");
    write("[rack]\nseed = 11\nvariation = \"wobbly\"\n");
    let err =
        String::from_utf8_lossy(&run(&["run", "--config", p.to_str().unwrap()]).stderr).to_string();
    assert!(
        err.contains("rack.toml") && err.contains("[rack] variation") && err.contains("wobbly"),
        "{err}"
    );
    write("[rack]\nseed = 11\n[robot]\npull_m_s = -1.0\n");
    let err =
        String::from_utf8_lossy(&run(&["run", "--config", p.to_str().unwrap()]).stderr).to_string();
    assert!(err.contains("[robot] pull_m_s"), "{err}");
    write("[rack]\nseed = 11\n[[orders]]\nid = 5\n");
    let err =
        String::from_utf8_lossy(&run(&["run", "--config", p.to_str().unwrap()]).stderr).to_string();
    assert!(err.contains("orders") && err.contains("id 5"), "{err}");
    // Nothing half-written, where the recording would have been.
    assert!(!rec.exists());
    assert!(!tmp.path().join("run.mcap.partial").exists());
    assert_eq!(
        fs::read_dir(tmp.path()).unwrap().count(),
        1,
        "only the config"
    );
    // And the same config made good does write there (so the path is the one the run uses).
    write(
        "[rack]\nseed = 11\nindex = 1\n[camera]\nwidth = 1280\nheight = 720\n[stages]\nmembers = [\"statics\"]\n[[orders]]\nid = 1\ntargets = [13]\n",
    );
    ok(&["run", "--config", p.to_str().unwrap()]);
    assert!(rec.exists());
}

/// A golden's pointed pixel (where its rack pointed at the target) and its plan's set-aside and
/// picked face ids, read from the recording's events.
fn golden_pixel_and_plan(rec: &str) -> (serde_json::Value, serde_json::Value, serde_json::Value) {
    let golden = events_of(Path::new(rec));
    let body = |t: &str| {
        golden
            .iter()
            .map(|e| &e["body"])
            .find(|b| b["type"] == t)
            .unwrap()
            .clone()
    };
    let steps = body("planned")["plan"]["steps"].clone();
    let of = |kind: &str| -> serde_json::Value {
        steps
            .as_array()
            .unwrap()
            .iter()
            .filter(|s| s["kind"] == kind)
            .map(|s| s["box"].clone())
            .collect()
    };
    (
        body("frame_captured")["pointed"][0].clone(),
        of("set_aside"),
        of("pick"),
    )
}

#[test]
fn frames_from_a_recording_or_a_folder_feed_the_stages() {
    let tmp = tempfile::tempdir().unwrap();
    // The frames of a golden recording, decided again (a dry run: no robot). Its orders name
    // the box by the pixel the rack pointed at when the golden was made.
    let (pointed, set_aside, picked) = golden_pixel_and_plan("recordings/set-aside.mcap");
    let cfg = tmp.path().join("rec.toml");
    fs::write(
        &cfg,
        format!(
            "[rack]\nsource = \"recording\"\npath = \"recordings/set-aside.mcap\"\n[record]\npath = \"{}\"\n[[orders]]\nid = 1\npixels = [{pointed}]\n[[orders]]\nid = 2\npixels = [{pointed}]\n",
            tmp.path().join("a.mcap").display()
        ),
    )
    .unwrap();
    // Over the stage processes (the default) and in process: the same decisions.
    let v = json_of(&ok(&["run", "--config", cfg.to_str().unwrap(), "--json"]));
    assert_eq!(v["transport"], "iceoryx2");
    let w = json_of(&ok(&[
        "run",
        "--config",
        cfg.to_str().unwrap(),
        "--in-process",
        "--json",
    ]));
    assert_eq!(w["transport"], "crossbeam");
    for k in 0..2 {
        for field in ["picked", "set_aside", "stable"] {
            assert_eq!(
                v["orders"][k][field], w["orders"][k][field],
                "{field}: {v} {w}"
            );
        }
    }
    let f = w["orders"][1]["failed"].as_str().unwrap();
    assert!(f.contains("no more frames"), "{f}");
    // The golden's plan again, step for step (the segmenter's face ids: no rack to resolve
    // them in a dry run).
    assert_eq!(v["orders"][0]["set_aside"], set_aside, "{v}");
    assert_eq!(v["orders"][0]["picked"], picked, "{v}");
    let f = v["orders"][1]["failed"].as_str().unwrap();
    assert!(f.contains("no more frames"), "{f}");
    // PNG frames from a folder go to the learned segmenter (the default there): a blank frame
    // shows no box, so the order fails naming its target, and the run goes on to the end.
    let dir = tmp.path().join("frames");
    fs::create_dir_all(&dir).unwrap();
    image::RgbImage::new(640, 360)
        .save(dir.join("000.png"))
        .unwrap();
    let cfg = tmp.path().join("dir.toml");
    fs::write(
        &cfg,
        format!(
            "[rack]\nseed = 11\nindex = 1\nsource = \"dir\"\npath = \"{}\"\n[camera]\nwidth = 640\nheight = 360\n[record]\npath = \"{}\"\n[[orders]]\nid = 1\npixels = [[320, 180]]\n",
            dir.display(),
            tmp.path().join("b.mcap").display()
        ),
    )
    .unwrap();
    for mode in [None, Some("--in-process")] {
        let mut args = vec!["run", "--config", cfg.to_str().unwrap(), "--json"];
        args.extend(mode);
        let v = json_of(&ok(&args));
        let f = v["orders"][0]["failed"].as_str().unwrap();
        assert!(
            f.contains("pixel (320, 180)") && f.contains("shows no box"),
            "{mode:?}: {f}"
        );
    }
    // The sim-truth oracle cannot read folder frames (no instance ids): the config says so.
    let text = fs::read_to_string(&cfg).unwrap();
    let oracle = tmp.path().join("oracle.toml");
    fs::write(
        &oracle,
        text.replace("[record]", "[stages]\nsegmenter = \"sim-truth\"\n[record]"),
    )
    .unwrap();
    let o = run(&["run", "--config", oracle.to_str().unwrap()]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("oracle.toml") && err.contains("no instance ids"),
        "{err}"
    );
    // … and a pixel segmenter's orders name their boxes by pixel, not by id.
    let by_id = tmp.path().join("by-id.toml");
    fs::write(
        &by_id,
        text.replace("pixels = [[320, 180]]", "targets = [0]"),
    )
    .unwrap();
    let o = run(&["run", "--config", by_id.to_str().unwrap()]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("by-id.toml") && err.contains("pixels"),
        "{err}"
    );
    // A frame of the wrong size in the folder is refused, naming it.
    image::RgbImage::new(320, 360)
        .save(dir.join("001.png"))
        .unwrap();
    for mode in [None, Some("--in-process")] {
        let mut args = vec!["run", "--config", cfg.to_str().unwrap()];
        args.extend(mode);
        let o = run(&args);
        assert!(!o.status.success());
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            err.contains("001.png") && err.contains("320×360"),
            "{mode:?}: {err}"
        );
    }
}

#[test]
fn a_recording_becomes_a_rerun_stream_that_shows_each_decision() {
    let tmp = tempfile::tempdir().unwrap();
    let rrd = tmp.path().join("set-aside.rrd");
    let v = json_of(&ok(&[
        "view",
        "recordings/set-aside.mcap",
        "--rerun",
        rrd.to_str().unwrap(),
        "--json",
    ]));
    assert_eq!(v["frames"], 1, "{v}");
    assert_eq!(v["complements"], 1, "{v}");
    // Written under a temporary name, renamed once complete.
    assert!(!tmp.path().join("set-aside.rrd.partial").exists());
    let ent = rrd_entities(&rrd);
    for path in [
        "camera/frame",
        "camera/frame/faces",
        "complement/image",
        "twin/shelf",
        "twin/boxes",
        "classify/p_stable",
        "plan",
        "events/segment",
        "events/plan",
        "events/execute",
    ] {
        assert!(ent.contains_key(path), "{path} missing: {:?}", ent.keys());
    }
    // The faces on the frame carry the plan: the target and each set-aside box, in order
    // (numbered as the segmenter found them).
    let faces = ent["camera/frame/faces"].join("\n");
    assert!(faces.contains(" target"), "{faces}");
    assert!(faces.contains("set aside #1"), "{faces}");
    let plan = ent["plan"].join("\n");
    assert!(plan.contains("SetAside box"), "{plan}");
    // The twin's wall, in the rack's numbering (each face drawn on the box at it): first
    // every box with the target marked, then the plan's set-asides numbered, and at the end
    // the wall without the boxes the robot took (the golden sets aside 9, the one box
    // resting on the target, as the oracle's plan does — the decode sees 12 and 13 apart
    // since session 22 — then picks 4).
    let walls = ent["twin/boxes"].join("\n");
    assert!(walls.contains("[0, 1, 2, 3, 4 target, 5, 6,"), "{walls}");
    assert!(walls.contains("9 set aside #1"), "{walls}");
    assert!(!walls.contains("set aside #2"), "{walls}");
    assert!(
        walls.contains("[0, 1, 2, 3, 5, 6, 7, 8, 10, 11, 12, 13]"),
        "{walls}"
    );
}

#[test]
fn a_run_streams_to_rerun_and_a_bad_target_leaves_nothing_behind() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = config(tmp.path(), "[[orders]]\nid = 1\ntargets = [0]\n");
    let rrd = tmp.path().join("live.rrd");
    ok(&[
        "run",
        "--config",
        cfg.to_str().unwrap(),
        "--in-process",
        "--rerun",
        rrd.to_str().unwrap(),
    ]);
    let ent = rrd_entities(&rrd);
    assert!(ent.contains_key("camera/frame") && ent.contains_key("events/execute"));
    fs::remove_file(tmp.path().join("run.mcap")).unwrap();
    let o = run(&[
        "run",
        "--config",
        cfg.to_str().unwrap(),
        "--in-process",
        "--rerun",
        tmp.path().join("live.txt").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("live.txt") && err.contains(".rrd"), "{err}");
    let left: Vec<_> = fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("run.mcap") || n.starts_with("live.txt"))
        .collect();
    assert!(left.is_empty(), "{left:?}");
}

#[test]
fn a_timed_robot_takes_its_motion_times_and_replay_does_not_wait_for_them() {
    let tmp = tempfile::tempdir().unwrap();
    // 10 s a motion at 5× speed: 2 s each.
    let cfg = config(
        tmp.path(),
        "[robot]\ntimed = true\nspeed = 5.0\n[[orders]]\nid = 1\ntargets = [4]\n",
    );
    let v = json_of(&ok(&[
        "run",
        "--config",
        cfg.to_str().unwrap(),
        "--in-process",
        "--json",
    ]));
    let o = &v["orders"][0];
    let motions = o["picked"].as_array().unwrap().len() + o["set_aside"].as_array().unwrap().len();
    assert!(motions >= 2, "{o}");
    let r = json_of(&ok(&[
        "replay",
        tmp.path().join("run.mcap").to_str().unwrap(),
        "--check",
        "--json",
    ]));
    assert_eq!(r["diffs"].as_array().unwrap().len(), 0, "{r}");
    let recorded = r["recorded_s"].as_f64().unwrap();
    let waited = 2.0 * motions as f64;
    assert!(
        recorded >= waited,
        "{motions} motions of 2 s in a recording of {recorded} s"
    );
    // Replay makes the same decisions without the robot: it takes the recording's compute time,
    // not its waiting (a replay that waited would take at least `recorded`; half the waiting is
    // the margin for a slower machine).
    let replayed = r["replay_s"].as_f64().unwrap();
    assert!(
        replayed + 0.5 * waited <= recorded,
        "replay took {replayed} s of a recording of {recorded} s with {waited} s of motions"
    );
    // A speed of zero is refused with the field named.
    let bad = config(tmp.path(), "[robot]\ntimed = true\nspeed = 0.0\n");
    let o = run(&["run", "--config", bad.to_str().unwrap(), "--in-process"]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("[robot] speed"), "{err}");
}

/// Folder frames take the calibrated camera of `[camera]` (f_px, pos, yaw, pitch): the frame's
/// recorded camera is that one; half a calibration, or one for the simulated rack, is refused
/// naming the field.
#[test]
fn folder_frames_run_with_the_calibrated_camera_of_the_config() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("frames");
    fs::create_dir_all(&dir).unwrap();
    image::RgbImage::new(640, 360)
        .save(dir.join("000.png"))
        .unwrap();
    let rec = tmp.path().join("c.mcap");
    let write = |camera: &str, source: &str| {
        let cfg = tmp.path().join("c.toml");
        fs::write(
            &cfg,
            format!(
                "[rack]\nseed = 11\nindex = 1\n{source}\n[camera]\nwidth = 640\nheight = 360\n{camera}\n[record]\npath = \"{}\"\n[[orders]]\nid = 1\npixels = [[320, 180]]\n",
                rec.display()
            ),
        )
        .unwrap();
        cfg
    };
    let folder = format!("source = \"dir\"\npath = \"{}\"", dir.display());
    let cfg = write(
        "f_px = 530.5\npos = [1.25, 1.1, -2.4]\nyaw = 0.01\npitch = -0.02",
        &folder,
    );
    ok(&["run", "--config", cfg.to_str().unwrap(), "--in-process"]);
    let bytes = fs::read(&rec).unwrap();
    let mut cams = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let e: serde_json::Value = match m.channel.topic.starts_with("/events/") {
            true => serde_json::from_slice(&m.data).unwrap(),
            false => continue,
        };
        if e["body"]["type"] == "frame_captured" {
            cams.push(e["body"].clone());
        }
    }
    assert_eq!(cams.len(), 1);
    let c = &cams[0];
    assert_eq!(
        (c["f_px"].as_f64(), c["yaw"].as_f64(), c["pitch"].as_f64()),
        (Some(530.5), Some(0.01), Some(-0.02))
    );
    assert_eq!(c["cam_pos"], serde_json::json!([1.25, 1.1, -2.4]));
    for (camera, source, field) in [
        ("f_px = 530.5", folder.as_str(), "[camera] pos"),
        ("pos = [1.0, 1.0, -2.0]", folder.as_str(), "[camera] f_px"),
        (
            "f_px = 530.5\npos = [1.0, 1.0, 2.0]",
            folder.as_str(),
            "z < 0",
        ),
        (
            "f_px = 530.5\npos = [1.0, 1.0, -2.0]",
            "",
            "source = \"dir\"",
        ),
    ] {
        let cfg = write(camera, source);
        let o = run(&["run", "--config", cfg.to_str().unwrap()]);
        assert!(!o.status.success(), "{camera}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            err.contains(field) && err.contains("c.toml"),
            "{camera}: {err}"
        );
    }
}

/// People change the rack between orders (`[[disturb]]`): a box taken away is not there for
/// the next order (it fails at capture, naming it), a shoved box is where the shove put it
/// and a box put down is on the shelf, in the plant's log and in the fold of the recording;
/// a disturbance giving two actions is refused naming it.
/// The twin sees what a person did between orders: the first look of the next order differs
/// from its mirror of the last (`rack_changed`, naming the shoved box: the oracle's faces carry
/// the rack's ids), where without the shove it does not (the camera holds still).
#[test]
fn the_first_order_after_a_disturbance_sees_the_rack_changed() {
    let changed = |disturb: &str| -> Vec<serde_json::Value> {
        let tmp = tempfile::tempdir().unwrap();
        let cfg = config_still(
            tmp.path(),
            &format!(
                "[[orders]]\nid = 1\ntargets = [13]\n[[orders]]\nid = 2\ntargets = [4]\n{disturb}"
            ),
        );
        // The oracle's faces: what is under test is the twin's mirror across orders. (The
        // learned segmenter sees this 5 cm shove of a box at the shelf's edge as its right
        // edge alone moving, within its largest error: README, "The live twin".)
        let text = fs::read_to_string(&cfg).unwrap();
        fs::write(
            &cfg,
            text.replace("[stages]\n", "[stages]\nsegmenter = \"sim-truth\"\n"),
        )
        .unwrap();
        let v = json_of(&ok(&["run", "--config", cfg.to_str().unwrap(), "--json"]));
        assert!(v["orders"][0]["failed"].is_null(), "{v}");
        let rec = tmp.path().join("run.mcap");
        let events = events_of(&rec);
        // The twin's state folded from the log: its checks, and its mirror (the wall its last
        // check saw).
        let checks: Vec<&serde_json::Value> = events
            .iter()
            .filter(|e| e["body"]["type"] == "pick_checked")
            .collect();
        let st = json_of(&ok(&["state", rec.to_str().unwrap(), "--json"]));
        assert_eq!(st["twin"]["checks"], checks.len());
        assert!(!checks.is_empty());
        assert_eq!(
            st["twin"]["wall"],
            checks.last().unwrap()["body"]["observed"]
        );
        events
            .into_iter()
            .filter(|e| e["body"]["type"] == "rack_changed")
            .collect()
    };
    assert!(changed("").is_empty());
    let seen = changed("[[disturb]]\nafter_order = 1\nbox = 4\nshift = [0.05, 0.0]\n");
    assert_eq!(seen.len(), 1, "{seen:?}");
    assert_eq!(seen[0]["meta"]["order"], 2);
    let b = &seen[0]["body"];
    assert_eq!(b["moved"], serde_json::json!([4]), "{b}");
    assert!(
        (b["max_deviation_m"].as_f64().unwrap() - 0.05).abs() < 0.01,
        "{b}"
    );
}

#[test]
fn disturbances_between_orders_change_the_rack_and_are_logged() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = config(
        tmp.path(),
        "[[orders]]\nid = 1\ntargets = [13]\n[[orders]]\nid = 2\ntargets = [12]\n\
         [[disturb]]\nafter_order = 1\nbox = 12\nremove = true\n\
         [[disturb]]\nafter_order = 1\nbox = 4\nshift = [0.04, 0.0]\n\
         [[disturb]]\nafter_order = 1\nbox = 20\nadd = { x = 2.46, y = 1.394, w = 0.25, h = 0.2, d = 0.3 }\n",
    );
    let v = json_of(&ok(&["run", "--config", cfg.to_str().unwrap(), "--json"]));
    let f = v["orders"][1]["failed"].as_str().unwrap();
    assert!(
        f.starts_with("capture") && f.contains("12") && f.contains("not on the shelf"),
        "{f}"
    );
    let rec = tmp.path().join("run.mcap");
    let events = events_of(&rec);
    let disturbed: Vec<&serde_json::Value> = events
        .iter()
        .map(|e| &e["body"])
        .filter(|b| b["type"] == "rack_disturbed")
        .collect();
    assert_eq!(disturbed.len(), 3);
    assert!(disturbed.iter().all(|b| b["after_order"] == 1));
    let settled = events
        .iter()
        .map(|e| &e["body"])
        .find(|b| b["type"] == "rack_settled")
        .unwrap();
    let x_of = |boxes: &serde_json::Value, id: u64| {
        boxes
            .as_array()
            .unwrap()
            .iter()
            .find(|b| b["id"] == id)
            .map(|b| b["x"].as_f64().unwrap())
    };
    let s = json_of(&ok(&["state", rec.to_str().unwrap(), "--json"]));
    let before = x_of(&settled["boxes"], 4).unwrap();
    let after = x_of(&s["boxes"], 4).unwrap();
    assert!(
        (after - before - 0.04).abs() < 0.01,
        "box 4: {before} → {after}"
    );
    assert!(x_of(&s["boxes"], 12).is_none());
    assert!((x_of(&s["boxes"], 20).unwrap() - 2.46).abs() < 0.01);
    // Two actions at once are refused, naming the entry.
    let bad = config(
        tmp.path(),
        "[[disturb]]\nafter_order = 1\nbox = 4\nshift = [0.04, 0.0]\nremove = true\n",
    );
    let o = run(&["run", "--config", bad.to_str().unwrap()]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("rack.toml") && err.contains("[[disturb]] #1"),
        "{err}"
    );
    // One after an order that does not exist would never happen: refused, naming it.
    let never = config(
        tmp.path(),
        "[[orders]]\nid = 1\ntargets = [13]\n[[disturb]]\nafter_order = 7\nbox = 4\nremove = true\n",
    );
    let o = run(&["run", "--config", never.to_str().unwrap()]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("after_order = 7"), "{err}");
}
