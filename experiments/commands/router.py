"""``dpdp router``: a Zenoh router, one per machine of a multi-host run (there is no
zenohd package here; a Python session in router mode is one)."""

from __future__ import annotations

import argparse

from dpdp.protocol.transport import ZenohConfig

from ..processes import router_main

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--listen",
        action="append",
        default=[],
        help="endpoint to listen on (repeatable; default tcp/127.0.0.1:7447; LAN: tcp/0.0.0.0:7447)",
    )
    p.add_argument("--connect", action="append", default=[], help="endpoint of another host's router (repeatable)")
    p.add_argument("--lease-ms", type=int, default=1000, help="transport/link/tx/lease, ms")
    p.add_argument(
        "--zenoh-config",
        help="Zenoh JSON5 config file loaded first (e.g. a host's mutual-TLS config from dpdp certificates)",
    )


def run(args: argparse.Namespace) -> int:
    return router_main(
        ZenohConfig(
            mode="router",
            listen=tuple(args.listen or ["tcp/127.0.0.1:7447"]),
            connect=tuple(args.connect),
            lease_ms=args.lease_ms,
            config_file=args.zenoh_config,
        )
    )
