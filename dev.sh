#!/usr/bin/env bash
# Set up everything latchgraph needs (once), then run a task.
#
#   ./dev.sh demo [--task painting|tire] ...   the main job: explore, discover, fit, plan, evaluate
#   ./dev.sh test                              lint, type-check and the whole test suite
#   ./dev.sh latchgraph ARGS...                any latchgraph command
#   ./dev.sh setup                             only the set-up
#
# Set-up: system packages (apt-get, when missing), a virtual environment in .venv with the
# CPU build of torch installed first, then the project with its extras. It is redone when
# pyproject.toml changes.
set -euo pipefail
cd "$(dirname "$0")"

SYSTEM_PACKAGES=(libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0 libgl1 podman runc debootstrap)
PYTHON=${PYTHON:-python3.11}
STAMP=.venv/.latchgraph-installed

system_setup() {
  local missing=()
  for pkg in "${SYSTEM_PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
  done
  if [ ${#missing[@]} -gt 0 ]; then
    echo "dev.sh: installing system packages: ${missing[*]}" >&2
    local sudo=""
    [ "$(id -u)" -eq 0 ] || sudo="sudo"
    $sudo apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
  fi
}

python_setup() {
  local want
  want=$(sha256sum pyproject.toml | cut -d' ' -f1)
  if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$want" ] && [ -x .venv/bin/python ]; then
    return
  fi
  echo "dev.sh: setting up .venv" >&2
  [ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
  .venv/bin/python -m pip install -q --upgrade pip >/dev/null
  # The CPU build, pinned and installed first: an unpinned torch pulls a multi-GB CUDA build.
  .venv/bin/python -m pip install -q torch==2.13.0
  .venv/bin/python -m pip install -q -e ".[dev,ray,baselines]"
  echo "$want" > "$STAMP"
}

export MUJOCO_GL=${MUJOCO_GL:-egl}
export PYOPENGL_PLATFORM=${PYOPENGL_PLATFORM:-$MUJOCO_GL}

cmd=${1:-test}
shift || true
case "$cmd" in
  setup)
    system_setup; python_setup ;;
  test)
    system_setup; python_setup
    .venv/bin/ruff check .
    .venv/bin/mypy
    exec .venv/bin/python -m pytest "$@" ;;
  demo)
    system_setup; python_setup
    exec .venv/bin/latchgraph demo "$@" ;;
  latchgraph)
    system_setup; python_setup
    exec .venv/bin/latchgraph "$@" ;;
  *)
    echo "usage: ./dev.sh demo|test|latchgraph ARGS|setup" >&2; exit 2 ;;
esac
