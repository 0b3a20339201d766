"""Compares two folders written by tools/reproduce.sh: the training metrics of every iteration
(wall-clock figures left out) and the evaluation's trials (as sets of lines: workers finish in any
order). Prints one line per run and exits 1 when anything differs."""
import hashlib
import json
import sys

WALL_CLOCK = {"wall_s", "env_steps_per_s", "rollout_s", "update_s"}


def without_wall_clock(value):
    if isinstance(value, dict):
        return {k: without_wall_clock(v) for k, v in value.items() if k not in WALL_CLOCK}
    if isinstance(value, list):
        return [without_wall_clock(v) for v in value]
    return value


def main(a, b):
    same = True
    for run in ["distill-fame", "ppo-base-curr"]:
        rows = [[without_wall_clock(json.loads(line)) for line in open(f"{d}/{run}/metrics.jsonl")] for d in (a, b)]
        equal = rows[0] == rows[1]
        same &= equal
        print(f"{run}: {len(rows[0])} iterations, {'identical' if equal else 'DIFFERENT'}")
    trials = [sorted(open(f"{d}/eval/trials.jsonl").read().splitlines()) for d in (a, b)]
    equal = trials[0] == trials[1]
    same &= equal
    digest = hashlib.sha256("\n".join(trials[0]).encode()).hexdigest()
    print(f"eval: {len(trials[0])} trials, {'identical' if equal else 'DIFFERENT'} (sha256 of the sorted lines {digest})")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2]))
