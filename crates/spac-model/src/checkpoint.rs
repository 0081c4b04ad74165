//! Saving and loading: policy-only [`PolicySnapshot`]s (small, for workers and the league) and
//! the complete training state of a (SPAC-)DDPG side (actor, critic, both targets, optimizer
//! moments, counters) as safetensors files. Loading checks the format, the exact tensor set,
//! every shape and dtype, and fails with a message naming what differs.

use std::path::Path;

use candle_core::{Device, Tensor, Var};
use spac_core::{PolicyKind, PolicySnapshot, PolicyVersion, TensorFile};

use crate::adam::Adam;
use crate::ddpg::Ddpg;
use crate::nets::{Activation, Mlp, to_vec};
use crate::{ModelError, Result};

/// Format tag of a DDPG side's training state.
pub const DDPG_SIDE_FORMAT: &str = "spac-ddpg-side/1";

fn activation_name(a: Activation) -> &'static str {
    match a {
        Activation::Relu => "relu",
        Activation::Tanh => "tanh",
    }
}

fn ckpt(path: &str, reason: String) -> ModelError {
    ModelError::Checkpoint {
        path: path.into(),
        reason,
    }
}

impl From<spac_core::TensorFileError> for ModelError {
    fn from(e: spac_core::TensorFileError) -> Self {
        use spac_core::TensorFileError as E;
        match e {
            E::Format { path, reason } => ModelError::Checkpoint {
                path,
                reason: format!("not a valid safetensors file: {reason}"),
            },
            E::Content { path, reason } => ModelError::Checkpoint { path, reason },
            E::Io { path, source } => ModelError::Io { path, source },
        }
    }
}

/// A deterministic actor's snapshot.
pub fn deterministic_snapshot(
    game: &str,
    actor: &Mlp,
    version: PolicyVersion,
) -> Result<PolicySnapshot> {
    Ok(PolicySnapshot {
        game: game.into(),
        kind: PolicyKind::Deterministic,
        activation: activation_name(actor.activation()).into(),
        sizes: actor.sizes().to_vec(),
        layers: actor.to_layers()?,
        log_std: None,
        version,
    })
}

/// A Gaussian actor's snapshot: mean network (`tanh`-squashed) and log standard deviation.
pub fn gaussian_snapshot(
    game: &str,
    mean: &Mlp,
    log_std: &Var,
    version: PolicyVersion,
) -> Result<PolicySnapshot> {
    Ok(PolicySnapshot {
        game: game.into(),
        kind: PolicyKind::Gaussian,
        activation: activation_name(mean.activation()).into(),
        sizes: mean.sizes().to_vec(),
        layers: mean.to_layers()?,
        log_std: Some(to_vec(log_std.as_tensor())?),
        version,
    })
}

/// Rebuilds the actor network of a snapshot (shapes were verified when it was loaded), checking
/// that it fits a game with `obs_dim` observations and `action_dim` actions.
pub fn actor_from_snapshot(s: &PolicySnapshot, obs_dim: usize, action_dim: usize) -> Result<Mlp> {
    if s.obs_dim() != obs_dim || s.action_dim() != action_dim {
        return Err(ckpt(
            "<snapshot>",
            format!(
                "policy for {} maps {} observations to {} actions; this game needs {obs_dim} -> {action_dim}",
                s.game,
                s.obs_dim(),
                s.action_dim()
            ),
        ));
    }
    let act = match s.activation.as_str() {
        "tanh" => Activation::Tanh,
        _ => Activation::Relu,
    };
    Mlp::from_layers(&s.sizes, act, &s.layers, &Device::Cpu)
}

fn put_vars(f: &mut TensorFile, named: Vec<(String, Var)>) -> Result<()> {
    for (n, v) in named {
        f.insert(n, v.dims().to_vec(), to_vec(v.as_tensor())?);
    }
    Ok(())
}

fn put_adam(f: &mut TensorFile, prefix: &str, opt: &Adam) -> Result<()> {
    let (m, v) = opt.moments();
    for (i, (a, b)) in m.iter().zip(v).enumerate() {
        f.insert(format!("{prefix}.m.{i}"), a.dims().to_vec(), to_vec(a)?);
        f.insert(format!("{prefix}.v.{i}"), b.dims().to_vec(), to_vec(b)?);
    }
    f.metadata
        .insert(format!("{prefix}.steps"), opt.steps().to_string());
    Ok(())
}

/// The complete training state of DDPG side `side`.
pub fn save_ddpg_side(d: &Ddpg, side: usize) -> Result<TensorFile> {
    let s = d.side(side);
    let mut f = TensorFile::default();
    put_vars(&mut f, s.actor.named_vars("actor"))?;
    put_vars(&mut f, s.critic.named_vars("critic"))?;
    put_vars(&mut f, s.target_actor.named_vars("target_actor"))?;
    put_vars(&mut f, s.target_critic.named_vars("target_critic"))?;
    put_adam(&mut f, "opt.actor", &s.actor_opt)?;
    put_adam(&mut f, "opt.critic", &s.critic_opt)?;
    let m = &mut f.metadata;
    m.insert("format".into(), DDPG_SIDE_FORMAT.into());
    m.insert("game".into(), d.spec().name.into());
    m.insert("side".into(), side.to_string());
    m.insert("updates".into(), s.updates.to_string());
    m.insert("actor_sizes".into(), format!("{:?}", s.actor.sizes()));
    m.insert("critic_sizes".into(), format!("{:?}", s.critic.sizes()));
    m.insert(
        "config".into(),
        serde_json::to_string(d.config()).map_err(|e| ModelError::Config(e.to_string()))?,
    );
    Ok(f)
}

fn set_vars(f: &TensorFile, named: Vec<(String, Var)>, path: &str) -> Result<()> {
    for (n, v) in named {
        let t = f.expect(&n, v.dims(), path)?;
        v.set(&Tensor::from_slice(&t.data, v.dims(), &Device::Cpu)?)?;
    }
    Ok(())
}

fn take_adam(
    f: &TensorFile,
    prefix: &str,
    opt: &mut Adam,
    dims: &[Vec<usize>],
    path: &str,
) -> Result<()> {
    let (mut m, mut v) = (Vec::new(), Vec::new());
    for (i, d) in dims.iter().enumerate() {
        m.push(Tensor::from_slice(
            &f.expect(&format!("{prefix}.m.{i}"), d, path)?.data,
            d.as_slice(),
            &Device::Cpu,
        )?);
        v.push(Tensor::from_slice(
            &f.expect(&format!("{prefix}.v.{i}"), d, path)?.data,
            d.as_slice(),
            &Device::Cpu,
        )?);
    }
    let steps = f
        .meta(&format!("{prefix}.steps"), path)?
        .parse::<u64>()
        .map_err(|e| ckpt(path, format!("{prefix}.steps: {e}")))?;
    opt.restore(m, v, steps)
}

/// Restores side `side` of `d` from a file written by [`save_ddpg_side`]. The file must be for the
/// same game and architecture; nothing is changed if any check fails.
pub fn load_ddpg_side(d: &mut Ddpg, side: usize, f: &TensorFile, path: &str) -> Result<()> {
    let format = f.meta("format", path)?;
    if format != DDPG_SIDE_FORMAT {
        return Err(ckpt(
            path,
            format!("format `{format}` is not `{DDPG_SIDE_FORMAT}`"),
        ));
    }
    let game = f.meta("game", path)?;
    if game != d.spec().name {
        return Err(ckpt(
            path,
            format!(
                "checkpoint is for game `{game}`, this learner plays `{}`",
                d.spec().name
            ),
        ));
    }
    let s = d.side(side);
    // Check every tensor before touching anything.
    let nets = [
        s.actor.named_vars("actor"),
        s.critic.named_vars("critic"),
        s.target_actor.named_vars("target_actor"),
        s.target_critic.named_vars("target_critic"),
    ];
    let mut expected = 0;
    for named in &nets {
        for (n, v) in named {
            f.expect(n, v.dims(), path)?;
            expected += 1;
        }
    }
    let adims = |m: &Mlp| {
        m.vars()
            .iter()
            .map(|v| v.dims().to_vec())
            .collect::<Vec<_>>()
    };
    let (ad, cd) = (adims(&s.actor), adims(&s.critic));
    for (prefix, dims) in [("opt.actor", &ad), ("opt.critic", &cd)] {
        for (i, dim) in dims.iter().enumerate() {
            f.expect(&format!("{prefix}.m.{i}"), dim, path)?;
            f.expect(&format!("{prefix}.v.{i}"), dim, path)?;
        }
        f.meta(&format!("{prefix}.steps"), path)?;
    }
    expected += 2 * (ad.len() + cd.len());
    if f.tensors.len() != expected {
        return Err(ckpt(
            path,
            format!(
                "{} tensors, expected {expected}: the architecture differs",
                f.tensors.len()
            ),
        ));
    }
    let updates = f
        .meta("updates", path)?
        .parse::<u64>()
        .map_err(|e| ckpt(path, format!("updates: {e}")))?;
    for named in nets {
        set_vars(f, named, path)?;
    }
    let s = d.side_mut(side);
    take_adam(f, "opt.actor", &mut s.actor_opt, &ad, path)?;
    take_adam(f, "opt.critic", &mut s.critic_opt, &cd, path)?;
    s.updates = updates;
    Ok(())
}

/// Saves both sides of `d` to `dir/side0.safetensors` and `dir/side1.safetensors` (atomically,
/// each) and side 0's policy to `dir/policy0.safetensors`, side 1's to `dir/policy1.safetensors`.
pub fn save_ddpg(d: &Ddpg, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|source| ModelError::Io {
        path: dir.display().to_string(),
        source,
    })?;
    for side in 0..2 {
        save_ddpg_side(d, side)?.save(&dir.join(format!("side{side}.safetensors")))?;
        deterministic_snapshot(
            d.spec().name,
            &d.side(side).actor,
            PolicyVersion(d.side(side).updates),
        )?
        .save(&dir.join(format!("policy{side}.safetensors")))?;
    }
    Ok(())
}

/// Loads both sides saved by [`save_ddpg`].
pub fn load_ddpg(d: &mut Ddpg, dir: &Path) -> Result<()> {
    let files = (0..2)
        .map(|side| {
            let p = dir.join(format!("side{side}.safetensors"));
            Ok((TensorFile::load(&p)?, p.display().to_string()))
        })
        .collect::<Result<Vec<_>>>()?;
    for (side, (f, p)) in files.iter().enumerate() {
        load_ddpg_side(d, side, f, p)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::DdpgConfig;
    use crate::nets::matrix;
    use crate::replay::{ReplayBuffer, Transition};
    use spac_env::GameKind;

    fn trained(seed: u64) -> Ddpg {
        let spec = GameKind::Push.spec();
        let mut rb = ReplayBuffer::new(&spec, 64).unwrap();
        for k in 0..64 {
            let v = |n: usize| {
                (0..n)
                    .map(|i| ((k + i) % 7) as f32 * 0.1)
                    .collect::<Vec<f32>>()
            };
            let (o, e, a, r) = (v(8), v(12), v(4), v(2));
            rb.push(&Transition {
                obs: &o,
                extra: &e,
                actions: &a,
                rewards: &r,
                next_obs: &o,
                next_extra: &e,
                terminated: false,
            })
            .unwrap();
        }
        let mut d = Ddpg::new(
            &spec,
            DdpgConfig {
                batch_size: 16,
                ..DdpgConfig::default()
            },
            seed,
        )
        .unwrap();
        for _ in 0..5 {
            d.update(0, &rb).unwrap();
            d.update(1, &rb).unwrap();
        }
        d
    }

    fn actions(d: &Ddpg, side: usize) -> Vec<f32> {
        let obs: Vec<f32> = (0..12).map(|i| i as f32 * 0.1 - 0.5).collect();
        let mut out = vec![0.0; 6];
        d.act(side, &obs, &mut out).unwrap();
        out
    }

    fn q(d: &Ddpg, side: usize) -> Vec<f32> {
        let x = matrix(
            &vec![0.2; d.side(side).critic.input_dim()],
            d.side(side).critic.input_dim(),
            &Device::Cpu,
        )
        .unwrap();
        to_vec(&d.side(side).target_critic.forward(&x).unwrap()).unwrap()
    }

    #[test]
    fn training_state_round_trips_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let a = trained(1);
        save_ddpg(&a, dir.path()).unwrap();
        let mut b = Ddpg::new(a.spec(), a.config().clone(), 99).unwrap();
        assert_ne!(actions(&a, 0), actions(&b, 0));
        load_ddpg(&mut b, dir.path()).unwrap();
        for side in 0..2 {
            assert_eq!(
                actions(&a, side),
                actions(&b, side),
                "side {side} acts differently after loading"
            );
            assert_eq!(
                q(&a, side),
                q(&b, side),
                "side {side}'s target critic differs"
            );
            assert_eq!(b.side(side).updates, 5);
            assert_eq!(b.side(side).critic_opt.steps(), 5);
            assert_eq!(
                to_vec(&b.side(side).actor_opt.moments().1[0]).unwrap(),
                to_vec(&a.side(side).actor_opt.moments().1[0]).unwrap()
            );
        }
        // The policy-only snapshot rebuilds the same actor.
        let snap = PolicySnapshot::load(&dir.path().join("policy1.safetensors")).unwrap();
        let actor = actor_from_snapshot(&snap, 4, 2).unwrap();
        let obs = matrix(&[0.1, 0.2, -0.3, 0.4], 4, &Device::Cpu).unwrap();
        let want = to_vec(&a.side(1).actor.forward(&obs).unwrap()).unwrap();
        assert_eq!(to_vec(&actor.forward(&obs).unwrap()).unwrap(), want);
        assert!(
            actor_from_snapshot(&snap, 13, 2)
                .unwrap_err()
                .to_string()
                .contains("needs 13 -> 2")
        );
    }

    #[test]
    fn corrupt_or_mismatched_checkpoints_are_rejected_and_change_nothing() {
        let dir = tempfile::tempdir().unwrap();
        save_ddpg(&trained(1), dir.path()).unwrap();
        // Another architecture.
        let spec = GameKind::Push.spec();
        let mut wide = Ddpg::new(
            &spec,
            DdpgConfig {
                critic_hidden: vec![32, 32],
                ..DdpgConfig::default()
            },
            3,
        )
        .unwrap();
        let before = q(&wide, 0);
        let err = load_ddpg(&mut wide, dir.path()).unwrap_err().to_string();
        assert!(
            err.contains("shape") && err.contains("side0.safetensors"),
            "{err}"
        );
        assert_eq!(q(&wide, 0), before, "a failed load changed the networks");
        // Another critic input (a different critic input size).
        let mut local = Ddpg::new(
            &spec,
            DdpgConfig {
                critic_input: crate::CriticInput::Local,
                ..DdpgConfig::default()
            },
            3,
        )
        .unwrap();
        assert!(load_ddpg(&mut local, dir.path()).is_err());
        // Another game.
        let mut pong = Ddpg::new(&GameKind::Pong.spec(), DdpgConfig::default(), 3).unwrap();
        assert!(
            load_ddpg(&mut pong, dir.path())
                .unwrap_err()
                .to_string()
                .contains("game `push`")
        );
        // A truncated file.
        let p = dir.path().join("side0.safetensors");
        let mut bytes = std::fs::read(&p).unwrap();
        let n = bytes.len();
        bytes.truncate(n - 10);
        std::fs::write(&p, &bytes).unwrap();
        let mut d = trained(2);
        let err = load_ddpg(&mut d, dir.path()).unwrap_err().to_string();
        assert!(err.contains("not a valid safetensors"), "{err}");
        // A missing file.
        std::fs::remove_file(&p).unwrap();
        assert!(matches!(
            load_ddpg(&mut d, dir.path()),
            Err(ModelError::Io { .. })
        ));
    }
}
