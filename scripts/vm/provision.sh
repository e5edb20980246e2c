#!/usr/bin/env bash
# Prepare this (Debian/Ubuntu, root) host to boot a small virtme-ng VM with real SocketCAN.
#
# The development and CI kernels are built without CAN, so the real-SocketCAN tests run in a
# VM booting Debian's own kernel, which ships vcan, can-raw and can-isotp as modules (see
# docs/testing-socketcan.md). Idempotent: each step is skipped when its result is present.
#
# Environment:
#   VNG_VENV       virtualenv for virtme-ng            (default /opt/vng)
#   VM_KERNEL_DIR  where Debian's kernel is extracted  (default /opt/airpath-fdi/vm-kernel);
#                  not under /var/cache, /var/tmp or /var/log, which the guest mounts empty
# On success, "$VM_KERNEL_DIR/vmlinuz" points at the kernel to boot.
set -euo pipefail

VNG_VENV=${VNG_VENV:-/opt/vng}
VM_KERNEL_DIR=${VM_KERNEL_DIR:-/opt/airpath-fdi/vm-kernel}
HOST_PACKAGES=(qemu-system-x86 kmod busybox-static can-utils iproute2)

fail() {
    echo "provision: $*" >&2
    echo "provision: the SocketCAN VM cannot be had on this machine; failing (not skipping)." >&2
    exit 1
}

[ "$(id -u)" -eq 0 ] || fail "must run as root (installs packages, writes /lib/modules)"
command -v apt-get >/dev/null || fail "apt-get not found: a Debian or Ubuntu host is needed"

# The package lists may be missing or stale on a fresh machine: update them once, on demand.
apt_updated=0
apt_update_once() {
    [ "$apt_updated" -eq 1 ] && return 0
    apt-get update -q || fail "apt-get update failed"
    apt_updated=1
}

missing=()
for pkg in "${HOST_PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" ||
        missing+=("$pkg")
done
if [ "${#missing[@]}" -gt 0 ]; then
    echo "provision: installing ${missing[*]}"
    apt_update_once
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "${missing[@]}" ||
        fail "apt-get install ${missing[*]} failed"
fi

if [ ! -x "$VNG_VENV/bin/vng" ]; then
    echo "provision: installing virtme-ng into $VNG_VENV"
    python3 -m venv "$VNG_VENV" || fail "python3 -m venv $VNG_VENV failed"
    # 1.42 is the version checked on these machines (see the shared note on SocketCAN).
    "$VNG_VENV/bin/pip" install --quiet "virtme-ng==1.42" || fail "pip install virtme-ng failed"
fi

if [ ! -e "$VM_KERNEL_DIR/vmlinuz" ]; then
    # The metapackage linux-image-amd64 names the current kernel package.
    kernel_package() {
        apt-cache depends linux-image-amd64 2>/dev/null |
            awk '/Depends: linux-image-/{print $2; exit}'
    }
    pkg=$(kernel_package)
    if [ -z "$pkg" ]; then
        apt_update_once
        pkg=$(kernel_package)
    fi
    [ -n "$pkg" ] || fail "apt-cache cannot name the kernel package behind linux-image-amd64"
    ver=${pkg#linux-image-}
    echo "provision: extracting $pkg into $VM_KERNEL_DIR"
    download=$(mktemp -d)
    # A stale list may name a version the archive no longer has: update and try once more.
    # As root into a private directory: no _apt sandbox user (it could not write there).
    fetch() { (cd "$download" && apt-get download -q -o APT::Sandbox::User=root "$pkg"); }
    fetch || { apt_update_once && fetch; } ||
        fail "apt-get download $pkg failed"
    mkdir -p "$VM_KERNEL_DIR"
    dpkg -x "$download/${pkg}"_*.deb "$VM_KERNEL_DIR" || fail "dpkg -x of $pkg failed"
    rm -rf "$download"
    # virtme-ng points the guest's /lib/modules at the modules next to the kernel it boots
    # (VM_KERNEL_DIR/lib/modules/VER), so their index is built there, not in the host's.
    depmod -b "$VM_KERNEL_DIR" "$ver" || fail "depmod $ver failed"
    ln -sfn "$VM_KERNEL_DIR/boot/vmlinuz-$ver" "$VM_KERNEL_DIR/vmlinuz"
fi

[ -r "$VM_KERNEL_DIR/vmlinuz" ] || fail "no readable kernel at $VM_KERNEL_DIR/vmlinuz"
echo "provision: ready (kernel $(readlink -f "$VM_KERNEL_DIR/vmlinuz"))"
