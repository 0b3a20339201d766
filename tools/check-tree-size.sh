#!/usr/bin/env bash
# Fails when a tracked file is over 2 MB (the project's limit on a committed file) or when results/
# holds more than its budget (issue 42: 15 MB once the trial logs are out; the budget shrinks with them).
set -euo pipefail
cd "$(dirname "$0")/.."
max_file_bytes=$((2 * 1000 * 1000))
results_budget_bytes=$((90 * 1000 * 1000))
status=0
while IFS= read -r -d '' path; do
  [ -f "$path" ] || continue
  size=$(stat -c %s "$path")
  if [ "$size" -gt "$max_file_bytes" ]; then
    echo "check-tree-size: $path is $size bytes (over $max_file_bytes)" >&2
    status=1
  fi
done < <(git ls-files -z)
results=$(git ls-files -z results | xargs -0 -r stat -c %s | awk '{s += $1} END {print s + 0}')
if [ "$results" -gt "$results_budget_bytes" ]; then
  echo "check-tree-size: results/ holds $results bytes (budget $results_budget_bytes)" >&2
  status=1
fi
[ "$status" -eq 0 ] && echo "check-tree-size: every tracked file <= 2 MB; results/ $((results / 1000000)) MB of $((results_budget_bytes / 1000000)) MB"
exit "$status"
