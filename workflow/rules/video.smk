# Rollout videos: per method of `videos.methods` and task, the first successful and the first
# failed evaluation trial by trial seed over the evaluated seeds, replayed exactly as `pamae eval`
# ran them (same checkpoint, trial seed, E, time limit, randomization and action noise, read from
# the same config: pamae.common.step_reads.STEP_READS gives both rules the same trial settings).
# Each job writes one directory: success.mp4 / failure.mp4 where such a trial exists, a .json beside
# each (replay_matches) and index.csv (a row per outcome).
VIDEOS = config["videos"]  # absent from config.yaml, it has no methods: no videos
# the evaluation outputs of one method and task, every seed; suffix "" or ".routing"
EVALUATED = f"{RESULTS}/methods/{{method}}/seed{{seed}}/eval/{{task}}{{suffix}}.parquet"


rule video:
    input:
        episodes=lambda w: expand(EVALUATED, method=w.method, seed=SEEDS, task=w.task, suffix=""),
        routing=lambda w: expand(EVALUATED, method=w.method, seed=SEEDS, task=w.task, suffix=".routing"),
        train=lambda w: expand(f"{RESULTS}/methods/{policy_method(w.method)}/seed{{seed}}/train", seed=SEEDS),
        code=command_code("video"),
    output:
        report(
            directory(f"{REPORTS}/videos/{{method}}/{{task}}"),
            patterns=["{name}.mp4"],
            caption=str(REPO / "workflow" / "report" / "videos.rst"),
            category="Videos",
            subcategory="{method}",
        ),
    wildcard_constraints:
        method="[a-z][a-z0-9_]*",
    params:
        config=RESOLVED_CONFIG,
        scale=SCALE,
        policies=lambda w, input: [f"{train}/model.pt" for train in input.train],
        # the trial's settings as the evaluate rule reads them, and the video's own
        settings=lambda w: reads("video", method=w.method),
    benchmark:
        f"{RESULTS}/benchmarks/video/{{method}}/{{task}}.tsv"
    log:
        f"{RESULTS}/logs/video/{{method}}/{{task}}.log",
    conda:
        CONDA_ENV
    resources:
        **resources_of("video"),
    shell:
        "pamae video --config {params.config} --scale {params.scale} --pick --policy {params.policies}"
        " --episodes {input.episodes} --method {wildcards.method} --task {wildcards.task} --out-dir {output}"
        " > {log} 2>&1"


rule videos:
    input:
        expand(f"{REPORTS}/videos/{{method}}/{{task}}", method=VIDEOS["methods"], task=TASKS),
