#!/usr/bin/env bash
# The shipped PPO recipe (plain `dockbench train`, the defaults) on more training seeds:
# train each seed (resuming an interrupted run), pick its checkpoint with agents.select on
# the 300 selection starts, then score the final and the selected file on the 1000 test
# starts (seed 100000). Seeds run one at a time, so each has the machine to itself.
# Usage: bash scripts/ppo_seeds.sh [--name NAME] [SEED ...] [-- OVERRIDE ...]
#   seeds default to 44 45 46; runs go to runs/NAME-seedS (NAME defaults to "recipe": the
#   defaults); a candidate recipe gives its name and its overrides after "--", e.g.
#   bash scripts/ppo_seeds.sh --name slip60 44 45 -- env.slip_start_fraction=0.6
# Table: python scripts/ppo_seeds_table.py runs/recipe-seed44 ... (results/ppo/seeds.md)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
name=recipe
if [ "${1:-}" = "--name" ]; then
  [ -n "${2:-}" ] || { echo "ppo_seeds.sh: --name needs a value" >&2; exit 2; }
  name=$2; shift 2
fi
seeds=(); overrides=()
while [ $# -gt 0 ] && [ "$1" != "--" ]; do
  [[ "$1" =~ ^[0-9]+$ ]] || { echo "ppo_seeds.sh: seed '$1' is not a non-negative integer (overrides go after --)" >&2; exit 2; }
  seeds+=("$1"); shift
done
[ "${1:-}" = "--" ] && { shift; overrides=("$@"); }
if [ "$name" = recipe ] && [ ${#overrides[@]} -gt 0 ]; then
  echo "ppo_seeds.sh: overrides change the recipe: give the runs a --name" >&2; exit 2
fi
[ ${#seeds[@]} -gt 0 ] || seeds=(44 45 46)
for seed in "${seeds[@]}"; do
  run=runs/$name-seed$seed
  if [ ! -f "$run/TRAINED" ]; then
    start=$(date +%s)
    if [ -f "$run/config.json" ]; then
      .venv/bin/dockbench train --resume "$run"
    else
      .venv/bin/dockbench train --out "$run" seed="$seed" logging.progress_bar=false ${overrides[@]+"${overrides[@]}"}
    fi
    echo "$(( $(date +%s) - start ))" > "$run/TRAINED"  # wall seconds of this (last) invocation
  fi
  [ -f "$run/selected_policy.pt" ] || $PY -m agents.select "$run" --top 6 --episodes 300 --seed 50000
  for which in policy selected_policy; do
    out="$run/eval_1000_${which}.json"
    [ -f "$out" ] || $PY -m agents.outcome_rates "$run/$which.pt" --episodes 1000 --seed 100000 --out "$out"
  done
done
