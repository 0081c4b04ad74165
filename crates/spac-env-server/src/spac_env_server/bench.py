"""The bare-loop peer of ``spac bench env``: the same environments stepped in a plain Python
loop (fixed random actions, automatic reset, no protocol, no copies), so the bridge's overhead
is measured against what the environments cost by themselves, in the same run."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from .spec import EnvInfo, Factory


def bare_loop(factory: Factory, info: EnvInfo, envs: int, seconds: float, seed: int = 0) -> float:
    """Environment steps per second of ``envs`` environments stepped one after the other."""
    rng = np.random.default_rng(seed)
    pool: list[Any] = [factory() for _ in range(envs)]
    for i, e in enumerate(pool):
        e.reset(seed=seed + i)
    actions = {
        a.name: a.to_env_action(rng.uniform(-1, 1, a.action_dim).astype(np.float32))
        for a in info.agents
    }
    steps = [0] * envs
    done = 0
    # A short warm-up, then whole sweeps over the environments until the time is up.
    deadline = time.perf_counter() + 0.2
    while time.perf_counter() < deadline:
        for e in pool:
            e.step({n: actions[n] for n in e.agents})
            if not e.agents:
                e.reset()
    t0 = time.perf_counter()
    while True:
        for i, e in enumerate(pool):
            e.step({n: actions[n] for n in e.agents})
            steps[i] += 1
            if not e.agents or steps[i] >= info.max_steps:
                e.reset()
                steps[i] = 0
        done += envs
        elapsed = time.perf_counter() - t0
        if elapsed >= seconds:
            return done / elapsed
