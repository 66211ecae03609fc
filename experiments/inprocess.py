"""The in-process driver: one episode of WorldCore + DefenderCores in a plain loop.

It calls the same cores in the same protocol order as the Zenoh swarm, and routes every
message through the same codec (each message is encoded and decoded once, and the
decoded message is delivered to each receiver) and the same receiver-side channel model
(inside DefenderCore), so a lock-step swarm episode gives exactly this result for
the same seed, with or without injected faults (tests/swarm/test_swarm_equivalence.py).

Routing: world broadcasts go to every alive defender, observations to their defender,
captures (``ToWatchers``) to nobody (no process of a swarm run subscribes to them),
a defender's peer messages to every other alive defender (receivers decide drops and
delays), its world messages to the world. Deliveries are FIFO; the cores do not depend
on the order. When nothing is in flight the world advances one tick. A ``KillRequest``
of the world (a crash fault of ``EpisodeConfig.kills``) kills that defender at once: it
hears nothing more, and the world is told ``defender_lost``.
"""

from __future__ import annotations

import json
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Sequence

import numpy as np

from dpdp.agents.defender_core import DefenderCore, DefenderSettings, Labeller, PeerOut, WorldOut
from dpdp.protocol.codec import decode, encode
from dpdp.protocol.errors import ConfigError
from dpdp.worldsim.scenario import Scenario
from dpdp.worldsim.world_core import (Broadcast, EpisodeConfig, EpisodeRecord, KillRequest, ToDefender, ToWatchers,
                                 WorldCore, episode_doc)

if TYPE_CHECKING:
    from .run_config import RunConfig

__all__ = ["EpisodeResult", "run_episode", "run_inprocess"]


@dataclass(frozen=True)
class EpisodeResult:
    """Outcome of one episode: success %, captures, the world's record and message counts
    (``ignored``: messages the cores' checks dropped, all reasons; ``rejected_by_reason``:
    the same by reason, world and defenders together); ``doc`` is the episode file the world
    process would write for it (``worldsim.world_core.episode_doc``, without the wall-clock
    measurements)."""

    success: float
    captured: int
    total: int
    record: EpisodeRecord
    messages: int
    dropped: int
    ignored: int
    doc: dict
    rejected_by_reason: dict[str, int] = field(default_factory=dict)


def run_episode(scenario: Scenario, model: Labeller | Sequence[Labeller] | Callable[[WorldCore], Sequence[Labeller]],
                config: EpisodeConfig, settings: DefenderSettings = DefenderSettings(), max_messages: int = 5_000_000,
                delivery_rng: np.random.Generator | None = None) -> EpisodeResult:
    """Run one episode in-process. ``model`` is one network shared by all, one per defender,
    or a function of the world giving one per defender (ablation oracles that read the world).

    ``delivery_rng`` delivers in-flight messages in a random order instead of FIFO, as a
    network may; the result must not change (the cores wait for deterministic sets).
    """
    n = scenario.n_defenders
    world = WorldCore(scenario, config)
    if callable(model) and not hasattr(model, "predict"):
        model = model(world)
    models = list(model) if isinstance(model, (list, tuple)) else [model] * n
    if len(models) != n:
        raise ValueError(f"need {n} models, got {len(models)}")
    defenders = [DefenderCore(i, models[i], settings) for i in range(n)]
    alive = set(range(n))
    # (receiver, message); receiver -1 is the world. Messages to and from the world go first,
    # so its verdict on a round overtakes the rounds the defenders play on meanwhile
    # (agents.defender_core module doc, 3); with ``delivery_rng`` one queue in random order.
    queue: deque[tuple[int, object]] = deque()
    control: deque[tuple[int, object]] = queue if delivery_rng is not None else deque()
    sent = 0

    def from_world(outs) -> None:
        for o in outs:
            if isinstance(o, KillRequest):
                alive.discard(o.defender)
                from_world(world.defender_lost(o.defender))
            elif isinstance(o, ToDefender):
                if o.defender in alive:
                    control.append((o.defender, decode(encode(o.msg))))
            elif isinstance(o, Broadcast):
                msg = decode(encode(o.msg))
                for i in sorted(alive):
                    control.append((i, msg))
            elif isinstance(o, ToWatchers):
                pass  # a capture: no process of the run receives it
            else:  # pragma: no cover - WorldCore returns only these
                raise TypeError(f"unexpected world output {o!r}")

    def from_defender(i: int, outs) -> None:
        for o in outs:
            msg = decode(encode(o.msg))
            if isinstance(o, WorldOut):
                control.append((-1, msg))
            elif isinstance(o, PeerOut):
                for j in sorted(alive):
                    if j != i:
                        queue.append((j, msg))

    from_world(world.start())
    while True:
        while queue or control:
            if delivery_rng is not None and len(queue) > 1:
                queue.rotate(-int(delivery_rng.integers(len(queue))))
            target, msg = (control or queue).popleft()
            sent += 1
            if sent > max_messages:
                raise RuntimeError(f"episode exceeded {max_messages} messages (tick {world.tick})")
            if target < 0:
                from_world(world.handle(msg))
            elif target in alive:
                from_defender(target, defenders[target].handle(msg))
        if world.ended:
            break
        if not world.ready:
            raise RuntimeError(f"deadlock: world waits in phase {world.phase.value!r} at tick {world.tick}, "
                               f"round {world.round}, nothing in flight")
        from_world(world.step())
    return EpisodeResult(
        success=world.success,
        captured=int((world.captor >= 0).sum()),
        total=scenario.n_intruders,
        record=world.record,
        messages=sent,
        dropped=sum(d.dropped for d in defenders),
        ignored=sum(d.ignored for d in defenders) + world.rejections.total,
        doc=episode_doc(world),
        rejected_by_reason=_merged([world.rejections.by_reason()] + [d.rejections.by_reason() for d in defenders]),
    )


def _merged(counts: Sequence[dict[str, int]]) -> dict[str, int]:
    out: dict[str, int] = {}
    for c in counts:
        for k, v in c.items():
            out[k] = out.get(k, 0) + v
    return dict(sorted(out.items()))


def run_inprocess(config: RunConfig, out: str | Path = "runs") -> dict:
    """Run ``config``'s episodes with this driver and write the run directory a swarm run
    writes (``<out>/<run_id>/``: ``run.json``, ``episode_NNNN.json``, ``results.json``,
    ``summary.json``); returns the summary. Lock-step only (real-time results come from
    wall-clock latency, which only the processes have). The episode files equal those of
    the lock-step swarm run of the same config, but for the world process's wall-clock
    measurements (``experiments.episode_record.MEASUREMENTS``)."""
    from .artifacts import team_labeller
    from .episode_record import team_report, write_episodes

    if config.timing != "lockstep":
        raise ConfigError("timing: the in-process driver runs lock-step only; use the swarm for --timing realtime")
    team = config.team
    model, encoding, model_path = team_labeller(team.labels, team.observation, team.model,
                                                team.decision.needs_calibration, config.world.n_segments,
                                                config.world.defender_speed)
    settings = team.defender_settings(encoding)
    run_dir = (Path(out) / config.run_id).resolve()
    run_dir.mkdir(parents=True, exist_ok=True)
    config.write(run_dir / "run.json")
    t0 = time.monotonic()
    docs = []
    for e, sc in enumerate(config.scenarios()):
        t = time.monotonic()
        r = run_episode(sc, model, config.episode_config(e), settings)
        docs.append({**r.doc, "wall_s": time.monotonic() - t})
    write_episodes(run_dir, docs)
    successes = [d["success"] for d in docs]
    summary = {
        "run_id": config.run_id, "out": str(run_dir), "driver": "in-process", "defenders": config.world.n_defenders,
        "episodes": len(docs), "timing": config.timing, "observation": config.team.observation, "seed": config.seed,
        "round_s": config.round_s, "model": str(model_path), "config_digest": config.digest(),
        "success": successes, "mean_success": sum(successes) / len(successes),
        "episode_wall_s": [d["wall_s"] for d in docs], "total_wall_s": time.monotonic() - t0, "join_s": None,
        "record_digests": [d["record_digest"] for d in docs], "kills": [],
        "team": team_report(docs, config.world.n_defenders),
    }
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary
