# PAMAE replication: one file for every hyper-parameter, validated against
# workflow/schemas/config.schema.yaml (unknown keys and wrong types stop the run).
# Pick a scale with `--config scale=NAME`; scales change sizes, counts and the task randomization
# factor only, never code paths.

scale: cpu

# The scale whose tables and figures are committed under reports/; a run at any other scale
# writes its own under results/<scale>/reports/ and never touches reports/.
published_scale: cpu

# Base seed: pretraining uses it, fine-tuning seed i (i < scales.<S>.eval.seeds) uses seed + i,
# and evaluation trial t of training seed s starts from env seed eval_seed_start + s * trials + t.
seed: 0

tasks: [table_cleaning, drawer_cycle, lid_open, shelf_insert, cup_upright]

# Demo seeds start at data.demo_seed_start; evaluation seeds start at eval_seed_start (disjoint).
eval_seed_start: 1000000

# Rule-based phase labels (paper Sec. III-C), in robosuite units: g_t in [0, 1] (1 open),
# v_t = eef displacement per control step in metres.
phase_labels:
  delta_g: 0.02    # gripper closing: g_t - g_{t-1} < -delta_g marks contact onset t_c
  delta_v: 0.003   # transport: eef moves more than this per step ...
  delta_c: 0.85    # ... with the gripper closed (g_t below this)

scales:
  smoke:
    data:
      demos_per_task: 2
      demo_seed_start: 0
      max_attempts_factor: 3
      image_size: 32
      randomization: 1.0
      layouts: {count: 4, seed_start: 300000}
      pretrain: {demos_per_task: 2, demo_seed_start: 500000, randomization: 1.0, layouts: {count: 16, seed_start: 700000}}
    model:
      width: 32
      heads: 2
      mlp_ratio: 2
      backbone_layers: 1
      expert_layers: 1
      expert_width: 32
      image_channels: [8, 16]
      image_grid: 2
    train:
      pretrain: {steps: 20, batch_size: 8, lr: 1.0e-3, warmup_steps: 2}
      finetune: {steps: 20, batch_size: 8, lr: 1.0e-3, head_lr: 1.0e-2, backbone_lr: 1.0e-3, warmup_steps: 2}
      weight_decay: 0.01
      grad_clip: 1.0
      checkpoint_every: 10
      log_every: 1
      validation_episodes: 1
    # seeds: fine-tuning seeds per method; trials: rollouts per (seed, task); execute: E of H;
    # max_steps: episode time limit (null: the task's own horizon); batch: trials run in lockstep
    # by one process, one policy call per re-plan (null: all of them; results do not depend on it)
    eval: {seeds: 1, trials: 1, execute: 8, max_steps: 48, batch: null}
    device: cpu
    resources: {default: {mem_mb: 2000, runtime: 10}}
  cpu:
    data:
      demos_per_task: 60
      demo_seed_start: 0
      image_size: 84
      # continuous task ranges (object poses, fixture jitter) shrunk to 10% about their middle:
      # at the full ranges the cpu-scale policies succeeded in 0 of 150 rollouts, at 20% pi0
      # averaged 18% with three tasks at 0% (README)
      randomization: 0.1
      # DART (docs/protocol.md, "Closed-loop competence on one task"): the fine-tuning demos are
      # collected with N(0, 0.1^2) noise on the executed arm actions and the expert's own
      # corrections recorded; a Drawer-Cycle pi0 trained on such demos solved 18-19 of 20 trials
      # where clean demos gave 0-1. 0.1, not 0.2: at 0.2 Shelf-Insert's expert kept 3% of its
      # attempts; at 0.1 every expert keeps at least 69%, hence 3 attempts per demo kept
      dart_noise: 0.1
      max_attempts_factor: 3
      # pretraining reads its own, disjoint and broader split (other seeds, the full task ranges):
      # pretrained on the fine-tuning demos themselves, fine-tuning had nothing left to learn and
      # every method stayed the pretrained model (docs/protocol.md)
      pretrain: {demos_per_task: 60, demo_seed_start: 500000, randomization: 1.0, layouts: {count: 1000, seed_start: 700000}}
      # the first frames of 1000 more scenes per task and split (`pamae layouts`, no demo: 7 s a
      # task), which every backbone's grounding head co-trains on in the stage reading that split
      # (model_common.grounding_weight): on Table-Cleaning's 60 demos alone the head found the
      # named object on 12 of 40 unseen scenes; co-trained on layouts, 40 of 40, and the protocol's
      # two stages on that task alone solved 7 of 50 trials at E = 8 and 14 at E = 2, against
      # pi0's 2 and 0 (docs/protocol.md, "Teaching the binding on rendered layouts"); 1000 did
      # as well as 8000. Seeds disjoint from the demos' and the trials'
      layouts: {count: 1000, seed_start: 300000}
    model:
      width: 64
      heads: 4
      mlp_ratio: 4
      backbone_layers: 2
      expert_layers: 2
      expert_width: 64
      image_channels: [32, 64, 64]
      image_grid: 3
    train:
      # 24000 pretraining steps (~13 epochs of the 5 tasks' frames): at 6000 pi0 solved 3 of 50
      # seed-0 trials, at 12000 7 of 50 (README); the policies failed even on demo start states
      pretrain: {steps: 24000, batch_size: 32, lr: 5.0e-4, warmup_steps: 200, ema_decay: 0.999}
      # 6000 fine-tuning steps (2.8 epochs of the 5 tasks' frames): at 3000, validation L_fm of the
      # fully fine-tuned pi0 still fell 2.3% over the last 500 steps, and single-task pi0 needed
      # about 11 epochs of DART demos to solve Drawer-Cycle (docs/protocol.md)
      # EMA of the weights (0.999), scored and evaluated: never worse than the raw weights in the
      # single-task study, +0.10 staged progress on clean demos (docs/protocol.md)
      finetune: {steps: 6000, batch_size: 32, lr: 3.0e-4, head_lr: 3.0e-3, backbone_lr: 1.0e-4, warmup_steps: 100, ema_decay: 0.999}
      weight_decay: 0.01
      grad_clip: 1.0
      checkpoint_every: 500
      log_every: 10
      validation_episodes: 6
    # 2 seeds x 50 trials x 5 tasks = 500 matched episodes per comparison: a minimum detectable
    # difference of about 6 points at a discordant fraction of 0.25 (10 with 20 trials, 14 with
    # 10; docs/protocol.md), inside the paper's 5-9 point gains. Batches of 10: a batch of 50
    # builds 50 envs (~0.3 s each) for no faster a job (benchmarks/bench_eval.py --batch).
    # Execute 2 of the 16 actions, then re-plan: on seed 0's 250 trial states E = 2 against 8
    # raised pi0 from 30.0% to 42.4% (b = 71, c = 40, p = 0.004) and PAMAE(pi0) from 25.6% to
    # 43.2% (p = 2e-5), for about 1.9x the evaluation time (docs/protocol.md, "The grounding
    # recipe in the protocol"); the paper does not say how many it executes
    eval: {seeds: 2, trials: 50, execute: 2, max_steps: null, batch: 10}
    # the published numbers are CPU numbers: a GPU would give slightly different ones
    device: cpu
    # what each job asks a scheduler for (profiles/slurm): MB of memory, minutes of run time;
    # about 3x the largest figure measured on 2 cores (render 1.4 GB and 11 min, pretraining
    # 45 min, a 50-trial evaluation 2 min); local runs schedule by --cores alone
    resources:
      default: {mem_mb: 2000, runtime: 15}
      collect: {mem_mb: 2000, runtime: 30}
      render: {mem_mb: 4000, runtime: 40}
      pretrain: {mem_mb: 8000, runtime: 150}
      finetune: {mem_mb: 6000, runtime: 120}
      evaluate: {mem_mb: 4000, runtime: 20}
      video: {mem_mb: 4000, runtime: 20}
  paper:
    data:
      demos_per_task: 200
      demo_seed_start: 0
      max_attempts_factor: 2
      image_size: 256
      randomization: 1.0
      layouts: {count: 1000, seed_start: 300000}
      pretrain: {demos_per_task: 200, demo_seed_start: 500000, randomization: 1.0, layouts: {count: 1000, seed_start: 700000}}
    model:
      width: 256
      heads: 8
      mlp_ratio: 4
      backbone_layers: 6
      expert_layers: 4
      expert_width: 256
      image_channels: [64, 128, 256, 256]
      image_grid: 4
    train:
      pretrain: {steps: 100000, batch_size: 64, lr: 3.0e-4, warmup_steps: 2000}
      finetune: {steps: 30000, batch_size: 64, lr: 1.0e-4, head_lr: 1.0e-3, backbone_lr: 3.0e-5, warmup_steps: 1000}
      weight_decay: 0.01
      grad_clip: 1.0
      checkpoint_every: 5000
      log_every: 50
      validation_episodes: 20
    eval: {seeds: 5, trials: 20, execute: 8, max_steps: null, batch: 10}
    # training and evaluation on a GPU when the job has one (bf16 autocast; docs/gpu.md)
    device: auto
    # not measured at this scale: memory and time scaled from the cpu scale's by image area and
    # steps, never run on a GPU (docs/gpu.md); one GPU per training and evaluation job
    resources:
      default: {mem_mb: 4000, runtime: 30}
      collect: {mem_mb: 4000, runtime: 120}
      render: {mem_mb: 32000, runtime: 600}
      pretrain: {mem_mb: 64000, runtime: 4320, gpu: 1}
      finetune: {mem_mb: 32000, runtime: 1440, gpu: 1}
      evaluate: {mem_mb: 16000, runtime: 240, gpu: 1}
      video: {mem_mb: 16000, runtime: 120}

# Policy sizes shared by every scale (scales.<S>.model adds the widths and depths).
# horizon H: action chunk length; flow_steps N: Euler steps at sampling (dt = -1/N).
model_common:
  horizon: 16
  max_tokens: 16     # instruction words kept (padded / truncated)
  state_bins: 256    # pi05: each normalized state dim becomes one of 256 bin tokens
  flow_steps: 10
  # every backbone (pi0 and pi0.5 alike) has a grounding head: an auxiliary objective of this
  # weight that locates what the instruction names (PamaeTask.grounding_target, from `pamae
  # env-state` on the demos and from the layouts), trained in both stages beside L_fm and unused
  # at inference. The stand-in for the binding of words to objects that VLM pretraining gives the
  # paper's backbones; it reads the simulator's object positions at training time only
  # (docs/protocol.md, "Teaching the binding on rendered layouts"). 0: no head
  grounding_weight: 1.0

# Fine-tuning methods (paper Tables I-II). Every trained method starts from the pretrained dense
# VLA of its backbone (`pamae train --stage pretrain --method pi0|pi05`, on the pretraining split)
# and fine-tunes all of it (backbone at train.finetune.backbone_lr) on the fine-tuning demos minus
# their validation episodes.
#   kind dense:    the raw policy (pi0 / pi05): the dense action expert keeps training on L_fm.
#   kind labeled:  dense expert + phase head, L_fm + lambda_phase L_phase on the PAMAE schedule.
#   kind progress: ProgressVLA-style reimplementation: progress head + latent forward model,
#                  classifier guidance at sampling with guidance_scale.
#   kind pamae:    M experts, top-k routing, upcycled so the action module has param_ratio x the
#                  dense one's parameters; Stage 1 = stage1_fraction of the steps with
#                  L_fm + lambda_b1 L_lb, then all terms; over the last anneal_fraction of Stage 2
#                  lambda_phase, lambda_route, lambda_lb fall linearly to anneal_to of their value.
#                  Priors p^(y): one primary expert per phase, prior_primary on expert 2y,
#                  prior_secondary on 2y+1, the other M - 2 share the rest (sum < 1).
#   kind control:  positive control, not trained: `of`'s checkpoint + N(0, action_noise^2) on arm actions.
# The paper gives M = 6 and k = 3 but no loss weights; the lambdas below are our choice.
methods:
  pi0: {backbone: pi0, kind: dense}
  pi0_labeled:
    backbone: pi0
    kind: labeled
    lambda_phase: 0.1
    stage1_fraction: 0.2
    anneal_fraction: 0.3
    anneal_to: 0.1
  pi05: {backbone: pi05, kind: dense}
  progressvla:
    backbone: pi0
    kind: progress
    lambda_progress: 1.0
    lambda_forward: 1.0
    guidance_scale: 0.05
  pamae_pi0: &pamae
    backbone: pi0
    kind: pamae
    experts: 6
    top_k: 3
    param_ratio: 1.5
    upcycle_noise: 0.01
    prior_primary: 0.6
    prior_secondary: 0.3
    stage1_fraction: 0.2
    anneal_fraction: 0.3
    anneal_to: 0.1
    lambda_b1: 0.001
    lambda_phase: 0.1
    lambda_route: 0.5
    lambda_smooth: 0.1
    lambda_lb: 0.01
  pamae_pi05: {<<: *pamae, backbone: pi05}
  pamae_pi0_no_s1: {<<: *pamae, stage1_fraction: 0.0}     # -S1: the Stage-2 objective from step 0
  pamae_pi0_no_route: {<<: *pamae, lambda_route: 0.0}     # -R: no L_route
  pamae_pi0_no_phase: {<<: *pamae, lambda_phase: 0.0}     # -P: no L_phase
  # positive control: sigma from a pilot (docs/protocol.md): 0.05 cost 38% of pi0's successes
  pi0_noisy: {kind: control, of: pi0, action_noise: 0.05}

# Diagnostics (docs/diagnostics.md, `snakemake privileged` / `snakemake pi05_study`), never in the
# tables or in `all`: pi0 whose backbone also reads the simulator's object poses (`pamae env-state`), to
# measure how perception-bound a scale is, with PAMAE on it as a check of the mechanism where
# perception is not the limit; and pi0.5 with one of its design choices set as pi0's.
diagnostics:
  methods:
    pi0_privileged: {backbone: pi0_privileged, kind: dense}
    pamae_pi0_privileged: {<<: *pamae, backbone: pi0_privileged}
    pi05_zscore_actions: {backbone: pi05_zscore_actions, kind: dense}
    pi05_state_expert: {backbone: pi05_state_expert, kind: dense}
    pi05_fused_time: {backbone: pi05_fused_time, kind: dense}
    # pi0 with the grounding auxiliary objective (a study, docs/protocol.md "Teaching the binding")
    pi0_grounded: {backbone: pi0_grounded, kind: dense}
    pi0_pointing: {backbone: pi0_pointing, kind: dense}
  # pretraining steps of every backbone of `snakemake pi05_study` (fine-tuning as the scale says)
  pi05_pretrain_steps: 6000

# Rollout videos (`snakemake videos`, `pamae video`): for each of these methods and every task,
# the first successful and the first failed evaluation trial by trial seed (over the evaluated
# seeds), replayed exactly and written to <reports>/videos/<method>/<task>/; size: pixels per
# camera side in the video (the policy still observes at the scale's image size); fps 20 = real
# time at the 20 Hz control rate. Without this block there are no videos.
videos: {methods: [pi0, pamae_pi0], size: 128, fps: 20}

# The paper's tables (`pamae report`): the methods each shows, in this order, under these names
# (method: label). The routing analysis and the expert-usage figure cover every method of kind
# pamae, in `methods:` order.
report:
  table1:                   # Table I: one row per method
    pi0: pi0
    pi0_labeled: pi0 (labeled)
    pi05: pi0.5
    progressvla: ProgressVLA
    pamae_pi0: PAMAE(pi0)
    pamae_pi05: PAMAE(pi0.5)
  table2:                   # Table II: one column per method (the ablations between Base and Full)
    pi0: Base
    pamae_pi0_no_s1: "-S1"
    pamae_pi0_no_route: "-R"
    pamae_pi0_no_phase: "-P"
    pamae_pi0: Full
  # Table I's reference rows, below the methods and marked as references
  # (pamae.evaluation.references), on the methods' own trial states: what "competent" means on a
  # task (docs/references.md)
  references:
    expert: Scripted expert
    replay: Blind replay of a demo
  # the competence ladder (reports/competence.csv): PAMAE(pi0) and pi0 also fine-tuned for these
  # multiples of the scale's fine-tuning steps, from the same pretraining, on the first seed's
  # trial states: does PAMAE's gain appear, and grow, as pi0 becomes competent? 4.0 is the level
  # where pi0 is competent at the cpu scale (24000 steps: docs/protocol.md, "Where pi0's success
  # curve flattens"); at `paper` it is 120000 steps a method, drop it where the scale's own budget
  # has converged
  competence_fractions: [0.25, 0.5, 4.0]
