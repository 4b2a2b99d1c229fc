#!/usr/bin/env bash
# Create (or reuse) the project's virtual environment and install the project into it.
# torch is pinned to 2.13.0 first: on the project's CPU machines pip takes a local CPU wheel for it;
# elsewhere it is an ordinary PyPI install (set TORCH_SPEC to choose another build, e.g. "torch").
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${VENV:-.venv}"
PYTHON="${PYTHON:-python3}"
if [ ! -x "$VENV/bin/python" ]; then
  "$PYTHON" -m venv "$VENV"
fi
"$VENV/bin/python" -m pip install -q --disable-pip-version-check "${TORCH_SPEC:-torch==2.13.0}"
"$VENV/bin/python" -m pip install -q --disable-pip-version-check -e ".[all]"
