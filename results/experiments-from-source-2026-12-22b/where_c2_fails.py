"""Where a configuration's protocol trials fail: reasons and times of the falls, success per 0.1 m band of
h_cmd, and success per quarter of the trials ordered by the load on the two hands (the sum of F_z, the sum of
F_x, and F_y left minus right: the hands pulled apart sideways).

    python3 results/experiments-from-source-2026-12-22b/where_c2_fails.py \
        results/soup-440-and-half-seeds-3-7/protocol-fame/trials.jsonl C2
"""

import collections
import json
import sys


def main() -> None:
    path, config = sys.argv[1], sys.argv[2] if len(sys.argv) > 2 else "C2"
    trials = [json.loads(line) for line in open(path)]
    trials = [t for t in trials if t["config"] == config]
    falls = [t for t in trials if not t["success"]]
    print(f"{config}: {len(trials)} trials, {len(falls)} falls")
    print("  reasons:", dict(collections.Counter(t["fall_reason"] for t in falls)))
    times = sorted(t["time_of_fall_s"] for t in falls)
    if times:
        print(f"  fall times: quartiles {[round(times[len(times) * k // 4], 2) for k in range(4)]} s, last {times[-1]:.2f} s")
    for low in (0.7, 0.8, 0.9):
        band = [t for t in trials if low <= t["base_height_m"] < low + 0.1]
        if band:
            share = 100 * sum(t["success"] for t in band) / len(band)
            print(f"  h_cmd {low:.1f}-{low + 0.1:.1f} m: {share:.0f} % of {len(band)}")
    loads = {
        "sum F_z": lambda t: t["forces_n"][0][2] + t["forces_n"][1][2],
        "sum F_x": lambda t: t["forces_n"][0][0] + t["forces_n"][1][0],
        "F_y left - right": lambda t: t["forces_n"][0][1] - t["forces_n"][1][1],
    }
    for name, load in loads.items():
        ordered = sorted(trials, key=load)
        q = len(ordered) // 4
        quarters = [ordered[k * q : (k + 1) * q] for k in range(4)]
        shares = [round(100 * sum(t["success"] for t in part) / len(part)) for part in quarters]
        starts = [round(load(part[0]), 1) for part in quarters]
        print(f"  by {name}: success per quarter {shares} %, quarters starting at {starts} N")


if __name__ == "__main__":
    main()
