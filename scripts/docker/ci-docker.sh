#!/usr/bin/env bash
# CI step: Docker for real. Provisions Docker on this (Debian, root) host, then runs the
# compose stack end to end (stack-test.sh: image built, stack healthy, DTC read across
# containers and kept across a recreated service container, down with nothing left).
# A daemon started here is stopped again at the end. Never skips: fails when Docker cannot
# be had. It took 162 s on a fresh machine here (see README.md).
set -euo pipefail
cd "$(dirname "$0")"

start=$(date +%s)
pidfile=$(mktemp)
stop_our_daemon() {
    local pid
    pid=$(cat "$pidfile" 2>/dev/null || true)
    rm -f "$pidfile"
    [ -n "$pid" ] || return 0
    kill "$pid" 2>/dev/null || return 0
    for _ in $(seq 60); do kill -0 "$pid" 2>/dev/null || return 0; sleep 0.5; done
    echo "ci-docker: dockerd $pid did not stop in 30 s" >&2
}
trap stop_our_daemon EXIT

DOCKERD_PIDFILE=$pidfile bash provision.sh
echo "ci-docker: provisioned in $(($(date +%s) - start)) s"
bash stack-test.sh
echo "ci-docker: Docker step passed in $(($(date +%s) - start)) s"
