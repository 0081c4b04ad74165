#!/usr/bin/env python3
"""Paired comparison of an experiment trained by the local loop and the same experiment
trained through the service (`spac experiment --service`), seed by seed.

For every series present in both, and every seed: the row statistic (the PK margin, or the
arm's mean for training-episode series) at the final checkpoint, and its mean over all
checkpoints; then the service − local difference over seeds, mean and Student-t 95% CI
(seeds are independent; checkpoints of one seed are not, so they are averaged, not pooled).

Usage: compare.py LOCAL_DIR SERVICE_DIR   (each holding <preset>/results.csv)"""
import csv, math, os, sys

T95 = [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228]


def band(xs):
    n = len(xs)
    m = sum(xs) / n
    if n < 2:
        return m, float("nan")
    sd = math.sqrt(sum((x - m) ** 2 for x in xs) / (n - 1))
    return m, T95[min(n - 2, len(T95) - 1)] * sd / math.sqrt(n)


def series(path):
    """{series key: {seed: {checkpoint: statistic}}}"""
    out = {}
    with open(path) as f:
        for r in csv.DictReader(f):
            key = (r["panel"], r["series"], r["kind"], r["arm"], r["vs"])
            stat = float(r["margin"] if r["kind"] == "pk" else r["arm_mean"])
            out.setdefault(key, {}).setdefault(int(r["seed"]), {})[int(r["checkpoint"])] = stat
    return out


def fmt(m, ci):
    return f"{m:+.3f} ± {ci:.3f}"


local_dir, service_dir = sys.argv[1], sys.argv[2]
print("| preset | series | seeds | final: local | final: service | final: service − local | "
      "over checkpoints: service − local |")
print("|---|---|---|---|---|---|---|")
for preset in sorted(os.listdir(local_dir)):
    lp = os.path.join(local_dir, preset, "results.csv")
    sp = os.path.join(service_dir, preset, "results.csv")
    if not (os.path.isfile(lp) and os.path.isfile(sp)):
        continue
    lo, sv = series(lp), series(sp)
    for key in sorted(k for k in lo if k in sv):
        seeds = sorted(s for s in lo[key] if s in sv[key])
        last = max(lo[key][seeds[0]])
        fl = [lo[key][s][last] for s in seeds]
        fs = [sv[key][s][last] for s in seeds]
        d_final = [b - a for a, b in zip(fl, fs)]
        mean = lambda d: sum(d.values()) / len(d)
        d_all = [mean(sv[key][s]) - mean(lo[key][s]) for s in seeds]
        label = f"{key[3]} vs {key[4]}" if key[2] == "pk" else f"{key[3]} ({key[2]})"
        print(f"| {preset} | {label} | {len(seeds)} | {fmt(*band(fl))} | {fmt(*band(fs))} | "
              f"{fmt(*band(d_final))} | {fmt(*band(d_all))} |")
