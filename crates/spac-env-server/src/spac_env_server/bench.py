"""The bare-loop peer of ``spac bench env``: the same environments stepped in a plain Python
loop (fixed random actions, automatic reset, no protocol, no copies), so the bridge's overhead
is measured against what the environments cost by themselves, in the same run.

A shared machine's speed drifts by tens of percent within seconds, so ``spac bench env``
alternates short rounds of the bridged and the bare loop; :class:`BareLoop` keeps its
environments between rounds (``bench --stdin`` reads one round length per line) so a round
costs no process start and no imports."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from .spec import EnvInfo, Factory


class BareLoop:
    """``envs`` environments made by ``factory``, stepped one after the other."""

    def __init__(self, factory: Factory, info: EnvInfo, envs: int, seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        self.info = info
        self.pool: list[Any] = [factory() for _ in range(envs)]
        for i, e in enumerate(self.pool):
            e.reset(seed=seed + i)
        self.actions = {
            a.name: a.to_env_action(rng.uniform(-1, 1, a.action_dim).astype(np.float32))
            for a in info.agents
        }
        self.steps = [0] * envs
        self.sweep()  # warm

    def sweep(self) -> None:
        """Steps every environment once, resetting those whose episode ended."""
        actions = self.actions
        for i, e in enumerate(self.pool):
            e.step({n: actions[n] for n in e.agents})
            self.steps[i] += 1
            if not e.agents or self.steps[i] >= self.info.max_steps:
                e.reset()
                self.steps[i] = 0

    def run(self, seconds: float) -> float:
        """Environment steps per second over whole sweeps lasting at least ``seconds``."""
        done = 0
        t0 = time.perf_counter()
        while True:
            self.sweep()
            done += len(self.pool)
            elapsed = time.perf_counter() - t0
            if elapsed >= seconds:
                return done / elapsed


def bare_loop(factory: Factory, info: EnvInfo, envs: int, seconds: float, seed: int = 0) -> float:
    """Environment steps per second of ``envs`` environments stepped one after the other."""
    loop = BareLoop(factory, info, envs, seed)
    loop.run(0.2)
    return loop.run(seconds)
