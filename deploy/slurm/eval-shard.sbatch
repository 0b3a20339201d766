#!/usr/bin/env bash
# One task of a `fame eval` job array: the K-th of N slices of the grid, K and N from Slurm.
# Submitted by submit.sh; the arguments are `fame eval`'s (protocol, controllers, ...), the
# environment gives FAME (the binary) and FAME_OUT (the results root).
#SBATCH --job-name=fame-eval
#SBATCH --cpus-per-task=2
set -euo pipefail
: "${FAME:?the fame binary}" "${FAME_OUT:?the results root}"
# Each task resumes its own folder: a requeued or rerun task goes on where it stopped.
exec "$FAME" eval "$@" \
  --jobs "${SLURM_CPUS_PER_TASK:-1}" \
  --shard "$SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT" \
  --out "$FAME_OUT/shard-$SLURM_ARRAY_TASK_ID"
