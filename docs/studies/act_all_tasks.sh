#!/bin/bash
# LeRobot's ACT on each of the five tasks (docs/references.md, "An external reference"): 1200 steps
# x 16 from scratch on the task's cpu fine-tuning store, one thread, two tasks side by side on the
# 2 cores, then 50 trials on `pamae eval`'s seed-0 trial states at the scale's E. Run from a checkout
# with its venv, the cpu stores built (`snakemake -c2 --config scale=cpu -- results/cpu/rendered/TASK`)
# and the scratch venv of scripts/check_lerobot.sh. Writes OUT/TASK.parquet and OUT/TASK.time.
set -euo pipefail
cd "$(dirname "$0")/../.."
VENV=${LEROBOT_VENV:-/tmp/pamae-lerobot-venv}
RUNS=${RUNS:-/tmp/act}
OUT=${OUT:-docs/studies/act_lerobot}
TASKS=${TASKS:-"table_cleaning drawer_cycle lid_open shelf_insert cup_upright"}
mkdir -p "$OUT" "$RUNS"
one_task() {
    task=$1
    rm -rf "$RUNS/$task"
    /usr/bin/time -f "train $task wall %e s cpu %U+%S s" -o "$OUT/$task.time" \
        "$VENV/bin/python" studies/lerobot_reference.py train --stores "results/cpu/rendered/$task" \
        --out "$RUNS/$task" --steps 1200 --batch-size 16 --seed 0 --log-freq 100
    /usr/bin/time -a -f "eval $task wall %e s cpu %U+%S s" -o "$OUT/$task.time" \
        "$VENV/bin/python" studies/lerobot_reference.py eval --policy "$RUNS/$task" --task "$task" --seed 0 \
        --config results/cpu/config.yaml --scale cpu --out "$OUT/$task.parquet" --overwrite
}
export -f one_task
export VENV RUNS OUT
printf '%s\n' $TASKS | xargs -P 2 -I{} bash -c 'one_task {} > "$RUNS/{}.log" 2>&1 || echo "{} failed: $RUNS/{}.log"'
