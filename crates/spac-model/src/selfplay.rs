//! The local self-play loop: a [`VecGame`] played by both sides' current policies, experience fed
//! to a [`SelfPlayLearner`], the paper's replacement rule applied to finished episodes.
//!
//! The learner service runs the same pieces distributed; tests, benchmarks and experiments use
//! this loop directly.

use spac_core::{
    MatchResult, PolicyVersion, Replacement, ReplacementConfig, ReplacementRule, Side,
};
use spac_env::{EpisodeSummary, GameSpec, Policy};

use crate::collector::Collector;
pub use crate::collector::Experience;
use crate::{ModelError, Result};

/// What a learner reports when it trained.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LearnStats {
    /// Updates (gradient steps) done by this call, over both sides.
    pub updates: u64,
    /// Mean critic / value loss of those updates.
    pub critic_loss: f32,
    /// Mean actor / policy loss.
    pub actor_loss: f32,
    /// Mean critic estimate Q(S, a) of the sampled transitions (DDPG family; 0 where a learner
    /// does not report it).
    pub q_mean: f32,
    /// Updates skipped because a loss or a gradient was not finite: the weights and the
    /// optimizer state were left untouched (not counted in `updates`).
    pub skipped_nonfinite: u64,
    /// Side updates not done because the side had nothing to learn from: every stored replay
    /// entry (DDPG family, counted per update) or every row of the rollout (PPO family, counted
    /// per rollout) was played against a frozen copy of that side (an opponent pool's games,
    /// [`spac_core::Transitions::frozen`]). Not counted in `updates`.
    pub skipped_no_learning_rows: u64,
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

    /// [`SelfPlayLearner::record`] for a step in which, per environment, one side's seat was
    /// played by a frozen policy (`frozen`: its code and the frozen players' next actions, as
    /// a worker's batch carries them): only the other side learns from that environment.
    fn record_frozen(
        &mut self,
        exp: &Experience<'_>,
        frozen: spac_core::FrozenStep<'_>,
    ) -> Result<Option<LearnStats>>;

    /// Replaces `loser`'s networks with copies of `winner`'s.
    fn replace(&mut self, winner: Side, loser: Side) -> Result<()>;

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
    /// Coefficient of potential-based reward shaping of the rewards the learner sees
    /// ([`VecGame::with_shaping`]; 0: none). Episode summaries keep the game's rewards.
    pub shaping: f32,
}

impl Default for SelfPlayConfig {
    fn default() -> Self {
        SelfPlayConfig {
            envs: 8,
            env_steps: 100_000,
            replacement: ReplacementConfig::default(),
            seed: 0,
            shaping: 0.0,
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
    /// Sums of the losses and Q means reported by every training call (divide by
    /// `learn_calls`; differences between two reports give the means in between).
    pub learn_sums: [f64; 3],
    /// Training calls that reported statistics.
    pub learn_calls: u64,
}

/// Plays `cfg.env_steps` steps of `game` with `learner`'s exploring policies, feeding it every
/// step and applying replacements. `on_episode` sees every finished episode.
pub fn run(
    game: impl Into<spac_env::GameDef>,
    learner: &mut dyn SelfPlayLearner,
    cfg: &SelfPlayConfig,
    on_episode: impl FnMut(&EpisodeSummary),
) -> Result<SelfPlayReport> {
    let mut sp = SelfPlay::new(game, learner.spec(), cfg)?;
    sp.advance(learner, cfg.env_steps, on_episode)?;
    Ok(sp.into_report())
}

/// The local loop as a value, to be advanced in stages (evaluations between them): the same
/// run as [`run`] whatever the stages.
pub struct SelfPlay {
    collector: Collector,
    rule: ReplacementRule,
    versions: [PolicyVersion; 2],
    report: SelfPlayReport,
}

impl SelfPlay {
    /// A loop over `cfg.envs` instances of `game` (seeded from `cfg.seed`) for a learner built
    /// for `learner_spec`.
    pub fn new(
        game: impl Into<spac_env::GameDef>,
        learner_spec: &GameSpec,
        cfg: &SelfPlayConfig,
    ) -> Result<Self> {
        let rule = ReplacementRule::new(cfg.replacement.clone())
            .map_err(|e| ModelError::Config(e.to_string()))?;
        let collector = Collector::new(game, cfg.envs, cfg.seed, cfg.shaping)?;
        let spec = collector.spec();
        if spec != learner_spec {
            return Err(ModelError::Config(format!(
                "the learner was built for {}, not {}",
                learner_spec.name, spec.name
            )));
        }
        Ok(SelfPlay {
            collector,
            rule,
            versions: [PolicyVersion(0); 2],
            report: SelfPlayReport::default(),
        })
    }

    /// Environment steps played so far.
    pub fn env_steps(&self) -> u64 {
        self.report.env_steps
    }

    /// What the loop did so far.
    pub fn report(&self) -> &SelfPlayReport {
        &self.report
    }

    /// The report, consuming the loop.
    pub fn into_report(self) -> SelfPlayReport {
        self.report
    }

    /// Plays until `until` environment steps in all (whole vector steps: it may overshoot by
    /// up to `envs - 1`). `on_episode` sees every episode finished meanwhile.
    pub fn advance(
        &mut self,
        learner: &mut dyn SelfPlayLearner,
        until: u64,
        mut on_episode: impl FnMut(&EpisodeSummary),
    ) -> Result<()> {
        let spec = self.collector.spec();
        if learner.spec() != spec {
            return Err(ModelError::Config(format!(
                "the learner was built for {}, not {}",
                learner.spec().name,
                spec.name
            )));
        }
        let n = self.collector.envs() as u64;
        while self.report.env_steps < until {
            let step = self
                .collector
                .step(|obs, actions| learner.act(obs, true, actions))?;
            if let Some(s) = learner.record(&step.experience)? {
                self.report.updates += s.updates;
                let sums = &mut self.report.learn_sums;
                sums[0] += f64::from(s.critic_loss);
                sums[1] += f64::from(s.actor_loss);
                sums[2] += f64::from(s.q_mean);
                self.report.learn_calls += 1;
            }
            self.report.env_steps += n;
            for f in step.finished {
                self.report.episodes.push(f.summary);
                on_episode(&f.summary);
                let result = MatchResult {
                    returns: f.summary.returns,
                    versions: self.versions,
                    length: f.summary.length,
                };
                if let Some(r) = self.rule.observe(&result) {
                    learner.replace(r.winner, r.loser)?;
                    self.versions[r.loser.index()] = self.versions[r.winner.index()];
                    self.report
                        .replacements
                        .push((self.report.episodes.len(), r));
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use spac_env::GameKind;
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
        fn record_frozen(
            &mut self,
            exp: &Experience<'_>,
            _frozen: spac_core::FrozenStep<'_>,
        ) -> Result<Option<LearnStats>> {
            self.record(exp)
        }
        fn record(&mut self, exp: &Experience<'_>) -> Result<Option<LearnStats>> {
            assert_eq!(exp.obs.len(), exp.next_obs.len());
            assert_eq!(exp.extra.len(), exp.terminated.len() * 2 * 6);
            self.recorded += exp.terminated.len() as u64;
            Ok(None)
        }
        fn replace(&mut self, winner: Side, loser: Side) -> Result<()> {
            self.replaced.push((winner.index(), loser.index()));
            self.smart[loser.index()] = self.smart[winner.index()];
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
                min_workers: 1,
            },
            seed: 3,
            shaping: 0.0,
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
    fn a_run_in_stages_is_the_same_run() {
        let mock = || Mock {
            spec: GameKind::Push.spec(),
            smart: [true, false],
            replaced: vec![],
            recorded: 0,
        };
        let cfg = SelfPlayConfig {
            envs: 3,
            env_steps: 3 * 25 * 12,
            replacement: ReplacementConfig {
                window: 5,
                margin: 10.0,
                enabled: true,
                min_workers: 1,
            },
            seed: 5,
            shaping: 0.0,
        };
        let whole = run(GameKind::Push, &mut mock(), &cfg, |_| {}).unwrap();
        let mut m = mock();
        let mut sp = SelfPlay::new(GameKind::Push, &m.spec.clone(), &cfg).unwrap();
        let mut seen = 0;
        for until in [100, 101, 500, cfg.env_steps] {
            sp.advance(&mut m, until, |_| seen += 1).unwrap();
            assert!(sp.env_steps() >= until && sp.env_steps() < until + 3);
        }
        let staged = sp.into_report();
        assert_eq!(seen, staged.episodes.len());
        assert_eq!(staged.episodes, whole.episodes);
        assert!(!staged.replacements.is_empty());
        assert_eq!(staged.replacements, whole.replacements);
        assert_eq!(m.recorded, whole.env_steps);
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
