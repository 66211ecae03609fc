"""An in-memory hub for partition tests: cut and heal sets of endpoints, and hold the three
messages of a readmission (welcome, catch-up start, first observation) to release them in
a chosen order."""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field

from swarm_helpers import scenarios

from dpdp.agents.defender_core import DefenderSettings
from dpdp.agents.mlc_sefron import MLCSefron
from dpdp.agents.node import NodeSettings, run_defender
from dpdp.protocol import keys
from dpdp.protocol.codec import decode
from dpdp.protocol.messages import EpisodeStart, Observation, Welcome
from dpdp.protocol.transport import InMemoryBus, InMemoryHub
from dpdp.worldsim.node import WorldSettings, run_world
from dpdp.worldsim.world_core import EpisodeConfig

#: The kinds of a readmission, as the permutations name them.
KINDS = ("welcome", "catch_up", "observation")


class HoldingHub(InMemoryHub):
    """``hold(bus, me, order)``: from now on keep every welcome of defender ``me``, catch-up
    start and Observation delivered to ``bus`` until one of each kind has come, then hand
    them over kind by kind in ``order`` (each kind's copies in arrival order)."""

    def __init__(self) -> None:
        super().__init__()
        self._hold: tuple | None = None
        self.released: list[str] = []
        self._muted: set[int] = set()

    def mute(self, bus: InMemoryBus) -> None:
        """From now on no publication reaches ``bus`` or leaves it (its tokens still do)."""
        self._muted.add(id(bus))

    def _publish(self, key: str, payload: bytes, publisher) -> None:
        if id(publisher) not in self._muted:
            super()._publish(key, payload, publisher)

    def hold(self, bus: InMemoryBus, me: int, order: tuple[str, ...]) -> None:
        self._hold = (bus, me, order, {k: [] for k in KINDS})

    def _kind(self, me: int, key: str, payload: bytes) -> str | None:
        info = keys.parse_key(key)
        if info.channel not in ("world", "obs"):
            return None
        msg = decode(payload)
        if isinstance(msg, Welcome) and msg.defender_id == me:
            return "welcome"
        if info.channel == "obs" and isinstance(msg, EpisodeStart):
            return "catch_up"
        if info.channel == "obs" and isinstance(msg, Observation):
            return "observation"
        return None

    def _deliver(self, sub, dst, item) -> None:
        if id(dst) in self._muted:
            return
        if self._hold is None or dst is not self._hold[0]:
            return super()._deliver(sub, dst, item)
        bus, me, order, held = self._hold
        kind = self._kind(me, *item)
        if kind is None:
            return super()._deliver(sub, dst, item)
        held[kind].append((sub, item))
        if all(held.values()):
            self._hold = None
            for k in order:
                self.released.append(k)
                for s, it in held[k]:
                    super()._deliver(s, dst, it)


@dataclass
class Team:
    """The endpoints of a run: ``world`` and ``defenders[i]``."""

    hub: InMemoryHub
    world: InMemoryBus
    defenders: list[InMemoryBus]
    events: list[dict] = field(default_factory=list)

    def split(self, cut_off: list[int], both: bool = True, inbound: bool = True) -> None:
        """Cut ``cut_off`` from the rest (the world and the other defenders): both ways, or
        one way only (``inbound``: they stop hearing the rest; else the rest stops hearing
        them)."""
        self._apply(cut_off, both, inbound, self.hub.cut)

    def join(self, cut_off: list[int]) -> None:
        self._apply(cut_off, True, True, self.hub.heal)

    def _apply(self, cut_off, both, inbound, fn) -> None:
        inside = [self.defenders[i] for i in cut_off]
        outside = [self.world] + [b for i, b in enumerate(self.defenders) if i not in cut_off]
        for a in inside:
            for b in outside:
                if both or inbound:
                    fn(b, a)
                if both or not inbound:
                    fn(a, b)


async def run_team(
    hub: InMemoryHub,
    model_path: str,
    n: int,
    episodes: int,
    seed: int,
    run_id: str,
    on_event,
    settings: WorldSettings,
    node: NodeSettings,
) -> tuple[list[dict], list, Team]:
    """World and ``n`` defenders on ``hub``; ``on_event(team, ev)`` sees every world event
    (inside the world's loop). Returns the records, the defenders' stats (None: still
    running 2 s after the world ended) and the team."""
    model = MLCSefron.load(model_path)
    cfg = EpisodeConfig(run_id=run_id, seed=seed)
    team = Team(hub, hub.endpoint(), [hub.endpoint() for _ in range(n)])

    def events(ev: dict) -> None:
        team.events.append(ev)
        on_event(team, ev)

    tasks = [
        asyncio.create_task(run_defender(team.defenders[i], run_id, i, model, DefenderSettings(), node))
        for i in range(n)
    ]
    try:
        recs = await run_world(team.world, run_id, scenarios(n, episodes, seed), cfg, n, settings, events)
        await asyncio.wait(tasks, timeout=2.0)  # a defender that cannot hear the world's Leave stays
        stats = [t.result() if t.done() else None for t in tasks]
    finally:
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        for b in team.defenders + [team.world]:
            await b.close()
    return recs, stats, team
