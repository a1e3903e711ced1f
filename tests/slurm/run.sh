#!/usr/bin/env bash
# The Slurm path of docs/cluster.md on a real, single-node Slurm: installs Debian's slurm-wlm
# and munge when no `sbatch` is found, starts munged, slurmctld and slurmd on this machine when
# no controller answers, submits `docs/slurm-reproduce.sh --quick` as a 4-task array, waits,
# merges the slices with `xtask report --from`, and compares the merged summary.json with one
# machine's `reproduce --quick`, byte for byte. Exit status 0 only when they are identical.
#
#   bash tests/slurm/run.sh            # as root (it writes /etc/slurm and starts daemons)
#
# Environment: AMCBF_SLURM_WORK (default: a new folder under /tmp) holds the outputs; XTASK, a
# built xtask binary (default: target/release/xtask, built here).
set -euo pipefail
cd "$(dirname "$0")/../.."
root="$(pwd)"
work="${AMCBF_SLURM_WORK:-$(mktemp -d /tmp/amcbf-slurm.XXXXXX)}"
mkdir -p "$work"
say() { echo "slurm-test: $*"; }

if ! command -v sbatch >/dev/null; then
    say "installing slurm-wlm and munge"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq slurm-wlm munge >/dev/null
fi

if ! scontrol ping 2>/dev/null | grep -q "UP"; then
    host="$(hostname -s)"
    cpus="$(nproc)"
    mem="$(awk '/MemTotal/ { print int($2 / 1024 * 0.8) }' /proc/meminfo)"
    say "starting a single-node Slurm on ${host} (${cpus} CPUs, ${mem} MB)"
    mkdir -p /etc/slurm /var/spool/slurmctld /var/spool/slurmd /var/log/slurm /run/munge
    cat > /etc/slurm/slurm.conf <<CONF
ClusterName=amcbf-test
SlurmctldHost=${host}
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=/var/spool/slurmctld
SlurmdSpoolDir=/var/spool/slurmd
SlurmctldLogFile=/var/log/slurm/slurmctld.log
SlurmdLogFile=/var/log/slurm/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
SchedulerType=sched/backfill
ReturnToService=2
MpiDefault=none
NodeName=${host} CPUs=${cpus} RealMemory=${mem} State=UNKNOWN
PartitionName=test Nodes=${host} Default=YES MaxTime=INFINITE State=UP
CONF
    if [ ! -s /etc/munge/munge.key ]; then
        mkdir -p /etc/munge
        dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none
    fi
    chown -R munge:munge /etc/munge /run/munge /var/lib/munge /var/log/munge 2>/dev/null || true
    chmod 400 /etc/munge/munge.key
    pgrep -x munged >/dev/null || runuser -u munge -- /usr/sbin/munged
    pgrep -x slurmctld >/dev/null || /usr/sbin/slurmctld
    pgrep -x slurmd >/dev/null || /usr/sbin/slurmd
    for _ in $(seq 60); do
        sinfo -h -o %T 2>/dev/null | grep -qE "idle|mix|alloc" && break
        sleep 1
    done
fi
sinfo

xtask="${XTASK:-}"
if [ -z "$xtask" ]; then
    say "building the xtask binary once (every task uses it)"
    cargo build --release -q -p xtask
    xtask="${root}/target/release/xtask"
fi

say "submitting the array: 4 slices of reproduce --quick into ${work}/cluster"
start=$(date +%s)
XTASK="$xtask" AMCBF_OUT="${work}/cluster" sbatch --wait --array=1-4 --mem=1G \
    --output="${work}/slurm-%A_%a.out" docs/slurm-reproduce.sh --quick
say "array finished in $(( $(date +%s) - start )) s"
"$xtask" report --from "${work}/cluster" --out "${work}/cluster"

say "one machine: reproduce --quick into ${work}/single"
"$xtask" reproduce --quick --out "${work}/single" >/dev/null
if cmp "${work}/cluster/summary.json" "${work}/single/summary.json"; then
    say "summary.json of the merged slices is byte-identical to one machine's ($(wc -c < "${work}/single/summary.json") bytes)"
else
    say "summary.json differs between the merged slices and one machine"
    exit 1
fi
