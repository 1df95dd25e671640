#!/usr/bin/env bash
# Run tests/strict under Oclgrind with its API, data-race and uninitialised-memory checks.
#
#   tests/strict/run_oclgrind.sh [pytest arguments]
#
# Needs Oclgrind (Debian/Ubuntu: apt-get install oclgrind). Its ICD file goes in a private
# folder named by OCL_ICD_VENDORS, never in /etc/OpenCL/vendors: Oclgrind reports itself as a
# GPU. Anything Oclgrind logs during a test fails that test (tests/strict/conftest.py).
# PYTHON picks the interpreter (default: python3 on PATH, i.e. an activated venv).
# OCLGRIND_MAX_WGSIZE / OCLGRIND_LOCAL_MEM_SIZE, when set, shrink the simulated device.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
lib="${OCLGRIND_ICD_LIB:-/usr/lib/oclgrind/liboclgrind-rt-icd.so}"
if [ ! -e "$lib" ]; then
    echo "run_oclgrind.sh: Oclgrind's ICD library $lib is missing; apt-get install oclgrind" >&2
    exit 2
fi
icd="$(mktemp -d)"
trap 'rm -rf "$icd"' EXIT
echo "$lib" > "$icd/oclgrind.icd"
: > "$icd/oclgrind.log"
export OCL_ICD_VENDORS="$icd" OCLGRIND_LOG="$icd/oclgrind.log"
export OCLGRIND_CHECK_API=1 OCLGRIND_DATA_RACES=1 OCLGRIND_UNINITIALIZED=1
export OCLGRIND_BUILD_OPTIONS="${OCLGRIND_BUILD_OPTIONS:--cl-opt-disable}"
export PYOPENCL_NO_CACHE=1 VOXAO_STRICT_DEVICE="${VOXAO_STRICT_DEVICE:-oclgrind}"
cd "$root"
status=0
"${PYTHON:-python3}" -m pytest tests/strict -q -p no:cacheprovider "$@" || status=$?
if [ -s "$icd/oclgrind.log" ]; then
    echo "--- Oclgrind log ($(wc -l < "$icd/oclgrind.log") lines, first 40) ---"
    head -40 "$icd/oclgrind.log"
else
    echo "--- Oclgrind log: empty (no errors reported) ---"
fi
exit "$status"
