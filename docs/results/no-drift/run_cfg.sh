#!/usr/bin/env bash
# One tennis run of a recipe and the PKs of its policies against the scripted player.
# Usage: run_cfg.sh CONFIG TAG SEED [RESULTS_DIR [SPAC]]
#   CONFIG  a `spac train` config (e.g. tennis-average.toml, relative to this directory)
#   TAG     the recipe's tag in file names (`anneal`, `average`)
#   SEED    the run's seed
# Writes RESULTS_DIR (default /tmp/exp)/runs/tennis-TAG-SEED (the run), logs-tennis-TAG-SEED.txt
# and pk-tennis-TAG-SEED-<policy>.json for champion, best, final0, final1 and, where the run saved
# averaged actors, avg0 and avg1 (`spac pk REF scripted --episodes 200 --seed 9090 --json`).
# A run that already finished is not trained again; `collect.sh RESULTS_DIR TAG` copies the
# small outputs into raw/.
set -eu
HERE=$(cd "$(dirname "$0")" && pwd)
CFG=$1 TAG=$2 SEED=$3
OUT=${4:-/tmp/exp}
SPAC=${5:-spac}
case $CFG in /*) ;; *) CFG=$HERE/$CFG ;; esac
ID=tennis-$TAG-$SEED
RUN=$OUT/runs/$ID
mkdir -p "$OUT/runs"
if [ ! -f "$RUN/summary.txt" ]; then
  if [ -d "$RUN" ]; then
    "$SPAC" train --resume "$RUN" --no-progress >> "$OUT/logs-$ID.txt" 2>&1
  else
    "$SPAC" train --config "$CFG" --seed "$SEED" --run-id "$ID" --runs-dir "$OUT/runs" \
      --no-progress > "$OUT/logs-$ID.txt" 2>&1
  fi
fi
pk() {
  local name=$1 ref=$2
  [ -f "$OUT/pk-$ID-$name.json" ] && return 0
  "$SPAC" pk "$ref" scripted --episodes 200 --seed 9090 --json > "$OUT/pk-$ID-$name.json.tmp"
  mv "$OUT/pk-$ID-$name.json.tmp" "$OUT/pk-$ID-$name.json"
}
pk champion "$RUN:champion"
pk best "$RUN/policies/best.safetensors"
pk final0 "$RUN/policies/side0.safetensors"
pk final1 "$RUN/policies/side1.safetensors"
for k in 0 1; do
  f=$RUN/policies/averaged-side$k.safetensors
  if [ -f "$f" ]; then pk avg$k "$f"; fi
done
