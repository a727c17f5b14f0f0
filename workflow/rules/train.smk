# Policies: pretrain each backbone once per scale (multi-task, L_fm only, so phase labels are
# not an input), then fine-tune every method x seed from it with the backbone frozen.
# Pretraining reads the broad pretraining split when scales.<S>.data.pretrain is set (it is
# disjoint from the fine-tuning demos, so nothing is held out of it); otherwise the fine-tuning
# demos minus their validation episodes. Fine-tuning writes validation L_fm along the run.
PRETRAIN_SPLIT = "pretrain_rendered" if SCALE_CFG["data"].get("pretrain") else "rendered"
PRETRAIN_HOLDOUT = "--holdout-episodes 0" if PRETRAIN_SPLIT == "pretrain_rendered" else ""


rule pretrain:
    input:
        demos=expand(f"{RESULTS}/{PRETRAIN_SPLIT}/{{task}}", task=TASKS),
        code=TRAIN_CODE,
    output:
        directory(f"{RESULTS}/pretrain/{{backbone}}"),
    wildcard_constraints:
        backbone="pi0|pi05",
    params:
        config=RESOLVED_CONFIG,
        scale=SCALE,
        settings=as_json([SCALE_CFG["model"], SCALE_CFG["train"], config["model_common"]]),
        seed=config["seed"],
        holdout=PRETRAIN_HOLDOUT,
    benchmark:
        f"{RESULTS}/benchmarks/pretrain/{{backbone}}.tsv"
    log:
        f"{RESULTS}/logs/pretrain/{{backbone}}.log",
    conda:
        CONDA_ENV
    resources:
        **resources_of("pretrain"),
    shell:
        "pamae train --stage pretrain --method {wildcards.backbone} --seed {params.seed} --config {params.config}"
        " --scale {params.scale} --demos {input.demos} --out {output} --overwrite {params.holdout}"
        " > {log} 2>&1"


rule finetune:
    input:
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
        settings=lambda w: as_json(
            [config["methods"][w.method], SCALE_CFG["model"], SCALE_CFG["train"], config["model_common"]]
        ),
    benchmark:
        f"{RESULTS}/benchmarks/finetune/{{method}}/seed{{seed}}.tsv"
    log:
        f"{RESULTS}/logs/finetune/{{method}}/seed{{seed}}.log",
    conda:
        CONDA_ENV
    resources:
        **resources_of("finetune"),
    shell:
        "pamae train --stage finetune --method {wildcards.method} --seed {wildcards.seed}"
        " --config {params.config} --scale {params.scale} --init {input.pretrained}/model.pt"
        " --demos {input.demos} --labels {input.labels} --out {output} --overwrite > {log} 2>&1"
