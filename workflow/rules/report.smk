# The paper's tables and figures, regenerated from the evaluation outputs.


rule report:
    input:
        episodes=eval_outputs(".parquet"),
        routing=eval_outputs(".routing.parquet"),
        references=REFERENCE_OUTPUTS,
        summaries=expand(f"{RESULTS}/methods/{{method}}/summary.csv", method=METHODS),
        paper=[
            str(REPO / "reports" / "paper" / name) for name in ("table1.csv", "table2.csv", "routing.csv")
        ],
        code=command_code("report"),
    output:
        table1=reported(f"{REPORTS}/table1.csv", "table1", "Tables"),
        table2=reported(f"{REPORTS}/table2.csv", "table2", "Tables"),
        routing=reported(f"{REPORTS}/routing.csv", "routing", "Tables"),
        success=reported(f"{REPORTS}/success.csv", "success", "Tables"),
        averages=f"{REPORTS}/averages.csv",
        claims=reported(f"{REPORTS}/claims.csv", "claims", "Claims"),
        comparison=reported(f"{REPORTS}/comparison.md", "comparison", "Claims"),
    params:
        config=RESOLVED_CONFIG,
        scale=SCALE,  # the headings
        paper=lambda w, input: Path(input.paper[0]).parent,
        out_dir=lambda w, output: Path(output.table1).parent,
        settings=reads("report"),  # the tables' methods and labels in order, the PAMAE variants
    log:
        f"{RESULTS}/logs/report.log",
    conda:
        CONDA_ENV
    resources:
        **resources_of("report"),
    shell:
        "pamae report --config {params.config} --scale {params.scale} --episodes {input.episodes}"
        " --routing {input.routing} --references {input.references} --paper {params.paper}"
        " --out-dir {params.out_dir} > {log} 2>&1"


rule params_table:
    input:
        code=code_inputs("pamae.models.param_counts"),
    output:
        reported(f"{REPORTS}/params.csv", "params", "Tables"),
    params:
        config=RESOLVED_CONFIG,
        scale=SCALE,
        settings=reads("params_table"),
    log:
        f"{RESULTS}/logs/params.log",
    conda:
        CONDA_ENV
    resources:
        **resources_of("params_table"),
    shell:
        "python -m pamae.models.param_counts --config {params.config} --scale {params.scale} --csv {output} > {log} 2>&1"


rule figures:
    input:
        success=f"{REPORTS}/success.csv",
        routing=eval_outputs(".routing.parquet"),
        losses=expand(f"{RESULTS}/methods/{{method}}/seed{{seed}}/train", method=TRAINED_METHODS, seed=SEEDS),
        code=command_code("figures"),
    output:
        success=reported(f"{REPORTS}/figures/success.png", "figures", "Figures"),
        usage=reported(f"{REPORTS}/figures/expert_usage.png", "figures", "Figures"),
        curves=reported(f"{REPORTS}/figures/training_curves.png", "figures", "Figures"),
    params:
        config=RESOLVED_CONFIG,
        scale=SCALE,
        losses=lambda w, input: [f"{run}/losses.csv" for run in input.losses],
        out_dir=lambda w, output: Path(output.success).parent,
        settings=reads("figures"),  # the expert-usage figure's rows: the PAMAE variants
    log:
        f"{RESULTS}/logs/figures.log",
    conda:
        CONDA_ENV
    resources:
        **resources_of("figures"),
    shell:
        "pamae figures --config {params.config} --scale {params.scale} --success {input.success}"
        " --routing {input.routing} --losses {params.losses} --out-dir {params.out_dir} > {log} 2>&1"
