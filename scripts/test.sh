#!/usr/bin/env bash
# The whole test suite, from a fresh clone: set-up, then one cargo invocation for every crate.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
source scripts/env.sh
# Formatting is checked without a build; the tests are one build of the whole workspace.
cargo fmt --all -- --check
cargo test --workspace --locked "$@"
