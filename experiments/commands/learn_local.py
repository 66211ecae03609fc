"""``dpdp learn-local``: MLC-SEFRONs trained on local-expert labels, measured where it matters
(``experiments.local_learning``)."""

from __future__ import annotations

import argparse
from pathlib import Path

from dpdp.protocol.errors import ConfigError
from dpdp.protocol.geometry import OBSERVATION_ZONES

from ..local_learning import learning_table, train_pooled
from ..report import print_rows, provenance, write_table

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--observation", choices=sorted(OBSERVATION_ZONES), default="partial")
    p.add_argument("--data", required=True, help="a data set of `dpdp generate --labels local-expert`")
    p.add_argument("--model", action="append", default=[], help="an MLC-SEFRON of this mode (repeatable)")
    p.add_argument("--episodes", type=int, default=200, help="evaluation scenarios")
    p.add_argument("--seed", type=int, default=1, help="evaluation seed")
    p.add_argument("--loss", type=float, default=1.0, help="message loss probability")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--out-dir", default="results")
    p.add_argument("--progress", action="store_true")
    p.add_argument(
        "--no-local-expert",
        action="store_true",
        help="skip the local expert's own gate run (its figure on the same scenarios is deterministic)",
    )
    p.add_argument(
        "--decision-bias-ms",
        type=float,
        action="append",
        default=[],
        help="measure every model at this operating point, ms (repeatable; default: the file's)",
    )
    p.add_argument("--no-gate", action="store_true", help="measure the label agreement only (no episodes)")
    p.add_argument(
        "--pool",
        type=int,
        action="append",
        default=[],
        help="also train a PooledMLCSefron with K neurons per class and zone (repeatable)",
    )
    p.add_argument("--pool-n", type=int, default=10_000, help="its training rows (the first N)")
    p.add_argument("--pool-epochs", type=int, default=6)
    p.add_argument("--pool-margin", type=float, default=0.2, help="its T_m, ms")


def run(args: argparse.Namespace) -> int:
    if args.episodes < 1:
        raise ConfigError(f"--episodes must be >= 1, got {args.episodes}")
    if not Path(args.data).exists():
        raise ConfigError(f"{args.data}: no data set; run `dpdp generate --labels local-expert` first")
    pooled = [train_pooled(Path(args.data), k, args.pool_n, args.pool_epochs, args.pool_margin) for k in args.pool]
    tables = learning_table(
        args.observation,
        Path(args.data),
        [Path(m) for m in args.model],
        args.episodes,
        args.seed,
        args.loss,
        args.workers,
        show_progress=args.progress,
        pooled=pooled,
        gate=not args.no_gate,
        local_expert=not args.no_local_expert,
        biases_ms=args.decision_bias_ms,
    )
    for t in tables:
        print_rows(t)
        print("->", ", ".join(str(f) for f in write_table(t, args.out_dir, provenance())))
    return 0
