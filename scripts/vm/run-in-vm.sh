#!/usr/bin/env bash
# Boot Debian's kernel in a virtme-ng VM that sees this host's file system, and run one
# script in it as root.
#
#   scripts/vm/run-in-vm.sh SCRIPT [ARG...]
#
# The guest's output is printed here and the script's exit status becomes this one's.
# `vng --exec` on these machines neither returns the guest's output nor its exit status (it
# answers 255), so the guest writes both into a shared read-write directory that is read
# after the VM has stopped. KVM guests hang at "Probing EDD" here: software emulation only.
#
# Environment:
#   VNG_VENV       virtme-ng's virtualenv (default /opt/vng), from scripts/vm/provision.sh
#   VM_KERNEL_DIR  extracted kernel (default /opt/airpath-fdi/vm-kernel)
#   VM_TIMEOUT     seconds before the VM is stopped and the run fails (default 900)
#   VM_MEMORY      guest memory (default 2G)
#   VM_OUT         directory for the guest's log and status (default: a new temporary one)
#   VM_APPEND      extra kernel boot options (default none)
set -euo pipefail

[ "$#" -ge 1 ] || { echo "usage: $0 SCRIPT [ARG...]" >&2; exit 2; }
script=$(readlink -f "$1")
shift

VNG_VENV=${VNG_VENV:-/opt/vng}
VM_KERNEL_DIR=${VM_KERNEL_DIR:-/opt/airpath-fdi/vm-kernel}
VM_TIMEOUT=${VM_TIMEOUT:-900}
VM_MEMORY=${VM_MEMORY:-2G}

fail() {
    echo "run-in-vm: $*" >&2
    echo "run-in-vm: the SocketCAN VM could not be had; failing (not skipping)." >&2
    exit 1
}

[ -r "$script" ] || fail "no such script: $1"
# The guest sees the host's root file system, except these, which it mounts empty.
case "$(pwd)/" in
/var/cache/* | /var/tmp/* | /var/log/* | /var/lib/apt/* | /run/*)
    fail "the working directory $(pwd) is not visible in the guest; run from elsewhere" ;;
esac
[ -x "$VNG_VENV/bin/vng" ] || fail "virtme-ng missing at $VNG_VENV (run scripts/vm/provision.sh)"
kernel=$(readlink -f "$VM_KERNEL_DIR/vmlinuz" || true)
[ -r "$kernel" ] || fail "no kernel at $VM_KERNEL_DIR/vmlinuz (run scripts/vm/provision.sh)"

out=${VM_OUT:-$(mktemp -d /tmp/airpath-vm.XXXXXX)}
mkdir -p "$out"
rm -f "$out/log.txt" "$out/status"

# The wrapper the guest runs: absolute paths only, since the guest's working directory and
# environment are virtme-ng's choice. Arguments are passed through printf %q quoting.
args=""
for arg in "$@"; do args+=" $(printf '%q' "$arg")"; done
cat >"$out/guest.sh" <<GUEST
#!/bin/bash
exec >"$out/log.txt" 2>&1
cd $(printf '%q' "$(pwd)")
export VM_OUT=$(printf '%q' "$out") HOME=/tmp PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
bash $(printf '%q' "$script")$args
echo "EXIT=\$?" >"$out/status"
GUEST
chmod +x "$out/guest.sh"

echo "run-in-vm: booting $(basename "$kernel") (no KVM, ${VM_MEMORY}, limit ${VM_TIMEOUT}s)"
export PATH="$VNG_VENV/bin:$PATH"  # vng runs its helper virtme-run by name
start=$(date +%s)
vng_rc=0
append=()
[ -n "${VM_APPEND:-}" ] && append=(--append "$VM_APPEND")
timeout --kill-after=20 "$VM_TIMEOUT" "$VNG_VENV/bin/vng" --disable-kvm --memory "$VM_MEMORY" \
    "${append[@]}" --rwdir "$out" --run "$kernel" --exec "$out/guest.sh" >"$out/vng.txt" 2>&1 ||
    vng_rc=$?
elapsed=$(($(date +%s) - start))

if [ -f "$out/log.txt" ]; then
    cat "$out/log.txt"
fi
if [ ! -f "$out/status" ]; then
    echo "--- vng output (exit $vng_rc) ---" >&2
    tail -n 40 "$out/vng.txt" >&2
    [ "$vng_rc" -eq 124 ] && fail "the VM did not finish within ${VM_TIMEOUT}s"
    fail "the guest wrote no exit status (vng exit $vng_rc after ${elapsed}s)"
fi
status=$(sed -n 's/^EXIT=//p' "$out/status")
echo "run-in-vm: guest exit status ${status:-?} after ${elapsed}s in the VM (log in $out)"
[ "$status" = 0 ]
