"""How long training episodes last, from a run's metrics.jsonl (issue 17): episodes ended, control steps per
episode (the mean over the episodes that ended, weighted by their count), the environment-seconds per ended
episode, and the share of rows left out as falls in progress.

usage: python3 episodes.py METRICS.jsonl [FIRST_ITERATION]   (rows from FIRST_ITERATION on; default 401)
"""
import json
import sys

rows = [json.loads(line) for line in open(sys.argv[1])]
first = int(sys.argv[2]) if len(sys.argv) > 2 else 401
rows = [r for r in rows if r["iteration"] >= first]
ended = sum(r["episodes"] for r in rows)
weighted = sum(r["mean_episode_length"] * r["episodes"] for r in rows if r["episodes"])
control_dt_s = 0.02
rows_per_iteration = 64 * 24
env_seconds = len(rows) * rows_per_iteration * control_dt_s
unrecoverable = sum(r["distill"]["unrecoverable_rows"] for r in rows) / (len(rows) * rows_per_iteration)
print(
    f"{len(rows)} iterations: {ended} episodes ended, {weighted / max(ended, 1):.0f} control steps each on average, "
    f"{env_seconds / max(ended, 1):.1f} env-s per ended episode, {100 * unrecoverable:.1f} % of rows falls in progress"
)
