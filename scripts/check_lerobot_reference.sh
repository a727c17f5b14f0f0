#!/usr/bin/env bash
# Plumbing check of studies/lerobot_reference.py (docs/references.md, "LeRobot's ACT"):
# lerobot-train's small ACT for a few steps on a copy of a rendered store, 2 trials of `pamae
# eval`'s trial states with our engine, the table read back through read_verified, and a check
# that lerobot wrote nothing into the store it read.
#
#   scripts/check_lerobot_reference.sh
#
# Environment: STORE (a rendered store, default results/cpu/rendered/drawer_cycle; its directory
# name is the task), STEPS (20), BATCH (8), CONFIG (config.yaml) and SCALE (cpu): the trial
# settings, LEROBOT_VENV (default ${TMPDIR:-/tmp}/pamae-lerobot-venv, built by
# scripts/check_lerobot.sh), PAMAE_VENV (default .venv). Everything is written under a new
# ${TMPDIR:-/tmp}/pamae-act-check.* directory, kept for a look afterwards.
set -euo pipefail

repo=$(cd "$(dirname "$0")/.." && pwd)
venv=${LEROBOT_VENV:-${TMPDIR:-/tmp}/pamae-lerobot-venv}
store=${STORE:-$repo/results/cpu/rendered/drawer_cycle}
task=$(basename "$store")
export PAMAE_VENV=${PAMAE_VENV:-$repo/.venv}
[[ -f "$venv/.complete" ]] || { echo "no lerobot venv at $venv: run scripts/check_lerobot.sh first" >&2; exit 1; }
work=$(mktemp -d "${TMPDIR:-/tmp}/pamae-act-check.XXXXXX")
echo "== copying $store to $work/$task (lerobot reads the copy)"
cp -r "$store" "$work/$task"
touch "$work/before"

echo "== lerobot-train, ${STEPS:-20} steps"
"$venv/bin/python" "$repo/studies/lerobot_reference.py" train --stores "$work/$task" --out "$work/act" \
    --steps "${STEPS:-20}" --batch-size "${BATCH:-8}" --log-freq 5 --seed 0 | tee "$work/train.json"

echo "== 2 trials of seed 0's trial states (${CONFIG:-config.yaml}, scale ${SCALE:-cpu})"
"$venv/bin/python" "$repo/studies/lerobot_reference.py" eval --policy "$work/act" --task "$task" --seed 0 \
    --config "${CONFIG:-$repo/config.yaml}" --scale "${SCALE:-cpu}" --trials 2 --out "$work/act.parquet"

echo "== the table, read back"
PYTHONPATH="$repo" "$PAMAE_VENV/bin/python" - "$work/act.parquet" <<'EOF'
import sys

from pamae.common.table_digest import read_verified

table = read_verified(sys.argv[1]).to_pandas()
print(table.to_string())
assert len(table) == 2 and set(table["method"]) == {"act_lerobot"}
print("columns:", list(table.columns))
EOF
changed=$(find "$work/$task" -newer "$work/before" | head -5)
[[ -z "$changed" ]] || { echo "lerobot wrote into the store it read: $changed" >&2; exit 1; }
echo "lerobot wrote nothing into the store; outputs in $work"
