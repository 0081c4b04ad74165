//! Saving and loading a (SPAC-)PPO learner's complete training state: per side the mean
//! network, its log standard deviation, the value critic, both optimizers, the update counter and
//! the config, in the generic layout of [`crate::checkpoint`].

use std::path::Path;

use candle_core::Var;
use spac_core::TensorFile;
use spac_env::SIDES;

use crate::Result;
use crate::checkpoint::{load_side, load_side_files, save_side};
use crate::ppo::learner::{PpoLearner, PpoSide};
use crate::selfplay::SelfPlayLearner;

/// Format tag of a PPO side's training state.
pub const PPO_SIDE_FORMAT: &str = "spac-ppo-side/1";

fn ppo_named(s: &PpoSide) -> Vec<(String, Var)> {
    let mut v = s.actor.named_vars("actor");
    v.push(("actor.log_std".into(), s.log_std.clone()));
    v.extend(s.critic.named_vars("critic"));
    v
}

/// The complete training state of PPO side `side`: mean network, log-std, value critic, both
/// optimizers, the update counter and the config.
pub fn save_ppo_side(p: &PpoLearner, side: usize) -> Result<TensorFile> {
    let s = p.side(side)?;
    save_side(
        PPO_SIDE_FORMAT,
        &p.spec().name,
        s.updates,
        p.config(),
        ppo_named(s),
        [&s.actor_opt, &s.critic_opt],
    )
}

/// Restores PPO side `side` from a file written by [`save_ppo_side`]; nothing changes on error.
/// The rollout in progress is kept: it is the caller's choice to resume collecting.
pub fn load_ppo_side(p: &mut PpoLearner, side: usize, f: &TensorFile, path: &str) -> Result<()> {
    let game = p.spec().name.clone();
    let s = p.side_mut(side)?;
    let named = ppo_named(s);
    let opts = [&mut s.actor_opt, &mut s.critic_opt];
    s.updates = load_side(f, path, PPO_SIDE_FORMAT, &game, named, opts)?;
    Ok(())
}

/// Saves both sides of `p` to `dir/side0.safetensors` and `dir/side1.safetensors` (each
/// atomically).
pub fn save_ppo(p: &PpoLearner, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|source| crate::ModelError::Io {
        path: dir.display().to_string(),
        source,
    })?;
    for side in 0..SIDES {
        save_ppo_side(p, side)?.save(&dir.join(format!("side{side}.safetensors")))?;
    }
    Ok(())
}

/// Loads both sides saved by [`save_ppo`]; nothing changes if either file fails its checks.
pub fn load_ppo(p: &mut PpoLearner, dir: &Path) -> Result<()> {
    for (side, (f, path)) in load_side_files(dir)?.iter().enumerate() {
        load_ppo_side(p, side, f, path)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::PpoConfig;
    use crate::ddpg::save::save_ddpg_side;
    use crate::ddpg::save::tests::trained;
    use crate::nets::to_vec;
    use spac_env::GameKind;

    #[test]
    fn ppo_side_round_trips_and_rejects_a_ddpg_file() {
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
