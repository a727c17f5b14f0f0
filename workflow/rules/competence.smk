# The competence ladder (reports/competence.csv): PAMAE(pi0) and pi0 also fine-tuned for
# report.competence_fractions (multiples) of the scale's fine-tuning steps, from the workflow's
# own pretraining, and evaluated on the first seed's trial states; the level of the full budget
# is the workflow's own fine-tunes and evaluations. pamae competence pairs them level by level.
#   snakemake -c2 competence
rule competence:
    input:
        f"{REPORTS}/competence.csv",


rule ladder_finetune:
    input:
        unpack(lambda w: training_inputs("demos", backbone_of(w.method))),
        pretrained=lambda w: f"{RESULTS}/pretrain/{backbone_of(w.method)}",
        demos=expand(f"{RESULTS}/rendered/{{task}}", task=TASKS),
        labels=expand(f"{RESULTS}/labels/{{task}}.parquet", task=TASKS),
        code=code_inputs(COMMANDS["train"][0], "pamae.common.config_override"),
    output:
        directory(f"{LADDER_ROOT}/methods/{{method}}/seed{{seed}}/train"),
    wildcard_constraints:
        method="|".join(LADDER_METHODS),
        steps=r"\d+",
    params:
        # the resolved config with the level's fine-tuning steps, written by the job itself
        config=lambda w: f"{PARTIAL}/competence/{w.steps}/{w.method}-seed{w.seed}.yaml",
        scale=SCALE,
        settings=lambda w: reads("ladder_finetune", method=w.method),  # the steps are the wildcard's
        env_state=env_state_flag,
        layouts=layouts_flag,
        command=TRAIN_COMMAND,
        device=DEVICE,
        work_dir=lambda w: f"{PARTIAL}/competence/{w.steps}/finetune/{w.method}/seed{w.seed}",
    benchmark:
        f"{LADDER_ROOT}/benchmarks/finetune/{{method}}/seed{{seed}}.tsv"
    log:
        f"{LADDER_ROOT}/logs/finetune/{{method}}/seed{{seed}}.log",
    conda:
        CONDA_ENV
    resources:
        **resources_of("finetune"),
    shell:
        f"python -m pamae.common.config_override --config {RESOLVED_CONFIG}"
        f" --set scales.{SCALE}.train.finetune.steps={{wildcards.steps}} --out {{params.config}} && "
        + FINETUNE_SHELL


rule ladder_evaluate:
    input:
        train=f"{LADDER_ROOT}/methods/{{method}}/seed{{seed}}/train",
        code=EVAL_CODE,
    output:
        episodes=f"{LADDER_ROOT}/methods/{{method}}/seed{{seed}}/eval/{{task}}.parquet",
        routing=f"{LADDER_ROOT}/methods/{{method}}/seed{{seed}}/eval/{{task}}.routing.parquet",
    wildcard_constraints:
        method="|".join(LADDER_METHODS),
        steps=r"\d+",
    params:
        config=RESOLVED_CONFIG,
        scale=SCALE,
        device=DEVICE,
        settings=lambda w: reads("ladder_evaluate", method=w.method),
    benchmark:
        f"{LADDER_ROOT}/benchmarks/eval/{{method}}/seed{{seed}}/{{task}}.tsv"
    log:
        f"{LADDER_ROOT}/logs/eval/{{method}}/seed{{seed}}/{{task}}.log",
    conda:
        CONDA_ENV
    resources:
        **resources_of("evaluate"),
    shell:
        EVAL_SHELL


rule competence_table:
    input:
        episodes=[file for steps in [*LADDER_STEPS, FULL_STEPS] for file in ladder_episodes(steps)],
        paper=[str(REPO / "reports" / "paper" / name) for name in ("table1.csv", "table2.csv")],
        code=command_code("competence"),
    output:
        table=reported(f"{REPORTS}/competence.csv", "competence", "Competence"),
        growth=f"{REPORTS}/competence_growth.csv",
        figure=reported(f"{REPORTS}/figures/competence.png", "competence_figure", "Competence"),
    params:
        config=RESOLVED_CONFIG,
        scale=SCALE,
        settings=reads("competence_table"),
        levels=ladder_levels,
        paper=lambda w, input: Path(input.paper[0]).parent,
    log:
        f"{RESULTS}/logs/competence.log",
    conda:
        CONDA_ENV
    resources:
        **resources_of("default"),
    shell:
        "pamae competence --config {params.config} --scale {params.scale} {params.levels} --paper {params.paper}"
        " --out {output.table} --growth-out {output.growth} --figure {output.figure} > {log} 2>&1"
