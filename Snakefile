# PAMAE replication workflow. Main targets:
#   snakemake -c2 reports/table1.csv            the whole protocol at the default scale
#   snakemake -c2 data                          demos, images and phase labels of every task
#   snakemake -c2 results/cpu/methods/pamae_pi0_no_route/summary.csv    one method
#   add --config scale=smoke|cpu|paper to pick a scale (outputs in results/{scale}/...)
from pathlib import Path

from snakemake.utils import min_version

min_version("9.0")


configfile: Path(workflow.basedir) / "config.yaml"


report: "workflow/report/workflow.rst"


include: "workflow/rules/common.smk"


wildcard_constraints:
    task="|".join(TASKS),
    seed=r"\d+",


include: "workflow/rules/data.smk"
include: "workflow/rules/train.smk"
include: "workflow/rules/eval.smk"
include: "workflow/rules/references.smk"
include: "workflow/rules/report.smk"
include: "workflow/rules/competence.smk"
include: "workflow/rules/validation.smk"
include: "workflow/rules/video.smk"
include: "workflow/rules/diagnostics.smk"


rule data:
    input:
        expand(f"{RESULTS}/labels/{{task}}.parquet", task=TASKS),
        expand(f"{RESULTS}/rendered/{{task}}", task=TASKS),
        f"{REPORTS}/data_summary.csv",
        f"{REPORTS}/figures/tasks.png",


rule all:
    input:
        rules.data.input,
        rules.report.output,
        rules.competence_table.output,
        rules.figures.output,
        rules.validation_report.output,
        rules.videos.input,
        f"{REPORTS}/params.csv",
    default_target: True
