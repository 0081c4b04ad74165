#!/usr/bin/env python3
"""The small raw outputs of one `spac train` run directory, for committing.

Usage: run_raw.py RUN_DIR OUT_PREFIX [--opponents]

Writes OUT_PREFIX-gate.csv (the gate's decisions, from league.db), OUT_PREFIX-evals.csv (each
periodic evaluation once, from metrics.csv) and with --opponents OUT_PREFIX-opponents.csv
(episodes per opponent kind and learning side, from league.db's results).
"""

import csv
import sqlite3
import sys


def main() -> int:
    run, out = sys.argv[1], sys.argv[2]
    c = sqlite3.connect(f"file:{run}/league.db?mode=ro", uri=True)
    with open(out + "-gate.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["sequence", "version", "side", "incumbent", "promoted", "games", "points", "z", "env_steps"])
        w.writerows(c.execute(
            "SELECT sequence, version, side, incumbent, promoted, games, points, round(z, 3), "
            "env_steps FROM gate_decisions ORDER BY sequence"
        ))
    if "--opponents" in sys.argv[3:]:
        with open(out + "-opponents.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["opponent_kind", "learning_side", "episodes"])
            w.writerows(c.execute(
                "SELECT opponent_kind, learning_side, COUNT(*) FROM results GROUP BY 1, 2 ORDER BY 1, 2"
            ))
    seen = {}
    for r in csv.DictReader(open(f"{run}/metrics.csv")):
        if r.get("eval_env_steps"):
            seen[r["eval_env_steps"]] = (
                r["eval_side"], r["vs_random_margin"], r["vs_random_ci95"],
                r["vs_scripted_margin"], r["vs_scripted_ci95"],
            )
    with open(out + "-evals.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["eval_env_steps", "eval_side", "vs_random_margin", "vs_random_ci95",
                    "vs_scripted_margin", "vs_scripted_ci95"])
        for k in sorted(seen, key=int):
            w.writerow([k, *seen[k]])
    return 0


if __name__ == "__main__":
    sys.exit(main())
