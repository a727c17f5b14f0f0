# Demonstrations: collect (expert, no rendering) -> render (images) -> label (phases).


rule collect:
    input:
        task_code("collect"),
    output:
        directory(f"{RESULTS}/{{split}}/{{task}}"),
    wildcard_constraints:
        split="demos|pretrain_demos",
    params:
        config=RESOLVED_CONFIG,
        scale=SCALE,
        split=lambda w: w.split.removesuffix("_demos"),  # demos | pretrain
        # what the job reads: scales.<S>.data or .data.pretrain, and data.max_attempts_factor
        episodes=lambda w: split_settings(w)["demos_per_task"],
        seed=lambda w: split_settings(w)["demo_seed_start"],
        max_attempts=lambda w: int(split_settings(w)["demos_per_task"] * SCALE_CFG["data"]["max_attempts_factor"]),
        randomization=lambda w: split_settings(w)["randomization"],
        dart_noise=lambda w: split_settings(w)["dart_noise"],
    conda:
        CONDA_ENV
    benchmark:
        f"{RESULTS}/benchmarks/collect/{{split}}/{{task}}.tsv"
    log:
        f"{RESULTS}/logs/collect/{{split}}/{{task}}.log",
    resources:
        **resources_of("collect"),
    shell:
        "pamae collect --config {params.config} --scale {params.scale} --split {params.split}"
        " --task {wildcards.task} --out {output} --overwrite > {log} 2>&1"


rule render:
    input:
        demos=lambda w: f"{RESULTS}/{w.rendered.replace('rendered', 'demos')}/{w.task}",
        code=task_code("render"),
    output:
        directory(f"{RESULTS}/{{rendered}}/{{task}}"),
    wildcard_constraints:
        rendered="rendered|pretrain_rendered",
    params:
        config=RESOLVED_CONFIG,
        scale=SCALE,
        size=SCALE_CFG["data"]["image_size"],  # what the job reads
    conda:
        CONDA_ENV
    benchmark:
        f"{RESULTS}/benchmarks/render/{{rendered}}/{{task}}.tsv"
    log:
        f"{RESULTS}/logs/render/{{rendered}}/{{task}}.log",
    resources:
        **resources_of("render"),
    shell:
        "pamae render --config {params.config} --scale {params.scale} --demos {input.demos} --out {output}"
        " --overwrite > {log} 2>&1"


rule label:
    input:
        demos=f"{RESULTS}/demos/{{task}}",
        code=command_code("label"),
    output:
        f"{RESULTS}/labels/{{task}}.parquet",
    params:
        config=RESOLVED_CONFIG,
        scale=SCALE,
        delta_g=config["phase_labels"]["delta_g"],  # what the job reads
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
        "pamae label --config {params.config} --scale {params.scale} --demos {input.demos} --out {output}"
        " --overwrite > {log} 2>&1"


rule data_summary:
    input:
        demos=expand(f"{RESULTS}/demos/{{task}}", task=TASKS),
        labels=expand(f"{RESULTS}/labels/{{task}}.parquet", task=TASKS),
        code=command_code("data-summary"),
    output:
        reported(f"{REPORTS}/data_summary.csv", "data", "Data"),
    params:
        config=RESOLVED_CONFIG,
        scale=SCALE,  # written into the table
    conda:
        CONDA_ENV
    log:
        f"{RESULTS}/logs/data_summary.log",
    resources:
        **resources_of("data_summary"),
    shell:
        "pamae data-summary --config {params.config} --scale {params.scale} --demos {input.demos}"
        " --labels {input.labels} --out {output} > {log} 2>&1"


rule contact_sheet:
    input:
        demos=expand(f"{RESULTS}/demos/{{task}}", task=TASKS),
        labels=expand(f"{RESULTS}/labels/{{task}}.parquet", task=TASKS),
        code=command_code("contact-sheet"),
    output:
        reported(f"{REPORTS}/figures/tasks.png", "data", "Data"),
    params:
        config=RESOLVED_CONFIG,
        scale=SCALE,
    conda:
        CONDA_ENV
    log:
        f"{RESULTS}/logs/contact_sheet.log",
    resources:
        **resources_of("contact_sheet"),
    shell:
        "pamae contact-sheet --config {params.config} --scale {params.scale} --demos {input.demos}"
        " --labels {input.labels} --out {output} > {log} 2>&1"
