#!/usr/bin/env bash
# The smoke DAG through profiles/slurm on a real, one-node Slurm, brought up from the
# distribution's packages (munge, slurmctld, slurmd) and torn down afterwards.
#
#   scripts/slurm_smoke.sh [WORKDIR]     (root or sudo; Debian/Ubuntu; after `make setup`)
#
# A one-node Slurm has no accounting database, so jobs are submitted without an account and
# their state is read with squeue (finished jobs stay listed for MinJobAge seconds). The job ids
# Slurm ran are printed from `scontrol` at the end. The cluster's config, state and logs live in
# a temporary directory; nothing is written under /etc except what the packages install.
set -euo pipefail

REPO=$(cd "$(dirname "$0")/.." && pwd)
VENV=${VENV:-$REPO/.venv}
WORKDIR=${1:-$(mktemp -d -t pamae-slurm-smoke.XXXXXX)}
mkdir -p "$WORKDIR"
WORKDIR=$(cd "$WORKDIR" && pwd)
STATE=$(mktemp -d -t pamae-slurm-state.XXXXXX)
echo $$ >"$STATE/script.pid"
# the jobs' own `python -m snakemake ... --executor slurm-jobstep` and the rules' `pamae` come
# from the venv (sbatch --export=ALL hands this PATH to every job)
export PATH="$VENV/bin:$PATH"
# 2.5.x is the newest plugin release that accepts numpy < 2 (robosuite's pin); its metadata pins
# pandas < 3, which only its efficiency report imports, so it goes in without its dependencies
PLUGINS=(snakemake-executor-plugin-slurm==2.5.4 snakemake-executor-plugin-slurm-jobstep==0.4.0 throttler==1.2.3)

SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO="sudo"
# run a command as the munge user: `sudo -u` where sudo is used, runuser as root (Debian's
# minimal images have no sudo, and "$SUDO -u munge" with an empty $SUDO is no command at all)
as_munge() { if [ -n "$SUDO" ]; then sudo -u munge "$@"; else runuser -u munge -- "$@"; fi; }

[ -x "$VENV/bin/snakemake" ] || { echo "no $VENV/bin/snakemake: run 'make setup' first" >&2; exit 1; }

missing=()
for pkg in munge slurmctld slurmd slurm-client; do
    dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done
if [ ${#missing[@]} -gt 0 ]; then
    echo "installing system packages: ${missing[*]}"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi
"$VENV/bin/python" -m pip install --quiet --no-deps "${PLUGINS[@]}"

# stop the processes in "$@" (pids): SIGTERM, then SIGKILL after 20 s; returns once all are gone
stop_pids() {
    local pid alive
    [ $# -gt 0 ] || return 0
    $SUDO kill "$@" 2>/dev/null || true
    for _ in $(seq 40); do
        alive=()
        for pid in "$@"; do kill -0 "$pid" 2>/dev/null && alive+=("$pid"); done
        [ ${#alive[@]} -eq 0 ] && return 0
        sleep 0.5
    done
    $SUDO kill -9 "${alive[@]}" 2>/dev/null || true
}
pid_of() { [ -s "$1" ] && cat "$1" || true; }

teardown() {
    local rc=$? pids=()
    trap - EXIT INT TERM HUP
    set +e
    echo "tearing down the Slurm cluster (state and logs in $STATE)"
    # jobs still queued or running (snakemake failed or was interrupted) are cancelled first, so
    # that no slurmstepd and no job outlives the daemons
    if [ -s "$STATE/slurmctld.pid" ] && squeue -h -o %i -t PD,R,CG,S 2>/dev/null | grep -q .; then
        scancel --quiet --full $(squeue -h -o %i -t PD,R,S) 2>/dev/null
        for _ in $(seq 30); do squeue -h -o %i -t PD,R,CG,S 2>/dev/null | grep -q . || break; sleep 1; done
    fi
    pids+=($(pid_of "$STATE/slurmd.pid") $(pid_of "$STATE/slurmctld.pid"))
    stop_pids "${pids[@]}"
    [ -n "${MUNGE_PID:-}" ] && stop_pids "$MUNGE_PID"
    exit "$rc"
}
trap teardown EXIT
# an interrupt or a kill ends the script through its EXIT trap, i.e. with the teardown
trap 'exit 130' INT
trap 'exit 143' TERM
trap 'exit 129' HUP

# daemons an earlier run of this script left behind (killed with SIGKILL, so no teardown) hold
# Slurm's ports; they are recognized by their temporary slurm.conf, and stopped first when the
# run that started them is gone (a run still in progress is left alone: this one gives up)
stale=()
for pid in $(pgrep -x slurmctld) $(pgrep -x slurmd); do
    conf=$(tr '\0' '\n' <"/proc/$pid/cmdline" 2>/dev/null | grep -x -m1 '.*/pamae-slurm-state\.[^/]*/slurm.conf') || continue
    owner=$(cat "$(dirname "$conf")/script.pid" 2>/dev/null || true)
    if [ -n "$owner" ] && [ "$owner" != $$ ] && kill -0 "$owner" 2>/dev/null; then
        echo "another run of $0 (pid $owner) is using this machine's Slurm ports: wait for it" >&2
        exit 1
    fi
    stale+=("$pid")
done
if [ ${#stale[@]} -gt 0 ]; then
    echo "stopping Slurm daemons left over from an earlier run: ${stale[*]}"
    stop_pids "${stale[@]}"
fi
if pgrep -x slurmctld >/dev/null || pgrep -x slurmd >/dev/null; then
    echo "another slurmctld or slurmd runs on this machine (not started by this script): stop it first" >&2
    exit 1
fi

# munge: the authentication every Slurm daemon and client uses
if ! pgrep -x munged >/dev/null; then
    [ -f /etc/munge/munge.key ] || $SUDO /usr/sbin/mungekey --create
    $SUDO mkdir -p /run/munge && $SUDO chown munge:munge /run/munge && $SUDO chmod 0755 /run/munge
    as_munge /usr/sbin/munged
    for _ in $(seq 20); do [ -s /run/munge/munged.pid ] && break; sleep 0.5; done
    MUNGE_PID=$(cat /run/munge/munged.pid)
fi
munge -n | unmunge >/dev/null || { echo "munge does not work (see /var/log/munge/munged.log)" >&2; exit 1; }

# the node as slurmd itself describes it (CPUs, sockets, cores, memory), less 1 GiB for the OS
NODE=$(slurmd -C | head -1)
MEMORY=$(sed -E 's/.*RealMemory=([0-9]+).*/\1/' <<<"$NODE")
NODE=$(sed -E "s/RealMemory=[0-9]+/RealMemory=$((MEMORY - 1024))/" <<<"$NODE")
HOST=$(sed -E 's/NodeName=([^ ]+).*/\1/' <<<"$NODE")
mkdir -p "$STATE/ctld" "$STATE/d"
export SLURM_CONF="$STATE/slurm.conf"
cat >"$SLURM_CONF" <<EOF
ClusterName=pamae-smoke
SlurmctldHost=$HOST
SlurmUser=root
AuthType=auth/munge
StateSaveLocation=$STATE/ctld
SlurmdSpoolDir=$STATE/d
SlurmctldPidFile=$STATE/slurmctld.pid
SlurmdPidFile=$STATE/slurmd.pid
SlurmctldLogFile=$STATE/slurmctld.log
SlurmdLogFile=$STATE/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
MpiDefault=none
ReturnToService=2
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/none
MinJobAge=3600
$NODE State=UNKNOWN
PartitionName=smoke Nodes=ALL Default=YES MaxTime=INFINITE State=UP
EOF

$SUDO env SLURM_CONF="$SLURM_CONF" slurmctld -f "$SLURM_CONF"
$SUDO env SLURM_CONF="$SLURM_CONF" slurmd -f "$SLURM_CONF"
for _ in $(seq 60); do
    state=$(sinfo -h -o %T 2>/dev/null || true)
    [ "$state" = "idle" ] && break
    sleep 1
done
[ "$state" = "idle" ] || { echo "the Slurm node did not come up (state: '$state'); see $STATE/*.log" >&2; exit 1; }
sinfo

echo "running the smoke DAG through profiles/slurm in $WORKDIR"
start=$(date +%s)
set +e
(cd "$WORKDIR" && "$VENV/bin/snakemake" --snakefile "$REPO/Snakefile" --profile "$REPO/profiles/slurm" \
    --slurm-no-account --slurm-status-command squeue --slurm-logdir "$WORKDIR/slurm_logs" \
    --slurm-init-seconds-before-status-checks 15 \
    --jobs 4 --config scale=smoke -- all) 2>&1 | tee "$WORKDIR/snakemake.log"
status=${PIPESTATUS[0]}
set -e
echo "snakemake exited with $status after $(( $(date +%s) - start )) s"

echo "jobs Slurm ran (scontrol; a one-node Slurm keeps no accounting, so sacct is empty):"
# one line per job: id, state, exit code (status:signal), rule, wildcards; the plugin puts
# "rule_<rule>[_wildcards_<values>]" (or "group_<group>") into the job's comment
scontrol show job --oneliner 2>/dev/null | awk '
    /^JobId=/ {
        delete f
        for (i = 1; i <= NF; i++) { k = index($i, "="); if (k) f[substr($i, 1, k - 1)] = substr($i, k + 1) }
        rule = f["Comment"]; wc = "-"
        if ((k = index(rule, "_wildcards_"))) { wc = substr(rule, k + 11); rule = substr(rule, 1, k - 1) }
        sub(/^rule_/, "", rule)
        if (rule == "" || rule == "(null)") rule = "?"
        printf "%-6s %-10s %-5s %-20s %s\n", f["JobId"], f["JobState"], f["ExitCode"], rule, wc
    }' | sort -n >"$WORKDIR/slurm_jobs.txt"
printf "%-6s %-10s %-5s %-20s %s\n" JOBID STATE EXIT RULE WILDCARDS
cat "$WORKDIR/slurm_jobs.txt"
echo "$(wc -l <"$WORKDIR/slurm_jobs.txt") Slurm jobs, by state:"
awk '{print $2}' "$WORKDIR/slurm_jobs.txt" | sort | uniq -c
exit "$status"
