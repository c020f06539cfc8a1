#!/usr/bin/env bash
# The whole test suite, from a fresh clone: set-up, then one cargo invocation for every crate.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
source scripts/env.sh
# Formatting is checked without a build; the tests are one build of the whole workspace.
cargo fmt --all -- --check
# Tests that cannot run an optional check here (a CPU kernel path, openpi's Python client, a GPU)
# append one `SKIP <category>: <reason> (<binary>: <test>)` line each to this log
# (bridgevla_model::testing); it is this run's own file, so runs sharing the target folder do not mix,
# and its summary is printed after the tests, passed or failed.
mkdir -p "$CARGO_TARGET_DIR"
export BRIDGEVLA_SKIP_LOG
BRIDGEVLA_SKIP_LOG=$(mktemp "$CARGO_TARGET_DIR/bridgevla-skips.XXXXXX")

# What must not be skipped (BRIDGEVLA_REQUIRE, a comma list of categories): what setup.sh installs and
# the kernel paths this CPU has, so that neither can go missing silently. A value set by the caller,
# even an empty one, wins.
if [ -z "${BRIDGEVLA_REQUIRE+set}" ]; then
  require=()
  # setup.sh installs openpi-client; in CI a failed install must fail the run, and elsewhere a
  # working install that the tests do not find is a bug.
  if [ "${CI:-}" = true ] || "$BRIDGEVLA_PYTHON" -c "import openpi_client" >/dev/null 2>&1; then
    require+=(python)
  fi
  # setup.sh fetches the gym-aloha scenes; the ALOHA tests skip only where they are absent outside CI.
  aloha_dir="${BRIDGEVLA_ALOHA_DIR:-${XDG_CACHE_HOME:-$HOME/.cache}/bridgevla/gym-aloha-0.1.5/gym_aloha/assets}"
  if [ "${CI:-}" = true ] || [ -f "$aloha_dir/bimanual_viperx_transfer_cube.xml" ]; then
    require+=(aloha)
  fi
  if [ -r /proc/cpuinfo ]; then
    flags=" $(grep -m1 '^flags' /proc/cpuinfo | cut -d: -f2) "
    # The same features CpuKernels::missing_feature asks for.
    [[ $flags == *" avx2 "* && $flags == *" fma "* ]] && require+=(avx2)
    [[ $flags == *" avx512f "* ]] && require+=(avx512)
  fi
  BRIDGEVLA_REQUIRE=$(IFS=,; echo "${require[*]}")
fi
export BRIDGEVLA_REQUIRE
echo "test: checks that must not be skipped (BRIDGEVLA_REQUIRE): ${BRIDGEVLA_REQUIRE:-none}"

status=0
# --no-fail-fast: every test binary runs, so the summary below covers the whole suite even when one fails.
cargo test --workspace --locked --no-fail-fast "$@" || status=$?
echo
log=$BRIDGEVLA_SKIP_LOG
skips=$(grep -c '^SKIP' "$log" || true)
if [ "$skips" -gt 0 ]; then
  echo "Optional checks the tests skipped on this machine ($skips in all), by reason:"
  # `SKIP cat: reason (binary: test)` -> `cat: reason`, counted.
  grep '^SKIP' "$log" | sed -E 's/^SKIP //; s/ \([^()]*\)$//' | sort | uniq -c | sed 's/^/  /'
  echo "and by test:"
  grep '^SKIP' "$log" | sed -E 's/^SKIP //' | sort | sed 's/^/  /'
else
  echo "Optional checks the tests skipped on this machine: none."
fi
if grep -q '^FAIL' "$log"; then
  echo "Required checks that could not run (BRIDGEVLA_REQUIRE=$BRIDGEVLA_REQUIRE), each a failed test:"
  grep '^FAIL' "$log" | sed -E 's/^FAIL //' | sort | sed 's/^/  /'
fi
rm -f "$log"
exit "$status"
