#!/usr/bin/env bash
# CUDA for `--features cuda` / `--features nccl` on a machine without a CUDA toolkit: NVIDIA's nvcc, headers,
# cuBLAS, cuRAND, NVRTC and NCCL from PyPI (CUDA 13.0, the newest release the pinned cudarc knows), in their own
# venv. Prints the environment to evaluate before the build:
#   eval "$(scripts/setup_cuda_toolchain.sh)" && cargo build --release -p bridgevla --features nccl
# candle links these libraries (cudarc's dynamic linking), so the wheels' `libX.so.N` get the unversioned
# `libX.so` names the linker looks for. The driver's libcuda comes from the GPU machine; without one (a
# build-only machine) `cargo check --features nccl` still compiles everything, kernels included.
set -euo pipefail
venv="${BRIDGEVLA_CUDA_VENV:-$HOME/.cache/bridgevla/cuda-venv}"
cap="${CUDA_COMPUTE_CAP:-90}"   # 90: H100/H200; 89: RTX 4090; 80: A100
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv" >&2
fi
"$venv/bin/pip" install --quiet "nvidia-cuda-nvcc==13.0.*" "nvidia-cuda-runtime==13.0.*" \
  "nvidia-cuda-cccl==13.0.*" "nvidia-nvvm==13.0.*" "nvidia-cuda-crt==13.0.*" "nvidia-cuda-nvrtc==13.0.*" \
  "nvidia-cublas==13.0.*" "nvidia-curand==10.4.*" "nvidia-nccl-cu13==2.*" >&2
site=$("$venv/bin/python" -c 'import nvidia, os; print(nvidia.__path__[0])')
# The cu13 wheels share one toolkit-shaped folder: bin/nvcc, include/, lib/, nvvm/; NCCL has its own.
root="$site/cu13"
[ -x "$root/bin/nvcc" ] || { echo "no nvcc in $root" >&2; exit 1; }
for lib in "$root"/lib/lib*.so.* "$site"/nccl/lib/libnccl.so.*; do
  base=$(basename "$lib")
  ln -sf "$lib" "$root/lib/${base%%.so.*}.so"
done
ln -sf "$site/nccl/include/nccl.h" "$root/include/nccl.h"
driver=$( (/sbin/ldconfig -p 2>/dev/null || true) | awk '/libcuda\.so\.1 /{print $NF; exit}')
if [ -n "$driver" ]; then
  ln -sf "$driver" "$root/lib/libcuda.so"
else
  echo "setup_cuda_toolchain: no NVIDIA driver (libcuda.so.1) here: cargo check works, cargo build needs a GPU machine" >&2
fi
echo "export CUDA_ROOT=$root CUDA_PATH=$root CUDA_TOOLKIT_ROOT_DIR=$root CUDA_COMPUTE_CAP=$cap"
# A binary records NCCL by its soname (libnccl.so.2), which only NCCL's own folder has: it goes on the path too.
echo "export PATH=$root/bin:\$PATH LD_LIBRARY_PATH=$root/lib:$site/nccl/lib\${LD_LIBRARY_PATH:+:\$LD_LIBRARY_PATH}"
