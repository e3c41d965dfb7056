#!/bin/sh
# ssh stand-in for MPICH's mpiexec: run a command on a "host" that is a Linux
# network namespace of the same name, with its own hostname.
#   mpiexec -launcher ssh -launcher-exec scripts/netns_launcher.sh -hosts h1,h2 -iface IF ...
# Hydra calls it as ssh would: [ssh options] HOST COMMAND...; the options are dropped.
while [ $# -gt 0 ]; do
    case "$1" in
        -o|-i|-l|-p|-F) shift 2 ;;       # options that take a value
        -*) shift ;;
        *) break ;;
    esac
done
host="$1"
shift
if [ -z "$host" ] || [ $# -eq 0 ]; then
    echo "netns_launcher: usage: netns_launcher.sh [ssh options] HOST COMMAND..." >&2
    exit 2
fi
# A host whose network is down (its eth0 not up, or no such namespace) is unreachable,
# as ssh finds it: exit 255.  A test takes a host down so, and the job's supervisor,
# asking the launcher, drops it (harmonic-supervise --probe-exec).
if ! ip -n "$host" -o link show eth0 2>/dev/null | grep -q '[<,]UP[,>]'; then
    echo "ssh: connect to host $host port 22: Network is unreachable" >&2
    exit 255
fi
# NETNS_CGROUP (scripts/nshosts.py): the host's processes join its cgroup, where a
# test may hold them to a share of a core
if [ -n "$NETNS_CGROUP" ] && [ -d "$NETNS_CGROUP/$host" ]; then
    echo $$ > "$NETNS_CGROUP/$host/cgroup.procs"
fi
exec ip netns exec "$host" unshare --uts sh -c "hostname '$host'; $*"
