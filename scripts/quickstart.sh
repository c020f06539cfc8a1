#!/usr/bin/env bash
# The main job, from a fresh clone: set-up, a release build, then `bridgevla quickstart`.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
source scripts/env.sh
cargo build --release --locked -p bridgevla
exec "$CARGO_TARGET_DIR/release/bridgevla" quickstart "$@"
