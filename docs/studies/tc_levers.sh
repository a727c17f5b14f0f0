#!/bin/bash
# Table-Cleaning levers (docs/protocol.md, "Table-Cleaning: what the policy lacks"): pi0 from scratch on
# T.C. alone, EMA; run from a clone at 27527e4 (/work/run of the ladder run: its config.yaml, venv
# and cpu-scale DART store). The scripts as run, one after another, from /work/tcstudy. Round 4's
# DART-0.2 arm was stopped during its training (its place taken by round 5) and is not reported.

# ---- run.sh
# Table-Cleaning levers, pi0 from scratch on T.C. alone, 6000 steps, EMA; run from /work/run's code (27527e4).
set -euo pipefail
cd /work/tcstudy
R=/work/run
P="$R/.venv/bin"
ST="$R/results/cpu/rendered/table_cleaning"   # 60 DART-0.1 demos, randomization 0.1
# base config: 6000 pretraining steps, checkpoints every 2000
$P/python -m pamae.common.config_override --config $R/config.yaml --set 'scales.cpu.train.pretrain={steps: 6000, batch_size: 32, lr: 5.0e-4, warmup_steps: 200, ema_decay: 0.999}' --out cfg.yaml
$P/python -m pamae.common.config_override --config cfg.yaml --set scales.cpu.train.checkpoint_every=2000 --out cfg.yaml
$P/python -m pamae.common.config_override --config cfg.yaml --set scales.cpu.model.image_grid=5 --out cfg_grid5.yaml
train() { # name cfg method extra...
  local name=$1 cfg=$2 method=$3; shift 3
  [ -f run_$name/model.pt ] || $P/pamae train --stage pretrain --method $method --seed 0 --config $cfg --scale cpu \
      --holdout-episodes 6 --out run_$name --threads 1 "$@" > train_$name.log 2>&1
}
evaluate() { # name cfg method extra
  local name=$1 cfg=$2 method=$3; shift 3
  [ -f eval_$name.parquet ] || $P/pamae eval --config $cfg --scale cpu --policy run_$name/model.pt --method $method \
      --task table_cleaning --seed 0 --trials 50 --out eval_$name.parquet --routing-out eval_$name.routing.parquet "$@" > eval_$name.log 2>&1
}
# round 1: baseline and grid 5, side by side
( train base cfg.yaml pi0 --demos $ST && evaluate base cfg.yaml pi0 ) &
( train grid5 cfg_grid5.yaml pi0 --demos $ST && evaluate grid5 cfg_grid5.yaml pi0 ) &
wait
echo round1 done $(date)

# ---- prep2.sh
# round-2 inputs: object state of the 60-demo store; a 240-demo DART store of T.C. (seeds from 0, a superset of the 60)
set -euo pipefail
cd /work/tcstudy
P=/work/run/.venv/bin; R=/work/run
[ -f envstate_tc.parquet ] || $P/pamae env-state --config cfg.yaml --scale cpu --demos $R/results/cpu/demos/table_cleaning --out envstate_tc.parquet
[ -d demos240 ] || $P/pamae collect --config cfg.yaml --scale cpu --task table_cleaning --episodes 240 --out demos240
[ -d rendered240 ] || $P/pamae render --config cfg.yaml --scale cpu --demos demos240 --out rendered240
echo prep2 done $(date)

# ---- run2.sh
# round 2 (after round 1): privileged object state (diagnostic: is T.C. perception-bound?) and 4x the demos
set -euo pipefail
cd /work/tcstudy
while ! grep -q "round1 done" run.log; do sleep 20; done
while ! grep -q "prep2 done" prep2.log; do sleep 20; done
P=/work/run/.venv/bin; R=/work/run
ST="$R/results/cpu/rendered/table_cleaning"
train() { local name=$1 cfg=$2 method=$3; shift 3
  [ -f run_$name/model.pt ] || $P/pamae train --stage pretrain --method $method --seed 0 --config $cfg --scale cpu \
      --holdout-episodes 6 --out run_$name --threads 1 "$@" > train_$name.log 2>&1; }
evaluate() { local name=$1 cfg=$2 method=$3; shift 3
  [ -f eval_$name.parquet ] || $P/pamae eval --config $cfg --scale cpu --policy run_$name/model.pt --method $method \
      --task table_cleaning --seed 0 --trials 50 --out eval_$name.parquet --routing-out eval_$name.routing.parquet "$@" > eval_$name.log 2>&1; }
( train priv cfg.yaml pi0_privileged --demos $ST --env-state envstate_tc.parquet && evaluate priv cfg.yaml pi0_privileged ) &
( train demos240 cfg.yaml pi0 --demos rendered240 && evaluate demos240 cfg.yaml pi0 ) &
wait
echo round2 done $(date)

# ---- run3.sh
# round 3: re-plan more often (execute E of the 16-action chunk) on the base and privileged policies
set -euo pipefail
cd /work/tcstudy
P=/work/run/.venv/bin
ev() { local name=$1 method=$2 e=$3
  [ -f eval_${name}_e$e.parquet ] || $P/pamae eval --config cfg.yaml --scale cpu --policy run_$name/model.pt --method $method \
      --task table_cleaning --seed 0 --trials 50 --execute $e --out eval_${name}_e$e.parquet \
      --routing-out eval_${name}_e$e.routing.parquet > eval_${name}_e$e.log 2>&1; }
( ev base pi0 4 && ev base pi0 2 ) &
( ev priv pi0_privileged 4 && ev priv pi0_privileged 2 ) &
wait
echo round3 done $(date)

# ---- run4.sh
# round 4: 3x the training steps (18000, its own schedule), and DART sigma 0.2 demos (60, 6000 steps)
set -euo pipefail
cd /work/tcstudy
P=/work/run/.venv/bin; R=/work/run
ST="$R/results/cpu/rendered/table_cleaning"
$P/python -m pamae.common.config_override --config cfg.yaml --set 'scales.cpu.train.pretrain={steps: 18000, batch_size: 32, lr: 5.0e-4, warmup_steps: 200, ema_decay: 0.999}' --out cfg_18k.yaml
train() { local name=$1 cfg=$2 method=$3; shift 3
  [ -f run_$name/model.pt ] || $P/pamae train --stage pretrain --method $method --seed 0 --config $cfg --scale cpu \
      --holdout-episodes 6 --out run_$name --threads 1 "$@" > train_$name.log 2>&1; }
ev() { local name=$1 cfg=$2 e=$3
  [ -f eval_${name}_e$e.parquet ] || $P/pamae eval --config $cfg --scale cpu --policy run_$name/model.pt --method pi0 \
      --task table_cleaning --seed 0 --trials 50 --execute $e --out eval_${name}_e$e.parquet \
      --routing-out eval_${name}_e$e.routing.parquet > eval_${name}_e$e.log 2>&1; }
( train steps18k cfg_18k.yaml pi0 --demos $ST && ev steps18k cfg_18k.yaml 8 && ev steps18k cfg_18k.yaml 2 ) &
( [ -d demos_dart02 ] || $P/pamae collect --config cfg.yaml --scale cpu --task table_cleaning --dart-noise 0.2 --out demos_dart02 > collect_dart02.log 2>&1
  [ -d rendered_dart02 ] || $P/pamae render --config cfg.yaml --scale cpu --demos demos_dart02 --out rendered_dart02 > render_dart02.log 2>&1
  train dart02 cfg.yaml pi0 --demos rendered_dart02 && ev dart02 cfg.yaml 8 && ev dart02 cfg.yaml 2 ) &
wait
echo round4 done $(date)

# ---- run5.sh
# round 5: 4x the demos (240) at 3x the steps (18000): does the instruction generalize with more data?
set -euo pipefail
cd /work/tcstudy
P=/work/run/.venv/bin
[ -f run_demos240_18k/model.pt ] || $P/pamae train --stage pretrain --method pi0 --seed 0 --config cfg_18k.yaml --scale cpu \
    --holdout-episodes 6 --out run_demos240_18k --threads 1 --demos rendered240 > train_demos240_18k.log 2>&1
for e in 8 2; do
  [ -f eval_demos240_18k_e$e.parquet ] || $P/pamae eval --config cfg_18k.yaml --scale cpu --policy run_demos240_18k/model.pt \
      --method pi0 --task table_cleaning --seed 0 --trials 50 --execute $e --out eval_demos240_18k_e$e.parquet \
      --routing-out eval_demos240_18k_e$e.routing.parquet > eval_demos240_18k_e$e.log 2>&1
done
echo round5 done $(date)
