#!/bin/sh
# Create and bring up a virtual CAN interface (default vcan0) on this Linux host.
#
#   sudo scripts/setup-vcan.sh [NAME]
#
# Idempotent: an existing interface of that name is only brought up. Needs root and a kernel
# with the vcan module (most distribution kernels; not Docker Desktop's, see README.md).
set -eu

name=${1:-vcan0}

fail() {
    echo "setup-vcan: $*" >&2
    exit 1
}

[ "$(id -u)" -eq 0 ] || fail "must run as root (try: sudo $0 $name)"
command -v ip >/dev/null 2>&1 || fail "'ip' not found: install iproute2"

if ! ip link show dev "$name" >/dev/null 2>&1; then
    if [ ! -d /sys/module/vcan ]; then
        command -v modprobe >/dev/null 2>&1 || fail "'modprobe' not found: install kmod"
        modprobe vcan ||
            fail "cannot load the vcan module: this kernel ($(uname -r)) has no CAN support"
    fi
    ip link add dev "$name" type vcan || fail "cannot create $name (ip link add ... type vcan)"
fi

kind=$(ip -details link show dev "$name" | awk '/^ +vcan/{print "vcan"; exit}')
[ "$kind" = vcan ] || echo "setup-vcan: note: $name exists but is not a vcan device" >&2

ip link set up dev "$name" || fail "cannot bring $name up"
echo "setup-vcan: $name is up"
