use super::*;

fn write_tensor(dir: &Path, name: &str, values: &[f32]) {
    let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    let view =
        safetensors::tensor::TensorView::new(safetensors::Dtype::F32, vec![values.len()], &bytes)
            .unwrap();
    let data = safetensors::serialize([("w", view)], None).unwrap();
    fs::write(dir.join(name), data).unwrap();
}

#[test]
fn non_finite_weights_are_refused_and_finite_ones_pass() {
    let dir = tempfile::tempdir().unwrap();
    write_tensor(dir.path(), "actor.safetensors", &[0.5, -1.0, 3e38]);
    fs::write(dir.path().join("notes.txt"), b"not a tensor file").unwrap();
    check_finite(dir.path()).unwrap();
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        write_tensor(dir.path(), "critic.safetensors", &[0.1, bad]);
        let e = check_finite(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains("critic.safetensors") && e.contains("non-finite"),
            "{e}"
        );
    }
}

fn state(env_steps: u64) -> LearnerState {
    LearnerState {
        run_id: "r".into(),
        game: "push".into(),
        algo: "spac-ddpg".into(),
        env_steps,
        next_version: 1,
        applied_replacement: 0,
        updates: [env_steps, env_steps],
    }
}

/// A checkpoint-looking directory with `state` (and a manifest, so it has a write time).
fn fake(root: &Path, name: &str, state: Option<&LearnerState>) -> PathBuf {
    let d = root.join(name);
    fs::create_dir_all(&d).unwrap();
    if let Some(s) = state {
        fs::write(d.join(STATE), serde_json::to_vec(s).unwrap()).unwrap();
    }
    fs::write(d.join(MANIFEST), b"[]").unwrap();
    d
}

#[test]
fn checkpoints_are_ordered_by_what_they_record_not_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let leftover = fake(root, "ckpt-99999999999999-9999999999", None);
    let renamed = fake(root, "ckpt-99999999999998-0000000001", Some(&state(10)));
    let newer = fake(root, "ckpt-00000000000500-0000000500", Some(&state(500)));
    let newest = fake(root, "ckpt-00000000000900-0000000900", Some(&state(900)));
    assert_eq!(
        list(root),
        [
            newest.clone(),
            newer.clone(),
            renamed.clone(),
            leftover.clone()
        ]
    );
    // Pruning to one keeps the newest and the one just written, deletes what it recognises
    // and leaves the unreadable leftover alone.
    prune(root, 1, &newer);
    assert_eq!(list(root), [newest, newer, leftover]);
}
