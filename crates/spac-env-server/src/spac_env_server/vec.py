"""N environments of one kind stepped together with automatic reset, into preallocated arrays."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import numpy.typing as npt

from .spec import EnvInfo, Factory
from .wire import F32

SEED_MODULUS = 2**63


class EnvFault(RuntimeError):
    """The environment raised, or produced an observation, state or reward spac cannot use."""


@dataclass
class Finished:
    """Episodes that ended at the last step."""

    envs: list[int]
    final_obs: list[F32]
    final_state: F32 | None
    returns: F32
    lengths: list[int]


class VecEnvs:
    """``n`` environments made by ``factory``; environment ``i``'s episode ``k`` is reset with
    seed ``(seeds[i] + k) mod 2**63``."""

    def __init__(self, factory: Factory, info: EnvInfo, seeds: Sequence[int]) -> None:
        self.info = info
        self.n = len(seeds)
        self.seeds = [int(s) % SEED_MODULUS for s in seeds]
        self.envs = [factory() for _ in range(self.n)]
        agents = info.agents
        self.obs = [np.zeros((self.n, a.obs_dim), dtype=np.float32) for a in agents]
        self.state: F32 | None = (
            np.zeros((self.n, info.state_dim), dtype=np.float32) if info.state_dim else None
        )
        self.rewards = np.zeros((self.n, len(agents)), dtype=np.float32)
        self.terminated = np.zeros(self.n, dtype=bool)
        self.truncated = np.zeros(self.n, dtype=bool)
        self.returns = np.zeros((self.n, len(agents)), dtype=np.float64)
        self.episodes = [0] * self.n
        self.steps = [0] * self.n
        for i in range(self.n):
            self._reset(i)
        self._check_finite()

    def _reset(self, i: int) -> None:
        seed = (self.seeds[i] + self.episodes[i]) % SEED_MODULUS
        try:
            obs, _ = self.envs[i].reset(seed=seed)
        except Exception as e:  # the environment's own error, reported with where it happened
            raise EnvFault(f"environment {i}: reset(seed={seed}) raised {e!r}") from e
        self.steps[i] = 0
        self.returns[i] = 0.0
        self._write_obs(i, obs)

    def _write_obs(self, i: int, obs: dict[str, Any]) -> None:
        """Copies environment ``i``'s observations (and state) into row ``i``; shapes are
        checked here, finiteness once per step over every row (:meth:`_check_finite`)."""
        for a, buf in zip(self.info.agents, self.obs):
            o = obs.get(a.name)
            if o is None:
                buf[i] = 0.0
                continue
            try:
                buf[i] = o if getattr(o, "ndim", 0) == 1 else np.asarray(o).reshape(-1)
            except (ValueError, TypeError):
                size = np.asarray(o).size
                raise EnvFault(
                    f"environment {i}, agent `{a.name}`: observation of {size} values, the "
                    f"spec says {a.obs_dim}"
                ) from None
        if self.state is not None:
            try:
                s = np.asarray(self.envs[i].state(), dtype=np.float32).reshape(-1)
            except Exception as e:
                raise EnvFault(f"environment {i}: state() raised {e!r}") from e
            if s.size != self.info.state_dim:
                raise EnvFault(
                    f"environment {i}: state of {s.size} values, the spec says "
                    f"{self.info.state_dim}"
                )
            self.state[i] = s

    def _check_finite(self, env: int | None = None) -> None:
        """Refuses a NaN or infinite observation, state or reward, naming where it is: in every
        row, or only in environment ``env``'s (its last step before a reset)."""
        rows = slice(None) if env is None else slice(env, env + 1)
        first = 0 if env is None else env
        for a, buf in zip(self.info.agents, self.obs):
            if not np.isfinite(buf[rows]).all():
                i, j = (int(x) for x in np.argwhere(~np.isfinite(buf[rows]))[0])
                raise EnvFault(
                    f"environment {first + i}, agent `{a.name}`: non-finite observation value "
                    f"{buf[first + i, j]} at index {j}"
                )
        if self.state is not None and not np.isfinite(self.state[rows]).all():
            i = int(np.argwhere(~np.isfinite(self.state[rows]))[0][0])
            raise EnvFault(f"environment {first + i}: non-finite state")
        if not np.isfinite(self.rewards[rows]).all():
            i, k = (int(x) for x in np.argwhere(~np.isfinite(self.rewards[rows]))[0])
            raise EnvFault(
                f"environment {first + i}, agent `{self.info.agents[k].name}`: non-finite "
                f"reward {self.rewards[first + i, k]}"
            )

    def reseed(self, seeds: Sequence[int]) -> None:
        """Starts every environment again as :meth:`__init__` with ``seeds`` would, keeping the
        environments (episode ``k`` of environment ``i`` from ``seeds[i] + k`` again)."""
        if len(seeds) != self.n:
            raise ValueError(f"{len(seeds)} seeds for {self.n} environments")
        self.seeds = [int(s) % SEED_MODULUS for s in seeds]
        self.episodes = [0] * self.n
        self.terminated[:] = False
        self.truncated[:] = False
        for i in range(self.n):
            self._reset(i)
        self._check_finite()

    def snapshot(self) -> tuple[list[F32], F32 | None]:
        """Copies of the current observations and states (to send or to keep)."""
        return [o.copy() for o in self.obs], None if self.state is None else self.state.copy()

    def step(self, actions: Sequence[F32]) -> Finished:
        """Steps every environment with wire actions (per agent ``[n, action_dim]`` in
        [-1, 1], already validated); resets the ones whose episode ends."""
        agents = self.info.agents
        env_actions = [a.to_env_action(x) for a, x in zip(agents, actions)]
        done_envs: list[int] = []
        final_obs: list[list[F32]] = [[] for _ in agents]
        final_state: list[F32] = []
        returns: list[npt.NDArray[np.float64]] = []
        lengths: list[int] = []
        names = [a.name for a in agents]
        keyed = list(zip(names, range(len(agents))))
        rewards, max_steps = self.rewards, self.info.max_steps
        for i, env in enumerate(self.envs):
            live = tuple(env.agents)
            act = {n: env_actions[k][i] for n, k in keyed if n in live}
            try:
                obs, rew, term, trunc, _ = env.step(act)
            except Exception as e:
                raise EnvFault(f"environment {i}: step raised {e!r}") from e
            rewards[i] = [rew.get(n, 0.0) for n in names]
            self.steps[i] += 1
            self._write_obs(i, obs)
            capped = self.steps[i] >= max_steps
            over = capped or not env.agents
            if not over:
                self.terminated[i] = self.truncated[i] = False
                continue
            truncated = capped or any(bool(trunc.get(n, False)) for n in live)
            terminated = not truncated and any(bool(term.get(n, False)) for n in live)
            self.terminated[i] = terminated
            self.truncated[i] = not terminated
            self._check_finite(i)
            done_envs.append(i)
            for k in range(len(agents)):
                final_obs[k].append(self.obs[k][i].copy())
            if self.state is not None:
                final_state.append(self.state[i].copy())
            returns.append(self.returns[i] + rewards[i])
            lengths.append(self.steps[i])
            self.episodes[i] += 1
            self._reset(i)
        # Returns accumulate for the episodes going on; the ones just reset start from 0.
        self.returns += rewards
        self.returns[done_envs] = 0.0
        self._check_finite()
        dims = [a.obs_dim for a in agents]
        return Finished(
            envs=done_envs,
            final_obs=[
                np.asarray(f, dtype=np.float32).reshape(len(done_envs), d)
                for f, d in zip(final_obs, dims)
            ],
            final_state=(
                None
                if self.state is None
                else np.asarray(final_state, dtype=np.float32).reshape(
                    len(done_envs), self.info.state_dim
                )
            ),
            returns=np.asarray(returns, dtype=np.float32).reshape(len(done_envs), len(agents)),
            lengths=lengths,
        )

    def close(self) -> None:
        for env in self.envs:
            close = getattr(env, "close", None)
            if close is not None:
                close()
