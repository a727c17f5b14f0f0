# Demonstrations: collect (expert, no rendering) -> render (images) -> label (phases); and what
# the grounding head trains on: env-state (the object positions of every demo frame) and layouts
# (the first frames of more scenes, no demo).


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
        split=lambda w: split_name(w),  # demos | pretrain
        settings=lambda w: reads("collect", split=split_name(w)),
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
        settings=reads("render"),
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
        settings=reads("label"),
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


rule env_state:
    input:
        demos=f"{RESULTS}/{{split}}/{{task}}",
        code=task_code("env-state"),
    output:
        f"{RESULTS}/env_state/{{split}}/{{task}}.parquet",
    wildcard_constraints:
        split="demos|pretrain_demos",
    params:
        config=RESOLVED_CONFIG,
        scale=SCALE,
        settings=reads("env_state"),
    log:
        f"{RESULTS}/logs/env_state/{{split}}/{{task}}.log",
    conda:
        CONDA_ENV
    benchmark:
        f"{RESULTS}/benchmarks/env_state/{{split}}/{{task}}.tsv"
    resources:
        **resources_of("default"),
    shell:
        "pamae env-state --config {params.config} --scale {params.scale} --demos {input.demos}"
        " --out {output} --overwrite > {log} 2>&1"


rule layouts:
    input:
        task_code("layouts"),
    output:
        f"{RESULTS}/layouts/{{split}}/{{task}}.npz",
    wildcard_constraints:
        split="demos|pretrain_demos",
    params:
        config=RESOLVED_CONFIG,
        scale=SCALE,
        split=lambda w: split_name(w),  # demos | pretrain
        settings=lambda w: reads("layouts", split=split_name(w)),
    log:
        f"{RESULTS}/logs/layouts/{{split}}/{{task}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/layouts/{{split}}/{{task}}.tsv"
    conda:
        CONDA_ENV
    resources:
        **resources_of("default"),
    shell:
        "pamae layouts --config {params.config} --scale {params.scale} --split {params.split}"
        " --task {wildcards.task} --out {output} --overwrite > {log} 2>&1"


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
        settings=reads("data_summary"),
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
        settings=reads("contact_sheet"),
    conda:
        CONDA_ENV
    log:
        f"{RESULTS}/logs/contact_sheet.log",
    resources:
        **resources_of("contact_sheet"),
    shell:
        "pamae contact-sheet --config {params.config} --scale {params.scale} --demos {input.demos}"
        " --labels {input.labels} --out {output} > {log} 2>&1"
