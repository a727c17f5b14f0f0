#!/bin/bash
# Issue 31's md5 acceptance (docs/log/2026-12-25-smoke-md5-issue31.md): the smoke workflow `all` before and after each issue-31 merge (its first
# parent against the merge), from one clone (/work/md5/repo) and one working directory (/work/md5/wd).
set -uo pipefail
cd /work/md5
R=/work/md5/repo
for pair in "31c 3ead2a8" "31a d01e8c1" "31d 6d11482" "31b 9303d7a"; do
  set -- $pair; name=$1; merge=$2
  for side in before after; do
    label=${name}_$side
    [ -d out/$label ] && continue
    commit=$merge; [ $side = before ] && commit=$(git -C $R rev-parse $merge^1)
    git -C $R checkout -q --detach $commit || exit 1
    rm -rf wd; mkdir wd
    start=$(date +%s)
    env -u MUJOCO_GL -u PYOPENGL_PLATFORM $R/.venv/bin/python -m snakemake --snakefile $R/Snakefile --directory /work/md5/wd \
        --cores 2 all --config scale=smoke > logs_$label.txt 2>&1
    rc=$?
    echo "$label $commit rc=$rc $(( $(date +%s) - start )) s" >> times.txt
    [ $rc = 0 ] || continue
    rm -rf wd/.snakemake; mv wd out/$label
  done
done
echo all done $(date) >> times.txt
