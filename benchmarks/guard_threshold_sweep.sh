#!/usr/bin/env bash
# Train and test success of a policy as one guard threshold is moved (nsrl edit + nsrl eval).
# Shows how much of a learned policy's generalization rests on where one threshold sits, and
# whether the training split could have told the thresholds apart.
# Usage: bash benchmarks/guard_threshold_sweep.sh POLICY FROM:TO VALUE [VALUE ...]
#   e.g. bash benchmarks/guard_threshold_sweep.sh runs/car_v3/seed0/policy.json m2:m0 0.57 0.4 0.3
set -euo pipefail
policy=$1 edge=$2
shift 2
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
echo "| $edge threshold | train success | test success |"
echo "|---|---|---|"
for value in "$@"; do
  nsrl edit "$policy" --set-threshold "$edge=$value" --out "$tmp/p.json" > /dev/null
  row="| $value"
  for split in train test; do
    s=$(nsrl eval "$tmp/p.json" --split "$split" --rollouts 1000 --json | python -c "import json, sys; print('%.3f' % json.load(sys.stdin)['success'])")
    row="$row | $s"
  done
  echo "$row |"
done
