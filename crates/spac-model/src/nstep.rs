//! n-step returns for the replay buffer (a documented deviation from the paper's one-step
//! targets, standard since Ape-X and D4PG).
//!
//! [`NStep`] keeps, for every environment stream, the last `n` one-step transitions. Once `n`
//! are queued it emits the oldest as an *n-step transition*: its own observation and actions,
//! the discounted reward sum `Σ_{k<h} γ^k r_{t+k}` of every player, the observation `h` steps
//! later and that step's `terminated` flag, with the horizon `h` stored beside it, so that the
//! learner bootstraps with `γ^h`. When an episode ends (terminated or truncated) every queued
//! transition of that stream is emitted at once with the horizon it has (`h < n` near the end
//! of an episode), and [`NStep::flush`] does the same on demand (the learner service flushes at
//! the end of every worker segment, whose streams do not continue into the next segment).
//! With `n = 1` every transition is emitted as it arrives, identical to the one-step buffer.
//!
//! The actions inside the `h` steps are those the behaviour policy took: the n-step target is
//! the uncorrected off-policy estimate, the usual practice (the bias is small for small `n`).
//!
//! Games against a frozen opponent ([`Frozen`]): the frozen side is the same for a whole episode
//! and a stream's queue never spans two episodes, so an n-step transition keeps the frozen side
//! of its first step, and the frozen players' next actions of its *last* step, the one whose
//! next state it bootstraps from.

use spac_core::{FROZEN_NONE, frozen_code, frozen_side};

use crate::Result;
use crate::replay::{Frozen, ReplayBuffer, Transition};
use spac_core::RowWidths;

/// One stream's queue: a ring of up to `n` transitions in flat columns.
#[derive(Debug, Clone, Default)]
struct Queue {
    head: usize,
    len: usize,
    obs: Vec<f32>,
    extra: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    next_obs: Vec<f32>,
    next_extra: Vec<f32>,
    terminated: Vec<bool>,
    /// Frozen codes ([`spac_core::frozen_code`]).
    frozen: Vec<u8>,
    /// The frozen players' next actions (`actions` wide; written for frozen steps only).
    frozen_next: Vec<f32>,
}

/// The n-step accumulator in front of a [`ReplayBuffer`].
#[derive(Debug, Clone)]
pub struct NStep {
    n: usize,
    gamma: f32,
    widths: RowWidths,
    queues: Vec<Queue>,
    reward_sum: Vec<f32>,
    /// `actions` zeros: the frozen next actions of a queue whose frozen side changed (a stream
    /// is flushed at every episode end, so only a caller mixing episodes in one stream sees it).
    zeros: Vec<f32>,
}

impl NStep {
    /// An accumulator of `n`-step returns (`n >= 1`) with discount `gamma`, for `replay`'s layout.
    pub fn new(n: usize, gamma: f64, replay: &ReplayBuffer) -> NStep {
        let widths = replay.widths();
        NStep {
            n: n.max(1),
            gamma: gamma as f32,
            widths,
            queues: Vec::new(),
            reward_sum: vec![0.0; widths.rewards],
            zeros: vec![0.0; widths.actions],
        }
    }

    /// The horizon `n`.
    pub fn n(&self) -> usize {
        self.n
    }

    fn queue(&mut self, stream: usize) -> &mut Queue {
        if self.queues.len() <= stream {
            let (n, w) = (self.n, self.widths);
            self.queues.resize_with(stream + 1, || Queue {
                obs: vec![0.0; n * w.obs],
                extra: vec![0.0; n * w.extra],
                actions: vec![0.0; n * w.actions],
                rewards: vec![0.0; n * w.rewards],
                next_obs: vec![0.0; n * w.obs],
                next_extra: vec![0.0; n * w.extra],
                terminated: vec![false; n],
                frozen: vec![FROZEN_NONE; n],
                frozen_next: vec![0.0; n * w.actions],
                ..Queue::default()
            });
        }
        &mut self.queues[stream]
    }

    /// Adds one step of `stream`; `ended` says whether its episode ended there (terminated or
    /// truncated). Emits into `replay` what became complete. A transition the replay buffer
    /// would reject (wrong lengths, NaN or infinity) is rejected here, before it is queued.
    pub fn push(
        &mut self,
        stream: usize,
        t: &Transition<'_>,
        ended: bool,
        replay: &mut ReplayBuffer,
    ) -> Result<()> {
        self.push_frozen(stream, t, None, ended, replay)
    }

    /// [`NStep::push`] of a step that may have been played against a frozen opponent
    /// (`frozen`; `None`: self-play), checked as [`ReplayBuffer::push_entry`] checks it.
    pub fn push_frozen(
        &mut self,
        stream: usize,
        t: &Transition<'_>,
        frozen: Option<Frozen<'_>>,
        ended: bool,
        replay: &mut ReplayBuffer,
    ) -> Result<()> {
        if self.n == 1 {
            return replay.push_entry(t, 1, frozen);
        }
        replay.check(t)?;
        if let Some(f) = &frozen {
            replay.check_frozen(f)?;
        }
        let (n, w) = (self.n, self.widths);
        let q = self.queue(stream);
        let slot = (q.head + q.len) % n;
        q.frozen[slot] = frozen_code(frozen.map(|f| f.side));
        if let Some(f) = frozen {
            q.frozen_next[slot * w.actions..(slot + 1) * w.actions].copy_from_slice(f.next_actions);
        }
        q.obs[slot * w.obs..(slot + 1) * w.obs].copy_from_slice(t.obs);
        q.extra[slot * w.extra..(slot + 1) * w.extra].copy_from_slice(t.extra);
        q.actions[slot * w.actions..(slot + 1) * w.actions].copy_from_slice(t.actions);
        q.rewards[slot * w.rewards..(slot + 1) * w.rewards].copy_from_slice(t.rewards);
        q.next_obs[slot * w.obs..(slot + 1) * w.obs].copy_from_slice(t.next_obs);
        q.next_extra[slot * w.extra..(slot + 1) * w.extra].copy_from_slice(t.next_extra);
        q.terminated[slot] = t.terminated;
        q.len += 1;
        if ended {
            self.flush(stream, replay)
        } else if self.queues[stream].len == n {
            self.emit_oldest(stream, replay)
        } else {
            Ok(())
        }
    }

    /// Emits every queued transition of `stream` (each with the horizon it has) and empties it.
    pub fn flush(&mut self, stream: usize, replay: &mut ReplayBuffer) -> Result<()> {
        while self.queues.get(stream).is_some_and(|q| q.len > 0) {
            self.emit_oldest(stream, replay)?;
        }
        Ok(())
    }

    /// [`NStep::flush`] of every stream.
    pub fn flush_all(&mut self, replay: &mut ReplayBuffer) -> Result<()> {
        for s in 0..self.queues.len() {
            self.flush(s, replay)?;
        }
        Ok(())
    }

    /// Transitions queued over all streams (not yet in the replay buffer).
    pub fn pending(&self) -> usize {
        self.queues.iter().map(|q| q.len).sum()
    }

    /// Emits the oldest queued transition of `stream` with the horizon of the whole queue.
    fn emit_oldest(&mut self, stream: usize, replay: &mut ReplayBuffer) -> Result<()> {
        let (n, w, gamma) = (self.n, self.widths, self.gamma);
        let q = &mut self.queues[stream];
        let h = q.len;
        self.reward_sum.fill(0.0);
        let mut disc = 1.0f32;
        for k in 0..h {
            let s = (q.head + k) % n;
            for (acc, r) in self
                .reward_sum
                .iter_mut()
                .zip(&q.rewards[s * w.rewards..(s + 1) * w.rewards])
            {
                *acc += disc * r;
            }
            disc *= gamma;
        }
        let (first, last) = (q.head, (q.head + h - 1) % n);
        // The episode's frozen side; the next actions at the state bootstrapped from.
        let frozen = frozen_side(q.frozen[first]).map(|side| Frozen {
            side,
            next_actions: if q.frozen[last] == q.frozen[first] {
                &q.frozen_next[last * w.actions..(last + 1) * w.actions]
            } else {
                &self.zeros
            },
        });
        let t = Transition {
            obs: &q.obs[first * w.obs..(first + 1) * w.obs],
            extra: &q.extra[first * w.extra..(first + 1) * w.extra],
            actions: &q.actions[first * w.actions..(first + 1) * w.actions],
            rewards: &self.reward_sum,
            next_obs: &q.next_obs[last * w.obs..(last + 1) * w.obs],
            next_extra: &q.next_extra[last * w.extra..(last + 1) * w.extra],
            terminated: q.terminated[last],
        };
        let pushed = replay.push_entry(&t, h as u32, frozen);
        q.head = (q.head + 1) % n;
        q.len -= 1;
        pushed
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use spac_env::GameKind;

    /// A step of Push whose every column holds `v`, reward `r` for every player.
    fn step(v: f32, r: f32, term: bool, f: impl FnOnce(&Transition<'_>)) {
        let spec = GameKind::Push.spec();
        let obs = vec![v; spec.players * spec.obs_dim];
        let next = vec![v + 1.0; spec.players * spec.obs_dim];
        let extra = vec![v; 2 * spec.extra_state_dim];
        let next_extra = vec![v + 1.0; 2 * spec.extra_state_dim];
        let actions = vec![v; spec.players * spec.action_dim];
        let rewards = vec![r; spec.players];
        f(&Transition {
            obs: &obs,
            extra: &extra,
            actions: &actions,
            rewards: &rewards,
            next_obs: &next,
            next_extra: &next_extra,
            terminated: term,
        });
    }

    #[test]
    fn three_step_returns_sum_discounted_rewards_and_flush_at_episode_end() {
        let spec = GameKind::Push.spec();
        let mut rb = ReplayBuffer::new(&spec, 100).unwrap();
        let mut ns = NStep::new(3, 0.5, &rb);
        // Stream 0: rewards 1, 2, 4, 8, episode terminates at the 4th step.
        for (k, r) in [1.0, 2.0, 4.0, 8.0].into_iter().enumerate() {
            step(k as f32, r, k == 3, |t| {
                ns.push(0, t, k == 3, &mut rb).unwrap()
            });
            // Nothing is emitted before three steps are queued.
            assert_eq!(rb.len(), [0, 0, 1, 4][k], "after step {k}");
        }
        assert_eq!(ns.pending(), 0);
        // Entry 0: obs of step 0, 1 + 0.5*2 + 0.25*4 = 3, next obs of step 2, horizon 3.
        let e = rb.get(0);
        assert_eq!((e.obs[0], e.rewards[0], e.next_obs[0]), (0.0, 3.0, 3.0));
        assert_eq!((rb.horizon(0), e.terminated), (3, false));
        // Entry 1: 2 + 0.5*4 + 0.25*8 = 6, ends at the terminal step (next obs 4).
        let e = rb.get(1);
        assert_eq!(
            (e.rewards[0], e.next_obs[0], e.terminated),
            (6.0, 4.0, true)
        );
        assert_eq!(rb.horizon(1), 3);
        // The flush at the episode end: 4 + 0.5*8 with horizon 2, then 8 with horizon 1.
        assert_eq!((rb.get(2).rewards[0], rb.horizon(2)), (8.0, 2));
        assert_eq!((rb.get(3).rewards[0], rb.horizon(3)), (8.0, 1));
        assert!(rb.get(2).terminated && rb.get(3).terminated);
    }

    #[test]
    fn streams_are_independent_and_flush_bootstraps_a_cut_episode() {
        let spec = GameKind::Push.spec();
        let mut rb = ReplayBuffer::new(&spec, 100).unwrap();
        let mut ns = NStep::new(4, 1.0, &rb);
        step(10.0, 1.0, false, |t| ns.push(0, t, false, &mut rb).unwrap());
        step(20.0, 5.0, false, |t| ns.push(1, t, false, &mut rb).unwrap());
        step(11.0, 1.0, false, |t| ns.push(0, t, false, &mut rb).unwrap());
        assert_eq!((rb.len(), ns.pending()), (0, 3));
        ns.flush_all(&mut rb).unwrap();
        assert_eq!((rb.len(), ns.pending()), (3, 0));
        // Stream 0's first step: 1 + 1 over two steps, next obs of its second step, not
        // terminal (the learner bootstraps from it with gamma^2).
        let e = rb.get(0);
        assert_eq!((e.obs[0], e.rewards[0], e.next_obs[0]), (10.0, 2.0, 12.0));
        assert_eq!((rb.horizon(0), e.terminated), (2, false));
        assert_eq!((rb.get(1).obs[0], rb.horizon(1)), (11.0, 1));
        assert_eq!((rb.get(2).obs[0], rb.get(2).rewards[0]), (20.0, 5.0));
    }

    #[test]
    fn bad_steps_are_rejected_before_they_are_queued_and_n1_is_the_plain_buffer() {
        let spec = GameKind::Push.spec();
        let mut rb = ReplayBuffer::new(&spec, 100).unwrap();
        let mut ns = NStep::new(3, 0.9, &rb);
        step(1.0, f32::NAN, false, |t| {
            assert!(ns.push(0, t, false, &mut rb).is_err());
        });
        assert_eq!(ns.pending(), 0);
        let mut one = NStep::new(1, 0.9, &rb);
        step(1.0, 2.0, false, |t| one.push(0, t, false, &mut rb).unwrap());
        assert_eq!((rb.len(), rb.horizon(0), rb.get(0).rewards[0]), (1, 1, 2.0));
    }

    #[test]
    fn an_n_step_entry_keeps_its_frozen_side_and_its_last_steps_next_actions() {
        let spec = GameKind::Push.spec();
        let w = spec.players * spec.action_dim;
        for n in [1, 3] {
            let mut rb = ReplayBuffer::new(&spec, 100).unwrap();
            let mut ns = NStep::new(n, 0.5, &rb);
            // Stream 0: side 1 frozen, next actions 10 + k at step k; terminates at step 3.
            // Stream 1: self-play, one step, cut by the flush.
            for k in 0..4 {
                let next = vec![10.0 + k as f32; w];
                let f = Frozen {
                    side: spac_core::Side::One,
                    next_actions: &next,
                };
                step(k as f32, 1.0, k == 3, |t| {
                    ns.push_frozen(0, t, Some(f), k == 3, &mut rb).unwrap()
                });
            }
            step(20.0, 1.0, false, |t| ns.push(1, t, false, &mut rb).unwrap());
            ns.flush_all(&mut rb).unwrap();
            assert_eq!(rb.len(), 5);
            for i in 0..4 {
                let f = rb.frozen(i).unwrap();
                assert_eq!(f.side, spac_core::Side::One, "n {n} entry {i}");
                // The entry of step i bootstraps from step min(i + n, 4) - 1's next state.
                let last = (i + n).min(4) - 1;
                assert_eq!(rb.get(i).next_obs[0], last as f32 + 1.0);
                assert_eq!(
                    f.next_actions,
                    vec![10.0 + last as f32; w],
                    "n {n} entry {i}"
                );
            }
            assert!(rb.frozen(4).is_none() && rb.get(4).obs[0] == 20.0);
        }
    }
}
