#!/usr/bin/env bash
# Copies the small raw outputs of the champions-pool tennis runs from RESULTS_DIR (default
# /tmp/exp, where `run_pool.sh tennis champions champ SEED` left them) into raw/: the PK JSON
# of each policy, each run's periodic evaluations, its gate decisions and its summary.
set -eu
SRC=${1:-/tmp/exp}
DST=$(dirname "$0")/raw
mkdir -p "$DST"
cp "$SRC"/pk-tennis-champ-*.json "$DST"/ 2>/dev/null || true
for r in "$SRC"/runs/tennis-champ-4??; do
  [ -f "$r/league.db" ] || continue
  n=$(basename "$r")
  # The summary (runs made before summary.txt existed: from the run's stdout log).
  if [ -f "$r/summary.txt" ]; then
    cp "$r/summary.txt" "$DST/$n-summary.txt"
  elif [ -f "$SRC/logs-$n.txt" ]; then
    sed -n '/^finished run/,$p' "$SRC/logs-$n.txt" | grep -v '^\[' > "$DST/$n-summary.txt" || true
  fi
  python3 - "$r" "$DST/$n" <<'PY'
import csv, sqlite3, sys
run, out = sys.argv[1], sys.argv[2]
c = sqlite3.connect(f"file:{run}/league.db?mode=ro", uri=True)
with open(out + "-gate.csv", "w", newline="") as f:
    w = csv.writer(f)
    w.writerow(["sequence", "version", "side", "incumbent", "promoted", "games", "points", "z", "env_steps"])
    w.writerows(c.execute("SELECT sequence, version, side, incumbent, promoted, games, points, round(z, 3), env_steps FROM gate_decisions ORDER BY sequence"))
with open(out + "-opponents.csv", "w", newline="") as f:
    w = csv.writer(f)
    w.writerow(["opponent_kind", "learning_side", "episodes"])
    w.writerows(c.execute("SELECT opponent_kind, learning_side, COUNT(*) FROM results GROUP BY 1, 2 ORDER BY 1, 2"))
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
