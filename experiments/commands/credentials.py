"""``dpdp credentials``: fresh X25519 keys and the roster of one run (for a run across
machines; ``dpdp swarm`` makes its own per run). Copy ``roster.json`` and each process's
own key file to its host and start it with ``--credentials DIR``."""

from __future__ import annotations

import argparse

from dpdp.protocol.errors import ConfigError

from ..credentials import make_credentials

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--run-id", required=True, help="the run these credentials are for")
    p.add_argument("--defenders", type=int, required=True, help="team size N (keys for defenders 0..N-1)")
    p.add_argument("--out", required=True, metavar="DIR", help="directory for roster.json and the key files")


def run(args: argparse.Namespace) -> int:
    if args.defenders < 1:
        raise ConfigError(f"--defenders {args.defenders}: a run needs at least one defender")
    roster = make_credentials(args.out, args.run_id, args.defenders)
    print(
        f"credentials of run {roster.run_id}: world + {len(roster.defenders)} defenders in {args.out} "
        f"(roster.json is public; each *.key belongs on its process's host only)"
    )
    return 0
