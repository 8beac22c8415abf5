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
nvidia-smi | grep -o "CUDA Version: [0-9.]*" || true  # the newest runtime the driver takes
nvcc --version | tail -n 2 || true                       # the toolkit that builds the kernels
# The image's python3 (a venv of its own) has numpy, nanobind, scikit-build-core, pytest and rich;
# sdprt and trimesh go to a prefix of their own beside it (both its pure and its platform folders:
# the compiled module lands in the latter).
PREFIX=/tmp/sdprt-prefix
SITE=$(python3 -c "import sysconfig; print(sysconfig.get_path('purelib', vars={'base': '$PREFIX', 'platbase': '$PREFIX'}))")
PLAT=$(python3 -c "import sysconfig; print(sysconfig.get_path('platlib', vars={'base': '$PREFIX', 'platbase': '$PREFIX'}))")
export PYTHONPATH="$SITE:$PLAT${PYTHONPATH:+:$PYTHONPATH}"
if ! python3 -c "import trimesh" 2>/dev/null; then
  # nothing can be fetched there: the wheels come along (tools/gpu-wheels.sh here, carry .whl)
  ls .whl/trimesh-*.whl >/dev/null 2>&1 || { echo "no trimesh and no .whl/: run tools/gpu-wheels.sh and carry .whl"; exit 1; }
  python3 -m pip install -q --no-index --no-deps --prefix "$PREFIX" --find-links .whl/ trimesh
fi
export CMAKE_BUILD_PARALLEL_LEVEL=16
ARCH=$( (nvidia-smi --query-gpu=compute_cap --format=csv,noheader 2>/dev/null || true) | head -1 | tr -d .)
# the whole log is kept; a build that did not find nvcc (the stubs instead) is caught just below
if ! python3 -m pip install -v --no-build-isolation --no-deps --no-index --prefix "$PREFIX" \
    -C cmake.define.CMAKE_CUDA_ARCHITECTURES="${ARCH:-90}" . >"$OUT/build.log" 2>&1; then
  tail -n 40 "$OUT/build.log"
  echo "the build failed (whole log: build.log)"
  exit 1
fi
grep -E "sdprt: CUDA backend" "$OUT/build.log" || true
cd /tmp
# the backend must run on this device, and not be the emulated one: else every GPU test would skip
python3 -c "import sdprt, sys; c = sdprt.backends()['cuda']; print(sdprt.__file__, c); sys.exit(0 if c['available'] and not c.get('emulated') else 'the cuda backend cannot run here: ' + c['reason'])" || exit 1
export SDPRT_EXPECT_CUDA=1
set +e  # report both the tests and the benchmark, whatever the tests say
# all of test_cuda.py: the GPU tests and the few that check the build itself (a device fault is
# sticky: every later GPU test in the process then fails alike, so read the first failure)
SDPRT_SHARED=$(cd "$OLDPWD" && cd "$SHARED" && pwd) python3 -m pytest "$OLDPWD/tests/test_cuda.py" -q -p no:cacheprovider --rootdir "$OLDPWD" 2>&1 | tee "$OUT/gpu-tests.log" | tail -15
# the benchmark writes its JSON after every row: a run cut short keeps what it measured
python3 -m sdprt.bench.gpu --shared "$(cd "$OLDPWD" && cd "$SHARED" && pwd)" --json "$OUT/gpu-bench.json" 2>&1 | tee "$OUT/gpu-bench.log" | tail -40
