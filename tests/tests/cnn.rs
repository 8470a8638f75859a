//! The CNN: the trainer (burn) and the product (ONNX Runtime through ort) agree on the same
//! inputs, and every way the model can be wrong is a clear error.

use std::path::Path;

use stackpick_classify::cnn::{CnnAssessor, INPUT_H, INPUT_W, preprocess};
use stackpick_classify::{AssessError, Complement, StabilityAssessor};
use stackpick_complement::{Face, RenderConfig, render_complement};
use stackpick_twin::{PhysicsConfig, complement_faces, generate_scene, label_removal};

/// Preprocessed complement images of a few generated scenes.
fn images(n: u64) -> Vec<Vec<f32>> {
    let cfg = PhysicsConfig::default();
    (0..n)
        .map(|i| {
            let s = generate_scene(4242, i, &[1, 2, 3, 4], &cfg);
            let faces: Vec<Face> = complement_faces(&s, &s.targets)
                .into_iter()
                .map(Face::from)
                .collect();
            preprocess(&render_complement(&faces, &RenderConfig::default(), i))
        })
        .collect()
}

fn export_untrained(dir: &Path, seed: u64) -> (stackpick_train::Cnn, std::path::PathBuf) {
    let model = stackpick_train::untrained(seed);
    let path = dir.join(format!("m{seed}.onnx"));
    stackpick_train::export_onnx(&model, &path).unwrap();
    (model, path)
}

#[test]
fn trainer_and_onnx_runtime_agree_to_1e_4() {
    let tmp = tempfile::tempdir().unwrap();
    let device = burn::tensor::Device::flex();
    let imgs = images(6);
    for seed in [1, 2] {
        let (model, path) = export_untrained(tmp.path(), seed);
        let ort = CnnAssessor::load(&path, 1).unwrap();
        let a = model.predict(&imgs, &device);
        let b = ort.predict(&imgs).unwrap();
        assert_eq!(a.len(), b.len());
        let diff = a
            .iter()
            .zip(&b)
            .map(|(x, y)| (x - y).abs())
            .fold(0f32, f32::max);
        assert!(diff <= 1e-4, "burn vs ort differ by {diff}");
        // Not a constant function: different images, different outputs.
        assert!(a.iter().any(|v| (v - a[0]).abs() > 1e-6), "{a:?}");
        // One image at a time agrees with the batch.
        let one = ort.predict(&imgs[..1]).unwrap();
        assert!((one[0] - b[0]).abs() <= 1e-5);
    }
}

/// The committed model judges complements it was not trained on as its card says it does:
/// on 40 complements of 20 generated scenes of seed 9 (it was trained on seed 1; each scene's
/// targets removed, and its highest box alone), labelled by physics, its
/// accuracy is at least 0.8 — its card's validation accuracy is 0.88 to 0.90, 40 scenes give
/// about ±0.05 (one standard error), and the labels are those of the current labeller, not the
/// ones it was trained on. Chance, or a constant answer, would be near the stable share.
#[test]
fn the_committed_model_is_right_on_scenes_it_has_not_seen() {
    let committed = stackpick_classify::cnn::default_model_path();
    assert!(
        committed.is_file(),
        "the committed model {} is missing",
        committed.display()
    );
    let cnn = CnnAssessor::load(&committed, 1).unwrap();
    let cfg = PhysicsConfig::default();
    let labelled: Vec<(Vec<f32>, bool)> = std::thread::scope(|t| {
        let half = |range: std::ops::Range<u64>| {
            let cfg = &cfg;
            t.spawn(move || {
                range
                    .flat_map(|i| {
                        // The scene's own targets (mostly unstable complements) and its highest
                        // box alone (mostly stable ones).
                        let s = generate_scene(9, i, &[1, 2, 3, 4], cfg);
                        let top = s
                            .boxes
                            .iter()
                            .max_by(|a, b| (a.y + a.h).total_cmp(&(b.y + b.h)))
                            .unwrap()
                            .id;
                        [s.targets.clone(), vec![top]].map(|removed| {
                            let stable = label_removal(&s, &removed, cfg).stable;
                            let faces: Vec<Face> = complement_faces(&s, &removed)
                                .into_iter()
                                .map(Face::from)
                                .collect();
                            let img = render_complement(&faces, &RenderConfig::default(), i);
                            (preprocess(&img), stable)
                        })
                    })
                    .collect::<Vec<_>>()
            })
        };
        let (a, b) = (half(0..10), half(10..20));
        let mut v = a.join().unwrap();
        v.extend(b.join().unwrap());
        v
    });
    let imgs: Vec<Vec<f32>> = labelled.iter().map(|(x, _)| x.clone()).collect();
    let p = cnn.predict(&imgs).unwrap();
    assert!(p.iter().all(|p| (0.0..=1.0).contains(p)));
    let right = p
        .iter()
        .zip(&labelled)
        .filter(|(p, (_, stable))| (**p >= 0.5) == *stable)
        .count();
    let stable_share = labelled.iter().filter(|(_, s)| *s).count() as f64 / 40.0;
    let acc = right as f64 / 40.0;
    eprintln!("committed CNN: {right}/40 right, stable share {stable_share:.2}");
    assert!(acc >= 0.8, "accuracy {acc} on 40 unseen scenes");
    assert!(
        acc > stable_share.max(1.0 - stable_share) + 0.05,
        "accuracy {acc} is no better than always answering the commoner class"
    );
}

#[test]
fn the_assessor_needs_the_image_and_reads_it() {
    let tmp = tempfile::tempdir().unwrap();
    let (_, path) = export_untrained(tmp.path(), 3);
    let cnn = CnnAssessor::load(&path, 1).unwrap();
    assert!(cnn.needs_image());
    let s = generate_scene(4242, 0, &[1], &PhysicsConfig::default());
    let mut c = Complement {
        faces: complement_faces(&s, &s.targets),
        removed: Vec::new(),
        shelf: s.shelf,
        friction: 0.5,
        noise_m: 0.0,
        image: None,
    };
    assert!(matches!(cnn.assess(&c), Err(AssessError::NoImage { .. })));
    let faces: Vec<Face> = c.faces.iter().copied().map(Face::from).collect();
    c.image = Some(render_complement(&faces, &RenderConfig::default(), 1));
    let r = cnn.assess(&c).unwrap();
    assert!((0.0..=1.0).contains(&r.p_stable));
    assert_eq!(r.stable, r.p_stable >= 0.5);
}

#[test]
fn bad_models_and_outputs_are_clear_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let missing = CnnAssessor::load(&tmp.path().join("none.onnx"), 1)
        .err()
        .unwrap()
        .to_string();
    assert!(
        missing.contains("not found") && missing.contains("stackpick train"),
        "{missing}"
    );
    let corrupt = tmp.path().join("corrupt.onnx");
    std::fs::write(
        &corrupt,
        (0..4096u32)
            .map(|i| (i.wrapping_mul(2654435761u32) >> 13) as u8)
            .collect::<Vec<_>>(),
    )
    .unwrap();
    let e = CnnAssessor::load(&corrupt, 1).err().unwrap().to_string();
    assert!(e.contains("not a valid ONNX model"), "{e}");
    // A real ONNX model with another input shape.
    let wrong = tmp.path().join("wrong.onnx");
    wrong_shape_model(&wrong);
    let e = CnnAssessor::load(&wrong, 1).err().unwrap().to_string();
    assert!(
        e.contains("is this a stackpick CNN") && e.contains("input"),
        "{e}"
    );
    // A NaN output (here from a NaN input) is refused, not passed on as a probability.
    let (_, path) = export_untrained(tmp.path(), 4);
    let cnn = CnnAssessor::load(&path, 1).unwrap();
    let nan = vec![f32::NAN; 3 * INPUT_H * INPUT_W];
    assert!(matches!(
        cnn.predict(&[nan]),
        Err(AssessError::NotFinite(_))
    ));
    let short = vec![0.5; 10];
    assert!(cnn.predict(&[short]).is_err());
}

#[derive(burn::module::Module, Debug)]
struct Other {
    fc: burn::nn::Linear,
}

impl Other {
    fn forward(&self, x: burn::tensor::Tensor<2>) -> burn::tensor::Tensor<2> {
        self.fc.forward(x)
    }
}

fn wrong_shape_model(path: &Path) {
    use burn_onnx::export::{AxisSpec, InputSpec, OnnxExporter};
    let device = burn::tensor::Device::flex();
    let m = Other {
        fc: burn::nn::LinearConfig::new(10, 1).init(&device),
    };
    let onnx = OnnxExporter::new()
        .export_dynamic(
            &m,
            burn::tensor::Tensor::<2>::zeros([1, 10], &device),
            burn::tensor::Tensor::<2>::zeros([2, 10], &device),
            &[InputSpec::new([
                AxisSpec::dynamic("batch"),
                AxisSpec::Static,
            ])],
            Other::forward,
        )
        .unwrap();
    onnx.save(path).unwrap();
}
