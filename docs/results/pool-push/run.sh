#!/bin/bash
# The paper's rule vs a PFSP pool with scripted and random anchors on push (the `push` preset,
# 60k env steps, 2 workers), evaluation seeds 100-104 fixed before any run; no pool parameter was
# tuned (size 8, latest ratio 0.5, squared weighting, anchors 0.2 chosen up front).
# Each run's summary (the champion's and the best policy's evaluations) is saved as <arm>-s<seed>.out;
# compare.py pairs them seed by seed.
set -e
SPAC=${SPAC:-spac}
OUT=${OUT:-runs-pool-push}
for seed in 100 101 102 103 104; do
  for arm in latest pfsp; do
    if [ $arm = latest ]; then P=latest; else P="pfsp:squared:8:0.5+scripted+random@0.2"; fi
    SPAC_LOG=warn $SPAC train --config push --pool "$P" --seed $seed --workers 2 \
      --runs-dir "$OUT" --run-id $arm-s$seed --no-progress > $arm-s$seed.out 2>&1
  done
done
python3 compare.py
