#!/usr/bin/env bash
# Developer build: compile sdprt._core into build/dev and copy it beside the sources, so that
# `PYTHONPATH=app python -m pytest` runs against the working tree. CI installs the package instead.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
NB=$("$PY" -m nanobind --cmake_dir)
cmake -S . -B build/dev -DCMAKE_BUILD_TYPE=Release -Dnanobind_DIR="$NB" -DPython_EXECUTABLE="$(command -v "$PY")" ${SDPRT_CMAKE_ARGS:-} >/dev/null
cmake --build build/dev -j"${JOBS:-2}"
# replace atomically: a running process that has the old module mapped must not see it change
for so in build/dev/_core*.so; do
  cp -f "$so" "app/sdprt/.$(basename "$so").tmp" && mv -f "app/sdprt/.$(basename "$so").tmp" "app/sdprt/$(basename "$so")"
done
