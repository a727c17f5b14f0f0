# Re-planning every 2 steps (E = 2) against the protocol's E = 8, on the cpu run's own policies
# (the grounding recipe, fine-tuned 6000 steps, training seed 0) and the same 50 trial states per task.
# Run from the run's clone (/work/run, commit 1e0b8ca), beside its `all`; writes /work/estudy.
set -euo pipefail
cd /work/run
for m in pi0 pamae_pi0; do
  for t in table_cleaning drawer_cycle lid_open shelf_insert cup_upright; do
    out=/work/estudy/${m}_e2_${t}.parquet
    [ -f "$out" ] || .venv/bin/pamae eval --config results/cpu/config.yaml --scale cpu \
      --policy results/cpu/methods/$m/seed0/train/model.pt --method $m --task $t --seed 0 --execute 2 \
      --out "$out" --routing-out /work/estudy/${m}_e2_${t}.routing.parquet > /work/estudy/${m}_e2_${t}.log 2>&1
  done
done
