#!/bin/bash
# LeRobot ACT on Drawer-Cycle: 1200 steps x 16 from scratch, then 50 trials on pamae eval's seed-0 trial states
cd /work/wtact
VENV=/tmp/pamae-lerobot-venv
R=/work/run/results/cpu
rm -rf /tmp/act/drawer_cycle
/usr/bin/time -f "train wall %e s" $VENV/bin/python studies/lerobot_reference.py train --stores $R/rendered/drawer_cycle \
  --out /tmp/act/drawer_cycle --steps 1200 --batch-size 16 --seed 0 --log-freq 100
/usr/bin/time -f "eval wall %e s" $VENV/bin/python studies/lerobot_reference.py eval --policy /tmp/act/drawer_cycle --task drawer_cycle --seed 0 \
  --config $R/config.yaml --scale cpu --out /work/runlogs/act/drawer_cycle.parquet
echo "rc=$?"
