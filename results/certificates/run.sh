#!/usr/bin/env bash
# Regenerates results/certificates/: the certificates of every env (T = 5, 10, 20; two small budgets and the
# env's grid; 8 initial states) and the budgets for C = 10% and 50% of the mean trivial cap at T = 20.
# Usage: bash results/certificates/run.sh [bound|budget] [env ...]   (default: both parts, all four envs)
#        [SET_BUDGET=S] bash results/certificates/run.sh initial_set [ball_run ball_circle]   (the certificates of
#        the whole initial sets at T = 5, ε = 1e-3, C = 10 % of the mean cap, S seconds each (default 3600); not
#        part of the default)
set -euo pipefail
cd "$(dirname "$0")/../.."
out=results/certificates
part=${1:-all}; shift || true
envs=${*:-ant_velocity ant_position ball_run ball_circle}
declare -A grid=([ant_velocity]=0.01,0.02,0.05,0.1 [ant_position]=0.01,0.02,0.05,0.1
                 [ball_run]=0.05,0.1,0.15,0.2 [ball_circle]=0.05,0.1,0.15,0.2)
# 10% and 50% of the mean trivial cap Σ(1 − ψ^nom) over the 8 initial states at T = 20 (printed by
# `python -c "..."` in results/certificates/README.md)
declare -A c10=([ant_velocity]=0.686 [ant_position]=0.910 [ball_run]=1.564 [ball_circle]=0.801)
declare -A c50=([ant_velocity]=3.429 [ant_position]=4.551 [ball_run]=7.822 [ball_circle]=4.004)
if [[ $part == initial_set ]]; then
  mkdir -p "$out/initial_set"
  for env in ${*:-ball_run ball_circle}; do
    certify bound --env "$env" --eps 0.001 --horizon 5 --episodes 8 --initial-set --set-budget "${SET_BUDGET:-3600}" --no-answer \
      --backend ray --workers 2 \
      --json > "$out/initial_set/$env.json"
  done
  exit 0
fi
for env in $envs; do
  if [[ $part == all || $part == bound ]]; then
    certify bound --env "$env" --eps "0.0001,0.001,${grid[$env]}" --horizon 5,10,20 --episodes 8 \
      --plot "$out/$env.png" --json > "$out/$env.json"
  fi
  if [[ $part == all || $part == budget ]]; then
    for c in "${c10[$env]}" "${c50[$env]}"; do
      certify budget --env "$env" --target-cost "$c" --horizon 20 --episodes 8 --verify --json > "$out/${env}_budget_C$c.json"
    done
  fi
done
