"""The ``dpdp`` command line: one subcommand per job.

Each subcommand lives in the module that owns the job; this file only wires argparse.
Errors the user can fix (bad files, bad options) print one line and exit 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from protocol.errors import DpdpError

__all__ = ["main", "build_parser"]

#: subcommand -> "module" or "module:object" with ``add_arguments(parser)`` and ``run(args) -> int``.
COMMANDS: dict[str, tuple[str, str]] = {
    "solve": ("experiments.solve_cmd", "solve a scenario file with the expert or the exact optimum"),
    "generate": ("experiments.generate_cmd", "generate the paper's training data set"),
    "calibrate": ("experiments.calibrate", "bisect the defender speed for an 85 percent expert success"),
    "train": ("experiments.train_cmd", "train an MLC-SEFRON on a generated data set"),
    "operating-point": ("experiments.operating_point_cmd", "choose the classifier's decision bias on held-out data"),
    "evaluate-labels": ("experiments.evaluate_labels_cmd", "per-zone precision, recall and F1 (paper Fig. 5)"),
    "table1": ("experiments.table1_cmd", "paper Table I: expert vs DSL success, full and partial observation"),
    "table2": ("experiments.table2_cmd", "paper Table II: mean and 3 sigma over many runs, with the baselines"),
    "scalability": ("experiments.scalability_cmd", "success vs team size, DSL trained with 5 defenders"),
    "alpha-sweep": ("experiments.alpha_sweep_cmd", "DSL success vs the neighbour-effect weight alpha"),
    "ablation": ("experiments.ablation_cmd", "DSL with network, expert and all-seen labels: where it loses"),
    "faults": ("experiments.faults_cmd", "DSL success under message loss, latency and crashed defenders"),
    "swarm": ("experiments.swarm", "run episodes as a swarm of processes over Zenoh (world + N defenders)"),
    "world": ("experiments.nodes_cmd:world", "start the world-simulator node alone (multi-host runs)"),
    "defender": ("experiments.nodes_cmd:defender", "start one defender node alone (multi-host runs)"),
    "router": ("experiments.nodes_cmd:router", "run a Zenoh router (there is no zenohd package here)"),
}


def build_parser(commands: dict[str, tuple[str, str]] = COMMANDS) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="dpdp", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module, help_text) in commands.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        mod_name, _, attr = module.partition(":")
        mod = importlib.import_module(mod_name)
        mod = getattr(mod, attr) if attr else mod
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except DpdpError as exc:
        print(f"dpdp {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"dpdp {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
