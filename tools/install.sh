#!/usr/bin/env bash
# Installs everything dcling-jax, its simulator and its tests need on a fresh Debian/Ubuntu machine:
# the headless GL libraries MuJoCo renders with (EGL, Mesa's software rasteriser), PyTorch (CPU build; used by
# the converter and the tests only) and the package with all its extras. Safe to run again.
set -euo pipefail
cd "$(dirname "$0")/.."

GL_PACKAGES="libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1 libopengl0"
if command -v apt-get >/dev/null 2>&1; then
  missing=$(for p in $GL_PACKAGES; do dpkg -s "$p" >/dev/null 2>&1 || echo "$p"; done)
  if [ -n "$missing" ]; then
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    $SUDO apt-get update -qq
    $SUDO apt-get install -y --no-install-recommends $missing
  fi
fi

# torch first, pinned to the CPU build the project is tested with; the `convert` extra accepts any recent torch.
python -m pip install --quiet "torch==2.13.0"
python -m pip install --quiet -e ".[convert,sim,depth,bags,test]"
