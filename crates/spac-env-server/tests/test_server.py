"""The environment service end to end: a real gRPC server on 127.0.0.1:0, a real client."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from typing import Any, Iterator

import grpc
import numpy as np
import pytest

from spac_env_server.server import EnvironmentService, Server
from spac_env_server.spec import EnvInfo, SpecError, describe, parse_kwargs, parse_sides, resolve_factory, source_id
from spac_env_server.wire import PROTOCOL_VERSION, decode, encode, pb, services

HERE = os.path.dirname(os.path.abspath(__file__))


def start(entry: str = "tiny:parallel_env", **kw: Any) -> tuple[Server, Any, EnvInfo]:
    sides = kw.pop("sides", None)
    factory = resolve_factory(entry, kw)
    info = describe(factory, entry, sides=sides, return_bounds=(-100.0, 100.0))
    server = Server(EnvironmentService(factory, info), "127.0.0.1:0")
    channel = grpc.insecure_channel(server.addr)
    return server, services.EnvironmentStub(channel), info


@pytest.fixture
def tiny() -> Iterator[tuple[Server, Any, EnvInfo]]:
    server, stub, info = start()
    yield server, stub, info
    server.stop(0)


def session(stub: Any, requests: list[Any]) -> list[Any]:
    return list(stub.Session(iter(requests)))


def open_req(n: int, seed: int = 7) -> Any:
    return pb.EnvRequest(open=pb.Open(envs=n, seeds=[seed + 1000 * i for i in range(n)]))


def step_req(info: EnvInfo, n: int, value: float = 0.5) -> Any:
    return pb.EnvRequest(
        step=pb.Step(actions=[encode(np.full((n, a.action_dim), value)) for a in info.agents])
    )


def test_handshake_states_version_spec_and_state_capability(tiny: Any) -> None:
    _, stub, info = tiny
    reply = stub.Handshake(pb.HandshakeRequest(protocol_version=PROTOCOL_VERSION, client="test"))
    assert reply.protocol_version == PROTOCOL_VERSION
    assert "state" in reply.capabilities
    spec = reply.spec
    assert [a.name for a in spec.agents] == ["a_0", "b_0"]
    assert [(a.side, a.seat) for a in spec.agents] == [(0, 0), (1, 0)]
    # Sides of different shapes: b sees one value more.
    assert [a.observation.shape[0] for a in spec.agents] == [3, 4]
    assert list(spec.agents[0].action.low) == [-2.0, -2.0]
    assert (spec.state_dim, spec.max_steps) == (3, 10)
    assert (spec.return_low, spec.return_high) == (-100.0, 100.0)


def test_episodes_auto_reset_with_final_observations_returns_and_lengths(tiny: Any) -> None:
    _, stub, info = tiny
    n = 3
    replies = session(stub, [open_req(n)] + [step_req(info, n) for _ in range(10)])
    first = replies[0].opened
    assert [tuple(o.shape) for o in first.observations] == [(n, 3), (n, 4)]
    sums = np.zeros((n, 2))
    prev = [decode(o, "obs") for o in first.observations]
    for t, r in enumerate(replies[1:], start=1):
        s = r.step
        rew = decode(s.rewards, "rewards", (n, 2))
        sums += rew
        # The zero-sum game's rewards, and a's action 0.5 on the wire is 1.0 in the game.
        assert np.allclose(rew[:, 0], -rew[:, 1])
        obs = [decode(o, "obs") for o in s.observations]
        if t < 10:
            assert list(s.finished) == [] and not any(s.truncated)
            assert np.allclose(obs[0][:, 0], prev[0][:, 0] + 0.1, atol=1e-6)
        else:
            assert list(s.finished) == [0, 1, 2]
            assert list(s.truncated) == [True] * n and list(s.terminated) == [False] * n
            assert list(s.episode_lengths) == [10] * n
            final = decode(s.final_observations[0], "final", (n, 3))
            assert np.allclose(final[:, 0], prev[0][:, 0] + 0.1, atol=1e-6)
            assert np.allclose(decode(s.episode_returns, "returns", (n, 2)), sums, atol=1e-4)
            # The new episode (seed + 1) starts elsewhere than the final position.
            assert not np.allclose(obs[0][:, 0], final[:, 0])
            assert decode(s.final_state, "final_state").shape == (n, 3)
        prev = obs


def test_same_seeds_give_the_same_session(tiny: Any) -> None:
    _, stub, info = tiny
    reqs = [open_req(2, seed=11)] + [step_req(info, 2, v) for v in (0.1, -0.3, 1.0)]
    a, b = session(stub, reqs), session(stub, reqs)
    assert [r.SerializeToString() for r in a] == [r.SerializeToString() for r in b]
    c = session(stub, [open_req(2, seed=12)])
    assert c[0].SerializeToString() != a[0].SerializeToString()


def test_reset_starts_the_same_environments_as_a_new_session_would(tiny: Any) -> None:
    _, stub, info = tiny
    reply = stub.Handshake(pb.HandshakeRequest(protocol_version=PROTOCOL_VERSION, client="t"))
    assert "reset" in reply.capabilities
    seeds = [11 + 1000 * i for i in range(2)]
    reset = pb.EnvRequest(reset=pb.Reset(seeds=seeds))
    steps = [step_req(info, 2, v) for v in (0.1, -0.3, 1.0)]
    fresh = session(stub, [open_req(2, seed=11)] + steps)
    # Played a while on other seeds, then reset onto these: the same episode, step for step.
    again = session(stub, [open_req(2, seed=99), step_req(info, 2, 0.7), reset] + steps)
    assert [r.SerializeToString() for r in again[2:]] == [r.SerializeToString() for r in fresh]
    code, msg = status_of(stub, [open_req(2), pb.EnvRequest(reset=pb.Reset(seeds=[1]))])
    assert code == grpc.StatusCode.INVALID_ARGUMENT and "seeds" in msg
    code, msg = status_of(stub, [reset])
    assert code == grpc.StatusCode.FAILED_PRECONDITION and "before `open`" in msg


def status_of(stub: Any, requests: list[Any]) -> tuple[Any, str]:
    with pytest.raises(grpc.RpcError) as e:
        session(stub, requests)
    return e.value.code(), e.value.details()


def test_bad_requests_are_refused_naming_the_agent_and_counted(tiny: Any) -> None:
    server, stub, info = tiny
    n = 2
    code, msg = status_of(stub, [step_req(info, n)])
    assert code == grpc.StatusCode.FAILED_PRECONDITION and "before `open`" in msg
    code, msg = status_of(stub, [open_req(n), step_req(info, n, 1.5)])
    assert code == grpc.StatusCode.INVALID_ARGUMENT and "a_0" in msg and "[-1, 1]" in msg
    bad_shape = pb.EnvRequest(step=pb.Step(actions=[encode(np.zeros((n, 2))), encode(np.zeros((n, 3)))]))
    code, msg = status_of(stub, [open_req(n), bad_shape])
    assert code == grpc.StatusCode.INVALID_ARGUMENT and "b_0" in msg and "shape" in msg
    nan = pb.EnvRequest(step=pb.Step(actions=[encode(np.full((n, 2), np.nan)), encode(np.zeros((n, 2)))]))
    code, msg = status_of(stub, [open_req(n), nan])
    assert code == grpc.StatusCode.INVALID_ARGUMENT and "non-finite" in msg
    truncated_bytes = pb.EnvRequest(step=pb.Step(actions=[pb.Tensor(shape=[n, 2], data=b"\0" * 12), encode(np.zeros((n, 2)))]))
    code, msg = status_of(stub, [open_req(n), truncated_bytes])
    assert code == grpc.StatusCode.INVALID_ARGUMENT and "bytes" in msg
    code, msg = status_of(stub, [pb.EnvRequest(open=pb.Open(envs=2, seeds=[1]))])
    assert code == grpc.StatusCode.INVALID_ARGUMENT and "seeds" in msg
    code, msg = status_of(stub, [open_req(n), open_req(n)])
    assert code == grpc.StatusCode.INVALID_ARGUMENT and "second" in msg
    assert server.service.counters.refused == 7
    # The server still serves.
    assert len(session(stub, [open_req(1), step_req(info, 1)])) == 2


def test_a_nan_observation_is_an_internal_error_naming_environment_and_agent() -> None:
    server, stub, info = start(nan_at=2)
    try:
        code, msg = status_of(stub, [open_req(2)] + [step_req(info, 2)] * 3)
        assert code == grpc.StatusCode.INTERNAL
        assert "environment 0, agent `a_0`" in msg and "nan" in msg
        assert server.service.counters.faults == 1
    finally:
        server.stop(0)


def test_terminated_and_truncated_are_kept_apart() -> None:
    server, stub, info = start(terminate_at=0.05)
    try:
        replies = session(stub, [open_req(4)] + [step_req(info, 4, 1.0)] * 10)
        ended = [(r.step.terminated, r.step.truncated) for r in replies[1:]]
        assert any(any(t) for t, _ in ended), "some episode terminates"
        for term, trunc in ended:
            assert not any(a and b for a, b in zip(term, trunc))
    finally:
        server.stop(0)


def test_sides_parse_and_refuse_with_the_agents_named() -> None:
    assert parse_sides("a_0:b_0,b_1", ["a_0", "b_0", "b_1"]) == [["a_0"], ["b_0", "b_1"]]
    assert parse_sides(None, ["x", "y"]) == [["x"], ["y"]]
    with pytest.raises(SpecError, match="unknown agent `c_9`.*a_0, b_0"):
        parse_sides("a_0:c_9", ["a_0", "b_0"])
    with pytest.raises(SpecError, match="b_1 play for no side"):
        parse_sides("a_0:b_0", ["a_0", "b_0", "b_1"])
    with pytest.raises(SpecError, match="--sides"):
        parse_sides(None, ["a", "b", "c"])
    with pytest.raises(SpecError, match="named twice"):
        parse_sides("a:a", ["a", "b"])


def test_one_against_two_and_discrete_actions() -> None:
    f = resolve_factory("tiny:parallel_env", {"a": 1, "b": 2})
    info = describe(f, "tiny", sides="a_0:b_0,b_1")
    assert [(a.name, a.side, a.seat) for a in info.agents] == [("a_0", 0, 0), ("b_0", 1, 0), ("b_1", 1, 1)]
    with pytest.raises(SpecError, match="continuous"):
        describe(resolve_factory("tiny:parallel_env", {"discrete": True}), "tiny")
    with pytest.raises(SpecError, match="--mirrored"):
        describe(f, "tiny", sides="a_0:b_0,b_1", mirrored=True)


def test_a_state_of_its_own_is_kept_and_can_be_turned_off() -> None:
    f = resolve_factory("tiny:parallel_env")
    assert describe(f, "tiny").state_dim == 3
    assert describe(f, "tiny", with_state=False).state_dim == 0


def test_action_bounds_map_both_ways() -> None:
    info = describe(resolve_factory("tiny:parallel_env"), "tiny")
    a = info.agents[0]
    wire = np.array([[-1.0, 1.0], [0.0, 0.5]], dtype=np.float32)
    env = a.to_env_action(wire)
    assert np.allclose(env, [[-2.0, 2.0], [0.0, 1.0]])
    assert np.allclose(a.to_wire_action(env), wire)


def test_factory_and_kwargs_errors_are_clear() -> None:
    assert parse_kwargs(["continuous_actions=true", "n=3", "name=x"]) == {"continuous_actions": True, "n": 3, "name": "x"}
    with pytest.raises(SpecError, match="NAME=VALUE"):
        parse_kwargs(["oops"])
    with pytest.raises(SpecError, match="MODULE:CALLABLE"):
        resolve_factory("tiny")
    with pytest.raises(SpecError, match="cannot import"):
        resolve_factory("no_such_module_xyz:f")
    with pytest.raises(SpecError, match="has no"):
        resolve_factory("tiny:nothing_here")


def test_mpe_simple_push_spec() -> None:
    pytest.importorskip("mpe2")
    info = describe(resolve_factory("mpe2.simple_push_v3:parallel_env", {"continuous_actions": True}), "push")
    assert [(a.name, a.obs_dim, a.action_dim) for a in info.agents] == [("adversary_0", 8, 5), ("agent_0", 19, 5)]
    # MPE's state() is the two observations put together: not sent twice.
    assert (info.state_dim, info.max_steps) == (0, 25)
    assert float(info.agents[0].action_low[0]) == 0.0 and float(info.agents[0].action_high[0]) == 1.0


def test_episodes_are_filmed_with_the_environments_own_rendering(tmp_path: Any) -> None:
    pytest.importorskip("mpe2")
    image = pytest.importorskip("PIL.Image")
    from spac_env_server.play import Film, play

    entry = "mpe2.simple_push_v3:parallel_env"
    factory = resolve_factory(entry, {"continuous_actions": True})
    info = describe(factory, entry)
    path = str(tmp_path / "push.gif")
    film = Film(resolve_factory(entry, {"continuous_actions": True, "render_mode": "rgb_array"}), path)
    r = play(factory, info, (None, None), episodes=1, seed=0, film=film)
    # The first observation and one frame per step of the 25-step episode.
    assert r.episodes == 1 and film.frames == 26
    with image.open(path) as gif:
        assert gif.n_frames > 1
        assert gif.size == (700, 700)
    # An environment that cannot draw itself is named, not written as a blank film.
    tiny = resolve_factory("tiny:parallel_env", {})
    with pytest.raises(ValueError, match="render"):
        play(tiny, describe(tiny, "tiny"), (None, None), 1, 0, film=Film(tiny, str(tmp_path / "t.gif")))


def test_the_command_line_serves_prints_its_address_and_stops_on_sigterm() -> None:
    env = dict(os.environ, PYTHONPATH=HERE + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen(
        [sys.executable, "-m", "spac_env_server", "serve", "tiny:parallel_env", "--kwargs", "max_cycles=5", "--addr", "127.0.0.1:0", "--return-bounds=-10,10"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline().strip()
        assert line.startswith("listening on 127.0.0.1:"), line
        stub = services.EnvironmentStub(grpc.insecure_channel(line.split()[-1]))
        reply = stub.Handshake(pb.HandshakeRequest(protocol_version=PROTOCOL_VERSION))
        assert reply.spec.max_steps == 5 and reply.spec.return_high == 10.0
        # The handshake names the environment with its arguments (spac keys runs by it).
        assert reply.server.endswith('tiny:parallel_env {"max_cycles": 5}'), reply.server
        proc.terminate()
        assert proc.wait(timeout=10) == 0
    finally:
        proc.kill()
    bad = subprocess.run(
        [sys.executable, "-m", "spac_env_server", "serve", "tiny:parallel_env", "--sides", "a_0:zz"],
        capture_output=True, text=True, env=env,
    )
    assert bad.returncode == 2 and "unknown agent `zz`" in bad.stderr


def test_calls_beyond_the_thread_budget_are_refused_at_once() -> None:
    factory = resolve_factory("tiny:parallel_env")
    info = describe(factory, "tiny", return_bounds=(-100.0, 100.0))
    server = Server(EnvironmentService(factory, info), "127.0.0.1:0", threads=1)
    try:
        stub = services.EnvironmentStub(grpc.insecure_channel(server.addr))
        release = threading.Event()

        def requests() -> Iterator[Any]:
            yield open_req(1)
            release.wait(10)

        held = stub.Session(requests())
        next(held)  # the one thread is now busy with this session
        with pytest.raises(grpc.RpcError) as e:
            stub.Handshake(pb.HandshakeRequest(protocol_version=PROTOCOL_VERSION), timeout=10)
        assert e.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
        release.set()
        assert list(held) == []  # the session ends cleanly when its requests do
    finally:
        server.stop(0)


def test_a_second_episode_returns_only_its_own_rewards(tiny: Any) -> None:
    _, stub, info = tiny
    n = 2
    replies = session(stub, [open_req(n)] + [step_req(info, n, v) for v in [0.5] * 10 + [-0.7] * 10])
    sums = np.zeros((n, 2))
    ends = []
    for r in replies[1:]:
        sums += decode(r.step.rewards, "rewards", (n, 2))
        if list(r.step.finished):
            ends.append(decode(r.step.episode_returns, "returns", (n, 2)))
            assert np.allclose(ends[-1], sums, atol=1e-4), (ends[-1], sums)
            sums[:] = 0.0
    assert len(ends) == 2 and not np.allclose(ends[0], ends[1])


def test_the_bare_loop_peer_measures_one_round_per_line_of_stdin() -> None:
    env = dict(os.environ, PYTHONPATH=HERE + os.pathsep + os.environ.get("PYTHONPATH", ""))
    cmd = [sys.executable, "-m", "spac_env_server", "bench", "tiny:parallel_env", "--envs", "3"]
    out = subprocess.run(cmd + ["--stdin"], input="0.05\n0.05\n", capture_output=True, text=True, env=env, timeout=60)
    assert out.returncode == 0, out.stderr
    lines = [json.loads(x) for x in out.stdout.splitlines()]
    assert lines[0] == {"envs": 3, "ready": True}
    assert len(lines) == 3 and all(x["steps_per_s"] > 0 for x in lines[1:])
    bad = subprocess.run(cmd + ["--stdin"], input="soon\n", capture_output=True, text=True, env=env, timeout=60)
    assert bad.returncode == 2 and "soon" in bad.stderr


def test_the_source_id_names_the_providing_distribution_and_its_version() -> None:
    import importlib.metadata as md

    got = source_id("numpy.random:default_rng", {"seed": 3})
    assert got == f'numpy.random:default_rng {{"seed": 3}} (numpy {md.version("numpy")})', got
