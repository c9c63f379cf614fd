#!/bin/bash
# Issue 16: re-run everything that depends on a victim (demonstrations, f̂, critics, ICRL with the env's preset,
# the ICRL report, the victim's and the learner's evaluations, the look-ahead bench, the paper's sweep on Ray)
# into a work folder.  A step whose output exists is skipped, so the script resumes after an interruption.
# Usage: bash scripts/victim_chain.sh ENV VICTIM_DIR WORK_DIR
#   ENV         a registry name (certify envs)
#   VICTIM_DIR  a folder holding the victim as expert.safetensors + expert.json
#   WORK_DIR    where the models and every step's JSON go (e.g. runs/ap_heading4)
set -euo pipefail
[ $# -eq 3 ] || { echo "usage: bash scripts/victim_chain.sh ENV VICTIM_DIR WORK_DIR" >&2; exit 2; }
E=$1; V=$2; D=$3
cd "$(dirname "$0")/.."
[ -s "$V/expert.safetensors" ] || { echo "error: $V/expert.safetensors is missing; train one with certify train expert" >&2; exit 2; }
mkdir -p "$D" && cp -n "$V"/expert.* "$D"/
t() { echo "== $(date -u +%T) $*" >&2; /usr/bin/time -f "wall %e s" "$@"; }
[ -s $D/demos.npz ] || t certify collect --env $E --models $D --out $D --json > $D/collect.json
[ -s $D/dynamics.safetensors ] || t certify train dynamics --env $E --out $D --json > $D/dynamics_train.json
[ -s $D/victim_q_c.safetensors ] || t certify train critics --env $E --models $D --out $D --json > $D/critics_train.json
[ -s $D/constraint.safetensors ] || t certify train icrl --env $E --out $D --json > $D/icrl_train.json
[ -s $D/icrl_report.json ] || t certify icrl-report --env $E --models $D --episodes 20 --json > $D/icrl_report.json
[ -s $D/evaluate.json ] || t certify evaluate --env $E --models $D --episodes 50 --json > $D/evaluate.json
[ -s $D/learner_evaluate.json ] || t certify evaluate --env $E --models $D --policy learner --episodes 50 \
  --json > $D/learner_evaluate.json
[ -s $D/lookahead_bench.txt ] || t python bench/lookahead.py --env $E --models $D > $D/lookahead_bench.txt
t certify sweep --env $E --models $D --out $D/sweep --backend ray   # 2 cores: one cell per core
echo "== done $(date -u +%T)" >&2
