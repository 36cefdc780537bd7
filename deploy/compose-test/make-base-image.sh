#!/usr/bin/env bash
# Makes the Debian 12 base image `make compose-test` builds on, from Debian's own packages
# (no image registry is reachable here): debootstrap into a folder, then `docker import`.
#   deploy/compose-test/make-base-image.sh [IMAGE]     (default pssfarm-base:bookworm)
# It holds what the pssfarm Dockerfile needs from its base (python3 with venv, libllvm19) and
# redis-server, so the same image runs the stack's Redis. The host's certificate authorities go
# in too (and pip is told to use them): a machine whose HTTPS goes through its own CA reaches
# the package index from inside a build as it does outside. Skips the work if IMAGE exists.
set -euo pipefail

image="${1:-pssfarm-base:bookworm}"
mirror="${PSSFARM_DEBIAN_MIRROR:-http://deb.debian.org/debian}"

if docker image inspect "$image" >/dev/null 2>&1; then
    echo "base image $image exists"
    exit 0
fi
root="$(mktemp -d /tmp/pssfarm-base.XXXXXX)"
trap 'rm -rf "$root"' EXIT
echo "debootstrap bookworm into $root (a few minutes)"
debootstrap --variant=minbase \
    --include=python3,python3-venv,libllvm19,redis-server,ca-certificates,passwd \
    bookworm "$root" "$mirror" >"$root.log" 2>&1 || { tail -20 "$root.log"; exit 1; }
rm -f "$root.log"
cp /etc/ssl/certs/ca-certificates.crt "$root/etc/ssl/certs/ca-certificates.crt"
rm -rf "$root"/var/lib/apt/lists/* "$root"/var/cache/apt/archives/*.deb
tar -C "$root" -c . | docker import \
    --change 'ENV PIP_CERT=/etc/ssl/certs/ca-certificates.crt' \
    --change 'ENV LANG=C.UTF-8' \
    --change 'CMD ["/bin/bash"]' - "$image" >/dev/null
echo "base image $image made"
