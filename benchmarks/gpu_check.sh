#!/usr/bin/env bash
# A prepared, short (< 5 min) check on a machine with a vendor GPU; also runs as is on PoCL.
#
#   benchmarks/gpu_check.sh            # results under $OUT (default benchmarks/results/gpu_check)
#
# 1. Makes the NVIDIA OpenCL driver visible to pyopencl's ICD loader: a private folder holding
#    nvidia.icd (one line: libnvidia-opencl.so.1) named by OCL_ICD_VENDORS; nothing is written
#    to /etc/OpenCL/vendors. Skipped when the driver library is absent.
# 2. Lists the devices (voxao devices).
# 3. Picks the GPU (choose_device("gpu"): real GPUs only, simulators skipped); with none, says
#    so and falls back to the CPU device, so the script is known to work before a GPU is lent.
# 4. Runs the core tests (AO, portability, trace, baselines) and tests/strict on that device.
# 5. Times the default render (512x512 and 1920x1080) of the demo scene and the bunny on that
#    device and on the CPU device, side by side (benchmarks/gpu_timing.py).
# Environment: PYTHON (default python3), OUT, CORE_TIMEOUT (150 s), TIMING_TIMEOUT (120 s), BUNNY (default ../shared/meshes/stanford-bunny.obj),
# WHEELS (a folder of wheels installed with --no-index when pyopencl cannot be imported).
set -uo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
py="${PYTHON:-python3}"
out="${OUT:-$root/benchmarks/results/gpu_check}"
mkdir -p "$out"
log="$out/gpu_check.log"
: > "$log"
say() { echo "gpu_check: $*" | tee -a "$log" >&2; }
t_start=$(date +%s)

if ! "$py" -c 'import pyopencl, voxao_cl' 2>/dev/null; then
    wheels="${WHEELS:-$root/benchmarks/wheels}"
    if [ -d "$wheels" ]; then
        say "installing from $wheels (no registry)"
        "$py" -m pip install -q --no-index --find-links "$wheels" -e "$root[pocl,test]" >>"$log" 2>&1
    fi
    "$py" -c 'import pyopencl, voxao_cl' || { say "pyopencl/voxao_cl cannot be imported"; exit 2; }
fi

icd="$(mktemp -d)"
trap 'rm -rf "$icd"' EXIT
nvlib=""
for d in /usr/lib/x86_64-linux-gnu /usr/lib64 /usr/lib /usr/local/nvidia/lib64 /usr/local/nvidia/lib; do
    [ -e "$d/libnvidia-opencl.so.1" ] && nvlib="$d/libnvidia-opencl.so.1" && break
done
[ -z "$nvlib" ] && ldconfig -p 2>/dev/null | grep -q 'libnvidia-opencl.so.1' && nvlib=libnvidia-opencl.so.1
if [ -n "$nvlib" ]; then
    echo "libnvidia-opencl.so.1" > "$icd/nvidia.icd"
    cp /etc/OpenCL/vendors/*.icd "$icd/" 2>/dev/null || true  # keep the system's own drivers
    export OCL_ICD_VENDORS="$icd"
    say "NVIDIA OpenCL driver found ($nvlib): OCL_ICD_VENDORS=$icd"
else
    say "no libnvidia-opencl.so.1 on this machine; using the ICDs already visible"
fi

"$py" -m voxao_cl.cli devices 2>&1 | tee "$out/devices.txt" | tee -a "$log"

device=$("$py" - <<'PY'
from voxao_cl import VoxaoError
from voxao_cl.runtime import choose_device
try:
    choose_device('gpu')
    print('gpu')
except VoxaoError:
    print('cpu')
PY
)
if [ "$device" = gpu ]; then
    say "testing and timing on the GPU"
    sizes="512x512,1920x1080"
else
    say "NO GPU FOUND: falling back to the CPU device (results are PoCL's, not a GPU's)"
    sizes="512x512"
fi
echo "$device" > "$out/device_kind.txt"

say "core tests on $device"
VOXAO_TEST_DEVICE=$device timeout "${CORE_TIMEOUT:-150}" "$py" -m pytest -q -p no:cacheprovider \
    "$root/tests/test_ao.py" "$root/tests/test_portability.py" "$root/tests/test_trace.py" \
    "$root/tests/test_baselines.py" > "$out/tests_core.txt" 2>&1
core=$?
tail -3 "$out/tests_core.txt" | tee -a "$log"
say "tests/strict on $device"
VOXAO_STRICT_DEVICE=$device timeout 60 "$py" -m pytest -q -p no:cacheprovider \
    "$root/tests/strict" > "$out/tests_strict.txt" 2>&1
strict=$?
tail -3 "$out/tests_strict.txt" | tee -a "$log"

bunny="${BUNNY:-$root/../shared/meshes/stanford-bunny.obj}"
[ -e "$bunny" ] || bunny="$root/shared/meshes/stanford-bunny.obj"
[ -e "$bunny" ] || say "bunny not found (set BUNNY=path): timing the demo scene only"
say "timing the default render ($sizes) on $device and the CPU"
timeout "${TIMING_TIMEOUT:-120}" "$py" "$root/benchmarks/gpu_timing.py" --device "$device" \
    --sizes "$sizes" --repeats 3 \
    --mesh "$bunny" --out "$out" 2>&1 | tee -a "$log"
timing=${PIPESTATUS[0]}

say "done in $(( $(date +%s) - t_start )) s: core tests rc=$core, strict rc=$strict, timing rc=$timing; results in $out"
[ $core -eq 0 ] && [ $strict -eq 0 ] && [ $timing -eq 0 ]
