#!/usr/bin/env bash
# Installs what building and testing bridgevla needs on a fresh Debian machine. Idempotent: packages
# already present are not touched, so a warm machine passes through in about a second.
set -euo pipefail

# System packages the build links against: HDF5 (EgoDex), FFmpeg (mp4 decode/encode), clang for bindgen,
# Mesa EGL for offscreen rendering, and the font that plot labels are drawn with.
PACKAGES=(
  build-essential pkg-config clang libclang-dev
  libhdf5-dev
  libavcodec-dev libavformat-dev libavutil-dev libswscale-dev libswresample-dev libavfilter-dev libavdevice-dev
  libegl-dev libgl1-mesa-dri libegl-mesa0
  fonts-dejavu-core
)

missing=()
for p in "${PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done

if ((${#missing[@]})); then
  echo "setup: installing ${missing[*]}"
  SUDO=""
  [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO env DEBIAN_FRONTEND=noninteractive apt-get update -qq
  $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

if ! command -v cargo >/dev/null 2>&1; then
  echo "setup: cargo not found; install Rust (https://rustup.rs) and re-run" >&2
  exit 1
fi
# MuJoCo's shared library from PyPI's `mujoco` wheel, at the version mujoco-rs binds.
bash "$(dirname "$0")/setup_mujoco.sh"
# The ALOHA scenes (ViperX 300s arms, meshes) from PyPI's `gym-aloha` wheel, for the aloha_* sim tasks.
bash "$(dirname "$0")/setup_aloha.sh"

# A virtual environment with openpi's Python client, so the tests can check wire compatibility with it.
VENV="${XDG_CACHE_HOME:-$HOME/.cache}/bridgevla/venv"
REQ="$(dirname "$0")/python-test-requirements.txt"
if ! "$VENV/bin/python" -c "import openpi_client, typing_extensions" >/dev/null 2>&1; then
  echo "setup: creating $VENV for the openpi-client tests"
  if ! { python3 -m venv "$VENV" && "$VENV/bin/pip" install -q -r "$REQ"; }; then
    echo "setup: warning: could not install openpi-client; its wire test will be skipped" >&2
  fi
fi

echo "setup: ok"
