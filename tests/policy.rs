//! Policy bundles: ONNX written from Rust runs the same in tract and in onnxruntime; bundles
//! load in both actor layouts; bad bundles give clear errors.

mod common;

use std::path::{Path, PathBuf};

use fame::policy::onnx_writer::{self, HistoryOrder, Mlp};
use fame::policy::{ActorSpec, BundleError, Manifest, OnnxNet, PaperNetworks, PolicyBundle, Variant, write_bundle};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

fn tmp(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn paper_bundle(dir: &Path, variant: Variant, order: HistoryOrder, seed: u64) -> (Manifest, PaperNetworks) {
    let manifest = Manifest::paper(variant, variant.label(), order);
    let nets = PaperNetworks::random(&manifest, &mut StdRng::seed_from_u64(seed));
    write_bundle(dir, &manifest, &nets.graphs(&manifest)).unwrap();
    (manifest, nets)
}

fn random_inputs(n: usize, size: usize, rng: &mut StdRng) -> Vec<Vec<f32>> {
    (0..n).map(|_| (0..size).map(|_| rng.random_range(-2.0..2.0)).collect()).collect()
}

#[test]
fn written_onnx_agrees_in_tract_onnxruntime_and_directly() {
    let mut rng = StdRng::seed_from_u64(1);
    let mut cases = Vec::new();
    let mut expected = Vec::new();
    for (variant, order) in [(Variant::Fame, HistoryOrder::NewestFirst), (Variant::Base, HistoryOrder::NewestLast)] {
        let dir = tmp(&format!("onnx_{}", variant.label()));
        let (manifest, nets) = paper_bundle(&dir, variant, order, 3);
        let size = manifest.actor_input_size();
        assert_eq!(size, if variant == Variant::Fame { 252 } else { 228 });
        let inputs = random_inputs(10, size, &mut rng);
        let mut actor =
            OnnxNet::load(&dir.join("actor.onnx"), "obs", size, &[("actions", Some(12)), ("him", Some(35))]).unwrap();
        let mut rows = Vec::new();
        for x in &inputs {
            let tract = actor.run(x).unwrap();
            let (actions, him) =
                onnx_writer::him_actor_forward(&nets.estimator, &nets.head, manifest.step_size(), 3, order, x);
            for (a, b) in tract[0].iter().zip(&actions).chain(tract[1].iter().zip(&him)) {
                assert!((a - b).abs() <= 1e-5 * b.abs().max(1.0), "tract {a} vs direct {b}");
            }
            rows.push(tract);
        }
        cases.push(serde_json::json!({"model": dir.join("actor.onnx"), "input_name": "obs", "inputs": inputs}));
        expected.push(rows);
        if let Some(encoder) = &nets.encoder {
            let inputs = random_inputs(10, 21, &mut rng);
            let mut net = OnnxNet::load(&dir.join("encoder.onnx"), "x_enc", 21, &[("z", Some(8))]).unwrap();
            let mut rows = Vec::new();
            for x in &inputs {
                let tract = net.run(x).unwrap();
                for (a, b) in tract[0].iter().zip(encoder.forward(x)) {
                    assert!((a - b).abs() <= 1e-5 * b.abs().max(1.0));
                }
                rows.push(tract);
            }
            cases.push(serde_json::json!({"model": dir.join("encoder.onnx"), "input_name": "x_enc", "inputs": inputs}));
            expected.push(rows);
        }
    }
    let file = tmp("onnxruntime_cases").join("cases.json");
    std::fs::write(&file, serde_json::to_string(&cases).unwrap()).unwrap();
    let out: serde_json::Value =
        serde_json::from_str(&common::run_reference("onnxruntime_run.py", &[file.to_str().unwrap()])).unwrap();
    let mut worst = 0.0f64;
    for (case, rows) in out["cases"].as_array().unwrap().iter().zip(&expected) {
        for (ort_row, tract_row) in case.as_array().unwrap().iter().zip(rows) {
            // onnxruntime returns outputs by graph order: actions, him (actor) or z (encoder).
            let names: Vec<&str> = if tract_row.len() == 2 { vec!["actions", "him"] } else { vec!["z"] };
            for (name, tract) in names.iter().zip(tract_row) {
                let ort: Vec<f64> = ort_row[*name].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
                assert_eq!(ort.len(), tract.len());
                for (a, b) in tract.iter().zip(&ort) {
                    let d = (*a as f64 - b).abs();
                    worst = worst.max(d);
                    assert!(d <= 1e-5, "{name}: tract {a} onnxruntime {b}");
                }
            }
        }
    }
    eprintln!("tract vs onnxruntime {}: worst |diff| {worst:.2e}", out["onnxruntime_version"]);
}

#[test]
fn bundles_load_with_one_or_two_actor_graphs() {
    let dir = tmp("bundle_fame");
    paper_bundle(&dir, Variant::Fame, HistoryOrder::NewestFirst, 4);
    let bundle = PolicyBundle::load(&dir).unwrap();
    assert!(bundle.encoder.is_some());
    assert_eq!(bundle.action_motors, (0..12).collect::<Vec<_>>());

    // A policy brought from elsewhere, exported as two graphs (estimator, then head).
    let dir = tmp("bundle_two_graphs");
    let mut manifest = Manifest::paper(Variant::BaseCurr, "two", HistoryOrder::NewestLast);
    manifest.actor = ActorSpec::TwoGraphs {
        estimator: "estimator.onnx".into(),
        estimator_input: "history".into(),
        estimator_output: "him".into(),
        policy: "policy.onnx".into(),
        policy_input: "x".into(),
        policy_output: "a".into(),
    };
    let mut rng = StdRng::seed_from_u64(5);
    let estimator = Mlp::random(&[228, 64, 35], &mut rng);
    let head = Mlp::random(&[76 + 35, 64, 12], &mut rng);
    write_bundle(
        &dir,
        &manifest,
        &[
            ("estimator.onnx", onnx_writer::mlp_graph(&estimator, "history", "him", "")),
            ("policy.onnx", onnx_writer::mlp_graph(&head, "x", "a", "")),
        ],
    )
    .unwrap();
    let bundle = PolicyBundle::load(&dir).unwrap();
    assert!(bundle.encoder.is_none());
}

fn load_error(dir: &Path) -> String {
    match PolicyBundle::load(dir) {
        Ok(_) => panic!("{} loaded although it is broken", dir.display()),
        Err(e) => e.to_string(),
    }
}

#[test]
fn bad_bundles_give_clear_errors() {
    // No folder, no manifest.
    let dir = tmp("bad_missing");
    assert!(matches!(PolicyBundle::load(&dir), Err(BundleError::MissingFile(_))));
    // Manifest not JSON, or missing a field.
    std::fs::write(dir.join("manifest.json"), "{ not json").unwrap();
    assert!(load_error(&dir).contains("manifest"));
    let good = Manifest::paper(Variant::Fame, "x", HistoryOrder::NewestFirst);
    let mut value = serde_json::to_value(&good).unwrap();
    value.as_object_mut().unwrap().remove("actor");
    std::fs::write(dir.join("manifest.json"), value.to_string()).unwrap();
    assert!(load_error(&dir).contains("actor"), "{}", load_error(&dir));

    // Inconsistent fields.
    type Edit = Box<dyn Fn(&mut Manifest)>;
    let cases: Vec<(Edit, &str)> = vec![
        (Box::new(|m| m.kp.pop().map(|_| ()).unwrap()), "`kp` has 26 values"),
        (Box::new(|m| m.encoder = None), "needs an `encoder`"),
        (Box::new(|m| m.format = "other/9".into()), "format"),
        (Box::new(|m| m.action.joints[0] = "left_hand_joint".into()), "left_hand_joint"),
        (Box::new(|m| m.joints.swap(0, 1)), "motor order"),
        (Box::new(|m| m.observation.history_length = 4), "latent_history"),
    ];
    for (k, (edit, expected)) in cases.iter().enumerate() {
        let dir = tmp(&format!("bad_case_{k}"));
        let (mut manifest, nets) = paper_bundle(&dir, Variant::Fame, HistoryOrder::NewestFirst, 6);
        let graphs = nets.graphs(&manifest);
        edit(&mut manifest);
        write_bundle(&dir, &manifest, &graphs).unwrap();
        let error = load_error(&dir);
        assert!(error.contains(expected), "case {k}: `{error}` lacks `{expected}`");
    }

    // Missing graph file, garbage graph, wrong input size, wrong output name.
    let dir = tmp("bad_graphs");
    let (manifest, nets) = paper_bundle(&dir, Variant::Fame, HistoryOrder::NewestFirst, 7);
    std::fs::remove_file(dir.join("encoder.onnx")).unwrap();
    assert!(matches!(PolicyBundle::load(&dir), Err(BundleError::MissingFile(f)) if f.ends_with("encoder.onnx")));
    std::fs::write(dir.join("encoder.onnx"), b"definitely not protobuf").unwrap();
    assert!(load_error(&dir).contains("not a readable ONNX model"));
    let mut rng = StdRng::seed_from_u64(8);
    let wrong = Mlp::random(&[20, 8, 8], &mut rng);
    std::fs::write(dir.join("encoder.onnx"), onnx_writer::mlp_graph(&wrong, "x_enc", "z", "")).unwrap();
    assert!(load_error(&dir).contains("does not take a [1, 21] input"), "{}", load_error(&dir));
    let renamed = nets.encoder.as_ref().unwrap();
    std::fs::write(dir.join("encoder.onnx"), onnx_writer::mlp_graph(renamed, "x_enc", "latent", "")).unwrap();
    assert!(load_error(&dir).contains("no output named `z`"), "{}", load_error(&dir));
    let _ = manifest;
}
