//! The gradients of one (SPAC-)DDPG update, computed by hand on CPU buffers: batch assembly,
//! the critic's TD step and the actor's step through the critic.
//!
//! The update splits into two independent jobs that share only the read-only batch and the
//! networks: the critic job (target actions of both sides, target critic, TD targets, critic
//! forward and backward) and the actor job (actor forward, critic forward at μ(o), back-propagation
//! to the action and through the actor). From [`PARALLEL_ROWS`] rows on, the actor job is offered
//! to a persistent helper thread ([`super::helper::Helper`]; the calling thread takes it back if
//! the helper has not started it). Each job performs exactly the same arithmetic in the same order
//! on either thread, so the results are bit-identical with and without the split.
//!
//! Entries played against a frozen opponent: the learning side's next-state critic input takes
//! the frozen players' recorded next actions in their action columns ([`target_actions`]).

use std::sync::Arc;

use candle_core::CpuStorage;
use spac_env::GameSpec;

use super::{Batch, Ddpg, DdpgSide, Grads, UpdateStats, td_targets};
use crate::critic::{CriticInput, Source, others};
use crate::nets::{Mlp, axpy, dot, storage, take_values, tanh, values};
use crate::replay::ReplayBuffer;
use crate::{ModelError, Result};

/// Batches of at least this many rows (transitions x players of the side) offer the actor job to
/// a second thread. Below it the hand-over (waking the helper) costs about what it saves.
pub const PARALLEL_ROWS: usize = 128;

/// What both jobs need to know about the update.
#[derive(Clone, Copy)]
struct Shapes<'a> {
    spec: &'a GameSpec,
    input: CriticInput,
    side: usize,
    rows: usize,
}

impl Shapes<'_> {
    /// `(observation columns, action columns, critic input columns)` of the critic input.
    fn dims(&self) -> (usize, usize, usize) {
        (
            self.input.observation_dim(self.spec),
            self.spec.action_dim,
            self.input.q_input_dim(self.spec),
        )
    }
}

/// The critic job's results: gradients, mean squared TD error, mean Q of the replayed actions.
type CriticOut = (Grads, f32, f32);

impl Ddpg {
    /// Fills `self.batch` for `side` from `self.idx` (the next-state action columns are left
    /// for [`target_actions`]).
    fn gather(&mut self, side: usize, replay: &ReplayBuffer) {
        // The other side's update of this minibatch computed the target actions already.
        let need_next_obs = self.next_actions.is_none();
        let (spec, input, b) = (&self.spec, self.cfg.critic_input, &mut self.batch);
        let (xd, od) = (input.observation_dim(spec), spec.obs_dim);
        let qd = input.q_input_dim(spec);
        let rows = self.idx.len() * spec.players_per_side;
        // Every value of both is overwritten below (and in `target_actions`): no zeroing.
        for v in [&mut b.xin, &mut b.xin_next] {
            if v.len() != rows * qd {
                v.clear();
                v.resize(rows * qd, 0.0);
            }
        }
        if need_next_obs {
            // The first side's pass over the minibatch brings its rows into the cache.
            std::hint::black_box(replay.touch(&self.idx));
        }
        b.own_obs.clear();
        b.rewards.clear();
        b.not_done.clear();
        for v in b.next_obs.iter_mut() {
            v.clear();
        }
        // The frozen players' next actions matter only where the critic sees other players'
        // actions.
        let frozen = replay.has_frozen() && input.others_action_dim(spec) > 0;
        b.frozen.clear();
        b.frozen_next.clear();
        let mut r = 0;
        let gamma_pow = &self.gamma_pow;
        for &i in &self.idx {
            let t = replay.get(i);
            let h = (replay.horizon(i) as usize).min(gamma_pow.len());
            if frozen {
                let f = replay.frozen(i);
                b.frozen.push(spac_core::frozen_code(f.map(|f| f.side)));
                match f {
                    Some(f) => b.frozen_next.extend_from_slice(f.next_actions),
                    None => b
                        .frozen_next
                        .resize(b.frozen_next.len() + spec.joint_action_dim(), 0.0),
                }
            }
            if need_next_obs {
                for q in 0..2 {
                    let ps = spec.players_of(q);
                    b.next_obs[q].extend_from_slice(&t.next_obs[ps.start * od..ps.end * od]);
                }
            }
            for (runs, p) in self.row_runs[side].iter().zip(spec.players_of(side)) {
                let row = &mut b.xin[r * qd..(r + 1) * qd];
                let next = &mut b.xin_next[r * qd..r * qd + xd];
                for run in runs {
                    let (src, next_src) = match run.source {
                        Source::Obs => (t.obs, Some(t.next_obs)),
                        Source::Extra => (t.extra, Some(t.next_extra)),
                        Source::Actions => (t.actions, None),
                    };
                    let (from, to) = (run.src..run.src + run.len, run.dst..run.dst + run.len);
                    row[to.clone()].copy_from_slice(&src[from.clone()]);
                    // The next state's observation part; its action columns are the target
                    // actors' ([`target_actions`]).
                    if let Some(next_src) = next_src {
                        next[to].copy_from_slice(&next_src[from]);
                    }
                }
                b.own_obs.extend_from_slice(&t.obs[p * od..(p + 1) * od]);
                b.rewards.push(t.rewards[p]);
                // y = r + γ · not_done · Q': an h-step transition bootstraps with γ^h.
                b.not_done
                    .push(if t.terminated { 0.0 } else { gamma_pow[h - 1] });
                r += 1;
            }
        }
    }

    /// Computes the critic's and the actor's loss gradients (in [`crate::nets::Mlp::vars`]
    /// order) of one update of `side` on the sampled minibatch `idx`, without applying them.
    pub(super) fn gradients(
        &mut self,
        side: usize,
        replay: &ReplayBuffer,
    ) -> Result<(Grads, Grads, UpdateStats)> {
        self.gather(side, replay);
        let sh = Shapes {
            spec: &self.spec,
            input: self.cfg.critic_input,
            side,
            rows: self.batch.rewards.len(),
        };
        let (gamma, transitions) = (self.cfg.gamma as f32, self.idx.len());
        let split = self.cfg.update_threads > 1 && sh.rows >= PARALLEL_ROWS;
        let (sides, helper, cached) = (&self.sides, &mut self.helper, &mut self.next_actions);
        let b = &mut self.batch;
        let xin = Arc::new(storage(std::mem::take(&mut b.xin)));
        let obs = Arc::new(storage(std::mem::take(&mut b.own_obs)));
        let out = {
            let Batch {
                xin_next,
                rewards,
                not_done,
                next_obs,
                y,
                frozen,
                frozen_next,
                ..
            } = b;
            let frozen = (&frozen[..], &frozen_next[..]);
            let (dims, rows) = (sh.dims(), sh.rows);
            let mut critic = |z1c: Option<Vec<f32>>| -> Result<CriticOut> {
                target_actions(sh, sides, transitions, next_obs, xin_next, cached, frozen)?;
                let xn = storage(std::mem::take(xin_next));
                let q_next = sides[side].target_critic.view().forward(&xn, rows);
                *xin_next = take_values(xn);
                td_targets(rewards, not_done, &q_next?.out, gamma, y);
                critic_job(rows, &sides[side].critic, &xin, z1c, y)
            };
            if split {
                let s = &sides[side];
                let (actor, critic_net) = (s.actor.clone(), s.critic.clone());
                let (x, o) = (Arc::clone(&xin), Arc::clone(&obs));
                let (c, a) = helper.run_both(
                    move || {
                        let z1c = critic_net.view().linear(0, &x, rows)?;
                        actor_job(dims, rows, &actor, &critic_net, &x, &o, &z1c)
                    },
                    || critic(None),
                );
                c.and_then(|c| Ok((c, a?)))
            } else {
                let s = &sides[side];
                let z1c = s.critic.view().linear(0, &xin, rows)?;
                let a = actor_job(dims, rows, &s.actor, &s.critic, &xin, &obs, &z1c)?;
                critic(Some(z1c)).map(|c| (c, a))
            }
        };
        // The helper has dropped its handles once its job is done.
        let unshare =
            |s: Arc<CpuStorage>| take_values(Arc::try_unwrap(s).unwrap_or_else(|s| (*s).clone()));
        b.xin = unshare(xin);
        b.own_obs = unshare(obs);
        let ((critic_grads, critic_loss, q_mean), (actor_grads, actor_loss)) = out?;
        Ok((
            critic_grads,
            actor_grads,
            UpdateStats {
                critic_loss,
                actor_loss,
                q_mean,
                skipped: false,
                no_data: false,
            },
        ))
    }
}

/// Writes the target actions of every player (own, then the others laid out like the critic
/// input) into the action columns of `xin_next`. No gradient. Both sides' target actions are
/// computed once per minibatch and kept in `cached` for the other side's update.
///
/// `frozen` is `(codes, next actions)` per transition (empty when no sampled transition can be
/// frozen): where the other side was played by a frozen opponent, its players' columns take the
/// frozen policy's recorded next actions instead of its target actor's.
#[allow(clippy::too_many_arguments)]
fn target_actions(
    sh: Shapes<'_>,
    sides: &[DdpgSide; 2],
    transitions: usize,
    next_obs: &mut [Vec<f32>; 2],
    xin_next: &mut [f32],
    cached: &mut Option<[Vec<f32>; 2]>,
    (codes, frozen_next): (&[u8], &[f32]),
) -> Result<()> {
    let spec = sh.spec;
    let (ad, k, od) = (spec.action_dim, spec.players_per_side, spec.obs_dim);
    let (xd, _, qd) = sh.dims();
    let oad = sh.input.others_action_dim(spec);
    if cached.is_none() {
        let mut next: [Vec<f32>; 2] = [Vec::new(), Vec::new()];
        for (q, out) in next.iter_mut().enumerate() {
            let obs = storage(std::mem::take(&mut next_obs[q]));
            let n = values(&obs).len() / od;
            let a = sides[q].target_actor.view().forward(&obs, n);
            next_obs[q] = take_values(obs);
            let mut a = a?.out;
            a.iter_mut().for_each(|v| *v = tanh(*v));
            *out = a;
        }
        *cached = Some(next);
    }
    let Some(next) = cached.as_ref() else {
        return Err(ModelError::Internal("target actions missing".into()));
    };
    // Row of (transition t, player p) in next[side(p)] is t * k + (p - first player of that side).
    let at = |t: usize, p: usize| {
        let q = spec.side_of(p);
        let row = t * k + (p - q * k);
        &next[q][row * ad..(row + 1) * ad]
    };
    // The other side's players in transition t act with a frozen policy.
    let other = 1 - sh.side;
    let ja = spec.players * ad;
    let frozen_at = |t: usize| {
        codes
            .get(t)
            .is_some_and(|&c| spac_core::frozen_side(c).is_some_and(|s| s.index() == other))
    };
    let mut r = 0;
    for t in 0..transitions {
        let frozen = frozen_at(t);
        for p in spec.players_of(sh.side) {
            let row = &mut xin_next[r * qd..(r + 1) * qd];
            row[xd..xd + ad].copy_from_slice(at(t, p));
            if oad > 0 {
                for (slot, q) in others(spec, p).enumerate() {
                    let o = xd + ad + slot * ad;
                    let a = if frozen && spec.side_of(q) == other {
                        &frozen_next[t * ja + q * ad..t * ja + (q + 1) * ad]
                    } else {
                        at(t, q)
                    };
                    row[o..o + ad].copy_from_slice(a);
                }
            }
            r += 1;
        }
    }
    Ok(())
}

/// The critic's TD step: minimise mean (Q(x, a) - y)^2 over `rows` rows. `z1c` is the
/// critic's first pre-activation on `xin` if already computed.
fn critic_job(
    rows: usize,
    critic: &Mlp,
    xin: &CpuStorage,
    z1c: Option<Vec<f32>>,
    y: &[f32],
) -> Result<CriticOut> {
    let inv = 1.0 / rows as f32;
    let cv = critic.view();
    let z1c = match z1c {
        Some(z) => z,
        None => cv.linear(0, xin, rows)?,
    };
    let ct = cv.finish(rows, z1c)?;
    let (mut loss, mut qsum) = (0.0f64, 0.0f64);
    let dq: Vec<f32> = ct
        .out
        .iter()
        .zip(y)
        .map(|(q, y)| {
            let e = q - y;
            loss += f64::from(e * e);
            qsum += f64::from(*q);
            2.0 * e * inv
        })
        .collect();
    let (grads, _) = cv.backward(Some(xin), &ct, dq, rows)?;
    Ok((
        grads,
        (loss / rows as f64) as f32,
        (qsum / rows as f64) as f32,
    ))
}

/// The actor's step: maximise Q(x, μ(o), a_others) (Eq. 4 / 6), other players' actions from
/// replay; the gradient flows through the critic (weights from before this update's critic
/// step) to the action only. `z1c` is the critic's first pre-activation on `xin`. Returns the
/// actor's gradients and loss `-mean Q(x, μ(o))`.
fn actor_job(
    dims: (usize, usize, usize),
    rows: usize,
    actor: &Mlp,
    critic: &Mlp,
    xin: &CpuStorage,
    obs: &CpuStorage,
    z1c: &[f32],
) -> Result<(Grads, f32)> {
    #[cfg(target_arch = "x86_64")]
    if crate::nets::avx2() {
        // SAFETY: the CPU has AVX2 and FMA (checked by `avx2`). A measured hot path (STYLE: no
        // unsafe code otherwise).
        #[allow(unsafe_code)]
        return unsafe { actor_job_avx2(dims, rows, actor, critic, xin, obs, z1c) };
    }
    actor_job_body(dims, rows, actor, critic, xin, obs, z1c)
}

/// [`actor_job`] compiled for AVX2/FMA (its own loops, `axpy` and `dot`; no fused multiply-adds,
/// so the results are those of the portable build).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn actor_job_avx2(
    dims: (usize, usize, usize),
    rows: usize,
    actor: &Mlp,
    critic: &Mlp,
    xin: &CpuStorage,
    obs: &CpuStorage,
    z1c: &[f32],
) -> Result<(Grads, f32)> {
    actor_job_body(dims, rows, actor, critic, xin, obs, z1c)
}

#[inline(always)]
fn actor_job_body(
    (xd, ad, qd): (usize, usize, usize),
    rows: usize,
    actor: &Mlp,
    critic: &Mlp,
    xin: &CpuStorage,
    obs: &CpuStorage,
    z1c: &[f32],
) -> Result<(Grads, f32)> {
    let inv = 1.0 / rows as f32;
    let cv = critic.view();
    let av = actor.view();
    let hid = cv.sizes[1];
    // The critic's first pre-activation at μ(o) differs from the one at the replayed actions
    // only in the own-action rows of W1: z1(μ) = z1(a) + (μ - a) W1[own action rows].
    let at = av.forward(obs, rows)?;
    let mu: Vec<f32> = at.out.iter().map(|&v| tanh(v)).collect();
    let w1 = cv.weights(0)?;
    let w_own = &w1[xd * hid..(xd + ad) * hid];
    let mut z1a = z1c.to_vec();
    let xv = values(xin);
    for (r, z) in z1a.chunks_exact_mut(hid).enumerate() {
        for (c, w) in w_own.chunks_exact(hid).enumerate() {
            axpy(mu[r * ad + c] - xv[r * qd + xd + c], w, z);
        }
    }
    let qt = cv.finish(rows, z1a)?;
    let loss = -(qt.out.iter().map(|&q| f64::from(q)).sum::<f64>() / rows as f64) as f32;
    let (_, dz1) = cv.backward(None, &qt, vec![-inv; rows], rows)?;
    let mut dout = vec![0.0f32; rows * ad];
    for r in 0..rows {
        let dz = &dz1[r * hid..(r + 1) * hid];
        for c in 0..ad {
            let dmu = dot(dz, &w_own[c * hid..(c + 1) * hid]);
            let m = mu[r * ad + c];
            dout[r * ad + c] = dmu * (1.0 - m * m);
        }
    }
    let (grads, _) = av.backward(Some(obs), &at, dout, rows)?;
    Ok((grads, loss))
}
