#!/usr/bin/env bash
# The results of two revisions of the code side by side: a sample of every kind of committed result (each env's
# `certify bound` JSON at one ε, a sweep cell grid per env, a budget, an icrl-report, a check), computed with the
# code of BASE and with the working tree, on the same shipped models, then compared by
# scripts/compare_results.py (same keys, strings and structure; floats equal to 1e-9 relative; timings left out).
# Usage: bash results/architecture/run.sh BASE [OUT]   (BASE: a git revision; OUT default runs/architecture)
set -euo pipefail
cd "$(dirname "$0")/../.."
base=$1; out=${2:-runs/architecture}
here=$(pwd); py=${PYTHON:-python}
rm -rf "$out"; mkdir -p "$out"
git worktree add -q --detach "$out/base_tree" "$base"
trap 'git worktree remove --force "$out/base_tree"' EXIT
cp -r certify/models/. "$out/base_tree/certify/models/"   # the same shipped models for both
sample() {  # sample TREE DIR
  local tree=$1 dir=$2; mkdir -p "$dir"
  cli() { (cd "$tree" && PYTHONPATH="$tree" OMP_NUM_THREADS=1 "$py" -c "
try:
    from certify.app.cli import main
except ImportError:
    from certify.cli import main
main()" "$@"); }
  for env in ball_run ball_circle ant_velocity ant_position; do
    cli bound --env $env --eps 0.001 --horizon 5 --episodes 2 --json > "$dir/bound_$env.json"
    cli sweep --env $env --methods icrl,random,fgsm --eps 0.05 --episodes 2 --out "$here/$dir/sweep_$env" > /dev/null
  done
  cli budget --env ball_circle --target-cost 0.5 --horizon 5 --episodes 2 --json > "$dir/budget_ball_circle.json"
  cli icrl-report --env ball_run --episodes 2 --json > "$dir/icrl_report_ball_run.json"
  cli check --env ball_circle --eps 0.001 --horizon 3 --episodes 2 --json > "$dir/check_ball_circle.json"
}
sample "$here/$out/base_tree" "$out/base"
sample "$here" "$out/now"
for f in "$out"/base/*.json "$out"/base/sweep_*/results.json; do
  "$py" scripts/compare_results.py "$f" "${f/\/base\//\/now\/}"
done
for d in "$out"/base/sweep_*; do
  cmp -s "$d/results.json" "${d/\/base\//\/now\/}/results.json" && echo "byte-identical: ${d#$out/base/}/results.json"
done
