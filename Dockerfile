# One image for the three parts of airpath-fdi; the command chooses which one runs:
#   docker run ... airpath-fdi fdi-service run          (the default)
#   docker run ... airpath-fdi engine-sim run --speed 1
#   docker run ... airpath-fdi obd-scan dtc --json
# The bus is configured the python-can way: CAN_INTERFACE / CAN_CHANNEL (socketcan on vcan0
# by default) or --interface/--channel. See docker-compose.yml and README.md.
#
# The install step is the one the tests run (`pip install ".[...]"`, not editable; see the
# Makefile), and the commands are the ones tests/e2e/test_e2e_processes.py starts as processes.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# Build from a copy of the sources, install the wheel (with python-can-remote for the hub
# set-up), then drop the sources: the image runs the installed package only.
WORKDIR /tmp/src
COPY pyproject.toml README.md ./
COPY dbc/ dbc/
COPY infra/ infra/
COPY simulator/ simulator/
COPY service/ service/
COPY scantool/ scantool/
# Versions come from pyproject.toml's bounds; DL3013 (pin pip packages) does not apply to ".".
# hadolint ignore=DL3013
RUN python -m pip install ".[remote]" \
    && rm -rf /tmp/src
COPY docker/healthcheck.py /usr/local/bin/fdi-healthcheck

# Raw CAN sockets need no privileges: the processes run as an unprivileged user. The state
# directory (DTC memory, adapted model) is a volume so that it outlives the container.
RUN useradd --system --uid 10001 --user-group --create-home --home-dir /home/fdi fdi \
    && mkdir -p /var/lib/airpath-fdi \
    && chown fdi:fdi /var/lib/airpath-fdi
USER 10001:10001
WORKDIR /home/fdi
ENV FDI_STATE_DIR=/var/lib/airpath-fdi \
    CAN_INTERFACE=socketcan \
    CAN_CHANNEL=vcan0
VOLUME ["/var/lib/airpath-fdi"]

# Healthy = the service's fault frame (0x3D0, sent at least once a second) is on the bus.
# docker-compose.yml checks the simulator by its 0x120 frame instead.
HEALTHCHECK --interval=30s --timeout=10s --start-period=30s --retries=3 \
    CMD ["fdi-healthcheck", "--frame-id", "0x3D0", "--timeout", "5"]

CMD ["fdi-service", "run"]
