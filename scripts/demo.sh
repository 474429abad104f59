#!/usr/bin/env bash
# Set up (or reuse) .venv, then run the main job: the CPU demo on the synthetic data set
# (generate data, train lidar -> camera -> fusion, evaluate, print the mIoU table).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/pyfu demo "$@"
