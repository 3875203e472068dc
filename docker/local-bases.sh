#!/usr/bin/env bash
# Local stand-ins for the upstream base images the Dockerfiles and compose name (python:3.11-slim,
# redis:7.2), built from Debian 12's own packages, for a host that reaches Debian's archive and PyPI but not
# Docker Hub:
#   plana3r-local/debian:12    debootstrap --variant=minbase bookworm, imported with `docker import`
#   plana3r-local/python:3.11  that + Debian's python3.11, venv and pip  (stands in for python:3.11-slim)
#   plana3r-local/redis:7      that + Debian's redis-server              (stands in for redis:7.2)
# Use them with the build ARG / variable each file takes (what `make docker-test` does):
#   PYTHON_IMAGE=plana3r-local/python:3.11 PLANA3R_REDIS_IMAGE=plana3r-local/redis:7
# The debootstrap step runs once (the imported image is kept); the two builds are cached by Docker.
# Needs root, debootstrap and a running Docker engine.  DEBIAN_MIRROR overrides the archive.
set -euo pipefail
cd "$(dirname "$0")"
MIRROR=${DEBIAN_MIRROR:-http://deb.debian.org/debian}
DEBIAN_IMAGE=plana3r-local/debian:12
PYTHON_IMAGE=plana3r-local/python:3.11
REDIS_IMAGE=plana3r-local/redis:7

if ! docker image inspect "$DEBIAN_IMAGE" > /dev/null 2>&1; then
  command -v debootstrap > /dev/null || { echo "local-bases: debootstrap is missing (apt-get install debootstrap)" >&2; exit 1; }
  tmp=$(mktemp -d)
  trap 'rm -rf "$tmp"' EXIT
  echo "local-bases: debootstrap bookworm from $MIRROR (a few minutes)"
  debootstrap --variant=minbase bookworm "$tmp/root" "$MIRROR" > "$tmp/debootstrap.log" 2>&1 \
    || { tail -30 "$tmp/debootstrap.log" >&2; exit 1; }
  # what an image does not need: downloaded packages, package lists, man pages and docs
  rm -rf "$tmp"/root/var/cache/apt/archives/*.deb "$tmp"/root/var/cache/apt/*.bin "$tmp"/root/var/lib/apt/lists/* \
    "$tmp"/root/usr/share/man/* "$tmp"/root/usr/share/doc/* "$tmp"/root/var/log/*.log
  printf 'deb %s bookworm main\ndeb %s bookworm-updates main\ndeb http://deb.debian.org/debian-security bookworm-security main\n' \
    "$MIRROR" "$MIRROR" > "$tmp/root/etc/apt/sources.list"
  tar -C "$tmp/root" --numeric-owner -c . \
    | docker import --change 'ENV LANG=C.UTF-8' --change 'LABEL io.plana3r.image=local-base' --change 'CMD ["bash"]' \
      --message "debootstrap --variant=minbase bookworm ($MIRROR)" - "$DEBIAN_IMAGE"
fi

# The host's own extra CA certificates (/usr/local/share/ca-certificates: e.g. a TLS-inspecting proxy's,
# without which pip cannot reach PyPI from a build here) go into the python base's trust store, and pip there
# uses that store. An upstream python:3.11-slim has neither: an operator behind such a proxy adds the same.
ctx=$(mktemp -d)
trap 'rm -rf "$ctx" ${tmp:+"$tmp"}' EXIT
mkdir "$ctx/ca"
cp local/Dockerfile.python "$ctx/"
find /usr/local/share/ca-certificates -maxdepth 1 -name '*.crt' -exec cp {} "$ctx/ca/" \; 2> /dev/null || true
# `--network host`: this engine has no bridge network (dockerd --bridge=none), and apt needs the archive
docker build --network host --build-arg DEBIAN_IMAGE="$DEBIAN_IMAGE" -f "$ctx/Dockerfile.python" -t "$PYTHON_IMAGE" "$ctx"
docker build --network host --build-arg DEBIAN_IMAGE="$DEBIAN_IMAGE" -f local/Dockerfile.redis -t "$REDIS_IMAGE" local
docker image ls --format '{{.Repository}}:{{.Tag}}  {{.Size}}' plana3r-local/*
