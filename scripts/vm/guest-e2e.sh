#!/bin/bash
# Runs inside the VM (as root, on Debian's kernel): creates vcan0, loads kernel ISO-TP, and
# runs the real-SocketCAN end-to-end tests against it. Started by scripts/vm/ci-e2e.sh.
set -u

echo "guest: kernel $(uname -r), $(nproc) CPU(s), in $(pwd)"
bash scripts/setup-vcan.sh vcan0 || exit 1
modprobe can-isotp || { echo "guest: cannot load can-isotp (kernel ISO-TP for isotpsend)"; exit 1; }
for tool in candump isotpsend isotprecv; do
    command -v "$tool" >/dev/null || { echo "guest: $tool missing (can-utils)"; exit 1; }
done

python=${PYTHON:-.venv/bin/python}
[ -x "$python" ] || { echo "guest: no $python (run make setup on the host first)"; exit 1; }

# The root file system is the host's, read-only: no byte-code or pytest cache writes.
export PYTHONDONTWRITEBYTECODE=1
# Matplotlib's font cache, built on the host by ci-e2e.sh (minutes to build under emulation).
export MPLCONFIGDIR="$VM_OUT/matplotlib"
# Tells the tests that vcan0 must be there: missing SocketCAN fails, it is never skipped.
export AIRPATH_E2E_SOCKETCAN=vcan0
# Temporary files (each process's log) in the shared directory: readable from the host.
"$python" -m pytest -p no:cacheprovider -v -rs --basetemp "$VM_OUT/pytest" \
    tests/e2e/test_e2e_socketcan.py
