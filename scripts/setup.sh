#!/usr/bin/env bash
# Make or reuse the virtual environment at .venv and install the project (editable, with the test and export extras).
# Re-running is cheap: the install is skipped while pyproject.toml is unchanged.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON="${PYTHON:-$(command -v python3.11 || command -v python3)}"
if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv with $PYTHON"
  "$PYTHON" -m venv .venv
fi
stamp=.venv/.pyfu-installed
want="$(sha256sum pyproject.toml | cut -d' ' -f1)"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ] || ! .venv/bin/python -c "import pyfu_registry, torch, torchvision" 2>/dev/null; then
  echo "setup: installing pyfu-registry and its dependencies into .venv (first time: a few minutes)"
  .venv/bin/python -m pip install --quiet --upgrade pip setuptools wheel 2>&1 | grep -v "is ignored" || true
  .venv/bin/python -m pip install --quiet -e ".[test,export]" 2>&1 | grep -v "is ignored" || true
  .venv/bin/python -c "import pyfu_registry, torch, torchvision" || { echo "setup: installation failed" >&2; exit 1; }
  echo "$want" > "$stamp"
fi
