#!/usr/bin/env bash
# The GPU check, for a machine with an NVIDIA GPU and no network (the device tool's machine):
#   1. build and install sdprt without build isolation, from wheels brought along in .whl/
#      (make them here first with tools/gpu-wheels.sh),
#   2. run the GPU tests (bits identical to cpu on the shared meshes),
#   3. run the GPU benchmark (grid build and trace separately, ms and Mrays/s).
# Needs the shared data: pass its folder as $1 (default: ./shared, ../shared). Under 6 minutes on an H100.
set -euo pipefail
cd "$(dirname "$0")/.."
SHARED=${1:-}
for c in "$SHARED" ./shared ../shared; do
  if [ -n "$c" ] && [ -d "$c/reference" ]; then SHARED=$c; break; fi
done
OUT=${OUT:-$(mktemp -d)}
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader || true
PY=$(command -v python3)
# the image's own packages (numpy, nanobind, scikit-build-core, pytest, rich) stay visible
"$PY" -m venv --system-site-packages /tmp/sdprt-venv
. /tmp/sdprt-venv/bin/activate
python -c "import trimesh" 2>/dev/null || pip install -q --no-index --find-links .whl/ trimesh
export CMAKE_BUILD_PARALLEL_LEVEL=16
ARCH=$(nvidia-smi --query-gpu=compute_cap --format=csv,noheader | head -1 | tr -d .)
time pip install -q --no-build-isolation --no-deps --no-index -C cmake.define.CMAKE_CUDA_ARCHITECTURES="${ARCH:-90}" . 2>&1 | tail -20
cd /tmp
python -c "import sdprt; print(sdprt.backends()['cuda'])"
SDPRT_SHARED=$(cd "$OLDPWD" && cd "$SHARED" && pwd) python -m pytest "$OLDPWD/tests/test_cuda.py" -q -m gpu -p no:cacheprovider --rootdir "$OLDPWD" 2>&1 | tee "$OUT/gpu-tests.log" | tail -15
python -m sdprt.bench.gpu --shared "$(cd "$OLDPWD" && cd "$SHARED" && pwd)" --json "$OUT/gpu-bench.json" 2>&1 | tee "$OUT/gpu-bench.log" | tail -12
