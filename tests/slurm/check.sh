#!/usr/bin/env bash
# The sweep on a real Slurm: a single-node cluster (munged, slurmctld, slurmd as root, every file
# in a temporary folder), `sweep plan` of sweeps/tiny.toml, its job array submitted with
# `sbatch --wait`, `sweep merge`; then the same sweep run locally. The two sweep.csv must be
# identical. Needs Debian's slurm-wlm and munge (`.ci/run` installs them) and a release build.
#   bash tests/slurm/check.sh
set -euo pipefail
cd "$(dirname "$0")/../.."
bench="$PWD/target/release/ufo-bench"
for tool in munged slurmctld slurmd sbatch sinfo "$bench"; do
    command -v "$tool" >/dev/null || { echo "missing: $tool (apt-get install slurm-wlm munge; cargo build --release)" >&2; exit 1; }
done

work="$(mktemp -d)"
chmod 755 "$work"
mkdir -p "$work/steps"
pids=()
current=""
# step NAME COMMAND...: runs COMMAND, its output both here and in steps/NAME.log, so that a
# failure can be shown again last, below the daemons' logs (CI shows the tail of its output).
step() {
    current="$1"
    shift
    RUST_BACKTRACE=1 "$@" 2>&1 | tee "$work/steps/$current.log"
    current=""
}
cleanup() {
    local rc=$?
    for pid in "${pids[@]}"; do kill "$pid" 2>/dev/null || true; done
    wait 2>/dev/null || true
    if [ "$rc" -ne 0 ]; then
        for log in "$work"/slurm/*.log "$work"/munge/*.log "$work"/planned/logs/*.log; do
            [ -f "$log" ] && { echo "--- $log"; tail -n 40 "$log"; }
        done
        if [ -n "$current" ]; then
            echo "--- tests/slurm/check.sh: step '$current' failed (exit $rc); the end of its output:"
            tail -n 60 "$work/steps/$current.log"
        fi
    fi
    rm -rf "$work"
    exit "$rc"
}
trap cleanup EXIT

echo "== munge: a key and a socket of its own"
mkdir -p "$work/munge"
head -c 1024 /dev/urandom > "$work/munge/munge.key"
chmod 755 "$work/munge" # munged wants the socket's folder open to all
chmod 400 "$work/munge/munge.key"
chown -R munge:munge "$work/munge"
socket="$work/munge/munge.socket"
runuser -u munge -- munged --foreground --key-file="$work/munge/munge.key" --socket="$socket" \
    --pid-file="$work/munge/munged.pid" --log-file="$work/munge/munged.log" \
    --seed-file="$work/munge/munged.seed" > "$work/munge/munged.out.log" 2>&1 &
pids+=($!)

echo "== slurm: one node, this machine"
host="$(hostname -s)"
mkdir -p "$work/slurm/state" "$work/slurm/spool"
export SLURM_CONF="$work/slurm/slurm.conf"
cat > "$SLURM_CONF" <<CONF
ClusterName=ufo-ci
SlurmctldHost=$host(127.0.0.1)
SlurmctldPort=16817
SlurmdPort=16818
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
AuthInfo=socket=$socket
StateSaveLocation=$work/slurm/state
SlurmdSpoolDir=$work/slurm/spool
SlurmctldPidFile=$work/slurm/slurmctld.pid
SlurmdPidFile=$work/slurm/slurmd.pid
SlurmctldLogFile=$work/slurm/slurmctld.log
SlurmdLogFile=$work/slurm/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
MpiDefault=none
MailProg=/bin/true
ReturnToService=2
$(slurmd -C | head -n 1) NodeAddr=127.0.0.1 State=UNKNOWN
PartitionName=ci Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF
for _ in $(seq 50); do [ -S "$socket" ] && break; sleep 0.2; done
[ -S "$socket" ] || { echo "munged did not start" >&2; exit 1; }
slurmctld -D > "$work/slurm/slurmctld.out.log" 2>&1 &
pids+=($!)
slurmd -D -N "$host" > "$work/slurm/slurmd.out.log" 2>&1 &
pids+=($!)
for _ in $(seq 60); do
    [ "$(sinfo -h -o %t 2>/dev/null)" = idle ] && break
    sleep 1
done
[ "$(sinfo -h -o %t)" = idle ] || { echo "the node did not come up" >&2; sinfo >&2; exit 1; }
sinfo

echo "== the sweep as a Slurm job array"
# 2 cores per cell and memory the CI machine has: one cell at a time, as the local sweep runs.
step plan "$bench" sweep plan sweeps/tiny.toml --out "$work/planned" --cpus 2 --mem-gib 4 --time-limit 00:30:00
cat "$work/planned/slurm.sbatch"
step sbatch sbatch --wait "$work/planned/slurm.sbatch"
step merge "$bench" sweep merge "$work/planned"

echo "== the same sweep here"
step local "$bench" sweep sweeps/tiny.toml --out "$work/local"

echo "== the two must agree"
step diff-csv diff "$work/local/sweep.csv" "$work/planned/sweep.csv"
step diff-md diff "$work/local/sweep.md" "$work/planned/sweep.md"
for cell in "$work"/local/cells/*/; do
    id="$(basename "$cell")"
    cmp "$cell/cell.json" "$work/planned/cells/$id/cell.json"
done
echo "slurm sweep: $(($(wc -l < "$work/planned/sweep.csv") - 1)) cells, sweep.csv identical to the local sweep's"
