# PAMAE replication workflow. Main targets:
#   snakemake -c2 data                          demos, images and phase labels of every task
#   snakemake -c2 data --config scale=smoke     the same at another scale (results/{scale}/...)
from pathlib import Path

from snakemake.utils import min_version

min_version("9.0")


configfile: "config.yaml"


include: "workflow/rules/common.smk"
include: "workflow/rules/data.smk"


rule data:
    input:
        expand(f"{RESULTS}/labels/{{task}}.parquet", task=TASKS),
        expand(f"{RESULTS}/rendered/{{task}}", task=TASKS),
        "reports/data_summary.csv",
        "reports/figures/tasks.png",
    default_target: True
