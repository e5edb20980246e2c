#!/bin/bash
# Runs inside the VM (as root, on Debian's kernel): the compose stack on a real vcan0 in
# Docker. dockerd runs on a tmpfs data root (the guest's root file system is the host's,
# read-only), without iptables or a bridge (the stack uses the host's network, where vcan0
# is); the image comes from the host as a `docker save` archive in $VM_OUT. Then
# scripts/docker/stack-test.sh with STACK_BUS=socketcan does the checks of the CI step.
# Started by scripts/vm/docker-in-vm.sh.
set -u

echo "guest: kernel $(uname -r), $(nproc) CPU(s), $(awk '/MemTotal/{print $2 / 1024 " MB"}' /proc/meminfo)"
bash scripts/setup-vcan.sh vcan0 || exit 1
modprobe overlay || { echo "guest: cannot load overlay (Docker's storage driver)"; exit 1; }
if ! mountpoint -q /sys/fs/cgroup; then
    mount -t cgroup2 cgroup2 /sys/fs/cgroup || { echo "guest: cannot mount cgroup2"; exit 1; }
fi
root=/tmp/airpath-docker
mkdir -p "$root"
mount -t tmpfs -o size=${DOCKER_TMPFS:-2500m} tmpfs "$root" || { echo "guest: no tmpfs"; exit 1; }
mkdir -p "$root/data" "$root/exec" /run/docker-home
start=$(date +%s)
dockerd --data-root "$root/data" --exec-root "$root/exec" --pidfile "$root/dockerd.pid" \
    --host "unix://$root/docker.sock" --iptables=false --ip-masq=false --bridge=none \
    --storage-driver overlay2 >"$VM_OUT/dockerd.log" 2>&1 &
dockerd_pid=$!
export DOCKER_HOST="unix://$root/docker.sock" HOME=/run/docker-home
for _ in $(seq 240); do docker info >/dev/null 2>&1 && break; sleep 0.5; done
docker info --format 'guest: dockerd {{.ServerVersion}}, storage {{.Driver}}, cgroup v{{.CgroupVersion}}' ||
    { tail -30 "$VM_OUT/dockerd.log"; echo "guest: dockerd did not start"; exit 1; }
echo "guest: dockerd up in $(($(date +%s) - start)) s"
docker load -q -i "$VM_OUT/image.tar" || { echo "guest: docker load failed"; exit 1; }
echo "guest: image loaded after $(($(date +%s) - start)) s"

# Emulated time: Python starts in tens of seconds, so the health checks get room.
STACK_BUS=socketcan STACK_BUILD=0 STACK_TIMEOUT=${STACK_TIMEOUT:-900} \
    FDI_HEALTH_INTERVAL=20s FDI_HEALTH_TIMEOUT=120s STACK_PROJECT=airpath-fdi-vm \
    bash scripts/docker/stack-test.sh
rc=$?
kill "$dockerd_pid" 2>/dev/null
wait "$dockerd_pid" 2>/dev/null
exit $rc
