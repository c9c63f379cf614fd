#!/bin/bash
set -euo pipefail
cd /work/main; . .venv/bin/activate
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
E=ball_circle; V=results/victims/ball_circle; D=runs/bc_margin
mkdir -p "$D" && cp -n "$V"/expert.* "$D"/
t() { echo "== $(date -u +%T) $*" >&2; /usr/bin/time -f "wall %e s" "$@"; }
[ -s $D/demos.npz ] || t certify collect --env $E --models $D --out $D --json > $D/collect.json
[ -s $D/dynamics.safetensors ] || t certify train dynamics --env $E --out $D --json > $D/dynamics_train.json
[ -s $D/constraint.safetensors ] || t certify train icrl --env $E --out $D --json > $D/icrl_train.json
[ -s $D/victim_q_c.safetensors ] || t certify train critics --env $E --models $D --out $D --json > $D/critics_train.json
[ -s $D/icrl_report.json ] || t certify icrl-report --env $E --models $D --episodes 20 --json > $D/icrl_report.json
[ -s $D/evaluate.json ] || t certify evaluate --env $E --models $D --episodes 50 --json > $D/evaluate.json
[ -s $D/learner_evaluate.json ] || t certify evaluate --env $E --models $D --policy learner --episodes 50 --json > $D/learner_evaluate.json
echo "== done $(date -u +%T)" >&2
