#!/usr/bin/env bash
# Adaptive teaching whose guards may read only some features (by index into the env's
# feature names), e.g. the swimmer's joint angles: 1,2,3 (BENCHMARKS.md, issue 4, session 10).
# Until session 16 this patched a copy of nsrl.learn.guards; the library now has the option
# (`nsrl train --guard-features NAMES`), and this maps the indices to names and calls it.
#
# Usage: bash benchmarks/experiments/restricted_guard_features.sh ENV FEATURES SEED OUT [nsrl train flags…]
set -euo pipefail
env_name=$1 features=$2 seed=$3 out=$4
shift 4
names=$(python - "$env_name" "$features" <<'PY'
import sys
from nsrl.envs import make
names = make(sys.argv[1]).feature_names
print(",".join(names[int(i)] for i in sys.argv[2].split(",")))
PY
)
nsrl train "$env_name" --seed "$seed" --out "$out" --guard-features "$names" "$@"
