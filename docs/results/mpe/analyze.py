#!/usr/bin/env python3
"""MPE simple_push through the environment protocol (plan: PLAN.md), from the committed raw
outputs alone (`raw/pk-mpe-*.json`, `spac pk ... --json`).

Usage: analyze.py [SEED...]   (default: 600 ... 609)
"""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "common"))
from stats import paired  # noqa: E402

RAW = Path(__file__).resolve().parent / "raw"


def margin(name: str) -> tuple[float, float] | None:
    f = RAW / f"pk-mpe-{name}.json"
    if not f.exists() or f.stat().st_size == 0:
        return None
    r = json.loads(f.read_text())
    return r["margin"], r["margin_ci95"]


def cell(v: tuple[float, float] | None) -> str:
    return "-" if v is None else f"{v[0]:+.2f} ± {v[1]:.2f}"


def wilcoxon_p(d: list[float]) -> float:
    """Exact two-sided Wilcoxon signed-rank p (no ties among |d| assumed; zeros dropped)."""
    d = [x for x in d if x != 0]
    n = len(d)
    if n == 0:
        return 1.0
    ranks = sorted(range(n), key=lambda i: abs(d[i]))
    r = [0] * n
    for k, i in enumerate(ranks):
        r[i] = k + 1
    w = sum(r[i] for i in range(n) if d[i] > 0)
    counts = {0: 1}
    for k in range(1, n + 1):
        nxt: dict[int, int] = {}
        for s, c in counts.items():
            nxt[s] = nxt.get(s, 0) + c
            nxt[s + k] = nxt.get(s + k, 0) + c
        counts = nxt
    total = 2**n
    mean = n * (n + 1) / 4
    extreme = sum(c for s, c in counts.items() if abs(s - mean) >= abs(w - mean))
    return min(1.0, extreme / total)


def main() -> int:
    seeds = sys.argv[1:] or [str(s) for s in range(600, 610)]
    print("| seed | SPAC-DDPG adversary vs random | SPAC-DDPG agent vs random | DDPG adversary vs random "
          "| DDPG agent vs random | SPAC adv. vs DDPG agent | DDPG adv. vs SPAC agent | SPAC's score |")
    print("|---|---|---|---|---|---|---|---|")
    adv, agent, scores = [], [], []
    for s in seeds:
        row = {
            k: margin(f"{a}-{s}-{w}-random")
            for k, (a, w) in {
                "sa": ("spac-ddpg", "final0"),
                "sg": ("spac-ddpg", "final1"),
                "da": ("ddpg", "final0"),
                "dg": ("ddpg", "final1"),
            }.items()
        }
        m1, m2 = margin(f"{s}-spacadv-vs-ddpgagent"), margin(f"{s}-ddpgadv-vs-spacagent")
        score = None if m1 is None or m2 is None else (m1[0] - m2[0]) / 2
        if row["sa"] is not None and row["sg"] is not None:
            adv.append(row["sa"][0])
            agent.append(row["sg"][0])
        if score is not None:
            scores.append(score)
        print(f"| {s} | {cell(row['sa'])} | {cell(row['sg'])} | {cell(row['da'])} | {cell(row['dg'])} "
              f"| {cell(m1)} | {cell(m2)} | {'-' if score is None else f'{score:+.2f}'} |")
    print()
    zeros = lambda xs: [0.0] * len(xs)  # noqa: E731
    print("- " + paired("SPAC-DDPG adversary (side 0) vs random, margin", adv, zeros(adv), "above 0"))
    print("- " + paired("SPAC-DDPG agent (side 1) vs random, margin", agent, zeros(agent), "above 0"))
    print("- " + paired("Fig. 3 on MPE push: SPAC-DDPG's score over self-play DDPG", scores, zeros(scores), "SPAC ahead")
          + f"; Wilcoxon signed-rank p = {wilcoxon_p(scores):.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
