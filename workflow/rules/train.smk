# Policies: pretrain each backbone once per scale (multi-task, L_fm only, so phase labels are
# not an input), then fine-tune every method x seed from it, backbone included.
# Pretraining reads the broad pretraining split when scales.<S>.data.pretrain is set (it is
# disjoint from the fine-tuning demos, so nothing is held out of it); otherwise the fine-tuning
# demos minus their validation episodes. Fine-tuning writes validation L_fm along the run.
PRETRAIN_SPLIT = "pretrain_rendered" if SCALE_CFG["data"].get("pretrain") else "rendered"
# the demos split pretraining reads, whose env-state files and layouts it reads
PRETRAIN_DEMOS = PRETRAIN_SPLIT.replace("rendered", "demos")
PRETRAIN_HOLDOUT = "--holdout-episodes 0" if PRETRAIN_SPLIT == "pretrain_rendered" else ""
# scales.<S>.device and train.processes: more than one process starts the job under torchrun,
# data-parallel (pamae.common.distributed; docs/gpu.md)
DEVICE = SCALE_CFG["device"]
# A job trains in results/<scale>/partial/... and moves it to its output when complete: Snakemake
# deletes the output of a killed job, not this, so the rerun resumes from the last checkpoint
# when the settings and code are unchanged (pamae train --work-dir), instead of from step 0.
PARTIAL = f"{RESULTS}/partial"
PROCESSES = SCALE_CFG["train"]["processes"]
TRAIN_COMMAND = (
    "pamae train" if PROCESSES == 1 else f"torchrun --standalone --nproc-per-node {PROCESSES} -m pamae train"
)
# The training command lines, shared with the diagnostic studies (diagnostics.smk): a rule gives
# `env_state` and `layouts` (env_state_flag, layouts_flag over the inputs of `training_inputs`)
# and the config its job reads.
PRETRAIN_SHELL = (
    "{params.command} --stage pretrain --method {wildcards.backbone} --seed {params.seed} --config {params.config}"
    " --scale {params.scale} --demos {input.demos} {params.env_state} {params.layouts} --out {output} --overwrite"
    " {params.holdout} --device {params.device} --work-dir {params.work_dir} > {log} 2>&1"
)
FINETUNE_SHELL = (
    "{params.command} --stage finetune --method {wildcards.method} --seed {wildcards.seed}"
    " --config {params.config} --scale {params.scale} --init {input.pretrained}/model.pt"
    " --demos {input.demos} --labels {input.labels} {params.env_state} {params.layouts} --out {output} --overwrite"
    " --device {params.device} --work-dir {params.work_dir} > {log} 2>&1"
)


rule pretrain:
    input:
        unpack(lambda w: training_inputs(PRETRAIN_DEMOS, w.backbone)),
        demos=expand(f"{RESULTS}/{PRETRAIN_SPLIT}/{{task}}", task=TASKS),
        code=TRAIN_CODE,
    output:
        directory(f"{RESULTS}/pretrain/{{backbone}}"),
    wildcard_constraints:
        # every variant but the privileged ones (pretrain_privileged: docs/diagnostics.md)
        backbone="|".join(name for name, design in VARIANTS.items() if not design.privileged),
    params:
        config=RESOLVED_CONFIG,
        scale=SCALE,
        settings=reads("pretrain"),
        seed=config["seed"],
        holdout=PRETRAIN_HOLDOUT,
        env_state=env_state_flag,
        layouts=layouts_flag,
        command=TRAIN_COMMAND,
        device=DEVICE,
        work_dir=lambda w: f"{PARTIAL}/pretrain/{w.backbone}",
    benchmark:
        f"{RESULTS}/benchmarks/pretrain/{{backbone}}.tsv"
    log:
        f"{RESULTS}/logs/pretrain/{{backbone}}.log",
    conda:
        CONDA_ENV
    resources:
        **resources_of("pretrain"),
    shell:
        PRETRAIN_SHELL


rule finetune:
    input:
        unpack(lambda w: training_inputs("demos", backbone_of(w.method))),
        pretrained=lambda w: f"{RESULTS}/pretrain/{backbone_of(w.method)}",
        demos=expand(f"{RESULTS}/rendered/{{task}}", task=TASKS),
        labels=expand(f"{RESULTS}/labels/{{task}}.parquet", task=TASKS),
        code=TRAIN_CODE,
    output:
        directory(f"{RESULTS}/methods/{{method}}/seed{{seed}}/train"),
    wildcard_constraints:
        method="|".join(TRAINED_METHODS),  # a positive control is never fine-tuned
    params:
        config=RESOLVED_CONFIG,
        scale=SCALE,
        settings=lambda w: reads("finetune", method=w.method),
        env_state=env_state_flag,
        layouts=layouts_flag,
        command=TRAIN_COMMAND,
        device=DEVICE,
        work_dir=lambda w: f"{PARTIAL}/finetune/{w.method}/seed{w.seed}",
    benchmark:
        f"{RESULTS}/benchmarks/finetune/{{method}}/seed{{seed}}.tsv"
    log:
        f"{RESULTS}/logs/finetune/{{method}}/seed{{seed}}.log",
    conda:
        CONDA_ENV
    resources:
        **resources_of("finetune"),
    shell:
        FINETUNE_SHELL
