//! `spac experiment --service`: a training run trained by the service itself. A league, a
//! learner and `service.workers` rollout workers serve the run in this process over loopback
//! gRPC ([`crate::service::InProcess`]); the run's files are the local loop's, read from what
//! the service recorded:
//! - `ckpt-<k>.safetensors`: the learner's published policy of the leading side, taken from
//!   its board as soon as it has ingested checkpoint `k`'s env steps (the last one after every
//!   worker has finished);
//! - `episodes.csv`: every result the league recorded (`league.db` in the run directory), each
//!   stamped with the env steps the workers had handed to their transports when the league
//!   recorded it (so at most one batch per worker early);
//! - `learning.csv`: the learner's counters and last losses, sampled at each stage (`q_mean`
//!   is left empty: the learner does not report it);
//! - the leading side at a checkpoint is chosen as in the local loop: the side ahead over the
//!   last `max(window, 20)` recorded episodes.
//!
//! The service is asynchronous (workers act with whichever policy version has reached them),
//! so a run is not bit-reproducible; its seeds are the local loop's (networks: the run's
//! seed; worker `i`: seed + 1 + i).

use std::fmt::Write as _;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::Ordering::Relaxed;
use std::time::{Duration, Instant};

use anyhow::Context;
use indicatif::ProgressBar;
use spac_core::tensor_file::write_atomic;
use spac_env::{EpisodeSummary, Events};
use spac_league::{LeagueFile, RecordedResult};
use spac_learner::{Board, LearnerReport};

use super::training::{EPISODES_HEADER, LEARNING_HEADER, RunDone, RunJob, episode_line};
use super::{Experiment, ServiceOptions};
use crate::TrainConfig;
use crate::service::InProcess;

/// The learner's board when checkpoint `k` was reached.
struct Taken {
    unix_ms: i64,
    board: Arc<Board>,
}

/// What the service did over a run.
struct Played {
    /// `(unix ms, env steps the workers had handed to their transports)`, sampled every few
    /// milliseconds.
    timeline: Vec<(i64, u64)>,
    taken: Vec<Taken>,
    learning: String,
    report: LearnerReport,
}

fn unix_ms() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis() as i64)
        .unwrap_or(0)
}

/// How often the board and counters are sampled.
const SAMPLE_EVERY: Duration = Duration::from_millis(5);

impl Experiment {
    /// The whole run the service trains for `job`.
    fn service_run(&self, job: &RunJob, svc: ServiceOptions) -> anyhow::Result<TrainConfig> {
        let cfg = &self.cfg;
        // The service's checkpoints are the leading side's policy: one policy plays both
        // sides in the evaluations, which needs sides that are mirror images.
        anyhow::ensure!(
            job.game.mirrored(),
            "arm `{}`: --service trains games whose sides are mirror images; {} has fixed \
             sides: train it with the local loop (without --service)",
            job.arm.name,
            job.game.name()
        );
        let mut run = TrainConfig::for_game(job.game.name())?;
        run.run_id = super::path_safe(&format!("{}-seed-{}", job.arm.name, job.seed));
        // As the experiment names it: an outside environment by its address.
        run.game = job.game_ref.clone();
        run.algo = job.arm.algo;
        run.seed = job.seed;
        run.workers = svc.workers;
        run.env_steps = cfg.env_steps;
        run.learner.model = cfg.model.clone();
        run.learner.model.ddpg.update_threads = 1;
        run.learner.replacement = self.replacement_of(&job.arm);
        run.learner.checkpoint_dir = None;
        run.learner.checkpoint_every = 0;
        run.learner.resume = false;
        run.learner.eval.enabled = false;
        run.worker.envs = (cfg.envs / svc.workers).max(1);
        run.worker.shaping = cfg.shaping;
        // Every result row stays (none folded into totals): they are the run's episodes.
        run.league.retention.result_rows = 1 << 40;
        Ok(run)
    }

    pub(super) fn train_served(
        &self,
        job: &RunJob,
        svc: ServiceOptions,
        dir: &Path,
        bar: &ProgressBar,
    ) -> anyhow::Result<()> {
        let t0 = Instant::now();
        let run = self.service_run(job, svc)?;
        // An interrupted attempt restarts from its beginning, with a fresh league.
        let db = dir.join("league.db");
        for suffix in ["", "-wal", "-shm"] {
            let p = dir.join(format!("league.db{suffix}"));
            if p.exists() {
                std::fs::remove_file(&p)
                    .with_context(|| format!("cannot remove {}", p.display()))?;
            }
        }
        let league_rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("lab-league")
            .enable_all()
            .build()
            .context("cannot start the league's runtime")?;
        let rt = spac_rpc::process::runtime(2).context("cannot start a runtime")?;
        let played = rt
            .block_on(self.play(&run, &db, league_rt.handle(), bar))
            .with_context(|| format!("arm `{}` seed {} (service)", job.arm.name, job.seed))?;
        drop(rt);
        drop(league_rt);

        // Self-play episodes only: with an opponent pool (`[learner.pool]`), games against a
        // frozen opponent say nothing about which current side leads, and the local loop has none.
        let results: Vec<RecordedResult> = LeagueFile::open(&db)?
            .results(&run.run_id)?
            .into_iter()
            .filter(|r| r.opponent.is_none())
            .collect();
        let stamp = |ms: i64| {
            let i = played.timeline.partition_point(|&(t, _)| t <= ms);
            i.checked_sub(1).map_or(0, |i| played.timeline[i].1)
        };
        let mut episodes = String::from(EPISODES_HEADER);
        episodes.push('\n');
        for r in &results {
            let _ = writeln!(episodes, "{}", episode_line(stamp(r.unix_ms), &summary(r)));
        }
        let recent_n = run.learner.replacement.window.max(20);
        let mut leaders = Vec::with_capacity(played.taken.len());
        for (k, t) in played.taken.iter().enumerate() {
            let seen = results.partition_point(|r| r.unix_ms <= t.unix_ms);
            let lead: f64 = results[seen.saturating_sub(recent_n)..seen]
                .iter()
                .map(|r| r.returns[1] - r.returns[0])
                .sum();
            let leader = spac_core::leader(lead).index();
            leaders.push(leader);
            let (_, snap) = spac_proto::snapshot_from_wire(&t.board.snapshots[leader])
                .with_context(|| {
                    format!("the learner's published policy at checkpoint {}", k + 1)
                })?;
            snap.save(&dir.join(format!("ckpt-{}.safetensors", k + 1)))?;
        }
        write_atomic(&dir.join("episodes.csv"), episodes.as_bytes())?;
        write_atomic(&dir.join("learning.csv"), played.learning.as_bytes())?;
        let done = RunDone {
            env_steps: played.report.env_steps,
            updates: played.report.updates,
            episodes: results.len(),
            replacements: played.report.replacements as usize,
            wall_s: t0.elapsed().as_secs_f64(),
            leaders,
        };
        write_atomic(&dir.join("done.json"), &serde_json::to_vec_pretty(&done)?)?;
        bar.set_message(format!("{} seed {} done", job.arm.name, job.seed));
        Ok(())
    }

    /// Serves the run until every worker has played its share, sampling the learner.
    async fn play(
        &self,
        run: &TrainConfig,
        db: &Path,
        league_rt: &tokio::runtime::Handle,
        bar: &ProgressBar,
    ) -> anyhow::Result<Played> {
        let cfg = &self.cfg;
        let mut svc = InProcess::start(run, db, league_rt).await?;
        svc.spawn_workers();
        let shared = svc.shared().clone();
        let c = &shared.counters;
        let (mut timeline, mut taken) = (Vec::new(), Vec::with_capacity(cfg.checkpoints));
        let mut learning = String::from(LEARNING_HEADER);
        learning.push('\n');
        let stage = (cfg.env_steps / 200).max(cfg.envs as u64);
        let (mut next_row, mut shown) = (stage, 0);
        loop {
            let finished = svc.workers_finished();
            let (now, steps) = (unix_ms(), c.env_steps.load(Relaxed));
            timeline.push((now, played(&svc)));
            while taken.len() + 1 < cfg.checkpoints
                && steps >= cfg.checkpoint_steps(taken.len() + 1)
            {
                taken.push(Taken {
                    unix_ms: now,
                    board: shared.board(),
                });
            }
            if steps >= next_row {
                let (critic, actor) = shared.losses();
                let _ = writeln!(
                    learning,
                    "{steps},{},{},{critic},{actor},",
                    c.updates.load(Relaxed),
                    c.replacements.load(Relaxed)
                );
                next_row = (steps / stage + 1) * stage;
            }
            let done = steps.min(cfg.env_steps);
            bar.inc(done - shown);
            shown = done;
            if finished {
                break;
            }
            tokio::time::sleep(SAMPLE_EVERY).await;
        }
        if let Err(e) = svc.join_workers().await {
            let _ = svc.stop().await;
            return Err(e);
        }
        // Every batch is acknowledged: the learner has ingested all that was played. Its
        // board may trail its last gradient steps by at most `publish_every` of them.
        let now = unix_ms();
        timeline.push((now, played(&svc)));
        while taken.len() < cfg.checkpoints {
            taken.push(Taken {
                unix_ms: now,
                board: shared.board(),
            });
        }
        let report = svc.stop().await?;
        Ok(Played {
            timeline,
            taken,
            learning,
            report,
        })
    }
}

/// Env steps the workers have handed to their transports.
fn played(svc: &InProcess) -> u64 {
    svc.worker_stats()
        .iter()
        .map(|s| s.env_steps.load(Relaxed))
        .sum()
}

/// A recorded result as the local loop's episode summary.
fn summary(r: &RecordedResult) -> EpisodeSummary {
    let pair = |v: &[u32]| {
        [
            v.first().copied().unwrap_or(0),
            v.get(1).copied().unwrap_or(0),
        ]
    };
    let events = r.events.as_ref().map_or_else(Events::default, |e| Events {
        hits: pair(&e.hits),
        misses: pair(&e.misses),
        scores: pair(&e.scores),
        wall_bounces: e.wall_bounces,
        collisions: e.collisions,
    });
    EpisodeSummary {
        returns: [r.returns[0] as f32, r.returns[1] as f32],
        length: r.length,
        events,
        terminated: false,
    }
}
