# The diagnostic studies of docs/diagnostics.md, as rules beside the workflow's; never in `all`.
#   snakemake -c2 privileged    pi0 whose backbone also reads the simulator's object state
#                               (pi0_privileged), and PAMAE on it, on the workflow's trial states
#   snakemake -c2 pi05_study    pi0.5's design choices one at a time, every backbone pretrained at
#                               diagnostics.pi05_pretrain_steps (fine-tuning as the scale says)
# then `python studies/diagnostics.py compare --results results/<scale>` pairs them. The jobs run
# the workflow's own command lines (PRETRAIN_SHELL, FINETUNE_SHELL, EVAL_SHELL) on its stores.
PRIVILEGED_BACKBONES = [name for name, design in VARIANTS.items() if design.privileged]
PRIVILEGED_METHODS = [m for m, e in DIAGNOSTIC_METHODS.items() if e["backbone"] in PRIVILEGED_BACKBONES]
# the study's backbones: pi0, pi0.5 and each variant of pi0.5 that changes one design choice
PI05_STUDY = ["pi0", "pi05", "pi05_zscore_actions", "pi05_state_expert", "pi05_fused_time"]
PI05_STEPS = config.get("diagnostics", {}).get("pi05_pretrain_steps")
PI05_ROOT = f"{RESULTS}/diagnostics/pi05_steps{{steps}}"


rule privileged:
    input:
        expand(
            f"{RESULTS}/methods/{{method}}/seed{{seed}}/eval/{{task}}.parquet",
            method=[*PRIVILEGED_METHODS, "pi0", "pamae_pi0"],
            seed=SEEDS,
            task=TASKS,
        ),


rule pi05_study:
    input:
        expand(
            f"{PI05_ROOT}/methods/{{method}}/seed{{seed}}/eval/{{task}}.parquet",
            steps=[PI05_STEPS] if PI05_STEPS else [],
            method=PI05_STUDY,
            seed=config["seed"],
            task=TASKS,
        ),


rule pretrain_privileged:
    input:
        unpack(lambda w: training_inputs(PRETRAIN_DEMOS, w.backbone)),
        demos=expand(f"{RESULTS}/{PRETRAIN_SPLIT}/{{task}}", task=TASKS),
        code=TRAIN_CODE,
    output:
        directory(f"{RESULTS}/pretrain/{{backbone}}"),
    wildcard_constraints:
        backbone="|".join(PRIVILEGED_BACKBONES),
    params:
        config=RESOLVED_CONFIG,
        scale=SCALE,
        settings=reads("pretrain_privileged"),
        seed=config["seed"],
        holdout=PRETRAIN_HOLDOUT,
        env_state=env_state_flag,
        layouts=layouts_flag,
        command=TRAIN_COMMAND,
        device=DEVICE,
        work_dir=lambda w: f"{PARTIAL}/pretrain/{w.backbone}",
    log:
        f"{RESULTS}/logs/pretrain/{{backbone}}.log",
    conda:
        CONDA_ENV
    resources:
        **resources_of("pretrain"),
    shell:
        PRETRAIN_SHELL


rule finetune_diagnostic:
    input:
        unpack(lambda w: training_inputs("demos", backbone_of(w.method))),
        pretrained=lambda w: f"{RESULTS}/pretrain/{backbone_of(w.method)}",
        demos=expand(f"{RESULTS}/rendered/{{task}}", task=TASKS),
        labels=expand(f"{RESULTS}/labels/{{task}}.parquet", task=TASKS),
        code=TRAIN_CODE,
    output:
        directory(f"{RESULTS}/methods/{{method}}/seed{{seed}}/train"),
    wildcard_constraints:
        method="|".join(DIAGNOSTIC_METHODS) or "(?!)",  # (?!): matches nothing
    params:
        config=RESOLVED_CONFIG,
        scale=SCALE,
        settings=lambda w: reads("finetune_diagnostic", method=w.method),
        env_state=env_state_flag,
        layouts=layouts_flag,
        command=TRAIN_COMMAND,
        device=DEVICE,
        work_dir=lambda w: f"{PARTIAL}/finetune/{w.method}/seed{w.seed}",
    log:
        f"{RESULTS}/logs/finetune/{{method}}/seed{{seed}}.log",
    conda:
        CONDA_ENV
    resources:
        **resources_of("finetune"),
    shell:
        FINETUNE_SHELL


# ----- the pi0.5 study: the workflow's config with its own pretraining length --------------------


rule pi05_config:
    output:
        f"{PI05_ROOT}/config.yaml",
    wildcard_constraints:
        steps=r"\d+",
    params:
        settings=reads("pi05_config"),
        text=pi05_config_text,
    log:
        f"{PI05_ROOT}/logs/config.log",
    conda:
        CONDA_ENV
    shell:
        "printf '%s' {params.text:q} > {output} 2> {log}"


rule pi05_pretrain:
    input:
        unpack(lambda w: training_inputs(PRETRAIN_DEMOS, w.backbone)),
        config=f"{PI05_ROOT}/config.yaml",
        demos=expand(f"{RESULTS}/{PRETRAIN_SPLIT}/{{task}}", task=TASKS),
        code=TRAIN_CODE,
    output:
        directory(f"{PI05_ROOT}/pretrain/{{backbone}}"),
    wildcard_constraints:
        backbone="|".join(PI05_STUDY),
    params:
        config=lambda w, input: input.config,
        scale=SCALE,
        settings=reads("pi05_pretrain"),
        seed=config["seed"],
        holdout=PRETRAIN_HOLDOUT,
        env_state=env_state_flag,
        layouts=layouts_flag,
        command=TRAIN_COMMAND,
        device=DEVICE,
        work_dir=lambda w: f"{PI05_ROOT.format(steps=w.steps)}/partial/pretrain/{w.backbone}",
    log:
        f"{PI05_ROOT}/logs/pretrain/{{backbone}}.log",
    conda:
        CONDA_ENV
    resources:
        **resources_of("pretrain"),
    shell:
        PRETRAIN_SHELL


rule pi05_finetune:
    input:
        unpack(lambda w: training_inputs("demos", w.method)),
        config=f"{PI05_ROOT}/config.yaml",
        pretrained=f"{PI05_ROOT}/pretrain/{{method}}",
        demos=expand(f"{RESULTS}/rendered/{{task}}", task=TASKS),
        labels=expand(f"{RESULTS}/labels/{{task}}.parquet", task=TASKS),
        code=TRAIN_CODE,
    output:
        directory(f"{PI05_ROOT}/methods/{{method}}/seed{{seed}}/train"),
    wildcard_constraints:
        method="|".join(PI05_STUDY),
    params:
        config=lambda w, input: input.config,
        scale=SCALE,
        settings=lambda w: reads("pi05_finetune", method=w.method),
        env_state=env_state_flag,
        layouts=layouts_flag,
        command=TRAIN_COMMAND,
        device=DEVICE,
        work_dir=lambda w: f"{PI05_ROOT.format(steps=w.steps)}/partial/finetune/{w.method}/seed{w.seed}",
    log:
        f"{PI05_ROOT}/logs/finetune/{{method}}/seed{{seed}}.log",
    conda:
        CONDA_ENV
    resources:
        **resources_of("finetune"),
    shell:
        FINETUNE_SHELL


rule pi05_evaluate:
    input:
        config=f"{PI05_ROOT}/config.yaml",
        train=f"{PI05_ROOT}/methods/{{method}}/seed{{seed}}/train",
        code=EVAL_CODE,
    output:
        episodes=f"{PI05_ROOT}/methods/{{method}}/seed{{seed}}/eval/{{task}}.parquet",
        routing=f"{PI05_ROOT}/methods/{{method}}/seed{{seed}}/eval/{{task}}.routing.parquet",
    params:
        config=lambda w, input: input.config,
        scale=SCALE,
        settings=lambda w: reads("pi05_evaluate", method=w.method),
        device=DEVICE,
    log:
        f"{PI05_ROOT}/logs/eval/{{method}}/seed{{seed}}/{{task}}.log",
    conda:
        CONDA_ENV
    resources:
        **resources_of("evaluate"),
    shell:
        EVAL_SHELL
