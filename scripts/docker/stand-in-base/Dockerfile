# A stand-in for the official python:3.11-slim, for machines that reach no image registry
# (the project's CI): Debian bookworm (whose python3 is 3.11) from Debian's own packages,
# imported by scripts/docker/provision.sh as airpath-base:bookworm. The project's Dockerfile
# keeps FROM python:3.11-slim for everyone else; this only fills that tag where it is absent.
FROM airpath-base:bookworm
# The host's CA bundle: pip inside `docker build --network host` then trusts the same
# certificates the host does on its way to the package index.
COPY host-ca.crt /etc/ssl/certs/ca-certificates.crt
# Where the official image has them; EXTERNALLY-MANAGED would stop a system-wide pip install,
# which is what the official image allows and the project's Dockerfile does.
RUN ln -s /usr/bin/python3 /usr/local/bin/python \
    && ln -s /usr/bin/pip3 /usr/local/bin/pip \
    && rm -f /usr/lib/python3*/EXTERNALLY-MANAGED
ENV PIP_CERT=/etc/ssl/certs/ca-certificates.crt \
    SSL_CERT_FILE=/etc/ssl/certs/ca-certificates.crt \
    REQUESTS_CA_BUNDLE=/etc/ssl/certs/ca-certificates.crt
LABEL org.airpath-fdi.stand-in="python:3.11-slim built from Debian bookworm packages"
