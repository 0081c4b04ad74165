#!/usr/bin/env python3
"""Tables of docs/results/champion-gate from the raw outputs of its runs (plan: PLAN.md).

Usage: [EXPLOIT_PREFIX=ex240k-] analyze.py RESULTS_DIR GAME SEED...
(RESULTS_DIR holds runs/, pk-*.json, ex-*/)
Prints a Markdown table per game: the league's champion, best-of-yardstick and the final
policies against the scripted player (200 episodes each), the gate's record, the drift of the
periodic evaluations, and the exploitability of the champion and of side 0's final policy.
"""

import csv
import json
import os
import sqlite3
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "common"))
from stats import paired  # noqa: E402


# The exploit runs' directory prefix (`ex-` by default; `ex240k-` for push's larger budget).
PREFIX = os.environ.get("EXPLOIT_PREFIX", "ex-")


def pk(d: Path, run: str, which: str) -> str:
    f = d / f"pk-{run}-{which}.json"
    if not f.exists() or f.stat().st_size == 0:
        return "-"
    r = json.loads(f.read_text())
    return f"{r['margin']:+.2f} ± {r['margin_ci95']:.2f}"


def pk_margin(d: Path, run: str, which: str) -> float | None:
    f = d / f"pk-{run}-{which}.json"
    if not f.exists() or f.stat().st_size == 0:
        return None
    return json.loads(f.read_text())["margin"]


def exploit_margin(d: Path, run: str, which: str) -> float | None:
    f = d / f"{PREFIX}{run}-{which}" / "exploit.json"
    return json.loads(f.read_text())["exploitability"] if f.exists() else None


def exploit(d: Path, run: str, which: str) -> str:
    f = d / f"{PREFIX}{run}-{which}" / "exploit.json"
    if not f.exists():
        return "-"
    r = json.loads(f.read_text())
    return f"{r['exploitability']:+.2f} ± {r['ci95']:.2f}"


def gate(d: Path, run: str) -> str:
    db = d / "runs" / run / "league.db"
    c = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    n, promoted = c.execute("SELECT COUNT(*), SUM(promoted) FROM gate_decisions").fetchone()
    last = c.execute(
        "SELECT version, env_steps FROM gate_decisions WHERE promoted = 1 "
        "ORDER BY sequence DESC LIMIT 1"
    ).fetchone()
    if last is None:
        return f"none of {n}"
    return f"v{last[0]} at {last[1] / 1e6:.2f}M ({promoted} of {n} promoted)"


def drift(d: Path, run: str) -> str:
    rows = list(csv.DictReader(open(d / "runs" / run / "metrics.csv")))
    evals: dict[int, tuple[float, float]] = {}
    for r in rows:
        try:
            at = int(r["eval_env_steps"])
            evals[at] = (float(r["vs_scripted_margin"]), float(r["vs_scripted_ci95"]))
        except (KeyError, ValueError):
            continue
    if not evals:
        return "-"
    last = max(evals)
    second = [v for k, v in evals.items() if k > last / 2]
    above = sum(1 for m, _ in second if m > 0)
    signif = sum(1 for m, ci in second if m - ci > 0)
    return f"{above}/{len(second)} (signif. {signif})"


def main() -> int:
    d, game, seeds = Path(sys.argv[1]), sys.argv[2], sys.argv[3:]
    print(
        f"| {game} seed | champion vs scripted | best vs scripted | final side 0 | final side 1 "
        "| champion (gate) | 2nd-half evaluations > 0 | exploit champion | exploit final 0 |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    cols: dict[str, list[float]] = {"champion": [], "best": [], "final0": [], "final1": []}
    for s in seeds:
        run = f"{game}-{s}"
        if not (d / "runs" / run).exists():
            continue
        for k in cols:
            m = pk_margin(d, run, k)
            if m is not None:
                cols[k].append(m)
        print(
            f"| {s} | {pk(d, run, 'champion')} | {pk(d, run, 'best')} | {pk(d, run, 'final0')} "
            f"| {pk(d, run, 'final1')} | {gate(d, run)} | {drift(d, run)} "
            f"| {exploit(d, run, 'champion')} | {exploit(d, run, 'final0')} |"
        )
    means = " | ".join(
        f"{statistics.mean(v):+.2f} ({sum(1 for x in v if x > 0)}/{len(v)} > 0)" if v else "-"
        for v in cols.values()
    )
    print(f"| mean | {means} | | | | |")
    runs = [f"{game}-{s}" for s in seeds if (d / "runs" / f"{game}-{s}").exists()]
    both = [r for r in runs if pk_margin(d, r, "champion") is not None]
    get = lambda r, k: pk_margin(d, r, k)  # noqa: E731
    print()
    print(
        "- "
        + paired(
            "champion − best vs scripted",
            [get(r, "champion") for r in both],
            [get(r, "best") for r in both],
        )
    )
    print(
        "- "
        + paired(
            "champion − final side 0 vs scripted",
            [get(r, "champion") for r in both],
            [get(r, "final0") for r in both],
        )
    )
    ex = [r for r in runs if exploit_margin(d, r, "champion") is not None]
    ex = [r for r in ex if exploit_margin(d, r, "final0") is not None]
    print(
        "- "
        + paired(
            "exploitability, champion − final side 0",
            [exploit_margin(d, r, "champion") for r in ex],
            [exploit_margin(d, r, "final0") for r in ex],
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
