"""The ``spac.v1.Environment`` gRPC service over a PettingZoo ``ParallelEnv`` factory."""

from __future__ import annotations

import logging
import threading
from concurrent import futures
from typing import Any, Iterator

import grpc
import numpy as np

from . import __version__
from .spec import EnvInfo, Factory
from .vec import EnvFault, VecEnvs
from .wire import F32, PROTOCOL_VERSION, WireError, decode, encode, pb, services

log = logging.getLogger("spac_env_server")

MAX_MESSAGE_BYTES = 64 * 1024 * 1024
"""Largest message either way (observations of thousands of environments fit)."""

ACTION_TOLERANCE = 1e-5
"""How far outside [-1, 1] an action component may be (float rounding) before it is refused."""


class Counters:
    """What the server did and refused, for its log at exit and for tests."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.sessions = 0
        self.steps = 0
        self.episodes = 0
        self.refused = 0
        self.faults = 0

    def add(self, **kw: int) -> None:
        with self.lock:
            for k, v in kw.items():
                setattr(self, k, getattr(self, k) + v)


class EnvironmentService(services.EnvironmentServicer):  # type: ignore[misc]
    """Serves ``factory``'s environments, described by ``info``."""

    def __init__(self, factory: Factory, info: EnvInfo, max_envs: int = 4096, source: str | None = None) -> None:
        self.factory = factory
        # Who this is in the handshake: the package, and the environment (by default its
        # entry; `spec.source_id` adds the arguments and the providing package's version).
        self.ident = f"spac-env-server {__version__} {source or info.name}"
        self.info = info
        self.max_envs = max_envs
        self.spec = info.to_proto()
        self.counters = Counters()
        # Sessions are served on several threads, but environments need not be thread-safe to
        # build or close: MPE loads a pygame freetype font in its constructor, and two at once
        # fail ("Failed to load font") or crash the process. Stepping stays concurrent.
        self.lifecycle = threading.Lock()

    def Handshake(self, request: Any, context: Any) -> Any:
        if request.protocol_version != PROTOCOL_VERSION:
            log.warning(
                "client %r speaks protocol %d, this server %d",
                request.client,
                request.protocol_version,
                PROTOCOL_VERSION,
            )
        caps = ["reset"] + (["state"] if self.info.state_dim else [])
        return pb.HandshakeReply(
            protocol_version=PROTOCOL_VERSION,
            capabilities=caps,
            spec=self.spec,
            server=self.ident,
            max_envs=self.max_envs,
        )

    def _refuse(self, context: Any, code: Any, message: str) -> None:
        self.counters.add(refused=1)
        log.warning("refused: %s", message)
        context.abort(code, message)

    def Session(self, requests: Iterator[Any], context: Any) -> Iterator[Any]:
        vec: VecEnvs | None = None
        try:
            for req in requests:
                kind = req.WhichOneof("kind")
                if kind == "open":
                    if vec is not None:
                        self._refuse(context, grpc.StatusCode.INVALID_ARGUMENT, "a second `open` in one session")
                    vec = self._open(req.open, context)
                    obs, state = vec.snapshot()
                    yield pb.EnvReply(
                        opened=pb.Observations(
                            observations=[encode(o) for o in obs],
                            state=None if state is None else encode(state),
                        )
                    )
                elif kind == "step":
                    if vec is None:
                        self._refuse(context, grpc.StatusCode.FAILED_PRECONDITION, "`step` before `open`")
                        return
                    yield self._step(vec, req.step, context)
                elif kind == "reset":
                    if vec is None:
                        self._refuse(context, grpc.StatusCode.FAILED_PRECONDITION, "`reset` before `open`")
                        return
                    if len(req.reset.seeds) != vec.n:
                        self._refuse(
                            context,
                            grpc.StatusCode.INVALID_ARGUMENT,
                            f"reset: {len(req.reset.seeds)} seeds for {vec.n} environments",
                        )
                    try:
                        vec.reseed(list(req.reset.seeds))
                    except EnvFault as e:
                        self.counters.add(faults=1)
                        log.error("%s", e)
                        context.abort(grpc.StatusCode.INTERNAL, str(e))
                    obs, state = vec.snapshot()
                    yield pb.EnvReply(
                        opened=pb.Observations(
                            observations=[encode(o) for o in obs],
                            state=None if state is None else encode(state),
                        )
                    )
                else:
                    self._refuse(context, grpc.StatusCode.INVALID_ARGUMENT, "empty request")
        finally:
            if vec is not None:
                with self.lifecycle:
                    vec.close()

    def _open(self, req: Any, context: Any) -> VecEnvs:
        n = int(req.envs)
        if n < 1 or (self.max_envs and n > self.max_envs):
            self._refuse(
                context,
                grpc.StatusCode.INVALID_ARGUMENT,
                f"open: envs must be within 1..={self.max_envs}, got {n}",
            )
        if len(req.seeds) != n:
            self._refuse(
                context,
                grpc.StatusCode.INVALID_ARGUMENT,
                f"open: {len(req.seeds)} seeds for {n} environments",
            )
        try:
            with self.lifecycle:
                vec = VecEnvs(self.factory, self.info, list(req.seeds))
        except EnvFault as e:
            self.counters.add(faults=1)
            context.abort(grpc.StatusCode.INTERNAL, str(e))
        self.counters.add(sessions=1)
        log.info("session opened: %d environments", n)
        return vec

    def _actions(self, vec: VecEnvs, req: Any, context: Any) -> list[F32]:
        agents = self.info.agents
        if len(req.actions) != len(agents):
            self._refuse(
                context,
                grpc.StatusCode.INVALID_ARGUMENT,
                f"step: {len(req.actions)} action tensors for {len(agents)} agents",
            )
        out: list[F32] = []
        for a, t in zip(agents, req.actions):
            try:
                x = decode(t, f"agent `{a.name}`'s actions", (vec.n, a.action_dim))
            except WireError as e:
                self._refuse(context, grpc.StatusCode.INVALID_ARGUMENT, f"step: {e}")
            worst = float(np.abs(x).max()) if x.size else 0.0
            if worst > 1.0 + ACTION_TOLERANCE:
                self._refuse(
                    context,
                    grpc.StatusCode.INVALID_ARGUMENT,
                    f"step: agent `{a.name}`'s actions must lie in [-1, 1], got {worst}",
                )
            out.append(np.clip(x, -1.0, 1.0))
        return out

    def _step(self, vec: VecEnvs, req: Any, context: Any) -> Any:
        actions = self._actions(vec, req, context)
        try:
            fin = vec.step(actions)
        except EnvFault as e:
            self.counters.add(faults=1)
            log.error("%s", e)
            context.abort(grpc.StatusCode.INTERNAL, str(e))
        self.counters.add(steps=vec.n, episodes=len(fin.envs))
        obs, state = vec.obs, vec.state
        return pb.EnvReply(
            step=pb.StepResult(
                observations=[encode(o) for o in obs],
                state=None if state is None else encode(state),
                rewards=encode(vec.rewards),
                terminated=vec.terminated.tolist(),
                truncated=vec.truncated.tolist(),
                finished=fin.envs,
                final_observations=[encode(o) for o in fin.final_obs],
                final_state=None if fin.final_state is None else encode(fin.final_state),
                episode_returns=encode(fin.returns),
                episode_lengths=fin.lengths,
            )
        )


class Server:
    """A running gRPC server; :attr:`port` is the bound port (``addr`` may ask for port 0)."""

    def __init__(self, service: EnvironmentService, addr: str = "127.0.0.1:0", threads: int = 16) -> None:
        self.service = service
        # One thread per open call: a session holds one for its lifetime. Beyond `threads`
        # calls the server answers RESOURCE_EXHAUSTED at once instead of leaving them waiting.
        self.grpc = grpc.server(
            futures.ThreadPoolExecutor(max_workers=threads),
            maximum_concurrent_rpcs=threads,
            options=[
                ("grpc.max_receive_message_length", MAX_MESSAGE_BYTES),
                ("grpc.max_send_message_length", MAX_MESSAGE_BYTES),
            ],
        )
        services.add_EnvironmentServicer_to_server(service, self.grpc)
        host = addr.rsplit(":", 1)[0]
        self.port = int(self.grpc.add_insecure_port(addr))
        if self.port == 0:
            raise OSError(f"cannot listen on {addr}")
        self.addr = f"{host}:{self.port}"
        self.grpc.start()

    def stop(self, grace: float = 1.0) -> None:
        self.grpc.stop(grace).wait()

    def wait(self) -> None:
        self.grpc.wait_for_termination()
