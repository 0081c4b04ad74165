"""A tiny PettingZoo environment written for the tests: runners on a line.

Every agent moves by its action (bounds [-2, 2], so the wire's [-1, 1] is mapped); side ``a``
wants to be right of side ``b``. Observations: the agent's position, then everyone's. Options
make it misbehave the way outside environments do (``nan_at``: a NaN observation at that step;
``discrete``: a Discrete action space).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv


class Runners(ParallelEnv):  # type: ignore[misc]
    metadata = {"name": "runners_v0"}

    def __init__(self, a: int = 1, b: int = 1, max_cycles: int = 10, nan_at: int = -1, discrete: bool = False, terminate_at: float = 0.0) -> None:
        self.possible_agents = [f"a_{i}" for i in range(a)] + [f"b_{i}" for i in range(b)]
        self.agents: list[str] = []
        self.max_cycles = max_cycles
        self.nan_at = nan_at
        self.discrete = discrete
        self.terminate_at = terminate_at
        n = len(self.possible_agents)
        self._obs = {
            ag: spaces.Box(-np.inf, np.inf, (1 + n + (1 if ag.startswith("b") else 0),), np.float32)
            for ag in self.possible_agents
        }
        self._act = spaces.Box(-2.0, 2.0, (2,), np.float32)
        self.pos = np.zeros(n, dtype=np.float32)
        self.t = 0
        self.rng = np.random.default_rng(0)

    def observation_space(self, agent: str) -> Any:
        return self._obs[agent]

    def action_space(self, agent: str) -> Any:
        return spaces.Discrete(3) if self.discrete else self._act

    def _observe(self) -> dict[str, Any]:
        out = {}
        for i, ag in enumerate(self.agents):
            o = [self.pos[i], *self.pos.tolist()] + ([float(self.t)] if ag.startswith("b") else [])
            if self.t == self.nan_at:
                o[0] = float("nan")
            out[ag] = np.asarray(o, dtype=np.float32)
        return out

    def state(self) -> Any:
        return np.concatenate([self.pos, [self.t]]).astype(np.float32)

    def reset(self, seed: int | None = None, options: Any = None) -> tuple[dict[str, Any], dict[str, Any]]:
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.agents = list(self.possible_agents)
        self.pos = self.rng.uniform(-1, 1, len(self.possible_agents)).astype(np.float32)
        self.t = 0
        return self._observe(), {ag: {} for ag in self.agents}

    def step(self, actions: dict[str, Any]) -> tuple[Any, Any, Any, Any, Any]:
        for i, ag in enumerate(self.possible_agents):
            a = np.asarray(actions[ag], dtype=np.float32)
            assert a.shape == (2,) and (np.abs(a) <= 2.0).all(), a
            self.pos[i] += 0.1 * float(a[0])
        self.t += 1
        na = sum(ag.startswith("a") for ag in self.possible_agents)
        lead = float(self.pos[:na].mean() - self.pos[na:].mean())
        rew = {ag: (lead if ag.startswith("a") else -lead) for ag in self.agents}
        done = self.terminate_at > 0 and abs(lead) > self.terminate_at
        term = {ag: done for ag in self.agents}
        trunc = {ag: self.t >= self.max_cycles for ag in self.agents}
        obs = self._observe()
        if done or self.t >= self.max_cycles:
            self.agents = []
        return obs, rew, term, trunc, {ag: {} for ag in obs}


def parallel_env(**kwargs: Any) -> Runners:
    return Runners(**kwargs)
