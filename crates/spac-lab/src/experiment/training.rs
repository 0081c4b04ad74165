//! The training runs: every (arm, seed) trained once with the local self-play loop, its
//! checkpoints, `episodes.csv`, `learning.csv` and `done.json`; a finished run with the same
//! [`RunKey`] in a sibling experiment directory is copied instead of trained again.

use std::fmt::Write as _;
use std::time::Instant;

use anyhow::Context;
use indicatif::ProgressBar;
use spac_core::{PolicyVersion, tensor_file::write_atomic};
use spac_env::{EpisodeSummary, GameDef, derive_seed};
use spac_model::{SelfPlay, SelfPlayConfig};

use super::{Arm, Experiment, parallel};

/// A digest of the code a training run depends on (every library crate's sources and
/// `Cargo.lock`, taken when this crate was built).
pub const TRAINING_CODE: &str = env!("SPAC_TRAINING_CODE");

/// One training run: an arm and a seed.
#[derive(Debug, Clone)]
pub(super) struct RunJob {
    pub(super) arm: Arm,
    pub(super) game: GameDef,
    /// The name the game was given by (`grpc://…` for an outside environment, whose
    /// [`GameDef::name`] is the environment's own).
    pub(super) game_ref: String,
    pub(super) seed: u64,
}

/// What a finished training run recorded (`done.json`).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub(super) struct RunDone {
    pub(super) env_steps: u64,
    pub(super) updates: u64,
    pub(super) episodes: usize,
    pub(super) replacements: usize,
    pub(super) wall_s: f64,
    /// The side saved at each checkpoint.
    pub(super) leaders: Vec<usize>,
}

/// Everything that determines a training run (`run.json`): two experiments whose runs have
/// equal keys share them instead of training twice (Fig. 3 and Fig. 4 train the same arms).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
struct RunKey {
    /// The digest of the code that trains ([`TRAINING_CODE`]): a run trained by other code is
    /// never reused (keys written before it existed have none, and never match).
    #[serde(default)]
    code: String,
    game: String,
    /// The game's version ([`GameDef::version`]: built-ins' constant, a registered game's own,
    /// an outside environment's server identification).
    #[serde(default)]
    game_version: String,
    algo: spac_model::Algo,
    model: spac_model::AlgoConfig,
    replacement: spac_core::ReplacementConfig,
    envs: usize,
    env_steps: u64,
    checkpoints: usize,
    seed: u64,
    /// Left out when 0, so that the keys of runs made before shaping existed still match.
    #[serde(default, skip_serializing_if = "is_zero")]
    shaping: f32,
    /// Trained through the service (left out for the local loop, so older keys still match).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    service: Option<super::ServiceOptions>,
}

fn is_zero(x: &f32) -> bool {
    *x == 0.0
}

/// `learning.csv`: per stage of a run, the means of what the learner reported.
pub(super) const LEARNING_HEADER: &str =
    "env_steps,updates,replacements,critic_loss,actor_loss,q_mean";

pub(super) const EPISODES_HEADER: &str =
    "env_steps,length,return0,return1,hits0,hits1,scores0,scores1,paddle_bounces";

impl Experiment {
    fn run_key(&self, job: &RunJob) -> RunKey {
        let mut model = self.cfg.model.clone();
        // Threads change speed, not results (the two-thread update is bit-identical).
        model.ddpg.update_threads = 1;
        RunKey {
            code: TRAINING_CODE.to_string(),
            game: job.game.name().to_string(),
            game_version: job.game.version().to_string(),
            algo: job.arm.algo,
            model,
            replacement: self.replacement_of(&job.arm),
            envs: self.cfg.envs,
            env_steps: self.cfg.env_steps,
            checkpoints: self.cfg.checkpoints,
            seed: job.seed,
            shaping: self.cfg.shaping,
            service: self.cfg.service,
        }
    }

    pub(super) fn replacement_of(&self, arm: &Arm) -> spac_core::ReplacementConfig {
        arm.replacement
            .clone()
            .unwrap_or_else(|| self.cfg.replacement.clone())
    }

    /// A run's checkpoint `k` of `side`: `ckpt-k.safetensors` holds the side that represents
    /// the arm (the leader); with sides that are not mirror images, side 0's, and side 1's is
    /// `ckpt-k-side1.safetensors`.
    pub(super) fn checkpoint_file(
        &self,
        arm: &str,
        seed: u64,
        k: usize,
        side: usize,
    ) -> std::path::PathBuf {
        self.run_dir(arm, seed).join(checkpoint_name(k, side))
    }

    /// Whether `job`'s run was copied from a sibling experiment: one trained with the same key
    /// (the same configuration, game version and code).
    pub(super) fn reused(&self, job: &RunJob) -> anyhow::Result<bool> {
        let key = serde_json::to_string_pretty(&self.run_key(job))?;
        self.reuse(job, &key)
    }

    /// Copies a finished run with the same key from a sibling experiment directory
    /// (`<out>/../*/runs/*/seed-<s>/`); true if one was found.
    fn reuse(&self, job: &RunJob, key: &str) -> anyhow::Result<bool> {
        let Some(parent) = self.dir.parent() else {
            return Ok(false);
        };
        let Ok(siblings) = std::fs::read_dir(parent) else {
            return Ok(false);
        };
        let me = std::fs::canonicalize(&self.dir).ok();
        for sib in siblings.flatten() {
            let runs = sib.path().join("runs");
            if std::fs::canonicalize(sib.path()).ok() == me || !runs.is_dir() {
                continue;
            }
            let Ok(arms) = std::fs::read_dir(&runs) else {
                continue;
            };
            for arm in arms.flatten() {
                let src = arm.path().join(format!("seed-{}", job.seed));
                let same = std::fs::read_to_string(src.join("run.json")).is_ok_and(|k| k == key);
                if !same || !src.join("done.json").is_file() {
                    continue;
                }
                let dst = self.run_dir(&job.arm.name, job.seed);
                std::fs::create_dir_all(&dst)
                    .with_context(|| format!("cannot create {}", dst.display()))?;
                let mut names = vec!["run.json".to_string(), "episodes.csv".to_string()];
                names.extend((1..=self.cfg.checkpoints).map(|k| checkpoint_name(k, 0)));
                if !job.game.mirrored() {
                    names.extend((1..=self.cfg.checkpoints).map(|k| checkpoint_name(k, 1)));
                }
                for n in &names {
                    let bytes = std::fs::read(src.join(n))
                        .with_context(|| format!("cannot read {}", src.join(n).display()))?;
                    write_atomic(&dst.join(n), &bytes)?;
                }
                // done.json last: the copy counts only once complete.
                let done = std::fs::read(src.join("done.json"))?;
                write_atomic(&dst.join("done.json"), &done)?;
                tracing::info!(arm = %job.arm.name, seed = job.seed, from = %src.display(), "reused an identical training run");
                return Ok(true);
            }
        }
        Ok(false)
    }

    /// Every (arm, seed) run not yet done; returns how many were trained.
    pub(super) fn train_all(&self) -> anyhow::Result<usize> {
        let mut todo = Vec::new();
        for seed in self.cfg.seed_range() {
            for arm in &self.cfg.arms {
                if !self.run_dir(&arm.name, seed).join("done.json").is_file() {
                    todo.push(RunJob {
                        arm: arm.clone(),
                        game: self.cfg.game_of(arm)?,
                        game_ref: self.cfg.game_ref(arm).to_string(),
                        seed,
                    });
                }
            }
        }
        let mut fresh = Vec::new();
        for job in todo {
            if !self.reused(&job)? {
                fresh.push(job);
            }
        }
        let todo = fresh;
        if todo.is_empty() {
            return Ok(0);
        }
        let bar = self.bar(todo.len() as u64 * self.cfg.env_steps, "training");
        // Runs in parallel each take one core: the DDPG update's helper thread would compete.
        let threads = if self.jobs > 1 { 1 } else { 2 };
        parallel(&todo, self.jobs, |job| self.train(job, threads, &bar))?;
        bar.finish_and_clear();
        Ok(todo.len())
    }

    fn train(&self, job: &RunJob, update_threads: usize, bar: &ProgressBar) -> anyhow::Result<()> {
        let dir = self.run_dir(&job.arm.name, job.seed);
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
        let key = serde_json::to_string_pretty(&self.run_key(job))?;
        write_atomic(&dir.join("run.json"), key.as_bytes())?;
        match self.cfg.service {
            Some(svc) => self.train_served(job, svc, &dir, bar),
            None => self.train_local(job, update_threads, &dir, bar),
        }
    }

    fn train_local(
        &self,
        job: &RunJob,
        update_threads: usize,
        dir: &std::path::Path,
        bar: &ProgressBar,
    ) -> anyhow::Result<()> {
        let t0 = Instant::now();
        let cfg = &self.cfg;
        let spec = job.game.spec();
        let mut model = cfg.model.clone();
        model.ddpg.update_threads = update_threads;
        let mut trainer = spac_model::new_trainer(job.arm.algo, spec, &model, job.seed)
            .with_context(|| format!("arm `{}`", job.arm.name))?;
        let mut replacement = self.replacement_of(&job.arm);
        let mirrored = job.game.mirrored();
        if !mirrored && replacement.enabled {
            // Copying the winner into the loser needs sides that are mirror images.
            tracing::info!(game = %job.game.name(), "the sides are not mirror images: replacement is off");
            replacement.enabled = false;
        }
        let recent_n = replacement.window.max(20);
        let sp_cfg = SelfPlayConfig {
            envs: cfg.envs,
            env_steps: cfg.env_steps,
            replacement,
            seed: derive_seed(job.seed, 0xe4a, 0),
            shaping: self.cfg.shaping,
        };
        let mut sp = SelfPlay::new(job.game.clone(), spec, &sp_cfg)?;
        let mut episodes = String::from(EPISODES_HEADER);
        episodes.push('\n');
        let mut learning = String::from(LEARNING_HEADER);
        learning.push('\n');
        let (mut last_sums, mut last_calls) = ([0.0f64; 3], 0u64);
        let mut recent: std::collections::VecDeque<[f32; 2]> = Default::default();
        let mut leaders = Vec::with_capacity(cfg.checkpoints);
        // Small stages keep the progress bar moving; stages don't change the run. Episodes are
        // stamped with the step count at the end of the stage they finished in.
        let stage = (cfg.env_steps / 200).max(cfg.envs as u64);
        for k in 1..=cfg.checkpoints {
            let target = cfg.checkpoint_steps(k);
            while sp.env_steps() < target {
                let (before, seen) = (sp.env_steps(), sp.report().episodes.len());
                sp.advance(trainer.learner(), (before + stage).min(target), |_| {})?;
                let now = sp.env_steps();
                for e in &sp.report().episodes[seen..] {
                    let _ = writeln!(episodes, "{}", episode_line(now, e));
                    recent.push_back(e.returns);
                    if recent.len() > recent_n {
                        recent.pop_front();
                    }
                }
                let r = sp.report();
                let calls = r.learn_calls - last_calls;
                if calls > 0 {
                    let m = |i: usize| (r.learn_sums[i] - last_sums[i]) / calls as f64;
                    let _ = writeln!(
                        learning,
                        "{now},{},{},{},{},{}",
                        r.updates,
                        r.replacements.len(),
                        m(0),
                        m(1),
                        m(2)
                    );
                    (last_sums, last_calls) = (r.learn_sums, r.learn_calls);
                }
                bar.inc(now.min(cfg.env_steps) - before.min(cfg.env_steps));
            }
            // The side ahead over the recent training episodes represents the arm (after a
            // replacement both are the same policy).
            // Sides that are not mirror images: both sides are the arm, each in its role.
            let lead = recent.iter().map(|r| (r[1] - r[0]) as f64).sum::<f64>();
            let leader = if mirrored {
                spac_core::leader(lead).index()
            } else {
                0
            };
            leaders.push(leader);
            let snap = trainer.snapshot(spac_core::Side::BOTH[leader], PolicyVersion(k as u64))?;
            snap.save(&dir.join(checkpoint_name(k, 0)))?;
            if !mirrored {
                let other = trainer.snapshot(spac_core::Side::One, PolicyVersion(k as u64))?;
                other.save(&dir.join(checkpoint_name(k, 1)))?;
            }
        }
        write_atomic(&dir.join("episodes.csv"), episodes.as_bytes())?;
        write_atomic(&dir.join("learning.csv"), learning.as_bytes())?;
        let r = sp.report();
        let done = RunDone {
            env_steps: r.env_steps,
            updates: r.updates,
            episodes: r.episodes.len(),
            replacements: r.replacements.len(),
            wall_s: t0.elapsed().as_secs_f64(),
            leaders,
        };
        write_atomic(&dir.join("done.json"), &serde_json::to_vec_pretty(&done)?)?;
        bar.set_message(format!("{} seed {} done", job.arm.name, job.seed));
        Ok(())
    }
}

/// `ckpt-k.safetensors` (the arm's side), or `ckpt-k-side1.safetensors` (side 1 of a game
/// whose sides are not mirror images).
pub(super) fn checkpoint_name(k: usize, side: usize) -> String {
    if side == 0 {
        format!("ckpt-{k}.safetensors")
    } else {
        format!("ckpt-{k}-side1.safetensors")
    }
}

pub(super) fn episode_line(env_steps: u64, e: &EpisodeSummary) -> String {
    format!(
        "{env_steps},{},{},{},{},{},{},{},{}",
        e.length,
        e.returns[0],
        e.returns[1],
        e.events.hits[0],
        e.events.hits[1],
        e.events.scores[0],
        e.events.scores[1],
        e.events.paddle_bounces()
    )
}
