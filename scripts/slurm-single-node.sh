#!/usr/bin/env bash
# A throw-away single-node Slurm cluster on this machine, for `ground sweep --emit-slurm` tests
# and for trying a study by hand (Debian's slurmctld, slurmd and munge; run as root).
#
#   scripts/slurm-single-node.sh start [DIR]   # prints `export SLURM_CONF=DIR/slurm.conf`
#   scripts/slurm-single-node.sh stop  [DIR]   # stops the daemons and removes DIR
#
# Everything lives in DIR (default ${TMPDIR:-/tmp}/fahex-slurm): its own munge key, munge socket,
# slurm.conf, state and spool folders, pid and log files. Nothing under /etc is changed, and a
# system munge or Slurm keeps running untouched. Slurm's commands find this cluster through
# SLURM_CONF. The ports are FAHEX_SLURM_PORT and FAHEX_SLURM_PORT + 1 (default 16817, 16818).
# The node is this host with all its CPUs; ProctrackType=proctrack/linuxproc and
# TaskPlugin=task/none, so no cgroups or systemd are needed.
set -euo pipefail

cmd=${1:-}
dir=${2:-${TMPDIR:-/tmp}/fahex-slurm}
port=${FAHEX_SLURM_PORT:-16817}

die() { echo "slurm-single-node: $*" >&2; exit 1; }

pid_of() { [ -s "$dir/$1.pid" ] && cat "$dir/$1.pid"; }

alive() { local p; p=$(pid_of "$1") && kill -0 "$p" 2>/dev/null; }

stop_daemon() {
  local p
  if p=$(pid_of "$1") && kill -0 "$p" 2>/dev/null; then
    kill "$p" 2>/dev/null || true
    for _ in $(seq 50); do kill -0 "$p" 2>/dev/null || return 0; sleep 0.1; done
    kill -9 "$p" 2>/dev/null || true
  fi
}

start() {
  [ "$(id -u)" = 0 ] || die "must run as root (slurmd starts jobs as their users)"
  for b in munged mungekey slurmctld slurmd sbatch sinfo; do
    command -v "$b" >/dev/null || die "$b not found: apt-get install slurmctld slurmd munge"
  done
  if alive slurmctld || alive slurmd || alive munged; then
    die "a cluster is already running in $dir (stop it first)"
  fi
  rm -rf "$dir"
  mkdir -p "$dir"/{state,spool,munge}
  chmod 700 "$dir" "$dir/munge"

  # munge: a fresh key and a private socket.
  mungekey --create --keyfile="$dir/munge/munge.key" >/dev/null 2>&1 ||
    dd if=/dev/urandom of="$dir/munge/munge.key" bs=1024 count=1 status=none
  chmod 600 "$dir/munge/munge.key"
  munged --force \
    --key-file="$dir/munge/munge.key" \
    --socket="$dir/munge/munge.socket" \
    --pid-file="$dir/munged.pid" \
    --log-file="$dir/munged.log" \
    --seed-file="$dir/munge/munged.seed" ||
    die "munged did not start: $(tail -n 3 "$dir/munged.log" 2>/dev/null)"

  local host cpus mem
  host=$(hostname -s)
  cpus=$(nproc)
  mem=$(awk '/MemTotal/ {print int($2 / 1024 * 0.8)}' /proc/meminfo)
  cat >"$dir/slurm.conf" <<EOF
# Single-node test cluster written by scripts/slurm-single-node.sh.
ClusterName=fahex-test
SlurmctldHost=$host(127.0.0.1)
SlurmctldPort=$port
SlurmdPort=$((port + 1))
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$dir/munge/munge.socket
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/slurmctld.log
SlurmdLogFile=$dir/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
SchedulerType=sched/backfill
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
MpiDefault=none
ReturnToService=2
MinJobAge=600
NodeName=$host NodeAddr=127.0.0.1 CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=test Nodes=ALL Default=YES MaxTime=INFINITE State=UP
EOF
  export SLURM_CONF="$dir/slurm.conf"
  slurmctld -f "$SLURM_CONF" || die "slurmctld did not start: $(tail -n 5 "$dir/slurmctld.log" 2>/dev/null)"
  slurmd -f "$SLURM_CONF" || die "slurmd did not start: $(tail -n 5 "$dir/slurmd.log" 2>/dev/null)"

  # Wait for the node to come up idle (bounded).
  local state=""
  for _ in $(seq 120); do
    state=$(sinfo -h -n "$host" -o %T 2>/dev/null | head -n 1 || true)
    case "$state" in idle*) break ;; esac
    sleep 0.5
  done
  case "$state" in
    idle*) ;;
    *)
      echo "--- slurmctld.log" >&2; tail -n 20 "$dir/slurmctld.log" >&2 || true
      echo "--- slurmd.log" >&2; tail -n 20 "$dir/slurmd.log" >&2 || true
      stop
      die "node $host did not become idle (state '${state:-none}')"
      ;;
  esac
  echo "export SLURM_CONF=$SLURM_CONF"
}

stop() {
  if [ -f "$dir/slurm.conf" ] && command -v scancel >/dev/null; then
    SLURM_CONF="$dir/slurm.conf" timeout 5 scancel --full --quiet -u "$(id -un)" 2>/dev/null || true
  fi
  stop_daemon slurmd
  stop_daemon slurmctld
  stop_daemon munged
  rm -rf "$dir"
}

case "$cmd" in
  start) start ;;
  stop) stop ;;
  *) echo "usage: $0 start|stop [DIR]" >&2; exit 2 ;;
esac
