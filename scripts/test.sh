#!/usr/bin/env bash
# Set up (or reuse) .venv with the test and export extras (pytest, pytest-xdist, mutmut; onnx,
# onnxscript and onnxruntime, which the export tests run), then run the whole test suite on one
# pytest worker per CPU this process may use (at most 4), each test file on one worker, the files
# in collection order (tests/conftest.py puts the longest first).
# Arguments go to pytest: `bash scripts/test.sh -m "not slow"` is the quick tier, `-n 0` one process.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh test export
workers=$(.venv/bin/python -c 'import os; print(max(1, min(4, len(os.sched_getaffinity(0)))))')
# One torch thread per worker: the workers already fill the cores (more threads would only wait).
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
# Byte-code caches on: the suite starts dozens of Python processes (workers, torchrun ranks, the
# CLI), and with PYTHONDONTWRITEBYTECODE set (as on the project's CI machine) each one compiled
# torch's sources and pytest rewrote every test module again: `import torch` took 4.5 s, 2 s cached.
unset PYTHONDONTWRITEBYTECODE
exec .venv/bin/python -m pytest -q -n "$workers" --dist loadfile --no-loadscope-reorder "$@"
