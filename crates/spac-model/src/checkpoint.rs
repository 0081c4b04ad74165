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

fn parse_u64(f: &TensorFile, key: &str, path: &str) -> Result<u64> {
    f.meta(key, path)?
        .parse::<u64>()
        .map_err(|e| ckpt(path, format!("metadata `{key}`: {e}")))
}

/// Writes a side's training state: every named parameter, every optimizer's moments and step
/// count, and the metadata loaders check.
fn save_side(
    header: [(&str, String); 4],
    named: Vec<(String, Var)>,
    opts: &[(&str, &Adam)],
) -> Result<TensorFile> {
    let mut f = TensorFile::default();
    put_vars(&mut f, named)?;
    for (prefix, opt) in opts {
        put_adam(&mut f, prefix, opt)?;
    }
    for (k, v) in header {
        f.metadata.insert(k.into(), v);
    }
    Ok(f)
}

/// Restores a side written by [`save_side`]: checks the format tag, the game, every tensor's
/// presence and shape and the exact tensor count before changing anything; returns the
/// `updates` counter.
fn load_side(
    f: &TensorFile,
    path: &str,
    format: &str,
    game: &str,
    named: Vec<(String, Var)>,
    opts: Vec<(&str, &mut Adam)>,
) -> Result<u64> {
    let found = f.meta("format", path)?;
    if found != format {
        return Err(ckpt(path, format!("format `{found}` is not `{format}`")));
    }
    let g = f.meta("game", path)?;
    if g != game {
        return Err(ckpt(
            path,
            format!("checkpoint is for game `{g}`, this learner plays `{game}`"),
        ));
    }
    for (n, v) in &named {
        f.expect(n, v.dims(), path)?;
    }
    let mut expected = named.len();
    let dims: Vec<Vec<Vec<usize>>> = opts
        .iter()
        .map(|(_, o)| o.moments().0.iter().map(|t| t.dims().to_vec()).collect())
        .collect();
    for ((prefix, _), dims) in opts.iter().zip(&dims) {
        for (i, dim) in dims.iter().enumerate() {
            f.expect(&format!("{prefix}.m.{i}"), dim, path)?;
            f.expect(&format!("{prefix}.v.{i}"), dim, path)?;
        }
        parse_u64(f, &format!("{prefix}.steps"), path)?;
        expected += 2 * dims.len();
    }
    if f.tensors.len() != expected {
        return Err(ckpt(
            path,
            format!(
                "{} tensors, expected {expected}: the architecture differs",
                f.tensors.len()
            ),
        ));
    }
    let updates = parse_u64(f, "updates", path)?;
    set_vars(f, named, path)?;
    for ((prefix, opt), dims) in opts.into_iter().zip(&dims) {
        take_adam(f, prefix, opt, dims, path)?;
    }
    Ok(updates)
}

fn header(format: &str, game: &str, updates: u64, config: String) -> [(&'static str, String); 4] {
    [
        ("format", format.into()),
        ("game", game.into()),
        ("updates", updates.to_string()),
        ("config", config),
    ]
}

fn config_json<T: serde::Serialize>(c: &T) -> Result<String> {
    serde_json::to_string(c).map_err(|e| ModelError::Config(e.to_string()))
}

fn ddpg_named(s: &crate::ddpg::DdpgSide) -> Vec<(String, Var)> {
    let mut v = s.actor.named_vars("actor");
    v.extend(s.critic.named_vars("critic"));
    v.extend(s.target_actor.named_vars("target_actor"));
    v.extend(s.target_critic.named_vars("target_critic"));
    v
}

/// The complete training state of DDPG side `side`: actor, critic, both targets, both
/// optimizers' moments and step counts, the update counter and the config.
pub fn save_ddpg_side(d: &Ddpg, side: usize) -> Result<TensorFile> {
    let s = d.side(side);
    save_side(
        header(
            DDPG_SIDE_FORMAT,
            d.spec().name,
            s.updates,
            config_json(d.config())?,
        ),
        ddpg_named(s),
        &[("opt.actor", &s.actor_opt), ("opt.critic", &s.critic_opt)],
    )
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
        for (kind, out) in [("m", &mut m), ("v", &mut v)] {
            let t = f.expect(&format!("{prefix}.{kind}.{i}"), d, path)?;
            out.push(Tensor::from_slice(&t.data, d.as_slice(), &Device::Cpu)?);
        }
    }
    opt.restore(m, v, parse_u64(f, &format!("{prefix}.steps"), path)?)
}

/// Restores side `side` of `d` from a file written by [`save_ddpg_side`]. The file must be for the
/// same game and architecture; nothing is changed if any check fails.
pub fn load_ddpg_side(d: &mut Ddpg, side: usize, f: &TensorFile, path: &str) -> Result<()> {
    let game = d.spec().name;
    let s = d.side_mut(side);
    let named = ddpg_named(s);
    let updates = load_side(
        f,
        path,
        DDPG_SIDE_FORMAT,
        game,
        named,
        vec![
            ("opt.actor", &mut s.actor_opt),
            ("opt.critic", &mut s.critic_opt),
        ],
    )?;
    s.updates = updates;
    Ok(())
}

/// Format tag of a PPO side's training state.
pub const PPO_SIDE_FORMAT: &str = "spac-ppo-side/1";

fn ppo_named(s: &crate::ppo::learner::PpoSide) -> Vec<(String, Var)> {
    let mut v = s.actor.named_vars("actor");
    v.push(("actor.log_std".into(), s.log_std.clone()));
    v.extend(s.critic.named_vars("critic"));
    v
}

/// The complete training state of PPO side `side`: mean network, log-std, value critic, both
/// optimizers, the update counter and the config.
pub fn save_ppo_side(p: &crate::PpoLearner, side: usize) -> Result<TensorFile> {
    use crate::selfplay::SelfPlayLearner;
    let s = p.side(side)?;
    save_side(
        header(
            PPO_SIDE_FORMAT,
            p.spec().name,
            s.updates,
            config_json(p.config())?,
        ),
        ppo_named(s),
        &[("opt.actor", &s.actor_opt), ("opt.critic", &s.critic_opt)],
    )
}

/// Restores PPO side `side` from a file written by [`save_ppo_side`]; nothing changes on error.
/// The rollout in progress is kept: it is the caller's choice to resume collecting.
pub fn load_ppo_side(
    p: &mut crate::PpoLearner,
    side: usize,
    f: &TensorFile,
    path: &str,
) -> Result<()> {
    use crate::selfplay::SelfPlayLearner;
    let game = p.spec().name;
    let s = p.side_mut(side)?;
    let named = ppo_named(s);
    let updates = load_side(
        f,
        path,
        PPO_SIDE_FORMAT,
        game,
        named,
        vec![
            ("opt.actor", &mut s.actor_opt),
            ("opt.critic", &mut s.critic_opt),
        ],
    )?;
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

    #[test]
    fn ppo_side_round_trips_and_rejects_a_ddpg_file() {
        use crate::selfplay::SelfPlayLearner;
        use crate::{PpoConfig, PpoLearner};
        let spec = GameKind::Pong.spec();
        let a = PpoLearner::new(&spec, PpoConfig::default(), 1).unwrap();
        let mut b = PpoLearner::new(&spec, PpoConfig::default(), 2).unwrap();
        let f = TensorFile::from_bytes(&save_ppo_side(&a, 0).unwrap().to_bytes().unwrap(), "p")
            .unwrap();
        load_ppo_side(&mut b, 1, &f, "p").unwrap();
        let obs: Vec<f32> = (0..13).map(|i| i as f32 * 0.05).collect();
        let (mut x, mut y) = ([0.0; 2], [0.0; 2]);
        a.policy(0).unwrap().act(&obs, &mut x);
        b.policy(1).unwrap().act(&obs, &mut y);
        assert_eq!(x, y);
        assert_eq!(
            to_vec(b.side(1).unwrap().log_std.as_tensor()).unwrap(),
            to_vec(a.side(0).unwrap().log_std.as_tensor()).unwrap()
        );
        let ddpg = save_ddpg_side(&trained(1), 0).unwrap();
        let err = load_ppo_side(&mut b, 0, &ddpg, "d")
            .unwrap_err()
            .to_string();
        assert!(err.contains("is not `spac-ppo-side/1`"), "{err}");
    }
}
