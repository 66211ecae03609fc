"""Episode files on disk: the one place that writes and reads ``<run>/episode_NNNN.json``.

A run directory (what ``dpdp swarm`` writes, with or without ``--in-process``) holds
``run.json`` (the ``RunConfig``), one ``episode_NNNN.json`` per episode and
``results.json`` (the list of all of them). An episode file is
``worldsim.world_core.episode_doc`` (run, config, outcome and the ``EpisodeRecord``:
scenario, positions per tick, every decision, capture, miss and loss), plus, from the
world process, wall-clock measurements (``MEASUREMENTS``) that never change what happened.

Reading validates the file (``EpisodeRecord.from_doc``) and checks that the record still
has the digest it was written with; every problem is one ``ConfigError`` line naming the
file: no such directory, no episode files, no such episode, not JSON, a missing or
mistyped key, an edited record.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from dpdp.protocol.errors import ConfigError
from dpdp.worldsim.world_core import EpisodeRecord

__all__ = [
    "MEASUREMENTS",
    "EpisodeFile",
    "episode_path",
    "episode_numbers",
    "read_episode",
    "write_episodes",
    "same_run_part",
    "team_report",
    "team_line",
]

#: Keys of an episode file that are measurements of the world process (wall clock, and
#: what it heard and dropped: garbage, rejected messages): they differ between drivers and
#: between runs; everything else is the same for the same lock-step run.
MEASUREMENTS = (
    "wall_s",
    "lost_at_mono",
    "team_events",
    "garbage",
    "garbage_by_reason",
    "rejected",
    "rejected_by_reason",
    "messages_handled",
    "auction_wall_s",
)


@dataclass(frozen=True)
class EpisodeFile:
    """One episode file read back: where it is, its document and its validated record."""

    path: Path
    doc: dict
    record: EpisodeRecord

    @property
    def episode(self) -> int:
        return int(self.doc.get("episode", 0))

    @property
    def success(self) -> float:
        return float(self.doc["success"])


def episode_path(run_dir: str | Path, episode: int) -> Path:
    return Path(run_dir) / f"episode_{episode:04d}.json"


def episode_numbers(run_dir: str | Path) -> list[int]:
    """The episodes a run directory holds (sorted); ConfigError if it is not a run directory."""
    d = Path(run_dir)
    if not d.is_dir():
        raise ConfigError(f"{d}: no such run directory")
    found = []
    for f in d.glob("episode_*.json"):
        stem = f.stem.removeprefix("episode_")
        if stem.isdigit():
            found.append(int(stem))
    if not found:
        raise ConfigError(f"{d}: not a run directory (no episode_NNNN.json files)")
    return sorted(found)


def read_episode(run_dir: str | Path, episode: int = 0) -> EpisodeFile:
    """Read and validate episode ``episode`` of a run directory (module doc for the errors)."""
    numbers = episode_numbers(run_dir)
    if episode not in numbers:
        held = f"{numbers[0]}..{numbers[-1]}" if numbers == list(range(numbers[0], numbers[-1] + 1)) else str(numbers)
        raise ConfigError(f"{run_dir}: no episode {episode} (the run holds episodes {held})")
    path = episode_path(run_dir, episode)
    try:
        doc = json.loads(path.read_text())
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from exc
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path}: not valid JSON: {exc}") from exc
    if not isinstance(doc, dict):
        raise ConfigError(f"{path}: expected an object, got {type(doc).__name__}")
    record = EpisodeRecord.from_doc(doc, where=str(path))
    if "record_digest" in doc and record.digest() != doc["record_digest"]:
        raise ConfigError(f"{path}: the record does not match its record_digest (edited?)")
    for key in ("success", "episode"):
        if not isinstance(doc.get(key), (int, float)) or isinstance(doc.get(key), bool):
            raise ConfigError(f"{path}: {key}: missing or not a number")
    return EpisodeFile(path, doc, record)


def write_episodes(run_dir: str | Path, docs: list[dict]) -> list[Path]:
    """Write ``episode_NNNN.json`` per document and ``results.json`` (all of them), as the
    world process does; returns the episode files."""
    d = Path(run_dir)
    d.mkdir(parents=True, exist_ok=True)
    paths = []
    for e, doc in enumerate(docs):
        p = episode_path(d, e)
        p.write_text(json.dumps(doc, indent=1))
        paths.append(p)
    (d / "results.json").write_text(json.dumps(docs, indent=1))
    return paths


def same_run_part(doc: dict) -> dict:
    """The document without its ``MEASUREMENTS``: what two drivers of one lock-step run share."""
    return {k: v for k, v in doc.items() if k not in MEASUREMENTS}


def team_report(docs: list[dict], n_defenders: int) -> dict:
    """The team over a run's episode documents: its size at the start and at the end, and
    every loss and rejoin (episode, tick, simulated time s, defender). The world process's
    ``team_events`` say when it lost or readmitted a defender, also between episodes; the
    in-process driver's records (crash faults only) give the same from ``lost`` /
    ``rejoined``. A defender absent from an episode's start because it was lost in an
    earlier one is not lost again."""
    losses, rejoins, down = [], [], set()
    end = list(range(n_defenders))
    for d in docs:
        if "team_events" in d:
            events = [
                (0 if ev["event"] == "lost" else 1, ev["tick"], ev["time_s"], ev["defender"]) for ev in d["team_events"]
            ]
        else:
            events = sorted(
                [(0, t, t * d["tick_s"], i) for t, i in d["lost"]]
                + [(1, t, t * d["tick_s"], i) for t, i in d.get("rejoined", [])],
                key=lambda x: (x[1], x[0], x[3]),
            )
        for kind, t, time_s, i in events:
            ev = {"episode": d["episode"], "tick": t, "time_s": round(time_s, 6), "defender": i}
            if kind == 0 and i not in down:
                down.add(i)
                losses.append(ev)
            elif kind == 1:
                down.discard(i)
                rejoins.append(ev)
        end = d.get("alive_at_end", end)
    return {"start": n_defenders, "end": len(end), "alive_at_end": list(end), "losses": losses, "rejoins": rejoins}


def team_line(team: dict) -> str:
    """One line on the team for a run's last line ("" when nobody was ever lost)."""
    if not team["losses"]:
        return ""
    lost = ", ".join(f"d{x['defender']} (ep {x['episode']}, {x['time_s']:g} s)" for x in team["losses"])
    back = ", ".join(f"d{x['defender']} (ep {x['episode']}, {x['time_s']:g} s)" for x in team["rejoins"])
    head = (
        f"team ENDED WITH {team['end']} OF {team['start']} DEFENDERS"
        if team["end"] < team["start"]
        else f"team whole at the end ({team['end']} of {team['start']})"
    )
    return f"{head}; lost: {lost}" + (f"; rejoined: {back}" if back else "")
