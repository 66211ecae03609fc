"""The in-process driver: one episode of WorldCore + DefenderCores in a plain loop.

It calls the same cores in the same protocol order as the Zenoh swarm and applies the same
receiver-side channel model (inside DefenderCore), so a lock-step swarm episode gives
exactly this result for the same seed, with or without injected faults
(tests/swarm/test_swarm_equivalence.py). A message is validated when it is built (every
message struct is, ``protocol.fields``) and never leaves the process, so the struct
itself is delivered to each receiver: encoding and decoding it would give an equal struct
(the codec's round trip) for twice the validation. ``Episode(codec=True)`` routes every
message through the codec instead, as the swarm does.

numpy's BLAS runs one thread while an episode plays: the network's products are a few
hundred thousand multiply-adds, too small to share, and a second thread only spins on a
core that other work needs (each product's value does not depend on the thread count:
the BLAS splits the output, not the sums). The MLC-SEFRONs predict a decision's
Observations in one call per network (``agents.defender_core.decision_labels``; its rows
are independent, so each defender gets the labels it would compute alone).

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
from threadpoolctl import ThreadpoolController

from dpdp.agents.defender_core import DefenderCore, DefenderSettings, Labeller, PeerOut, WorldOut, decision_labels
from dpdp.agents.mlc_sefron import MLCSefron
from dpdp.protocol.codec import decode, encode
from dpdp.protocol.errors import ConfigError
from dpdp.protocol.messages import Observation
from dpdp.worldsim.scenario import Scenario
from dpdp.worldsim.world_core import (
    Broadcast,
    EpisodeConfig,
    EpisodeRecord,
    KillRequest,
    ToDefender,
    ToWatchers,
    WorldCore,
    episode_doc,
)

if TYPE_CHECKING:
    from .recording import RecordTarget
    from .run_config import RunConfig

__all__ = ["Episode", "EpisodeResult", "run_episode", "run_inprocess"]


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


def run_episode(
    scenario: Scenario,
    model: Labeller | Sequence[Labeller] | Callable[[WorldCore], Sequence[Labeller]],
    config: EpisodeConfig,
    settings: DefenderSettings = DefenderSettings(),
    max_messages: int = 5_000_000,
    delivery_rng: np.random.Generator | None = None,
    observers=None,
) -> EpisodeResult:
    """Run one episode in-process. ``model`` is one network shared by all, one per defender,
    or a function of the world giving one per defender (ablation oracles that read the world).

    ``delivery_rng`` delivers in-flight messages in a random order instead of FIFO, as a
    network may; the result must not change (the cores wait for deterministic sets).
    ``observers``: (world observer, one defender observer per defender), told what the
    nodes' observers are told (``worldsim.node.WorldObserver``, ``agents.node.DefenderObserver``).
    """
    episode = Episode(scenario, model, config, settings, max_messages, delivery_rng, observers)
    episode.run()
    return episode.result()


class Episode:
    """One in-process episode that can pause: ``run(hold)`` routes messages and steps the
    world (module doc) until the episode ends, or until the next message to deliver is
    one ``hold(receiver, message)`` wants held (it stays first in line; ``held`` lists the
    control messages waiting). ``run_episode`` runs it without pauses; the PettingZoo
    environment (``experiments.envs.perimeter``) pauses before each decision's
    Observations to ask its agents for their labels. ``observers``: as ``run_episode``'s.
    ``codec``: encode and decode every message on its way (module doc)."""

    def __init__(
        self,
        scenario: Scenario,
        model: Labeller | Sequence[Labeller] | Callable[[WorldCore], Sequence[Labeller]],
        config: EpisodeConfig,
        settings: DefenderSettings = DefenderSettings(),
        max_messages: int = 5_000_000,
        delivery_rng: np.random.Generator | None = None,
        observers=None,
        codec: bool = False,
    ) -> None:
        n = scenario.n_defenders
        self._wire = (lambda msg: decode(encode(msg))) if codec else (lambda msg: msg)
        self.scenario = scenario
        self.world = world = WorldCore(scenario, config)
        if callable(model) and not hasattr(model, "predict"):
            model = model(world)
        models = list(model) if isinstance(model, (list, tuple)) else [model] * n
        if len(models) != n:
            raise ValueError(f"need {n} models, got {len(models)}")
        self.defenders = [DefenderCore(i, models[i], settings) for i in range(n)]
        self.alive = set(range(n))
        self._order = tuple(range(n))  # sorted(alive): the order receivers are served in
        self.max_messages = max_messages
        self.delivery_rng = delivery_rng
        # (receiver, message); receiver -1 is the world. Messages to and from the world go first,
        # so its verdict on a round overtakes the rounds the defenders play on meanwhile
        # (agents.defender_core module doc, 3); with ``delivery_rng`` one queue in random order.
        self.queue: deque[tuple[int, object]] = deque()
        self.control: deque[tuple[int, object]] = self.queue if delivery_rng is not None else deque()
        self.sent = 0
        # a recording's observers (run_episode); the world's is told once that the episode ended
        self._watch, self._beliefs = observers if observers is not None else (None, None)
        with _blas().limit(limits=1, user_api="blas"):  # the first decision's predictions (module doc)
            self._from_world(world.start())
        if self._watch is not None:
            self._watch.stepped(world)

    @property
    def held(self) -> list[tuple[int, object]]:
        """The control messages waiting to be delivered, in order (receiver, message)."""
        return list(self.control)

    def _from_world(self, outs) -> None:
        control = self.control
        self._predict([o for o in outs if isinstance(o, ToDefender) and isinstance(o.msg, Observation)])
        for o in outs:
            if isinstance(o, KillRequest):
                self.alive.discard(o.defender)
                self._order = tuple(sorted(self.alive))
                self._from_world(self.world.defender_lost(o.defender))
            elif isinstance(o, ToDefender):
                if o.defender in self.alive:
                    control.append((o.defender, self._wire(o.msg)))
            elif isinstance(o, Broadcast):
                msg = self._wire(o.msg)
                for i in self._order:
                    control.append((i, msg))
            elif isinstance(o, ToWatchers):
                pass  # a capture: no process of the run receives it
            else:  # pragma: no cover - WorldCore returns only these
                raise TypeError(f"unexpected world output {o!r}")

    def _predict(self, sent: list[ToDefender]) -> None:
        """One prediction per MLC-SEFRON for the Observations the world just sent (module doc)."""
        by_model: dict[tuple[int, int], list[ToDefender]] = {}
        for o in sent:
            core = self.defenders[o.defender]
            if o.defender in self.alive and isinstance(core.model, MLCSefron):
                by_model.setdefault((id(core.model), id(core.settings)), []).append(o)
        n = self.scenario.n_segments
        for group in by_model.values():
            if len(group) < 2:
                continue
            first = self.defenders[group[0].defender]
            labels = decision_labels(first.model, [o.msg for o in group], n, first.settings)
            for o, row in zip(group, labels):
                self.defenders[o.defender].take_labels(o.msg, row)

    def _from_defender(self, i: int, outs) -> None:
        wire = self._wire
        for o in outs:
            msg = wire(o.msg)
            if isinstance(o, WorldOut):
                self.control.append((-1, msg))
            elif isinstance(o, PeerOut):
                for j in self._order:
                    if j != i:
                        self.queue.append((j, msg))

    def run(self, hold: Callable[[int, object], bool] | None = None) -> bool:
        """Deliver and step until the episode ends (True) or a message ``hold`` wants held
        is next (False)."""
        with _blas().limit(limits=1, user_api="blas"):
            return self._run(hold)

    def _run(self, hold: Callable[[int, object], bool] | None) -> bool:
        world, queue, control, rng = self.world, self.queue, self.control, self.delivery_rng
        while True:
            while queue or control:
                if rng is not None and len(queue) > 1:
                    queue.rotate(-int(rng.integers(len(queue))))
                line = control or queue
                target, msg = line[0]
                if hold is not None and hold(target, msg):
                    return False
                line.popleft()
                self.sent += 1
                if self.sent > self.max_messages:
                    raise RuntimeError(f"episode exceeded {self.max_messages} messages (tick {world.tick})")
                if target < 0:
                    self._from_world(world.handle(msg))
                elif target in self.alive:
                    outs = self.defenders[target].handle(msg)
                    if self._beliefs is not None:
                        self._beliefs[target].handled(self.defenders[target], msg, outs)
                    self._from_defender(target, outs)
            if world.ended:
                if self._watch is not None:
                    self._watch.ended(world)
                    self._watch = None
                return True
            if not world.ready:
                raise RuntimeError(
                    f"deadlock: world waits in phase {world.phase.value!r} at tick {world.tick}, "
                    f"round {world.round}, nothing in flight"
                )
            self._from_world(world.step())
            if self._watch is not None:
                self._watch.stepped(world)

    def result(self) -> EpisodeResult:
        """The outcome (call once ``run`` returned True)."""
        world, defenders, scenario = self.world, self.defenders, self.scenario
        return EpisodeResult(
            success=world.success,
            captured=int((world.captor >= 0).sum()),
            total=scenario.n_intruders,
            record=world.record,
            messages=self.sent,
            dropped=sum(d.dropped for d in defenders),
            ignored=sum(d.ignored for d in defenders) + world.rejections.total,
            doc=episode_doc(world),
            rejected_by_reason=_merged([world.rejections.by_reason()] + [d.rejections.by_reason() for d in defenders]),
        )


_CONTROLLER: list[ThreadpoolController] = []


def _blas() -> ThreadpoolController:
    """This process's thread-pool controller (module doc), made once: it reads the loaded
    libraries."""
    if not _CONTROLLER:
        _CONTROLLER.append(ThreadpoolController())
    return _CONTROLLER[0]


def _merged(counts: Sequence[dict[str, int]]) -> dict[str, int]:
    out: dict[str, int] = {}
    for c in counts:
        for k, v in c.items():
            out[k] = out.get(k, 0) + v
    return dict(sorted(out.items()))


def run_inprocess(config: RunConfig, out: str | Path = "runs", record: RecordTarget | None = None) -> dict:
    """Run ``config``'s episodes with this driver and write the run directory a swarm run
    writes (``<out>/<run_id>/``: ``run.json``, ``episode_NNNN.json``, ``results.json``,
    ``summary.json``); returns the summary. Lock-step only (real-time results come from
    wall-clock latency, which only the processes have). The episode files equal those of
    the lock-step swarm run of the same config, but for the world process's wall-clock
    measurements (``experiments.episode_record.MEASUREMENTS``). ``record``: a rerun
    recording of the world's truth and every defender's belief, as a swarm run records."""
    from .artifacts import resolve_model_path
    from .episode_record import team_report, write_episodes
    from .plugins import pin, team_labeller

    if config.timing != "lockstep":
        raise ConfigError("timing: the in-process driver runs lock-step only; use the swarm for --timing realtime")
    config = pin(config)
    model, _, encoding = team_labeller(config)
    team = config.team
    model_path = team.labeller or (
        "local-expert"
        if team.label_source == "local-expert"
        else resolve_model_path(team.observation, team.model).resolve()
    )
    settings = team.defender_settings(encoding)
    run_dir = (Path(out) / config.run_id).resolve()
    run_dir.mkdir(parents=True, exist_ok=True)
    config.write(run_dir / "run.json")
    recorder, recordings = None, []
    if record is not None:
        from .recording import DefenderRecorder, Recorder, WorldRecorder, episode_part

        recorder = Recorder(record, config.run_id)
    t0 = time.monotonic()
    docs = []
    try:
        for e, sc in enumerate(config.scenarios()):
            t = time.monotonic()
            observers = None
            if recorder is not None:
                observers = (
                    WorldRecorder(recorder, config.max_cbba_rounds),
                    [DefenderRecorder(recorder, i, settings.zones) for i in range(config.world.n_defenders)],
                )
                if record.path:
                    recordings.append(episode_part(record.path, e))
            r = run_episode(sc, model, config.episode_config(e), settings, observers=observers)
            docs.append({**r.doc, "wall_s": time.monotonic() - t})
    finally:
        if recorder is not None:
            recorder.close()
    write_episodes(run_dir, docs)
    successes = [d["success"] for d in docs]
    summary = {
        "run_id": config.run_id,
        "out": str(run_dir),
        "driver": "in-process",
        "defenders": config.world.n_defenders,
        "episodes": len(docs),
        "timing": config.timing,
        "observation": config.team.observation,
        "seed": config.seed,
        "round_s": config.round_s,
        "model": str(model_path),
        "config_digest": config.digest(),
        "success": successes,
        "mean_success": sum(successes) / len(successes),
        "episode_wall_s": [d["wall_s"] for d in docs],
        "total_wall_s": time.monotonic() - t0,
        "join_s": None,
        "record_digests": [d["record_digest"] for d in docs],
        "kills": [],
        "team": team_report(docs, config.world.n_defenders),
        "recordings": recordings,
    }
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary
