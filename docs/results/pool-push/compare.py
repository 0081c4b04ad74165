"""Pairs the `latest` and `pfsp` runs of run.sh seed by seed: mean of each arm and the mean
paired difference (pfsp - latest) with a 95% Student-t interval over the 5 seeds."""
import math
import re
import statistics as st

SEEDS = range(100, 105)
T95 = 2.776  # Student t, 4 degrees of freedom


def grab(path):
    t = open(path).read()
    ch = re.search(
        r"champion \(side \d, v\d+\).*?vs random: margin ([-+0-9.]+).*?vs scripted: margin ([-+0-9.]+)",
        t,
        re.S,
    )
    rc = re.search(
        r"re-checked on 50 fresh episodes: vs scripted ([-+0-9.]+).*?vs random ([-+0-9.]+)",
        t,
        re.S,
    )
    rep = int(re.search(r"(\d+) replacements in", t).group(1))
    return [float(ch.group(1)), float(ch.group(2)), float(rc.group(1)), float(rc.group(2)), rep]


NAMES = [
    "champion vs random (50 ep.)",
    "champion vs scripted (50 ep.)",
    "best policy re-checked vs scripted (50 fresh ep.)",
    "best policy re-checked vs random (50 fresh ep.)",
    "replacements",
]
runs = [(grab(f"latest-s{s}.out"), grab(f"pfsp-s{s}.out")) for s in SEEDS]
print("| measure | latest | pfsp | pfsp - latest (95% CI) |")
print("|---|---|---|---|")
for k, name in enumerate(NAMES):
    a = [r[0][k] for r in runs]
    b = [r[1][k] for r in runs]
    d = [y - x for x, y in zip(a, b)]
    ci = T95 * st.stdev(d) / math.sqrt(len(d))
    print(f"| {name} | {st.mean(a):.2f} | {st.mean(b):.2f} | {st.mean(d):+.2f} ± {ci:.2f} |")
