#!/usr/bin/env bash
# README command 2: set up, then run the linter and the test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh
"${VENV:-.venv}/bin/ruff" check .
"${VENV:-.venv}/bin/python" -m pytest "$@"
