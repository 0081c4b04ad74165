//! Each environment's seats when an opponent pool is on: who plays the frozen side (a stored
//! snapshot, the scripted player, uniform random actions, or nobody: self-play), the actors of
//! the stored snapshots in play (a small cache), and their actions at every step.

use std::collections::HashMap;

use spac_core::pool::{Assignment, Opponent};
use spac_core::{PolicySnapshot, Side, frozen_code};
use spac_env::{GameSpec, Policy, RandomPolicy};
use spac_model::inference::FastActor;

use crate::WorkerStats;
use crate::opponents::{OpponentQueue, Ready};

/// Who plays an environment's frozen seat.
enum Frozen {
    /// A stored snapshot (its actor is in [`Seats::actors`]).
    Snapshot(u64),
    /// The game's scripted player.
    Scripted(Box<dyn Policy>),
    /// Uniform random actions.
    Random(RandomPolicy),
}

/// One environment's current episode: its assignment and the frozen opponent playing it.
pub(super) struct Seat {
    pub(super) assignment: Assignment,
    frozen: Option<(Side, Frozen)>,
    /// `next_actions` holds this opponent's action at the current observation (the episode
    /// went on from the step that computed it).
    next_ready: bool,
}

/// Every environment's seat, the snapshot actors they use, and the step's pool columns.
pub(super) struct Seats {
    pub(super) seats: Vec<Seat>,
    actors: HashMap<u64, FastActor>,
    /// `[envs]` frozen codes of the step being played.
    pub(super) codes: Vec<u8>,
    /// `[envs, players, action_dim]`: the frozen players' actions at the next observations.
    pub(super) next_actions: Vec<f32>,
    /// Random opponents created (their seed stream index).
    randoms: u64,
    seed: u64,
    game: spac_env::GameDef,
    spec: GameSpec,
}

/// Snapshot actors kept beyond those in use.
const ACTOR_CACHE: usize = 32;

impl Seats {
    pub(super) fn new(game: spac_env::GameDef, spec: &GameSpec, envs: usize, seed: u64) -> Seats {
        Seats {
            seats: (0..envs)
                .map(|_| Seat {
                    assignment: Assignment::SELF_PLAY,
                    frozen: None,
                    next_ready: false,
                })
                .collect(),
            actors: HashMap::new(),
            codes: vec![0; envs],
            next_actions: vec![0.0; envs * spec.joint_action_dim()],
            randoms: 0,
            seed,
            game,
            spec: spec.clone(),
        }
    }

    /// Whether some environment is playing a frozen opponent now.
    pub(super) fn any_frozen(&self) -> bool {
        self.seats.iter().any(|s| s.frozen.is_some())
    }

    /// Starts environment `env`'s next episode with the next assignment (self-play when none
    /// is at hand).
    pub(super) fn start(&mut self, env: usize, queue: Option<&OpponentQueue>, stats: &WorkerStats) {
        let seat = &mut self.seats[env];
        seat.next_ready = false;
        seat.assignment = Assignment::SELF_PLAY;
        seat.frozen = None;
        let Some(q) = queue else { return };
        let Some(Ready {
            assignment,
            snapshot,
        }) = q.pop()
        else {
            if !q.is_closed() {
                WorkerStats::add(&stats.unassigned_episodes, 1);
            }
            return;
        };
        let Some(side) = assignment.frozen_side() else {
            return;
        };
        let frozen = match assignment.opponent {
            Opponent::Latest => return,
            Opponent::Scripted => match self.game.scripted() {
                Ok(p) => Frozen::Scripted(p),
                Err(e) => {
                    // The learner refuses such pools; an old league's assignment plays self-play.
                    tracing::debug!(error = %e, "scripted opponent assigned; playing self-play");
                    WorkerStats::add(&stats.unassigned_episodes, 1);
                    return;
                }
            },
            Opponent::Random => {
                self.randoms += 1;
                Frozen::Random(RandomPolicy::new(spac_env::derive_seed(
                    self.seed,
                    0x0bb0_5eed,
                    self.randoms,
                )))
            }
            Opponent::Snapshot(v) => {
                if !self.actors.contains_key(&v) {
                    match snapshot.as_deref().map(|s| self.actor(s)) {
                        Some(Ok(a)) => {
                            self.evict();
                            self.actors.insert(v, a);
                        }
                        Some(Err(why)) => {
                            tracing::warn!(version = v, %why, "assigned snapshot cannot play this game; self-play instead");
                            WorkerStats::add(&stats.assignments_skipped, 1);
                            return;
                        }
                        None => {
                            WorkerStats::add(&stats.assignments_skipped, 1);
                            return;
                        }
                    }
                }
                Frozen::Snapshot(v)
            }
        };
        let seat = &mut self.seats[env];
        seat.assignment = assignment;
        seat.frozen = Some((side, frozen));
    }

    /// A snapshot's actor, if it fits the game.
    pub(super) fn actor(&self, s: &PolicySnapshot) -> Result<FastActor, String> {
        let spec = &self.spec;
        if s.game != spec.name || s.obs_dim() != spec.obs_dim || s.action_dim() != spec.action_dim {
            return Err(format!(
                "policy for {} ({} -> {}) cannot play {}",
                s.game,
                s.obs_dim(),
                s.action_dim(),
                spec.name
            ));
        }
        FastActor::from_snapshot(s).map_err(|e| e.to_string())
    }

    /// Drops cached snapshot actors no seat uses once there are too many.
    pub(super) fn evict(&mut self) {
        if self.actors.len() < ACTOR_CACHE {
            return;
        }
        let used: Vec<u64> = self
            .seats
            .iter()
            .filter_map(|s| match s.frozen {
                Some((_, Frozen::Snapshot(v))) => Some(v),
                _ => None,
            })
            .collect();
        self.actors.retain(|v, _| used.contains(v));
    }

    /// Overwrites the frozen players' actions of every frozen environment (`obs`, `actions`:
    /// `[envs, players, ...]`) and sets the step's codes.
    pub(super) fn act(&mut self, obs: &[f32], actions: &mut [f32]) {
        let (od, ad, players) = (self.spec.obs_dim, self.spec.action_dim, self.spec.players);
        for (e, seat) in self.seats.iter_mut().enumerate() {
            self.codes[e] = frozen_code(seat.frozen.as_ref().map(|f| f.0));
            let Some((side, frozen)) = &mut seat.frozen else {
                continue;
            };
            for p in self.spec.players_of(side.index()) {
                let r = e * players + p;
                let out = &mut actions[r * ad..(r + 1) * ad];
                if seat.next_ready {
                    out.copy_from_slice(&self.next_actions[r * ad..(r + 1) * ad]);
                } else {
                    play(frozen, &mut self.actors, &obs[r * od..(r + 1) * od], out);
                }
            }
        }
    }

    /// The frozen players' actions at the step's next observations (`next_obs`), zeros
    /// elsewhere; an environment that goes on will play them at the next step.
    pub(super) fn after_step(&mut self, next_obs: &[f32], ended: impl Fn(usize) -> bool) {
        let (od, ad, players) = (self.spec.obs_dim, self.spec.action_dim, self.spec.players);
        self.next_actions.fill(0.0);
        for (e, seat) in self.seats.iter_mut().enumerate() {
            let Some((side, frozen)) = &mut seat.frozen else {
                continue;
            };
            for p in self.spec.players_of(side.index()) {
                let r = e * players + p;
                play(
                    frozen,
                    &mut self.actors,
                    &next_obs[r * od..(r + 1) * od],
                    &mut self.next_actions[r * ad..(r + 1) * ad],
                );
            }
            seat.next_ready = !ended(e);
        }
    }

    /// The versions to report for `env`'s finished episode: the frozen side's is the
    /// snapshot's (0 for scripted and random players).
    pub(super) fn versions(&self, env: usize, mut versions: [u64; 2]) -> [u64; 2] {
        if let Some((side, f)) = &self.seats[env].frozen {
            versions[side.index()] = match f {
                Frozen::Snapshot(v) => *v,
                _ => 0,
            };
        }
        versions
    }
}

/// One frozen player's action for observation `obs`.
fn play(f: &mut Frozen, actors: &mut HashMap<u64, FastActor>, obs: &[f32], out: &mut [f32]) {
    match f {
        Frozen::Snapshot(v) => match actors.get_mut(v) {
            Some(a) => a.act_into(obs, out),
            None => out.fill(0.0),
        },
        Frozen::Scripted(p) => p.act(obs, out),
        Frozen::Random(p) => p.act(obs, out),
    }
}
