#!/bin/bash
# Teaching the binding (docs/protocol.md, "Teaching the binding: grounding and pointing objectives"): pi0,
# pi0_grounded and pi0_pointing from scratch on Table-Cleaning alone, 6000 steps, EMA; the scripts as run
# from /work/gstudy with the code of this commit (its venv at /work/main/.venv), in this order.
# cfg.yaml: config.yaml with scales.cpu.train.pretrain = {steps: 6000, batch_size: 32, lr: 5.0e-4,
# warmup_steps: 200, ema_decay: 0.999} and checkpoint_every 2000 (python -m pamae.common.config_override,
# as docs/studies/tc_levers.sh). envstate.parquet: `pamae env-state --demos demos --out envstate.parquet`
# (rerun with --overwrite once the pointing column existed; its grounding targets are the same values).

# ---- prep.sh
# grounding study inputs: the cpu scale's T.C. DART store (60 demos), rendered, and its env-state file
set -euo pipefail
cd /work/gstudy
P=/work/main/.venv/bin
[ -d demos ] || $P/pamae collect --config /work/main/config.yaml --scale cpu --task table_cleaning --out demos
[ -d rendered ] || $P/pamae render --config /work/main/config.yaml --scale cpu --demos demos --out rendered
echo prep done $(date)

# ---- prep_probe.sh
# a held-out T.C. store for the grounding probe: 40 DART demos from seed 200000 (training: seeds from 0)
set -euo pipefail
cd /work/gstudy
P=/work/main/.venv/bin
[ -d probe_demos ] || nice -n 5 $P/pamae collect --config cfg.yaml --scale cpu --task table_cleaning --episodes 40 --seed 200000 --out probe_demos
[ -d probe_rendered ] || nice -n 5 $P/pamae render --config cfg.yaml --scale cpu --demos probe_demos --out probe_rendered
[ -f probe_envstate.parquet ] || nice -n 5 $P/pamae env-state --config cfg.yaml --scale cpu --demos probe_demos --out probe_envstate.parquet
echo probe prep done $(date)

# ---- prep240.sh
# a 240-demo DART store of T.C. (seeds from 0: a superset of the 60), rendered, with its env-state file
set -euo pipefail
cd /work/gstudy
P=/work/main/.venv/bin
[ -d demos240 ] || $P/pamae collect --config cfg.yaml --scale cpu --task table_cleaning --episodes 240 --out demos240
[ -d rendered240 ] || $P/pamae render --config cfg.yaml --scale cpu --demos demos240 --out rendered240
[ -f envstate240.parquet ] || $P/pamae env-state --config cfg.yaml --scale cpu --demos demos240 --out envstate240.parquet
echo prep240 done $(date)

# ---- run1.sh
# round 1: pi0 and pi0_grounded from scratch on T.C. alone (60 DART demos), 6000 steps, side by side
set -euo pipefail
cd /work/gstudy
P=/work/main/.venv/bin
train() { # name method extra...
  local name=$1 method=$2; shift 2
  [ -f run_$name/model.pt ] || $P/pamae train --stage pretrain --method $method --seed 0 --config cfg.yaml --scale cpu \
      --holdout-episodes 6 --out run_$name --threads 1 --demos rendered "$@" > train_$name.log 2>&1
}
evaluate() { # name method execute
  local name=$1 method=$2 e=$3
  [ -f eval_${name}_e$e.parquet ] || $P/pamae eval --config cfg.yaml --scale cpu --policy run_$name/model.pt --method $method \
      --task table_cleaning --seed 0 --trials 50 --execute $e --out eval_${name}_e$e.parquet \
      --routing-out eval_${name}_e$e.routing.parquet > eval_${name}_e$e.log 2>&1
}
( train base pi0 && evaluate base pi0 8 && evaluate base pi0 2 ) &
( train grounded pi0_grounded --env-state envstate.parquet && evaluate grounded pi0_grounded 8 && evaluate grounded pi0_grounded 2 ) &
wait
echo round1 done $(date)

# ---- run2.sh
# round 2: the pointing objective (60 demos), and the grounding objective on 240 demos
set -euo pipefail
cd /work/gstudy
P=/work/main/.venv/bin
train() { # name method demos envstate
  local name=$1 method=$2 demos=$3 env=$4
  [ -f run_$name/model.pt ] || $P/pamae train --stage pretrain --method $method --seed 0 --config cfg.yaml --scale cpu \
      --holdout-episodes 6 --out run_$name --threads 1 --demos $demos --env-state $env > train_$name.log 2>&1
}
evaluate() { # name method execute
  local name=$1 method=$2 e=$3
  [ -f eval_${name}_e$e.parquet ] || $P/pamae eval --config cfg.yaml --scale cpu --policy run_$name/model.pt --method $method \
      --task table_cleaning --seed 0 --trials 50 --execute $e --out eval_${name}_e$e.parquet \
      --routing-out eval_${name}_e$e.routing.parquet > eval_${name}_e$e.log 2>&1
}
( train pointing pi0_pointing rendered envstate.parquet && evaluate pointing pi0_pointing 2 && evaluate pointing pi0_pointing 8 ) &
( while ! grep -q "prep240 done" prep240.log; do sleep 15; done
  train grounded240 pi0_grounded rendered240 envstate240.parquet && evaluate grounded240 pi0_grounded 2 && evaluate grounded240 pi0_grounded 8 ) &
wait
echo round2 done $(date)

# ---- run3.sh
# round 3: training seed 1 of base and grounded (60 demos): does round 1's difference replicate?
set -euo pipefail
cd /work/gstudy
while ! grep -q "round2 done" run2.log; do sleep 15; done
P=/work/main/.venv/bin
train() { # name method seed extra...
  local name=$1 method=$2 seed=$3; shift 3
  [ -f run_$name/model.pt ] || $P/pamae train --stage pretrain --method $method --seed $seed --config cfg.yaml --scale cpu \
      --holdout-episodes 6 --out run_$name --threads 1 --demos rendered "$@" > train_$name.log 2>&1
}
evaluate() { # name method execute
  local name=$1 method=$2 e=$3
  [ -f eval_${name}_e$e.parquet ] || $P/pamae eval --config cfg.yaml --scale cpu --policy run_$name/model.pt --method $method \
      --task table_cleaning --seed 0 --trials 50 --execute $e --out eval_${name}_e$e.parquet \
      --routing-out eval_${name}_e$e.routing.parquet > eval_${name}_e$e.log 2>&1
}
( train base_s1 pi0 1 && evaluate base_s1 pi0 2 && evaluate base_s1 pi0 8 ) &
( train grounded_s1 pi0_grounded 1 --env-state envstate.parquet && evaluate grounded_s1 pi0_grounded 2 && evaluate grounded_s1 pi0_grounded 8 ) &
wait
echo round3 done $(date)

# ---- trace.sh
# which object each policy goes to, on the 50 trial states at E = 2 (docs/studies/tc_target_trace.py)
cd /work/gstudy
for n in grounded pointing base; do
  [ -f trace_${n}_e2.txt ] || /work/main/.venv/bin/python /work/main/docs/studies/tc_target_trace.py run_$n/model.pt 2 50 > trace_${n}_e2.txt 2>trace_${n}_e2.err
done
echo trace done

# ---- run4.sh
# round 4: training seed 1 of pointing (60 demos), against round 3's base seed 1
set -euo pipefail
cd /work/gstudy
P=/work/main/.venv/bin
[ -f run_pointing_s1/model.pt ] || $P/pamae train --stage pretrain --method pi0_pointing --seed 1 --config cfg.yaml --scale cpu \
    --holdout-episodes 6 --out run_pointing_s1 --threads 1 --demos rendered --env-state envstate.parquet > train_pointing_s1.log 2>&1
for e in 2 8; do
  [ -f eval_pointing_s1_e$e.parquet ] || $P/pamae eval --config cfg.yaml --scale cpu --policy run_pointing_s1/model.pt --method pi0_pointing \
      --task table_cleaning --seed 0 --trials 50 --execute $e --out eval_pointing_s1_e$e.parquet \
      --routing-out eval_pointing_s1_e$e.routing.parquet > eval_pointing_s1_e$e.log 2>&1
done
echo round4 done $(date)

# ---- references on the same 50 trial states (this session's code and store)
P=/work/main/.venv/bin; cd /work/gstudy
$P/pamae reference --config cfg.yaml --scale cpu --reference expert --task table_cleaning --seed 0 --trials 50 --out ref_expert.parquet
$P/pamae reference --config cfg.yaml --scale cpu --reference replay --task table_cleaning --seed 0 --trials 50 --demos demos --out ref_replay.parquet
