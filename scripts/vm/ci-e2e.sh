#!/usr/bin/env bash
# CI step: the end-to-end tests on real SocketCAN (vcan0), in a virtme-ng VM booting Debian's
# kernel, because the kernel of the CI machines has no CAN. Provisions the host first (root).
# Never skips: if the VM cannot be had, it says so and fails.
#
# Time budget: VM_TIMEOUT seconds for the VM (default 1800 = 30 min; the test inside has
# 1500 s); it took 7-17 minutes here on a loaded 2-core machine. Provisioning a fresh machine
# (apt packages, virtme-ng, the 70 MB kernel package) comes on top, about a minute.
set -euo pipefail
cd "$(dirname "$0")/../.."

start=$(date +%s)
bash scripts/vm/provision.sh

# Matplotlib (imported by cantools' CLI) builds a font cache on first use, which takes minutes
# under emulation: build it here on the host, in the directory the guest writes its log to.
VM_OUT=$(mktemp -d /tmp/airpath-vm.XXXXXX)
export VM_OUT
MPLCONFIGDIR="$VM_OUT/matplotlib" .venv/bin/python -c "import matplotlib.font_manager"

VM_TIMEOUT=${VM_TIMEOUT:-1800} bash scripts/vm/run-in-vm.sh scripts/vm/guest-e2e.sh
# Written by tests/e2e/test_e2e_socketcan.py: vcan0 deleted and created anew, bus back -> first
# OBD answer (emulated time: behaviour, not speed).
cat "$VM_OUT/bus-loss-vcan0.txt" 2>/dev/null || echo "ci-e2e: no bus-loss measure written"
echo "ci-e2e: real-SocketCAN end-to-end step passed in $(($(date +%s) - start)) s"
