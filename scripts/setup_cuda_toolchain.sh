#!/usr/bin/env bash
# A CUDA compiler for `--features cuda` on a machine without a CUDA toolkit: NVIDIA's nvcc, runtime headers
# and CCCL from PyPI (CUDA 13.0, the newest release the pinned cudarc knows), in their own venv. Prints the
# environment to evaluate before the build:
#   eval "$(scripts/setup_cuda_toolchain.sh)" && cargo build --release -p bridgevla --features cuda
# The driver, cuBLAS and cuRAND are loaded at run time (cudarc's dynamic loading) from the GPU machine.
set -euo pipefail
venv="${BRIDGEVLA_CUDA_VENV:-$HOME/.cache/bridgevla/cuda-venv}"
cap="${CUDA_COMPUTE_CAP:-90}"   # 90: H100/H200; 89: RTX 4090; 80: A100
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv" >&2
fi
"$venv/bin/pip" install --quiet "nvidia-cuda-nvcc==13.0.*" "nvidia-cuda-runtime==13.0.*" \
  "nvidia-cuda-cccl==13.0.*" "nvidia-nvvm==13.0.*" "nvidia-cuda-crt==13.0.*" >&2
# The cu13 wheels share one toolkit-shaped folder: bin/nvcc, include/, lib/, nvvm/.
root=$("$venv/bin/python" -c 'import nvidia, os; print(os.path.join(nvidia.__path__[0], "cu13"))')
[ -x "$root/bin/nvcc" ] || { echo "no nvcc in $root" >&2; exit 1; }
echo "export CUDA_ROOT=$root CUDA_PATH=$root CUDA_TOOLKIT_ROOT_DIR=$root CUDA_COMPUTE_CAP=$cap"
echo "export PATH=$root/bin:\$PATH"
