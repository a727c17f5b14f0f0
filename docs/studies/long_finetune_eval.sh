#!/bin/bash
# Evaluate the long run's EMA snapshots (6000/12000/18000) and its final model (24000) with the
# workflow's own `pamae eval` on seed 0's trial states, as the ladder's evaluations.
cd /work/run
source .venv/bin/activate
R=results/cpu
L=$R/long24000
TASKS="cup_upright drawer_cycle lid_open shelf_insert table_cleaning"
for step in 6000 12000 18000 24000; do
  for m in pi0 pamae_pi0; do
    if [ $step = 24000 ]; then ck=$L/methods/$m/seed0/train/model.pt; else ck=$L/snapshots/$m/ema_$step.pt; fi
    while [ ! -f $ck ]; do sleep 30; done
    sleep 5
    for t in $TASKS; do
      out=$L/eval/$step/$m
      mkdir -p $out
      [ -f $out/$t.parquet ] && continue
      /usr/bin/time -f "%e s" pamae eval --config $R/config.yaml --scale cpu --policy $ck --method $m --task $t --seed 0 \
        --device cpu --out $out/$t.parquet --routing-out $out/$t.routing.parquet > $out/$t.log 2>&1
      echo "$(date +%T) eval $step $m $t rc=$? $(tail -1 $out/$t.log)" >> $L/eval_done.txt
    done
  done
done
