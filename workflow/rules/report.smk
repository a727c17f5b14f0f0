# The paper's tables and figures, regenerated from the evaluation outputs.


rule report:
    input:
        episodes=eval_outputs(".parquet"),
        routing=eval_outputs(".routing.parquet"),
        summaries=expand(f"{RESULTS}/methods/{{method}}/summary.csv", method=METHODS),
        paper=[
            str(REPO / "reports" / "paper" / name) for name in ("table1.csv", "table2.csv", "routing.csv")
        ],
        code=code("report.py", "metrics.py"),
    output:
        table1="reports/table1.csv",
        table2="reports/table2.csv",
        routing="reports/routing.csv",
        success="reports/success.csv",
        averages="reports/averages.csv",
        claims="reports/claims.csv",
        comparison="reports/comparison.md",
    params:
        scale=SCALE,
        paper=lambda w, input: Path(input.paper[0]).parent,
    log:
        f"{RESULTS}/logs/report.log",
    conda:
        CONDA_ENV
    shell:
        "pamae report --episodes {input.episodes} --routing {input.routing} --paper {params.paper}"
        " --scale {params.scale} --out-dir reports > {log} 2>&1"


rule params_table:
    input:
        code=code(*MODEL_CODE),
    output:
        "reports/params.csv",
    params:
        config=RESOLVED_CONFIG,
        scale=SCALE,
        settings=as_json([SCALE_CFG["model"], config["model_common"], config["methods"]]),
    log:
        f"{RESULTS}/logs/params.log",
    conda:
        CONDA_ENV
    shell:
        "python -m pamae.models.summary --config {params.config} --scale {params.scale} --csv {output} > {log} 2>&1"


rule figures:
    input:
        success="reports/success.csv",
        routing=eval_outputs(".routing.parquet"),
        losses=expand(f"{RESULTS}/methods/{{method}}/seed{{seed}}/train", method=TRAINED_METHODS, seed=SEEDS),
        code=code("figures.py", "report.py", "metrics.py"),
    output:
        success="reports/figures/success.png",
        usage="reports/figures/expert_usage.png",
        curves="reports/figures/training_curves.png",
    params:
        losses=lambda w, input: [f"{run}/losses.csv" for run in input.losses],
        out_dir=lambda w, output: Path(output.success).parent,
    log:
        f"{RESULTS}/logs/figures.log",
    conda:
        CONDA_ENV
    shell:
        "pamae figures --success {input.success} --routing {input.routing} --losses {params.losses}"
        " --out-dir {params.out_dir} > {log} 2>&1"
