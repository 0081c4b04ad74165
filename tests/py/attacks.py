#!/usr/bin/env python3
"""Issue 14 ("trust at the service boundary") from outside: a Python grpcio client repeats the
attacks of tests/trust.rs against a live league and learner.

Nothing of spac's Rust code is used: the stubs are generated at run time from the .proto files
of the repository (``grpc_tools.protoc``), exactly as a client in another language would do.
The run named by ``--run`` must already be registered by a real learner (so that its versions
are announced to the league) and should have a real worker playing.

Every attack prints one JSON line on stdout::

    {"attack": "...", "code": "FAILED_PRECONDITION", "ok": true, "detail": "..."}

and the script exits with 1 if any attack's expectation failed (2 if it could not even start).

Usage::

    attacks.py --league HOST:PORT --learner HOST:PORT --run RUN_ID \
        --proto-dir DIR --out-dir DIR [--worker-token-file F] [--admin-token-file F]

With ``--worker-token-file`` every attack is made with the worker token (the attacker is a
client holding a valid worker token, the case issue 14 is about); the reads the script checks
its expectations with (Standings, Status) use the admin token when one is given.
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import sys
import threading
import time
from typing import Any, Callable

import grpc
from grpc_tools import protoc

# The worker id every attack claims; the league must count its refusals under this id.
ATTACKER = "py-attacker"

# The standard health protocol (grpc/health/v1/health.proto, the part we call). It is written
# under a directory of our own (`pyatk_health/`) so that the generated module does not shadow
# the `grpc` package; the proto package, hence the service name, is the standard one.
HEALTH_PROTO = """\
syntax = "proto3";
package grpc.health.v1;

message HealthCheckRequest {
  string service = 1;
}

message HealthCheckResponse {
  enum ServingStatus {
    UNKNOWN = 0;
    SERVING = 1;
    NOT_SERVING = 2;
    SERVICE_UNKNOWN = 3;
  }
  ServingStatus status = 1;
}

service Health {
  rpc Check(HealthCheckRequest) returns (HealthCheckResponse);
}
"""

SPAC_PROTOS = ["spac/v1/common.proto", "spac/v1/league.proto", "spac/v1/learner.proto"]
HEALTH_FILE = "pyatk_health/v1/health.proto"

# Deadline of every unary call (a hung service fails the attack instead of the whole script).
CALL_TIMEOUT = 10.0


# --- stubs -------------------------------------------------------------------------------------


def generate_stubs(proto_dir: str, out_dir: str) -> None:
    """Runs protoc (from grpcio-tools) on spac's protos and the health proto into `out_dir`,
    then makes the generated packages importable (`spac.v1.league_pb2`, ...)."""
    os.makedirs(out_dir, exist_ok=True)
    health_src = os.path.join(out_dir, "health-src")
    os.makedirs(os.path.join(health_src, os.path.dirname(HEALTH_FILE)), exist_ok=True)
    with open(os.path.join(health_src, HEALTH_FILE), "w", encoding="utf-8") as f:
        f.write(HEALTH_PROTO)
    # The well-known types shipped with grpcio-tools, in case a proto ever imports one.
    wkt = os.path.join(os.path.dirname(protoc.__file__), "_proto")
    args = [
        "grpc_tools.protoc",
        f"-I{proto_dir}",
        f"-I{health_src}",
        f"-I{wkt}",
        f"--python_out={out_dir}",
        f"--grpc_python_out={out_dir}",
        *SPAC_PROTOS,
        HEALTH_FILE,
    ]
    rc = protoc.main(args)
    if rc != 0:
        raise RuntimeError(f"protoc failed ({rc}): {' '.join(args)}")
    # Regular packages rather than namespace packages, so nothing else named `spac` on the
    # path can take their place.
    for pkg in ["spac", "spac/v1", "pyatk_health", "pyatk_health/v1"]:
        init = os.path.join(out_dir, pkg, "__init__.py")
        if not os.path.exists(init):
            open(init, "w", encoding="utf-8").close()
    sys.path.insert(0, os.path.abspath(out_dir))


# --- reporting ---------------------------------------------------------------------------------


class Report:
    """Prints one JSON line per attack and remembers whether any failed."""

    def __init__(self) -> None:
        self.failed: list[str] = []

    def line(self, attack: str, code: str | None, ok: bool, detail: str, **extra: Any) -> None:
        print(
            json.dumps({"attack": attack, "code": code, "ok": ok, "detail": detail, **extra}),
            flush=True,
        )
        if not ok:
            self.failed.append(attack)

    def run(self, attack: str, fn: Callable[[], tuple[str | None, bool, str]]) -> None:
        """Runs one attack; an exception in the attack itself is a failed expectation too."""
        try:
            code, ok, detail = fn()
        except Exception as e:  # noqa: BLE001 (reported, not swallowed)
            code, ok, detail = None, False, f"the attack raised {type(e).__name__}: {e}"
        self.line(attack, code, ok, detail)


def unary(fn: Callable[..., Any], request: Any, metadata: Any) -> tuple[str, str, Any]:
    """Calls a unary RPC: (status code name, error message or "", response or None)."""
    try:
        response = fn(request, metadata=metadata, timeout=CALL_TIMEOUT)
        return "OK", "", response
    except grpc.RpcError as e:
        return e.code().name, e.details() or "", None


def expect_code(want: str, got: str, message: str) -> tuple[str, bool, str]:
    return got, got == want, f"want {want}: {message}" if message else f"want {want}"


# --- the attacks -------------------------------------------------------------------------------


class Attacks:
    def __init__(self, args: argparse.Namespace) -> None:
        # The generated modules exist only now.
        self.common = importlib.import_module("spac.v1.common_pb2")
        self.league_pb = importlib.import_module("spac.v1.league_pb2")
        self.learner_pb = importlib.import_module("spac.v1.learner_pb2")
        league_grpc = importlib.import_module("spac.v1.league_pb2_grpc")
        learner_grpc = importlib.import_module("spac.v1.learner_pb2_grpc")
        self.health_pb = importlib.import_module("pyatk_health.v1.health_pb2")
        health_grpc = importlib.import_module("pyatk_health.v1.health_pb2_grpc")

        self.run_id: str = args.run
        worker = read_token(args.worker_token_file)
        admin = read_token(args.admin_token_file)
        self.has_worker_token = worker is not None
        # The attacker holds the worker token (or, without one, whatever it was given).
        self.attacker_md = bearer(worker if worker is not None else admin)
        # Reads that check the outcome: the operator's token when there is one.
        self.observer_md = bearer(admin if admin is not None else worker)

        self.league_ch = grpc.insecure_channel(args.league)
        self.learner_ch = grpc.insecure_channel(args.learner)
        # The idle streams of attack h get a connection of their own (a separate subchannel
        # pool): health and status are then asked the way another client would ask them.
        self.stream_ch = grpc.insecure_channel(
            args.learner, options=[("grpc.use_local_subchannel_pool", 1)]
        )
        self.league = league_grpc.LeagueStub(self.league_ch)
        self.learner = learner_grpc.LearnerStub(self.learner_ch)
        self.stream_learner = learner_grpc.LearnerStub(self.stream_ch)
        self.learner_health = health_grpc.HealthStub(self.learner_ch)
        for name, ch in [("league", self.league_ch), ("learner", self.learner_ch)]:
            try:
                grpc.channel_ready_future(ch).result(timeout=CALL_TIMEOUT)
            except grpc.FutureTimeoutError:
                raise RuntimeError(f"cannot connect to the {name}") from None
        self.next_report_id = 1

    # -- helpers --

    def status(self) -> Any:
        """The learner's Status (raises on error)."""
        return self.learner.Status(
            self.learner_pb.LearnerStatusRequest(run_id=self.run_id),
            metadata=self.observer_md,
            timeout=CALL_TIMEOUT,
        )

    def versions(self) -> list[int]:
        """The run's current policy versions (side 0, side 1), announced by its learner."""
        v = list(self.status().policy_versions)
        if len(v) != 2:
            raise RuntimeError(f"the learner reports {len(v)} policy versions: {v}")
        return v

    def health(self, timeout: float) -> tuple[str, float]:
        """Health of spac.v1.Learner: (SERVING/NOT_SERVING/... or the error code, seconds)."""
        t0 = time.monotonic()
        try:
            r = self.learner_health.Check(
                self.health_pb.HealthCheckRequest(service="spac.v1.Learner"), timeout=timeout
            )
            name = self.health_pb.HealthCheckResponse.ServingStatus.Name(r.status)
        except grpc.RpcError as e:
            name = e.code().name
        return name, time.monotonic() - t0

    def report(self, returns: list[float], versions: list[int], events: Any = None) -> tuple[str, str]:
        """ReportResult as the attacker: (code name, message)."""
        req = self.league_pb.ReportResultRequest(
            run_id=self.run_id,
            worker_id=ATTACKER,
            report_id=self.next_report_id,
            returns=returns,
            versions=versions,
            length=25,
            events=events,
        )
        self.next_report_id += 1
        code, msg, _ = unary(self.league.ReportResult, req, self.attacker_md)
        return code, msg

    # -- a to e: lies in ReportResult --

    def unpublished_versions(self) -> tuple[str, bool, str]:
        """a. Versions nobody published (returns within every game's bounds)."""
        code, msg = self.report([0.0, 0.0], [1_000_000, 1_000_001])
        return expect_code("FAILED_PRECONDITION", code, msg)

    def implausible_returns(self) -> tuple[str, bool, str]:
        """b. Returns far outside the game's bounds, with versions the learner did hand out."""
        v = self.versions()
        code, msg = self.report([1e9, -1e9], v)
        return expect_code("INVALID_ARGUMENT", code, f"versions {v}: {msg}")

    def largest_version(self) -> tuple[str, bool, str]:
        """c. The largest version SQLite can hold next to a real one."""
        v = self.versions()
        code, msg = self.report([0.0, 0.0], [2**63 - 1, v[1]])
        return expect_code("FAILED_PRECONDITION", code, msg)

    def huge_events(self) -> tuple[str, bool, str]:
        """d. GameEvents with 100,000 hit counters (a side has one)."""
        v = self.versions()
        events = self.common.GameEvents(hits=[1] * 100_000)
        code, msg = self.report([0.0, 0.0], v, events)
        return expect_code("INVALID_ARGUMENT", code, msg[:300])

    def nan_return(self) -> tuple[str, bool, str]:
        """e. A NaN return (compares false with every bound)."""
        v = self.versions()
        code, msg = self.report([math.nan, 0.0], v)
        return expect_code("INVALID_ARGUMENT", code, msg)

    # -- f: what the league tells the operator --

    def standings(self) -> Any:
        """The run's Standings with the default page sizes (raises on error)."""
        return self.league.Standings(
            self.league_pb.StandingsRequest(run_id=self.run_id),
            metadata=self.observer_md,
            timeout=CALL_TIMEOUT,
        )

    def refusals_of_attacker(self, st: Any) -> tuple[int, str]:
        """The attacker's refusal count in a Standings answer, and the last reason."""
        mine = [r for r in st.refused_by_worker if r.worker_id == ATTACKER]
        return (mine[0].count, mine[0].last_reason) if mine else (0, "")

    def baseline(self) -> None:
        """Refusals before the attacks (a rerun against the same league starts above 0)."""
        st = self.standings()
        self.refused_before = st.refused_reports
        self.attacker_before, _ = self.refusals_of_attacker(st)

    def refusals_are_counted(self) -> tuple[str, bool, str]:
        """f. Standings counts the five refusals of a to e, under the attacker's id, and its
        default pages are bounded."""
        st = self.standings()
        count, reason = self.refusals_of_attacker(st)
        problems = []
        if st.refused_reports < max(5, self.refused_before + 5):
            problems.append(
                f"refused_reports {self.refused_before} -> {st.refused_reports} (want +5 at least)"
            )
        # Exactly five: the attacker sent nothing else to the league meanwhile.
        if count < 5 or count != self.attacker_before + 5:
            problems.append(
                f"{ATTACKER} listed with {self.attacker_before} -> {count} refusals (want +5)"
            )
        if len(st.ratings) > 50:
            problems.append(f"{len(st.ratings)} ratings in a default page (> 50)")
        if len(st.history) > 20:
            problems.append(f"{len(st.history)} history entries in a default page (> 20)")
        others = ", ".join(
            f"{r.worker_id}: {r.count}" for r in st.refused_by_worker if r.worker_id != ATTACKER
        )
        detail = (
            f"refused_reports {self.refused_before} -> {st.refused_reports}; {ATTACKER} "
            f"{self.attacker_before} -> {count} (last: {reason!r}); other workers' refusals: "
            f"[{others}]; episodes {st.episodes}; default page: {len(st.ratings)} of "
            f"{st.total_ratings} ratings, {len(st.history)} of {st.total_replacements} "
            f"replacements"
        )
        if problems:
            detail = "; ".join(problems) + " -- " + detail
        return "OK", not problems, detail

    # -- g, h: the learner --

    def no_session(self) -> tuple[str, bool, str]:
        """g. PushTransitions without a session: refused with a reason, the learner healthy."""
        batch = self.learner_pb.TransitionBatch(
            run_id=self.run_id,
            worker_id=ATTACKER,
            sequence=1,
            policy_versions=self.versions(),
            envs=4,
            steps=1,
            # Garbage columns: the batch must be refused for its session before they matter.
            obs=b"\xff" * 13,
            rewards=b"\x00" * 3,
            session="",
        )
        code, msg, ack = unary(self.learner.PushTransitions, batch, self.attacker_md)
        if code == "OK":
            refused, why = not ack.accepted, ack.message
            how = f"BatchAck accepted={ack.accepted} code={ack.code}"
        else:
            refused, why, how = True, msg, f"gRPC {code}"
        health, took = self.health(timeout=CALL_TIMEOUT)
        ok = refused and "session" in why and health == "SERVING"
        detail = f"{how}: {why!r}; health afterwards {health} in {took * 1000:.0f} ms"
        return code, ok, detail

    def idle_streams(self) -> tuple[str, bool, str]:
        """h. 50 StreamTransitions that never send: not workers, and health still answers."""
        n = 50
        before = self.status().connected_workers
        stop = threading.Event()

        def nothing():
            # A request iterator that blocks (in grpcio's sending thread) until told to end;
            # then the stream half-closes without having sent a batch.
            stop.wait()
            return
            yield  # never reached: only makes this function a generator

        calls = []
        try:
            for _ in range(n):
                calls.append(
                    self.stream_learner.StreamTransitions(nothing(), metadata=self.attacker_md)
                )
            # Let the learner see them all.
            time.sleep(1.0)
            ended = [c for c in calls if c.done()]
            during = self.status().connected_workers
            health, took = self.health(timeout=1.0)
        finally:
            stop.set()
            for c in calls:
                c.cancel()
        problems = []
        if ended:
            c = ended[0]
            problems.append(f"{len(ended)} of {n} streams ended early ({c.code().name}: {c.details()})")
        if during > before:
            problems.append(f"connected_workers {before} -> {during}: idle streams counted")
        if health != "SERVING" or took > 1.0:
            problems.append(f"health {health} after {took:.2f} s (want SERVING within 1 s)")
        after_health, _ = self.health(timeout=CALL_TIMEOUT)
        detail = (
            f"{n} idle streams: connected_workers {before} before, {during} while open; health "
            f"{health} in {took * 1000:.0f} ms; after closing them {after_health}"
        )
        if after_health != "SERVING":
            problems.append(f"health {after_health} after the streams closed")
        if problems:
            detail = "; ".join(problems) + " -- " + detail
        return "OK", not problems, detail

    # -- i: an admin RPC with the worker token --

    def announce_with_worker_token(self) -> tuple[str, bool, str]:
        """i. AnnounceVersions (admin) with the worker token."""
        req = self.league_pb.AnnounceVersionsRequest(
            run_id=self.run_id,
            versions=[self.league_pb.AnnouncedVersion(version=1_000_000, side=self.common.SIDE_ZERO)],
        )
        code, msg, resp = unary(self.league.AnnounceVersions, req, self.attacker_md)
        if code == "OK":
            msg = f"accepted, added {resp.added}"
        return expect_code("PERMISSION_DENIED", code, msg)


def read_token(path: str | None) -> str | None:
    """The first line of a token file (None without a file)."""
    if path is None:
        return None
    with open(path, encoding="utf-8") as f:
        return f.readline().strip()


def bearer(token: str | None) -> list[tuple[str, str]] | None:
    return [("authorization", f"Bearer {token}")] if token else None


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--league", required=True, help="league HOST:PORT")
    p.add_argument("--learner", required=True, help="learner HOST:PORT")
    p.add_argument("--run", required=True, help="run id (registered by a real learner)")
    p.add_argument("--proto-dir", required=True, help="directory holding spac/v1/*.proto")
    p.add_argument("--out-dir", required=True, help="where the generated stubs go")
    p.add_argument("--worker-token-file", help="send this worker token (first line)")
    p.add_argument("--admin-token-file", help="send this admin token on the checking reads")
    args = p.parse_args()

    try:
        generate_stubs(args.proto_dir, args.out_dir)
        attacks = Attacks(args)
        attacks.baseline()
    except grpc.RpcError as e:
        print(f"attacks.py: cannot start: {e.code().name}: {e.details()}", file=sys.stderr)
        return 2
    except Exception as e:  # noqa: BLE001
        print(f"attacks.py: cannot start: {type(e).__name__}: {e}", file=sys.stderr)
        return 2

    report = Report()
    report.run("a: ReportResult with versions nobody published", attacks.unpublished_versions)
    report.run("b: ReportResult with returns [1e9, -1e9]", attacks.implausible_returns)
    report.run("c: ReportResult with version 2^63-1", attacks.largest_version)
    report.run("d: ReportResult with 100000 hit counters", attacks.huge_events)
    report.run("e: ReportResult with a NaN return", attacks.nan_return)
    report.run("f: Standings counts the refusals", attacks.refusals_are_counted)
    report.run("g: PushTransitions without a session", attacks.no_session)
    report.run("h: 50 idle StreamTransitions", attacks.idle_streams)
    if attacks.has_worker_token:
        report.run("i: AnnounceVersions with the worker token", attacks.announce_with_worker_token)
    else:
        report.line(
            "i: AnnounceVersions with the worker token",
            None,
            True,
            "skipped: no --worker-token-file given",
            skipped=True,
        )

    if report.failed:
        print(f"attacks.py: {len(report.failed)} expectation(s) failed: {report.failed}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
