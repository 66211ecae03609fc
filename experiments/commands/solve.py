"""``dpdp solve``: plans, captures and success of the expert or the exact optimum on a scenario
file; ``--plot`` draws the expert's, the optimum's and the DSL's episodes side by side."""

from __future__ import annotations

import argparse
import json

from ..evaluation import solve_file

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", required=True, help="scenario JSON file (see README, Commands)")
    p.add_argument("--policy", choices=["expert", "optimal"], default="expert")
    p.add_argument("--allow-shared-segments", action="store_true", help="accept several intruders in one segment")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--plot",
        metavar="FILE.png",
        help="also draw the space-time diagrams of the expert, the exact optimum and the DSL on this scenario",
    )
    p.add_argument("--observation", choices=["partial", "full"], default="partial", help="--plot: the DSL's mode")
    p.add_argument("--model", help="--plot: the DSL's MLC-SEFRON (default: the shipped model of --observation)")


def run(args: argparse.Namespace) -> int:
    r = solve_file(args.scenario, args.policy, one_intruder_per_segment=not args.allow_shared_segments)
    sc = r["scenario"]
    pics = None
    if args.plot:  # before printing anything: a scenario the DSL cannot play is one error line
        from ..episode_plot import scenario_pictures

        pics = scenario_pictures(sc, args.observation, args.model)
    if args.json:
        print(json.dumps({k: r[k] for k in ("policy", "plans", "captured", "success")}))
    else:
        print(f"policy: {args.policy}   defenders: {sc.n_defenders}   intruders: {sc.n_intruders}")
        for i, plan in enumerate(r["plans"]):
            steps = ", ".join(f"{j} (seg {sc.intruder_segments[j]}, t={sc.arrival_times[j]:.2f}s)" for j in plan)
            print(f"  defender {i} (seg {sc.defenders[i]}): {steps or '-'}")
        print(f"captured: {r['captured']}")
        print(f"success: {r['success']:.2f} %")
    if pics is not None:
        from ..episode_plot import comparison_figure, save_figure

        save_figure(
            comparison_figure(
                pics,
                f"{args.scenario}: {sc.n_defenders} defenders, {sc.n_intruders} intruders, {sc.n_segments} segments",
            ),
            args.plot,
        )
        if not args.json:
            for p in pics:
                print(f"  {p.title}")
            print(f"diagrams -> {args.plot}")
    return 0
