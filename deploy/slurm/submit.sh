#!/usr/bin/env bash
# Submits a `fame eval` sweep as a Slurm job array of N shards and a merge job that runs once
# every shard succeeded:
#
#   deploy/slurm/submit.sh N OUT [sbatch options --] fame-eval-arguments...
#   deploy/slurm/submit.sh 16 /scratch/fame/paper -- --controllers com_balance,fame --trials 500
#
# Each shard writes OUT/shard-K (resumable: resubmitting reruns only what is missing), the merge
# OUT/merged (results.md, results.csv, trials.jsonl, figures/), the logs OUT/logs. FAME names the
# binary (default: `fame` on PATH, else target/release/fame). Prints the two job ids. To rerun
# only some failed tasks: FAME_SHARDS=N sbatch --array=3,7 --export=ALL,FAME=...,FAME_OUT=OUT,
# FAME_SHARDS=N deploy/slurm/eval-shard.sbatch fame-eval-arguments..., then merge.sbatch.
set -euo pipefail
if [ $# -lt 2 ]; then
  sed -n '2,12p' "$0" >&2
  exit 2
fi
shards=$1
out=$2
shift 2
sbatch_options=()
if [[ " $* " == *" -- "* ]]; then
  while [ "$1" != "--" ]; do sbatch_options+=("$1"); shift; done
  shift
fi
here=$(cd "$(dirname "$0")" && pwd)
fame=${FAME:-$(command -v fame || echo "$PWD/target/release/fame")}
mkdir -p "$out/logs"
out=$(cd "$out" && pwd)
# sbatch --export separates variables with commas.
case "$fame$out" in *,*) echo "submit.sh: the binary's and OUT's paths may not contain a comma" >&2; exit 2 ;; esac
array=$(sbatch --parsable "${sbatch_options[@]}" --array="0-$((shards - 1))" \
  --output="$out/logs/shard-%a.out" --export="ALL,FAME=$fame,FAME_OUT=$out,FAME_SHARDS=$shards" \
  "$here/eval-shard.sbatch" "$@")
array=${array%%;*}
merge=$(sbatch --parsable "${sbatch_options[@]}" --dependency="afterok:$array" --kill-on-invalid-dep=yes \
  --output="$out/logs/merge.out" --export="ALL,FAME=$fame,FAME_OUT=$out,FAME_SHARDS=$shards" \
  "$here/merge.sbatch")
echo "$array ${merge%%;*}"
