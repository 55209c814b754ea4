#!/usr/bin/env bash
# Idempotent set-up of a fresh machine: system libraries for headless rendering, a virtual
# environment in .venv with the pinned CPU torch, and tennislab installed in editable mode.
set -euo pipefail
cd "$(dirname "$0")/.."

# Headless rendering: EGL first, OSMesa as the fallback (see tennislab/viz/gl.py); chromium for
# the browser viewer's screenshot test (tennislab/viz/viewer_browser.py).
missing=()
for pkg in libegl1 libosmesa6 libgl1 libglx-mesa0 chromium; do
  dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
done
if [ ${#missing[@]} -gt 0 ]; then
  if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
    echo "setup: installing ${missing[*]}"
    apt-get update -qq >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
  else
    echo "setup: warning: missing ${missing[*]} (install them for headless rendering)" >&2
  fi
fi

PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3
[ -x .venv/bin/python ] || "$PY" -m venv .venv

# Reinstall only when the dependency list changed.
stamp=.venv/.tennislab-setup
want=$(cat pyproject.toml scripts/setup.sh | sha256sum | cut -d' ' -f1)
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q "torch==2.13.0"
  .venv/bin/python -m pip install -q -e ".[dev,mocap]"
  echo "$want" > "$stamp"
fi
