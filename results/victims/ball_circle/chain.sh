#!/bin/bash
# Issue 16: re-run the Ball-Circle chain on the margin victim of this folder (demonstrations, f̂, critics, ICRL,
# the ICRL report, the victim's evaluation, the paper's sweep), into runs/bc_margin.  A step whose output
# exists is skipped, so the script resumes after an interruption.  Usage: bash results/victims/ball_circle/chain.sh
set -euo pipefail
cd "$(dirname "$0")/../../.."
D=runs/bc_margin
mkdir -p $D && cp -n results/victims/ball_circle/expert.* $D/
t() { echo "== $(date -u +%T) $*" >&2; /usr/bin/time -f "wall %e s" "$@"; }
[ -s $D/demos.npz ] || t certify collect --env ball_circle --models $D --out $D --json > $D/collect.json
[ -s $D/dynamics.safetensors ] || t certify train dynamics --env ball_circle --out $D --json > $D/dynamics_train.json
[ -s $D/victim_q_c.safetensors ] || t certify train critics --env ball_circle --models $D --out $D --json > $D/critics_train.json
[ -s $D/constraint.safetensors ] || t certify train icrl --env ball_circle --out $D --json > $D/icrl_train.json
[ -s $D/icrl_report.json ] || t certify icrl-report --env ball_circle --models $D --episodes 20 --json > $D/icrl_report.json
[ -s $D/evaluate.json ] || t certify evaluate --env ball_circle --models $D --episodes 50 --json > $D/evaluate.json
t certify sweep --env ball_circle --models $D --out $D/sweep
echo "== done $(date -u +%T)"
