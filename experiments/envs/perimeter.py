"""The d-PDP as a PettingZoo ``ParallelEnv`` (docs/env.md): ``perimeter_v0``.

Agents ``defender_0`` .. ``defender_{N-1}`` defend the unit circle against the radial
intruders of one scenario. ``reset(seed, options)`` plays scenario ``k`` of ``seed``
(``worldsim.scenario.episode_scenario``, the one scenario function of every study;
``k = options["episode"]``, default 0; a reset without a seed plays the next ``k`` of the
last seed). Two action levels (``level``):

- ``"labels"`` (default): one step is one decision of the world. Each defender's action
  is its zone labels, ``MultiBinary(m)`` (``actions="binary"``) or confidences
  ``Box(0, 1, (m,))`` (``actions="confidence"``), in place of its MLC-SEFRON's output.
  Inside ``step`` the in-process driver (``experiments.inprocess.Episode``) runs
  everything else exactly as a run does: the defenders' CBBA over the seeded channel
  (loss, latency in rounds, crash faults of the run config), the world's motion and
  captures, until the next decision's Observations (or the end).
- ``"motion"``: one step is one world tick. Each defender's action is ``Discrete(3)``:
  0 anticlockwise, 1 hold, 2 clockwise, at full speed for the tick. No auction runs;
  captures follow the world's capture rule (``worldsim.motion.captors``), observations the
  world's sensing (``worldsim.observation.observe``), crash faults the run config.

Observations: the 2m input spike times of the defender's view (``agents.defender_core.
observation_inputs``: what its MLC-SEFRON is given), ms, with ``SILENT_MS`` in place of
NaN for silent inputs. ``state()``: every defender's angle (rad, [0, 2 pi)), alive
flags, and per segment the earliest live intruder's time to arrival (s; -1 for none).
Reward: +1 to every agent alive at the step per intruder captured in it (shared). A
crashed defender is terminated at the step it dies and never comes back; at the
episode's end every agent is terminated; after ``max_cycles`` steps truncated.

Reference policies (``reference_actions``): ``"expert"`` and ``"optimum"`` (the paper's
expert / the exact optimum re-solved from the world's state, as the studies' ablations
do: they read the world, which no defender can), ``"seen"`` (label 1 for every observed
zone holding an intruder; labels level) and ``"dsl"`` (each defender's MLC-SEFRON on its
observation, the DSL pipeline; labels level). At the motion level the expert and the
optimum give the motion towards the plan's next intruder.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from dpdp.agents.defender_core import observation_inputs
from dpdp.agents.encoding import zone_labels
from dpdp.protocol.errors import ConfigError
from dpdp.protocol.geometry import segment_centre, segment_of_angle, wrap_angle
from dpdp.protocol.messages import Observation
from dpdp.worldsim.episode import success_percent
from dpdp.worldsim.motion import Trajectory, captors, fly_chain
from dpdp.worldsim.observation import live_intruders, observe
from dpdp.worldsim.scenario import Scenario, episode_scenario
from dpdp.worldsim.world_core import EpisodeConfig

from ..artifacts import encoding_of, load_model_for, resolve_model_path
from ..inprocess import Episode
from ..rollout import TEACHERS, teacher_plans
from ..run_config import RunConfig

try:
    import gymnasium
    from gymnasium import spaces
    from pettingzoo import ParallelEnv
    from pettingzoo.utils.conversions import parallel_to_aec
except ImportError as exc:  # pragma: no cover - the extra is not installed
    raise ImportError("the PettingZoo environment needs the pettingzoo extra: pip install 'dpdp[pettingzoo]'") from exc

__all__ = [
    "VERSION",
    "LEVELS",
    "ACTIONS",
    "POLICIES",
    "SILENT_MS",
    "MOTION",
    "PerimeterEnv",
    "env",
    "parallel_env",
    "raw_env",
    "episode_config",
]

VERSION = 0
LEVELS = ("labels", "motion")
ACTIONS = ("binary", "confidence")
POLICIES = ("expert", "optimum", "seen", "dsl")
#: The observation of a silent input, ms: the SEFRON's "did not fire" time T_post (4 ms),
#: past every spike time of the input window [0, 3] ms, so it cannot be mistaken for one.
SILENT_MS = 4.0
#: Motion actions: 0 anticlockwise, 1 hold, 2 clockwise (direction of the angle: +1, 0, -1).
MOTION = {0: 1, 1: 0, 2: -1}
_TEACHER_OF = {"expert": "expert", "optimum": "optimal"}
_FRAME = 320  # rgb_array frame side, pixels
_MODELS: dict[tuple, object] = {}


def episode_config(config: RunConfig, seed: int, k: int) -> EpisodeConfig:
    """The world's config of scenario ``k`` of ``seed`` under ``config``: its channel, decision
    rules and crash faults, in every episode (each reset is a fresh episode)."""
    return EpisodeConfig(
        run_id=config.run_id,
        seed=seed,
        episode=k,
        sensing_zones=config.team.zones,
        tick_s=config.tick_s,
        channel=config.channel,
        max_cbba_rounds=config.max_cbba_rounds,
        replan_s=config.replan_s,
        replan_on_sight=config.replan_on_sight,
        round_s=config.round_s,
        timing_mode="lockstep",
        kills=config.kills,
    )


class _ActionLabeller:
    """A defender's 'network' at the labels level: it answers with the agent's action."""

    def __init__(self, zones: int) -> None:
        self.action = np.zeros(zones)

    def predict(self, X: np.ndarray) -> np.ndarray:
        """0/1 labels: a confidence of at least 0.5 is a 1."""
        return np.repeat((np.asarray(self.action) >= 0.5).astype(np.uint8)[None, :], np.shape(X)[0], 0)

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        return np.repeat(np.asarray(self.action, dtype=np.float64)[None, :], np.shape(X)[0], 0)


class _MotionWorld:
    """The world at the motion level: each tick every alive defender moves as told; the
    world's capture rule, sensing and crash faults (module doc)."""

    def __init__(self, scenario: Scenario, config: EpisodeConfig) -> None:
        self.scenario, self.config = scenario, config
        n = scenario.n_defenders
        self.angles = {i: float(a) for i, a in enumerate(scenario.start_angle_of)}
        self.alive = list(range(n))
        self.tick, self.time = 0, 0.0
        self.resolved = np.zeros(scenario.n_intruders, bool)
        self.captor = np.full(scenario.n_intruders, -1, np.int64)
        self.n_ticks = max(
            1, math.ceil((float(scenario.arrival_times.max()) if scenario.n_intruders else 0.0) / config.tick_s - 1e-9)
        )
        self._kills = sorted((float(t), int(i)) for i, t in config.kills)
        self.ended = False

    def observation(self, i: int) -> Observation:
        return observe(
            self.scenario,
            self.config.sensing_zones,
            self.time,
            self.angles,
            self.alive,
            self.resolved,
            i,
            self.config.episode,
            self.tick,
        )

    def snapshot(self) -> tuple[Scenario, list[int], np.ndarray]:
        """As ``WorldCore.snapshot``: the episode from now on, for a central solver."""
        sc = self.scenario
        live = live_intruders(sc, self.time, self.resolved)
        angles = np.array([self.angles[i] for i in self.alive], dtype=np.float64)
        state = Scenario(
            sc.n_segments,
            sc.defender_speed,
            segment_of_angle(angles, sc.n_segments).astype(np.int64),
            sc.intruder_segments[live],
            sc.arrival_times[live] - self.time,
            start_angles=angles,
        )
        return state, list(self.alive), live

    def step(self, directions: dict[int, int]) -> None:
        """Crash faults due now, then one tick of motion and the captures in (t, t + tick_s]."""
        while self._kills and self._kills[0][0] <= self.time + 1e-12:
            _, i = self._kills.pop(0)
            if i in self.alive:
                self.alive.remove(i)
        sc, t0 = self.scenario, self.time
        t1 = (self.tick + 1) * self.config.tick_s
        traj = {
            i: Trajectory(
                np.array([t0, t1]),
                np.array([self.angles[i], self.angles[i] + directions.get(i, 0) * sc.defender_speed * (t1 - t0)]),
            )
            for i in self.alive
        }
        due = np.flatnonzero(~self.resolved & (sc.arrival_times > t0) & (sc.arrival_times <= t1))
        due = due[np.lexsort((due, sc.arrival_times[due]))]
        at = np.array([traj[i].angle_at(sc.arrival_times[due]) for i in self.alive]).reshape(len(self.alive), due.size)
        who = captors(at, sc.intruder_segments[due], sc.n_segments)
        self.resolved[due] = True
        for j, row in zip(due.tolist(), who.tolist()):
            if row >= 0:
                self.captor[j] = self.alive[row]
        for i in self.alive:
            self.angles[i] = float(traj[i].angles[-1])
        self.tick, self.time = self.tick + 1, t1
        self.ended = self.tick >= self.n_ticks or bool(sc.n_intruders and self.resolved.all())

    @property
    def success(self) -> float:
        return success_percent(int((self.captor >= 0).sum()), self.scenario.n_intruders)

    def angle(self, i: int, t: float) -> float:
        return self.angles[i]


class PerimeterEnv(ParallelEnv):
    """The d-PDP for PettingZoo (module doc; docs/env.md).

    Args:
        config: the run configuration (world and team size, observation mode, channel,
            decision rules, crash faults); lock-step only. Its seed is unused: ``reset``
            takes the seed.
        level: "labels" (one step per decision) or "motion" (one step per world tick).
        actions: labels level: "binary" (``MultiBinary(m)``) or "confidence" (``Box(0, 1, (m,))``).
        max_cycles: steps before every agent is truncated.
        render_mode: None or "rgb_array" (a top view of the circle).
        model: the MLC-SEFRON file of the "dsl" reference policy ("" = the team's model).
    """

    metadata = {
        "name": f"perimeter_v{VERSION}",
        "render_modes": ["rgb_array"],
        "is_parallelizable": True,
        "render_fps": 10,
    }

    def __init__(
        self,
        config: RunConfig | None = None,
        level: str = "labels",
        actions: str = "binary",
        max_cycles: int = 500,
        render_mode: str | None = None,
        model: str = "",
    ) -> None:
        config = RunConfig() if config is None else config
        if not isinstance(config, RunConfig):
            raise ConfigError(f"config must be a RunConfig, got {type(config).__name__}")
        if config.timing != "lockstep":
            raise ConfigError("timing: the environment runs lock-step only")
        if level not in LEVELS:
            raise ConfigError(f"level must be one of {LEVELS}, got {level!r}")
        if actions not in ACTIONS:
            raise ConfigError(f"actions must be one of {ACTIONS}, got {actions!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}"
            )
        if isinstance(max_cycles, bool) or not isinstance(max_cycles, int) or max_cycles < 1:
            raise ConfigError(f"max_cycles must be a positive int, got {max_cycles!r}")
        self.config, self.level, self.actions, self.max_cycles = config, level, actions, max_cycles
        self.render_mode = render_mode
        self.model_path = model
        w = config.world
        self.zones = m = config.team.zones
        self.possible_agents = [f"defender_{i}" for i in range(w.n_defenders)]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        obs_space = spaces.Box(0.0, SILENT_MS, (2 * m,), np.float64)
        if level == "motion":
            act_space = spaces.Discrete(3)
        elif actions == "binary":
            act_space = spaces.MultiBinary(m)
        else:
            act_space = spaces.Box(0.0, 1.0, (m,), np.float64)
        # one space object per agent (PettingZoo: seeding one agent's space must not seed another's)
        self.observation_spaces = {a: _copy_space(obs_space) for a in self.possible_agents}
        self.action_spaces = {a: _copy_space(act_space) for a in self.possible_agents}
        n, s = w.n_defenders, w.n_segments
        low = np.concatenate([np.zeros(2 * n), np.full(s, -1.0)])
        high = np.concatenate([np.full(n, 2 * math.pi), np.ones(n), np.full(s, w.horizon)])
        self.state_space = spaces.Box(low, high, (2 * n + s,), np.float64)
        self._seed: int | None = None
        self._k = -1
        self._world = None

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: str) -> gymnasium.Space:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> gymnasium.Space:
        return self.action_spaces[agent]

    # ------------------------------------------------------------------ the team's network
    @property
    def model(self):
        """The team's MLC-SEFRON (``model`` or the run config's): the "dsl" policy's network,
        and its encoding is the observations' (loaded once per process)."""
        team = self.config.team
        path = resolve_model_path(team.observation, self.model_path or team.model).resolve()
        key = (str(path), team.observation, team.decision.needs_calibration)
        if key not in _MODELS:
            _MODELS[key] = load_model_for(team.observation, path, team.decision.needs_calibration)
        return _MODELS[key]

    # ------------------------------------------------------------------ episode
    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        options = dict(options or {})
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
                raise ConfigError(f"seed must be a non-negative int, got {seed!r}")
            self._seed, self._k = int(seed), -1
        elif self._seed is None:
            self._seed = 0
        k = options.get("episode", self._k + 1)
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 0:
            raise ConfigError(f"options['episode'] must be a non-negative int, got {k!r}")
        self._k = int(k)
        self.scenario = episode_scenario(self.config.world, self._seed, self._k)
        self.episode_config = episode_config(self.config, self._seed, self._k)
        self.settings = self.config.team.defender_settings(encoding_of(self.model))
        self.cycles = 0
        self._last_obs: dict[str, np.ndarray] = {}
        if self.level == "labels":
            self._labellers = [_ActionLabeller(self.zones) for _ in self.possible_agents]
            self._episode = Episode(self.scenario, self._labellers, self.episode_config, self.settings)
            self._world = self._episode.world
            self._decided = -1
            self._episode.run(self._hold)
        else:
            self._world = _MotionWorld(self.scenario, self.episode_config)
        self.agents = [self.possible_agents[i] for i in sorted(self._alive())]
        obs = self._observations()
        return obs, {a: self._info() for a in self.agents}

    def _hold(self, target: int, msg: object) -> bool:
        """Pause before the Observations of a decision the agents have not labelled yet."""
        return target >= 0 and isinstance(msg, Observation) and msg.tick > self._decided

    def _alive(self) -> set[int]:
        return set(self._episode.alive) if self.level == "labels" else set(self._world.alive)

    def _pending(self) -> dict[int, Observation]:
        """Labels level: the Observations of the decision waiting for the agents' labels."""
        if self._world.ended:
            return {}
        return {t: m for t, m in self._episode.held if t >= 0 and isinstance(m, Observation)}

    def _observations(self) -> dict[str, np.ndarray]:
        if self.level == "labels":
            views = self._pending()
        else:
            views = {i: self._world.observation(i) for i in self._world.alive} if not self._world.ended else {}
        out = {}
        for a in self.agents:
            i = self._index[a]
            if i in views:
                x = observation_inputs(views[i], self.scenario.n_segments, self.settings)
                self._last_obs[a] = np.where(np.isnan(x), SILENT_MS, x).astype(np.float64)
            out[a] = self._last_obs.get(a, np.full(2 * self.zones, SILENT_MS))
        return out

    def _info(self) -> dict[str, Any]:
        w = self._world
        return {
            "tick": int(w.tick),
            "time_s": float(w.time),
            "captured": int((w.captor >= 0).sum()),
            "intruders": int(self.scenario.n_intruders),
            "success": float(w.success),
        }

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        if not self.agents:
            raise RuntimeError("step() after the episode ended: call reset()")
        stepping = list(self.agents)
        before = int((self._world.captor >= 0).sum())
        if self.level == "labels":
            pending = self._pending()
            for a in stepping:
                act = actions.get(a)
                self._labellers[self._index[a]].action = self._label_action(a, act)
            self._decided = max((o.tick for o in pending.values()), default=self._decided)
            self._episode.run(self._hold)
        else:
            directions = {}
            for a in stepping:
                act = actions.get(a, 1)
                if not self.action_spaces[a].contains(np.int64(act)):
                    raise ValueError(f"{a}: motion action must be 0, 1 or 2, got {act!r}")
                directions[self._index[a]] = MOTION[int(act)]
            self._world.step(directions)
        self.cycles += 1
        captured = int((self._world.captor >= 0).sum()) - before
        alive = self._alive()
        ended = bool(self._world.ended)
        terminations = {a: ended or self._index[a] not in alive for a in stepping}
        truncations = {a: self.cycles >= self.max_cycles and not terminations[a] for a in stepping}
        rewards = {a: float(captured) for a in stepping}
        obs = self._observations()
        infos = {a: self._info() for a in stepping}
        self.agents = [a for a in stepping if not (terminations[a] or truncations[a])]
        return obs, rewards, terminations, truncations, infos

    def _label_action(self, agent: str, act) -> np.ndarray:
        m = self.zones
        if act is None:
            return np.zeros(m)
        a = np.asarray(act, dtype=np.float64).reshape(-1)
        if a.shape != (m,) or not np.all((a >= 0.0) & (a <= 1.0)):
            raise ValueError(f"{agent}: labels action must be {m} values in [0, 1], got shape {np.shape(act)}")
        if self.actions == "binary" and not np.all((a == 0.0) | (a == 1.0)):
            raise ValueError(f"{agent}: binary labels action must hold only 0 and 1")
        return a

    # ------------------------------------------------------------------ centralised view
    def state(self) -> np.ndarray:
        """Every defender's angle (rad, [0, 2 pi)), alive flags, per segment the earliest
        live intruder's time to arrival (s; -1 for none)."""
        w, sc = self._world, self.scenario
        n, s = sc.n_defenders, sc.n_segments
        alive = self._alive()
        angles = np.array([float(wrap_angle(w.angle(i, w.time))) for i in range(n)])
        flags = np.array([1.0 if i in alive else 0.0 for i in range(n)])
        tta = np.full(s, np.inf)
        live = live_intruders(sc, w.time, w.resolved)
        np.minimum.at(tta, sc.intruder_segments[live], sc.arrival_times[live] - w.time)
        tta[np.isinf(tta)] = -1.0
        return np.concatenate([angles, flags, tta]).astype(np.float64)

    # ------------------------------------------------------------------ reference policies
    def reference_actions(self, policy: str) -> dict[str, Any]:
        """The actions of a reference policy for the agents now (module doc): ``"expert"``,
        ``"optimum"``, ``"seen"`` or ``"dsl"`` (the last two at the labels level)."""
        if policy not in POLICIES:
            raise ConfigError(f"policy must be one of {POLICIES}, got {policy!r}")
        if self.level == "motion":
            if policy not in _TEACHER_OF:
                raise ConfigError(f"policy {policy!r} gives labels; the motion level takes expert or optimum")
            return self._teacher_motion(_TEACHER_OF[policy])
        obs = self._observations()
        out = {}
        if policy in _TEACHER_OF:
            plans = teacher_plans(self._world, _TEACHER_OF[policy]) if self.agents else {}
            sc = self.scenario
            for a in self.agents:
                i = self._index[a]
                segs = sc.intruder_segments[np.asarray(plans.get(i, ()), dtype=np.int64)]
                own = int(segment_of_angle(self._world.angle(i, self._world.time), sc.n_segments))
                out[a] = zone_labels(own, self.zones, segs, sc.n_segments)
        for a in self.agents:
            x = np.where(obs[a] == SILENT_MS, np.nan, obs[a])
            if policy == "seen":
                out[a] = (~np.isnan(x[self.zones :])).astype(np.uint8)
            elif policy == "dsl":
                if self.settings.decision.needs_calibration and self.actions == "confidence":
                    out[a] = np.asarray(self.model.predict_proba(x[None, :])[0], dtype=np.float64)
                else:
                    out[a] = np.asarray(self.model.predict(x[None, :])[0], dtype=np.uint8)
        if self.actions == "binary":
            return {a: np.asarray(v, dtype=np.int8) for a, v in out.items()}
        return {a: np.asarray(v, dtype=np.float64) for a, v in out.items()}

    def _teacher_motion(self, teacher: str) -> dict[str, int]:
        """Motion towards the teacher's plan (re-solved now): the direction the plan's
        trajectory (``worldsim.motion.fly_chain``) takes over the next tick; hold when it
        moves less than half a full-speed tick."""
        w, sc = self._world, self.scenario
        if not self.agents:
            return {}
        state, alive, live = w.snapshot()
        plans = TEACHERS[teacher](state)
        tick = self.episode_config.tick_s
        out = {}
        for row, i in enumerate(alive):
            chain = [int(live[j]) for j in plans[row]]
            chain.sort(key=lambda j: (sc.arrival_times[j], j))
            idx = np.asarray(chain, dtype=np.int64)
            a = w.angle(i, w.time)
            traj = fly_chain(
                a, w.time, sc.intruder_segments[idx], sc.arrival_times[idx], sc.defender_speed, sc.n_segments
            )
            d = float(traj.angle_at(w.time + tick)) - a
            move = 0 if abs(d) < 0.5 * sc.defender_speed * tick else (1 if d > 0 else -1)
            out[self.possible_agents[i]] = {1: 0, 0: 1, -1: 2}[move]
        return out

    # ------------------------------------------------------------------ rendering
    def render(self) -> np.ndarray | None:
        """An RGB frame (uint8, side ``_FRAME``) of the top view: the perimeter and its
        segments, live intruders (red) on their radial paths, defenders (blue; grey once lost)."""
        if self.render_mode is None:
            return None
        if self._world is None:
            raise RuntimeError("render() before reset()")
        return _top_view(self.scenario, self._world, self._alive(), self.config.world.intruder_speed)

    def close(self) -> None:
        self._episode = None


def _copy_space(space: gymnasium.Space) -> gymnasium.Space:
    if isinstance(space, spaces.Discrete):
        return spaces.Discrete(int(space.n))
    if isinstance(space, spaces.MultiBinary):
        return spaces.MultiBinary(space.n)
    return spaces.Box(space.low.copy(), space.high.copy(), space.shape, space.dtype)


def _top_view(sc: Scenario, world, alive: set[int], intruder_speed: float) -> np.ndarray:
    size = _FRAME
    img = np.full((size, size, 3), 255, np.uint8)
    c = (size - 1) / 2.0
    r_max = 1.0 + intruder_speed * float(sc.arrival_times.max() if sc.n_intruders else 0.0)
    scale = 0.95 * c / max(r_max, 1.0)
    yy, xx = np.mgrid[0:size, 0:size]

    def disc(x: float, y: float, radius: float, colour) -> None:
        px, py = c + x * scale, c - y * scale
        img[(xx - px) ** 2 + (yy - py) ** 2 <= radius**2] = colour

    rr = np.hypot(xx - c, yy - c) / scale
    img[np.abs(rr - 1.0) < 1.2 / scale] = (90, 90, 90)  # the perimeter
    for s in range(sc.n_segments):  # segment boundaries
        a = float(segment_centre(s, sc.n_segments)) - math.pi / sc.n_segments
        for f in np.linspace(0.96, 1.04, 5):
            disc(f * math.cos(a), f * math.sin(a), 0.6, (150, 150, 150))
    live = live_intruders(sc, world.time, world.resolved)
    for j in live.tolist():
        a = float(segment_centre(sc.intruder_segments[j], sc.n_segments))
        r = 1.0 + intruder_speed * float(sc.arrival_times[j] - world.time)
        disc(r * math.cos(a), r * math.sin(a), 4.0, (210, 40, 40))
    for i in range(sc.n_defenders):
        a = world.angle(i, world.time)
        disc(math.cos(a), math.sin(a), 6.0, (40, 80, 220) if i in alive else (160, 160, 160))
    return img


def parallel_env(**kwargs) -> PerimeterEnv:
    """A ``PerimeterEnv`` (its arguments by keyword)."""
    return PerimeterEnv(**kwargs)


raw_env = parallel_env


def env(**kwargs):
    """The AEC form (``pettingzoo.utils.conversions.parallel_to_aec``) of ``parallel_env``."""
    return parallel_to_aec(parallel_env(**kwargs))
