# The simulator, the diagnostic service and (on demand) the scan tool, each in its own
# container of the one image built from ./Dockerfile. Two ways onto one CAN bus (README.md):
#
# (a) Linux, the host's vcan0 (real SocketCAN; the containers share the host's network):
#       sudo scripts/setup-vcan.sh
#       docker compose up -d
#       docker compose run --rm scan obd-scan dtc
#
# (b) No vcan on the host (Docker Desktop on macOS or Windows): a python-can-remote hub on a
#     virtual bus, every other container in the hub's network namespace so that all traffic
#     stays on its 127.0.0.1:
#       docker compose --env-file hub.env up -d
#       docker compose --env-file hub.env run --rm scan obd-scan dtc
#
# Simulator options (fault, noise, speed) through SIM_ARGS, e.g.
#       SIM_ARGS="--noise --fault pressure-sensor:1.2@30s" docker compose up -d
#
# One file for Docker Compose v2 (`docker compose`) and Debian's docker-compose 1.29: only
# what both accept (no top-level `name:`, which 1.29 rejects; the project is named after the
# directory, or -p NAME). scripts/docker/stack-test.sh runs it in CI with docker-compose 1.29.
# Health checks every FDI_HEALTH_INTERVAL (default 30s; CI uses less to finish sooner), each
# given FDI_HEALTH_TIMEOUT (default 10s; more under emulation).

x-image: &image
  image: airpath-fdi:latest
  build: .

# What every part shares: the bus, the python-can way, and the network it reaches it through.
x-on-bus: &on-bus
  <<: *image
  network_mode: ${FDI_NETWORK_MODE:-host}
  init: true
  environment:
    CAN_INTERFACE: ${CAN_INTERFACE:-socketcan}
    CAN_CHANNEL: ${CAN_CHANNEL:-vcan0}

services:
  hub:
    <<: *image
    profiles: [hub]
    init: true
    restart: unless-stopped
    command: ["python", "-m", "can_remote", "-i", "virtual", "-c", "hub",
              "-H", "127.0.0.1", "-p", "54701"]
    healthcheck:
      test: ["CMD", "python", "-c",
             "import can; can.Bus(interface='remote', channel='ws://127.0.0.1:54701/').shutdown()"]
      interval: ${FDI_HEALTH_INTERVAL:-30s}
      timeout: ${FDI_HEALTH_TIMEOUT:-10s}
      start_period: 10s

  simulator:
    <<: *on-bus
    restart: unless-stopped
    command: engine-sim run ${SIM_ARGS:---noise --fault egr:1.0@60s}
    healthcheck:
      test: ["CMD", "fdi-healthcheck", "--frame-id", "0x120", "--timeout", "5"]
      interval: ${FDI_HEALTH_INTERVAL:-30s}
      timeout: ${FDI_HEALTH_TIMEOUT:-10s}
      start_period: 30s

  service:
    <<: *on-bus
    restart: unless-stopped
    command: fdi-service -v run ${SERVICE_ARGS:-}
    volumes:
      - fdi-state:/var/lib/airpath-fdi
    # Healthy = its 0x3D0 fault frame is on the bus (the image's HEALTHCHECK, made explicit
    # here for its interval).
    healthcheck:
      test: ["CMD", "fdi-healthcheck", "--frame-id", "0x3D0", "--timeout", "5"]
      interval: ${FDI_HEALTH_INTERVAL:-30s}
      timeout: ${FDI_HEALTH_TIMEOUT:-10s}
      start_period: 30s

  scan:
    <<: *on-bus
    profiles: [scan]
    restart: "no"
    command: ["obd-scan", "info"]
    healthcheck:
      disable: true

volumes:
  fdi-state:
