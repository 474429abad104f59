#!/usr/bin/env bash
# Make or reuse the virtual environment at .venv and install the project into it (editable) with
# what the demo needs; name extras to add them: `bash scripts/setup.sh test export`.
# Re-running is cheap: nothing is installed while pyproject.toml is unchanged and the extras asked
# for are already in (the stamp .venv/.pyfu-installed holds the pyproject.toml digest and the extras).
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON="${PYTHON:-$(command -v python3.11 || command -v python3)}"
if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv with $PYTHON"
  "$PYTHON" -m venv .venv
fi
stamp=.venv/.pyfu-installed
digest="$(sha256sum pyproject.toml | cut -d' ' -f1)"
have=()  # the extras installed before (kept when pyproject.toml changed)
if [ -f "$stamp" ]; then
  read -r -a have <<<"$(sed -n 2p "$stamp")"
fi
missing=()
for extra in "$@"; do
  case " ${have[*]} " in *" $extra "*) ;; *) missing+=("$extra") ;; esac
done
if [ ! -f "$stamp" ] || [ "$(head -n1 "$stamp")" != "$digest" ] || [ ${#missing[@]} -gt 0 ] \
   || ! .venv/bin/python -c "import pyfu_registry, torch, torchvision" 2>/dev/null; then
  want=($(printf '%s\n' "${have[@]}" "$@" | sort -u))
  spec="."
  [ ${#want[@]} -eq 0 ] || spec=".[$(IFS=,; echo "${want[*]}")]"
  echo "setup: installing pyfu-registry${want:+ with ${want[*]}} and its dependencies into .venv (first time: minutes, most of it torch)"
  # --no-compile: byte-code is compiled on first import, for the modules used only (where
  # PYTHONDONTWRITEBYTECODE is unset: scripts/test.sh unsets it for its many processes). The filter drops
  # pip's notes about configured local indexes that lack a project (pip's own status is kept).
  .venv/bin/python -m pip install --quiet --no-compile -e "$spec" 2>&1 \
    | { grep -v "is ignored: it is neither a file nor a directory" || true; }
  .venv/bin/python -c "import pyfu_registry, torch, torchvision" || { echo "setup: installation failed" >&2; exit 1; }
  printf '%s\n%s\n' "$digest" "${want[*]}" > "$stamp"
fi
