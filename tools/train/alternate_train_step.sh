#!/usr/bin/env bash
# Alternating rounds of the policy training step (SPEC §10: the `sim-s` step at most 0.7× PyTorch's): one
# or more `bridgevla` binaries (say, two commits) and tools/train/bench_policy_step.py, one after the other,
# the order rotating each round. The shared machines' speed drifts within minutes, so only per-round ratios
# over several rounds say anything; the summary prints the median of each per-round ratio.
#
#   tools/train/alternate_train_step.sh ROUNDS BINARY [BINARY ...]
#   THREADS=1 PYTHON=~/.cache/bridgevla/bench-venv/bin/python tools/train/alternate_train_step.sh 5 /tmp/old /tmp/new
#
# THREADS (default: every core) sets both sides' threads (RAYON_NUM_THREADS, OMP_NUM_THREADS); PRESET,
# BATCH, KV_REPEAT and ITERS the step (default sim-s, 8, 4, 5). Each line: `round R NAME MILLISECONDS`,
# NAME being the binary's path or `torch`.
set -euo pipefail
cd "$(dirname "$0")/../.."
rounds=${1:?usage: alternate_train_step.sh ROUNDS BINARY [BINARY ...]}
shift
[ $# -ge 1 ] || { echo "alternate_train_step.sh: name at least one bridgevla binary" >&2; exit 2; }
python=${PYTHON:-python3}
threads=${THREADS:-$(nproc)}
preset=${PRESET:-sim-s} batch=${BATCH:-8} kv=${KV_REPEAT:-4} iters=${ITERS:-5}
export RAYON_NUM_THREADS=$threads OMP_NUM_THREADS=$threads
runners=("$@" torch)
log=$(mktemp)
trap 'rm -f "$log"' EXIT
for ((r = 0; r < rounds; r++)); do
  for ((i = 0; i < ${#runners[@]}; i++)); do
    who=${runners[$(((i + r) % ${#runners[@]}))]}
    if [ "$who" = torch ]; then
      json=$("$python" tools/train/bench_policy_step.py --preset "$preset" --batch "$batch" \
        --kv-repeat "$kv" --iters "$iters" | tail -1)
    else
      json=$("$who" bench train-step --preset "$preset" --batch "$batch" --kv-repeat "$kv" \
        --iters "$iters" --json | tail -1)
    fi
    ms=$("$python" -c 'import json, sys; print(json.loads(sys.argv[1])["step_ms"])' "$json")
    echo "round $((r + 1)) $who $ms" | tee -a "$log"
  done
done
"$python" - "$log" "$threads" <<'PY'
import statistics, sys
rounds = {}
for line in open(sys.argv[1]):
    _, r, who, ms = line.split()
    rounds.setdefault(r, {})[who] = float(ms)
names = list(next(iter(rounds.values())))  # round 1 runs them in the order given, torch last
for i, a in enumerate(names):
    for b in names[i + 1:]:
        ratio = statistics.median(d[a] / d[b] for d in rounds.values())
        print(f"median over {len(rounds)} rounds of {a} / {b} ({sys.argv[2]} threads): {ratio:.3f}")
PY
