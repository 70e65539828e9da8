#!/usr/bin/env bash
# Starts a real one-node Slurm (munged, slurmctld, slurmd) whose state lives in DIR, listening
# on 127.0.0.1 only, and prints the daemons' pids on one line. The tests (tests/it/services.rs)
# run it once per test binary; `.ci/run` installs the packages first. Facts behind the settings:
# ../shared/specs/scale-out.md ("Real servers in the tests").
#
#   tests/services/slurm.sh DIR PORT     (slurmctld on PORT, slurmd on PORT+1)
set -euo pipefail
dir=$1
port=${2:-16817}
for tool in munged slurmctld slurmd sbatch squeue scontrol sacct; do
    command -v "$tool" >/dev/null || {
        echo "slurm.sh: \`$tool\` not found: install the Debian packages slurm-wlm and munge" >&2
        exit 1
    }
done
host=$(hostname -s)
mkdir -p "$dir"/{munge,spool,state,log,run}
chown munge:munge "$dir/munge"
chmod 755 "$dir/munge"
chown slurm:slurm "$dir/state" "$dir/log" "$dir/run"
chmod 755 "$dir"
key=/etc/munge/munge.key
[ -s "$key" ] || { echo "slurm.sh: $key is missing (the munge package makes it)" >&2; exit 1; }
# A start that fails stops what it started (the tests' watchdog only learns of daemons that came
# up), so that nothing is left holding the ports or the munge socket.
up=no
stop_started() {
    [ "$up" = yes ] && return
    for f in "$dir/run/slurmd.pid" "$dir/run/slurmctld.pid" "$dir/munge/munged.pid"; do
        if [ -s "$f" ]; then kill "$(cat "$f")" 2>/dev/null || true; fi
    done
    return 0
}
trap stop_started EXIT
# munged as the munge user, with a socket of its own.
sock=$dir/munge/munge.socket
su -s /bin/sh munge -c "/usr/sbin/munged --socket=$sock --pid-file=$dir/munge/munged.pid --log-file=$dir/munge/munged.log --seed-file=$dir/munge/seed --force"
mem=$(awk '/MemTotal/ { printf "%d", $2 / 1024 * 0.8 }' /proc/meminfo)
cpus=$(nproc)
cat > "$dir/slurm.conf" <<CONF
ClusterName=pipelinetest
SlurmctldHost=$host(127.0.0.1)
SlurmctldPort=$port
SlurmdPort=$((port + 1))
AuthType=auth/munge
AuthInfo=socket=$sock
CredType=cred/munge
SlurmUser=slurm
SlurmdUser=root
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/run/slurmctld.pid
SlurmdPidFile=$dir/run/slurmd.pid
SlurmctldLogFile=$dir/log/slurmctld.log
SlurmdLogFile=$dir/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/filetxt
JobCompLoc=$dir/log/jobcomp.txt
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
MinJobAge=600
MaxArraySize=10001
MaxJobCount=100000
SchedulerParameters=defer_batch,sched_min_interval=100000
ReturnToService=2
SlurmdTimeout=30
InactiveLimit=0
KillWait=5
NodeName=$host NodeAddr=127.0.0.1 CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=main Nodes=$host Default=YES MaxTime=INFINITE State=UP OverSubscribe=FORCE:8
CONF
export SLURM_CONF=$dir/slurm.conf
/usr/sbin/slurmctld -f "$dir/slurm.conf"
/usr/sbin/slurmd -f "$dir/slurm.conf"
for _ in $(seq 150); do
    # A controller that died at start (its port taken, say) is not waited for.
    pgrep -f "slurmctld -f $dir/slurm.conf" >/dev/null || break
    if timeout 5 sinfo -h -o %t 2>/dev/null | grep -qE '^(idle|mix|alloc)'; then
        echo "$(cat "$dir/munge/munged.pid") $(cat "$dir/run/slurmctld.pid") $(cat "$dir/run/slurmd.pid")"
        up=yes
        exit 0
    fi
    sleep 0.2
done
echo "slurm.sh: the node did not become idle; see $dir/log" >&2
sinfo >&2 || true
tail -n 20 "$dir/log/slurmctld.log" "$dir/log/slurmd.log" >&2 || true
exit 1
