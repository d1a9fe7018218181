#!/usr/bin/env bash
# Adaptive teaching whose guards may read only some features (by index into the env's
# feature names), e.g. the swimmer's joint angles: 1,2,3 (BENCHMARKS.md, issue 4, session 10).
# The library has no such option; this patches the two feature loops of a temporary copy of
# nsrl.learn.guards and runs `nsrl train` on it.
#
# Usage: bash benchmarks/experiments/restricted_guard_features.sh ENV FEATURES SEED OUT [nsrl train flags…]
set -euo pipefail
env_name=$1 features=$2 seed=$3 out=$4
shift 4
root=$(cd "$(dirname "$0")/../.." && pwd)
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
cp -r "$root/src/nsrl" "$tmp/nsrl"
python - "$tmp/nsrl/learn/guards.py" "$features" <<'PY'
import sys
path, features = sys.argv[1], sys.argv[2]
text = open(path).read()
allowed = f"[{features}]"
for old in ("            for f in range(n_feat):\n                thresholds",
            "    for f in range(n_feat):\n        x = first_features"):
    assert old in text, "guards.py changed; update this experiment"
    text = text.replace(old, old.replace("range(n_feat)", allowed))
open(path, "w").write(text)
PY
PYTHONPATH="$tmp" nsrl train "$env_name" --seed "$seed" --out "$out" "$@"
