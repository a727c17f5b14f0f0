#!/bin/bash
# Throughput of full fine-tuning (pi0) at batch 32/64/128, equal frames (6400) per run, two rounds
# taking turns; frames/s as pamae train reports it.
cd /work/run && source .venv/bin/activate
R=results/cpu; T=/tmp/tp; mkdir -p $T
TASKS="cup_upright drawer_cycle lid_open shelf_insert table_cleaning"
DEMOS=$(for t in $TASKS; do echo -n "$R/rendered/$t "; done)
LABELS=$(for t in $TASKS; do echo -n "$R/labels/$t.parquet "; done)
for round in 0 1; do for B in 32 64 128 256; do
  steps=$((6400 / B))
  python -m pamae.common.config_override --config $R/config.yaml --set scales.cpu.train.finetune.batch_size=$B --out $T/b$B.yaml
  rm -rf $T/run_$B
  /usr/bin/time -f "wall %e s" pamae train --stage finetune --method pi0 --seed 0 --config $T/b$B.yaml --scale cpu --init $R/pretrain/pi0/model.pt \
    --demos $DEMOS --labels $LABELS --out $T/run_$B --device cpu --until $steps > $T/log_${round}_$B.txt 2>&1
  echo "round $round batch $B steps $steps: $(grep -o '[0-9.]* frames/s' $T/log_${round}_$B.txt) $(tail -1 $T/log_${round}_$B.txt)"
done; done
