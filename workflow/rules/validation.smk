# Held-out validation L_fm of every fine-tuned method (the cheap, precise signal of action
# quality that the protocol is chosen on; rollouts confirm it).


rule validation_report:
    input:
        runs=expand(f"{RESULTS}/methods/{{method}}/seed{{seed}}/train", method=TRAINED_METHODS, seed=SEEDS),
        code=command_code("validation-report"),
    output:
        table=reported(f"{REPORTS}/validation.csv", "validation", "Validation"),
        figure=reported(f"{REPORTS}/figures/validation_curves.png", "validation", "Validation"),
    params:
        config=RESOLVED_CONFIG,
        scale=SCALE,
        settings=reads("validation_report"),
    log:
        f"{RESULTS}/logs/validation_report.log",
    conda:
        CONDA_ENV
    resources:
        **resources_of("validation_report"),
    shell:
        "pamae validation-report --config {params.config} --scale {params.scale} --runs {input.runs}"
        " --out {output.table} --figure {output.figure} > {log} 2>&1"
