"""What spac needs to know of a PettingZoo ``ParallelEnv``: who plays for which side, and every
agent's observation and action shapes and bounds.

spac trains two sides. ``--sides adversary_0:agent_0`` puts ``adversary_0`` on side 0 and
``agent_0`` on side 1; ``--sides adversary_0:agent_0,agent_1`` puts two teammates on side 1
(teammates share their side's policy). Observations of any ``Box`` shape are flattened; actions
must be continuous (``Box`` with finite bounds) and travel in [-1, 1], mapped linearly onto the
environment's bounds.
"""

from __future__ import annotations

import importlib
import json
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from .wire import F32, pb

Factory = Callable[[], Any]
"""Makes one environment (a PettingZoo ``ParallelEnv``)."""


class SpecError(ValueError):
    """An environment spac cannot serve as it is, or command-line arguments that do not fit it."""


@dataclass(frozen=True)
class AgentInfo:
    """One agent as spac sees it."""

    name: str
    side: int
    seat: int
    obs_dim: int
    obs_low: F32
    obs_high: F32
    action_low: F32
    action_high: F32

    @property
    def action_dim(self) -> int:
        return int(self.action_low.shape[0])

    def to_env_action(self, wire: F32) -> F32:
        """Maps actions in [-1, 1] (any leading shape) onto the environment's bounds."""
        scaled: F32 = self.action_low + (wire + 1.0) * 0.5 * (self.action_high - self.action_low)
        return np.clip(scaled, self.action_low, self.action_high).astype(np.float32)

    def to_wire_action(self, env_action: F32) -> F32:
        """The inverse of :meth:`to_env_action`: environment actions into [-1, 1]."""
        span = np.where(self.action_high > self.action_low, self.action_high - self.action_low, 1.0)
        wire: F32 = (2.0 * (env_action - self.action_low) / span - 1.0).astype(np.float32)
        return np.clip(wire, -1.0, 1.0).astype(np.float32)


@dataclass(frozen=True)
class EnvInfo:
    """The served environment: its agents in spac's order (side-major) and its constants."""

    name: str
    agents: tuple[AgentInfo, ...]
    state_dim: int
    max_steps: int
    return_low: float
    return_high: float
    mirrored: bool
    extra: Mapping[str, Any] = field(default_factory=dict)

    def agent(self, name: str) -> AgentInfo:
        for a in self.agents:
            if a.name == name:
                return a
        raise KeyError(name)

    def to_proto(self) -> Any:
        agents = [
            pb.AgentSpec(
                name=a.name,
                side=a.side,
                seat=a.seat,
                observation=pb.TensorSpec(
                    shape=[a.obs_dim], low=a.obs_low.tolist(), high=a.obs_high.tolist()
                ),
                action=pb.TensorSpec(
                    shape=[a.action_dim],
                    low=a.action_low.tolist(),
                    high=a.action_high.tolist(),
                ),
            )
            for a in self.agents
        ]
        return pb.EnvSpec(
            name=self.name,
            agents=agents,
            state_dim=self.state_dim,
            max_steps=self.max_steps,
            return_low=self.return_low,
            return_high=self.return_high,
            mirrored=self.mirrored,
        )


def source_id(entry: str, kwargs: Mapping[str, Any] | None = None) -> str:
    """What identifies the served environment beyond its shapes: the factory, its keyword
    arguments and the version of the distribution that provides it (``mpe2 0.0.1``); spac keys
    training runs by it, so a run is not reused after the environment changed."""
    import importlib.metadata as md

    top = entry.partition(":")[0].split(".")[0]
    dists = md.packages_distributions().get(top, [])
    provided = ", ".join(f"{d} {md.version(d)}" for d in sorted(set(dists)))
    args = json.dumps(dict(kwargs or {}), sort_keys=True)
    return f"{entry} {args}" + (f" ({provided})" if provided else "")


def resolve_factory(entry: str, kwargs: Mapping[str, Any] | None = None) -> Factory:
    """``module.path:attr`` (a callable making one environment) bound to ``kwargs``."""
    module_name, sep, attr = entry.partition(":")
    if not sep or not module_name or not attr:
        raise SpecError(
            f"environment `{entry}`: expected MODULE:CALLABLE, e.g. "
            "mpe2.simple_push_v3:parallel_env"
        )
    try:
        module = importlib.import_module(module_name)
    except ImportError as e:
        raise SpecError(f"environment `{entry}`: cannot import `{module_name}`: {e}") from e
    target: Any = module
    for part in attr.split("."):
        if not hasattr(target, part):
            raise SpecError(f"environment `{entry}`: `{module_name}` has no `{attr}`")
        target = getattr(target, part)
    if not callable(target):
        raise SpecError(f"environment `{entry}`: `{attr}` is not callable")
    bound = dict(kwargs or {})

    def make() -> Any:
        return target(**bound)

    return make


def parse_kwargs(items: Sequence[str]) -> dict[str, Any]:
    """``["continuous_actions=true", "max_cycles=50"]`` as keyword arguments; values are read as
    JSON (``true``, ``50``, ``0.5``, ``"x"``, ``[1, 2]``), or kept as strings when they are not JSON."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key.isidentifier():
            raise SpecError(f"--kwargs `{item}`: expected NAME=VALUE")
        try:
            out[key] = json.loads(raw)
        except json.JSONDecodeError:
            out[key] = raw
    return out


def parse_sides(text: str | None, possible: Sequence[str]) -> list[list[str]]:
    """``"a,b:c"`` as ``[["a", "b"], ["c"]]``, checked against the environment's agents.

    Without ``text``, a two-agent environment plays one agent per side in its own order."""
    if text is None:
        if len(possible) != 2:
            raise SpecError(
                f"the environment has {len(possible)} agents ({', '.join(possible)}): say which "
                "side each plays with --sides, e.g. --sides "
                f"{','.join(possible[:1])}:{','.join(possible[1:])}"
            )
        return [[possible[0]], [possible[1]]]
    parts = text.split(":")
    if len(parts) != 2:
        raise SpecError(f"--sides `{text}`: expected SIDE0:SIDE1, agents separated by commas")
    sides = [[n.strip() for n in p.split(",") if n.strip()] for p in parts]
    seen: set[str] = set()
    for s, names in enumerate(sides):
        if not names:
            raise SpecError(f"--sides `{text}`: side {s} has no agent")
        for n in names:
            if n not in possible:
                raise SpecError(
                    f"--sides: unknown agent `{n}`; the environment's agents are "
                    f"{', '.join(possible)}"
                )
            if n in seen:
                raise SpecError(f"--sides: agent `{n}` is named twice")
            seen.add(n)
    missing = [n for n in possible if n not in seen]
    if missing:
        raise SpecError(
            f"--sides: agent(s) {', '.join(missing)} play for no side; name every agent of "
            f"{', '.join(possible)}"
        )
    return sides


def _box(space: Any, what: str) -> tuple[F32, F32]:
    low = getattr(space, "low", None)
    high = getattr(space, "high", None)
    if low is None or high is None or not hasattr(space, "shape"):
        raise SpecError(f"{what}: {type(space).__name__} space; spac needs a Box")
    lo = np.asarray(low, dtype=np.float32).reshape(-1)
    hi = np.asarray(high, dtype=np.float32).reshape(-1)
    return lo, hi


def _state_dim(env: Any, agents: Sequence[str], obs: Mapping[str, Any], seed: int) -> int:
    """Length of the environment's ``state()``, or 0 when it has none, or when it is only the
    agents' observations put together (MPE's is): the worker builds that from the observations
    it already gets, so it is not computed and sent twice. Checked on the first state and a few
    random steps."""
    state = getattr(env, "state", None)
    if state is None:
        return 0
    try:
        s = np.asarray(state(), dtype=np.float32).reshape(-1)
    except (NotImplementedError, AttributeError):
        return 0
    rng = np.random.default_rng(seed)
    for _ in range(4):
        joined = np.concatenate(
            [np.asarray(obs[a], dtype=np.float32).reshape(-1) for a in agents if a in obs] or [np.zeros(0, dtype=np.float32)]
        )
        if joined.shape != s.shape or not np.array_equal(joined, s):
            return int(s.size)
        if not env.agents:
            break
        obs, *_ = env.step({a: _sample(env, a, rng) for a in env.agents})
        if not env.agents:
            break
        s = np.asarray(state(), dtype=np.float32).reshape(-1)
    return 0


def _sample(env: Any, agent: str, rng: np.random.Generator) -> Any:
    space = env.action_space(agent)
    lo = np.asarray(space.low, dtype=np.float32)
    hi = np.asarray(space.high, dtype=np.float32)
    return rng.uniform(lo, hi).astype(np.float32)


def _max_cycles(env: Any) -> int | None:
    for obj in (env, getattr(env, "unwrapped", None), getattr(env, "aec_env", None)):
        v = getattr(obj, "max_cycles", None)
        if isinstance(v, int) and v > 0:
            return v
    return None


def describe(
    factory: Factory,
    name: str,
    sides: str | None = None,
    max_steps: int | None = None,
    return_bounds: tuple[float, float] | None = None,
    mirrored: bool = False,
    seed: int = 0,
    with_state: bool = True,
) -> EnvInfo:
    """Makes one environment, resets it and reads its spec."""
    env = factory()
    try:
        first_obs, _ = env.reset(seed=seed)
        possible = [str(a) for a in env.possible_agents]
        side_lists = parse_sides(sides, possible)
        agents: list[AgentInfo] = []
        for side, names in enumerate(side_lists):
            for seat, n in enumerate(names):
                obs_lo, obs_hi = _box(env.observation_space(n), f"agent `{n}`'s observation")
                act_space = env.action_space(n)
                if not hasattr(act_space, "low"):
                    raise SpecError(
                        f"agent `{n}` has a {type(act_space).__name__} action space; spac trains "
                        "continuous actions: make the environment with continuous actions "
                        "(e.g. --kwargs continuous_actions=true)"
                    )
                act_lo, act_hi = _box(act_space, f"agent `{n}`'s action")
                if not (np.isfinite(act_lo).all() and np.isfinite(act_hi).all()):
                    raise SpecError(f"agent `{n}`: action bounds must be finite")
                if (act_hi < act_lo).any():
                    raise SpecError(f"agent `{n}`: an action's high bound is below its low")
                agents.append(AgentInfo(n, side, seat, int(obs_lo.size), obs_lo, obs_hi, act_lo, act_hi))
        steps = max_steps or _max_cycles(env)
        if steps is None:
            raise SpecError(
                "the environment states no episode limit (no `max_cycles`): pass --max-steps"
            )
        lo, hi = return_bounds if return_bounds is not None else (-1e9, 1e9)
        if not lo < hi:
            raise SpecError(f"--return-bounds: low {lo} must be below high {hi}")
        if mirrored:
            shapes = [[(a.obs_dim, a.action_dim) for a in agents if a.side == s] for s in (0, 1)]
            if shapes[0] != shapes[1]:
                raise SpecError(
                    "--mirrored: the sides differ in shape (observation and action sizes per "
                    f"seat: {shapes[0]} vs {shapes[1]}); mirrored sides must match seat by seat"
                )
        return EnvInfo(
            name=name,
            agents=tuple(agents),
            state_dim=_state_dim(env, possible, first_obs, seed) if with_state else 0,
            max_steps=int(steps),
            return_low=float(lo),
            return_high=float(hi),
            mirrored=mirrored,
        )
    finally:
        close = getattr(env, "close", None)
        if close is not None:
            close()
