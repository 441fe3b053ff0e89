#!/usr/bin/env bash
# The package as a user installs it: a wheel, installed outside the checkout, run from
# another directory (its configs must come with it, as pkg://pirl.conf).
set -euo pipefail
cd "$(dirname "$0")/.."
dist=$(mktemp -d)
target=$(mktemp -d)
work=$(mktemp -d)
trap 'rm -rf "$dist" "$target" "$work"' EXIT
python -m pip wheel --quiet --no-deps -w "$dist" .
python -m pip install --quiet --no-deps --target "$target" "$dist"/pirl-*.whl
cd "$work"
export PYTHONPATH="$target"
python -c "import pirl, sys; sys.exit(not pirl.__file__.startswith('$target'))" \
  || { echo "wheel smoke test: pirl was not imported from the wheel" >&2; exit 1; }
python -m pirl.train train.episodes=4 eval.episodes=20 logger=none hydra.run.dir="$work/train"
python -m pirl.evaluate agent=pc agent.phi=0.9 eval.episodes=20 hydra.run.dir="$work/pc"
test -s "$work/train/eval.json" && test -s "$work/pc/eval.json"
echo "wheel smoke test: passed"
