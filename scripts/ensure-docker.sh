#!/usr/bin/env bash
# What `make compose-test` needs, on Debian 12: a running Docker daemon, docker-compose and
# debootstrap (the base image is made from Debian's packages: deploy/compose-test/). As root it
# installs the missing packages and starts dockerd; otherwise, or where dockerd cannot start, it
# says so and exits 2 (the compose test is then skipped by make, with this line).
set -euo pipefail

missing=()
command -v dockerd >/dev/null 2>&1 || missing+=(docker.io)
command -v docker-compose >/dev/null 2>&1 || missing+=(docker-compose)
command -v debootstrap >/dev/null 2>&1 || missing+=(debootstrap)
source "$(dirname "$0")/apt-install-missing.sh"
install_missing 2 compose-test "${missing[@]}"

if ! docker info >/dev/null 2>&1; then
    if [ "$(id -u)" -ne 0 ]; then
        echo "compose-test needs a running Docker daemon (sudo systemctl start docker)" >&2
        exit 2
    fi
    # No bridge and no iptables rules: the stack uses the host's network only.
    echo "starting dockerd (log: /tmp/pssfarm-dockerd.log)"
    nohup dockerd --bridge=none --iptables=false >/tmp/pssfarm-dockerd.log 2>&1 &
    for _ in $(seq 60); do
        docker info >/dev/null 2>&1 && break
        sleep 1
    done
    if ! docker info >/dev/null 2>&1; then
        echo "dockerd did not start: $(tail -3 /tmp/pssfarm-dockerd.log)" >&2
        exit 2
    fi
fi
echo "docker: $(docker info --format '{{.ServerVersion}} ({{.Driver}})')"
