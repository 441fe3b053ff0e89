#!/usr/bin/env bash
# The GPU check: on a machine with a CUDA GPU, the device subset of the tests
# (PIRL_TEST_DEVICE=cuda pytest -m device) and `python -m pirl.bench --device cuda` (the
# env at large batches and a population's training against the randn floor on the GPU,
# and the same on the CPU), written to gpu_check.log and gpu_check.json in the directory
# given as $1, else $PIRL_GPU_CHECK_DIR, else $OUT, else outputs/gpu_check. Each step has
# its own timeout, so that the whole check ends within 5 minutes on one GPU. Without
# CUDA it prints one line saying why and exits 0.
#
# It installs nothing: run it where the README's first line has run. On Linux x86_64,
# `pip install torch==2.13.0` from PyPI is torch's CUDA build (it pulls the nvidia-*
# wheels); a CPU-only torch (a `+cpu` version, from the CPU wheel index) sees no GPU:
# `pip install --force-reinstall torch==2.13.0` from PyPI replaces it.
#
# Usage: bash .ci/gpu_check.sh [out_dir]      (PYTHON=... to choose the interpreter)
set -uo pipefail
cd "$(dirname "$0")/.."
py=${PYTHON:-python}

reason=$("$py" - <<'EOF'
import torch

if torch.version.cuda is None:
    print(f"gpu_check: skipped, torch {torch.__version__} is a CPU-only build (no CUDA)")
elif not torch.cuda.is_available():
    print(f"gpu_check: skipped, torch {torch.__version__} (CUDA {torch.version.cuda}) sees no GPU")
EOF
) || { echo "gpu_check: skipped, $py cannot import torch"; exit 0; }
if [ -n "$reason" ]; then
  echo "$reason"
  exit 0
fi

out=${1:-${PIRL_GPU_CHECK_DIR:-${OUT:-outputs/gpu_check}}}
mkdir -p "$out"
log="$out/gpu_check.log"
: >"$log"
started=$(date +%s)

step() {  # step <name> <timeout s> <command...>: run it, log its output, record its status and seconds
  local name=$1 limit=$2 t0 rc
  shift 2
  t0=$(date +%s)
  echo "== $name (timeout ${limit}s): $*" | tee -a "$log"
  timeout --kill-after=10 "$limit" "$@" 2>&1 | tee -a "$log"
  rc=${PIPESTATUS[0]}
  echo "== $name: exit $rc after $(($(date +%s) - t0)) s" | tee -a "$log"
  echo "$name $rc $(($(date +%s) - t0))" >>"$out/steps.txt"
}

: >"$out/steps.txt"
step machine 20 bash -c "nvidia-smi -L 2>/dev/null; $py -c 'import torch; print(torch.__version__, torch.version.cuda, torch.cuda.get_device_name(0))'"
step tests 130 env PIRL_TEST_DEVICE=cuda "$py" -m pytest -m device -q -p no:cacheprovider -p no:xdist \
  --junitxml="$out/device_tests.xml"
step bench 110 bash -c "$py -m pirl.bench --device cuda --min-time 0.2 --json > '$out/bench.json'"

"$py" - "$out" "$started" <<'EOF' 2>&1 | tee -a "$log"
"""gpu_check.json: the machine, each step's exit status and seconds, the tests' counts
(from the JUnit XML) and the bench's JSON, written atomically; the bench's table to the log."""
import json
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import torch

from pirl.bench_device import format_device_table
from pirl.io import atomic_write_bytes

out, started = Path(sys.argv[1]), int(sys.argv[2])
steps = {}
for line in (out / "steps.txt").read_text().splitlines():
    name, rc, seconds = line.split()
    steps[name] = {"exit": int(rc), "seconds": int(seconds), "timed_out": int(rc) in (124, 137)}
result = {
    "device": torch.cuda.get_device_name(0),
    "torch_version": torch.__version__,
    "cuda": torch.version.cuda,
    "steps": steps,
    "seconds": int(time.time()) - started,
}
junit = out / "device_tests.xml"
if junit.is_file():
    suite = ET.parse(junit).getroot()
    suite = suite if suite.tag == "testsuite" else suite.find("testsuite")
    counts = {key: int(suite.get(key, 0)) for key in ("tests", "failures", "errors", "skipped")}
    result["tests"] = counts | {"seconds": float(suite.get("time", 0.0))}
try:
    result["bench"] = json.loads((out / "bench.json").read_text())
    print(format_device_table(result["bench"]))
except (OSError, ValueError):
    result["bench"] = None
result["passed"] = all(s["exit"] == 0 for s in steps.values())
atomic_write_bytes(out / "gpu_check.json", (json.dumps(result, indent=2) + "\n").encode())
print(f"gpu_check: {'passed' if result['passed'] else 'FAILED'} in {result['seconds']} s, {out / 'gpu_check.json'}")
sys.exit(0 if result["passed"] else 1)
EOF
exit "${PIPESTATUS[0]}"
