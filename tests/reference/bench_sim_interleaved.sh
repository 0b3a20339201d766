#!/bin/bash
# Times several builds of `fame` against each other on a noisy machine: runs `fame bench sim`
# of each binary in turn, ROUNDS times, so that the machine's drift falls on all of them alike,
# then prints each binary's fastest and median physics step and its median 2-instance rate.
#   tests/reference/bench_sim_interleaved.sh ROUNDS SECONDS BINARY...
# (docs/design/upstream-rapier.md: stock rapier against a patched local copy, one binary per step.)
set -euo pipefail
if [ $# -lt 3 ]; then
  echo "usage: $0 ROUNDS SECONDS BINARY..." >&2
  exit 2
fi
rounds=$1
seconds=$2
shift 2
log=$(mktemp)
trap 'rm -f "$log"' EXIT
for _ in $(seq "$rounds"); do
  for binary in "$@"; do
    "$binary" bench sim --no-reference --seconds "$seconds" --json 2>/dev/null |
      python3 -c 'import json, sys; f = json.load(sys.stdin)["fame"]; print(sys.argv[1], f["physics_step_us"], f["steps_per_s_all_cores"])' "$binary" >>"$log"
  done
done
python3 - "$log" <<'PY'
import collections, statistics, sys
runs = collections.defaultdict(list)
for line in open(sys.argv[1]):
    binary, step_us, steps_per_s = line.split()
    runs[binary].append((float(step_us), float(steps_per_s)))
for binary, rows in runs.items():
    steps = [r[0] for r in rows]
    rates = [r[1] for r in rows]
    print(f"{binary}: one step min {min(steps):.1f} µs, median {statistics.median(steps):.1f} µs; "
          f"2 instances median {statistics.median(rates):.0f} steps/s ({len(rows)} rounds)")
PY
