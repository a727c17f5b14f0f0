#!/bin/bash
# The long fine-tuning study (issue 28): pi0 and PAMAE(pi0), seed 0, 24000 full fine-tuning steps
# from the run's own pretraining, EMA snapshots at 6000/12000/18000 for a success-against-epochs curve.
set -e
cd /work/run
source .venv/bin/activate
R=results/cpu
L=$R/long24000
mkdir -p $L
TASKS="cup_upright drawer_cycle lid_open shelf_insert table_cleaning"
DEMOS=$(for t in $TASKS; do echo -n "$R/rendered/$t "; done)
LABELS=$(for t in $TASKS; do echo -n "$R/labels/$t.parquet "; done)
for m in pi0 pamae_pi0; do
  python -m pamae.common.config_override --config $R/config.yaml --set scales.cpu.train.finetune.steps=24000 --out $L/$m.yaml
  ( pamae train --stage finetune --method $m --seed 0 --config $L/$m.yaml --scale cpu --init $R/pretrain/pi0/model.pt \
      --demos $DEMOS --labels $LABELS --out $L/methods/$m/seed0/train --overwrite --device cpu \
      --work-dir $L/work/$m > $L/train_$m.log 2>&1; echo "train $m rc=$?" >> $L/done.txt ) &
  ( sleep 60; python studies/staged_progress.py watch $L/work/$m --steps 6000 12000 18000 --out $L/snapshots/$m --poll 20 > $L/watch_$m.log 2>&1; echo "watch $m rc=$?" >> $L/done.txt ) &
done
wait
