"""Plays an exported policy (``spac export POLICY --onnx out.onnx``) in its environment, without
spac: onnxruntime runs the actor, PettingZoo steps the game.

The ONNX model maps ``obs_0`` (``[batch, obs_dim]``) to ``continuous_actions`` in the
environment's own action bounds (export with ``--action-bounds`` for an outside environment).
Every agent of the policy's side plays it; the other side plays another exported policy or
uniform random actions.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from .spec import AgentInfo, EnvInfo, Factory
from .wire import F32

Actor = Callable[[F32], F32]
"""Observations ``[batch, obs_dim]`` to environment actions ``[batch, action_dim]``."""


def onnx_actor(path: str) -> tuple[Actor, int, int]:
    """The actor of an exported model, with its observation and action sizes."""
    import onnxruntime as ort

    session = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    inputs = [i.name for i in session.get_inputs()]
    outputs = [o.name for o in session.get_outputs()]
    if inputs != ["obs_0"] or "continuous_actions" not in outputs:
        raise ValueError(
            f"{path}: not a spac/ML-Agents policy (inputs {inputs}, outputs {outputs}; expected "
            "obs_0 -> continuous_actions)"
        )
    obs_dim = int(session.get_inputs()[0].shape[1])
    out = session.get_outputs()[outputs.index("continuous_actions")]
    action_dim = int(out.shape[1])

    def act(obs: F32) -> F32:
        (a,) = session.run(["continuous_actions"], {"obs_0": obs.astype(np.float32)})
        return np.asarray(a, dtype=np.float32)

    return act, obs_dim, action_dim


class Film:
    """Episodes filmed into an animated GIF: the environments are made by ``factory`` with
    ``render_mode="rgb_array"`` (the environment draws itself, as PettingZoo's ``render()``
    does), every frame is kept, and :meth:`save` writes them with Pillow."""

    def __init__(self, factory: Factory, path: str, fps: float = 20.0) -> None:
        if not fps > 0:
            raise ValueError(f"--fps must be positive, got {fps}")
        try:
            import PIL.Image  # noqa: F401
        except ImportError as e:
            raise ValueError("--gif needs Pillow: pip install pillow") from e
        self.factory = factory
        self.path = path
        self.delay_ms = max(1, int(round(1000.0 / fps)))
        self._frames: list[Any] = []

    @property
    def frames(self) -> int:
        return len(self._frames)

    def capture(self, env: Any) -> None:
        try:
            frame = env.render()
        except NotImplementedError as e:
            raise ValueError(
                "the environment cannot render itself (render() is not implemented): nothing to film"
            ) from e
        a = np.asarray(frame)
        if a.ndim != 3 or a.shape[2] not in (3, 4):
            raise ValueError(
                f"the environment's render() gave {type(frame).__name__} of shape "
                f"{getattr(a, 'shape', None)}, not an RGB image (does it take render_mode=\"rgb_array\"?)"
            )
        self._frames.append(a[:, :, :3].astype(np.uint8, copy=False))

    def save(self) -> None:
        from PIL import Image

        if not self._frames:
            raise ValueError("no frame to write")
        images = [Image.fromarray(f) for f in self._frames]
        images[0].save(
            self.path, save_all=True, append_images=images[1:], duration=self.delay_ms, loop=0
        )


@dataclass
class PlayReport:
    """Mean episode return of each side (over its agents and the episodes), and the episodes."""

    episodes: int
    returns: tuple[float, float]
    per_episode: list[tuple[float, float]]


def _random_actor(agent: AgentInfo, rng: np.random.Generator) -> Actor:
    def act(obs: F32) -> F32:
        u = rng.uniform(-1.0, 1.0, (obs.shape[0], agent.action_dim)).astype(np.float32)
        return agent.to_env_action(u)

    return act


def play(
    factory: Factory,
    info: EnvInfo,
    actors: tuple[Actor | None, Actor | None],
    episodes: int,
    seed: int,
    film: Film | None = None,
) -> PlayReport:
    """Plays ``episodes`` episodes (seeds ``seed``, ``seed + 1``, ...); a ``None`` actor plays
    uniform random actions. With ``film``, the episodes are played in its (rendering)
    environment and every frame is kept, then written."""
    rng = np.random.default_rng(seed)
    per_agent: dict[str, Actor] = {}
    for a in info.agents:
        chosen = actors[a.side]
        per_agent[a.name] = chosen if chosen is not None else _random_actor(a, rng)
    env: Any = factory() if film is None else film.factory()
    results: list[tuple[float, float]] = []
    try:
        for ep in range(episodes):
            obs, _ = env.reset(seed=seed + ep)
            if film is not None:
                film.capture(env)
            totals = {a.name: 0.0 for a in info.agents}
            for _ in range(info.max_steps):
                if not env.agents:
                    break
                act = {}
                for a in info.agents:
                    if a.name in env.agents:
                        o = np.asarray(obs[a.name], dtype=np.float32).reshape(1, -1)
                        x = per_agent[a.name](o)[0]
                        act[a.name] = np.clip(x, a.action_low, a.action_high)
                obs, rew, _, _, _ = env.step(act)
                if film is not None:
                    film.capture(env)
                for n, r in rew.items():
                    totals[n] += float(r)
            side = [
                float(np.mean([totals[a.name] for a in info.agents if a.side == s]))
                for s in (0, 1)
            ]
            results.append((side[0], side[1]))
    finally:
        close = getattr(env, "close", None)
        if close is not None:
            close()
    if film is not None:
        film.save()
    mean = np.mean(np.asarray(results), axis=0) if results else np.zeros(2)
    return PlayReport(episodes, (float(mean[0]), float(mean[1])), results)


def check_sizes(actor_dims: tuple[int, int], info: EnvInfo, side: int, path: str) -> None:
    """Refuses a model whose sizes do not fit every agent of ``side``."""
    for a in info.agents:
        if a.side == side and (a.obs_dim, a.action_dim) != actor_dims:
            raise ValueError(
                f"{path}: the policy takes {actor_dims[0]} observations and gives "
                f"{actor_dims[1]} actions; agent `{a.name}` of side {side} has {a.obs_dim} and "
                f"{a.action_dim}"
            )
