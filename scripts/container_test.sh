#!/usr/bin/env bash
# Build and run the production image with podman, for tests/service/test_container.py.
#
#   scripts/container_test.sh build           build localhost/latchgraph:test (prints nothing else on success)
#   scripts/container_test.sh run PORT KEY    start it on the host network; prints the container id
#   scripts/container_test.sh logs ID | stop ID
#
# No registry is needed: the base image is a Debian bookworm root filesystem made with debootstrap
# and imported as localhost/base (its tarball is cached). Podman's storage lives under
# $LATCHGRAPH_CONTAINER_CACHE (default: $TMPDIR/latchgraph-container), so layers are reused
# between runs. Installs podman, runc and debootstrap with apt-get when they are missing.
set -euo pipefail

CACHE="${LATCHGRAPH_CONTAINER_CACHE:-${TMPDIR:-/tmp}/latchgraph-container}"
IMAGE="localhost/latchgraph:test"
REPO="${LATCHGRAPH_BUILD_CONTEXT:-$(cd "$(dirname "$0")/.." && pwd)}"
MIRROR="${DEBIAN_MIRROR:-http://deb.debian.org/debian}"
HOST_CA=/etc/ssl/certs/ca-certificates.crt
mkdir -p "$CACHE"

podman_() {
  podman --root "$CACHE/storage" --runroot "$CACHE/run" --runtime runc --cgroup-manager cgroupfs \
    --events-backend none "$@"
}

ensure_tools() {
  local missing=()
  for tool in podman runc debootstrap; do command -v "$tool" >/dev/null || missing+=("$tool"); done
  if ((${#missing[@]})); then
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq podman runc debootstrap >/dev/null
  fi
}

ensure_base() {
  if podman_ image exists localhost/base; then return; fi
  if [[ ! -s "$CACHE/base.tar" ]]; then
    rm -rf "$CACHE/rootfs"
    debootstrap --variant=minbase bookworm "$CACHE/rootfs" "$MIRROR" >"$CACHE/debootstrap.log" 2>&1 \
      || { tail -20 "$CACHE/debootstrap.log" >&2; exit 1; }
    tar -C "$CACHE/rootfs" -c . >"$CACHE/base.tar.tmp"
    mv "$CACHE/base.tar.tmp" "$CACHE/base.tar"
    rm -rf "$CACHE/rootfs"
  fi
  podman_ import "$CACHE/base.tar" localhost/base >/dev/null
}

build() {
  ensure_tools
  ensure_base
  local args=(--format docker --network host --ulimit nofile=20000:20000 --ulimit nproc=4096:4096
              --build-arg BASE_IMAGE=localhost/base -t "$IMAGE")
  if [[ -f "$HOST_CA" ]]; then
    args+=(-v "$HOST_CA:/etc/ssl/certs/host-ca.crt:ro" --build-arg PIP_CERT=/etc/ssl/certs/host-ca.crt)
  fi
  # A CPU torch wheel on this machine (no route to the PyTorch index here) is used as is.
  local wheel
  wheel="$(ls /opt/wheels/torch-2.13.0+cpu-*.whl 2>/dev/null | head -1 || true)"
  if [[ -n "$wheel" ]]; then
    args+=(-v /opt/wheels:/wheels:ro --build-arg "TORCH_INSTALL=/wheels/$(basename "$wheel")")
  fi
  podman_ build "${args[@]}" "$REPO" >"$CACHE/build.log" 2>&1 || { tail -40 "$CACHE/build.log" >&2; exit 1; }
}

run() {
  local port="$1" key="$2"
  podman_ run -d --rm --network host --ulimit nofile=20000:20000 --ulimit nproc=4096:4096 \
    -e "PORT=$port" -e "LATCHGRAPH_API_KEYS=$key" "$IMAGE"
}

case "${1:-}" in
  build) build ;;
  run) run "$2" "$3" ;;
  logs) podman_ logs "$2" ;;
  inspect) podman_ image inspect "$IMAGE" ;;
  exec) shift; podman_ exec "$@" ;;
  stop) podman_ stop -t 10 "$2" >/dev/null 2>&1 || podman_ rm -f "$2" >/dev/null 2>&1 || true ;;
  *) echo "usage: $0 build | run PORT KEY | logs ID | inspect | exec ID CMD... | stop ID" >&2; exit 2 ;;
esac
