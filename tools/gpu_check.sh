#!/usr/bin/env bash
# Builds and tests hvla-policy with candle's CUDA backend (`--features cuda`) on a machine with an
# NVIDIA GPU, nvcc (CUDA toolkit 12 or newer) and the Rust toolchain; CI machines have neither, so
# .ci/run skips this. Runs the parity tests (the candle engine on CPU and the packed kernels), then
# the DiT-B bench on the GPU's candle engine (HVLA_BENCH_ENGINE=cuda). The parity tests then
# include the engine `candle-cuda`: the same fixtures and tolerances on GPU 0.
#   tools/gpu_check.sh
# Expect the first build to take long: candle-kernels compiles its .cu files with nvcc.
set -euo pipefail
cd "$(dirname "$0")/.."
command -v nvcc >/dev/null || { echo "gpu_check: nvcc not found (install the CUDA toolkit)" >&2; exit 2; }
nvidia-smi -L || { echo "gpu_check: no GPU visible" >&2; exit 2; }
cargo test -p hvla-policy --features cuda --locked --lib hvla
cargo test -p hvla-policy --features cuda --locked --test hvla_parity -- --nocapture --test-threads 1
HVLA_BENCH_ENGINE=cuda HVLA_BENCH_RUNS=${RUNS:-5} cargo bench -p hvla-policy --features cuda --locked --bench heads
echo "gpu_check: PASS"
