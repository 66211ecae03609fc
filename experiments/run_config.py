"""One run's configuration, validated once: ``RunConfig``.

A run is ``episodes`` episodes of one team against scenarios of one seed. Everything the
processes of a run must agree on is here; the launcher (``dpdp swarm``) validates it
once, writes it beside the run as ``run.json``, and every process starts from that file
(``experiments.processes``). Flags of ``dpdp swarm`` / ``dpdp world`` / ``dpdp defender``
are only another way to write it (``experiments.commands._flags``): a new option is one
field here and one flag there.

Sections: ``world`` (the scenario distribution and team size, ``worldsim.params``),
``team`` (what the defenders observe, which network, how they bid), the episode's
decision rules (``timing``, ``tick_s``, ``max_cbba_rounds``, ``replan_s``,
``replan_on_sight``, ``round_s``, ``kills``), ``channel`` (the seeded channel model, ``protocol.channel``),
``clock`` (wall-clock timeouts: never change what the algorithm decides), ``zenoh``
(the session settings shared by every process; each process adds its own endpoints) and
``authenticate`` (every payload sealed with MACs under the process's pairwise keys and
checked against the run's roster, ``protocol.auth``; each process is given its
credentials directory).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec
from msgspec import Meta

from dpdp.agents.defender_core import DecisionSettings, DefenderSettings
from dpdp.agents.encoding import EncodingParams
from dpdp.protocol import keys
from dpdp.protocol.channel import ChannelParams
from dpdp.protocol.errors import ConfigError
from dpdp.protocol.fields import FLOAT_MAX, Params, UInt64, from_doc, to_builtins
from dpdp.protocol.geometry import OBSERVATION_ZONES, check_observation
from dpdp.protocol.transport import DEFAULT_LEASE_MS, ZenohConfig
from dpdp.worldsim.node import WorldSettings
from dpdp.worldsim.params import WorldParams
from dpdp.worldsim.scenario import Scenario, episode_scenario
from dpdp.worldsim.world_core import DEFAULT_REPLAN_ON_SIGHT, DEFAULT_REPLAN_S, EpisodeConfig, episode_config

from .provenance import config_digest

__all__ = ["TeamConfig", "ClockConfig", "RunConfig"]

_Seconds = Annotated[float, Meta(gt=0.0, lt=1e7)]
#: Default timeouts for big teams (wall s per defender) for the join and one lock-step
#: episode: several times what a team of 100 takes on 2 cores (docs/benchmarks.md, Swarm).
JOIN_S_PER_DEFENDER = 1.5
EPISODE_S_PER_DEFENDER = 4.0
#: The default link lease per defender (ms, at least ``DEFAULT_LEASE_MS``): round 0 of a
#: team of 100 on 2 cores starves the sessions past shorter leases, so a team's lease grows
#: with it. A frozen process is seen after about 0.75x the lease; a killed one in a few ms
#: (the kernel closes its sockets).
LEASE_MS_PER_DEFENDER = 100
_Kill = tuple[Annotated[int, Meta(ge=0)], Annotated[float, Meta(ge=0.0, le=FLOAT_MAX)]]


class TeamConfig(Params, frozen=True):
    """The defenders' side.

    observation: "partial" (15 zones) or "full" (36 zones).
    model: MLC-SEFRON file; "" means the shipped model of the observation mode.
    labeller: a plug-in ``module:factory`` or ``path/to/file.py:factory`` that replaces the
        MLC-SEFRON (``experiments.plugins``); "" for none. Every defender process loads it.
    labeller_digest: the digest of the plug-in's source, which every defender checks
        (set by the launcher; "" for a run started by hand: each logs its own).
    decision: how they bid (``agents.defender_core.DecisionSettings``: pipeline,
        confidence, bonus, urgency, alpha, prior); by default the hybrid pipeline.
    labels: where each defender's zone labels come from: "network" (its MLC-SEFRON,
        ``model``) or "local-expert" (the expert solved on its own view,
        ``agents.local_expert``; ``model`` is not read); None: the pipeline's own
        (``label_source``).
    """

    observation: Literal["partial", "full"] = "partial"
    model: Annotated[str, Meta(max_length=4096)] = ""
    labeller: Annotated[str, Meta(max_length=4096)] = ""
    labeller_digest: Annotated[str, Meta(max_length=64)] = ""
    decision: DecisionSettings = msgspec.field(default_factory=lambda: DecisionSettings(pipeline="hybrid"))
    labels: Literal["network", "local-expert"] | None = None

    def __post_init__(self) -> None:
        if self.labels == "local-expert" and self.labeller:
            raise ConfigError("team: labels 'local-expert' and a labeller plug-in both replace the network; choose one")

    @property
    def label_source(self) -> str:
        """``labels``, or when it is None the pipeline's own: the local expert for the hybrid
        pipeline (its fallback under silence must stand alone), the network for the others,
        for a given ``model`` and whenever a labeller plug-in replaces the network."""
        if self.labels is not None:
            return self.labels
        own = self.decision.pipeline == "hybrid" and not (self.labeller or self.model)
        return "local-expert" if own else "network"

    @property
    def zones(self) -> int:
        return OBSERVATION_ZONES[self.observation]

    def defender_settings(self, encoding: EncodingParams = EncodingParams()) -> DefenderSettings:
        return DefenderSettings(zones=self.zones, decision=self.decision, encoding=encoding)


class ClockConfig(Params, frozen=True):
    """Wall-clock behaviour (s of wall time, except ``time_scale``); never changes results.

    time_scale: real-time mode: simulated seconds per wall second.
    join_timeout_s: how long the world and each defender wait for everyone to join (0:
        ``JOIN_S_PER_DEFENDER`` per defender, at least 60 s; ``RunConfig.join_timeout_s``).
    progress_timeout_s: the world aborts an episode after this long without a valid
        defender message while it waits for defenders.
    kill_wait_s: lock-step: how long the world waits for a requested kill to be seen.
    round_deadline_s: lock-step: the world declares lost the defenders an auction waits on
        after this long without a valid defender message, and plays on without them (at
        most half of ``progress_timeout_s``, so that one member never ends the run).
    rehello_after_s: lock-step: a defender whose decision has not moved for this long says
        Hello again (the world may have lost it without its knowing).
    rejoin_grace_s: how long a defender waits for a world whose token went (a partition,
        a world that died) before it exits; a world back in time readmits it.
    wall_timeout_s: the launcher aborts the whole swarm after this long (0: 120 s, the join
        timeout, and per episode ``EPISODE_S_PER_DEFENDER`` per defender, at least 60 s;
        ``RunConfig.wall_timeout_s``).
    """

    time_scale: Annotated[float, Meta(gt=0.0, le=1e6)] = 1.0
    join_timeout_s: Annotated[float, Meta(ge=0.0, lt=1e7)] = 0.0
    progress_timeout_s: _Seconds = 30.0
    kill_wait_s: _Seconds = 10.0
    round_deadline_s: _Seconds = 10.0
    rehello_after_s: _Seconds = 10.0
    rejoin_grace_s: _Seconds = 30.0
    wall_timeout_s: Annotated[float, Meta(ge=0.0, lt=1e7)] = 0.0


class RunConfig(Params, frozen=True):
    """Everything a run's processes agree on (module doc). Units: seconds of simulated
    time unless a name says otherwise."""

    run_id: Annotated[str, Meta(min_length=1, max_length=64)] = "local"
    seed: UInt64 = 0
    episodes: Annotated[int, Meta(ge=1, le=1_000_000)] = 1
    world: WorldParams = msgspec.field(default_factory=WorldParams)
    team: TeamConfig = msgspec.field(default_factory=TeamConfig)
    timing: Literal["lockstep", "realtime"] = "lockstep"
    tick_s: Annotated[float, Meta(gt=0.0, le=1e3)] = 0.1
    max_cbba_rounds: Annotated[int, Meta(ge=1, le=100_000)] = 100
    replan_s: Annotated[float, Meta(ge=0.0, lt=1e6)] = DEFAULT_REPLAN_S
    replan_on_sight: bool = DEFAULT_REPLAN_ON_SIGHT
    round_s: Annotated[float, Meta(ge=0.0, lt=1e6)] = 0.0
    kills: tuple[_Kill, ...] = ()
    channel: ChannelParams = msgspec.field(default_factory=ChannelParams)
    clock: ClockConfig = msgspec.field(default_factory=ClockConfig)
    zenoh: ZenohConfig = msgspec.field(default_factory=ZenohConfig)
    authenticate: bool = True

    def __post_init__(self) -> None:
        try:
            keys.validate_run_id(self.run_id)
        except ValueError as exc:
            raise ConfigError(f"run_id: {exc}") from None
        check_observation(self.team.observation, self.world.n_segments)
        for i, _ in self.kills:
            if i >= self.world.n_defenders:
                raise ConfigError(f"kills: no defender {i} in a team of {self.world.n_defenders}")

    # ------------------------------------------------------------------ documents

    @classmethod
    def from_doc(cls, data: Any, where: str = "") -> "RunConfig":
        """Validate a decoded JSON / TOML document (unknown keys and bad values: ConfigError)."""
        return from_doc(cls, data, where)

    def to_dict(self) -> dict:
        return to_builtins(self)

    @classmethod
    def load(cls, path: str | Path) -> "RunConfig":
        """Read ``run.json`` (or a ``.toml`` file with the same keys)."""
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise ConfigError(f"{path}: cannot read run config: {exc.strerror}") from exc
        if path.suffix == ".toml":
            import tomllib

            try:
                data = tomllib.loads(text)
            except tomllib.TOMLDecodeError as exc:
                raise ConfigError(f"{path}: not valid TOML: {exc}") from exc
        else:
            try:
                data = json.loads(text)
            except json.JSONDecodeError as exc:
                raise ConfigError(f"{path}: not valid JSON: {exc}") from exc
        try:
            return cls.from_doc(data)
        except ConfigError as exc:
            raise ConfigError(f"{path}: {exc}") from None

    def write(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=1) + "\n")

    # ------------------------------------------------------------------ derived

    def digest(self) -> str:
        """Digest of everything every process must agree on: not the wall clock, not the
        Zenoh settings, not where a host keeps the model file or the plug-in (each process
        logs its digest; a plug-in's digest is part of it)."""
        d = self.to_dict()
        del d["clock"], d["zenoh"], d["team"]["model"], d["team"]["labeller"]
        if not d["team"]["labeller_digest"]:
            del d["team"]["labeller_digest"]  # runs without a plug-in keep the digest they always had
        return config_digest(d)

    def episode_config(self, episode: int) -> EpisodeConfig:
        """The world's config of episode ``episode`` (``worldsim.world_core.episode_config``:
        crash faults in episode 0, the killed defenders dead afterwards)."""
        template = EpisodeConfig(
            run_id=self.run_id,
            seed=self.seed,
            episode=0,
            sensing_zones=self.team.zones,
            tick_s=self.tick_s,
            channel=self.channel,
            max_cbba_rounds=self.max_cbba_rounds,
            replan_s=self.replan_s,
            replan_on_sight=self.replan_on_sight,
            round_s=self.round_s,
            timing_mode=self.timing,
            kills=self.kills,
            config_digest=self.digest(),
        )
        return episode_config(template, episode)

    def scenarios(self) -> list[Scenario]:
        """Episode e plays ``episode_scenario(world, seed, e)``, as the in-process studies do."""
        return [episode_scenario(self.world, self.seed, e) for e in range(self.episodes)]

    @property
    def join_timeout_s(self) -> float:
        """The join timeout in use: ``clock.join_timeout_s``, or by default 60 s, or
        ``JOIN_S_PER_DEFENDER`` per defender for a larger team (the launcher starts them
        a few at a time, experiments.swarm.START_WINDOW)."""
        return self.clock.join_timeout_s or max(60.0, JOIN_S_PER_DEFENDER * self.world.n_defenders)

    @property
    def lease_ms(self) -> int:
        """The link lease of the run's sessions: ``zenoh.lease_ms``, or by default
        ``LEASE_MS_PER_DEFENDER`` per defender, at least ``DEFAULT_LEASE_MS`` (1 s up to 10
        defenders, 10 s for 100)."""
        return self.zenoh.lease_ms or max(DEFAULT_LEASE_MS, LEASE_MS_PER_DEFENDER * self.world.n_defenders)

    @property
    def wall_timeout_s(self) -> float:
        """The launcher's limit on the whole swarm: ``clock.wall_timeout_s``, or by default
        120 s plus the join timeout plus, per episode, 60 s or ``EPISODE_S_PER_DEFENDER`` per
        defender, whichever is larger."""
        per_episode = max(60.0, EPISODE_S_PER_DEFENDER * self.world.n_defenders)
        return self.clock.wall_timeout_s or 120.0 + self.join_timeout_s + per_episode * self.episodes

    def world_settings(self, out_dir: str | None = None) -> WorldSettings:
        c = self.clock
        return WorldSettings(
            time_scale=c.time_scale,
            join_timeout_s=self.join_timeout_s,
            progress_timeout_s=c.progress_timeout_s,
            kill_wait_s=c.kill_wait_s,
            round_deadline_s=min(c.round_deadline_s, c.progress_timeout_s / 2),
            out_dir=out_dir,
        )

    def with_zenoh(self, **changes) -> "RunConfig":
        """The same run with some Zenoh session settings of one process changed."""
        return dataclasses.replace(self, zenoh=dataclasses.replace(self.zenoh, **changes))
