"""Command line: ``python -m spac_env_server serve ENTRY [options]``."""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from typing import Sequence

from . import __version__
from .server import EnvironmentService, Server
from .spec import SpecError, describe, parse_kwargs, resolve_factory, source_id


def _bounds(text: str) -> tuple[float, float]:
    lo, sep, hi = text.partition(",")
    try:
        if not sep:
            raise ValueError
        return float(lo), float(hi)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LOW,HIGH (e.g. -50,50), got `{text}`") from None


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m spac_env_server", description=__doc__)
    p.add_argument("--version", action="version", version=f"spac-env-server {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("serve", help="serve an environment factory over spac's environment protocol")
    s.add_argument("entry", help="MODULE:CALLABLE making one ParallelEnv, e.g. mpe2.simple_push_v3:parallel_env")
    s.add_argument("--kwargs", nargs="*", default=[], metavar="NAME=VALUE", help="keyword arguments of the factory (values read as JSON)")
    s.add_argument("--sides", help="agents of side 0 and side 1: A[,B...]:C[,D...] (default for two agents: one each)")
    s.add_argument("--addr", default="127.0.0.1:50070", help="HOST:PORT to listen on (port 0: any free port)")
    s.add_argument("--max-steps", type=int, help="episode limit (default: the environment's max_cycles)")
    s.add_argument("--return-bounds", type=_bounds, help="LOW,HIGH of one agent's episode return (the league refuses results outside)")
    s.add_argument("--mirrored", action="store_true", help="the sides are mirror images: policies may be copied across")
    s.add_argument("--no-state", action="store_true", help="do not send the environment's state() (the worker builds the comprehensive state from the observations)")
    s.add_argument("--max-envs", type=int, default=4096, help="most environments one session may open")
    s.add_argument("--threads", type=int, default=16, help="calls served at once (a session holds one while open)")
    s.add_argument("--log-level", default="INFO", help="Python logging level")
    q = sub.add_parser("play", help="play an exported ONNX policy in the environment, without spac")
    _env_args(q)
    q.add_argument("--policy", required=True, help="ONNX file (spac export) played by side --side")
    q.add_argument("--side", type=int, choices=(0, 1), default=0, help="the side the policy plays")
    q.add_argument("--vs", default="random", help="the other side: `random` or another ONNX file")
    q.add_argument("--episodes", type=int, default=10)
    q.add_argument("--seed", type=int, default=0)
    q.add_argument("--gif", help="also film the episodes into this animated GIF (the environment's own rgb_array rendering; needs Pillow)")
    q.add_argument("--fps", type=float, default=20.0, help="frames per second of --gif")
    b = sub.add_parser("bench", help="env-steps/s of the environments in a bare Python loop (the peer of `spac bench env`)")
    _env_args(b)
    b.add_argument("--envs", type=int, default=32)
    b.add_argument("--seconds", type=float, default=3.0)
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--stdin", action="store_true", help="keep the environments and measure one round per line of stdin (its length in seconds), one JSON line each")
    return p


def _env_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("entry", help="MODULE:CALLABLE making one ParallelEnv")
    p.add_argument("--kwargs", nargs="*", default=[], metavar="NAME=VALUE", help="keyword arguments of the factory (values read as JSON)")
    p.add_argument("--sides", help="agents of side 0 and side 1: A[,B...]:C[,D...]")
    p.add_argument("--max-steps", type=int, help="episode limit (default: the environment's max_cycles)")


def bench_command(args: argparse.Namespace) -> int:
    import json

    from .bench import BareLoop

    if args.envs < 1 or args.seconds <= 0:
        raise SpecError("bench: --envs must be at least 1 and --seconds positive")
    factory = resolve_factory(args.entry, parse_kwargs(args.kwargs))
    info = describe(factory, args.entry, sides=args.sides, max_steps=args.max_steps)
    loop = BareLoop(factory, info, args.envs, args.seed)
    if not args.stdin:
        loop.run(0.2)
        print(json.dumps({"envs": args.envs, "steps_per_s": loop.run(args.seconds)}), flush=True)
        return 0
    print(json.dumps({"envs": args.envs, "ready": True}), flush=True)
    for line in sys.stdin:
        seconds = float(line)
        if not seconds > 0:
            raise SpecError(f"bench --stdin: a round of {line.strip()!r} seconds")
        print(json.dumps({"envs": args.envs, "steps_per_s": loop.run(seconds)}), flush=True)
    return 0


def play_command(args: argparse.Namespace) -> int:
    from .play import check_sizes, onnx_actor, play

    factory = resolve_factory(args.entry, parse_kwargs(args.kwargs))
    info = describe(factory, args.entry, sides=args.sides, max_steps=args.max_steps)
    act, obs_dim, action_dim = onnx_actor(args.policy)
    check_sizes((obs_dim, action_dim), info, args.side, args.policy)
    other = None
    if args.vs != "random":
        other, o_obs, o_act = onnx_actor(args.vs)
        check_sizes((o_obs, o_act), info, 1 - args.side, args.vs)
    actors = (act, other) if args.side == 0 else (other, act)
    film = None
    if args.gif:
        from .play import Film

        # PettingZoo's convention: the environment renders itself into RGB arrays.
        kwargs = {**parse_kwargs(args.kwargs), "render_mode": "rgb_array"}
        film = Film(resolve_factory(args.entry, kwargs), args.gif, args.fps)
    r = play(factory, info, actors, args.episodes, args.seed, film=film)
    print(
        f"{r.episodes} episodes of {info.name}: side 0 return {r.returns[0]:+.3f}, "
        f"side 1 return {r.returns[1]:+.3f} ({args.policy} on side {args.side}, {args.vs} on "
        f"side {1 - args.side})"
    )
    if film is not None:
        print(f"wrote {args.gif}: {film.frames} frames")
    return 0


def serve(args: argparse.Namespace) -> int:
    logging.basicConfig(level=args.log_level.upper(), stream=sys.stderr, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    kwargs = parse_kwargs(args.kwargs)
    factory = resolve_factory(args.entry, kwargs)
    info = describe(
        factory,
        args.entry,
        sides=args.sides,
        max_steps=args.max_steps,
        return_bounds=args.return_bounds,
        mirrored=args.mirrored,
        with_state=not args.no_state,
    )
    service = EnvironmentService(factory, info, max_envs=args.max_envs, source=source_id(args.entry, kwargs))
    server = Server(service, args.addr, threads=args.threads)
    shapes = ", ".join(f"{a.name} (side {a.side}, obs {a.obs_dim}, act {a.action_dim})" for a in info.agents)
    logging.getLogger("spac_env_server").info("%s: %s; state %d; %d steps per episode", info.name, shapes, info.state_dim, info.max_steps)
    # The one line on stdout: whoever started the server reads its address from it.
    print(f"listening on {server.addr}", flush=True)

    stopping = threading.Event()

    def stop(_signum: int, _frame: object) -> None:
        stopping.set()

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    # Wake up now and then: a signal handler runs only between the main thread's bytecodes.
    while not stopping.wait(0.2):
        pass
    server.stop(grace=1.0)
    c = server.service.counters
    logging.getLogger("spac_env_server").info("stopped: %d sessions, %d env steps, %d episodes, %d refused, %d faults", c.sessions, c.steps, c.episodes, c.refused, c.faults)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        if args.command == "serve":
            return serve(args)
        if args.command == "play":
            return play_command(args)
        if args.command == "bench":
            return bench_command(args)
    except (SpecError, OSError, ValueError) as e:
        print(f"spac-env-server: error: {e}", file=sys.stderr)
        return 2
    return 1


if __name__ == "__main__":
    sys.exit(main())
