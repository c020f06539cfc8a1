#!/usr/bin/env bash
# The whole test suite, from a fresh clone: set-up, then one cargo invocation for every crate.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
source scripts/env.sh
# Formatting is checked without a build; the tests are one build of the whole workspace.
cargo fmt --all -- --check
# Tests that cannot run a CPU kernel path here (no AVX-512, say) append one `SKIP` line each to this
# log (bridgevla_model::testing); it is this run's own file, so runs sharing the target folder do not
# mix, and its summary is printed after the tests, passed or failed.
mkdir -p "$CARGO_TARGET_DIR"
export BRIDGEVLA_SKIP_LOG
BRIDGEVLA_SKIP_LOG=$(mktemp "$CARGO_TARGET_DIR/bridgevla-skips.XXXXXX")
status=0
cargo test --workspace --locked "$@" || status=$?
echo
if [ -s "$BRIDGEVLA_SKIP_LOG" ]; then
  echo "CPU kernel paths the tests skipped on this machine ($(grep -c . "$BRIDGEVLA_SKIP_LOG") in all), by reason:"
  sed -E 's/ \([^()]*\)$//' "$BRIDGEVLA_SKIP_LOG" | sort | uniq -c | sed 's/^/  /'
  echo "and by test:"
  sort "$BRIDGEVLA_SKIP_LOG" | sed 's/^/  /'
else
  echo "CPU kernel paths the tests skipped on this machine: none."
fi
rm -f "$BRIDGEVLA_SKIP_LOG"
exit "$status"
