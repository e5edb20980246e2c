#!/usr/bin/env bash
# Prepare this (Debian, root) host to build and run the project's image. Idempotent: each
# step is skipped when its result is present.
#   - installs docker.io, docker-compose, mmdebstrap and iptables from Debian when missing;
#   - starts dockerd when no daemon answers (no systemd on these machines), writing its PID
#     to $DOCKERD_PIDFILE so that the caller can stop exactly the daemon it started;
#   - builds a stand-in python:3.11-slim from Debian packages only when that tag is absent
#     (no image registry is reachable from CI; stand-in-base/Dockerfile says how).
# Never skips: if Docker cannot be had, it says so and fails.
#
# Environment:
#   DOCKERD_PIDFILE  where to write the PID of a daemon started here (default: none written)
#   DOCKERD_LOG      the daemon's log (default /var/log/airpath-dockerd.log)
#   DEBIAN_MIRROR    for mmdebstrap (default http://deb.debian.org/debian)
set -euo pipefail
cd "$(dirname "$0")"

HOST_PACKAGES=(docker.io docker-compose mmdebstrap iptables)
DOCKERD_LOG=${DOCKERD_LOG:-/var/log/airpath-dockerd.log}
DEBIAN_MIRROR=${DEBIAN_MIRROR:-http://deb.debian.org/debian}
BASE_TAG=python:3.11-slim

fail() {
    echo "docker-provision: $*" >&2
    echo "docker-provision: Docker cannot be had on this machine; failing (not skipping)." >&2
    exit 1
}
say() { echo "docker-provision: $*"; }

[ "$(id -u)" -eq 0 ] || fail "must run as root (installs packages, starts dockerd)"
command -v apt-get >/dev/null || fail "apt-get not found: a Debian or Ubuntu host is needed"

missing=()
for pkg in "${HOST_PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" ||
        missing+=("$pkg")
done
if [ "${#missing[@]}" -gt 0 ]; then
    say "installing ${missing[*]}"
    apt-get update -q || fail "apt-get update failed"
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "${missing[@]}" ||
        fail "apt-get install ${missing[*]} failed"
fi

# Debian's client is /usr/bin/docker; another one earlier on PATH talks to the same daemon.
if ! docker info >/dev/null 2>&1; then
    say "no Docker daemon answers: starting dockerd (log: $DOCKERD_LOG)"
    setsid dockerd >"$DOCKERD_LOG" 2>&1 </dev/null &
    pid=$!
    [ -n "${DOCKERD_PIDFILE:-}" ] && echo "$pid" >"$DOCKERD_PIDFILE"
    for _ in $(seq 60); do
        docker info >/dev/null 2>&1 && break
        kill -0 "$pid" 2>/dev/null || { tail -20 "$DOCKERD_LOG" >&2; fail "dockerd exited"; }
        sleep 0.5
    done
    docker info >/dev/null 2>&1 || { tail -20 "$DOCKERD_LOG" >&2; fail "dockerd did not answer in 30 s"; }
fi
say "daemon $(docker info --format '{{.ServerVersion}}, storage {{.Driver}}, cgroup v{{.CgroupVersion}}')"

if docker image inspect "$BASE_TAG" >/dev/null 2>&1; then
    say "$BASE_TAG present: $(docker image inspect --format '{{index .Config.Labels "org.airpath-fdi.stand-in"}}' "$BASE_TAG" 2>/dev/null || true)"
else
    say "$BASE_TAG absent and no registry here: building a stand-in from Debian bookworm"
    work=$(mktemp -d)
    trap 'rm -rf "$work"' EXIT
    # The mirror is named and stdin closed: without one, mmdebstrap reads sources from stdin.
    mmdebstrap --quiet --variant=minbase \
        --include=python3,python3-pip,python3-venv,ca-certificates \
        bookworm "$work/base.tar" "$DEBIAN_MIRROR" </dev/null || fail "mmdebstrap failed"
    docker import "$work/base.tar" airpath-base:bookworm >/dev/null || fail "docker import failed"
    cp stand-in-base/Dockerfile "$work/Dockerfile"
    cp /etc/ssl/certs/ca-certificates.crt "$work/host-ca.crt" || fail "no host CA bundle"
    docker build --quiet -t "$BASE_TAG" "$work" >/dev/null || fail "building the stand-in $BASE_TAG failed"
    rm -rf "$work"
    trap - EXIT
    say "stand-in $BASE_TAG built"
fi
