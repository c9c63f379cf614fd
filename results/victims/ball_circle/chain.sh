#!/bin/bash
# Issue 16: the chain of the Ball-Circle margin victim of this folder (scripts/victim_chain.sh), into runs/bc_margin.
# Usage: bash results/victims/ball_circle/chain.sh
set -euo pipefail
cd "$(dirname "$0")/../../.."
bash scripts/victim_chain.sh ball_circle results/victims/ball_circle runs/bc_margin
