#!/usr/bin/env bash
# Compares two builds of the episodes benchmark on the same work at the same moment, for a machine
# whose speed swings more between runs than the change being measured.
#
#   episodes_side_by_side.sh BEFORE AFTER [ROUNDS] [EPISODES]
#
# BEFORE and AFTER are episodes benchmark binaries (`cargo bench -p offboard --bench episodes
# --no-run` prints where it put one; copy it away before building the other). Each round runs
# both at once on the same scripted episodes (EPISODES per orientation, default 20; one actor
# each, as `episodes scale-worker` does), each pinned to its own core, swapping the cores every
# round, and prints each one's seconds and AFTER ÷ BEFORE; then the median ratio over ROUNDS
# (default 6).
#
# With INSTRUCTIONS=1 it counts instead the instructions each executes on EPISODES per
# orientation under valgrind's cachegrind (no noise at all, but slow: about 50 times the run's
# time; install valgrind first), and prints them per environment tick.
set -euo pipefail

if [[ $# -lt 2 || ! -x "$1" || ! -x "$2" ]]; then
    echo "usage: $0 BEFORE AFTER [ROUNDS] [EPISODES]   (BEFORE and AFTER: benchmark binaries)" >&2
    exit 2
fi
before=$1
after=$2
rounds=${3:-6}
episodes=${4:-20}
for n in "$rounds" "$episodes"; do
    if ! [[ $n =~ ^[1-9][0-9]*$ ]]; then
        echo "$0: ROUNDS and EPISODES must be whole numbers ≥ 1, got '$n'" >&2
        exit 2
    fi
done
scratch=$(mktemp -d)
trap 'rm -rf "$scratch"' EXIT

if [[ ${INSTRUCTIONS:-0} == 1 ]]; then
    command -v valgrind > /dev/null || { echo "$0: INSTRUCTIONS=1 needs valgrind" >&2; exit 2; }
    for side in before after; do
        binary=${!side}
        valgrind --tool=cachegrind --cache-sim=no --cachegrind-out-file="$scratch/$side.out" \
            "$binary" scale-worker "$episodes" > "$scratch/$side.ticks" 2> "$scratch/$side.log" &
    done
    wait
    for side in before after; do
        ticks=$(tail -n 1 "$scratch/$side.ticks")
        refs=$(grep -o 'I *refs: *[0-9,]*' "$scratch/$side.log" | tr -dc '0-9')
        awk -v s="$side" -v r="$refs" -v t="$ticks" \
            'BEGIN { printf "%-6s %15.0f instructions, %d ticks, %.3f M a tick\n", s, r, t, r / t / 1e6 }'
    done
    exit 0
fi

cores=$(nproc)
if (( cores < 2 )); then
    echo "$0: needs two cores to run both at once" >&2
    exit 2
fi
ratios=()
for ((round = 1; round <= rounds; round++)); do
    if (( round % 2 )); then first=0 second=1; else first=1 second=0; fi
    taskset -c "$first" bash -c "TIMEFORMAT=%R; time '$before' scale-worker $episodes > /dev/null" \
        2> "$scratch/before.time" &
    taskset -c "$second" bash -c "TIMEFORMAT=%R; time '$after' scale-worker $episodes > /dev/null" \
        2> "$scratch/after.time"
    wait
    b=$(tail -n 1 "$scratch/before.time")
    a=$(tail -n 1 "$scratch/after.time")
    ratio=$(awk -v a="$a" -v b="$b" 'BEGIN { printf "%.3f", a / b }')
    ratios+=("$ratio")
    echo "round $round: before ${b} s (core $first), after ${a} s (core $second), after ÷ before $ratio"
done
printf '%s\n' "${ratios[@]}" | sort -n | awk '{ r[NR] = $1 } END {
    m = (NR % 2) ? r[(NR + 1) / 2] : (r[NR / 2] + r[NR / 2 + 1]) / 2
    printf "median after ÷ before over %d rounds: %.3f\n", NR, m }'
