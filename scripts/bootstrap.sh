#!/usr/bin/env bash
# Creates the project's virtual environment and installs everything voxpose needs.
# Usage: scripts/bootstrap.sh [VENV_DIR]   (default .venv). Idempotent.
set -euo pipefail
here=$(cd "$(dirname "$0")/.." && pwd)
venv=${1:-$here/.venv}
py=${PYTHON:-}
if [ -z "$py" ]; then
  for cand in python3.11 python3.12 python3.13 python3.10 python3; do
    if command -v "$cand" >/dev/null 2>&1; then py=$cand; break; fi
  done
fi
[ -n "$py" ] || { echo "bootstrap: no python3 found" >&2; exit 1; }
if [ ! -x "$venv/bin/python" ]; then
  echo "bootstrap: creating $venv with $($py --version)"
  "$py" -m venv "$venv"
fi
"$venv/bin/python" -m pip install -q --upgrade pip
"$venv/bin/python" -m pip install -q -e "$here[ros,test]"
# The voxpose_msgs interface package (plain cmake + make into the venv).
if [ -f "$here/msgs_schema/CMakeLists.txt" ]; then
  bash "$here/scripts/build_msgs.sh" "$venv"
fi
touch "$venv/.voxpose-installed"
echo "bootstrap: environment ready in $venv"
