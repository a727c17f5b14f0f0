# Cluster runs: snakemake --profile profiles/slurm --config scale=paper reports/table1.csv
# Needs `pip install snakemake-executor-plugin-slurm`; set the account/partition for your site.
executor: slurm
jobs: 50
latency-wait: 60
printshellcmds: true
show-failed-logs: true
rerun-incomplete: true
default-resources:
  slurm_account: "CHANGE_ME"
  slurm_partition: "CHANGE_ME"
  runtime: 120
  mem_mb: 16000
  cpus_per_task: 4
