# Cluster runs through Snakemake's Slurm executor (snakemake-executor-plugin-slurm; install it
# with `scripts/slurm_smoke.sh`'s pip line, or `pip install snakemake-executor-plugin-slurm`
# where numpy >= 2 is allowed):
#   snakemake --profile profiles/slurm --config scale=paper all
# Each rule's memory, run time and cores come from config.yaml (`scales.<S>.resources`), so the
# same profile schedules every scale. Site settings: add `slurm_account: NAME` and
# `slurm_partition: NAME` under default-resources where your cluster needs them;
# `scripts/slurm_smoke.sh` runs the smoke DAG through this profile on a one-node Slurm.
executor: slurm
jobs: 50
latency-wait: 60
printshellcmds: true
show-failed-logs: true
rerun-incomplete: true
rerun-triggers: [mtime, params, input, software-env, code]
