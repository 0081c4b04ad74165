#!/usr/bin/env python3
"""The no-drift comparison (plan: PLAN.md) from the committed raw outputs alone.

Usage: analyze.py [--recipe champ|anneal|average] [SEED...]   (default: champ; 400 401 402 403
404; the anneal follow-up: --recipe anneal 405 406 407 408 409; the averaged actor: --recipe
average, seeds 410-414, paired within each run: see `average()`)

Per seed, the tennis preset as shipped (self-play, `../champion-gate/raw/`) against the same
preset with a no-drift recipe (`raw/`): `champ`, `--pool champions` (PLAN.md); `anneal`, the
learning rates annealed to 0 over the run (PLAN-anneal.md, tennis-anneal.toml). The share of the run's second-half evaluations (the
leading side vs the scripted player) above 0 and significantly above 0, and `spac pk REF
scripted --episodes 200 --seed 9090` of both final policies, the league's champion and `best`.
Paired differences (recipe − self-play) with a 95% Student t interval over the seeds.
"""

import csv
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "common"))
from stats import paired, wilcoxon_p  # noqa: E402

HERE = Path(__file__).resolve().parent
DEFAULT = HERE.parent / "champion-gate" / "raw"
POOL = HERE / "raw"

def second_half(evals: Path, only: set[int] | None = None) -> tuple[float, float, int] | None:
    """(share > 0, share significantly > 0, evaluations) of the second half of a run (only the
    evaluations at the env steps `only`, where given)."""
    if not evals.exists():
        return None
    rows = [
        (int(r["eval_env_steps"]), float(r["vs_scripted_margin"]), float(r["vs_scripted_ci95"]))
        for r in csv.DictReader(evals.open())
    ]
    rows = [r for r in rows if only is None or r[0] in only]
    if not rows:
        return None
    last = max(k for k, _, _ in rows)
    half = [(m, ci) for k, m, ci in rows if k > last / 2]
    n = len(half)
    return (
        sum(1 for m, _ in half if m > 0) / n,
        sum(1 for m, ci in half if m - ci > 0) / n,
        n,
    )


def steps(evals: Path) -> set[int]:
    return {int(r["eval_env_steps"]) for r in csv.DictReader(evals.open())}


def pk(d: Path, run: str, which: str) -> tuple[float, float] | None:
    f = d / f"pk-{run}-{which}.json"
    if not f.exists() or f.stat().st_size == 0:
        return None
    r = json.loads(f.read_text())
    return r["margin"], r["margin_ci95"]


def cell(v: tuple[float, float] | None) -> str:
    return "-" if v is None else f"{v[0]:+.2f} ± {v[1]:.2f}"


def share(v: tuple[float, float, int] | None) -> str:
    return "-" if v is None else f"{v[0]:.2f} ({v[1]:.2f})"


RECIPES = {"champ": "champions pool", "anneal": "lr annealed to 0"}

# The measures' names, by key.
NAMES = {
    "half": "share of 2nd-half evaluations > 0",
    "signif": "share of 2nd-half evaluations significantly > 0",
    "final0": "final side 0 vs scripted",
    "final1": "final side 1 vs scripted",
    "finals": "mean of both final policies vs scripted",
    "champion": "league's champion vs scripted",
    "best": "best-of-yardstick vs scripted",
}


def average(seeds: list[str]) -> int:
    """The third recipe (PLAN-average.md): per run `tennis-average-<seed>`, its averaged actors
    against its own training actors, paired within the run: the second-half evaluations
    (`-averaged.csv` against `-evals.csv`, the same side, env steps and episode seeds) and the
    final PKs (`avg<k>` against `final<k>`)."""
    seeds = seeds or ["410", "411", "412", "413", "414"]
    print(
        "| tennis seed | actor | 2nd-half evals > 0 (signif.) | final side 0 | final side 1 "
        "| champion | best |"
    )
    print("|---|---|---|---|---|---|---|")
    keys = ["half", "signif", "final0", "final1", "finals"]
    pairs: dict[str, tuple[list[float], list[float]]] = {k: ([], []) for k in keys}
    for s in seeds:
        run = f"tennis-average-{s}"
        te, ae = POOL / f"{run}-evals.csv", POOL / f"{run}-averaged.csv"
        if not te.exists() or not ae.exists():
            continue
        # Only the evaluations both actors had (one is skipped while the last still runs).
        both = steps(te) & steps(ae)
        ht, ha = second_half(te, both), second_half(ae, both)
        if ht is None or ha is None:
            continue
        v = {w: pk(POOL, run, w) for w in ["final0", "final1", "avg0", "avg1", "champion", "best"]}
        print(
            f"| {s} | training | {share(ht)} | {cell(v['final0'])} | {cell(v['final1'])} "
            f"| {cell(v['champion'])} | {cell(v['best'])} |"
        )
        print(f"| {s} | averaged | {share(ha)} | {cell(v['avg0'])} | {cell(v['avg1'])} | | |")
        pairs["half"][0].append(ha[0])
        pairs["half"][1].append(ht[0])
        pairs["signif"][0].append(ha[1])
        pairs["signif"][1].append(ht[1])
        for k in [0, 1]:
            if v[f"avg{k}"] is not None and v[f"final{k}"] is not None:
                pairs[f"final{k}"][0].append(v[f"avg{k}"][0])
                pairs[f"final{k}"][1].append(v[f"final{k}"][0])
        if all(v[w] is not None for w in ["avg0", "avg1", "final0", "final1"]):
            pairs["finals"][0].append((v["avg0"][0] + v["avg1"][0]) / 2)
            pairs["finals"][1].append((v["final0"][0] + v["final1"][0]) / 2)
    print()
    names = NAMES
    for k, (xs, ys) in pairs.items():
        p = wilcoxon_p([x - y for x, y in zip(xs, ys)])
        tail = "" if p is None else f", Wilcoxon p = {p:.3f}"
        print("- " + paired(f"{names[k]}, averaged − training", xs, ys, "averaged ahead") + tail)
    return 0


def main() -> int:
    args = sys.argv[1:]
    tag = "champ"
    if args[:1] == ["--recipe"]:
        tag, args = args[1], args[2:]
    if tag == "average":
        return average(args)
    label = RECIPES[tag]
    seeds = args or ["400", "401", "402", "403", "404"]
    print(
        "| tennis seed | recipe | 2nd-half evals > 0 (signif.) | final side 0 | final side 1 "
        "| champion | best |"
    )
    print("|---|---|---|---|---|---|---|")
    pairs: dict[str, tuple[list[float], list[float]]] = {
        k: ([], []) for k in ["half", "signif", "final0", "final1", "finals", "champion", "best"]
    }
    for s in seeds:
        # Seeds 400-404: the self-play runs of ../champion-gate/; 405 on (the follow-up of
        # PLAN-anneal.md): trained for it, in raw/ as tennis-default-<seed>.
        a = f"tennis-{tag}-{s}"
        base, b = (DEFAULT, f"tennis-{s}") if int(s) < 405 else (POOL, f"tennis-default-{s}")
        ha, hb = second_half(POOL / f"{a}-evals.csv"), second_half(base / f"{b}-evals.csv")
        if ha is None or hb is None:
            continue
        got = {}
        for recipe, d, run, h in [("self-play", base, b, hb), (label, POOL, a, ha)]:
            vals = {w: pk(d, run, w) for w in ["final0", "final1", "champion", "best"]}
            got[recipe] = (h, vals)
            print(
                f"| {s} | {recipe} | {share(h)} | {cell(vals['final0'])} | {cell(vals['final1'])} "
                f"| {cell(vals['champion'])} | {cell(vals['best'])} |"
            )
        (h1, v1), (h0, v0) = got[label], got["self-play"]
        pairs["half"][0].append(h1[0])
        pairs["half"][1].append(h0[0])
        pairs["signif"][0].append(h1[1])
        pairs["signif"][1].append(h0[1])
        for w in ["final0", "final1", "champion", "best"]:
            if v1[w] is not None and v0[w] is not None:
                pairs[w][0].append(v1[w][0])
                pairs[w][1].append(v0[w][0])
        if all(v is not None for v in [v1["final0"], v1["final1"], v0["final0"], v0["final1"]]):
            pairs["finals"][0].append((v1["final0"][0] + v1["final1"][0]) / 2)
            pairs["finals"][1].append((v0["final0"][0] + v0["final1"][0]) / 2)
    print()
    names = NAMES
    for k, (xs, ys) in pairs.items():
        print("- " + paired(f"{names[k]}, {label} − self-play", xs, ys, f"{label} ahead"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
