#!/usr/bin/env bash
# Installs everything dcling-jax, its simulator and its tests need on a fresh Debian/Ubuntu machine:
# the headless GL libraries MuJoCo renders with (EGL, Mesa's software rasteriser), PyTorch (CPU build; used by
# the converter and the tests only) and the package with all its extras.
#
# Python packages go into the active virtual environment, or, when none is active, into the project's own
# `.venv/` (made here with `python3 -m venv`; Debian and Ubuntu's system Python refuses `pip install`, PEP 668).
# Run things with that environment's interpreter: `.venv/bin/python`. Safe to run again.
set -euo pipefail
cd "$(dirname "$0")/.."

GL_PACKAGES="libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1 libopengl0"
if [ -z "${VIRTUAL_ENV:-}" ]; then
  GL_PACKAGES="$GL_PACKAGES python3-venv"   # `python3 -m venv` needs it on Debian and Ubuntu
fi
if command -v apt-get >/dev/null 2>&1; then
  missing=$(for p in $GL_PACKAGES; do dpkg -s "$p" >/dev/null 2>&1 || echo "$p"; done)
  if [ -n "$missing" ]; then
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    $SUDO apt-get update -qq
    $SUDO apt-get install -y --no-install-recommends $missing
  fi
fi

if [ -n "${VIRTUAL_ENV:-}" ]; then
  PYTHON="$VIRTUAL_ENV/bin/python"
else
  [ -x .venv/bin/python ] || python3 -m venv .venv
  PYTHON=".venv/bin/python"
fi

# torch first, pinned to the CPU build the project is tested with; the `convert` extra accepts any recent torch.
"$PYTHON" -m pip install --quiet "torch==2.13.0"
"$PYTHON" -m pip install --quiet -e ".[convert,sim,depth,bags,test]"
echo "dcling-jax installed into $("$PYTHON" -c 'import sys; print(sys.prefix)'); run it with $PYTHON"
