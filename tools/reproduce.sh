#!/usr/bin/env bash
# Seeded runs to hold one build of `fame` against another, bit for bit (a refactor must not change
# behaviour): 4 distillation iterations of FAME (its encoder fed by the dynamic estimator), 4 PPO
# iterations of Base+Curr, and the paper's protocol at 30 trials per configuration for FAME,
# force_balance and Base+Curr. Run from the repository root:
#   tools/reproduce.sh BINARY OUT_DIR        (e.g. an old build's target/release/fame)
#   python3 tools/compare_runs.py OUT_A OUT_B
set -euo pipefail
bin=$1; out=$2; mkdir -p "$out"
"$bin" train --variant fame --config assets/distill.toml --iterations 4 --out "$out/distill-fame" > "$out/distill.log" 2>&1
"$bin" train --variant base_curr --iterations 4 --out "$out/ppo-base-curr" > "$out/ppo.log" 2>&1
"$bin" eval --controllers fame=policies/fame,force_balance,base_curr=policies/base_curr --trials 30 \
  --out "$out/eval" --no-figures > "$out/eval.log" 2>&1
echo "done: $out"
