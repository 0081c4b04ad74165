#!/usr/bin/env bash
# Copies the small raw outputs of one recipe's tennis runs from RESULTS_DIR (default /tmp/exp)
# into raw/: the PK JSON of each policy, each run's periodic evaluations, its gate decisions and
# its summary. TAG: `champ` (`run_pool.sh tennis champions champ SEED`, the default) or
# `anneal` (`run_cfg.sh tennis-anneal.toml anneal SEED`) or `average` (`run_cfg.sh
# tennis-average.toml average SEED`, whose runs also write averaged.csv: the averaged actor's
# evaluations, copied as -averaged.csv).
# Usage: collect.sh [RESULTS_DIR [TAG]]
set -eu
SRC=${1:-/tmp/exp}
TAG=${2:-champ}
DST=$(dirname "$0")/raw
mkdir -p "$DST"
cp "$SRC"/pk-tennis-$TAG-*.json "$DST"/ 2>/dev/null || true
for r in "$SRC"/runs/tennis-$TAG-4??; do
  [ -f "$r/league.db" ] || continue
  n=$(basename "$r")
  # The summary (runs made before summary.txt existed: from the run's stdout log).
  if [ -f "$r/summary.txt" ]; then
    cp "$r/summary.txt" "$DST/$n-summary.txt"
  elif [ -f "$SRC/logs-$n.txt" ]; then
    sed -n '/^finished run/,$p' "$SRC/logs-$n.txt" | grep -v '^\[' > "$DST/$n-summary.txt" || true
  fi
  python3 "$(dirname "$0")/../common/run_raw.py" "$r" "$DST/$n" --opponents
  if [ -f "$r/averaged.csv" ]; then cp "$r/averaged.csv" "$DST/$n-averaged.csv"; fi
done
ls "$DST" | wc -l
