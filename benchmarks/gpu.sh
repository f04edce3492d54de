#!/usr/bin/env bash
# One prepared accelerator check (under 8 minutes on an H100): env steps/s, training steps/s at 4, 40 and
# 400 runs, and the projected wall time of `--preset paper-stats` (40 runs x 1000 episodes). Writes its
# raw figures under $OUT (or ./gpu-out) and prints the tables; put them, with the card's name, in
# benchmarks/RESULTS.md. QUICK=1 is a dry run of the script on a CPU: both benchmarks in their --quick mode
# (tiny sizes, seconds), the same steps and outputs.
set -euo pipefail
cd "$(dirname "$0")/.."
out="${OUT:-gpu-out}"
mkdir -p "$out"
runs="4,40,400"; envs="1024,4096,65536"; steps=64; chunks=3; quick=()
if [ "${QUICK:-0}" = "1" ]; then runs="4"; envs="8"; steps=8; chunks=1; quick=(--quick); fi

nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader > "$out/device.txt" 2>/dev/null \
  || echo "no nvidia-smi (CPU dry run)" > "$out/device.txt"
python -c "import jax; print(jax.__version__, jax.devices())" >> "$out/device.txt"
cat "$out/device.txt"

timeout 150 python benchmarks/env_throughput.py "${quick[@]}" --batch-sizes "$envs" --skip-jaxmarl --skip-numpy \
  --repeats 3 2>&1 | tee "$out/env_throughput.txt" | tail -15

timeout 270 python benchmarks/train_throughput.py "${quick[@]}" --runs "$runs" --steps "$steps" --chunks "$chunks" \
  --skip-sb3 --skip-rejax --skip-pieces --json "$out/train_throughput.json" 2>&1 \
  | tee "$out/train_throughput.txt" | tail -20

python - "$out/train_throughput.json" <<'PY' | tee "$out/projection.txt"
import json, sys
sys.path.insert(0, "benchmarks")
from workers_throughput import PAPER_RUN_STEPS  # the 4-run paper run's env steps; paper-stats is 10x that

results = json.load(open(sys.argv[1]))
steps_per_run = PAPER_RUN_STEPS / 4
for runs, r in sorted(results["jax"].items(), key=lambda kv: int(kv[0])):
    rate = (r.get("ours") or {}).get("per_s_median")
    if rate:
        print(f"{runs} runs: {rate:,.0f} env steps/s; paper-stats (40 runs, {40 * steps_per_run:,.0f} steps) "
              f"projected {40 * steps_per_run / rate / 3600:.2f} h at this rate")
PY
