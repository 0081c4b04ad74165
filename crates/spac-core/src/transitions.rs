//! [`Transitions`]: self-play experience as columns, the one form a transition has from the
//! stepping loop that produced it to the learner that stores it.
//!
//! A rollout worker's collector appends each step's [`Experience`] to a [`Transitions`]; the
//! batch *is* the wire layout (spac-proto converts it to and from the `TransitionBatch` message
//! with `From` / `TryFrom`, checking shape and finiteness there, where data enters a process);
//! the learner reads its steps back as [`Experience`]s (borrowed, no copy) into its replay or
//! rollout storage. Columns are step-major, then environment, then player: the layouts of
//! [`Experience`] with a leading `steps` axis.

use std::borrow::Cow;

/// Transitions a single batch may carry (steps x envs); larger ones are rejected as absurd.
pub const MAX_BATCH_TRANSITIONS: usize = 1 << 20;

/// Sides of a self-play match (the extra-state columns hold one row per side).
const SIDES: usize = 2;

/// A row of [`Transitions::frozen`]: self-play, both sides learn.
pub const FROZEN_NONE: u8 = 0;

/// The side a [`Transitions::frozen`] code says was played by a frozen opponent (`None`:
/// self-play; codes above 2 are not valid and also give `None`, see [`frozen_code_valid`]).
pub fn frozen_side(code: u8) -> Option<crate::Side> {
    match code {
        1 => Some(crate::Side::Zero),
        2 => Some(crate::Side::One),
        _ => None,
    }
}

/// The [`Transitions::frozen`] code of a row whose `side` was played by a frozen opponent.
pub fn frozen_code(side: Option<crate::Side>) -> u8 {
    match side {
        None => FROZEN_NONE,
        Some(s) => 1 + s.index() as u8,
    }
}

/// Whether `code` is a valid [`Transitions::frozen`] value (0, 1 or 2).
pub fn frozen_code_valid(code: u8) -> bool {
    code <= 2
}

/// One step's opponent-pool columns: per environment the [`Transitions::frozen`] code, and the
/// frozen players' actions at the next observations (`[envs, players, action_dim]`, zeros in
/// the learning side's slots).
#[derive(Debug, Clone, Copy)]
pub struct FrozenStep<'a> {
    /// `[envs]` codes ([`frozen_code`]).
    pub frozen: &'a [u8],
    /// `[envs, players, action_dim]`.
    pub next_actions: &'a [f32],
}

/// A shape no spac game has (zero or absurd sizes), or columns that disagree with their shape.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct ShapeError(pub String);

/// The shape of a batch: how many steps of how many environments, and the game's widths.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BatchShape {
    /// Steps in the batch.
    pub steps: usize,
    /// Environments per step.
    pub envs: usize,
    /// Players per environment.
    pub players: usize,
    /// Observation width per player.
    pub obs_dim: usize,
    /// Action width per player.
    pub action_dim: usize,
    /// Extra-state width per side.
    pub extra_dim: usize,
}

/// Values per row (one environment at one step) of each column: the one definition of a
/// transition's widths, for batches, the collector's steps and the replay buffer's entries
/// (`next_obs` and `next_extra` are as wide as `obs` and `extra`; PPO's means as wide as
/// `actions`, its log-probabilities and values as `rewards`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RowWidths {
    /// Every player's observation.
    pub obs: usize,
    /// Both sides' extra state.
    pub extra: usize,
    /// Every player's action (the joint action).
    pub actions: usize,
    /// One reward per player.
    pub rewards: usize,
}

impl BatchShape {
    /// Transitions (steps x envs).
    pub fn rows(&self) -> usize {
        self.steps * self.envs
    }

    /// The widths of one row of each column.
    pub fn row_widths(&self) -> RowWidths {
        RowWidths {
            obs: self.players * self.obs_dim,
            extra: SIDES * self.extra_dim,
            actions: self.players * self.action_dim,
            rewards: self.players,
        }
    }

    /// f32 values of the observation column.
    pub fn obs_len(&self) -> usize {
        self.rows() * self.row_widths().obs
    }

    /// f32 values of the extra-state column.
    pub fn extra_len(&self) -> usize {
        self.rows() * self.row_widths().extra
    }

    /// f32 values of the action (and mean) column.
    pub fn action_len(&self) -> usize {
        self.rows() * self.row_widths().actions
    }

    /// f32 values of the reward (and log-probability) column.
    pub fn player_len(&self) -> usize {
        self.rows() * self.row_widths().rewards
    }

    /// Checks that the shape could be a spac batch: at least one transition, at most
    /// [`MAX_BATCH_TRANSITIONS`] (overflow-checked), positive widths, at most 64 players and 4096
    /// values per row — before anything is allocated for it.
    pub fn check(&self) -> Result<(), ShapeError> {
        let rows = self
            .steps
            .checked_mul(self.envs)
            .filter(|&r| r <= MAX_BATCH_TRANSITIONS)
            .ok_or_else(|| {
                ShapeError(format!(
                    "{} steps x {} envs is over the limit of {MAX_BATCH_TRANSITIONS} transitions",
                    self.steps, self.envs
                ))
            })?;
        if rows == 0 || self.players == 0 || self.obs_dim == 0 || self.action_dim == 0 {
            return Err(ShapeError(format!(
                "steps, envs, players, obs_dim and action_dim must be positive (got {self:?})"
            )));
        }
        let widest = self.obs_dim.max(self.action_dim).max(self.extra_dim);
        if self.players > 64 || widest > 4096 {
            return Err(ShapeError(format!(
                "{} players of width {widest} is not a spac game",
                self.players
            )));
        }
        Ok(())
    }
}

/// One step of `envs` environments, borrowed from a collector's buffers or from a
/// [`Transitions`] batch. `obs` is `[envs, players, obs_dim]`, `extra` `[envs, 2,
/// extra_dim]`, `actions` `[envs, players, action_dim]`, `rewards` `[envs, players]`, the flags
/// `[envs]`.
#[derive(Debug, Clone, Copy)]
pub struct Experience<'a> {
    /// Observations the actions were chosen from.
    pub obs: &'a [f32],
    /// Extra state of each side at those observations.
    pub extra: &'a [f32],
    /// Actions taken (exploration included, before the game clips them).
    pub actions: &'a [f32],
    /// Rewards received.
    pub rewards: &'a [f32],
    /// Observations after the step; for an environment whose episode ended, the final ones.
    pub next_obs: &'a [f32],
    /// Extra state after the step (final where the episode ended).
    pub next_extra: &'a [f32],
    /// Episodes that terminated at this step (no bootstrapping).
    pub terminated: &'a [bool],
    /// Episodes cut by the time limit at this step (bootstrap from `next_obs`).
    pub truncated: &'a [bool],
}

/// A batch of consecutive steps of `shape.envs` environments: the columns of
/// [`Experience`] with a leading `steps` axis, terminated and truncated kept apart, and for
/// stochastic policies each action's log-probability and policy mean. The header says who sent
/// it and with which policies.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Transitions {
    /// Run the data belongs to.
    pub run_id: String,
    /// Sending worker.
    pub worker_id: String,
    /// Per-session sequence number.
    pub sequence: u64,
    /// The sending process's random session id.
    pub session: String,
    /// Policy version each side acted with.
    pub policy_versions: [u64; 2],
    /// Shape; `shape.steps` counts the steps the columns hold.
    pub shape: BatchShape,
    /// `[steps, envs, players, obs_dim]`.
    pub obs: Vec<f32>,
    /// `[steps, envs, 2, extra_dim]`.
    pub extra: Vec<f32>,
    /// `[steps, envs, players, action_dim]`, as taken (before clipping).
    pub actions: Vec<f32>,
    /// `[steps, envs, players]`.
    pub rewards: Vec<f32>,
    /// Like `obs`, after the step (final observations where an episode ended).
    pub next_obs: Vec<f32>,
    /// Like `extra`, after the step.
    pub next_extra: Vec<f32>,
    /// `[steps, envs]`: the episode terminated at this step.
    pub terminated: Vec<bool>,
    /// `[steps, envs]`: the episode was cut by the time limit at this step.
    pub truncated: Vec<bool>,
    /// Stochastic policies: `[steps, envs, players]` log-probabilities of the actions; else empty.
    pub log_probs: Vec<f32>,
    /// Stochastic policies: `[steps, envs, players, action_dim]` policy means; else empty.
    pub means: Vec<f32>,
    /// Games against frozen opponents (an opponent pool): `[steps, envs]` codes
    /// ([`frozen_code`]: 0 self-play, 1 side zero frozen, 2 side one frozen); empty when every
    /// row is self-play.
    pub frozen: Vec<u8>,
    /// With `frozen`: `[steps, envs, players, action_dim]`, the frozen players' actions at the
    /// next observations (zeros elsewhere); empty otherwise.
    pub frozen_next_actions: Vec<f32>,
}

impl Transitions {
    /// An empty batch of `shape`'s environments and widths (`shape.steps` is ignored: the batch
    /// holds no step yet) with room for `steps` steps, and for the policy columns when
    /// `stochastic`.
    pub fn with_capacity(shape: BatchShape, steps: usize, stochastic: bool) -> Transitions {
        let full = BatchShape { steps, ..shape };
        let cap = |n: usize| Vec::with_capacity(n);
        let policy = |n: usize| if stochastic { cap(n) } else { Vec::new() };
        Transitions {
            shape: BatchShape { steps: 0, ..shape },
            obs: cap(full.obs_len()),
            extra: cap(full.extra_len()),
            actions: cap(full.action_len()),
            rewards: cap(full.player_len()),
            next_obs: cap(full.obs_len()),
            next_extra: cap(full.extra_len()),
            terminated: Vec::with_capacity(full.rows()),
            truncated: Vec::with_capacity(full.rows()),
            log_probs: policy(full.player_len()),
            means: policy(full.action_len()),
            ..Transitions::default()
        }
    }

    /// Drops every step (the header and the capacity stay).
    pub fn clear(&mut self) {
        self.shape.steps = 0;
        for col in [
            &mut self.obs,
            &mut self.extra,
            &mut self.actions,
            &mut self.rewards,
            &mut self.next_obs,
            &mut self.next_extra,
            &mut self.log_probs,
            &mut self.means,
            &mut self.frozen_next_actions,
        ] {
            col.clear();
        }
        self.frozen.clear();
        self.terminated.clear();
        self.truncated.clear();
    }

    /// Appends one step; `policy` is the step's `(log_probs, means)` for stochastic policies.
    /// The step's columns must have this batch's widths (the collector that produced it has
    /// the same game).
    pub fn push(&mut self, x: &Experience<'_>, policy: Option<(&[f32], &[f32])>) {
        self.append_rows(x, policy);
        self.append_frozen(None, x.terminated.len());
        self.shape.steps += 1;
    }

    /// [`Transitions::push`] with the step's opponent-pool columns. The frozen columns stay
    /// empty while every row pushed is self-play (a step of codes 0 adds nothing to an empty
    /// column); the first frozen row fills the earlier rows with zeros.
    pub fn push_frozen(
        &mut self,
        x: &Experience<'_>,
        policy: Option<(&[f32], &[f32])>,
        frozen: FrozenStep<'_>,
    ) {
        self.append_rows(x, policy);
        self.append_frozen(Some(frozen), x.terminated.len());
        self.shape.steps += 1;
    }

    /// Appends `envs` rows of frozen columns (zeros for `None`) once the column exists or a
    /// row is frozen.
    fn append_frozen(&mut self, f: Option<FrozenStep<'_>>, envs: usize) {
        let any = f.is_some_and(|f| f.frozen.iter().any(|&c| c != FROZEN_NONE));
        if self.frozen.is_empty() && !any {
            return;
        }
        let width = self.shape.players * self.shape.action_dim;
        // Rows before this one (of earlier steps and of earlier parts of this step).
        let before = self.terminated.len() - envs;
        self.frozen.resize(before, FROZEN_NONE);
        self.frozen_next_actions.resize(before * width, 0.0);
        match f {
            Some(f) => {
                self.frozen.extend_from_slice(f.frozen);
                self.frozen_next_actions.extend_from_slice(f.next_actions);
            }
            None => {
                self.frozen.resize(before + envs, FROZEN_NONE);
                self.frozen_next_actions
                    .resize((before + envs) * width, 0.0);
            }
        }
    }

    /// Whether some row was played against a frozen opponent.
    pub fn has_frozen(&self) -> bool {
        !self.frozen.is_empty()
    }

    /// Step `t`'s opponent-pool columns, `None` when every row of the batch is self-play.
    pub fn step_frozen(&self, t: usize) -> Option<FrozenStep<'_>> {
        if !self.has_frozen() {
            return None;
        }
        let s = &self.shape;
        let (n, a) = (s.envs, s.envs * s.players * s.action_dim);
        Some(FrozenStep {
            frozen: &self.frozen[t * n..(t + 1) * n],
            next_actions: &self.frozen_next_actions[t * a..(t + 1) * a],
        })
    }

    /// Appends `x`'s environments' columns without counting a step (a step of several
    /// batches' environments is appended part by part).
    fn append_rows(&mut self, x: &Experience<'_>, policy: Option<(&[f32], &[f32])>) {
        self.obs.extend_from_slice(x.obs);
        self.extra.extend_from_slice(x.extra);
        self.actions.extend_from_slice(x.actions);
        self.rewards.extend_from_slice(x.rewards);
        self.next_obs.extend_from_slice(x.next_obs);
        self.next_extra.extend_from_slice(x.next_extra);
        self.terminated.extend_from_slice(x.terminated);
        self.truncated.extend_from_slice(x.truncated);
        if let Some((log_probs, means)) = policy {
            self.log_probs.extend_from_slice(log_probs);
            self.means.extend_from_slice(means);
        }
    }

    /// Whether the batch carries log-probabilities and means (stochastic policies).
    pub fn is_stochastic(&self) -> bool {
        !self.log_probs.is_empty()
    }

    /// Checks every column's length against the shape (a batch built by [`Transitions::push`]
    /// or decoded from the wire always passes; one assembled by hand may not).
    pub fn check_lengths(&self) -> Result<(), ShapeError> {
        let s = &self.shape;
        let policy = if self.is_stochastic() || !self.means.is_empty() {
            [
                ("log_probs", self.log_probs.len(), s.player_len()),
                ("means", self.means.len(), s.action_len()),
            ]
        } else {
            [("log_probs", 0, 0), ("means", 0, 0)]
        };
        let columns = [
            ("obs", self.obs.len(), s.obs_len()),
            ("extra", self.extra.len(), s.extra_len()),
            ("actions", self.actions.len(), s.action_len()),
            ("rewards", self.rewards.len(), s.player_len()),
            ("next_obs", self.next_obs.len(), s.obs_len()),
            ("next_extra", self.next_extra.len(), s.extra_len()),
            ("terminated", self.terminated.len(), s.rows()),
            ("truncated", self.truncated.len(), s.rows()),
        ];
        let frozen = if self.has_frozen() || !self.frozen_next_actions.is_empty() {
            [
                ("frozen", self.frozen.len(), s.rows()),
                (
                    "frozen_next_actions",
                    self.frozen_next_actions.len(),
                    s.action_len(),
                ),
            ]
        } else {
            [("frozen", 0, 0), ("frozen_next_actions", 0, 0)]
        };
        for (name, got, expected) in columns.into_iter().chain(policy).chain(frozen) {
            if got != expected {
                return Err(ShapeError(format!(
                    "column `{name}` has {got} values, the shape {s:?} needs {expected}"
                )));
            }
        }
        if let Some(c) = self.frozen.iter().find(|&&c| !frozen_code_valid(c)) {
            return Err(ShapeError(format!(
                "column `frozen` holds {c}: codes are 0 (self-play), 1 or 2 (the frozen side + 1)"
            )));
        }
        Ok(())
    }

    /// Step `t` (< `shape.steps`) as an [`Experience`], borrowed.
    pub fn step(&self, t: usize) -> Experience<'_> {
        let s = &self.shape;
        let n = s.envs;
        let rows = |w: usize| (t * n * w)..((t + 1) * n * w);
        let w = s.row_widths();
        Experience {
            obs: &self.obs[rows(w.obs)],
            extra: &self.extra[rows(w.extra)],
            actions: &self.actions[rows(w.actions)],
            rewards: &self.rewards[rows(w.rewards)],
            next_obs: &self.next_obs[rows(w.obs)],
            next_extra: &self.next_extra[rows(w.extra)],
            terminated: &self.terminated[rows(1)],
            truncated: &self.truncated[rows(1)],
        }
    }

    /// Step `t`'s policy columns `(log_probs, means)` (empty for deterministic policies).
    pub fn step_policy(&self, t: usize) -> (&[f32], &[f32]) {
        if !self.is_stochastic() {
            return (&[], &[]);
        }
        let s = &self.shape;
        let (p, a) = (s.envs * s.players, s.envs * s.players * s.action_dim);
        (
            &self.log_probs[t * p..(t + 1) * p],
            &self.means[t * a..(t + 1) * a],
        )
    }

    /// Batches of equal length side by side: one batch whose environments are all of theirs, in
    /// order (the header is the first's); a single batch is lent, not copied. `None` when
    /// `parts` is empty or their steps or widths differ.
    pub fn concat_envs<'a>(parts: &[&'a Transitions]) -> Option<Cow<'a, Transitions>> {
        let first = *parts.first()?;
        let s = first.shape;
        let same = |p: &&Transitions| {
            BatchShape {
                envs: s.envs,
                ..p.shape
            } == s
                && p.is_stochastic() == first.is_stochastic()
        };
        if !parts.iter().all(same) {
            return None;
        }
        if parts.len() == 1 {
            return Some(Cow::Borrowed(first));
        }
        let envs = parts.iter().map(|p| p.shape.envs).sum();
        let mut out =
            Transitions::with_capacity(BatchShape { envs, ..s }, s.steps, first.is_stochastic());
        out.run_id.clone_from(&first.run_id);
        out.worker_id.clone_from(&first.worker_id);
        out.sequence = first.sequence;
        out.session.clone_from(&first.session);
        out.policy_versions = first.policy_versions;
        for t in 0..s.steps {
            for p in parts {
                let (log_probs, means) = p.step_policy(t);
                let policy = p.is_stochastic().then_some((log_probs, means));
                let x = p.step(t);
                out.append_rows(&x, policy);
                out.append_frozen(p.step_frozen(t), x.terminated.len());
            }
            out.shape.steps += 1;
        }
        Some(Cow::Owned(out))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shape(envs: usize) -> BatchShape {
        BatchShape {
            steps: 0,
            envs,
            players: 2,
            obs_dim: 3,
            action_dim: 2,
            extra_dim: 1,
        }
    }

    /// `steps` steps whose every value encodes (step, env, position) so a mix-up shows.
    fn batch(envs: usize, steps: usize, tag: f32, stochastic: bool) -> Transitions {
        let s = shape(envs);
        let mut b = Transitions::with_capacity(s, steps, stochastic);
        for t in 0..steps {
            let col = |w: usize| -> Vec<f32> {
                (0..envs * w)
                    .map(|i| tag + t as f32 * 100.0 + i as f32)
                    .collect()
            };
            let (o, e, a, r) = (col(6), col(2), col(4), col(2));
            let flags: Vec<bool> = (0..envs).map(|i| (i + t) % 3 == 0).collect();
            let cut: Vec<bool> = (0..envs).map(|i| (i + t) % 3 == 1).collect();
            let x = Experience {
                obs: &o,
                extra: &e,
                actions: &a,
                rewards: &r,
                next_obs: &o,
                next_extra: &e,
                terminated: &flags,
                truncated: &cut,
            };
            b.push(&x, stochastic.then_some((&r[..], &a[..])));
        }
        b
    }

    #[test]
    fn steps_read_back_what_was_pushed() {
        let b = batch(3, 4, 0.0, true);
        assert_eq!(b.shape.steps, 4);
        b.check_lengths().unwrap();
        let x = b.step(2);
        assert_eq!(x.obs.len(), 18);
        assert_eq!(x.obs[0], 200.0);
        // Step 2: env i terminated where (i + 2) % 3 == 0, truncated where it is 1.
        assert_eq!(x.terminated, &[false, true, false]);
        assert_eq!(x.truncated, &[false, false, true]);
        let (lp, mu) = b.step_policy(2);
        assert_eq!((lp.len(), mu.len()), (6, 12));
        assert_eq!(lp[0], 200.0);
        let mut c = b.clone();
        c.clear();
        assert_eq!((c.shape.steps, c.obs.len()), (0, 0));
        c.check_lengths().unwrap();
    }

    #[test]
    fn lengths_that_disagree_with_the_shape_are_named() {
        let mut b = batch(2, 2, 0.0, false);
        b.rewards.pop();
        let e = b.check_lengths().unwrap_err().to_string();
        assert!(e.contains("`rewards`"), "{e}");
        let mut b = batch(2, 2, 0.0, true);
        b.means.clear();
        assert!(b.check_lengths().is_err());
    }

    #[test]
    fn concatenation_interleaves_environments_step_by_step() {
        let (a, b) = (batch(2, 3, 0.0, true), batch(1, 3, 0.5, true));
        let c = Transitions::concat_envs(&[&a, &b]).unwrap();
        assert_eq!((c.shape.steps, c.shape.envs), (3, 3));
        c.check_lengths().unwrap();
        for t in 0..3 {
            let (x, y, z) = (a.step(t), b.step(t), c.step(t));
            assert_eq!(z.obs, [x.obs, y.obs].concat());
            assert_eq!(z.terminated, [x.terminated, y.terminated].concat());
            assert_eq!(
                c.step_policy(t).1,
                [a.step_policy(t).1, b.step_policy(t).1].concat()
            );
        }
        assert!(Transitions::concat_envs(&[&a, &batch(1, 2, 0.0, true)]).is_none());
        assert!(Transitions::concat_envs(&[&a, &batch(1, 3, 0.0, false)]).is_none());
        assert!(Transitions::concat_envs(&[]).is_none());
        assert!(matches!(
            Transitions::concat_envs(&[&a]),
            Some(Cow::Borrowed(x)) if *x == a
        ));
    }

    /// `b` with env 1 of step 1 (of at least 2 steps) frozen on side one.
    fn with_frozen(b: &Transitions) -> Transitions {
        let mut out = Transitions::with_capacity(b.shape, b.shape.steps, b.is_stochastic());
        let width = b.shape.envs * b.shape.players * b.shape.action_dim;
        for t in 0..b.shape.steps {
            let mut codes = vec![FROZEN_NONE; b.shape.envs];
            let mut next = vec![0.0; width];
            if t == 1 {
                codes[1] = frozen_code(Some(crate::Side::One));
                next.fill(0.25);
            }
            let (lp, mu) = b.step_policy(t);
            let policy = b.is_stochastic().then_some((lp, mu));
            let f = FrozenStep {
                frozen: &codes,
                next_actions: &next,
            };
            out.push_frozen(&b.step(t), policy, f);
        }
        out
    }

    #[test]
    fn frozen_columns_appear_with_the_first_frozen_row_and_survive_concatenation() {
        let plain = batch(2, 3, 0.0, false);
        // Pushing only self-play rows through push_frozen keeps the columns empty.
        let mut same = Transitions::with_capacity(plain.shape, 3, false);
        for t in 0..3 {
            let zeros = vec![0.0; 8];
            let f = FrozenStep {
                frozen: &[0, 0],
                next_actions: &zeros,
            };
            same.push_frozen(&plain.step(t), None, f);
        }
        assert!(!same.has_frozen());
        assert_eq!(same, plain);
        let f = with_frozen(&plain);
        f.check_lengths().unwrap();
        assert!(f.has_frozen());
        assert_eq!(
            f.frozen,
            vec![0, 0, 0, 2, 0, 0],
            "rows before the first are backfilled"
        );
        assert_eq!(f.step_frozen(1).unwrap().next_actions, &[0.25; 8]);
        assert!(
            f.step_frozen(0)
                .unwrap()
                .next_actions
                .iter()
                .all(|&v| v == 0.0)
        );
        assert_eq!(
            frozen_side(f.step_frozen(1).unwrap().frozen[1]),
            Some(crate::Side::One)
        );
        assert_eq!(frozen_side(0), None);
        // A frozen batch next to a self-play one: the self-play rows get zeros.
        let c = Transitions::concat_envs(&[&plain, &f]).unwrap();
        c.check_lengths().unwrap();
        assert_eq!(c.frozen, vec![0, 0, 0, 0, 0, 0, 0, 2, 0, 0, 0, 0]);
        let c = Transitions::concat_envs(&[&plain, &plain]).unwrap();
        assert!(!c.has_frozen());
        // Bad codes and lengths are named.
        let mut bad = f.clone();
        bad.frozen[0] = 3;
        assert!(
            bad.check_lengths()
                .unwrap_err()
                .to_string()
                .contains("`frozen`")
        );
        let mut bad = f.clone();
        bad.frozen_next_actions.pop();
        assert!(bad.check_lengths().is_err());
        let mut c = f.clone();
        c.clear();
        assert!(!c.has_frozen());
        c.check_lengths().unwrap();
    }

    #[test]
    fn absurd_shapes_are_refused() {
        let ok = BatchShape {
            steps: 4,
            ..shape(2)
        };
        ok.check().unwrap();
        for bad in [
            BatchShape { steps: 0, ..ok },
            BatchShape {
                steps: usize::MAX,
                envs: 2,
                ..ok
            },
            BatchShape {
                obs_dim: 1 << 20,
                ..ok
            },
            BatchShape { players: 65, ..ok },
        ] {
            assert!(bad.check().is_err(), "{bad:?}");
        }
    }
}
