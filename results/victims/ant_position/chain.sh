#!/bin/bash
# Issue 16: re-run the Ant-Position chain on the heading_seed4 victim of this folder (demonstrations, f̂, critics,
# ICRL with the preset's explorer, the ICRL report, the victim's evaluation, the paper's sweep on Ray), into
# runs/ap_heading4.  A step whose output exists is skipped, so the script resumes after an interruption.
# Usage: bash results/victims/ant_position/chain.sh
set -euo pipefail
cd "$(dirname "$0")/../../.."
D=runs/ap_heading4
mkdir -p $D && cp -n results/victims/ant_position/heading_seed4/expert.* $D/
t() { echo "== $(date -u +%T) $*" >&2; /usr/bin/time -f "wall %e s" "$@"; }
[ -s $D/demos.npz ] || t certify collect --env ant_position --models $D --out $D --json > $D/collect.json
[ -s $D/dynamics.safetensors ] || t certify train dynamics --env ant_position --out $D --json > $D/dynamics_train.json
[ -s $D/victim_q_c.safetensors ] || t certify train critics --env ant_position --models $D --out $D --json > $D/critics_train.json
[ -s $D/constraint.safetensors ] || t certify train icrl --env ant_position --out $D --json > $D/icrl_train.json
[ -s $D/icrl_report.json ] || t certify icrl-report --env ant_position --models $D --episodes 20 --json > $D/icrl_report.json
[ -s $D/evaluate.json ] || t certify evaluate --env ant_position --models $D --episodes 50 --json > $D/evaluate.json
[ -s $D/learner_evaluate.json ] || t certify evaluate --env ant_position --models $D --policy learner --episodes 50 \
  --json > $D/learner_evaluate.json
[ -s $D/lookahead_bench.txt ] || t python bench/lookahead.py --env ant_position --models $D > $D/lookahead_bench.txt
t certify sweep --env ant_position --models $D --out $D/sweep --backend ray   # 2 cores: one cell per core
echo "== done $(date -u +%T)"
