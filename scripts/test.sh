#!/usr/bin/env bash
# Set up (or reuse) .venv with the test and export extras (pytest, mutmut; onnx, onnxscript and
# onnxruntime, which the export tests run), then run the whole test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh test export
exec .venv/bin/python -m pytest -q "$@"
