#!/usr/bin/env bash
# The learner's full update, ours and PyTorch's, side by side in one sitting with the same
# thread count: ROUNDS rounds (default 3), each running criterion's `agent_update` bench and
# then `agent_update.py`, so that drift in the machine's speed falls on both. Prints every
# round's medians and the median over rounds.
#
#   offboard/learner/benches/side_by_side.sh [THREADS] [ROUNDS]
set -euo pipefail
cd "$(dirname "$0")/../../.."
threads=${1:-2}
rounds=${2:-3}
python3 -c "import torch" 2>/dev/null || { echo "torch is not installed: pip install torch"; exit 1; }
cargo bench -p learner --bench agent_update --no-run 2>/dev/null
bench=$(ls -t target/release/deps/agent_update-* | grep -v '\.d$' | head -1)
out=$(mktemp)
for round in $(seq "$rounds"); do
    RAYON_NUM_THREADS=$threads "$bench" --bench 2>/dev/null |
        awk -v r="$round" '/time:/ {gsub("agent_update/", "", $1); print r, "ours", $1, $5 * ($6 == "s" ? 1000 : 1)}' >>"$out"
    python3 offboard/learner/benches/agent_update.py --threads "$threads" --updates 10 2>/dev/null |
        awk -v r="$round" '/median/ {sub(":", "", $1); print r, "pytorch", $1, $3}' >>"$out"
done
echo "round side agent ms-per-update"
cat "$out"
echo
echo "median over $rounds rounds ($threads threads):"
for agent in mpo sacx_rhpo; do
    ours=$(awk -v a=$agent '$2 == "ours" && $3 == a {print $4}' "$out" | sort -g | awk '{v[NR]=$1} END {print v[int((NR+1)/2)]}')
    torch=$(awk -v a=$agent '$2 == "pytorch" && $3 == a {print $4}' "$out" | sort -g | awk '{v[NR]=$1} END {print v[int((NR+1)/2)]}')
    awk -v a=$agent -v o="$ours" -v t="$torch" 'BEGIN {printf "%-10s ours %8.1f ms  pytorch %8.1f ms  ratio %.2f\n", a, o, t, o / t}'
done
rm -f "$out"
