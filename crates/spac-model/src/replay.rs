//! The replay buffer of the paper's self-play tuple `(S, o_1, o_2, a_1, a_2, r_1, r_2, S', done)`.
//!
//! Each entry is one step of one environment: every player's observation, each side's extra state
//! (together they are `S`, see [`crate::critic`]), every player's action and reward, the same for
//! the next step, and whether the episode *terminated* there. Truncated steps are stored as
//! ordinary transitions whose next state is the final one, so that learners bootstrap from it.

use rand::Rng;
use rand_pcg::Pcg64Mcg;
use spac_env::{GameSpec, SIDES};

use crate::Result;
use crate::error::check_len;

/// One environment step, borrowed from the rollout buffers.
#[derive(Debug, Clone, Copy)]
pub struct Transition<'a> {
    /// Every player's observation (`players * obs_dim`).
    pub obs: &'a [f32],
    /// Each side's extra state (`SIDES * extra_state_dim`).
    pub extra: &'a [f32],
    /// Every player's action (`players * action_dim`).
    pub actions: &'a [f32],
    /// Every player's reward (`players`).
    pub rewards: &'a [f32],
    /// Every player's next observation (the final one if the episode ended).
    pub next_obs: &'a [f32],
    /// Each side's next extra state.
    pub next_extra: &'a [f32],
    /// The episode reached a terminal state at this step (no bootstrapping).
    pub terminated: bool,
}

/// A ring buffer of transitions in flat columns, stored in blocks of [`BLOCK`] entries: a full
/// block is never moved, so filling the buffer costs no reallocation copies (each value is
/// written once and its memory faulted in once).
#[derive(Debug, Clone)]
pub struct ReplayBuffer {
    spec: GameSpec,
    capacity: usize,
    len: usize,
    next: usize,
    blocks: Vec<Block>,
}

/// Entries per block (a power of two: entry `i` is entry `i % BLOCK` of block `i / BLOCK`).
const BLOCK: usize = 1 << 14;

/// The columns of up to [`BLOCK`] consecutive entries.
#[derive(Debug, Clone, Default)]
struct Block {
    obs: Vec<f32>,
    extra: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    next_obs: Vec<f32>,
    next_extra: Vec<f32>,
    terminated: Vec<f32>,
    horizon: Vec<u32>,
}

impl Block {
    /// An empty block with room for `n` entries.
    fn with_capacity(n: usize, w: Widths) -> Block {
        Block {
            obs: Vec::with_capacity(n * w.obs),
            extra: Vec::with_capacity(n * w.extra),
            actions: Vec::with_capacity(n * w.actions),
            rewards: Vec::with_capacity(n * w.rewards),
            next_obs: Vec::with_capacity(n * w.obs),
            next_extra: Vec::with_capacity(n * w.extra),
            terminated: Vec::with_capacity(n),
            horizon: Vec::with_capacity(n),
        }
    }
}

/// Column widths of one entry.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Widths {
    pub(crate) obs: usize,
    pub(crate) extra: usize,
    pub(crate) actions: usize,
    pub(crate) rewards: usize,
}

impl ReplayBuffer {
    /// An empty buffer holding at most `capacity` transitions (memory is reserved as it fills).
    pub fn new(spec: &GameSpec, capacity: usize) -> Result<ReplayBuffer> {
        if capacity == 0 {
            return Err(crate::ModelError::Config(
                "replay capacity must be at least 1".into(),
            ));
        }
        Ok(ReplayBuffer {
            spec: spec.clone(),
            capacity,
            len: 0,
            next: 0,
            blocks: Vec::new(),
        })
    }

    pub(crate) fn widths(&self) -> Widths {
        let s = &self.spec;
        Widths {
            obs: s.players * s.obs_dim,
            extra: SIDES * s.extra_state_dim,
            actions: s.players * s.action_dim,
            rewards: s.players,
        }
    }

    /// Transitions stored.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Maximum transitions held.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Adds a one-step transition (overwriting the oldest when full). Wrong lengths or
    /// non-finite values are rejected and nothing is stored.
    pub fn push(&mut self, t: &Transition<'_>) -> Result<()> {
        self.push_n(t, 1)
    }

    /// Checks a transition's lengths and values as [`ReplayBuffer::push`] does, storing nothing.
    pub fn check(&self, t: &Transition<'_>) -> Result<()> {
        let w = self.widths();
        check_len("transition obs", t.obs.len(), w.obs)?;
        check_len("transition next_obs", t.next_obs.len(), w.obs)?;
        check_len("transition extra", t.extra.len(), w.extra)?;
        check_len("transition next_extra", t.next_extra.len(), w.extra)?;
        check_len("transition actions", t.actions.len(), w.actions)?;
        check_len("transition rewards", t.rewards.len(), w.rewards)?;
        let all = [
            t.obs,
            t.extra,
            t.actions,
            t.rewards,
            t.next_obs,
            t.next_extra,
        ];
        if all.iter().any(|c| c.iter().any(|x| !x.is_finite())) {
            return Err(crate::ModelError::NonFinite {
                what: "a transition (not stored)",
            });
        }
        Ok(())
    }

    /// Adds an `horizon`-step transition (see [`crate::nstep`]): its rewards are the discounted
    /// sum over `horizon` steps and its next state is `horizon` steps later, so a learner
    /// bootstraps with `γ^horizon`. Rejected like [`ReplayBuffer::push`].
    pub fn push_n(&mut self, t: &Transition<'_>, horizon: u32) -> Result<()> {
        self.check(t)?;
        if horizon == 0 {
            return Err(crate::ModelError::Config(
                "a transition's horizon must be at least 1 step".into(),
            ));
        }
        let w = self.widths();
        let term = if t.terminated { 1.0 } else { 0.0 };
        if self.len < self.capacity {
            if self.len.is_multiple_of(BLOCK) {
                let n = BLOCK.min(self.capacity - self.len);
                self.blocks.push(Block::with_capacity(n, w));
            }
            let b = self.blocks.last_mut().expect("a block was just added");
            b.obs.extend_from_slice(t.obs);
            b.extra.extend_from_slice(t.extra);
            b.actions.extend_from_slice(t.actions);
            b.rewards.extend_from_slice(t.rewards);
            b.next_obs.extend_from_slice(t.next_obs);
            b.next_extra.extend_from_slice(t.next_extra);
            b.terminated.push(term);
            b.horizon.push(horizon);
            self.len += 1;
        } else {
            let (b, i) = (&mut self.blocks[self.next / BLOCK], self.next % BLOCK);
            b.obs[i * w.obs..(i + 1) * w.obs].copy_from_slice(t.obs);
            b.extra[i * w.extra..(i + 1) * w.extra].copy_from_slice(t.extra);
            b.actions[i * w.actions..(i + 1) * w.actions].copy_from_slice(t.actions);
            b.rewards[i * w.rewards..(i + 1) * w.rewards].copy_from_slice(t.rewards);
            b.next_obs[i * w.obs..(i + 1) * w.obs].copy_from_slice(t.next_obs);
            b.next_extra[i * w.extra..(i + 1) * w.extra].copy_from_slice(t.next_extra);
            b.terminated[i] = term;
            b.horizon[i] = horizon;
        }
        self.next = (self.next + 1) % self.capacity;
        Ok(())
    }

    /// `n` indices drawn uniformly with replacement into `out` (cleared first).
    pub fn sample_into(&self, rng: &mut Pcg64Mcg, n: usize, out: &mut Vec<usize>) {
        out.clear();
        if self.len == 0 {
            return;
        }
        out.extend((0..n).map(|_| rng.random_range(0..self.len)));
    }

    /// Reads one value of every cache line of the entries `idx` and returns a checksum of
    /// them (pass it to [`std::hint::black_box`]). A sampled batch is scattered over a buffer
    /// far larger than the caches: these independent loads have their misses served in
    /// parallel, so that the batch assembly that follows copies from cache.
    pub(crate) fn touch(&self, idx: &[usize]) -> u32 {
        /// f32 values per 64-byte cache line.
        const LINE: usize = 16;
        let w = self.widths();
        let touch = |col: &[f32], width: usize, i: usize| {
            let row = &col[i * width..(i + 1) * width];
            row.iter()
                .step_by(LINE)
                .chain(row.last())
                .fold(0u32, |s, v| s ^ v.to_bits())
        };
        idx.iter().fold(0u32, |sum, &i| {
            let (b, i) = (&self.blocks[i / BLOCK], i % BLOCK);
            sum ^ touch(&b.obs, w.obs, i)
                ^ touch(&b.next_obs, w.obs, i)
                ^ touch(&b.extra, w.extra, i)
                ^ touch(&b.next_extra, w.extra, i)
                ^ touch(&b.actions, w.actions, i)
                ^ touch(&b.rewards, w.rewards, i)
                ^ touch(&b.terminated, 1, i)
                ^ b.horizon[i]
        })
    }

    /// Steps spanned by entry `i` (1 unless it came from [`crate::nstep::NStep`]).
    pub fn horizon(&self, i: usize) -> u32 {
        self.blocks[i / BLOCK].horizon[i % BLOCK]
    }

    /// Entry `i` as a borrowed transition.
    pub fn get(&self, i: usize) -> Transition<'_> {
        let w = self.widths();
        let (b, i) = (&self.blocks[i / BLOCK], i % BLOCK);
        Transition {
            obs: &b.obs[i * w.obs..(i + 1) * w.obs],
            extra: &b.extra[i * w.extra..(i + 1) * w.extra],
            actions: &b.actions[i * w.actions..(i + 1) * w.actions],
            rewards: &b.rewards[i * w.rewards..(i + 1) * w.rewards],
            next_obs: &b.next_obs[i * w.obs..(i + 1) * w.obs],
            next_extra: &b.next_extra[i * w.extra..(i + 1) * w.extra],
            terminated: b.terminated[i] != 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use spac_env::GameKind;

    fn t(v: f32, spec: &GameSpec, obs: &mut Vec<f32>) -> (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>) {
        *obs = vec![v; spec.players * spec.obs_dim];
        (
            vec![v; 2 * spec.extra_state_dim],
            vec![v; spec.players * spec.action_dim],
            vec![v; spec.players],
            vec![v + 0.5; spec.players * spec.obs_dim],
        )
    }

    #[test]
    fn ring_overwrites_oldest_and_rejects_bad_input() {
        let spec = GameKind::Push.spec();
        let mut rb = ReplayBuffer::new(&spec, 3).unwrap();
        let mut obs = Vec::new();
        for k in 0..5 {
            let (e, a, r, n) = t(k as f32, &spec, &mut obs);
            rb.push(&Transition {
                obs: &obs,
                extra: &e,
                actions: &a,
                rewards: &r,
                next_obs: &n,
                next_extra: &e,
                terminated: k == 4,
            })
            .unwrap();
        }
        assert_eq!(rb.len(), 3);
        // Entries 0 and 1 were overwritten by 3 and 4.
        let firsts: Vec<f32> = (0..3).map(|i| rb.get(i).obs[0]).collect();
        assert_eq!(firsts, [3.0, 4.0, 2.0]);
        assert!(rb.get(1).terminated && !rb.get(0).terminated);
        assert_eq!(rb.get(2).next_obs[0], 2.5);
        let (e, a, mut r, n) = t(9.0, &spec, &mut obs);
        r[1] = f32::NAN;
        assert!(
            rb.push(&Transition {
                obs: &obs,
                extra: &e,
                actions: &a,
                rewards: &r,
                next_obs: &n,
                next_extra: &e,
                terminated: false
            })
            .is_err()
        );
        assert!(
            rb.push(&Transition {
                obs: &obs[1..],
                extra: &e,
                actions: &a,
                rewards: &r,
                next_obs: &n,
                next_extra: &e,
                terminated: false
            })
            .is_err()
        );
        assert_eq!(
            firsts,
            (0..3).map(|i| rb.get(i).obs[0]).collect::<Vec<_>>(),
            "a rejected push changed the buffer"
        );
        let mut idx = Vec::new();
        rb.sample_into(&mut Pcg64Mcg::seed_from_u64(1), 50, &mut idx);
        assert_eq!(idx.len(), 50);
        assert!(idx.iter().all(|&i| i < 3));
    }

    #[test]
    fn entries_across_blocks_are_stored_and_overwritten_in_ring_order() {
        let spec = GameKind::Push.spec();
        let cap = BLOCK + 3;
        let mut rb = ReplayBuffer::new(&spec, cap).unwrap();
        let mut obs = Vec::new();
        for k in 0..cap + 5 {
            let (e, a, r, n) = t(k as f32, &spec, &mut obs);
            rb.push_n(
                &Transition {
                    obs: &obs,
                    extra: &e,
                    actions: &a,
                    rewards: &r,
                    next_obs: &n,
                    next_extra: &e,
                    terminated: k % 3 == 0,
                },
                1 + (k % 4) as u32,
            )
            .unwrap();
        }
        assert_eq!(rb.len(), cap);
        // Entries 0..5 were overwritten by cap..cap + 5; the rest hold their own index.
        for i in [0, 4, 5, BLOCK - 1, BLOCK, BLOCK + 2] {
            let k = if i < 5 { cap + i } else { i };
            let e = rb.get(i);
            assert_eq!(
                (e.obs[0], e.next_obs[0]),
                (k as f32, k as f32 + 0.5),
                "entry {i}"
            );
            assert_eq!(e.terminated, k % 3 == 0);
            assert_eq!(rb.horizon(i), 1 + (k % 4) as u32);
        }
        std::hint::black_box(rb.touch(&[0, BLOCK, BLOCK + 2]));
    }
}
