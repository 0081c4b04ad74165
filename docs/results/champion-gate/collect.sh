#!/usr/bin/env bash
# Copies the small raw outputs of the champion-gate runs from RESULTS_DIR (default /tmp/exp)
# into raw/: PK and exploit JSON, exploit curves, each run's gate decisions and evaluations.
set -eu
SRC=${1:-/tmp/exp}
DST=$(dirname "$0")/raw
mkdir -p "$DST"
cp "$SRC"/pk-*.json "$DST"/ 2>/dev/null || true
for d in "$SRC"/ex-*/ "$SRC"/ex240k-*/; do
  [ -f "$d/exploit.json" ] || continue
  n=$(basename "$d")
  cp "$d/exploit.json" "$DST/$n.json"
  cp "$d/curve.csv" "$DST/$n.csv"
done
for r in "$SRC"/runs/*-4??; do
  [ -f "$r/league.db" ] || continue
  n=$(basename "$r")
  python3 - "$r" "$DST/$n" <<'PY'
import csv, sqlite3, sys
run, out = sys.argv[1], sys.argv[2]
c = sqlite3.connect(f"file:{run}/league.db?mode=ro", uri=True)
with open(out + "-gate.csv", "w", newline="") as f:
    w = csv.writer(f)
    w.writerow(["sequence", "version", "side", "incumbent", "promoted", "games", "points", "z", "env_steps"])
    w.writerows(c.execute("SELECT sequence, version, side, incumbent, promoted, games, points, round(z, 3), env_steps FROM gate_decisions ORDER BY sequence"))
rows = list(csv.DictReader(open(f"{run}/metrics.csv")))
seen = {}
for r in rows:
    if r.get("eval_env_steps"):
        seen[r["eval_env_steps"]] = (r["eval_side"], r["vs_random_margin"], r["vs_random_ci95"], r["vs_scripted_margin"], r["vs_scripted_ci95"])
with open(out + "-evals.csv", "w", newline="") as f:
    w = csv.writer(f)
    w.writerow(["eval_env_steps", "eval_side", "vs_random_margin", "vs_random_ci95", "vs_scripted_margin", "vs_scripted_ci95"])
    for k in sorted(seen, key=int):
        w.writerow([k, *seen[k]])
PY
done
ls "$DST" | wc -l
