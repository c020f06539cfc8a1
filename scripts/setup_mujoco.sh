#!/usr/bin/env bash
# Fetches the MuJoCo shared library that `mujoco-rs` links against, from PyPI's `mujoco` wheel (the only
# place besides GitHub releases that ships a prebuilt libmujoco.so, and the one reachable offline-ish
# machines can use through pip). The version is pinned to the one the `mujoco-rs` crate binds
# (7.0.0+mj-3.17.0 -> MuJoCo 3.17.0); a mismatch makes MuJoCo refuse to load models.
#
# Idempotent: prints nothing when the library is already unpacked. Layout afterwards:
#   $BRIDGEVLA_MUJOCO_DIR/lib/libmujoco.so.<version>   (+ libmujoco.so symlink, which the crate's build.rs wants)
#   $BRIDGEVLA_MUJOCO_DIR/include/mujoco/*.h
# Consumers export MUJOCO_DYNAMIC_LINK_DIR=$BRIDGEVLA_MUJOCO_DIR/lib and add it to LD_LIBRARY_PATH.
set -euo pipefail

MUJOCO_VERSION="${MUJOCO_VERSION:-3.17.0}"
CACHE="${XDG_CACHE_HOME:-$HOME/.cache}/bridgevla"
DEST="${BRIDGEVLA_MUJOCO_DIR:-$CACHE/mujoco-$MUJOCO_VERSION}"

if [ -f "$DEST/lib/libmujoco.so.$MUJOCO_VERSION" ] && [ -L "$DEST/lib/libmujoco.so" ]; then
  exit 0
fi

echo "setup_mujoco: fetching mujoco==$MUJOCO_VERSION from PyPI into $DEST"
WHEELS="$CACHE/wheels"
mkdir -p "$WHEELS" "$DEST/lib" "$DEST/include"
PYTHON="${PYTHON:-python3}"
shopt -s nullglob
wheels=("$WHEELS"/mujoco-"$MUJOCO_VERSION"-*.whl)
if ((${#wheels[@]} == 0)); then
  # Any CPython wheel of the release ships the same libmujoco.so; pinning the tags makes the download
  # independent of the local Python's version.
  "$PYTHON" -m pip download --quiet --no-deps --only-binary=:all: --python-version 3.11 \
    --platform "manylinux_2_28_$(uname -m)" "mujoco==$MUJOCO_VERSION" -d "$WHEELS"
  wheels=("$WHEELS"/mujoco-"$MUJOCO_VERSION"-*.whl)
fi
if ((${#wheels[@]} == 0)); then
  echo "setup_mujoco: pip left no mujoco-$MUJOCO_VERSION wheel in $WHEELS" >&2
  exit 1
fi

# A wheel is a zip; Python's zipfile avoids depending on `unzip` being installed.
"$PYTHON" - "${wheels[0]}" "$DEST" "$MUJOCO_VERSION" <<'EOF'
import os, shutil, sys, zipfile
wheel, dest, version = sys.argv[1], sys.argv[2], sys.argv[3]
lib_name = f"libmujoco.so.{version}"
with zipfile.ZipFile(wheel) as z:
    names = z.namelist()
    if f"mujoco/{lib_name}" not in names:
        sys.exit(f"setup_mujoco: {wheel} holds no mujoco/{lib_name}")
    for name in names:
        if name.endswith("/"):
            continue
        if name == f"mujoco/{lib_name}":
            out = os.path.join(dest, "lib", lib_name)
        elif name.startswith("mujoco/include/"):
            out = os.path.join(dest, "include", name[len("mujoco/include/"):])
        else:
            continue
        os.makedirs(os.path.dirname(out), exist_ok=True)
        tmp = out + ".part"
        with z.open(name) as src, open(tmp, "wb") as dst:
            shutil.copyfileobj(src, dst)
        os.replace(tmp, out)
EOF
chmod 0755 "$DEST/lib/libmujoco.so.$MUJOCO_VERSION"
ln -sfn "libmujoco.so.$MUJOCO_VERSION" "$DEST/lib/libmujoco.so"
echo "setup_mujoco: ok ($DEST/lib)"
