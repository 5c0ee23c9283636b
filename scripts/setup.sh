#!/usr/bin/env bash
# Set up vlmfit on a fresh machine (Python 3.11 + git): a virtual environment in .venv
# with the package and its test tools, plus Mesa's EGL/OpenGL libraries when missing
# (root only; the JAX renderer works without them).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3
if ! ldconfig -p 2>/dev/null | grep -q 'libEGL_mesa\|libEGL.so.1'; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "setup: installing Mesa EGL/OpenGL (llvmpipe) for headless rendering" >&2
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
        libegl1 libegl-mesa0 libgl1-mesa-dri libgl1 libgbm1 >/dev/null) \
      || echo "setup: could not install Mesa EGL; the GL renderer will be unavailable" >&2
  else
    echo "setup: no EGL library found; install Mesa EGL (libegl1 libgl1-mesa-dri) for the GL renderer" >&2
  fi
fi
# Xvfb lets the interactive viewer's test open a real window without a display.
if ! command -v Xvfb >/dev/null 2>&1 && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
  echo "setup: installing Xvfb (virtual display for the viewer test)" >&2
  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq xvfb >/dev/null) \
    || echo "setup: could not install Xvfb; the viewer test will be skipped" >&2
fi
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e ".[test]"
