//! A server's replies checked and copied into the env-major buffers: observations scattered
//! per agent, states, rewards, and the finished episodes (flags, final rows, returns within the
//! spec's bounds, lengths within its limit).

use spac_proto::env::read_tensor;
use spac_proto::{ProtoError, v1};

use super::{RemoteEnvs, RemoteEpisode};

impl RemoteEnvs {
    /// Scatters per-agent `[rows, obs_dim]` tensors into env-major rows of `dst` (`rows` given
    /// by `envs`: environment indices; all of them for `None`).
    pub(super) fn scatter_obs(
        &mut self,
        tensors: &[v1::Tensor],
        which: &'static str,
        envs: Option<&[usize]>,
        final_rows: bool,
    ) -> Result<(), ProtoError> {
        let agents = &self.spec.agents;
        if tensors.len() != agents.len() {
            return Err(ProtoError::Tensor {
                what: which.into(),
                why: format!("{} tensors for {} agents", tensors.len(), agents.len()),
            });
        }
        let rows = envs.map_or(self.envs, <[usize]>::len);
        for (k, (a, t)) in agents.iter().zip(tensors).enumerate() {
            let d = a.obs_dim;
            let buf = &mut self.scratch[..rows * d];
            read_tensor(
                t,
                &|| format!("agent `{}`'s {which}", a.name),
                &[rows, d],
                buf,
            )?;
            let dst = if final_rows {
                &mut self.staged.final_obs
            } else {
                &mut self.staged.obs
            };
            for r in 0..rows {
                let env = envs.map_or(r, |e| e[r]);
                let at = env * self.obs_row + self.obs_at[k];
                dst[at..at + d].copy_from_slice(&buf[r * d..(r + 1) * d]);
            }
        }
        Ok(())
    }

    /// Moves the staged observations and states (all rows) into the buffers.
    pub(super) fn commit_obs(&mut self) {
        self.obs.copy_from_slice(&self.staged.obs);
        self.state.copy_from_slice(&self.staged.state);
    }

    /// Decodes every environment's observations (and states) into the staging buffers.
    pub(super) fn read_obs(
        &mut self,
        tensors: &[v1::Tensor],
        state: Option<&v1::Tensor>,
    ) -> Result<(), ProtoError> {
        self.scatter_obs(tensors, "observations", None, false)?;
        if self.has_state {
            let t = state.ok_or_else(|| ProtoError::Tensor {
                what: "state".into(),
                why: "missing (the server has the `state` capability)".into(),
            })?;
            let sd = self.spec.state_dim;
            read_tensor(
                t,
                &|| "state".into(),
                &[self.envs, sd],
                &mut self.staged.state,
            )?;
        }
        Ok(())
    }

    /// Checks and copies a step result into the buffers.
    pub(super) fn absorb(&mut self, r: &v1::StepResult) -> Result<(), ProtoError> {
        let n = self.envs;
        let agents = self.spec.agents.len();
        let field = |field: &'static str, why: String| ProtoError::Field { field, why };
        if r.terminated.len() != n || r.truncated.len() != n {
            return Err(field(
                "terminated/truncated",
                format!(
                    "{}/{} flags for {n} environments",
                    r.terminated.len(),
                    r.truncated.len()
                ),
            ));
        }
        let ended: Vec<usize> = (0..n)
            .filter(|&i| r.terminated[i] || r.truncated[i])
            .collect();
        if let Some(i) = (0..n).find(|&i| r.terminated[i] && r.truncated[i]) {
            return Err(field(
                "terminated",
                format!("environment {i} both terminated and truncated"),
            ));
        }
        let finished: Vec<usize> = r.finished.iter().map(|&i| i as usize).collect();
        if finished != ended {
            return Err(field(
                "finished",
                format!("{finished:?}, but the flags end episodes in {ended:?}"),
            ));
        }
        let nf = finished.len();
        if r.episode_lengths.len() != nf {
            return Err(field(
                "episode_lengths",
                format!("{} for {nf} episodes", r.episode_lengths.len()),
            ));
        }
        self.read_obs(&r.observations, r.state.as_ref())?;
        let rewards = r
            .rewards
            .as_ref()
            .ok_or_else(|| field("rewards", "missing".into()))?;
        read_tensor(
            rewards,
            &|| "rewards".into(),
            &[n, agents],
            &mut self.staged.rewards,
        )?;
        self.scatter_obs(
            &r.final_observations,
            "final observations",
            Some(&finished),
            true,
        )?;
        if self.has_state && nf > 0 {
            let sd = self.spec.state_dim;
            let t = r
                .final_state
                .as_ref()
                .ok_or_else(|| field("final_state", "missing".into()))?;
            let mut rows = vec![0.0; nf * sd];
            read_tensor(t, &|| "final state".into(), &[nf, sd], &mut rows)?;
            for (r, &env) in finished.iter().enumerate() {
                self.staged.final_state[env * sd..(env + 1) * sd]
                    .copy_from_slice(&rows[r * sd..(r + 1) * sd]);
            }
        }
        let mut returns = vec![0.0; nf * agents];
        if nf > 0 {
            let t = r
                .episode_returns
                .as_ref()
                .ok_or_else(|| field("episode_returns", "missing".into()))?;
            read_tensor(t, &|| "episode returns".into(), &[nf, agents], &mut returns)?;
        }
        let [lo, hi] = self.spec.return_bounds;
        let mut episodes = Vec::with_capacity(nf);
        for (j, &env) in finished.iter().enumerate() {
            let rets = &returns[j * agents..(j + 1) * agents];
            if let Some(k) = rets.iter().position(|v| *v < lo || *v > hi) {
                return Err(ProtoError::Tensor {
                    what: format!("agent `{}`'s episode return", self.spec.agents[k].name),
                    why: format!(
                        "{} outside the spec's bounds [{lo}, {hi}] (environment {env})",
                        rets[k]
                    ),
                });
            }
            let length = r.episode_lengths[j];
            if length == 0 || length > self.spec.max_steps {
                return Err(field(
                    "episode_lengths",
                    format!(
                        "environment {env}: {length} steps (limit {})",
                        self.spec.max_steps
                    ),
                ));
            }
            episodes.push(RemoteEpisode {
                env,
                returns: rets.to_vec(),
                length,
                terminated: r.terminated[env],
            });
        }
        // Every check passed: the reply becomes the buffers' step (final rows of the environments
        // that ended only; the other rows keep what they held).
        self.commit_obs();
        self.rewards.copy_from_slice(&self.staged.rewards);
        let (od, sd) = (
            self.obs_row,
            if self.has_state {
                self.spec.state_dim
            } else {
                0
            },
        );
        for &env in &finished {
            self.final_obs[env * od..(env + 1) * od]
                .copy_from_slice(&self.staged.final_obs[env * od..(env + 1) * od]);
            self.final_state[env * sd..(env + 1) * sd]
                .copy_from_slice(&self.staged.final_state[env * sd..(env + 1) * sd]);
        }
        self.finished = episodes;
        self.terminated.copy_from_slice(&r.terminated);
        self.truncated.copy_from_slice(&r.truncated);
        Ok(())
    }
}
