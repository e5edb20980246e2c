#!/usr/bin/env bash
# The compose stack on a real vcan0 in Docker, inside the SocketCAN VM (issue 12, part 3):
# the image is built on the host (scripts/docker/provision.sh, then `docker build`), saved
# with `docker save` into the directory the guest shares, and scripts/vm/guest-docker.sh
# loads it into a dockerd of the guest and runs scripts/docker/stack-test.sh there with
# network_mode host on vcan0. Not part of .ci/run (see docs/hardware.md for its time and why);
# run it by hand as root: `bash scripts/vm/docker-in-vm.sh`.
set -euo pipefail
cd "$(dirname "$0")/../.."

start=$(date +%s)
bash scripts/vm/provision.sh
pidfile=$(mktemp)
stop_our_daemon() {
    local pid
    pid=$(cat "$pidfile" 2>/dev/null || true)
    rm -f "$pidfile"
    [ -n "$pid" ] && kill "$pid" 2>/dev/null || true
}
trap stop_our_daemon EXIT
DOCKERD_PIDFILE=$pidfile bash scripts/docker/provision.sh
docker build --network host -q -t airpath-fdi:latest . >/dev/null
VM_OUT=$(mktemp -d /tmp/airpath-vm.XXXXXX)
export VM_OUT
docker save -o "$VM_OUT/image.tar" airpath-fdi:latest
echo "docker-in-vm: image saved ($(du -m "$VM_OUT/image.tar" | cut -f1) MB) after $(($(date +%s) - start)) s"
# Debian's kernel enables AppArmor, and dockerd then wants to load its docker-default profile
# with apparmor_parser, which the host (and so the guest) does not have: boot without it.
VM_MEMORY=${VM_MEMORY:-4G} VM_TIMEOUT=${VM_TIMEOUT:-2400} VM_APPEND="apparmor=0" \
    bash scripts/vm/run-in-vm.sh scripts/vm/guest-docker.sh
echo "docker-in-vm: passed in $(($(date +%s) - start)) s"
