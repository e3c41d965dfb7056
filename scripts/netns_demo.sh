#!/bin/sh
# The docker-compose topology, run for real on this machine: each service a host made
# of a Linux network namespace (own hostname, own address on a bridge), every role
# started with `spott-node ROLE` as in docker-compose.yml.
#
#   sudo scripts/netns_demo.sh [JSON_FILE]
#
# Hosts: HEAD (planner-head: mpiexec and rank 0, the ZeroMQ socket with CURVE),
# W1 and W2 (planner workers: slave ranks, reached through scripts/netns_launcher.sh
# where compose uses ssh), ROBOT, LINK (radio-link) and CTRL (controller).  The
# controller's summary is printed at the end; JSON_FILE gets its JSON log.  Exit
# status: the controller's (0: goal reached).  Everything made is removed on exit,
# Ctrl-C included.  SPOTT_* variables (controller/node.py, ENV) pass through, and
# NETNS_SUBNET (default 10.213.N, N from the process id) sets the bridge's /24, and
# NETNS_LOSE_WORKER=S loses the worker W2 S seconds into the drive (below).
set -eu
cd "$(dirname "$0")/.."
ROOT=$(pwd)

[ "$(id -u)" -eq 0 ] || { echo "netns_demo: needs root (ip netns)" >&2; exit 1; }
command -v ip >/dev/null && command -v unshare >/dev/null ||
    { echo "netns_demo: needs the ip and unshare commands" >&2; exit 1; }
command -v spott-node >/dev/null ||
    { echo "netns_demo: spott-node is not installed (python3 -m pip install -e \".[test]\")" >&2; exit 1; }

JSON=${1:-}
TAG="sd$(( $$ % 100000 ))"
NET=${NETNS_SUBNET:-10.213.$(( $$ % 250 ))}
BR="${TAG}br"
HEAD="${TAG}head" W1="${TAG}w1" W2="${TAG}w2" ROBOT="${TAG}robot" LINK="${TAG}link" CTRL="${TAG}ctrl"
HOSTS="$HEAD $W1 $W2 $ROBOT $LINK $CTRL"
KEYS=$(mktemp -d /tmp/spott-keys.XXXXXX)
PIDS=""

cleanup() {
    trap - EXIT INT TERM
    for p in $PIDS; do kill -TERM "$p" 2>/dev/null || true; done
    n=0                                  # up to 10 s for them to stop (the planner
    while [ "$n" -lt 100 ]; do           # prints its final status as it goes)
        alive=""
        for p in $PIDS; do kill -0 "$p" 2>/dev/null && alive=1; done
        [ -z "$alive" ] && break
        sleep 0.1
        n=$((n + 1))
    done
    for ns in $HOSTS $BR; do
        pids=$(ip netns pids "$ns" 2>/dev/null || true)
        [ -n "$pids" ] && kill -KILL $pids 2>/dev/null || true
        ip netns del "$ns" 2>/dev/null || true
    done
    rm -rf "$KEYS"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

# -- the hosts: one namespace each, a veth into a bridge that has a namespace of its own
ip netns add "$BR"
ip -n "$BR" link add br0 type bridge
ip -n "$BR" link set br0 up
i=1
for ns in $HOSTS; do
    ip netns add "$ns"
    ip link add "v$TAG$i" type veth peer name eth0 netns "$ns"
    ip link set "v$TAG$i" netns "$BR"
    ip -n "$BR" link set "v$TAG$i" master br0 up
    ip -n "$ns" addr add "$NET.$i/24" dev eth0
    ip -n "$ns" link set eth0 up
    ip -n "$ns" link set lo up
    i=$((i + 1))
done
addr() { case "$1" in "$HEAD") echo "$NET.1";; "$ROBOT") echo "$NET.4";; "$LINK") echo "$NET.5";; esac; }

# run HOST ROLE [VAR=VALUE...]: spott-node ROLE on that host, its hostname set;
# start: the same in the background, its PID (the role's program: each step execs)
# kept for the clean-up
run() {
    host=$1 role=$2
    shift 2
    ip netns exec "$host" unshare --uts sh -c "hostname $host; exec env $* spott-node $role"
}
start() {
    host=$1 role=$2
    shift 2
    ip netns exec "$host" unshare --uts sh -c "hostname $host; exec env $* spott-node $role" &
    PIDS="$PIDS $!"
}

export SPOTT_KEYS="$KEYS"
start "$HEAD" planner-head SPOTT_WORKERS="$W1,$W2" SPOTT_LAUNCHER=ssh \
    SPOTT_LAUNCHER_EXEC="$ROOT/scripts/netns_launcher.sh" SPOTT_IFACE=eth0
start "$ROBOT" robot

# the others wait for READY; the link needs the robot's port, the controller the planner
wait_for() {     # HOST ROLE SECONDS
    n=0
    until ip netns exec "$1" spott-node health "$2" 2>/dev/null; do
        n=$((n + 1))
        [ "$n" -le $(( $3 * 5 )) ] || { echo "netns_demo: $2 on $1 not up after $3 s" >&2; exit 1; }
        sleep 0.2
    done
}
wait_for "$ROBOT" robot 60
start "$LINK" radio-link SPOTT_ROBOT="$(addr "$ROBOT")"
wait_for "$LINK" radio-link 30
wait_for "$HEAD" planner-head 90
echo "netns_demo: planner $(addr "$HEAD") on $HEAD (workers $W1, $W2), robot $(addr "$ROBOT"), link $(addr "$LINK"); controller on $CTRL" >&2

# NETNS_LOSE_WORKER=S: S seconds into the drive the worker W2 is lost and stays lost:
# its processes killed, then its network down.  planner-head's supervisor starts the
# job again on the head and W1, and the robot carries on.
if [ -n "${NETNS_LOSE_WORKER:-}" ]; then
    (
        sleep "$NETNS_LOSE_WORKER"
        pids=$(ip netns pids "$W2" 2>/dev/null || true)
        [ -n "$pids" ] && kill -KILL $pids 2>/dev/null
        ip -n "$W2" link set eth0 down
        echo "netns_demo: worker $W2 lost: its processes killed, its network down" >&2
    ) &
    PIDS="$PIDS $!"
fi

set +e
run "$CTRL" controller SPOTT_PLANNER="$(addr "$HEAD")" SPOTT_LINK="$(addr "$LINK")" \
    ${JSON:+SPOTT_JSON="$JSON"}
rc=$?
set -e
exit "$rc"
