#!/usr/bin/env bash
# Idempotent set-up of a local virtual environment in .venv with the pinned stack.
# Works on a fresh Debian machine that has Python 3.11, pip and apt-get.
set -euo pipefail
cd "$(dirname "$0")"
PY=${PYTHON:-}
if [ -z "$PY" ]; then
  for c in python3.11 python3; do
    if command -v "$c" >/dev/null 2>&1 && "$c" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
      PY=$c; break
    fi
  done
fi
[ -n "$PY" ] || { echo "setup.sh: Python 3.11 is required (set PYTHON=/path/to/python3.11)" >&2; exit 1; }
if [ ! -x .venv/bin/python ]; then
  if ! "$PY" -m venv .venv 2>/dev/null; then
    # Debian's Python lacks ensurepip until python3-venv is installed.
    echo "setup.sh: installing python3-venv with apt-get" >&2
    rm -rf .venv
    apt-get update -qq && apt-get install -y -qq python3-venv >/dev/null
    "$PY" -m venv .venv
  fi
fi
STAMP=.venv/.brachx-installed
if [ ! -f "$STAMP" ] || [ pyproject.toml -nt "$STAMP" ] || [ requirements.lock -nt "$STAMP" ]; then
  .venv/bin/python -m pip install -q --upgrade pip 2>&1 | grep -v '^WARNING: Location' || true
  .venv/bin/python -m pip install -q -c requirements.lock -e ".[test]" 2>&1 | grep -v '^WARNING: Location' || true
  .venv/bin/python -c "import brachx, jax, mujoco.mjx, flax, optax, orbax.checkpoint" 2>/dev/null \
    || { echo "setup.sh: the install failed" >&2; exit 1; }
  touch "$STAMP"
fi
# Video (brachx.render, python -m brachx.replay): imageio-ffmpeg ships its own ffmpeg binary
# for mp4; without it videos fall back to gif, so a failed install only warns.
if ! .venv/bin/python -c "import imageio_ffmpeg" 2>/dev/null; then
  .venv/bin/python -m pip install -q -c requirements.lock "imageio-ffmpeg==0.6.0" 2>&1 \
    | grep -v '^WARNING: Location' || true
  .venv/bin/python -c "import imageio_ffmpeg" 2>/dev/null \
    || echo "setup.sh: warning: imageio-ffmpeg did not install; videos will be gif" >&2
fi
# Offscreen OpenGL for MuJoCo's renderer: EGL (Mesa) and OSMesa. Only missing packages are
# installed, and only with apt-get; without it (or offline) the set-up goes on and the video
# step later fails with a one-line message, everything else works.
GL_PKGS="libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri libosmesa6"
if command -v dpkg-query >/dev/null 2>&1; then
  missing=""
  for p in $GL_PKGS; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing="$missing $p"
  done
  if [ -n "$missing" ]; then
    if command -v apt-get >/dev/null 2>&1 && apt-get update -qq >/dev/null 2>&1; then
      avail=""
      for p in $missing; do
        apt-cache show "$p" >/dev/null 2>&1 && avail="$avail $p"
      done
      if [ -n "$avail" ]; then
        echo "setup.sh: installing GL packages for offscreen rendering:$avail" >&2
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $avail \
          >/dev/null 2>&1 || echo "setup.sh: warning: apt-get could not install$avail" >&2
      fi
    else
      echo "setup.sh: warning: apt-get unavailable; not installing$missing (no videos)" >&2
    fi
  fi
fi
