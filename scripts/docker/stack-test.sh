#!/usr/bin/env bash
# The compose stack for real, on this host's Docker (scripts/docker/provision.sh first):
# builds the image, brings up hub + simulator + service with hub.env (the hub profile: the
# parts meet on a python-can-remote hub, since this kernel has no CAN) -- or, with
# STACK_BUS=socketcan, simulator + service on the host's network and its vcan0 (as in the
# SocketCAN VM, scripts/vm/docker-in-vm.sh) --, waits until they are healthy, and checks with `obd-scan dtc --json` in a container of its own that the
# simulator's fault (EGR stuck, SIM_ARGS) is the service's confirmed DTC (P0401). Then the
# simulator is stopped and the service container *recreated* (a new container, so only the
# state volume can carry the DTC over) and the DTC must still be there. Then everything stops
# (each part must end with exit status 0, no traceback) and `down -v` must leave no container
# and no volume of the project. Any failure prints the containers' logs and exits non-zero.
#
# Environment:
#   COMPOSE        the compose command (default: docker-compose, Debian's 1.29; or
#                  "docker compose" for Compose v2)
#   STACK_PROJECT  compose project name (default airpath-fdi-ci; removed at the end)
#   STACK_TIMEOUT  seconds for each wait (default 180)
#   STACK_BUS      hub (default: hub.env) or socketcan (network_mode host, CAN_CHANNEL or vcan0)
#   STACK_BUILD    1 (default) builds the image; 0 uses airpath-fdi:latest as it is (loaded)
#   FDI_HEALTH_INTERVAL, FDI_HEALTH_TIMEOUT  the health checks' (default here 3s and 10s)
set -euo pipefail
cd "$(dirname "$0")/../.."

if [ -z "${COMPOSE:-}" ]; then
    if command -v docker-compose >/dev/null; then COMPOSE=docker-compose; else COMPOSE="docker compose"; fi
fi
PROJECT=${STACK_PROJECT:-airpath-fdi-ci}
TIMEOUT=${STACK_TIMEOUT:-180}
EXPECTED_DTC=P0401
# Sooner than the defaults, so that CI waits less: the fault from t = 5 s, checks every 3 s.
export SIM_ARGS="--noise --fault egr:1.0@5s"
export FDI_HEALTH_INTERVAL=${FDI_HEALTH_INTERVAL:-3s} FDI_HEALTH_TIMEOUT=${FDI_HEALTH_TIMEOUT:-10s}
BUS=${STACK_BUS:-hub}
case "$BUS" in
hub) env_file=(--env-file hub.env) parts=(hub simulator service) ;;
socketcan)
    env_file=() parts=(simulator service)
    export CAN_INTERFACE=socketcan CAN_CHANNEL=${CAN_CHANNEL:-vcan0} FDI_NETWORK_MODE=host
    ;;
*) echo "docker-stack: STACK_BUS=$BUS: hub or socketcan" >&2; exit 2 ;;
esac

read -r -a compose_cmd <<<"$COMPOSE"
compose() { "${compose_cmd[@]}" "${env_file[@]}" -p "$PROJECT" "$@"; }
start=$(date +%s)
say() { echo "docker-stack [$(($(date +%s) - start)) s]: $*"; }

finished=0
on_exit() {
    local rc=$?
    if [ "$finished" -ne 1 ]; then
        echo "docker-stack: FAILED (exit $rc); the containers and their logs:" >&2
        compose ps -a >&2 || true
        compose logs --no-color --tail 60 >&2 || true
        compose down -v --remove-orphans >/dev/null 2>&1 || true
        [ "$rc" -eq 0 ] && rc=1
    fi
    exit "$rc"
}
trap on_exit EXIT
fail() { echo "docker-stack: $*" >&2; exit 1; }

# Containers by compose's labels through the docker CLI: one compose call costs a Python start
# (about a minute under the VM's emulation), a docker call does not.
container() {
    docker ps -a -q --filter "label=com.docker.compose.project=$PROJECT" \
        --filter "label=com.docker.compose.service=$1" --filter "label=com.docker.compose.oneoff=False"
}
service_log() { docker logs "$(container "$1")" 2>&1; }

wait_healthy() {
    local deadline=$(($(date +%s) + TIMEOUT)) part id state health
    for part in "$@"; do
        while :; do
            id=$(container "$part")
            [ -n "$id" ] || fail "no $part container"
            state=$(docker inspect -f '{{.State.Status}}' "$id")
            health=$(docker inspect -f '{{if .State.Health}}{{.State.Health.Status}}{{end}}' "$id")
            [ "$state" = running ] || fail "$part is $state, not running"
            [ "$health" = healthy ] && break
            [ "$(date +%s)" -lt "$deadline" ] || fail "$part not healthy within $TIMEOUT s ($health)"
            sleep 1
        done
        say "$part healthy"
    done
}

# obd-scan dtc --json in its own container, on the hub's network namespace; prints the JSON.
scan_dtc() { compose run --rm -T --no-deps scan obd-scan dtc --json --timeout 1; }

# Does the scan's JSON (stdin) name CODE among the confirmed DTCs of ECU 0x7E8 with the MIL on?
confirmed_with_mil() {
    python3 -c '
import json, sys
answer = json.load(sys.stdin)
(ecu,) = [e for e in answer["ecus"] if e["ecu_id"] == "0x7E8"]
codes = [d["code"] for d in ecu["dtcs"]["confirmed"]]
print("confirmed:", ",".join(codes) or "none", "MIL on" if ecu["status"]["mil_on"] else "MIL off")
sys.exit(0 if sys.argv[1] in codes and ecu["status"]["mil_on"] else 1)
' "$1"
}

wait_for_dtc() {
    local deadline=$(($(date +%s) + TIMEOUT)) answer
    while :; do
        if answer=$(scan_dtc) && confirmed_with_mil "$EXPECTED_DTC" <<<"$answer"; then
            return 0
        fi
        [ "$(date +%s)" -lt "$deadline" ] || fail "$EXPECTED_DTC not confirmed within $TIMEOUT s; last answer: $answer"
        sleep 3
    done
}

# A part stopped by compose must have ended by itself on SIGTERM: status 0, no traceback.
# The hub is python-can-remote's server, which keeps Python's default SIGTERM action: it is
# ended by the signal, status 143 (128 + 15) through the init process; that is accepted for it.
check_clean_exit() {
    local part=$1 allowed=${2:-0} id code
    id=$(container "$part")
    code=$(docker inspect -f '{{.State.ExitCode}}' "$id")
    case " $allowed " in
    *" $code "*) ;;
    *) service_log "$part" | tail -30 >&2; fail "$part exited with status $code (expected $allowed)" ;;
    esac
    if service_log "$part" | grep -q -E 'Traceback|was not properly shut down'; then
        service_log "$part" | tail -30 >&2
        fail "$part printed a traceback or an unclosed bus when stopped"
    fi
    say "$part stopped cleanly (exit $code)"
}

say "using $("${compose_cmd[@]}" version --short 2>/dev/null || "${compose_cmd[@]}" version | head -1)"
# The build reaches the package index through the host's network (no registry, no proxy
# inside Docker's bridge here); users build with `docker compose build` as usual.
if [ "${STACK_BUILD:-1}" = 1 ]; then
    docker build --network host -q -t airpath-fdi:latest . >/dev/null
fi
say "image airpath-fdi:latest ready ($(docker image inspect -f '{{.Size}}' airpath-fdi:latest | awk '{printf "%.0f MB", $1/1e6}'))"

compose down -v --remove-orphans >/dev/null 2>&1 || true
compose up -d --no-build
say "bus: $BUS"
wait_healthy "${parts[@]}"
for part in "${parts[@]}"; do
    uid=$(docker exec "$(container "$part")" id -u)
    [ "$uid" = 10001 ] || fail "$part runs as uid $uid, not 10001"
done
say "${parts[*]}: uid 10001"

wait_for_dtc
say "obd-scan (in its own container) reads $EXPECTED_DTC, the simulator's EGR fault, from the service"

compose stop simulator >/dev/null
check_clean_exit simulator
old=$(container service)
compose up -d --no-deps --force-recreate service
new=$(container service)
[ -n "$new" ] && [ "$new" != "$old" ] || fail "the service container was not recreated"
deadline=$(($(date +%s) + TIMEOUT))
until service_log service | grep -q -E "starting: model=adapted .*dtcs=\S*$EXPECTED_DTC"; do
    [ "$(date +%s)" -lt "$deadline" ] || { service_log service | tail -20 >&2; fail "the recreated service did not start with $EXPECTED_DTC from its state volume"; }
    sleep 1
done
say "recreated service ($(echo "$old" | cut -c1-12) -> $(echo "$new" | cut -c1-12)) started with $EXPECTED_DTC and its adapted model from the state volume"
wait_for_dtc
say "obd-scan still reads $EXPECTED_DTC from the recreated service (no simulator running)"

compose stop >/dev/null
check_clean_exit service
if [ "$BUS" = hub ]; then check_clean_exit hub "0 143"; fi
compose down -v --remove-orphans
left=$(docker ps -a -q --filter "label=com.docker.compose.project=$PROJECT")
[ -z "$left" ] || fail "containers left after down: $left"
left=$(docker volume ls -q --filter "label=com.docker.compose.project=$PROJECT")
[ -z "$left" ] || fail "volumes left after down -v: $left"
say "down: no container and no volume of $PROJECT left"
finished=1
say "passed"
