#!/usr/bin/env bash
# DAgger rounds (README "On-policy corrections"): round r takes over the closed-loop runs of round r−1's
# checkpoint (`bridgevla sim dagger`), then trains a fresh policy from the recipe on the demonstrations
# (weight 1) and every round's takeovers so far (weight 1/r each), and evaluates it on the training layouts.
#
#   scripts/dagger_rounds.sh RECIPE TASKS LAYOUTS SEED DEMOS ROUNDS [EVAL_SEEDS]
#
# RECIPE trains round 0 as it stands (its `out` folder is round 0's checkpoint); the rounds' recipes,
# checkpoints and takeovers go to runs/dagger/<recipe name>/ and data/dagger/<recipe name>/. Options (env):
#   EVERY=F        the expert takes over every F frames (default 4)
#   ON_FROM=FILE   round r trains on from round r−1's checkpoint with recipe FILE (its steps and schedule) and
#                  round 0's statistics, instead of a fresh policy from RECIPE
#   HELD_OUT="S…"  also evaluates each round on 20 held-out layouts a task per layout seed S
# The memorise rung of the README:
#   scripts/dagger_rounds.sh recipes/sim/memorise_tiny.toml close_microwave 1 30000 data/sim/mem_cm 8 "0 1 2 3 4 5"
# The `tiny` BC rung's rounds (README "On-policy corrections"):
#   EVERY=8 ON_FROM=recipes/sim/bc_tiny_dagger.toml HELD_OUT="7 8" scripts/dagger_rounds.sh \
#     recipes/sim/bc_tiny.toml open_drawer,close_microwave,stack_left_cup 20 30000 data/sim/robot_tasks 6
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
every=${EVERY:-4} on_from=${ON_FROM:+$(realpath "$ON_FROM")} held_out=${HELD_OUT:-}
recipe=$(realpath "$1") tasks=$2 layouts=$3 seed=$4 demos=$(realpath "$5") rounds=$6 eval_seeds=${7:-0}
B=${BRIDGEVLA:-$CARGO_TARGET_DIR/release/bridgevla}
name=$(basename "$recipe" .toml)
runs=$PWD/runs/dagger/$name data=$PWD/data/dagger/$name
mkdir -p "$runs" "$data"

evaluate() { # checkpoint round
  for s in $eval_seeds; do
    "$B" eval --checkpoint "$1" --tasks "$tasks" --protocol train --layout-seed "$seed" --trials "$layouts" \
      --seed "$s" --execute-steps 4 --out "$runs/eval_r$2_s$s" --json | tail -1 |
      python3 -c "import json,sys; r=json.load(sys.stdin); print('round $2 seed $s: success', r['overall']['success'], 'progress', r['overall']['progress'])"
  done
  for s in $held_out; do
    "$B" eval --checkpoint "$1" --tasks "$tasks" --layout-seed "$s" --trials 20 --execute-steps 4 \
      --out "$runs/held_out_r$2_s$s" --json | tail -1 |
      python3 -c "import json,sys; r=json.load(sys.stdin); print('round $2 held-out seed $s: success', r['overall']['success'], 'progress', r['overall']['progress'])"
  done
}

"$B" stats --config "$recipe" --out "$runs/r0_norm_stats.json"
"$B" train --config "$recipe" --set "out=$runs/r0" --set "norm_stats=$runs/r0_norm_stats.json"
evaluate "$runs/r0" 0
for r in $(seq 1 "$rounds"); do
  "$B" sim dagger --checkpoint "$runs/r$((r - 1))" --tasks "$tasks" --episodes "$layouts" --seed "$seed" \
    --every "$every" --execute-steps 4 --policy-seed "$r" --out "$data/takeovers$r"
  stats=$runs/r${r}_norm_stats.json
  [ -n "$on_from" ] && stats=$runs/r0_norm_stats.json
  {
    echo "base = \"${on_from:-$recipe}\""
    echo "name = \"${name}_dagger$r\""
    echo "out = \"$runs/r$r\""
    echo "norm_stats = \"$stats\""
    [ -n "$on_from" ] && printf '\n[init]\ncheckpoint = "%s"\n' "$runs/r$((r - 1))"
    printf '\n[[data]]\npath = "%s"\nweight = 1.0\n' "$demos"
    for q in $(seq 1 "$r"); do
      printf '\n[[data]]\npath = "%s"\nweight = %s\n' "$data/takeovers$q" "$(python3 -c "print(1 / $r)")"
    done
  } > "$runs/r$r.toml"
  [ -n "$on_from" ] || "$B" stats --config "$runs/r$r.toml"
  "$B" train --config "$runs/r$r.toml"
  evaluate "$runs/r$r" "$r"
done
