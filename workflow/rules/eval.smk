# Seeded closed-loop rollouts: every method x seed x task on the same trial states. A positive
# control (kind control) evaluates the checkpoint of the method it is `of`, with action noise.
# the evaluation command line, shared with the diagnostic studies (diagnostics.smk)
EVAL_SHELL = (
    "pamae eval --config {params.config} --scale {params.scale} --policy {input.train}/model.pt"
    " --method {wildcards.method} --task {wildcards.task} --seed {wildcards.seed} --device {params.device}"
    " --out {output.episodes} --routing-out {output.routing} > {log} 2>&1"
)


rule evaluate:
    input:
        train=lambda w: f"{RESULTS}/methods/{policy_method(w.method)}/seed{w.seed}/train",
        code=EVAL_CODE,
    output:
        episodes=f"{RESULTS}/methods/{{method}}/seed{{seed}}/eval/{{task}}.parquet",
        routing=f"{RESULTS}/methods/{{method}}/seed{{seed}}/eval/{{task}}.routing.parquet",
    params:
        config=RESOLVED_CONFIG,
        scale=SCALE,
        device=DEVICE,
        settings=lambda w: reads("evaluate", method=w.method),  # pamae eval's SETTINGS, the action noise
    benchmark:
        f"{RESULTS}/benchmarks/eval/{{method}}/seed{{seed}}/{{task}}.tsv"
    log:
        f"{RESULTS}/logs/eval/{{method}}/seed{{seed}}/{{task}}.log",
    conda:
        CONDA_ENV
    resources:
        **resources_of("evaluate"),
    shell:
        EVAL_SHELL


rule method_summary:
    input:
        episodes=lambda w: expand(
            f"{RESULTS}/methods/{w.method}/seed{{seed}}/eval/{{task}}.parquet", seed=SEEDS, task=TASKS
        ),
        code=command_code("method-summary"),
    output:
        f"{RESULTS}/methods/{{method}}/summary.csv",
    params:
        config=RESOLVED_CONFIG,
        scale=SCALE,
        settings=reads("method_summary"),
    log:
        f"{RESULTS}/logs/method_summary/{{method}}.log",
    conda:
        CONDA_ENV
    resources:
        **resources_of("method_summary"),
    shell:
        "pamae method-summary --config {params.config} --scale {params.scale} --episodes {input.episodes}"
        " --out {output} > {log} 2>&1"
