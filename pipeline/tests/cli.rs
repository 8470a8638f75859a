//! The `stackpick` binary end to end: outputs, summaries, reproducibility and bad input.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_stackpick"))
}

fn run(args: &[&str]) -> Output {
    bin().args(args).output().expect("runs")
}

fn ok(args: &[&str]) -> Output {
    let o = run(args);
    assert!(
        o.status.success(),
        "{args:?} failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

fn json_of(o: &Output) -> serde_json::Value {
    serde_json::from_slice(&o.stdout).expect("stdout is one JSON object")
}

fn handmade() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/scenes/handmade.jsonl")
}

fn p(path: &Path) -> &str {
    path.to_str().unwrap()
}

#[test]
fn scenes_label_render_round_trip() {
    let tmp = tempfile::tempdir().unwrap();
    let scenes = tmp.path().join("s.jsonl");
    let o = ok(&[
        "scenes",
        "--count",
        "12",
        "--seed",
        "4",
        "--out",
        p(&scenes),
        "--json",
    ]);
    let v = json_of(&o);
    assert_eq!(v["count"], 12);
    assert_eq!(v["per_case"]["3"], 3);
    let text = fs::read_to_string(&scenes).unwrap();
    assert_eq!(text.lines().count(), 12);
    let labels = tmp.path().join("l.jsonl");
    let v = json_of(&ok(&[
        "label",
        "--scenes",
        p(&scenes),
        "--out",
        p(&labels),
        "--json",
    ]));
    assert_eq!(v["count"], 12);
    assert_eq!(
        v["base_unstable"], 0,
        "generated scenes stand before removal"
    );
    let lines: Vec<serde_json::Value> = fs::read_to_string(&labels)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 12);
    for (l, s) in lines.iter().zip(text.lines()) {
        let s: serde_json::Value = serde_json::from_str(s).unwrap();
        assert_eq!(l["id"], s["id"]);
        for k in ["stable", "max_displacement_m", "max_rotation_deg", "moved"] {
            assert!(l.get(k).is_some(), "label line lacks {k}: {l}");
        }
    }
    let imgs = tmp.path().join("img");
    let v = json_of(&ok(&[
        "render",
        "--scenes",
        p(&scenes),
        "--out",
        p(&imgs),
        "--json",
    ]));
    assert_eq!(v["count"], 12);
    let first = lines[0]["id"].as_str().unwrap();
    let img = image::open(imgs.join(format!("{first}.png"))).unwrap();
    assert_eq!((img.width(), img.height()), (160, 120));
    assert_eq!(fs::read_dir(&imgs).unwrap().count(), 12);
}

#[test]
fn handmade_scenes_label_as_geometry_says_through_the_cli() {
    let tmp = tempfile::tempdir().unwrap();
    let labels = tmp.path().join("l.jsonl");
    ok(&["label", "--scenes", p(&handmade()), "--out", p(&labels)]);
    let expect: Vec<bool> = fs::read_to_string(handmade())
        .unwrap()
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).unwrap()["expect_stable"]
                .as_bool()
                .unwrap()
        })
        .collect();
    let got: Vec<bool> = fs::read_to_string(&labels)
        .unwrap()
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).unwrap()["stable"]
                .as_bool()
                .unwrap()
        })
        .collect();
    assert_eq!(got, expect);
}

#[test]
fn dataset_is_balanced_and_byte_identical_for_a_seed() {
    let tmp = tempfile::tempdir().unwrap();
    let a = tmp.path().join("a");
    let b = tmp.path().join("b");
    let v = json_of(&ok(&[
        "dataset",
        "--count",
        "16",
        "--seed",
        "3",
        "--out",
        p(&a),
        "--json",
    ]));
    ok(&["dataset", "--count", "16", "--seed", "3", "--out", p(&b)]);
    assert_eq!(v["count"], 16);
    assert_eq!(v["stable"], 8);
    assert_eq!(v["unstable"], 8);
    for c in v["per_case"].as_array().unwrap() {
        assert_eq!(
            (c["stable"].as_u64(), c["unstable"].as_u64()),
            (Some(2), Some(2)),
            "{c}"
        );
    }
    let mut files: Vec<PathBuf> = Vec::new();
    for entry in walk(&a) {
        files.push(entry.strip_prefix(&a).unwrap().to_path_buf());
    }
    files.sort();
    assert_eq!(files.len(), 16 + 3, "{files:?}");
    for f in &files {
        assert_eq!(
            fs::read(a.join(f)).unwrap(),
            fs::read(b.join(f)).unwrap(),
            "{f:?} differs"
        );
    }
    // The labels come from the scenes written beside them: `label` reproduces them.
    let relabel = tmp.path().join("relabel.jsonl");
    ok(&[
        "label",
        "--scenes",
        p(&a.join("scenes.jsonl")),
        "--out",
        p(&relabel),
    ]);
    let stable = |path: &Path, key: &str| -> Vec<bool> {
        fs::read_to_string(path)
            .unwrap()
            .lines()
            .map(|l| {
                serde_json::from_str::<serde_json::Value>(l).unwrap()[key]
                    .as_bool()
                    .unwrap()
            })
            .collect()
    };
    assert_eq!(
        stable(&relabel, "stable"),
        stable(&a.join("labels.jsonl"), "stable")
    );
    // Another seed, another dataset.
    let c = tmp.path().join("c");
    ok(&["dataset", "--count", "16", "--seed", "4", "--out", p(&c)]);
    assert_ne!(
        fs::read(a.join("labels.jsonl")).unwrap(),
        fs::read(c.join("labels.jsonl")).unwrap()
    );
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in fs::read_dir(dir).unwrap() {
        let path = e.unwrap().path();
        if path.is_dir() {
            out.extend(walk(&path));
        } else {
            out.push(path);
        }
    }
    out
}

const GOOD: &str = r#"{"format":"stackpick.scene/1","id":"ok","case":0,"shelf":{"width":2.6,"height":2.1,"depth":0.6},"boxes":[{"id":0,"x":0.1,"y":0.0,"w":0.4,"h":0.3,"d":0.4}],"targets":[0]}"#;

/// Bad input: non-zero exit, a message naming file, line, scene and field, and no output.
#[test]
fn bad_scene_files_are_refused_clearly_and_nothing_is_written() {
    let tmp = tempfile::tempdir().unwrap();
    let cases: Vec<(&str, String, Vec<&str>)> = vec![
        ("malformed", "{\"format\":".to_owned(), vec!["line 2", "malformed JSON"]),
        (
            "overlap",
            GOOD.replace(r#""id":"ok""#, r#""id":"lap""#).replace(
                r#"{"id":0,"x":0.1,"y":0.0,"w":0.4,"h":0.3,"d":0.4}"#,
                r#"{"id":0,"x":0.1,"y":0.0,"w":0.4,"h":0.3,"d":0.4},{"id":1,"x":0.3,"y":0.1,"w":0.4,"h":0.3,"d":0.4}"#,
            ),
            vec!["line 2", "scene \"lap\"", "field `boxes[1]`", "overlaps box 0"],
        ),
        (
            "outside",
            GOOD.replace(r#""id":"ok""#, r#""id":"out""#).replace(r#""x":0.1"#, r#""x":2.4"#),
            vec!["line 2", "scene \"out\"", "field `boxes[0].w`", "right of the shelf"],
        ),
        (
            "negative",
            GOOD.replace(r#""id":"ok""#, r#""id":"neg""#).replace(r#""h":0.3"#, r#""h":-0.3"#),
            vec!["line 2", "scene \"neg\"", "field `boxes[0].h`"],
        ),
        (
            "target",
            GOOD.replace(r#""id":"ok""#, r#""id":"tgt""#).replace(r#""targets":[0]"#, r#""targets":[9]"#),
            vec!["line 2", "scene \"tgt\"", "field `targets[0]`", "target 9 is not a box"],
        ),
    ];
    for (name, bad_line, wanted) in cases {
        let file = tmp.path().join(format!("{name}.jsonl"));
        fs::write(&file, format!("{GOOD}\n{bad_line}\n")).unwrap();
        for cmd in ["label", "render"] {
            let out = tmp.path().join(format!("{name}-{cmd}.out"));
            let o = run(&[cmd, "--scenes", p(&file), "--out", p(&out)]);
            let err = String::from_utf8_lossy(&o.stderr);
            assert!(!o.status.success(), "{name}/{cmd} must fail");
            assert!(
                err.contains(&format!("{name}.jsonl")),
                "{name}/{cmd}: {err}"
            );
            for w in &wanted {
                assert!(err.contains(w), "{name}/{cmd}: wanted {w:?} in {err}");
            }
            assert!(!out.exists(), "{name}/{cmd} left output behind");
        }
    }
    let leftovers: Vec<_> = fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| !n.ends_with(".jsonl"))
        .collect();
    assert!(leftovers.is_empty(), "temporary files left: {leftovers:?}");
}

#[test]
fn dataset_refuses_to_overwrite_and_odd_counts() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("ds");
    fs::create_dir(&out).unwrap();
    fs::write(out.join("keep.txt"), "mine").unwrap();
    let o = run(&["dataset", "--count", "4", "--seed", "1", "--out", p(&out)]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--force"));
    assert_eq!(fs::read_to_string(out.join("keep.txt")).unwrap(), "mine");
    let odd = tmp.path().join("odd");
    let o = run(&["dataset", "--count", "5", "--seed", "1", "--out", p(&odd)]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("even"));
    assert!(!odd.exists());
    let o = run(&[
        "scenes",
        "--count",
        "2",
        "--seed",
        "1",
        "--cases",
        "5",
        "--out",
        p(&odd),
    ]);
    assert!(!o.status.success());
    assert_eq!(
        fs::read_dir(tmp.path()).unwrap().count(),
        1,
        "only the pre-existing folder"
    );
}

#[test]
fn assess_judges_handmade_complements_with_each_physics_assessor() {
    let tmp = tempfile::tempdir().unwrap();
    let expect: Vec<(String, bool)> = fs::read_to_string(handmade())
        .unwrap()
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            (
                v["id"].as_str().unwrap().to_owned(),
                v["expect_stable"].as_bool().unwrap(),
            )
        })
        .collect();
    for a in ["statics", "twin"] {
        let out = tmp.path().join(format!("{a}.jsonl"));
        let v = json_of(&ok(&[
            "assess",
            "--assessor",
            a,
            "--scenes",
            p(&handmade()),
            "--out",
            p(&out),
            "--json",
        ]));
        assert_eq!(v["count"], expect.len());
        let lines: Vec<serde_json::Value> = fs::read_to_string(&out)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        for (l, (id, stable)) in lines.iter().zip(&expect) {
            assert_eq!(l["id"], id.as_str());
            assert_eq!(l["stable"], *stable, "{a} on {id}: {l}");
            let p = l["p_stable"].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&p));
            if !stable {
                assert!(
                    l["explanation"]["reason"].as_str().unwrap().len() > 5,
                    "{l}"
                );
            }
        }
    }
    let o = run(&["assess", "--assessor", "oracle", "--scenes", p(&handmade())]);
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("statics"),
        "names the choices"
    );
}

#[test]
fn eval_reports_every_figure_and_draws_the_confusion_matrix() {
    let tmp = tempfile::tempdir().unwrap();
    let png = tmp.path().join("cm.png");
    let cache = tmp.path().join("cache");
    let args = [
        "eval",
        "--assessor",
        "statics",
        "--count",
        "16",
        "--seed",
        "5",
        "--noise",
        "0.01",
        "--json",
        "--cache",
        p(&cache),
        "--confusion",
        p(&png),
    ];
    let v = json_of(&ok(&args));
    for k in [
        "assessor",
        "count",
        "noise_m",
        "accuracy",
        "stable_recall",
        "unstable_recall",
        "false_stable_rate",
        "per_case",
        "latency_ms_p50",
        "latency_ms_p99",
    ] {
        assert!(v.get(k).is_some(), "missing {k}: {v}");
    }
    assert_eq!(v["count"], 16);
    assert_eq!(v["noise_m"], 0.01);
    let acc = v["accuracy"].as_f64().unwrap();
    let c = &v["confusion"];
    let total: u64 = [
        "stable_said_stable",
        "stable_said_unstable",
        "unstable_said_stable",
        "unstable_said_unstable",
    ]
    .iter()
    .map(|k| c[k].as_u64().unwrap())
    .sum();
    assert_eq!(total, 16);
    let right =
        c["stable_said_stable"].as_u64().unwrap() + c["unstable_said_unstable"].as_u64().unwrap();
    assert!((acc - right as f64 / 16.0).abs() < 1e-12);
    let fsr = v["false_stable_rate"].as_f64().unwrap();
    let ur = v["unstable_recall"].as_f64().unwrap();
    assert!(
        (fsr + ur - 1.0).abs() < 1e-12,
        "false-stable rate is 1 - unstable recall"
    );
    assert_eq!(v["per_case"].as_object().unwrap().len(), 4);
    let img = image::open(&png).unwrap();
    assert!(img.width() > 100);
    // The test set was cached and is reused: a second run reads the same file (not rewritten:
    // same inode and modification time, as an atomic regeneration would replace both) and
    // gives the same figures.
    use std::os::unix::fs::MetadataExt;
    let files: Vec<_> = fs::read_dir(&cache)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(files.len(), 1);
    let before = fs::metadata(&files[0]).unwrap();
    let again = json_of(&ok(&args));
    let after = fs::metadata(&files[0]).unwrap();
    assert_eq!(
        (before.ino(), before.mtime_nsec(), before.mtime()),
        (after.ino(), after.mtime_nsec(), after.mtime())
    );
    assert_eq!(again["accuracy"], v["accuracy"]);
    // A cache file that is not a test set is regenerated, not trusted.
    fs::write(&files[0], "not a test set\n").unwrap();
    let third = json_of(&ok(&args));
    assert_eq!(third["accuracy"], v["accuracy"]);
    assert_ne!(fs::read_to_string(&files[0]).unwrap(), "not a test set\n");
    // Bad noise is refused.
    let o = run(&[
        "eval",
        "--assessor",
        "statics",
        "--count",
        "4",
        "--seed",
        "5",
        "--noise",
        "-1",
    ]);
    assert!(!o.status.success());
}

#[test]
fn cnn_errors_say_what_to_do() {
    let tmp = tempfile::tempdir().unwrap();
    // No ONNX Runtime where the user says it is.
    let o = bin()
        .args(["assess", "--assessor", "cnn", "--scenes", p(&handmade())])
        .env("ORT_DYLIB_PATH", "/nonexistent/libonnxruntime.so.1.31.1")
        .output()
        .unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("ONNX Runtime library") && e.contains("fetch-onnxruntime.sh"),
        "{e}"
    );
    assert!(!e.contains("panicked"), "{e}");
    // A model file that is not there, or is not a model.
    let o = run(&[
        "assess",
        "--assessor",
        "cnn",
        "--scenes",
        p(&handmade()),
        "--model",
        p(&tmp.path().join("x.onnx")),
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("not found"));
    let junk = tmp.path().join("junk.onnx");
    fs::write(&junk, b"not a model at all").unwrap();
    let o = run(&[
        "assess",
        "--assessor",
        "cnn",
        "--scenes",
        p(&handmade()),
        "--model",
        p(&junk),
    ]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && e.contains("not a valid ONNX model") && !e.contains("panicked"),
        "{e}"
    );
}

#[test]
fn the_committed_cnn_is_never_evaluated_on_its_training_seed() {
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("../stages/classify/models/cnn.onnx");
    let card: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(model.with_extension("onnx.json")).unwrap())
            .unwrap();
    let seed = card["dataset_seed"].as_u64().unwrap().to_string();
    let o = run(&["eval", "--assessor", "cnn", "--count", "4", "--seed", &seed]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("training data"));
    // The committed model is small enough to commit and its card says how it was made.
    assert!(fs::metadata(&model).unwrap().len() <= 16 * 1024 * 1024);
    assert!(card["command"].as_str().unwrap().contains("train"));
    assert!(card["dataset"]["count"].as_u64().unwrap() >= 40_000);
}

#[test]
fn plan_bench_reports_every_method_and_its_ratios() {
    let tmp = tempfile::tempdir().unwrap();
    let rows = tmp.path().join("rows.jsonl");
    let v = json_of(&ok(&[
        "plan-bench",
        "--structures",
        "8",
        "--seed",
        "5",
        "--noise",
        "0.01",
        "--members",
        "statics,twin",
        "--out",
        p(&rows),
        "--json",
    ]));
    assert_eq!(v["structures"], 8);
    let m = &v["methods"];
    for name in ["graph-g", "paper", "min"] {
        for key in [
            "removed",
            "collapses",
            "plan_ms_p95",
            "pick_time_s",
            "fallbacks",
            "refused",
        ] {
            assert!(!m[name][key].is_null(), "{name}.{key} missing: {v}");
        }
        // Faces within 1 cm of their boxes: the robot, going to each face's centre, takes the
        // boxes the plans name and none of its checks stops an order.
        for why in ["face_too_tall", "wrong_box"] {
            assert_eq!(m[name]["stopped_by_robot"][why], 0, "{name}: {v}");
        }
    }
    let (g, mi) = (
        m["graph-g"]["removed"].as_f64().unwrap(),
        m["min"]["removed"].as_f64().unwrap(),
    );
    assert!((v["ratio_total"].as_f64().unwrap() - mi / g.max(1.0)).abs() < 1e-12);
    assert!(v["forced_set_asides"].as_f64().unwrap() <= mi);
    // 10 s per pick, 10 + 10 s per set-aside.
    let targets = v["targets"].as_f64().unwrap();
    assert_eq!(
        m["graph-g"]["pick_time_s"].as_f64().unwrap(),
        10.0 * targets + 20.0 * g
    );
    let lines = fs::read_to_string(&rows).unwrap();
    assert_eq!(lines.lines().count(), 8);
    let first: serde_json::Value = serde_json::from_str(lines.lines().next().unwrap()).unwrap();
    assert_eq!(first["plans"].as_array().unwrap().len(), 3);
    // The faces the planners were given, one per box (true faces ± the noise), none missed.
    assert!(first["missed"].as_array().unwrap().is_empty(), "{first}");
    assert!(!first["seen"].as_array().unwrap().is_empty(), "{first}");
}

#[test]
fn plan_explains_each_step_and_names_a_bad_target() {
    let out = ok(&[
        "plan",
        "--scenes",
        p(&handmade()),
        "--planner",
        "min",
        "--members",
        "statics,twin",
        "--execute",
    ]);
    let text = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 12);
    // A scene without targets gets no plan; every other one is planned and executed.
    assert_eq!(lines.iter().filter(|l| l["plan"].is_null()).count(), 1);
    for l in lines.iter().filter(|l| !l["plan"].is_null()) {
        assert!(
            l["plan"]["explanation"]
                .as_str()
                .unwrap()
                .starts_with("min")
        );
        if l["plan"]["refused"] == false {
            assert!(l["executed"]["collapsed_at"].is_null(), "{l}");
        }
    }
    // An order for a box that is not there.
    let tmp = tempfile::tempdir().unwrap();
    let bad = tmp.path().join("bad.jsonl");
    let first = fs::read_to_string(handmade()).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(first.lines().next().unwrap()).unwrap();
    v["targets"] = serde_json::json!([42]);
    fs::write(&bad, format!("{v}\n")).unwrap();
    let o = run(&["plan", "--scenes", p(&bad), "--members", "statics,twin"]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("bad.jsonl")
            && err.contains("line 1")
            && err.contains("targets")
            && err.contains("42"),
        "{err}"
    );
    // A rehearsal threshold that is not a positive number is refused, naming the flag, and
    // nothing is written.
    let out = tmp.path().join("plans.jsonl");
    let o = run(&[
        "plan",
        "--scenes",
        p(&handmade()),
        "--fallback-strictness",
        "nan",
        "--out",
        p(&out),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("--fallback-strictness") && err.contains("above 0"),
        "{err}"
    );
    assert!(!out.exists());
    // A share outside 0..1 of the fallback's rehearsals.
    let o = run(&[
        "plan",
        "--scenes",
        p(&handmade()),
        "--fallback-accept",
        "1.5",
        "--out",
        p(&out),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("--fallback-accept") && err.contains("share from 0 to 1"),
        "{err}"
    );
    assert!(!out.exists());
    // Standing walls drawn from fewer walls than the count rehearses, or more standing walls
    // required than are judged: refused, naming the flag, rather than changed quietly.
    for (flag, value, says) in [
        ("--fallback-draws", "3", "below --fallback-variants 8"),
        ("--fallback-min-standing", "10", "from 1 to 9"),
        ("--fallback-min-standing", "0", "from 1 to 9"),
    ] {
        let o = run(&[
            "plan",
            "--scenes",
            p(&handmade()),
            flag,
            value,
            "--out",
            p(&out),
        ]);
        assert!(!o.status.success(), "{flag} {value}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(flag) && err.contains(says), "{err}");
        assert!(!out.exists());
    }
}

/// `bench agree` against a reference that answers as geometry does (each hand-built scene's
/// `expect_stable`: a clear "still" or a clear collapse), and a reference with a bad line.
#[test]
fn bench_agree_compares_with_a_reference_and_names_a_bad_line() {
    let tmp = tempfile::tempdir().unwrap();
    let reference = tmp.path().join("ref.jsonl");
    let mut lines = String::new();
    let mut n = 0;
    let mut collapses = 0;
    for line in fs::read_to_string(handmade()).unwrap().lines() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        let stable = v["expect_stable"].as_bool().unwrap();
        let (d, r) = if stable { (0.0, 0.0) } else { (0.3, 60.0) };
        collapses += usize::from(!stable);
        lines.push_str(&format!(
            "{{\"id\":{},\"stable\":{stable},\"max_displacement_m\":{d},\"max_rotation_deg\":{r},\"settle_displacement_m\":0.0,\"settle_rotation_deg\":0.0,\"still_displacement_m\":0.0,\"still_rotation_deg\":0.0,\"engine\":\"geometry\"}}\n",
            v["id"]
        ));
        n += 1;
    }
    assert!(n >= 12 && collapses >= 5);
    fs::write(&reference, &lines).unwrap();
    let v = json_of(&ok(&[
        "bench",
        "agree",
        "--scenes",
        p(&handmade()),
        "--reference",
        p(&reference),
        "--json",
    ]));
    assert_eq!(v["walls_reference_holds"], n, "{v}");
    assert_eq!(v["clear"], n, "{v}");
    assert_eq!(v["agree"], n, "{v}");
    assert_eq!(v["false_stable_clear"], 0, "{v}");
    assert_eq!(v["moved_in_settle"], 0, "{v}");
    // The reference says every wall collapses: rapier then disagrees on exactly the stable ones.
    let flipped = tmp.path().join("flipped.jsonl");
    fs::write(
        &flipped,
        lines.replace(
            "\"stable\":true,\"max_displacement_m\":0",
            "\"stable\":false,\"max_displacement_m\":0.3",
        ),
    )
    .unwrap();
    let w = json_of(&ok(&[
        "bench",
        "agree",
        "--scenes",
        p(&handmade()),
        "--reference",
        p(&flipped),
        "--json",
    ]));
    assert_eq!(w["agree"], collapses, "{w}");
    assert_eq!(w["false_stable_clear"], n - collapses, "{w}");
    // A line without a field is refused naming file, line and field.
    let bad = tmp.path().join("bad.jsonl");
    let mut broken: Vec<&str> = lines.lines().collect();
    let second = broken[1].replace(",\"still_rotation_deg\":0.0", "");
    broken[1] = &second;
    fs::write(&bad, broken.join("\n")).unwrap();
    let o = run(&[
        "bench",
        "agree",
        "--scenes",
        p(&handmade()),
        "--reference",
        p(&bad),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("bad.jsonl:2") && err.contains("still_rotation_deg"),
        "{err}"
    );
}

/// `plan --seen-out` writes the walls the planner's twin rebuilt from the faces it was given:
/// one scene per line of the input, the same ids, targets and boxes, every box one assumed depth
/// and within the noise (edges) and the rebuild's snapping of the truth, and a scene file the
/// labeller reads. Seen exactly, the faces are the truth's.
#[test]
fn plan_writes_the_walls_its_twin_believed() {
    let tmp = tempfile::tempdir().unwrap();
    let truth = stackpick_twin::read_scenes(&handmade()).unwrap();
    for noise in ["0", "0.01"] {
        let seen = tmp.path().join(format!("seen-{noise}.jsonl"));
        ok(&[
            "plan",
            "--scenes",
            p(&handmade()),
            "--planner",
            "graph-g",
            "--noise",
            noise,
            "--seen-out",
            p(&seen),
            "--out",
            p(&tmp.path().join("plans.jsonl")),
        ]);
        let believed = stackpick_twin::read_scenes(&seen).unwrap();
        assert_eq!(believed.len(), truth.len());
        let n: f64 = noise.parse().unwrap();
        for (b, t) in believed.iter().zip(&truth) {
            assert_eq!((&b.id, &b.targets, b.case), (&t.id, &t.targets, t.case));
            assert_eq!(b.boxes.len(), t.boxes.len(), "{}", t.id);
            for (bb, tb) in b.boxes.iter().zip(&t.boxes) {
                assert_eq!(bb.id, tb.id);
                let depth = stackpick_twin::perceive::ASSUMED_DEPTH_M.min(t.shelf.depth);
                assert!((bb.d - depth).abs() < 1e-9, "{}: box {}", t.id, tb.id);
                // Side edges within the noise, pushed together within twice it; bottoms snapped
                // onto what the box rests on (within the noise of two edges).
                for (got, want) in [(bb.x, tb.x), (bb.x + bb.w, tb.x + tb.w)] {
                    assert!(
                        (got - want).abs() <= 2.0 * n + 1e-9,
                        "{}: box {}",
                        t.id,
                        tb.id
                    );
                }
                assert!(
                    (bb.y - tb.y).abs() <= 3.0 * n + 1e-9,
                    "{}: box {}",
                    t.id,
                    tb.id
                );
            }
        }
        ok(&[
            "label",
            "--scenes",
            p(&seen),
            "--out",
            p(&tmp.path().join("l.jsonl")),
        ]);
    }
}

/// `plan --sight-out` writes the faces the planner was given (the truth's, each edge moved by at
/// most the noise: what `--noise` means), and `--seen-variants N` the N walls its rehearsals
/// are drawn on after each wall as seen (`<id>~v<k>`, every box of the scene, each wall
/// different). Drawn within the sight, those walls keep far more edges within the noise of it
/// than faces drawn again around it and rebuilt, which move joined edges by up to twice it.
#[test]
fn plan_writes_the_sight_and_the_walls_its_rehearsals_are_drawn_on() {
    let tmp = tempfile::tempdir().unwrap();
    let truth = stackpick_twin::read_scenes(&handmade()).unwrap();
    let n = 0.01;
    let mut off = Vec::new();
    for draw in ["redraw", "sight"] {
        let (seen, sight) = (
            tmp.path().join("seen.jsonl"),
            tmp.path().join("sight.jsonl"),
        );
        ok(&[
            "plan",
            "--scenes",
            p(&handmade()),
            "--planner",
            "graph-g",
            "--noise",
            "0.01",
            "--seen-out",
            p(&seen),
            "--seen-variants",
            "3",
            "--variant-draw",
            draw,
            "--sight-out",
            p(&sight),
            "--out",
            p(&tmp.path().join("plans.jsonl")),
        ]);
        let walls = stackpick_twin::read_scenes(&seen).unwrap();
        assert_eq!(walls.len(), 4 * truth.len());
        let sights: Vec<serde_json::Value> = fs::read_to_string(&sight)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(sights.len(), truth.len());
        let mut beyond = 0;
        for (k, (t, s)) in truth.iter().zip(&sights).enumerate() {
            assert_eq!(s["id"], t.id.as_str());
            assert_eq!(s["noise_m"], n);
            let faces: Vec<stackpick_schemas::FaceRect> =
                serde_json::from_value(s["faces"].clone()).unwrap();
            let edges = |x: f64, y: f64, w: f64, h: f64| [x, x + w, y, y + h];
            for b in &t.boxes {
                let f = faces.iter().find(|f| f.id == b.id).unwrap();
                for (u, v) in edges(f.x, f.y, f.w, f.h)
                    .iter()
                    .zip(edges(b.x, b.y, b.w, b.h))
                {
                    assert!((u - v).abs() <= n + 1e-9, "{}: box {}", t.id, b.id);
                }
            }
            let group = &walls[4 * k..4 * k + 4];
            assert_eq!(group[0].id, t.id);
            for (j, w) in group[1..].iter().enumerate() {
                assert_eq!(w.id, format!("{}~v{j}", t.id));
                assert_eq!(w.targets, t.targets);
                let mut ids: Vec<u32> = w.boxes.iter().map(|b| b.id).collect();
                let mut want: Vec<u32> = t.boxes.iter().map(|b| b.id).collect();
                ids.sort_unstable();
                want.sort_unstable();
                assert_eq!(ids, want, "{}", w.id);
                for b in &w.boxes {
                    let f = faces.iter().find(|f| f.id == b.id).unwrap();
                    for (u, v) in edges(f.x, f.y, f.w, f.h)
                        .iter()
                        .zip(edges(b.x, b.y, b.w, b.h))
                    {
                        beyond += usize::from((u - v).abs() > n + 1e-9);
                    }
                }
            }
            assert_ne!(group[1].boxes, group[2].boxes, "{}: drawn apart", t.id);
        }
        off.push(beyond);
    }
    assert!(
        off[1] < off[0],
        "edges beyond the noise of the sight: {off:?}"
    );
}

/// `bench twin` options that are refused, and what the refusal says.
fn bench_twin_bad_flags() -> Vec<(Vec<&'static str>, &'static str)> {
    vec![
        (vec!["--only", "0"], "--only 0: the run has orders 1 to 2"),
        (vec!["--only", "3"], "--only 3: the run has orders 1 to 2"),
        (
            vec!["--only", "1", "--camera-noise", "31"],
            "--camera-noise 31: give a standard deviation from 0 to 30",
        ),
        (
            vec!["--only", "1", "--camera-exposure", "0.4"],
            "--camera-exposure 0.4: give a share of brightness from 0 to 0.3",
        ),
        (
            vec!["--only", "1", "--no-pixel-check", "--no-unexplained"],
            "--no-unexplained: change no face explains is part of the pixel check",
        ),
        (
            vec!["--only", "1", "--no-pixel-check", "--no-exposure-match"],
            "--no-exposure-match: matching the frames' exposure is part of the pixel check",
        ),
        (
            vec!["--only", "1", "--no-pixel-check", "--pixel-check"],
            "cannot be used with",
        ),
        (
            vec!["--only", "1", "--no-pixel-check", "--no-turn-check"],
            "--no-turn-check / --turn-deg: the turn check is part of the pixel check",
        ),
        (
            vec!["--only", "1", "--turn-deg", "0"],
            "--turn-deg 0: give a turn above 0 degrees",
        ),
        (
            vec!["--only", "1", "--no-pixel-check", "--creep-m", "0.005"],
            "--no-creep-check / --creep-m: the creep check is part of the pixel check",
        ),
        (
            vec!["--only", "1", "--creep-m", "0.05"],
            "--creep-m 0.05: give a creep above 0 and under 0.05 m",
        ),
        (
            vec![
                "--only",
                "1",
                "--no-pixel-check",
                "--depth",
                "--depth-m",
                "0.005",
            ],
            "--no-depth-check / --depth-m: the depth check is part of the pixel check",
        ),
        (
            vec!["--only", "1", "--depth", "--depth-m", "0"],
            "--depth-m 0: give a move in depth above 0 and under 0.05 m",
        ),
        (
            vec!["--only", "1", "--depth", "--depth-rms", "0.5"],
            "--depth-rms 0.5: give an RMS error at 1 m above 0 and up to 0.02 m",
        ),
        (
            vec!["--only", "1", "--depth", "--combined-sigmas", "11"],
            "--combined-sigmas 11: give from 0 to 10 standard errors",
        ),
        (
            vec![
                "--only",
                "1",
                "--no-pixel-check",
                "--depth",
                "--no-combined-check",
            ],
            "--no-combined-check / --combined-sigmas: the combined check is part of the pixel check",
        ),
        // The depth camera's settings need one.
        (vec!["--only", "1", "--depth-rms", "0.002"], "--depth"),
        (vec!["--only", "1", "--combined-sigmas", "2"], "--depth"),
    ]
}

/// `bench twin --only N --dump DIR` runs order N alone — the same wall as in the whole run, so
/// the same steps and alarms as that order's lines of the whole run's `--alarms` — and writes
/// each checked step's frames and a line for it; bad options are refused naming them, and a
/// folder holding another run's dump is not written to.
#[test]
fn bench_twin_runs_one_order_and_dumps_its_checks() {
    let tmp = tempfile::tempdir().unwrap();
    let (all, one, dir) = (
        tmp.path().join("all.jsonl"),
        tmp.path().join("one.jsonl"),
        tmp.path().join("dump"),
    );
    let base = [
        "bench",
        "twin",
        "--orders",
        "2",
        "--seed",
        "35",
        "--segmenter",
        "sim-truth",
    ];
    let whole = json_of(&ok(&[&base[..], &["--alarms", p(&all), "--json"]].concat()));
    assert_eq!(whole["orders"], 2);
    let only = json_of(&ok(&[
        &base[..],
        &[
            "--only",
            "1",
            "--alarms",
            p(&one),
            "--dump",
            p(&dir),
            "--json",
        ],
    ]
    .concat()));
    assert_eq!(
        (only["orders"].clone(), only["only"].clone()),
        (1.into(), 1.into())
    );
    let lines = |f: &Path| -> Vec<serde_json::Value> {
        fs::read_to_string(f)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    };
    // Order 1 of seed 35 alarms (a box the rack dragged 1.2 cm): the same lines alone as in
    // the run.
    let of_one: Vec<_> = lines(&all)
        .into_iter()
        .filter(|l| l["order"] == 1)
        .collect();
    assert!(!of_one.is_empty());
    assert_eq!(lines(&one), of_one);
    // Every step the twin checked has a line, its frames beside it.
    let steps = lines(&dir.join("steps.jsonl"));
    let checked = steps.iter().filter(|s| !s["check"].is_null()).count();
    assert!(checked > 0, "{steps:?}");
    assert!(steps.iter().all(|s| s["order"] == 1));
    for s in &steps {
        for f in s["frames"].as_array().unwrap() {
            assert!(dir.join(f["file"].as_str().unwrap()).is_file(), "{f}");
            assert!(f["camera"]["f_px"].as_f64().unwrap() > 0.0);
        }
    }
    // Bad options.
    let before = fs::read(dir.join("steps.jsonl")).unwrap();
    let dump_again = (
        vec!["--only", "1", "--dump", p(&dir)],
        "the folder exists and is not empty",
    );
    for (args, says) in std::iter::once(dump_again).chain(bench_twin_bad_flags()) {
        let o = run(&[&base[..], &args[..]].concat());
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains(says), "{args:?}: {err}");
    }
    assert_eq!(fs::read(dir.join("steps.jsonl")).unwrap(), before);
    let o = run(&[
        "seg-eval", "--count", "1", "--seed", "9101", "--seams", "24,0.06",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("expected off or four numbers"),
        "{err}"
    );
}
