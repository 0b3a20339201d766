#!/usr/bin/env python3
"""The cross-engine table: the same protocol trials on two physics engines, side by side.

    python3 tools/cross_engine.py --left rapier=DIR[,DIR...] --right mujoco=DIR[,DIR...] [--title T]

Each DIR holds a `fame eval` run's trials.jsonl (several DIRs are merged: e.g. one folder per
controller). Prints, per controller and configuration, the success rate with its 95 % Wilson
interval in both engines, the difference, and how the engines agree trial by trial (the trials
both ran: stood in both / only the left / only the right / fell in both). A trial is keyed by
(controller, config, trial); the protocols must be the same but for the engine (not checked here:
`fame eval` writes each folder's protocol.json).
"""
import argparse
import hashlib
import json
import math
import sys
from pathlib import Path

CONFIGS = ["C1", "C2", "C3", "C4", "C5"]


def wilson(successes, n, z=1.959964):
    if n == 0:
        return (float("nan"), float("nan"))
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (100 * (centre - half), 100 * (centre + half))


def load(dirs, alias):
    trials = {}
    digests = []
    for d in dirs:
        path = Path(d) / "trials.jsonl"
        raw = path.read_bytes()
        lines = sorted(line for line in raw.decode().splitlines() if line.strip())
        digests.append((str(path), hashlib.sha256("\n".join(lines).encode()).hexdigest(), len(lines)))
        for line in lines:
            t = json.loads(line)
            config = t.get("config") or t["spec"]["config"]
            trial = t.get("trial", t.get("spec", {}).get("trial"))
            controller = alias.get(t["controller"], t["controller"])
            trials[(controller, config, trial)] = bool(t["success"])
    return trials, digests


def side(text):
    name, _, dirs = text.partition("=")
    return name, [d for d in dirs.split(",") if d]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--left", required=True)
    ap.add_argument("--right", required=True)
    ap.add_argument("--controllers", default="force_balance,fame,base_curr,base,com_balance")
    ap.add_argument("--configs", default=",".join(CONFIGS), help="the configurations compared (and averaged in `all`)")
    ap.add_argument("--title", default="")
    ap.add_argument("--alias", default="", help="OLD=NEW,... controller names as a run wrote them (e.g. fame_nodr=fame)")
    args = ap.parse_args()
    alias = dict(pair.split("=", 1) for pair in args.alias.split(",") if pair)
    (lname, ldirs), (rname, rdirs) = side(args.left), side(args.right)
    left, ldig = load(ldirs, alias)
    right, rdig = load(rdirs, alias)
    if args.title:
        print(f"### {args.title}\n")
    print(f"| controller | config | {lname} % [95 %] | {rname} % [95 %] | {rname} − {lname} | trials | "
          f"both stood | only {lname} | only {rname} | both fell |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for controller in args.controllers.split(","):
        configs = args.configs.split(",")
        for config in configs + ["all"]:
            keys = [k for k in left
                    if k[0] == controller and (k[1] == config or config == "all" and k[1] in configs) and k in right]
            if not keys:
                continue
            n = len(keys)
            ls = sum(left[k] for k in keys)
            rs = sum(right[k] for k in keys)
            both = sum(left[k] and right[k] for k in keys)
            only_l = sum(left[k] and not right[k] for k in keys)
            only_r = sum(right[k] and not left[k] for k in keys)
            fell = n - both - only_l - only_r
            (llo, lhi), (rlo, rhi) = wilson(ls, n), wilson(rs, n)
            bold = "**" if config == "all" else ""
            print(f"| {controller} | {bold}{config}{bold} | {bold}{100 * ls / n:.1f}{bold} [{llo:.1f}, {lhi:.1f}] | "
                  f"{bold}{100 * rs / n:.1f}{bold} [{rlo:.1f}, {rhi:.1f}] | {100 * (rs - ls) / n:+.1f} | {n} | "
                  f"{both} | {only_l} | {only_r} | {fell} |")
    print()
    for path, digest, count in ldig + rdig:
        print(f"- `{path}`: {count} trials, sha256 of the sorted lines {digest}")


if __name__ == "__main__":
    sys.exit(main())
