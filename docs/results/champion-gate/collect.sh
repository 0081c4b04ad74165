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
  case $n in *-champ-*) continue;; esac  # the no-drift runs: ../no-drift/collect.sh
  python3 "$(dirname "$0")/../common/run_raw.py" "$r" "$DST/$n"
done
ls "$DST" | wc -l
