//! Evaluation during training: the current champion's PK against a random policy and against
//! the game's scripted player, on a thread of its own so that training never waits for it.
//!
//! Self-play returns are zero-sum and reset at every replacement, so they do not show whether
//! the agents get better; these two fixed yardsticks do. [`evaluate`] is the pure computation
//! (deterministic per seed); [`Evaluator`] runs it on a dedicated thread, one request at a
//! time, and never queues: a request made while one is running is refused, so a slow
//! evaluation only makes evaluations sparser.

use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::Instant;

use spac_core::PolicySnapshot;
use spac_env::{GameDef, PkReport, RandomPolicy, derive_seed, head_to_head_seated, pk_report};

use crate::inference::FastActor;
use crate::{ModelError, Result};

/// When and how much to evaluate during training.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalConfig {
    /// Environment steps between evaluations (0: ten evaluations over the run's budget).
    pub every_env_steps: u64,
    /// PK episodes against each opponent (each side half the time).
    pub episodes: usize,
    /// PK episodes of the final evaluation at the end of the run.
    pub final_episodes: usize,
    /// Evaluate at all.
    pub enabled: bool,
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig {
            every_env_steps: 0,
            episodes: 20,
            final_episodes: 50,
            enabled: true,
        }
    }
}

impl EvalConfig {
    /// Steps between evaluations for a run of `budget` env steps.
    pub fn interval(&self, budget: u64) -> u64 {
        if self.every_env_steps > 0 {
            self.every_env_steps
        } else {
            (budget / 10).max(1)
        }
    }

    /// Checks value ranges.
    pub fn validate(&self) -> Result<()> {
        if self.enabled && (self.episodes < 2 || self.final_episodes < 2) {
            return Err(ModelError::Config(format!(
                "eval.episodes and eval.final_episodes must be at least 2 (a confidence interval \
                 needs two episodes), got {} and {}",
                self.episodes, self.final_episodes
            )));
        }
        Ok(())
    }
}

/// One evaluation of one policy.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    /// Environment steps of training when the policy was taken.
    pub env_steps: u64,
    /// The side whose policy was evaluated.
    pub side: usize,
    /// Its policy version.
    pub version: u64,
    /// PK against uniform random actions (A = the policy).
    pub vs_random: PkReport,
    /// PK against the game's scripted player (`None`: the game has none).
    pub vs_scripted: Option<PkReport>,
    /// Seconds the evaluation took.
    pub wall_s: f64,
    /// The policy played only its own side (the game's sides are not mirror images); otherwise
    /// each side half the time.
    pub own_side: bool,
}

impl Evaluation {
    /// `vs random +1.23 ± 0.40 | vs scripted -0.50 ± 0.30`.
    pub fn brief(&self) -> String {
        let scripted = match &self.vs_scripted {
            Some(r) => format!("{:+.2} ± {:.2}", r.margin, r.margin_ci95),
            None => "n/a (no scripted player)".into(),
        };
        format!(
            "vs random {:+.2} ± {:.2} | vs scripted {scripted}",
            self.vs_random.margin, self.vs_random.margin_ci95,
        )
    }

    /// The fixed opponent the policy is judged against: the scripted player when the game has
    /// one, otherwise the random player.
    pub fn yardstick(&self) -> (&'static str, &PkReport) {
        match &self.vs_scripted {
            Some(r) => ("scripted", r),
            None => ("random", &self.vs_random),
        }
    }
}

/// What to evaluate.
#[derive(Debug, Clone)]
pub struct EvalRequest {
    /// Environment steps of training.
    pub env_steps: u64,
    /// The policy's side.
    pub side: usize,
    /// The policy.
    pub snapshot: PolicySnapshot,
    /// PK episodes against each opponent.
    pub episodes: usize,
}

/// PK of `req.snapshot` against random and scripted opponents on `game`. The episode seeds
/// depend on `seed` and `req.env_steps` only, so equal requests give equal results, and the
/// random and scripted matches share their episode seeds.
pub fn evaluate(game: &GameDef, req: &EvalRequest, seed: u64) -> Result<Evaluation> {
    let t0 = Instant::now();
    let spec = game.spec();
    let snap = &req.snapshot;
    if snap.obs_dim() != spec.obs_dim || snap.sizes.last() != Some(&spec.action_dim) {
        return Err(ModelError::Policy(format!(
            "cannot evaluate a {} policy ({} observations -> {:?} actions) on {} ({} -> {})",
            snap.game,
            snap.obs_dim(),
            snap.sizes.last(),
            game.name(),
            spec.obs_dim,
            spec.action_dim
        )));
    }
    let mut actor = FastActor::from_snapshot(snap)?;
    let mut g = game.make();
    let pk_seed = derive_seed(seed, 0xe7a1, req.env_steps);
    let mut random = RandomPolicy::new(derive_seed(seed, 0x7a4d, req.env_steps));
    // A policy of a game whose sides are not mirror images plays only its own side.
    let seat = (!game.mirrored()).then_some(req.side);
    let vs_random = pk_report(
        &head_to_head_seated(
            &mut *g,
            &mut actor,
            &mut random,
            req.episodes,
            pk_seed,
            seat,
        )?,
        0.0,
    );
    let vs_scripted = match game.scripted() {
        Ok(mut scripted) => Some(pk_report(
            &head_to_head_seated(
                &mut *g,
                &mut actor,
                &mut *scripted,
                req.episodes,
                pk_seed,
                seat,
            )?,
            0.0,
        )),
        Err(_) => None,
    };
    Ok(Evaluation {
        own_side: seat.is_some(),
        env_steps: req.env_steps,
        side: req.side,
        version: req.snapshot.version.0,
        vs_random,
        vs_scripted,
        wall_s: t0.elapsed().as_secs_f64(),
    })
}

/// [`evaluate`] on a dedicated thread, one request at a time.
#[derive(Debug)]
pub struct Evaluator {
    requests: Option<mpsc::Sender<EvalRequest>>,
    results: mpsc::Receiver<Result<Evaluation>>,
    busy: bool,
    thread: Option<JoinHandle<()>>,
}

impl Evaluator {
    /// Starts the thread for `game`; `seed` fixes the evaluation episodes.
    pub fn spawn(game: impl Into<GameDef>, seed: u64) -> Result<Evaluator> {
        let game = game.into();
        let (req_tx, req_rx) = mpsc::channel::<EvalRequest>();
        let (res_tx, res_rx) = mpsc::channel();
        let thread = std::thread::Builder::new()
            .name("spac-eval".into())
            .spawn(move || {
                for req in req_rx {
                    if res_tx.send(evaluate(&game, &req, seed)).is_err() {
                        break;
                    }
                }
            })
            .map_err(|e| ModelError::Io {
                path: "<evaluation thread>".into(),
                source: e,
            })?;
        Ok(Evaluator {
            requests: Some(req_tx),
            results: res_rx,
            busy: false,
            thread: Some(thread),
        })
    }

    /// Whether an evaluation is running.
    pub fn is_busy(&self) -> bool {
        self.busy
    }

    /// Starts evaluating `req`; false (and nothing done) while another evaluation runs.
    pub fn submit(&mut self, req: EvalRequest) -> bool {
        if self.busy {
            return false;
        }
        let sent = self.requests.as_ref().is_some_and(|t| t.send(req).is_ok());
        self.busy = sent;
        sent
    }

    /// The finished evaluation, if there is one (never blocks).
    pub fn poll(&mut self) -> Option<Result<Evaluation>> {
        match self.results.try_recv() {
            Ok(r) => {
                self.busy = false;
                Some(r)
            }
            Err(mpsc::TryRecvError::Empty) => None,
            Err(mpsc::TryRecvError::Disconnected) => {
                let was_busy = std::mem::replace(&mut self.busy, false);
                was_busy.then(|| {
                    Err(ModelError::Internal(
                        "the evaluation thread stopped unexpectedly".into(),
                    ))
                })
            }
        }
    }
}

impl Drop for Evaluator {
    fn drop(&mut self) {
        // Closing the channel ends the thread after the evaluation it is running.
        self.requests = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{AlgoConfig, new_trainer};
    use spac_core::{PolicyVersion, Side};
    use spac_env::GameKind;

    fn snapshot(game: GameKind) -> PolicySnapshot {
        let spec = game.spec();
        let t = new_trainer(crate::Algo::SpacDdpg, &spec, &AlgoConfig::default(), 3).unwrap();
        t.snapshot(Side::Zero, PolicyVersion(7)).unwrap()
    }

    fn wait(ev: &mut Evaluator) -> Evaluation {
        let t0 = Instant::now();
        loop {
            if let Some(r) = ev.poll() {
                return r.unwrap();
            }
            assert!(t0.elapsed().as_secs() < 60, "no evaluation within 60 s");
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
    }

    #[test]
    fn the_thread_gives_what_evaluate_gives_and_refuses_a_second_request() {
        let game = GameKind::Push;
        let req = EvalRequest {
            env_steps: 1000,
            side: 1,
            snapshot: snapshot(game),
            episodes: 6,
        };
        let direct = evaluate(&game.into(), &req, 11).unwrap();
        assert_eq!(
            (direct.side, direct.version, direct.env_steps),
            (1, 7, 1000)
        );
        assert_eq!(direct.vs_random.a.episodes, 6);
        let scripted = direct.vs_scripted.clone().unwrap();
        assert_eq!(scripted.b.episodes, 6);
        // The scripted push player beats an untrained policy.
        assert!(scripted.margin < 0.0, "{scripted:?}");
        let mut ev = Evaluator::spawn(game, 11).unwrap();
        assert!(ev.submit(req.clone()));
        assert!(ev.is_busy() && !ev.submit(req.clone()), "one at a time");
        let threaded = wait(&mut ev);
        assert_eq!(threaded.vs_random, direct.vs_random);
        assert_eq!(threaded.vs_scripted, direct.vs_scripted);
        assert!(!ev.is_busy() && ev.poll().is_none());
        // Another step count, other episodes.
        assert!(ev.submit(EvalRequest {
            env_steps: 2000,
            ..req
        }));
        assert_ne!(wait(&mut ev).vs_random, direct.vs_random);
    }

    #[test]
    fn a_snapshot_of_another_game_is_an_error_not_a_panic() {
        let req = EvalRequest {
            env_steps: 0,
            side: 0,
            snapshot: snapshot(GameKind::Push),
            episodes: 2,
        };
        let mut ev = Evaluator::spawn(GameKind::Soccer, 1).unwrap();
        assert!(ev.submit(req));
        let t0 = Instant::now();
        let r = loop {
            if let Some(r) = ev.poll() {
                break r;
            }
            assert!(t0.elapsed().as_secs() < 60);
            std::thread::sleep(std::time::Duration::from_millis(5));
        };
        assert!(r.is_err(), "{r:?}");
    }

    #[test]
    fn intervals_and_ranges() {
        let c = EvalConfig::default();
        assert_eq!(c.interval(1_000_000), 100_000);
        assert_eq!(c.interval(5), 1);
        let c = EvalConfig {
            every_env_steps: 7,
            ..c
        };
        assert_eq!(c.interval(1_000_000), 7);
        assert!(
            EvalConfig {
                episodes: 1,
                ..EvalConfig::default()
            }
            .validate()
            .is_err()
        );
    }
}
