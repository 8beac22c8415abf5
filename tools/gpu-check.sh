#!/usr/bin/env bash
# The GPU check, for a machine with an NVIDIA GPU and no network (the device tool's machine):
#   1. build and install sdprt without build isolation (the image's nanobind, scikit-build-core and
#      nvcc), with trimesh from wheels brought along in .whl/ (tools/gpu-wheels.sh makes them),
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
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader || true
# The image's python3 (a venv of its own) has numpy, nanobind, scikit-build-core, pytest and rich;
# sdprt and trimesh go to a prefix of their own beside it.
PREFIX=/tmp/sdprt-prefix
SITE=$(python3 -c "import sysconfig; print(sysconfig.get_path('purelib', vars={'base': '$PREFIX', 'platbase': '$PREFIX'}))")
export PYTHONPATH="$SITE${PYTHONPATH:+:$PYTHONPATH}"
python3 -c "import trimesh" 2>/dev/null || python3 -m pip install -q --no-index --no-deps --prefix "$PREFIX" --find-links .whl/ trimesh
export CMAKE_BUILD_PARALLEL_LEVEL=16
ARCH=$( (nvidia-smi --query-gpu=compute_cap --format=csv,noheader 2>/dev/null || true) | head -1 | tr -d .)
time python3 -m pip install -q --no-build-isolation --no-deps --no-index --prefix "$PREFIX" \
  -C cmake.define.CMAKE_CUDA_ARCHITECTURES="${ARCH:-90}" . 2>&1 | tail -20
cd /tmp
set +e  # report both the tests and the benchmark, whatever the tests say
python3 -c "import sdprt; print(sdprt.__file__, sdprt.backends()['cuda'])"
SDPRT_SHARED=$(cd "$OLDPWD" && cd "$SHARED" && pwd) python3 -m pytest "$OLDPWD/tests/test_cuda.py" -q -m gpu -p no:cacheprovider --rootdir "$OLDPWD" 2>&1 | tee "$OUT/gpu-tests.log" | tail -15
python3 -m sdprt.bench.gpu --shared "$(cd "$OLDPWD" && cd "$SHARED" && pwd)" --json "$OUT/gpu-bench.json" 2>&1 | tee "$OUT/gpu-bench.log" | tail -40
