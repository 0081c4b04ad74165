//! Policies out (issue 28): `spac export POLICY --onnx OUT` checked against onnxruntime outside
//! spac (same actions as spac's own actor within 1e-5 on 1,000 random observations of every
//! game, both policy kinds), and an exported policy played in a Python environment by
//! `python -m spac_env_server play`, without spac running.
//!
//! The interpreter is the one of `env_server.rs` (`$SPAC_TEST_PYTHON`), which must import
//! onnxruntime and onnx; skipped with a `SKIPPED:` line otherwise.

use std::path::Path;
use std::process::Command;

use rand::{Rng, SeedableRng};
use spac_core::{PolicyKind, PolicySnapshot, PolicyVersion, Side};
use spac_env::GameKind;
use spac_model::inference::FastActor;
use spac_model::{Algo, AlgoConfig, new_trainer};

use crate::env_server::package_dir;
use crate::util::{python, python_lacks, run};

fn missing() -> Option<String> {
    python_lacks(
        "onnxruntime, onnx, spac_env_server",
        "pip install './crates/spac-env-server[test]'",
    )
}

fn f32_file(path: &Path, values: &[f32]) {
    let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    std::fs::write(path, bytes).unwrap();
}

/// Compares every `NAME.onnx` in `dir` with `NAME.obs` / `NAME.expected` (raw f32) in
/// onnxruntime; prints one line per model and fails past 1e-5.
const COMPARE: &str = r#"
import glob, json, os, sys
import numpy as np, onnx, onnxruntime as ort
worst = {}
for path in sorted(glob.glob(os.path.join(sys.argv[1], "*.onnx"))):
    stem = path[:-5]
    onnx.checker.check_model(onnx.load(path))
    s = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    obs_dim = s.get_inputs()[0].shape[1]
    obs = np.fromfile(stem + ".obs", dtype="<f4").reshape(-1, obs_dim)
    want = np.fromfile(stem + ".expected", dtype="<f4").reshape(obs.shape[0], -1)
    names = [o.name for o in s.get_outputs()]
    out = dict(zip(names, s.run(None, {"obs_0": obs})))
    assert out["version_number"].tolist() == [3.0], out["version_number"]
    assert out["memory_size"].tolist() == [0.0]
    assert out["continuous_action_output_shape"].tolist() == [want.shape[1]]
    assert np.array_equal(out["continuous_actions"], out["deterministic_continuous_actions"])
    worst[os.path.basename(stem)] = float(np.abs(out["continuous_actions"] - want).max())
print(json.dumps(worst))
"#;

#[test]
fn exported_policies_give_spacs_actions_in_onnxruntime_for_every_game() {
    if let Some(why) = missing() {
        println!("SKIPPED: {why}");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let mut rng = rand_pcg::Pcg64::seed_from_u64(2028);
    let mut cases = 0;
    for game in GameKind::ALL {
        for (algo, tag) in [(Algo::SpacDdpg, "ddpg"), (Algo::SpacPpo, "ppo")] {
            let spec = game.spec();
            let t = new_trainer(algo, &spec, &AlgoConfig::default(), 11).unwrap();
            let snap = t.snapshot(Side::One, PolicyVersion(5)).unwrap();
            let stem = dir.path().join(format!("{}-{tag}", spec.name));
            let file = stem.with_extension("safetensors");
            snap.save(&file).unwrap();
            // Push also goes out with environment bounds [0, 1]: actions (a + 1) / 2.
            let bounded = game == GameKind::Push && tag == "ddpg";
            let onnx = stem.with_extension("onnx");
            let mut args = vec![
                "export",
                file.to_str().unwrap(),
                "--onnx",
                onnx.to_str().unwrap(),
            ];
            if bounded {
                args.extend(["--action-bounds", "0,1"]);
            }
            let out = run(&args);
            assert!(
                out.status.success(),
                "{}",
                String::from_utf8_lossy(&out.stderr)
            );
            assert!(String::from_utf8_lossy(&out.stdout).contains("wrote "));
            let mut actor = FastActor::from_snapshot(&snap).unwrap();
            let (od, ad) = (snap.obs_dim(), snap.action_dim());
            let obs: Vec<f32> = (0..1000 * od)
                .map(|_| rng.random_range(-3.0..3.0))
                .collect();
            let mut expected = vec![0.0; 1000 * ad];
            for (o, a) in obs.chunks_exact(od).zip(expected.chunks_exact_mut(ad)) {
                actor.act_into(o, a);
                if bounded {
                    a.iter_mut().for_each(|v| *v = (*v + 1.0) / 2.0);
                }
            }
            f32_file(&stem.with_extension("obs"), &obs);
            f32_file(&stem.with_extension("expected"), &expected);
            cases += 1;
        }
    }
    let out = Command::new(python())
        .args(["-c", COMPARE, dir.path().to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let worst: std::collections::BTreeMap<String, f64> =
        serde_json::from_slice(&out.stdout).unwrap();
    println!("largest |onnxruntime - spac| per model: {worst:?}");
    assert_eq!(worst.len(), cases);
    for (model, w) in &worst {
        assert!(
            *w <= 1e-5,
            "{model}: onnxruntime differs from spac's actor by {w}"
        );
    }
    // An existing file is kept unless --force; a built-in player has nothing to export.
    let some = dir.path().join("push-ddpg");
    let (file, onnx) = (
        some.with_extension("safetensors"),
        some.with_extension("onnx"),
    );
    let out = run(&[
        "export",
        file.to_str().unwrap(),
        "--onnx",
        onnx.to_str().unwrap(),
    ]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("--force"));
    let out = run(&["export", "scripted", "--onnx", onnx.to_str().unwrap()]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("built-in player"));
    let out = run(&["export", "no/such.safetensors", "--onnx", "x.onnx"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("not found"));
}

/// A small deterministic actor of `sizes` (the tiny test environment's agent `a_0`: 3 → 2).
fn small_policy(sizes: &[usize]) -> PolicySnapshot {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(5);
    let layers = sizes
        .windows(2)
        .map(|io| {
            let w = (0..io[0] * io[1])
                .map(|_| rng.random_range(-0.5..0.5))
                .collect();
            let b = (0..io[1]).map(|_| rng.random_range(-0.1..0.1)).collect();
            (w, b)
        })
        .collect();
    PolicySnapshot {
        game: "runners".into(),
        kind: PolicyKind::Deterministic,
        activation: "relu".into(),
        sizes: sizes.to_vec(),
        layers,
        log_std: None,
        version: PolicyVersion(1),
    }
}

#[test]
fn an_exported_policy_plays_in_its_python_environment_without_spac() {
    if let Some(why) = missing() {
        println!("SKIPPED: {why}");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("runner.safetensors");
    small_policy(&[3, 16, 2]).save(&file).unwrap();
    let onnx = dir.path().join("runner.onnx");
    let out = run(&[
        "export",
        file.to_str().unwrap(),
        "--onnx",
        onnx.to_str().unwrap(),
        "--action-bounds",
        "-2,2",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let play = |args: &[&str]| {
        Command::new(python())
            .args(["-m", "spac_env_server", "play", "tiny:parallel_env"])
            .args(args)
            .env("PYTHONPATH", package_dir().join("tests"))
            .output()
            .unwrap()
    };
    let out = play(&[
        "--policy",
        onnx.to_str().unwrap(),
        "--episodes",
        "3",
        "--seed",
        "4",
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        text.contains("3 episodes of tiny:parallel_env: side 0 return"),
        "{text}"
    );
    // Side 1 sees 4 values: the 3-input policy does not fit it, and the error says so.
    let out = play(&["--policy", onnx.to_str().unwrap(), "--side", "1"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("agent `b_0` of side 1 has 4"),
        "{err}"
    );
}
