# Demonstrations: collect (expert, no rendering) -> render (images) -> label (phases).


rule collect:
    input:
        task_code("collect"),
    output:
        directory(f"{RESULTS}/{{split}}/{{task}}"),
    wildcard_constraints:
        split="demos|pretrain_demos",
    params:
        episodes=lambda w: split_settings(w)["demos_per_task"],
        seed=lambda w: split_settings(w)["demo_seed_start"],
        max_attempts=lambda w: int(split_settings(w)["demos_per_task"] * SCALE_CFG["data"]["max_attempts_factor"]),
        randomization=lambda w: split_settings(w).get("randomization", 1.0),
    conda:
        CONDA_ENV
    benchmark:
        f"{RESULTS}/benchmarks/collect/{{split}}/{{task}}.tsv"
    log:
        f"{RESULTS}/logs/collect/{{split}}/{{task}}.log",
    resources:
        **resources_of("collect"),
    shell:
        "pamae collect --task {wildcards.task} --episodes {params.episodes} --seed {params.seed}"
        " --max-attempts {params.max_attempts} --randomization {params.randomization}"
        " --out {output} --overwrite > {log} 2>&1"


rule render:
    input:
        demos=lambda w: f"{RESULTS}/{w.rendered.replace('rendered', 'demos')}/{w.task}",
        code=task_code("render"),
    output:
        directory(f"{RESULTS}/{{rendered}}/{{task}}"),
    wildcard_constraints:
        rendered="rendered|pretrain_rendered",
    params:
        size=SCALE_CFG["data"]["image_size"],
    conda:
        CONDA_ENV
    benchmark:
        f"{RESULTS}/benchmarks/render/{{rendered}}/{{task}}.tsv"
    log:
        f"{RESULTS}/logs/render/{{rendered}}/{{task}}.log",
    resources:
        **resources_of("render"),
    shell:
        "pamae render --demos {input.demos} --out {output} --size {params.size} --overwrite > {log} 2>&1"


rule label:
    input:
        demos=f"{RESULTS}/demos/{{task}}",
        code=command_code("label"),
    output:
        f"{RESULTS}/labels/{{task}}.parquet",
    params:
        delta_g=config["phase_labels"]["delta_g"],
        delta_v=config["phase_labels"]["delta_v"],
        delta_c=config["phase_labels"]["delta_c"],
    conda:
        CONDA_ENV
    benchmark:
        f"{RESULTS}/benchmarks/label/{{task}}.tsv"
    log:
        f"{RESULTS}/logs/label/{{task}}.log",
    resources:
        **resources_of("label"),
    shell:
        "pamae label --demos {input.demos} --out {output} --delta-g {params.delta_g}"
        " --delta-v {params.delta_v} --delta-c {params.delta_c} --overwrite > {log} 2>&1"


rule data_summary:
    input:
        demos=expand(f"{RESULTS}/demos/{{task}}", task=TASKS),
        labels=expand(f"{RESULTS}/labels/{{task}}.parquet", task=TASKS),
        code=command_code("data-summary"),
    output:
        reported(f"{REPORTS}/data_summary.csv", "data", "Data"),
    params:
        scale=SCALE,
    conda:
        CONDA_ENV
    log:
        f"{RESULTS}/logs/data_summary.log",
    resources:
        **resources_of("data_summary"),
    shell:
        "pamae data-summary --demos {input.demos} --labels {input.labels} --scale {params.scale}"
        " --out {output} > {log} 2>&1"


rule contact_sheet:
    input:
        demos=expand(f"{RESULTS}/demos/{{task}}", task=TASKS),
        labels=expand(f"{RESULTS}/labels/{{task}}.parquet", task=TASKS),
        code=command_code("contact-sheet"),
    output:
        reported(f"{REPORTS}/figures/tasks.png", "data", "Data"),
    conda:
        CONDA_ENV
    log:
        f"{RESULTS}/logs/contact_sheet.log",
    resources:
        **resources_of("contact_sheet"),
    shell:
        "pamae contact-sheet --demos {input.demos} --labels {input.labels} --out {output} > {log} 2>&1"
