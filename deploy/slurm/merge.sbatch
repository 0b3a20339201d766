#!/usr/bin/env bash
# After every task of the array: the shards merged into the reports one run would have written
# (FAME_OUT/merged). `fame report` refuses mixed protocols and names missing or duplicated trials.
#SBATCH --job-name=fame-merge
#SBATCH --cpus-per-task=1
set -euo pipefail
: "${FAME:?the fame binary}" "${FAME_OUT:?the results root}" "${FAME_SHARDS:?the number of shards}"
shards=()
for ((k = 0; k < FAME_SHARDS; k++)); do shards+=("$FAME_OUT/shard-$k"); done
exec "$FAME" report --out "$FAME_OUT/merged" "${shards[@]}"
