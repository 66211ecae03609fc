"""A run's credentials on disk: one X25519 key per process and the roster of public keys.

Layout of a credentials directory (made by ``make_credentials``; ``dpdp swarm`` makes a
fresh one per run under ``runs/<id>/credentials``, ``dpdp credentials`` makes one for a
run across machines)::

    roster.json        {"run_id": ..., "world": <hex>, "defenders": [<hex>, ...]}  (public)
    world.key          the world's private key, 64 hex characters (mode 0600)
    defender_<i>.key   defender i's private key (mode 0600)

A process needs ``roster.json`` and its own key file only: copy just those to its host.
``load_guard`` turns them into the ``protocol.edge.Guard`` of one process. Every problem
(missing file, malformed roster, another run's roster, a key that is not the roster's) is
one ``ConfigError`` naming the file.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from dpdp.protocol.auth import (
    Keyring,
    Member,
    Opener,
    Roster,
    Sealer,
    new_private_key,
    private_bytes,
    private_from_bytes,
    public_bytes,
)
from dpdp.protocol.edge import Guard
from dpdp.protocol.errors import ConfigError

__all__ = ["make_credentials", "load_guard", "key_file"]


def key_file(directory: str | Path, member: Member) -> Path:
    name = "world.key" if member.role == "world" else f"defender_{member.ident}.key"
    return Path(directory) / name


def _write_private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text + "\n")


def make_credentials(directory: str | Path, run_id: str, n_defenders: int) -> Roster:
    """Fresh keys for the world and defenders 0..n-1 of ``run_id`` in ``directory``."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    os.chmod(directory, 0o700)
    members = [Member("world", 0)] + [Member("defender", i) for i in range(n_defenders)]
    private = {m: new_private_key() for m in members}
    try:
        roster = Roster(run_id, public_bytes(private[members[0]]), tuple(public_bytes(private[m]) for m in members[1:]))
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    for m, k in private.items():
        _write_private(key_file(directory, m), private_bytes(k).hex())
    tmp = directory / "roster.json.tmp"
    tmp.write_text(json.dumps(roster.to_doc(), indent=1) + "\n")
    tmp.replace(directory / "roster.json")  # last and atomically: a roster on disk has its keys beside it
    return roster


def load_guard(directory: str | Path, member: Member, run_id: str) -> Guard:
    """The Guard of ``member`` of run ``run_id`` from a credentials directory (module doc).

    Frames are numbered from the wall clock in ns, so a restarted process continues above
    the numbers it used before (``protocol.auth``, replay rule)."""
    directory = Path(directory)
    roster_path = directory / "roster.json"
    try:
        roster = Roster.from_doc(json.loads(roster_path.read_text()))
    except OSError as exc:
        raise ConfigError(f"{roster_path}: cannot read the roster: {exc.strerror}") from None
    except (json.JSONDecodeError, ValueError) as exc:
        raise ConfigError(f"{roster_path}: not a roster: {exc}") from None
    if roster.run_id != run_id:
        raise ConfigError(f"{roster_path}: the roster is of run {roster.run_id!r}, this is run {run_id!r}")
    if not roster.has(member):
        raise ConfigError(f"{roster_path}: {member} is not in the roster ({len(roster.defenders)} defenders)")
    path = key_file(directory, member)
    try:
        key = private_from_bytes(bytes.fromhex(path.read_text().strip()))
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the private key of {member}: {exc.strerror}") from None
    except ValueError as exc:
        raise ConfigError(f"{path}: not a private key: {exc}") from None
    try:
        ring = Keyring.derive(member, key, roster)
    except ValueError:
        raise ConfigError(f"{path}: this key is not the key of {member} in {roster_path}") from None
    return Guard(Sealer(ring, time.time_ns()), Opener(ring))
