#!/bin/bash
# The five ACTs of act_all_tasks.sh re-evaluated re-planning every 8 actions (E = 8, the ACT
# study's first setting) on the same seed-0 trial states: at E = 2 ACT stalls on Lid-Open and
# Cup-Upright (docs/references.md). Writes OUT/TASK.parquet.
set -euo pipefail
cd "$(dirname "$0")/../.."
VENV=${LEROBOT_VENV:-/tmp/pamae-lerobot-venv}
RUNS=${RUNS:-/tmp/act}
OUT=${OUT:-docs/studies/act_lerobot/e8}
mkdir -p "$OUT"
for task in ${TASKS:-table_cleaning shelf_insert lid_open cup_upright drawer_cycle}; do
    /usr/bin/time -f "eval $task E=8 wall %e s cpu %U+%S s" -o "$OUT/$task.time" \
        "$VENV/bin/python" studies/lerobot_reference.py eval --policy "$RUNS/$task" --task "$task" --seed 0 \
        --config results/cpu/config.yaml --scale cpu --execute 8 --out "$OUT/$task.parquet" --overwrite
done
