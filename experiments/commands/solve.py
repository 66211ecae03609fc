"""``dpdp solve``: plans, captures and success of the expert or the exact optimum on a scenario file."""

from __future__ import annotations

import argparse
import json

from ..evaluation import solve_file

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", required=True, help="scenario JSON file (see README)")
    p.add_argument("--policy", choices=["expert", "optimal"], default="expert")
    p.add_argument("--allow-shared-segments", action="store_true", help="accept several intruders in one segment")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    r = solve_file(args.scenario, args.policy, one_intruder_per_segment=not args.allow_shared_segments)
    if args.json:
        print(json.dumps({k: r[k] for k in ("policy", "plans", "captured", "success")}))
        return 0
    sc = r["scenario"]
    print(f"policy: {args.policy}   defenders: {sc.n_defenders}   intruders: {sc.n_intruders}")
    for i, plan in enumerate(r["plans"]):
        steps = ", ".join(f"{j} (seg {sc.intruder_segments[j]}, t={sc.arrival_times[j]:.2f}s)" for j in plan)
        print(f"  defender {i} (seg {sc.defenders[i]}): {steps or '-'}")
    print(f"captured: {r['captured']}")
    print(f"success: {r['success']:.2f} %")
    return 0
