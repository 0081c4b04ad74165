//! Saving and loading, the generic part: policy-only [`PolicySnapshot`]s (small, for workers and
//! the league) built from an actor network, and the safetensors layout of a side's complete
//! training state (named parameters, each optimizer's moments and step count, a header the
//! loader checks). Loading checks the format, the game, the exact tensor set, every shape and
//! dtype, and fails with a message naming what differs. Each algorithm says which networks and
//! optimizers make up its side: [`crate::ddpg::save`], [`crate::ppo::save`].

use std::path::Path;

use candle_core::{Device, Tensor, Var};
use spac_core::{PolicyKind, PolicySnapshot, PolicyVersion, TensorFile};
use spac_env::SIDES;

use crate::adam::Adam;
use crate::nets::{Activation, Mlp, to_vec};
use crate::{ModelError, Result};

fn activation_name(a: Activation) -> &'static str {
    match a {
        Activation::Relu => "relu",
        Activation::Tanh => "tanh",
    }
}

pub(crate) fn ckpt(path: &str, reason: String) -> ModelError {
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

pub(crate) fn parse_u64(f: &TensorFile, key: &str, path: &str) -> Result<u64> {
    f.meta(key, path)?
        .parse::<u64>()
        .map_err(|e| ckpt(path, format!("metadata `{key}`: {e}")))
}

/// Key prefixes of a side's two optimizers (every algorithm has an actor and a critic one).
const OPTIMIZERS: [&str; 2] = ["opt.actor", "opt.critic"];

/// Writes a side's training state: every named parameter, the actor's and the critic's
/// optimizer (moments and step count), and the metadata loaders check (format tag, game, the
/// side's update counter, the config as JSON).
pub(crate) fn save_side<C: serde::Serialize>(
    format: &str,
    game: &str,
    updates: u64,
    config: &C,
    named: Vec<(String, Var)>,
    opts: [&Adam; 2],
) -> Result<TensorFile> {
    let mut f = TensorFile::default();
    put_vars(&mut f, named)?;
    for (prefix, opt) in OPTIMIZERS.into_iter().zip(opts) {
        put_adam(&mut f, prefix, opt)?;
    }
    let config = serde_json::to_string(config)
        .map_err(|e| ModelError::Internal(format!("config to JSON: {e}")))?;
    for (k, v) in [
        ("format", format.to_string()),
        ("game", game.to_string()),
        ("updates", updates.to_string()),
        ("config", config),
    ] {
        f.metadata.insert(k.into(), v);
    }
    Ok(f)
}

/// Restores a side written by [`save_side`]: checks the format tag, the game, every tensor's
/// presence and shape and the exact tensor count before changing anything; returns the
/// `updates` counter.
pub(crate) fn load_side(
    f: &TensorFile,
    path: &str,
    format: &str,
    game: &str,
    named: Vec<(String, Var)>,
    opts: [&mut Adam; 2],
) -> Result<u64> {
    let opts: Vec<(&str, &mut Adam)> = OPTIMIZERS.into_iter().zip(opts).collect();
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

pub(crate) fn set_vars(f: &TensorFile, named: Vec<(String, Var)>, path: &str) -> Result<()> {
    for (n, v) in named {
        let t = f.expect(&n, v.dims(), path)?;
        v.set(&Tensor::from_slice(&t.data, v.dims(), &Device::Cpu)?)?;
    }
    Ok(())
}

pub(crate) fn take_adam(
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

/// The side files `dir/side0.safetensors`, `dir/side1.safetensors`, each with its path: all are
/// read (and parsed) before any is applied, so a missing or corrupt one changes nothing.
pub(crate) fn load_side_files(dir: &Path) -> Result<Vec<(TensorFile, String)>> {
    (0..SIDES)
        .map(|side| {
            let p = dir.join(format!("side{side}.safetensors"));
            Ok((TensorFile::load(&p)?, p.display().to_string()))
        })
        .collect()
}
