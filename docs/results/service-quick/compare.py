#!/usr/bin/env python3
"""Paired comparison of the quick presets trained through the service (`--service`) with
the local loop's committed baseline: for every (series, seed, checkpoint) row present in
both, service minus local of the row's statistic (the PK margin, or the arm's mean for
training-episode series). Usage: compare.py LOCAL_DIR SERVICE_DIR (each holding
<preset>/results.csv)."""
import csv, math, os, sys

T95 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306,
       9: 2.262, 10: 2.228, 11: 2.201, 12: 2.179, 15: 2.131, 20: 2.086, 30: 2.042}

def t95(df):
    return T95.get(df) or T95[min(T95, key=lambda k: abs(k - df))]

def rows(path):
    out = {}
    with open(path) as f:
        for r in csv.DictReader(f):
            key = (r["panel"], r["series"], r["kind"], r["arm"], r["vs"], r["seed"], r["checkpoint"])
            stat = r["margin"] if r["kind"] == "pk" else r["arm_mean"]
            out[key] = float(stat)
    return out

def band(xs):
    n = len(xs)
    m = sum(xs) / n
    if n < 2:
        return m, float("nan")
    sd = math.sqrt(sum((x - m) ** 2 for x in xs) / (n - 1))
    return m, t95(n - 1) * sd / math.sqrt(n)

local_dir, service_dir = sys.argv[1], sys.argv[2]
print("| preset | series | rows | local mean | service mean | service − local (95% CI) | final checkpoint: local / service |")
print("|---|---|---|---|---|---|---|")
for preset in sorted(os.listdir(local_dir)):
    lp = os.path.join(local_dir, preset, "results.csv")
    sp = os.path.join(service_dir, preset, "results.csv")
    if not (os.path.isfile(lp) and os.path.isfile(sp)):
        continue
    lo, sv = rows(lp), rows(sp)
    series = sorted({k[:5] for k in lo if k in sv})
    for s in series:
        keys = sorted(k for k in lo if k[:5] == s and k in sv)
        d = [sv[k] - lo[k] for k in keys]
        m, ci = band(d)
        last = max(int(k[6]) for k in keys)
        fl = [lo[k] for k in keys if int(k[6]) == last]
        fs = [sv[k] for k in keys if int(k[6]) == last]
        label = f"{s[3]} vs {s[4]}" if s[2] == "pk" else f"{s[3]} {s[2]}"
        print(f"| {preset} | {label} | {len(keys)} | {sum(lo[k] for k in keys)/len(keys):.3f} | "
              f"{sum(sv[k] for k in keys)/len(keys):.3f} | {m:+.3f} ± {ci:.3f} | "
              f"{sum(fl)/len(fl):.3f} / {sum(fs)/len(fs):.3f} |")
