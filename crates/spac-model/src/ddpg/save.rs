//! Saving and loading a (SPAC-)DDPG learner's complete training state: per side the actor, the
//! critic, both target networks, the averaged actor when kept, both optimizers' moments and step
//! counts, the update counter and the config, in the generic layout of [`crate::checkpoint`].

use std::path::Path;

use candle_core::Var;
use spac_core::{PolicyVersion, TensorFile};
use spac_env::SIDES;

use crate::checkpoint::{deterministic_snapshot, load_side, load_side_files, save_side};
use crate::ddpg::{Ddpg, DdpgSide};
use crate::{ModelError, Result};

/// Format tag of a DDPG side's training state.
pub const DDPG_SIDE_FORMAT: &str = "spac-ddpg-side/1";

/// The side's parameters by name; the averaged actor's only `with_average` (and only when the
/// side keeps one).
fn ddpg_named(s: &DdpgSide, with_average: bool) -> Vec<(String, Var)> {
    let mut v = s.actor.named_vars("actor");
    v.extend(s.critic.named_vars("critic"));
    v.extend(s.target_actor.named_vars("target_actor"));
    v.extend(s.target_critic.named_vars("target_critic"));
    if let Some(avg) = s.average_actor.as_ref().filter(|_| with_average) {
        v.extend(avg.named_vars(AVERAGE));
    }
    v
}

/// Name prefix of the averaged actor's parameters in a side's file.
const AVERAGE: &str = "average_actor";

/// The complete training state of DDPG side `side`: actor, critic, both targets, both
/// optimizers' moments and step counts, the update counter and the config.
pub fn save_ddpg_side(d: &Ddpg, side: usize) -> Result<TensorFile> {
    let s = d.side(side);
    save_side(
        DDPG_SIDE_FORMAT,
        &d.spec().name,
        s.updates,
        d.config(),
        ddpg_named(s, true),
        [&s.actor_opt, &s.critic_opt],
    )
}

/// Restores side `side` of `d` from a file written by [`save_ddpg_side`]. The file must be for the
/// same game and architecture; nothing is changed if any check fails.
pub fn load_ddpg_side(d: &mut Ddpg, side: usize, f: &TensorFile, path: &str) -> Result<()> {
    let game = d.spec().name.clone();
    let s = d.side_mut(side);
    // A file written without an average (before averaging was turned on) starts the average
    // at the loaded actor.
    let has_average = f.tensors.contains_key(&format!("{AVERAGE}.0.w"));
    if has_average && s.average_actor.is_none() {
        return Err(ModelError::Checkpoint {
            path: path.to_string(),
            reason: "it keeps an averaged actor and this learner does not \
                     (average_actor_env_steps = 0): resume with the run's own config"
                .into(),
        });
    }
    let named = ddpg_named(s, has_average);
    let opts = [&mut s.actor_opt, &mut s.critic_opt];
    s.updates = load_side(f, path, DDPG_SIDE_FORMAT, &game, named, opts)?;
    if let Some(avg) = s.average_actor.as_ref().filter(|_| !has_average) {
        avg.copy_from(&s.actor)?;
    }
    Ok(())
}

/// Saves both sides of `d` to `dir/side0.safetensors` and `dir/side1.safetensors` (atomically,
/// each) and side 0's policy to `dir/policy0.safetensors`, side 1's to `dir/policy1.safetensors`.
pub fn save_ddpg(d: &Ddpg, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|source| ModelError::Io {
        path: dir.display().to_string(),
        source,
    })?;
    for side in 0..SIDES {
        save_ddpg_side(d, side)?.save(&dir.join(format!("side{side}.safetensors")))?;
        deterministic_snapshot(
            &d.spec().name,
            &d.side(side).actor,
            PolicyVersion(d.side(side).updates),
        )?
        .save(&dir.join(format!("policy{side}.safetensors")))?;
    }
    Ok(())
}

/// Loads both sides saved by [`save_ddpg`].
pub fn load_ddpg(d: &mut Ddpg, dir: &Path) -> Result<()> {
    for (side, (f, p)) in load_side_files(dir)?.iter().enumerate() {
        load_ddpg_side(d, side, f, p)?;
    }
    Ok(())
}

#[cfg(test)]
pub(crate) mod tests;
