"""The ``dpdp`` command line: one subcommand per job.

Each subcommand is a module of ``dpdp.experiments.commands`` (its flags and one call into the
library); this file only wires argparse. Every error a user can fix (bad files, bad
options, a model of the other observation mode) is a ``DpdpError``: one line, exit 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from dpdp.experiments.provenance import code_version
from dpdp.protocol.errors import DpdpError

__all__ = ["main", "build_parser"]

#: subcommand -> "module" or "module:object" with ``add_arguments(parser)`` and ``run(args) -> int``.
COMMANDS: dict[str, str] = {
    "solve": "solve a scenario file with the expert or the exact optimum",
    "generate": "generate the paper's training data set",
    "calibrate": "bisect the defender speed for an 85 percent expert success",
    "train": "train an MLC-SEFRON on a generated data set (and calibrate it on held-out data)",
    "training-study": "compare MLC-SEFRON training configurations by held-out label quality and DSL success",
    "operating-point": "choose the classifier's decision bias on held-out data",
    "evaluate-labels": "per-zone precision, recall and F1 (paper Fig. 5)",
    "table1": "paper Table I: expert, paper DSL, priority DSL, all seen, local-expert gate and hybrid",
    "table2": "paper Table II: mean and 3 sigma over many runs, with the baselines",
    "scalability": "success vs team size, DSL trained with 5 defenders",
    "alpha-sweep": "DSL success vs the neighbour-effect weight alpha, both pipelines",
    "priority-sweep": "the priority pipeline's bonus, urgency and decision times on validation scenarios",
    "ablation": "DSL pipelines crossed with network, expert, all-seen and local-expert labels",
    "faults": "every pipeline under message loss, latency, crashed defenders and partitions",
    "learn-local": "MLC-SEFRONs trained on local-expert labels: agreement and the gate under silence",
    "show": "draw an episode of a run directory: space-time diagram (PNG), top-view animation (GIF)",
    "swarm": "run episodes as a swarm of processes over Zenoh (world + N defenders)",
    "world": "start the world-simulator process alone (multi-host runs)",
    "defender": "start one defender process alone (multi-host runs)",
    "router": "run a Zenoh router (there is no zenohd package here)",
    "credentials": "make the X25519 keys and roster of a run across machines",
    "certificates": "make a CA and mutual-TLS certificates (with Zenoh configs) for the hosts of a run",
}
"""subcommand -> help; the module is ``dpdp.experiments.commands.<name with - as _>``."""


def build_parser(commands: dict[str, str] = COMMANDS) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="dpdp", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--version",
        action="version",
        version=f"dpdp {code_version()}",
        help="print the package version and the code version, then exit",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, help_text in commands.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        mod = importlib.import_module(f"dpdp.experiments.commands.{name.replace('-', '_')}")
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def _commands_for(argv: list[str]) -> dict[str, str]:
    """The subcommands whose modules the parser needs: only the one named first in
    ``argv`` when it is one (a process of a team of 100 then imports neither matplotlib
    nor scipy: 0.5 s instead of 1.2 s of CPU at start), else all (help, errors)."""
    first = argv[0] if argv else None
    return {first: COMMANDS[first]} if first in COMMANDS else COMMANDS


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser(_commands_for(argv)).parse_args(argv)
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
