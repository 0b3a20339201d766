#!/usr/bin/env bash
# One task of a `fame eval` job array: the K-th of N slices of the grid, K and N from Slurm.
# Submitted by submit.sh; the arguments are `fame eval`'s (protocol, controllers, ...), the
# environment gives FAME (the binary), FAME_OUT (the results root) and FAME_SHARDS (N: not
# Slurm's task count, which a rerun of some tasks, `--array=3,7`, would change).
#SBATCH --job-name=fame-eval
#SBATCH --cpus-per-task=2
set -euo pipefail
: "${FAME:?the fame binary}" "${FAME_OUT:?the results root}" "${FAME_SHARDS:?the number of shards}"
# Each task resumes its own folder: a requeued or rerun task goes on where it stopped.
exec "$FAME" eval "$@" \
  --jobs "${SLURM_CPUS_PER_TASK:-1}" \
  --shard "$SLURM_ARRAY_TASK_ID/$FAME_SHARDS" \
  --out "$FAME_OUT/shard-$SLURM_ARRAY_TASK_ID"
