#!/bin/bash
# The demo's 5 kg loads applied at onsets 0-3 s (0.1 s apart) after a reset, each one deterministic
# 12 s rollout at h_cmd 1.0: prints, per case, the onsets and which of them fell.
# usage: results/demo_onset_sweep.sh NAME=BUNDLE OUTDIR [c1|c5l|c5r ...]   (default: all three cases)
set -e
cd "$(dirname "$0")/.."
controller=$1 out=$2
shift 2
cases=${*:-c1 c5l c5r}
for case in $cases; do
  case $case in
    c1) config=C1 forces=0,0,-49.03,0,0,-49.03 ;;
    c5l) config=C5 forces=0,0,-49.03,0,0,0 ;;
    c5r) config=C5 forces=0,0,0,0,0,-49.03 ;;
    *) echo "unknown case $case" >&2; exit 2 ;;
  esac
  line="$case:"
  for onset in $(seq 0 0.1 3.0); do
    ./target/release/fame eval --controllers "$controller" --configs $config --fixed-forces $forces --heights 1.0,1.0 \
      --horizon 12 --trials 1 --force-onset "$onset" --out "$out/$case-$onset" > /dev/null 2>&1
    stood=$(python3 -c "import json,sys; print(json.loads(open(sys.argv[1]).readline())['success'])" "$out/$case-$onset/trials.jsonl")
    if [ "$stood" = True ]; then line="$line $onset"; else line="$line $onset:FELL"; fi
  done
  echo "$line"
done
