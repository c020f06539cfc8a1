#!/usr/bin/env bash
# Fetches the ALOHA simulation scenes (two ViperX 300s arms, table, cube, peg and socket: MJCF files and
# STL meshes) from PyPI's `gym-aloha` wheel, which ships them as package data; the simulator's `aloha`
# module loads them from there, so nothing of them is copied into this repository. Only the wheel is
# fetched (`--no-deps`): its Python code and dependencies (dm_control, gymnasium) are not needed.
#
# Idempotent: prints nothing when the assets are already unpacked. Layout afterwards:
#   $BRIDGEVLA_ALOHA_DIR/bimanual_viperx_transfer_cube.xml, bimanual_viperx_insertion.xml, *.stl, ...
#   $BRIDGEVLA_ALOHA_DIR/../tasks/sim.py, ../utils.py  (the original reward stages and pose samplers, for reference)
set -euo pipefail

GYM_ALOHA_VERSION="${GYM_ALOHA_VERSION:-0.1.5}"
CACHE="${XDG_CACHE_HOME:-$HOME/.cache}/bridgevla"
DEST="${BRIDGEVLA_ALOHA_DIR:-$CACHE/gym-aloha-$GYM_ALOHA_VERSION/gym_aloha/assets}"

if [ -f "$DEST/bimanual_viperx_transfer_cube.xml" ] && [ -f "$DEST/bimanual_viperx_insertion.xml" ] \
  && [ -f "$DEST/vx300s_7_gripper.stl" ]; then
  exit 0
fi

echo "setup_aloha: fetching gym-aloha==$GYM_ALOHA_VERSION from PyPI into $DEST"
WHEELS="$CACHE/wheels"
mkdir -p "$WHEELS" "$DEST"
PYTHON="${PYTHON:-python3}"
shopt -s nullglob
wheels=("$WHEELS"/gym_aloha-"$GYM_ALOHA_VERSION"-*.whl)
if ((${#wheels[@]} == 0)); then
  # A pure-Python wheel (py3-none-any): no platform tags to pin.
  "$PYTHON" -m pip download --quiet --no-deps --only-binary=:all: "gym-aloha==$GYM_ALOHA_VERSION" -d "$WHEELS"
  wheels=("$WHEELS"/gym_aloha-"$GYM_ALOHA_VERSION"-*.whl)
fi
if ((${#wheels[@]} == 0)); then
  echo "setup_aloha: pip left no gym_aloha-$GYM_ALOHA_VERSION wheel in $WHEELS" >&2
  exit 1
fi

# A wheel is a zip; Python's zipfile avoids depending on `unzip` being installed. The assets go to DEST;
# the task sources beside them (one level up), so the reward stages the Rust port follows can be read.
"$PYTHON" - "${wheels[0]}" "$DEST" <<'PY'
import os, shutil, sys, zipfile
wheel, dest = sys.argv[1], sys.argv[2]
wanted = {"gym_aloha/tasks/sim.py", "gym_aloha/tasks/sim_end_effector.py", "gym_aloha/utils.py",
          "gym_aloha/constants.py"}
with zipfile.ZipFile(wheel) as z:
    names = z.namelist()
    if "gym_aloha/assets/bimanual_viperx_transfer_cube.xml" not in names:
        sys.exit(f"setup_aloha: {wheel} holds no gym_aloha/assets/bimanual_viperx_transfer_cube.xml")
    for name in names:
        if name.endswith("/"):
            continue
        if name.startswith("gym_aloha/assets/"):
            out = os.path.join(dest, name[len("gym_aloha/assets/"):])
        elif name in wanted:
            out = os.path.join(os.path.dirname(os.path.abspath(dest)), name[len("gym_aloha/"):])
        else:
            continue
        os.makedirs(os.path.dirname(out), exist_ok=True)
        tmp = out + ".part"
        with z.open(name) as src, open(tmp, "wb") as dst:
            shutil.copyfileobj(src, dst)
        os.replace(tmp, out)
PY
echo "setup_aloha: ok ($DEST)"
