# Local runs (picked up automatically by Snakemake from profiles/default).
printshellcmds: true
show-failed-logs: true
rerun-incomplete: true
rerun-triggers: [mtime, params, input, software-env, code]
