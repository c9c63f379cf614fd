#!/bin/bash
# Issue 16, item 2: ψ of (s, s') or (s, a) on Ant-Velocity, trained on the shipped victim's demonstrations and
# judged by the ICRL report.  Usage: bash results/psi_inputs/run.sh NAME PSI_INPUT [extra `train icrl` options]
# e.g.  bash results/psi_inputs/run.sh ant_velocity_transition transition
#       bash results/psi_inputs/run.sh ant_velocity_transition_explorer transition --explorer-steps 102400
# Work goes to runs/psi_inputs/NAME (demonstrations, the ICRL run); the models, the report and the logs are
# copied to results/psi_inputs/NAME.  A step whose output exists is skipped.
set -euo pipefail
cd "$(dirname "$0")/../.."
name=$1; psi_input=$2; shift 2
D=runs/psi_inputs/$name
R=results/psi_inputs/$name
mkdir -p "$D" "$R"
for role in expert dynamics victim_q_r victim_q_c; do cp -n certify/models/ant_velocity/$role.* "$D"/; done
t() { echo "== $(date -u +%T) $*" >&2; /usr/bin/time -f "wall %e s" "$@"; }
[ -s "$D/demos.npz" ] || t certify collect --env ant_velocity --models "$D" --out "$D" --json > "$D/collect.json"
[ -s "$D/constraint.safetensors" ] || t certify train icrl --env ant_velocity --out "$D" --psi-input "$psi_input" "$@" \
  --json > "$D/icrl_train.json"
[ -s "$D/icrl_report.json" ] || t certify icrl-report --env ant_velocity --models "$D" --episodes 20 --json \
  > "$D/icrl_report.json"
cp "$D"/constraint.* "$D"/learner.* "$D"/learner_q_c_psi.* "$D/icrl_report.json" "$D/icrl_train.json" \
   "$D/icrl_run/icrl_log.jsonl" "$R"/
