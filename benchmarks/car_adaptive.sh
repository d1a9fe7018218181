#!/usr/bin/env bash
# Adaptive teaching on the car: three seeds and the no-adaptation ablation (issue 3).
# Usage: bash benchmarks/car_adaptive.sh [OUTDIR]   (default runs/car)
set -euo pipefail
out=${1:-runs/car}
mkdir -p "$out"
for seed in 0 1 2; do
  /usr/bin/time -f "%e s wall" -o "$out/seed$seed.time" nsrl train car --seed "$seed" --out "$out/seed$seed" --quiet > "$out/seed$seed.log"
done
for seed in 0 1 2; do
  /usr/bin/time -f "%e s wall" -o "$out/noadapt$seed.time" nsrl train car --seed "$seed" --no-adapt --out "$out/noadapt$seed" --quiet > "$out/noadapt$seed.log"
done
python - "$out" <<'PY'
import json, sys, pathlib
out = pathlib.Path(sys.argv[1])
print("| run | iterations | learn s | teacher s | student s | train success | test success |")
print("|---|---|---|---|---|---|---|")
for d in sorted(out.glob("*/eval.json")):
    r = json.loads(d.read_text())
    print(f"| {d.parent.name} | {r['iterations']} | {r['learn_seconds']:.1f} | {r['seconds']['teacher']:.1f} | "
          f"{r['seconds']['student']:.1f} | {r['train']['success']:.3f} | {r['test']['success']:.3f} |")
PY
