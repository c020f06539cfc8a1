#!/usr/bin/env bash
# Alternating rounds of the 3B prefix benchmark: one or more `bridgevla` binaries (say, two commits)
# and transformers, one after the other (two 15 GB models do not fit together), the order rotating
# each round. The shared machines' speed drifts by up to 50 % within minutes, so only per-round
# ratios over several rounds say anything; the summary prints the median of each per-round ratio.
#
#   tools/qwen/alternate_prefix.sh ROUNDS BINARY [BINARY ...]
#   PYTHON=~/.cache/bridgevla/bench-venv/bin/python tools/qwen/alternate_prefix.sh 6 /tmp/old /tmp/new
#
# Each line: `round R NAME SECONDS`, NAME being the binary's path or `torch`.
set -euo pipefail
cd "$(dirname "$0")/../.."
rounds=${1:?usage: alternate_prefix.sh ROUNDS BINARY [BINARY ...]}
shift
[ $# -ge 1 ] || { echo "alternate_prefix.sh: name at least one bridgevla binary" >&2; exit 2; }
python=${PYTHON:-python3}
runners=("$@" torch)
log=$(mktemp)
for ((r = 0; r < rounds; r++)); do
  for ((i = 0; i < ${#runners[@]}; i++)); do
    who=${runners[$(((i + r) % ${#runners[@]}))]}
    if [ "$who" = torch ]; then
      json=$("$python" tools/qwen/bench_transformers.py prefix bridge-4b 3 224 20 3 | tail -1)
    else
      json=$("$who" bench prefix --preset bridge-4b --iters 3 --json | tail -1)
    fi
    secs=$("$python" -c 'import json, sys; print(json.loads(sys.argv[1])["prefix_ms"] / 1e3)' "$json")
    echo "round $((r + 1)) $who $secs" | tee -a "$log"
  done
done
"$python" - "$log" <<'PY'
import statistics, sys
rounds = {}
for line in open(sys.argv[1]):
    _, r, who, secs = line.split()
    rounds.setdefault(r, {})[who] = float(secs)
names = list(next(iter(rounds.values())))  # round 1 runs them in the order given, torch last
for i, a in enumerate(names):
    for b in names[i + 1:]:
        ratio = statistics.median(d[a] / d[b] for d in rounds.values())
        print(f"median over {len(rounds)} rounds of {a} / {b}: {ratio:.3f}")
PY
rm -f "$log"
