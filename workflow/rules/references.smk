# Reference rows of Table I: the scripted expert and the blind replay of a training demo, on
# every (seed, task) trial state the methods are evaluated on (pamae.evaluation.references). No
# policy, no rendering: 1.5-3 minutes per 50-trial job (docs/references.md).

# every reference episode file the report reads (references x seeds x tasks)
REFERENCE_OUTPUTS = expand(
    f"{RESULTS}/references/{{reference}}/seed{{seed}}/{{task}}.parquet",
    reference=list(config["report"]["references"]),
    seed=SEEDS,
    task=TASKS,
)


rule reference:
    input:
        # the replay reference replays a demo of the task's fine-tuning store; the expert reads none
        unpack(lambda w: {"demos": f"{RESULTS}/demos/{w.task}"} if w.reference == "replay" else {}),
        code=task_code("reference"),
    output:
        f"{RESULTS}/references/{{reference}}/seed{{seed}}/{{task}}.parquet",
    wildcard_constraints:
        reference="expert|replay",
    params:
        config=RESOLVED_CONFIG,
        scale=SCALE,
        settings=reads("reference"),  # what the job reads (pamae reference's SETTINGS)
        demos=lambda w, input: f"--demos {input.demos}" if "demos" in input.keys() else "",
    benchmark:
        f"{RESULTS}/benchmarks/references/{{reference}}/seed{{seed}}/{{task}}.tsv"
    log:
        f"{RESULTS}/logs/references/{{reference}}/seed{{seed}}/{{task}}.log",
    conda:
        CONDA_ENV
    resources:
        **resources_of("reference"),
    shell:
        "pamae reference --config {params.config} --scale {params.scale} --reference {wildcards.reference}"
        " --task {wildcards.task} --seed {wildcards.seed} {params.demos} --out {output} --overwrite > {log} 2>&1"
