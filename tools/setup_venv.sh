#!/usr/bin/env bash
# Creates .venv (Python 3.11) with the pinned dependencies and the four HAIL packages (editable).
# Idempotent: re-runs only when requirements, constraints or package metadata changed.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=.venv
PY=${HAIL_PYTHON:-python3.11}
command -v "$PY" >/dev/null || PY=python3
stamp_src=$(cat requirements.txt requirements-test.txt constraints.txt tools/ament_python.py src/*/setup.py src/*/package.xml src/*/ros2_run/* | sha256sum | cut -c1-16)
if [ -f "$VENV/.hail-setup" ] && [ "$(cat "$VENV/.hail-setup")" = "$stamp_src" ]; then
  exit 0
fi
echo "[setup] creating $VENV with $($PY --version) (pinned dependencies, about a minute on a fresh machine)"
[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
"$VENV/bin/python" -m pip install --quiet --disable-pip-version-check \
  -r requirements.txt -r requirements-test.txt -c constraints.txt 2>&1 | grep -v "is ignored: it is neither" || true
"$VENV/bin/python" -c "import rclpy, numba, rosbags, pyvisa" # fail here, not later, on a broken install
# --no-build-isolation: build with the pinned setuptools of the venv, offline-safe.
for pkg in hail_msgs_py hail_sim hail_hw_bridge hail_supervisor; do
  "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e "src/$pkg"
done
echo "$stamp_src" > "$VENV/.hail-setup"
echo "[setup] done"
