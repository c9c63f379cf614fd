#!/bin/bash
# Issue 16: the chain of the Ant-Position victim heading_seed4 (scripts/victim_chain.sh), into runs/ap_heading4.
# Usage: bash results/victims/ant_position/chain.sh
set -euo pipefail
cd "$(dirname "$0")/../../.."
bash scripts/victim_chain.sh ant_position results/victims/ant_position/heading_seed4 runs/ap_heading4
