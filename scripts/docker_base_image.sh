#!/usr/bin/env bash
# Makes the Dockerfile's base image, python:3.11-slim-bookworm, offline: from Debian's
# packages (debootstrap, the mirror apt uses), for a machine that cannot pull from a
# registry.  Needs root, debootstrap and a running Docker engine (docs/deploy.md).
#
#   sudo scripts/docker_base_image.sh [TAG]      # TAG: python:3.11-slim-bookworm
#
# An image of that name already there is kept (FORCE=1 makes it again).  The image is
# Debian's python3 with a venv at /usr/local, so that sys.prefix is /usr/local as in
# the official image, and this machine's CA bundle, so that pip in a container
# reaches the package index through the same proxy as here.
set -euo pipefail

TAG="${1:-python:3.11-slim-bookworm}"
SUITE=bookworm
RAW="spott-base-raw:$SUITE"
CA=/etc/ssl/certs/ca-certificates.crt

die() { echo "docker_base_image.sh: error: $*" >&2; exit 1; }

[ "$(id -u)" -eq 0 ] || die "needs root (debootstrap)"
command -v debootstrap >/dev/null || die "no debootstrap (apt-get install debootstrap)"
docker info >/dev/null 2>&1 || die "no Docker engine answers (start dockerd)"
if docker image inspect "$TAG" >/dev/null 2>&1 && [ -z "${FORCE:-}" ]; then
    echo "docker_base_image.sh: $TAG is there already (FORCE=1 makes it again)"
    exit 0
fi

# the mirror apt uses here: the first deb URI of the main suite
mirror=$(grep -hs -E '^(URIs:|deb )' /etc/apt/sources.list.d/*.sources /etc/apt/sources.list \
         | grep -v security | sed -E 's/^URIs: *//; s/^deb +(\[[^]]*\] +)?//; s/ .*//' | head -n1 || true)
[ -n "$mirror" ] || mirror=http://deb.debian.org/debian

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
echo "docker_base_image.sh: debootstrap $SUITE from $mirror ..."
debootstrap --variant=minbase --include=python3,python3-pip,python3-venv,ca-certificates \
    "$SUITE" "$work/root" "$mirror" >"$work/debootstrap.log" 2>&1 ||
    { tail -n 5 "$work/debootstrap.log" >&2; die "debootstrap failed"; }
[ -f "$CA" ] && cp "$CA" "$work/root/etc/ssl/certs/ca-certificates.crt"
rm -rf "$work/root/var/cache/apt/archives/"*.deb "$work/root/var/lib/apt/lists/"*

tar -C "$work/root" -c . | docker import - "$RAW" >/dev/null
# sys.prefix /usr/local, as in the official image: pip installs scripts and libraries
# (mpich's libmpi) where the image's PATH and the Dockerfile expect them
docker build -q -t "$TAG" - >/dev/null <<EOF
FROM $RAW
RUN python3 -m venv /usr/local
ENV PATH=/usr/local/bin:/usr/local/sbin:/usr/bin:/usr/sbin:/bin:/sbin \\
    LANG=C.UTF-8 \\
    PIP_CERT=/etc/ssl/certs/ca-certificates.crt
CMD ["python3"]
EOF
docker image rm "$RAW" >/dev/null 2>&1 || true
echo "docker_base_image.sh: made $TAG ($(docker run --rm "$TAG" python3 -c 'import sys; print(sys.version.split()[0], sys.prefix)'))"
