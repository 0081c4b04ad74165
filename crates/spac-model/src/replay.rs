//! The replay buffer of the paper's self-play tuple `(S, o_1, o_2, a_1, a_2, r_1, r_2, S', done)`.
//!
//! Each entry is one step of one environment: every player's observation, each side's extra state
//! (together they are `S`, see [`crate::critic`]), every player's action and reward, the same for
//! the next step, and whether the episode *terminated* there. Truncated steps are stored as
//! ordinary transitions whose next state is the final one, so that learners bootstrap from it.
//!
//! Opponent pools: an entry may come from a game against a frozen opponent ([`Frozen`]: which
//! side was frozen, and the frozen players' actions at the next observation). Only the other
//! side learns from it, so [`ReplayBuffer::sample_side_into`] draws a side's minibatch from the
//! entries that side learns from. The frozen columns and the index of entries by frozen side are
//! allocated with the first frozen entry: a buffer of self-play entries only stores, samples and
//! costs what it did before pools existed.

use rand::Rng;
use rand_pcg::Pcg64Mcg;
use spac_core::{FROZEN_NONE, RowWidths, Side, frozen_code, frozen_side};
use spac_env::GameSpec;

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

/// The opponent-pool part of an entry played against a frozen opponent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frozen<'a> {
    /// The side a frozen opponent played (it does not learn from the entry).
    pub side: Side,
    /// Every player's slot of the frozen players' actions at the entry's next observation
    /// (`players * action_dim`, the learning side's slots unused); the learning side's TD
    /// target uses them as the frozen side's next actions.
    pub next_actions: &'a [f32],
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
    /// The entries by frozen code, from the first frozen entry on (`None`: all self-play).
    by_code: Option<CodeIndex>,
}

/// The stored entries grouped by their frozen code ([`spac_core::frozen_code`]), so that a side's
/// minibatch can be drawn uniformly from the entries it learns from.
#[derive(Debug, Clone, Default)]
struct CodeIndex {
    /// `members[c]`: the entries of code `c`, in no particular order.
    members: [Vec<u32>; 3],
    /// `pos[i]`: where entry `i` is in `members[code of i]`.
    pos: Vec<u32>,
}

impl CodeIndex {
    /// Records that entry `i` (new when `i == pos.len()`) changed from code `old` to `new`.
    fn set(&mut self, i: usize, old: Option<u8>, new: u8) {
        if let Some(old) = old {
            if old == new {
                return;
            }
            let list = &mut self.members[old as usize];
            let p = self.pos[i] as usize;
            list.swap_remove(p);
            if let Some(&moved) = list.get(p) {
                self.pos[moved as usize] = p as u32;
            }
        }
        let list = &mut self.members[new as usize];
        let p = list.len() as u32;
        list.push(i as u32);
        if i == self.pos.len() {
            self.pos.push(p);
        } else {
            self.pos[i] = p;
        }
    }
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
    /// Frozen codes, one per entry; empty while every entry of the block is self-play.
    frozen: Vec<u8>,
    /// With `frozen`: the frozen players' next actions (`players * action_dim` per entry,
    /// zeros for self-play entries).
    frozen_next: Vec<f32>,
}

impl Block {
    /// An empty block with room for `n` entries.
    fn with_capacity(n: usize, w: RowWidths) -> Block {
        Block {
            obs: Vec::with_capacity(n * w.obs),
            extra: Vec::with_capacity(n * w.extra),
            actions: Vec::with_capacity(n * w.actions),
            rewards: Vec::with_capacity(n * w.rewards),
            next_obs: Vec::with_capacity(n * w.obs),
            next_extra: Vec::with_capacity(n * w.extra),
            terminated: Vec::with_capacity(n),
            horizon: Vec::with_capacity(n),
            frozen: Vec::new(),
            frozen_next: Vec::new(),
        }
    }

    /// Code of entry `i` of the block.
    fn code(&self, i: usize) -> u8 {
        self.frozen.get(i).copied().unwrap_or(FROZEN_NONE)
    }

    /// Writes entry `i`'s frozen columns (after its other columns: the block holds it); allocates
    /// the block's columns (zeros for the other entries) with its first frozen entry.
    fn set_frozen(&mut self, i: usize, code: u8, next: Option<&[f32]>, width: usize) {
        if self.frozen.is_empty() && code == FROZEN_NONE {
            return;
        }
        let n = self.horizon.len();
        self.frozen.resize(n, FROZEN_NONE);
        self.frozen_next.resize(n * width, 0.0);
        self.frozen[i] = code;
        let slot = &mut self.frozen_next[i * width..(i + 1) * width];
        match next {
            Some(a) => slot.copy_from_slice(a),
            None => slot.fill(0.0),
        }
    }
}

impl ReplayBuffer {
    /// An empty buffer holding at most `capacity` transitions (memory is reserved as it fills).
    pub fn new(spec: &GameSpec, capacity: usize) -> Result<ReplayBuffer> {
        if capacity == 0 || u32::try_from(capacity).is_err() {
            return Err(crate::ModelError::Config(format!(
                "replay capacity must be in 1..={}, got {capacity}",
                u32::MAX
            )));
        }
        Ok(ReplayBuffer {
            spec: spec.clone(),
            capacity,
            len: 0,
            next: 0,
            blocks: Vec::new(),
            by_code: None,
        })
    }

    /// Column widths of one entry.
    pub(crate) fn widths(&self) -> RowWidths {
        crate::collector::widths(&self.spec)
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
        self.push_entry(t, horizon, None)
    }

    /// Checks the opponent-pool part of an entry: `players * action_dim` finite values.
    pub fn check_frozen(&self, f: &Frozen<'_>) -> Result<()> {
        check_len(
            "frozen next actions",
            f.next_actions.len(),
            self.widths().actions,
        )?;
        if f.next_actions.iter().any(|x| !x.is_finite()) {
            return Err(crate::ModelError::NonFinite {
                what: "a transition's frozen next actions (not stored)",
            });
        }
        Ok(())
    }

    /// [`ReplayBuffer::push_n`] of an entry that may have been played against a frozen opponent
    /// (`frozen`; `None`: self-play). Rejected like [`ReplayBuffer::push`], and when the frozen
    /// next actions have the wrong length or are not finite.
    pub fn push_entry(
        &mut self,
        t: &Transition<'_>,
        horizon: u32,
        frozen: Option<Frozen<'_>>,
    ) -> Result<()> {
        self.check(t)?;
        if let Some(f) = &frozen {
            self.check_frozen(f)?;
        }
        if horizon == 0 {
            return Err(crate::ModelError::Config(
                "a transition's horizon must be at least 1 step".into(),
            ));
        }
        let w = self.widths();
        let term = if t.terminated { 1.0 } else { 0.0 };
        let code = frozen_code(frozen.map(|f| f.side));
        let next_actions = frozen.map(|f| f.next_actions);
        let (slot, old) = if self.len < self.capacity {
            if self.len.is_multiple_of(BLOCK) {
                let n = BLOCK.min(self.capacity - self.len);
                self.blocks.push(Block::with_capacity(n, w));
            }
            let b = self.blocks.last_mut().expect("a block was just added");
            let i = b.horizon.len();
            b.obs.extend_from_slice(t.obs);
            b.extra.extend_from_slice(t.extra);
            b.actions.extend_from_slice(t.actions);
            b.rewards.extend_from_slice(t.rewards);
            b.next_obs.extend_from_slice(t.next_obs);
            b.next_extra.extend_from_slice(t.next_extra);
            b.terminated.push(term);
            b.horizon.push(horizon);
            b.set_frozen(i, code, next_actions, w.actions);
            self.len += 1;
            (self.len - 1, None)
        } else {
            let (b, i) = (&mut self.blocks[self.next / BLOCK], self.next % BLOCK);
            let old = b.code(i);
            b.obs[i * w.obs..(i + 1) * w.obs].copy_from_slice(t.obs);
            b.extra[i * w.extra..(i + 1) * w.extra].copy_from_slice(t.extra);
            b.actions[i * w.actions..(i + 1) * w.actions].copy_from_slice(t.actions);
            b.rewards[i * w.rewards..(i + 1) * w.rewards].copy_from_slice(t.rewards);
            b.next_obs[i * w.obs..(i + 1) * w.obs].copy_from_slice(t.next_obs);
            b.next_extra[i * w.extra..(i + 1) * w.extra].copy_from_slice(t.next_extra);
            b.terminated[i] = term;
            b.horizon[i] = horizon;
            b.set_frozen(i, code, next_actions, w.actions);
            (self.next, Some(old))
        };
        match &mut self.by_code {
            Some(ix) => ix.set(slot, old, code),
            None if code != FROZEN_NONE => self.build_index(),
            None => {}
        }
        self.next = (self.next + 1) % self.capacity;
        Ok(())
    }

    /// Builds the index of entries by code from the stored columns (once, with the first
    /// frozen entry).
    fn build_index(&mut self) {
        let mut ix = CodeIndex::default();
        ix.pos.reserve(self.len);
        for i in 0..self.len {
            ix.set(i, None, self.frozen_code(i));
        }
        self.by_code = Some(ix);
    }

    /// Whether the frozen columns and index exist (a frozen entry was stored once; tests).
    #[cfg(test)]
    pub(crate) fn has_frozen_index(&self) -> bool {
        self.by_code.is_some()
    }

    /// Entries stored that were played against a frozen `side` (which does not learn from them).
    pub fn frozen_entries(&self, side: Side) -> usize {
        self.by_code
            .as_ref()
            .map_or(0, |ix| ix.members[frozen_code(Some(side)) as usize].len())
    }

    /// Whether some stored entry was played against a frozen opponent.
    pub fn has_frozen(&self) -> bool {
        Side::BOTH.iter().any(|&s| self.frozen_entries(s) > 0)
    }

    /// Entries `side` learns from: self-play ones and those where the other side was frozen.
    pub fn learning_entries(&self, side: Side) -> usize {
        self.len - self.frozen_entries(side)
    }

    /// `n` indices drawn uniformly with replacement into `out` (cleared first).
    pub fn sample_into(&self, rng: &mut Pcg64Mcg, n: usize, out: &mut Vec<usize>) {
        out.clear();
        if self.len == 0 {
            return;
        }
        out.extend((0..n).map(|_| rng.random_range(0..self.len)));
    }

    /// `n` indices drawn uniformly with replacement from the entries `side` learns from
    /// ([`ReplayBuffer::learning_entries`]) into `out` (cleared first; empty if there is none).
    /// While no stored entry was played against a frozen `side` this is exactly
    /// [`ReplayBuffer::sample_into`] (the same draws from `rng`).
    pub fn sample_side_into(&self, rng: &mut Pcg64Mcg, n: usize, side: Side, out: &mut Vec<usize>) {
        let Some(ix) = self
            .by_code
            .as_ref()
            .filter(|_| self.frozen_entries(side) > 0)
        else {
            return self.sample_into(rng, n, out);
        };
        out.clear();
        // Self-play entries, then those of a frozen other side.
        let (own, other) = (
            &ix.members[FROZEN_NONE as usize],
            &ix.members[frozen_code(Some(side.opponent())) as usize],
        );
        let total = own.len() + other.len();
        if total == 0 {
            return;
        }
        out.extend((0..n).map(|_| {
            let k = rng.random_range(0..total);
            let i = match own.get(k) {
                Some(&i) => i,
                None => other[k - own.len()],
            };
            i as usize
        }));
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
            let frozen = if b.frozen.is_empty() {
                0
            } else {
                u32::from(b.frozen[i]) ^ touch(&b.frozen_next, w.actions, i)
            };
            sum ^ frozen
                ^ touch(&b.obs, w.obs, i)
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

    /// Entry `i`'s frozen code ([`spac_core::frozen_code`]; 0 for self-play).
    pub fn frozen_code(&self, i: usize) -> u8 {
        self.blocks[i / BLOCK].code(i % BLOCK)
    }

    /// Entry `i`'s opponent-pool part, `None` for a self-play entry.
    pub fn frozen(&self, i: usize) -> Option<Frozen<'_>> {
        let (b, i) = (&self.blocks[i / BLOCK], i % BLOCK);
        let side = frozen_side(b.code(i))?;
        let w = self.widths().actions;
        Some(Frozen {
            side,
            next_actions: &b.frozen_next[i * w..(i + 1) * w],
        })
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
    /// Push entry `k` (every value `k`) with frozen code `code`, next actions `k + 0.25`.
    fn push_coded(rb: &mut ReplayBuffer, spec: &GameSpec, k: usize, code: u8) {
        let mut obs = Vec::new();
        let (e, a, r, n) = t(k as f32, spec, &mut obs);
        let next = vec![k as f32 + 0.25; spec.players * spec.action_dim];
        let f = frozen_side(code).map(|side| Frozen {
            side,
            next_actions: &next,
        });
        let tr = Transition {
            obs: &obs,
            extra: &e,
            actions: &a,
            rewards: &r,
            next_obs: &n,
            next_extra: &e,
            terminated: false,
        };
        rb.push_entry(&tr, 1, f).unwrap();
    }

    #[test]
    fn a_sides_samples_come_only_from_the_entries_it_learns_from() {
        let spec = GameKind::Push.spec();
        let mut rb = ReplayBuffer::new(&spec, 9).unwrap();
        let draws = |rb: &ReplayBuffer, side: Option<Side>| {
            let mut idx = Vec::new();
            let mut rng = Pcg64Mcg::seed_from_u64(3);
            match side {
                Some(s) => rb.sample_side_into(&mut rng, 400, s, &mut idx),
                None => rb.sample_into(&mut rng, 400, &mut idx),
            }
            idx
        };
        // Self-play only: no frozen column, and per-side sampling is plain sampling.
        for k in 0..3 {
            push_coded(&mut rb, &spec, k, 0);
        }
        assert!(!rb.has_frozen() && rb.by_code.is_none());
        assert!(rb.blocks[0].frozen.is_empty());
        assert_eq!(draws(&rb, Some(Side::One)), draws(&rb, None));
        // Codes 0, 0, 0, 2, 1, 2, 2, 0, 1 (entry k holds value k).
        for (k, code) in [2, 1, 2, 2, 0, 1].into_iter().enumerate() {
            push_coded(&mut rb, &spec, k + 3, code);
        }
        assert_eq!(
            (rb.frozen_entries(Side::Zero), rb.frozen_entries(Side::One)),
            (2, 3)
        );
        assert_eq!(rb.learning_entries(Side::One), 6);
        assert_eq!(rb.frozen_code(3), 2);
        let f = rb.frozen(3).unwrap();
        assert_eq!((f.side, f.next_actions[0]), (Side::One, 3.25));
        assert!(rb.frozen(0).is_none() && rb.frozen(7).is_none());
        let codes = |rb: &ReplayBuffer, idx: &[usize]| -> Vec<u8> {
            idx.iter().map(|&i| rb.frozen_code(i)).collect()
        };
        for (side, banned) in [(Side::Zero, 1), (Side::One, 2)] {
            let idx = draws(&rb, Some(side));
            assert_eq!(idx.len(), 400);
            let c = codes(&rb, &idx);
            assert!(!c.contains(&banned), "{side}: {c:?}");
            // Every entry the side learns from is drawn (uniformly: 400 draws over 6 or 7).
            let mut seen: Vec<usize> = idx.clone();
            seen.sort_unstable();
            seen.dedup();
            assert_eq!(seen.len(), rb.learning_entries(side), "{side}");
        }
        // Overwriting (the ring wraps at 9) moves entries between the codes' index sets.
        push_coded(&mut rb, &spec, 9, 1); // entry 0: 0 -> 1
        push_coded(&mut rb, &spec, 10, 0); // entry 1: 0 -> 0
        push_coded(&mut rb, &spec, 11, 0); // entry 2: 0 -> 0
        push_coded(&mut rb, &spec, 12, 0); // entry 3: 2 -> 0
        assert_eq!(
            (rb.frozen_entries(Side::Zero), rb.frozen_entries(Side::One)),
            (3, 2)
        );
        assert!(rb.frozen(3).is_none() && rb.get(3).obs[0] == 12.0);
        assert_eq!(rb.frozen(0).unwrap().next_actions[1], 9.25);
        assert!(!codes(&rb, &draws(&rb, Some(Side::Zero))).contains(&1));
        // Once every frozen entry is overwritten, sampling is plain sampling again.
        for k in 13..22 {
            push_coded(&mut rb, &spec, k, 0);
        }
        assert!(!rb.has_frozen());
        assert_eq!(draws(&rb, Some(Side::Zero)), draws(&rb, None));
        std::hint::black_box(rb.touch(&[0, 4, 8]));
        // Bad frozen next actions are rejected and nothing is stored.
        let mut obs = Vec::new();
        let (e, a, r, n) = t(1.0, &spec, &mut obs);
        let tr = Transition {
            obs: &obs,
            extra: &e,
            actions: &a,
            rewards: &r,
            next_obs: &n,
            next_extra: &e,
            terminated: false,
        };
        for next in [vec![0.0; 3], vec![f32::NAN; 4]] {
            let f = Frozen {
                side: Side::One,
                next_actions: &next,
            };
            assert!(rb.push_entry(&tr, 1, Some(f)).is_err());
        }
        assert!(!rb.has_frozen());
        // Only side 1 frozen everywhere: side 1 has nothing to learn from.
        let mut all = ReplayBuffer::new(&spec, 4).unwrap();
        for k in 0..4 {
            push_coded(&mut all, &spec, k, 2);
        }
        assert!(draws(&all, Some(Side::One)).is_empty());
        assert_eq!(draws(&all, Some(Side::Zero)), draws(&all, None));
    }
}
