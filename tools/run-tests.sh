#!/usr/bin/env bash
# Run the test suite against the installed sdprt (not the source tree): from a temporary folder,
# so that `import sdprt` resolves to site-packages. Exits non-zero when no test ran.
set -uo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
work=$(mktemp -d)
cd "$work"
export SDPRT_SHARED=${SDPRT_SHARED:-$root/../shared}
python -c "import sdprt, sys; p = sdprt.__file__; sys.exit('sdprt imported from the source tree: ' + p if '/app/sdprt' in p else 0)" || exit 1
python -m pytest "$root/tests" -q -p no:cacheprovider -o addopts="" --rootdir "$root" "$@"
rc=$?
if [ "$rc" -eq 5 ]; then echo "no tests were collected: failing"; exit 1; fi
exit $rc
