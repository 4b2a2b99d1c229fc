#!/usr/bin/env bash
# The paper's whole grid in one command: every task config of configs/paper (their default
# experiments, every method, each config's seeds and episodes) as one grid of torchrl-delay-paper,
# both cores (the process backend, two workers), then where the wall time went per task config.
#
#   bash scripts/paper_grid.sh                                # outputs/paper, about 2 h on 2 cores
#   OUT=outputs/mine WORKERS=4 bash scripts/paper_grid.sh      # another folder, four workers
#   bash scripts/paper_grid.sh backend=ray ray_address=auto   # extra arguments: KEY=VALUE overrides
#
# Writes <out>/<run>/<experiment>/ (results.csv, table.md, settings.json, plot, command.txt),
# <out>/summary.md and <out>/grid_time.md (benchmarks/grid_time.py: jobs, instance-steps and seconds
# per task config, and the wall time measured here). Finished jobs are kept in <out>/cells/: run
# the same command again after an interruption and only the jobs not done yet run.
#
# *Decision*: the Walker2d configs go first, because their 1000-step episodes make their jobs the
# longest and a pool that starts the longest jobs first ends with both workers busy to the end.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh
OUT="${OUT:-outputs/paper}"
WORKERS="${WORKERS:-2}"
configs=()
for c in configs/paper/mamujoco_walker2d_*.yaml configs/paper/*.yaml; do
  case " ${configs[*]} " in *" $c "*) ;; *) configs+=("$c") ;; esac
done
args=()
for c in "${configs[@]}"; do args+=(--task-config "$c"); done
command="torchrl-delay-paper ${args[*]} --out $OUT backend=process workers=$WORKERS $*"
start=$(date +%s)
"${VENV:-.venv}/bin/torchrl-delay-paper" "${args[@]}" --out "$OUT" backend=process \
  "workers=$WORKERS" "$@"
wall=$(( $(date +%s) - start ))
"${VENV:-.venv}/bin/python" benchmarks/grid_time.py --out "$OUT" --wall "$wall" \
  --command "$command" --configs "${configs[@]}" --write "$OUT/grid_time.md"
