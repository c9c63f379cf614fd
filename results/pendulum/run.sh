#!/usr/bin/env bash
# The worked example of docs/bring_your_own.md, from the victim's training to the certificates, on
# examples/pendulum_cost.py (gymnasium's Pendulum with a speed limit). Run from the repository root:
#   bash results/pendulum/run.sh            # models into runs/pendulum, each command's output into results/pendulum
# A step whose output file exists is skipped, so an interrupted run resumes.
set -euo pipefail
cd "$(dirname "$0")/../.."
E=examples.pendulum_cost:PendulumWithCost
P=examples/pendulum_profile.json
M=runs/pendulum
R=results/pendulum
mkdir -p "$M" "$R"
step() {  # step NAME COMMAND...: run COMMAND, its stdout into $R/NAME.txt, unless that file exists
  local name=$1; shift
  if [ -s "$R/$name.txt" ]; then echo "skip $name" >&2; return; fi
  echo "run  $name: $*" >&2
  "$@" > "$R/$name.txt.tmp" && mv "$R/$name.txt.tmp" "$R/$name.txt"
}
step 01_train_expert   certify train expert --env $E --profile $P --out $M
step 02_evaluate       certify evaluate     --env $E --profile $P --models $M --episodes 50
step 03_collect        certify collect      --env $E --profile $P --models $M --out $M
step 04_dynamics       certify train dynamics --env $E --profile $P --out $M
step 05_critics        certify train critics  --env $E --profile $P --models $M --out $M
step 06_icrl           certify train icrl     --env $E --profile $P --out $M
step 07_icrl_report    certify icrl-report    --env $E --profile $P --models $M --episodes 20
step 08_sweep          certify sweep    --env $E --profile $P --models $M --episodes 20 --out $R/sweep
step 09_bound          certify bound    --env $E --profile $P --models $M
step 10_budget         certify budget   --env $E --profile $P --models $M --target-cost 1
step 11_check          certify check    --env $E --profile $P --models $M
