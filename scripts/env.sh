# Sourced by the scripts: one cargo target folder outside the clone, so that every clone on this machine
# (CI's fresh clones included) reuses the same compiled dependencies.
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-${XDG_CACHE_HOME:-$HOME/.cache}/bridgevla/target}"
export CARGO_TERM_COLOR="${CARGO_TERM_COLOR:-never}"
# The interpreter with openpi-client that the serve tests use (made by setup.sh).
export BRIDGEVLA_PYTHON="${BRIDGEVLA_PYTHON:-${XDG_CACHE_HOME:-$HOME/.cache}/bridgevla/venv/bin/python}"
# MuJoCo (unpacked by setup_mujoco.sh): mujoco-rs links against it, and the binaries find it at run time.
export MUJOCO_DYNAMIC_LINK_DIR="${MUJOCO_DYNAMIC_LINK_DIR:-${XDG_CACHE_HOME:-$HOME/.cache}/bridgevla/mujoco-3.17.0/lib}"
export LD_LIBRARY_PATH="$MUJOCO_DYNAMIC_LINK_DIR${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
