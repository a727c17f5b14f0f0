#!/bin/bash
# Teaching the binding on rendered layouts (docs/protocol.md, "Teaching the binding on rendered layouts"): the
# scripts as run from /work/lstudy with the code of this commit (its venv at /work/main/.venv), beside the
# grounding study's folder /work/gstudy (its cfg.yaml, rendered 60-demo store, env-state file and probe store;
# docs/studies/tc_grounding.sh). Each run*.sh was started twice, for training seeds 0 and 1, side by side:
#   bash run1.sh layouts_s0 0 backbone_g0.pt & bash run1.sh layouts_s1 1 backbone_g1.pt
#   bash run2.sh cotrain_s0 0 & bash run2.sh cotrain_s1 1

# ---- prep (in this order; the two backbone trainings side by side)
P=/work/main/.venv/bin; S=/work/main/docs/studies
$P/python $S/tc_layouts.py make 8000 300000 layouts8k.npz      # 56.8 s
$P/python $S/tc_layouts.py train layouts8k.npz /work/gstudy/rendered backbone_g0.pt --steps 6000 --seed 0 > train_g0.log
$P/python $S/tc_layouts.py train layouts8k.npz /work/gstudy/rendered backbone_g1.pt --steps 6000 --seed 1 > train_g1.log
# the same 8000 layouts through the product command (array for array equal to layouts8k.npz), for run2
$P/pamae layouts --config /work/gstudy/cfg.yaml --scale cpu --task table_cleaning --count 8000 --seed 300000 --out tc_layouts8k.npz

# ---- run1.sh
# pi0_grounded pretrained on T.C.'s 60 DART demos (6000 steps, EMA: the recipe of "Teaching the binding"),
# its backbone started from the layouts-trained one of the same seed; then eval at E = 8 and 2, the
# head probe on the 40 unseen layouts of the probe store, and the target trace at E = 2
set -euo pipefail
cd /work/lstudy
P=/work/main/.venv/bin; S=/work/main/docs/studies; G=/work/gstudy
name=$1 seed=$2 init=$3
while [ ! -f $init ]; do sleep 15; done
[ -f run_$name/model.pt ] || $P/pamae train --stage pretrain --method pi0_grounded --seed $seed --config $G/cfg.yaml \
    --scale cpu --holdout-episodes 6 --out run_$name --threads 1 --demos $G/rendered --env-state $G/envstate.parquet \
    --init-backbone $init > train_$name.log 2>&1
for e in 2 8; do
  [ -f eval_${name}_e$e.parquet ] || $P/pamae eval --config $G/cfg.yaml --scale cpu --policy run_$name/model.pt \
      --method pi0_grounded --task table_cleaning --seed 0 --trials 50 --execute $e --out eval_${name}_e$e.parquet \
      --routing-out eval_${name}_e$e.routing.parquet > eval_${name}_e$e.log 2>&1
done
[ -f probe_$name.txt ] || $P/python $S/tc_grounding_probe.py run_$name/model.pt $G/probe_rendered $G/probe_envstate.parquet > probe_$name.txt 2>probe_$name.err
[ -f trace_${name}_e2.txt ] || $P/python $S/tc_target_trace.py run_$name/model.pt 2 50 > trace_${name}_e2.txt 2>trace_${name}_e2.err
echo $name done $(date)

# ---- run2.sh
# co-training: pi0_grounded pretrained from scratch on T.C.'s 60 DART demos (6000 steps, EMA) with, at every
# step, the grounding loss on 32 first frames of the 8000 layouts (`pamae train --layouts`); then eval at
# E = 8 and 2, the head probe on the probe store's 40 unseen layouts, the target trace at E = 2
set -euo pipefail
cd /work/lstudy
P=/work/main/.venv/bin; S=/work/main/docs/studies; G=/work/gstudy
name=$1 seed=$2; shift 2
[ -f run_$name/model.pt ] || $P/pamae train --stage pretrain --method pi0_grounded --seed $seed --config $G/cfg.yaml \
    --scale cpu --holdout-episodes 6 --out run_$name --threads 1 --demos $G/rendered --env-state $G/envstate.parquet \
    --layouts tc_layouts8k.npz "$@" > train_$name.log 2>&1
for e in 2 8; do
  [ -f eval_${name}_e$e.parquet ] || $P/pamae eval --config $G/cfg.yaml --scale cpu --policy run_$name/model.pt \
      --method pi0_grounded --task table_cleaning --seed 0 --trials 50 --execute $e --out eval_${name}_e$e.parquet \
      --routing-out eval_${name}_e$e.routing.parquet > eval_${name}_e$e.log 2>&1
done
[ -f probe_$name.txt ] || $P/python $S/tc_grounding_probe.py run_$name/model.pt $G/probe_rendered $G/probe_envstate.parquet > probe_$name.txt 2>probe_$name.err
[ -f trace_${name}_e2.txt ] || $P/python $S/tc_target_trace.py run_$name/model.pt 2 50 > trace_${name}_e2.txt 2>trace_${name}_e2.err
echo $name done $(date)

# (run3.sh, with tc_layouts1k.npz = `pamae layouts ... --count 1000 --seed 300000`, the first 1000 of the 8000:
#   bash run3.sh cotrain1k_s0 0 tc_layouts1k.npz & bash run3.sh cotrain1k_s1 1 tc_layouts1k.npz)
# ---- run3.sh (run2.sh with the layouts file as its third argument)
# co-training: pi0_grounded pretrained from scratch on T.C.'s 60 DART demos (6000 steps, EMA) with, at every
# step, the grounding loss on 32 first frames of the 8000 layouts (`pamae train --layouts`); then eval at
# E = 8 and 2, the head probe on the probe store's 40 unseen layouts, the target trace at E = 2
set -euo pipefail
cd /work/lstudy
P=/work/main/.venv/bin; S=/work/main/docs/studies; G=/work/gstudy
name=$1 seed=$2 LAYOUTS=$3; shift 3
[ -f run_$name/model.pt ] || $P/pamae train --stage pretrain --method pi0_grounded --seed $seed --config $G/cfg.yaml \
    --scale cpu --holdout-episodes 6 --out run_$name --threads 1 --demos $G/rendered --env-state $G/envstate.parquet \
    --layouts $LAYOUTS "$@" > train_$name.log 2>&1
for e in 2 8; do
  [ -f eval_${name}_e$e.parquet ] || $P/pamae eval --config $G/cfg.yaml --scale cpu --policy run_$name/model.pt \
      --method pi0_grounded --task table_cleaning --seed 0 --trials 50 --execute $e --out eval_${name}_e$e.parquet \
      --routing-out eval_${name}_e$e.routing.parquet > eval_${name}_e$e.log 2>&1
done
[ -f probe_$name.txt ] || $P/python $S/tc_grounding_probe.py run_$name/model.pt $G/probe_rendered $G/probe_envstate.parquet > probe_$name.txt 2>probe_$name.err
[ -f trace_${name}_e2.txt ] || $P/python $S/tc_target_trace.py run_$name/model.pt 2 50 > trace_${name}_e2.txt 2>trace_${name}_e2.err
echo $name done $(date)

# ---- run4.sh
# does the binding survive fine-tuning without the layouts? run_cotrain_s0 fully fine-tuned (the cpu scale's
# recipe: 6000 steps x 32 pairs, backbone at backbone_lr, EMA) as pi0_grounded on the same 60 demos, no layouts;
# then the head probe on the probe store's 40 unseen layouts and eval at E = 2
set -euo pipefail
cd /work/lstudy
P=/work/main/.venv/bin; S=/work/main/docs/studies; G=/work/gstudy
[ -f labels.parquet ] || $P/pamae label --config $G/cfg.yaml --scale cpu --demos $G/demos --out labels.parquet
name=ft_cotrain_s0
[ -f run_$name/model.pt ] || $P/pamae train --stage finetune --method pi0_grounded --seed 0 --config $G/cfg.yaml \
    --scale cpu --holdout-episodes 6 --out run_$name --threads 1 --demos $G/rendered --labels labels.parquet \
    --env-state $G/envstate.parquet --init run_cotrain_s0/model.pt > train_$name.log 2>&1
[ -f probe_$name.txt ] || $P/python $S/tc_grounding_probe.py run_$name/model.pt $G/probe_rendered $G/probe_envstate.parquet > probe_$name.txt 2>probe_$name.err
[ -f eval_${name}_e2.parquet ] || $P/pamae eval --config $G/cfg.yaml --scale cpu --policy run_$name/model.pt \
    --method pi0_grounded --task table_cleaning --seed 0 --trials 50 --execute 2 --out eval_${name}_e2.parquet \
    --routing-out eval_${name}_e2.routing.parquet > eval_${name}_e2.log 2>&1
echo $name done $(date)

# ---- the protocol's two stages on T.C. alone (in /work/lstudy/proto; prep5.sh, then run5.sh base & run5.sh cotrain side by side)
# ---- prep5.sh: the pretraining split's T.C. store, rendered, its env-state file, 1000 layouts at its randomization
set -euo pipefail
cd /work/lstudy/proto
P=/work/main/.venv/bin; G=/work/gstudy
[ -d pre_demos ] || $P/pamae collect --config $G/cfg.yaml --scale cpu --task table_cleaning --split pretrain --out pre_demos
[ -d pre_rendered ] || $P/pamae render --config $G/cfg.yaml --scale cpu --demos pre_demos --out pre_rendered
[ -f pre_envstate.parquet ] || $P/pamae env-state --config $G/cfg.yaml --scale cpu --demos pre_demos --out pre_envstate.parquet
[ -f pre_layouts1k.npz ] || $P/pamae layouts --config $G/cfg.yaml --scale cpu --split pretrain --task table_cleaning --count 1000 --seed 300000 --out pre_layouts1k.npz
touch prep.done

# ---- run5.sh (in /work/lstudy/proto)
# the protocol's two stages on Table-Cleaning alone: pretrain on the pretraining split's 60 demos (randomization 1.0,
# seeds from 500000), then fully fine-tune on the 60-demo store (0.1) and eval on seed 0's 50 trial states;
# arm base: pi0 both stages; arm cotrain: pi0_grounded co-trained on 1000 layouts of each split's randomization
set -euo pipefail
cd /work/lstudy/proto
P=/work/main/.venv/bin; S=/work/main/docs/studies; G=/work/gstudy; L=/work/lstudy
arm=$1
while [ ! -f prep.done ]; do sleep 15; done
if [ $arm = base ]; then method=pi0; pre_extra=(); ft_extra=(); else
  method=pi0_grounded; pre_extra=(--env-state pre_envstate.parquet --layouts pre_layouts1k.npz)
  ft_extra=(--env-state $G/envstate.parquet --layouts $L/tc_layouts1k.npz); fi
[ -f pre_$arm/model.pt ] || $P/pamae train --stage pretrain --method $method --seed 0 --config $G/cfg.yaml --scale cpu \
    --holdout-episodes 6 --out pre_$arm --threads 1 --demos pre_rendered "${pre_extra[@]}" > train_pre_$arm.log 2>&1
[ -f ft_$arm/model.pt ] || $P/pamae train --stage finetune --method $method --seed 0 --config $G/cfg.yaml --scale cpu \
    --holdout-episodes 6 --out ft_$arm --threads 1 --demos $G/rendered --labels $L/labels.parquet "${ft_extra[@]}" \
    --init pre_$arm/model.pt > train_ft_$arm.log 2>&1
for e in 2 8; do
  [ -f eval_${arm}_e$e.parquet ] || $P/pamae eval --config $G/cfg.yaml --scale cpu --policy ft_$arm/model.pt --method $method \
      --task table_cleaning --seed 0 --trials 50 --execute $e --out eval_${arm}_e$e.parquet \
      --routing-out eval_${arm}_e$e.routing.parquet > eval_${arm}_e$e.log 2>&1
done
echo $arm done $(date)
# the pretrained head on the probe store's unseen 0.1 layouts, and the fine-tuned ones (after run5.sh)
cd /work/lstudy/proto
for r in pre_cotrain ft_cotrain; do
  $P/python $S/tc_grounding_probe.py $r/model.pt $G/probe_rendered $G/probe_envstate.parquet > probe_$r.txt
done
