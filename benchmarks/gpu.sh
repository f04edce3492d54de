#!/usr/bin/env bash
# One prepared accelerator check (under 8 minutes on an H100): env steps/s, training steps/s at 4, 40 and
# 400 runs, and the projected wall time of `--preset paper-stats` (40 runs x 1000 episodes). Writes its
# raw figures under $OUT (or ./gpu-out) and prints the tables; put them, with the card's name, in
# benchmarks/RESULTS.md. QUICK=1 shrinks everything for a dry run on a CPU.
set -euo pipefail
cd "$(dirname "$0")/.."
out="${OUT:-gpu-out}"
mkdir -p "$out"
runs="4,40,400"; envs="1024,4096,65536"; steps=64; chunks=3
if [ "${QUICK:-0}" = "1" ]; then runs="4"; envs="64"; steps=8; chunks=1; fi

nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader > "$out/device.txt" 2>/dev/null \
  || echo "no nvidia-smi (CPU dry run)" > "$out/device.txt"
python -c "import jax; print(jax.__version__, jax.devices())" >> "$out/device.txt"
cat "$out/device.txt"

timeout 150 python benchmarks/env_throughput.py --batch-sizes "$envs" --skip-jaxmarl --skip-numpy \
  --repeats 3 2>&1 | tee "$out/env_throughput.txt" | tail -15

timeout 270 python benchmarks/train_throughput.py --runs "$runs" --steps "$steps" --chunks "$chunks" \
  --skip-sb3 --skip-rejax --skip-pieces --json "$out/train_throughput.json" 2>&1 \
  | tee "$out/train_throughput.txt" | tail -20

python - "$out/train_throughput.json" <<'PY' | tee "$out/projection.txt"
import json, sys
results = json.load(open(sys.argv[1]))
# The paper run: 1,188,338 env steps for 4 runs x 1000 episodes (docs/paper_run); paper-stats is 10x that.
steps_per_run = 1_188_338 / 4
for runs, r in sorted(results["jax"].items(), key=lambda kv: int(kv[0])):
    rate = (r.get("ours") or {}).get("per_s_median")
    if rate:
        print(f"{runs} runs: {rate:,.0f} env steps/s; paper-stats (40 runs, {40 * steps_per_run:,.0f} steps) "
              f"projected {40 * steps_per_run / rate / 3600:.2f} h at this rate")
PY
