# Single-node SLURM with accounting for tests/cluster/run.sh (sourced, not run; docs/cluster.md).
#
# slurm_up DIR (its parent folders must be reachable by all users): installs Debian's SLURM,
# munge, slurmdbd and MariaDB if missing, writes slurm.conf and slurmdbd.conf for this host to
# SLURM_TEST_ETC (default /etc/slurm, where every SLURM command looks, also the job step's
# srun, which Snakemake's job step plugin starts with the SLURM_* variables removed), starts a
# private munged, mariadbd, slurmdbd, slurmctld and slurmd (state, logs, sockets and pid files
# under DIR; ports from SLURM_TEST_PORT_BASE, default 16817), registers the cluster, an account
# and the user, and waits until the node is idle. It refuses to replace a slurm.conf it did not
# write (a machine with SLURM of its own).
# slurm_down: stops, in reverse order, the daemons slurm_up started (by their pid files) and
# removes the two config files it wrote.

SLURM_TEST_ACCOUNT=${SLURM_TEST_ACCOUNT:-physmotion}
SLURM_TEST_PARTITION=${SLURM_TEST_PARTITION:-debug}
SLURM_TEST_CLUSTER=${SLURM_TEST_CLUSTER:-physmotion}
SLURM_TEST_ETC=${SLURM_TEST_ETC:-/etc/slurm}
_SLURM_STARTED=()   # pid files of the daemons started here, in start order
_SLURM_WROTE=()     # config files written here
_SLURM_MARK="# single-node test cluster written by physmotion tests/cluster/slurm.sh"

_log() { printf '[cluster %(%H:%M:%S)T] %s\n' -1 "$*" >&2; }

_wait_for() {  # _wait_for SECONDS DESCRIPTION COMMAND...: poll COMMAND every 0.5 s
    local limit=$1 what=$2 t=0
    shift 2
    until "$@" >/dev/null 2>&1; do
        sleep 0.5
        t=$((t + 1))
        if ((t > 2 * limit)); then
            _log "timed out after ${limit}s waiting for ${what}"
            return 1
        fi
    done
}

slurm_install() {
    local missing=()
    for pkg in slurm-wlm slurmdbd munge mariadb-server; do
        dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" \
            || missing+=("$pkg")
    done
    if ((${#missing[@]})); then
        _log "apt-get install ${missing[*]}"
        # policy-rc.d (containers) or not: the packages' own services are not used
        DEBIAN_FRONTEND=noninteractive apt-get update -q >/dev/null
        DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${missing[@]}" >/dev/null
    fi
}

_start() {  # _start NAME PIDFILE COMMAND...: start a daemon that writes PIDFILE
    local name=$1 pidfile=$2
    shift 2
    "$@"
    _SLURM_STARTED+=("$name:$pidfile")
    _wait_for 30 "$name pid file" test -s "$pidfile" || {
        _log "$name did not start; its log:"
        tail -n 30 "$SLURM_DIR/log/$name.log" >&2 2>/dev/null
        return 1
    }
}

slurm_up() {
    SLURM_DIR=$1
    local base=${SLURM_TEST_PORT_BASE:-16817}
    local host cpus mem
    host=$(hostname -s)
    mkdir -p "$SLURM_DIR"/{log,run,state/ctld,state/d,munge,mysql}
    chmod 755 "$SLURM_DIR"   # munged and mariadb reach their folders as their own users
    slurm_install
    local conf=$SLURM_TEST_ETC/slurm.conf dbdconf=$SLURM_TEST_ETC/slurmdbd.conf
    for f in "$conf" "$dbdconf"; do
        if [[ -e $f ]] && ! grep -qxF "$_SLURM_MARK" "$f"; then
            _log "$f exists and is not ours: this machine has a SLURM setup; not touching it"
            return 1
        fi
    done
    mkdir -p "$SLURM_TEST_ETC"

    # munge: a private daemon on its own socket (the host's key, created by the package)
    if [[ ! -s /etc/munge/munge.key ]]; then
        mungekey --create --keyfile=/etc/munge/munge.key
        chown munge:munge /etc/munge/munge.key
        chmod 600 /etc/munge/munge.key
    fi
    chown munge:munge "$SLURM_DIR/munge"
    chmod 755 "$SLURM_DIR/munge"   # munged: its socket folder must be reachable by all
    _start munged "$SLURM_DIR/munge/munged.pid" \
        runuser -u munge -- /usr/sbin/munged \
        --socket="$SLURM_DIR/munge/munge.socket" \
        --pid-file="$SLURM_DIR/munge/munged.pid" \
        --log-file="$SLURM_DIR/munge/munged.log" \
        --seed-file="$SLURM_DIR/munge/munged.seed" \
        --key-file=/etc/munge/munge.key
    local auth="socket=$SLURM_DIR/munge/munge.socket"

    # the accounting database: a private MariaDB on 127.0.0.1:(base + 3)
    mariadb-install-db --user=root --datadir="$SLURM_DIR/mysql" --skip-test-db \
        --auth-root-authentication-method=socket >"$SLURM_DIR/log/mariadb-install.log" 2>&1
    _start mariadbd "$SLURM_DIR/run/mariadbd.pid" \
        bash -c "nohup /usr/sbin/mariadbd --user=root --datadir='$SLURM_DIR/mysql' \
            --socket='$SLURM_DIR/run/mysqld.sock' --port=$((base + 3)) \
            --bind-address=127.0.0.1 --skip-name-resolve \
            --pid-file='$SLURM_DIR/run/mariadbd.pid' \
            --log-error='$SLURM_DIR/log/mariadbd.log' >/dev/null 2>&1 &"
    _wait_for 60 "MariaDB" mariadb --socket="$SLURM_DIR/run/mysqld.sock" -e "SELECT 1"
    mariadb --socket="$SLURM_DIR/run/mysqld.sock" <<SQL
CREATE USER IF NOT EXISTS 'slurm'@'127.0.0.1' IDENTIFIED BY 'slurm-test';
GRANT ALL ON slurm_acct_db.* TO 'slurm'@'127.0.0.1';
SQL

    cpus=$(nproc)
    # what slurmd detects, less a little, so that the node is never refused for memory
    mem=$(slurmd -C | sed -n 's/.*RealMemory=\([0-9]*\).*/\1/p')
    mem=$((mem * 9 / 10))
    _SLURM_WROTE+=("$dbdconf" "$conf")
    cat >"$dbdconf" <<EOF
$_SLURM_MARK
AuthType=auth/munge
AuthInfo=$auth
DbdHost=localhost
DbdPort=$((base + 2))
SlurmUser=root
LogFile=$SLURM_DIR/log/slurmdbd.log
PidFile=$SLURM_DIR/run/slurmdbd.pid
StorageType=accounting_storage/mysql
StorageHost=127.0.0.1
StoragePort=$((base + 3))
StorageUser=slurm
StoragePass=slurm-test
StorageLoc=slurm_acct_db
EOF
    chmod 600 "$dbdconf"
    cat >"$conf" <<EOF
$_SLURM_MARK
ClusterName=$SLURM_TEST_CLUSTER
SlurmctldHost=$host
SlurmUser=root
SlurmctldPort=$base
SlurmdPort=$((base + 1))
AuthType=auth/munge
AuthInfo=$auth
StateSaveLocation=$SLURM_DIR/state/ctld
SlurmdSpoolDir=$SLURM_DIR/state/d
SlurmctldPidFile=$SLURM_DIR/run/slurmctld.pid
SlurmdPidFile=$SLURM_DIR/run/slurmd.pid
SlurmctldLogFile=$SLURM_DIR/log/slurmctld.log
SlurmdLogFile=$SLURM_DIR/log/slurmd.log
# no cgroups (containers): processes tracked through /proc; jobs bound to their allocated
# CPUs by affinity, as on a production cluster (task/affinity or task/cgroup), so that a job
# sees only its own cores (Snakemake's job step counts them for --cores all)
ProctrackType=proctrack/linuxproc
TaskPlugin=task/affinity
JobAcctGatherType=jobacct_gather/linux
MpiDefault=none
SwitchType=switch/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
AccountingStorageType=accounting_storage/slurmdbd
AccountingStorageHost=localhost
AccountingStoragePort=$((base + 2))
# the munge socket for the slurmdbd connection (sacct, sacctmgr): ours, not the default one
AccountingStoragePass=$SLURM_DIR/munge/munge.socket
AccountingStoreFlags=job_comment
AccountingStorageEnforce=associations
ReturnToService=2
MinJobAge=300
KillWait=10
SlurmctldTimeout=30
SlurmdTimeout=60
InactiveLimit=0
NodeName=$host CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=$SLURM_TEST_PARTITION Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF
    export SLURM_CONF=$conf

    _start slurmdbd "$SLURM_DIR/run/slurmdbd.pid" /usr/sbin/slurmdbd
    _wait_for 60 "slurmdbd" timeout 10 sacctmgr -n list cluster
    sacctmgr -i add cluster "$SLURM_TEST_CLUSTER" >/dev/null
    sacctmgr -i add account "$SLURM_TEST_ACCOUNT" Description="physmotion test" \
        Organization=physmotion >/dev/null
    sacctmgr -i add user "$(id -un)" Account="$SLURM_TEST_ACCOUNT" \
        DefaultAccount="$SLURM_TEST_ACCOUNT" >/dev/null
    _start slurmctld "$SLURM_DIR/run/slurmctld.pid" /usr/sbin/slurmctld -f "$SLURM_CONF"
    # jobs inherit slurmd's niceness: the test's jobs leave other work on this host its share
    _start slurmd "$SLURM_DIR/run/slurmd.pid" nice -n "${SLURM_TEST_NICE:-10}" /usr/sbin/slurmd -f "$SLURM_CONF"
    _wait_for 90 "node $host idle" bash -c "sinfo -h -N -n '$host' -o %T | grep -qx idle"
    _log "SLURM $(sinfo -V | cut -d' ' -f2) up: node $host ($cpus CPUs, $mem MB), \
partition $SLURM_TEST_PARTITION, account $SLURM_TEST_ACCOUNT, accounting through slurmdbd"
}

slurm_down() {
    local i entry name pidfile pid
    for ((i = ${#_SLURM_STARTED[@]} - 1; i >= 0; i--)); do
        entry=${_SLURM_STARTED[i]}
        name=${entry%%:*}
        pidfile=${entry#*:}
        pid=$(cat "$pidfile" 2>/dev/null) || continue
        [[ -n $pid ]] && kill -0 "$pid" 2>/dev/null || continue
        kill -TERM "$pid"
        for _ in $(seq 60); do kill -0 "$pid" 2>/dev/null || break; sleep 0.5; done
        if kill -0 "$pid" 2>/dev/null; then
            _log "$name (pid $pid) ignored SIGTERM; SIGKILL"
            kill -KILL "$pid"
        fi
    done
    _SLURM_STARTED=()
    for f in "${_SLURM_WROTE[@]}"; do
        grep -qxF "$_SLURM_MARK" "$f" 2>/dev/null && rm -f "$f"
    done
    _SLURM_WROTE=()
}
