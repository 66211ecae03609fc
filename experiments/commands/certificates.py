"""``dpdp certificates``: a CA and one mutual-TLS certificate per host, with a Zenoh config
per host, for a run across machines (see ``experiments.certificates``)."""

from __future__ import annotations

import argparse

from ..certificates import make_certificates, parse_host

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, metavar="DIR", help="directory for ca.pem and <host>.{pem,key,json5}")
    p.add_argument(
        "--host",
        action="append",
        required=True,
        metavar="NAME[=ADDR,...]",
        help="a host and the addresses it is reached at (repeatable), e.g. a=10.0.0.1",
    )


def run(args: argparse.Namespace) -> int:
    hosts = [parse_host(h) for h in args.host]
    make_certificates(args.out, hosts)
    print(
        f"certificates in {args.out}: ca.pem (every host), and for each of "
        f"{', '.join(h.name for h in hosts)}: <host>.pem, <host>.key (that host only), <host>.json5 "
        f"(--zenoh-config of every process on that host)"
    )
    return 0
