//! The local self-play loop: a [`VecGame`] played by both sides' current policies, experience fed
//! to a [`SelfPlayLearner`], the paper's replacement rule applied to finished episodes.
//!
//! The learner service runs the same pieces distributed; tests, benchmarks and experiments use
//! this loop directly.

use spac_core::{MatchResult, PolicyVersion, Replacement, ReplacementConfig, ReplacementRule};
use spac_env::{EpisodeSummary, GameKind, GameSpec, Policy, SIDES, VecBuffers, VecGame};

use crate::{ModelError, Result};

/// One [`VecGame`] step as a learner sees it. Layouts as in [`spac_env::VecStep`]; the `extra`
/// columns are each side's extra state (`[envs, SIDES, extra_state_dim]`).
#[derive(Debug, Clone, Copy)]
pub struct Experience<'a> {
    /// Observations the actions were chosen from.
    pub obs: &'a [f32],
    /// Extra state of each side at those observations.
    pub extra: &'a [f32],
    /// Actions taken (exploration included), `[envs, players, action_dim]`.
    pub actions: &'a [f32],
    /// Rewards received, `[envs, players]`.
    pub rewards: &'a [f32],
    /// Observations after the step; for an environment whose episode ended, the final ones.
    pub next_obs: &'a [f32],
    /// Extra state after the step (final where the episode ended).
    pub next_extra: &'a [f32],
    /// Episodes that terminated at this step.
    pub terminated: &'a [bool],
    /// Episodes that were truncated at this step.
    pub truncated: &'a [bool],
}

/// What a learner reports when it trained.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LearnStats {
    /// Updates (gradient steps) done by this call, over both sides.
    pub updates: u64,
    /// Mean critic / value loss of those updates.
    pub critic_loss: f32,
    /// Mean actor / policy loss.
    pub actor_loss: f32,
}

/// A two-sided learner the self-play loop can drive.
pub trait SelfPlayLearner {
    /// The game the learner was built for.
    fn spec(&self) -> &GameSpec;

    /// Actions of every player of `envs` environments from their observations
    /// (`[envs, players, obs_dim]`), each side's players with that side's policy; `explore`
    /// adds exploration (noise or sampling) and lets the learner remember what it needs for
    /// [`SelfPlayLearner::record`].
    fn act(&mut self, obs: &[f32], explore: bool, actions: &mut [f32]) -> Result<()>;

    /// Takes one step of experience (following an exploring `act`), and trains when due.
    fn record(&mut self, exp: &Experience<'_>) -> Result<Option<LearnStats>>;

    /// Replaces `loser`'s networks with copies of `winner`'s.
    fn replace(&mut self, winner: usize, loser: usize) -> Result<()>;

    /// A deterministic copy of `side`'s current policy, for evaluation.
    fn policy(&self, side: usize) -> Result<Box<dyn Policy>>;
}

/// Parameters of the local loop.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SelfPlayConfig {
    /// Game instances stepped together.
    pub envs: usize,
    /// Environment steps to play (summed over instances).
    pub env_steps: u64,
    /// The replacement rule.
    pub replacement: ReplacementConfig,
    /// Run seed (environments).
    pub seed: u64,
}

impl Default for SelfPlayConfig {
    fn default() -> Self {
        SelfPlayConfig {
            envs: 8,
            env_steps: 100_000,
            replacement: ReplacementConfig::default(),
            seed: 0,
        }
    }
}

/// What a run did.
#[derive(Debug, Clone, Default)]
pub struct SelfPlayReport {
    /// Every finished episode, in order.
    pub episodes: Vec<EpisodeSummary>,
    /// Every replacement, with the index of the episode after which it happened.
    pub replacements: Vec<(usize, Replacement)>,
    /// Gradient steps taken.
    pub updates: u64,
    /// Environment steps played.
    pub env_steps: u64,
}

/// Plays `cfg.env_steps` steps of `game` with `learner`'s exploring policies, feeding it every
/// step and applying replacements. `on_episode` sees every finished episode.
pub fn run(
    game: GameKind,
    learner: &mut dyn SelfPlayLearner,
    cfg: &SelfPlayConfig,
    mut on_episode: impl FnMut(&EpisodeSummary),
) -> Result<SelfPlayReport> {
    if cfg.envs == 0 {
        return Err(ModelError::Config("envs must be at least 1".into()));
    }
    let mut rule = ReplacementRule::new(cfg.replacement.clone())
        .map_err(|e| ModelError::Config(e.to_string()))?;
    let mut vg = VecGame::new(cfg.envs, cfg.seed, || game.make());
    let spec = vg.spec().clone();
    if &spec != learner.spec() {
        return Err(ModelError::Config(format!(
            "the learner was built for {}, not {}",
            learner.spec().name,
            spec.name
        )));
    }
    let n = cfg.envs;
    let (sd, e) = (spec.state_dim(), spec.extra_state_dim);
    let mut buf = VecBuffers::new(&spec, n);
    let mut obs = vec![0.0; n * spec.players * spec.obs_dim];
    let mut state = vec![0.0; n * SIDES * sd];
    vg.observe(&mut obs, &mut state)?;
    let mut actions = vec![0.0; n * spec.joint_action_dim()];
    let (mut extra, mut next_extra) = (vec![0.0; n * SIDES * e], vec![0.0; n * SIDES * e]);
    let mut next_obs = vec![0.0; obs.len()];
    let extract = |state: &[f32], out: &mut [f32]| {
        for (row, o) in state.chunks_exact(sd).zip(out.chunks_exact_mut(e.max(1))) {
            if e > 0 {
                o.copy_from_slice(&row[sd - e..]);
            }
        }
    };
    extract(&state, &mut extra);
    let mut report = SelfPlayReport::default();
    let mut versions = [PolicyVersion(0); 2];
    let mut next_state = vec![0.0; state.len()];
    while report.env_steps < cfg.env_steps {
        learner.act(&obs, true, &mut actions)?;
        vg.step(&actions, buf.view())?;
        // next_obs / next_extra: the final observation where an episode ended.
        buf.next_into(&mut next_obs, &mut next_state);
        extract(&next_state, &mut next_extra);
        let exp = Experience {
            obs: &obs,
            extra: &extra,
            actions: &actions,
            rewards: &buf.rewards,
            next_obs: &next_obs,
            next_extra: &next_extra,
            terminated: &buf.terminated,
            truncated: &buf.truncated,
        };
        if let Some(s) = learner.record(&exp)? {
            report.updates += s.updates;
        }
        report.env_steps += n as u64;
        for f in vg.finished() {
            report.episodes.push(f.summary);
            on_episode(&f.summary);
            let result = MatchResult {
                returns: f.summary.returns,
                versions,
                length: f.summary.length,
            };
            if let Some(r) = rule.observe(&result) {
                learner.replace(r.winner.index(), r.loser.index())?;
                versions[r.loser.index()] = versions[r.winner.index()];
                report.replacements.push((report.episodes.len(), r));
            }
        }
        obs.copy_from_slice(&buf.obs);
        extract(&buf.state, &mut extra);
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use spac_env::games::push;

    /// Side `s` plays the scripted push policy if `smart[s]`, else stands still.
    struct Mock {
        spec: GameSpec,
        smart: [bool; 2],
        replaced: Vec<(usize, usize)>,
        recorded: u64,
    }

    impl SelfPlayLearner for Mock {
        fn spec(&self) -> &GameSpec {
            &self.spec
        }
        fn act(&mut self, obs: &[f32], _explore: bool, actions: &mut [f32]) -> Result<()> {
            for (p, (o, a)) in obs
                .chunks_exact(4)
                .zip(actions.chunks_exact_mut(2))
                .enumerate()
            {
                if self.smart[p % 2] {
                    push::Scripted.act(o, a);
                } else {
                    a.fill(0.0);
                }
            }
            Ok(())
        }
        fn record(&mut self, exp: &Experience<'_>) -> Result<Option<LearnStats>> {
            assert_eq!(exp.obs.len(), exp.next_obs.len());
            assert_eq!(exp.extra.len(), exp.terminated.len() * 2 * 6);
            self.recorded += exp.terminated.len() as u64;
            Ok(None)
        }
        fn replace(&mut self, winner: usize, loser: usize) -> Result<()> {
            self.replaced.push((winner, loser));
            self.smart[loser] = self.smart[winner];
            Ok(())
        }
        fn policy(&self, _side: usize) -> Result<Box<dyn Policy>> {
            Ok(Box::new(push::Scripted))
        }
    }

    #[test]
    fn the_loser_is_replaced_once_the_winner_leads_by_the_margin() {
        let mut m = Mock {
            spec: GameKind::Push.spec(),
            smart: [true, false],
            replaced: vec![],
            recorded: 0,
        };
        let cfg = SelfPlayConfig {
            envs: 2,
            env_steps: 2 * 25 * 30,
            replacement: ReplacementConfig {
                window: 10,
                margin: 10.0,
                enabled: true,
            },
            seed: 3,
        };
        let report = run(GameKind::Push, &mut m, &cfg, |_| {}).unwrap();
        assert_eq!(m.recorded, 1500);
        assert_eq!(report.episodes.len(), 60);
        // Side 0 leads from the start: replaced after exactly one full window (10 episodes).
        assert_eq!(m.replaced, [(0, 1)], "{:?}", report.replacements);
        assert_eq!(report.replacements[0].0, 10);
        // Afterwards both play alike: window means stay below the margin (measured |mean| <= 5.3).
        assert!(m.smart[1]);
        let late = &report.episodes[40..];
        let mean = late
            .iter()
            .map(|e| e.returns[0] - e.returns[1])
            .sum::<f32>()
            / late.len() as f32;
        assert!(mean.abs() < 10.0, "{mean}");
    }

    #[test]
    fn a_learner_for_another_game_is_refused() {
        let mut m = Mock {
            spec: GameKind::Pong.spec(),
            smart: [false; 2],
            replaced: vec![],
            recorded: 0,
        };
        let err = run(GameKind::Push, &mut m, &SelfPlayConfig::default(), |_| {}).unwrap_err();
        assert!(
            err.to_string().contains("built for pong, not push"),
            "{err}"
        );
    }
}
