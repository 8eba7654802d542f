#!/usr/bin/env bash
# The GPU check for a machine with a GPU (docs/development.md, "GPU check"): Vulkan
# loaders, the wheel, what wgpu sees, the GPU tests against the CPU core (Rust and Python),
# and the bench next to OIDN's CUDA device. Everything it writes goes to $OUT
# (out/gpu-check by default). Prepared by `tools/device/prepare.sh` on a machine with the
# network, with `.carry/` copied beside the checkout; run there as
#   bash tools/device/gpu_check.sh
set -u
OUT=${OUT:-out/gpu-check}
mkdir -p "$OUT"
log() { echo "== $*" | tee -a "$OUT/log.txt"; }

log "loaders"
for f in .carry/gl/*.deb; do dpkg -x "$f" /; done
ldconfig
ldconfig -p | grep -E "libvulkan|libEGL" | tee -a "$OUT/log.txt"
nvidia-smi > "$OUT/nvidia-smi.txt" 2>&1 || true

log "packages"
tar xJf .carry/site.txz -C /tmp || exit 1
export PYTHONPATH=/tmp/site PYTHONUNBUFFERED=1

probe() { python3 -c "from shiftstack.core.device import adapters; print(adapters())"; }
log "adapters"
probe | tee -a "$OUT/log.txt"
if ! probe | grep -q hardware; then
    export VK_DRIVER_FILES=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
    export __EGL_VENDOR_LIBRARY_FILENAMES=/usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json
    log "adapters with the NVIDIA ICD named"
    probe | tee -a "$OUT/log.txt"
fi

log "Rust tests (the kernels against the CPU core)"
xz -dc .carry/gpu-tests.xz > /tmp/gpu-tests && chmod +x /tmp/gpu-tests
SHIFTSTACK_GPU_TESTS=require timeout 120 /tmp/gpu-tests --test-threads 1 2>&1 \
    | tee "$OUT/rust-tests.txt" | tail -5

log "tests (GPU against the CPU core)"
SHIFTSTACK_GPU_TESTS=require timeout 180 python3 -m pytest -q -p no:cacheprovider \
    tests/test_gpu.py 2>&1 | tee "$OUT/tests.txt" | tail -5

# The targets' rows first (every mode at 1080p and 4K, K = 4 and 16, next to OIDN), then
# the CPU core beside the card at 1080p; each JSON is rewritten after every row, so a run
# cut off keeps what it measured.
log "bench"
timeout 300 python3 -m shiftstack bench --device gpu --json "$OUT/bench-gpu.json" \
    2>&1 | tee "$OUT/bench.txt"
log "bench with the CPU core"
timeout 150 python3 -m shiftstack bench --device gpu --gpu-sizes 1920x1080 --no-oidn \
    --with-cpu --json "$OUT/bench-gpu-cpu.json" 2>&1 | tee "$OUT/bench-cpu.txt"
log "done"
