"""``dpdp show``: an episode of a run directory as a space-time diagram (and a top-view
animation), or as a rerun recording (``--out ep.rrd``, with the extra ``dpdp[viewer]``)."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..episode_record import read_episode

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run_dir", metavar="RUN_DIR", help="a run directory (runs/<run-id>/ of dpdp swarm)")
    p.add_argument("--episode", type=int, default=0, help="episode number (default 0)")
    p.add_argument(
        "--out",
        help="PNG file of the space-time diagram (default RUN_DIR/episode_NNNN.png), or an .rrd "
        "file: a rerun recording of the episode (needs dpdp[viewer]; open it with rerun FILE)",
    )
    p.add_argument(
        "--animate", metavar="FILE", help="also write the top view as an animation (.gif, or .mp4 where ffmpeg exists)"
    )


def run(args: argparse.Namespace) -> int:
    if args.out and Path(args.out).suffix == ".rrd":
        from ..recording import import_rerun, record_episode_file

        import_rerun()  # before reading anything: without the extra, one line and exit 2
        ep = read_episode(args.run_dir, args.episode)
        rows = record_episode_file(ep, args.out)
        print(
            f"run {ep.doc.get('run_id', '?')}, episode {ep.episode}: success {ep.success:.1f} %, "
            f"{len(ep.record.positions)} ticks ({rows} rows) -> {args.out}"
        )
        if not args.animate:
            return 0
    from ..episode_plot import (
        AnimationParams,
        picture_of_record,
        run_head,
        save_figure,
        space_time_figure,
        write_animation,
    )

    ep = read_episode(args.run_dir, args.episode)
    doc = ep.doc
    if not (args.out and Path(args.out).suffix == ".rrd"):
        out = Path(args.out) if args.out else Path(args.run_dir) / f"episode_{ep.episode:04d}.png"
        save_figure(space_time_figure(picture_of_record(ep.record, run_head(doc))), out)
        print(f"run {doc.get('run_id', '?')}, episode {ep.episode}: success {ep.success:.1f} % -> {out}")
    if args.animate:
        zones = int(doc.get("config", {}).get("sensing_zones", AnimationParams().sensing_zones))
        frames = write_animation(ep.record, args.animate, AnimationParams(sensing_zones=zones))
        print(f"top view, {frames} frames -> {args.animate}")
    return 0
