#!/usr/bin/env bash
# Regenerates results/adversary/: trains the learned adversaries of each env against its shipped models (into a
# work folder that starts as a copy of them), ships them into certify/models/<env>/, and sweeps their rows.
# Usage: [METHODS="adversary_icrl ..."] bash results/adversary/run.sh [env ...]
#   (default: all four envs and the three adversaries; each adversary resumes if interrupted)
set -euo pipefail
cd "$(dirname "$0")/../.."
envs=${*:-ball_run ball_circle ant_velocity ant_position}
for env in $envs; do
  work=runs/adv/$env
  mkdir -p "$work" "results/adversary/$env"
  for f in certify/models/$env/*; do
    case $(basename "$f") in adversary_*) ;; *) cp -n "$f" "$work/" ;; esac
  done
  for method in ${METHODS:-adversary_icrl adversary_icrl_reward adversary_gt}; do
    certify train adversary --env "$env" --method "$method" --models "$work" --out "$work" --json \
      > "results/adversary/$env/${method}_train.json"
    python -c "from certify.app.store import ship_artifact; ship_artifact('$work/$method.safetensors', '$env', '$method')"
  done
  methods=${METHODS:-adversary_icrl adversary_icrl_reward adversary_gt}
  certify sweep --env "$env" --methods "${methods// /,}" --out "results/adversary/$env/${METHODS:+${methods// /_}}"
done
