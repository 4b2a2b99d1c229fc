#!/usr/bin/env bash
# README command 1: set up, then run the main job (a short delay benchmark with a table and a plot).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh
"${VENV:-.venv}/bin/python" benchmarks/delay_demo.py "$@"
