"""User labellers as plug-ins: ``--labeller module:factory`` or ``--labeller path/to/file.py:factory``.

A plug-in is a factory, a callable of one argument, the observation mode (``"partial"`` or
``"full"``), that returns a labeller for the m zones of that mode (m = 15 or 36,
``protocol.geometry.OBSERVATION_ZONES``): an object with the methods of
``agents.defender_core.Labeller``, mapping (n, 2m) input spike times (ms; NaN for a
silent input, ``agents.encoding``) to (n, m) zone values:

- ``predict(X)``: 0/1 labels (the paper's pipeline, and ``--confidence hard``);
- ``predict_proba(X)``: confidences in [0, 1] (the priority pipeline's bonus).

It takes the place of the MLC-SEFRON in every DSL column; its inputs use the default
spike encoding (``EncodingParams()``). Every process that runs defenders (a study's
worker, a defender of a swarm) loads the plug-in itself from its spec, so the spec must
name a module every such process can import, or a file at the same path on every host.

``check`` loads a plug-in once, before any process starts: a factory that does not import,
is not callable, raises, returns something that is not a Labeller, or whose outputs on a
probe of real views (``probe``) have the wrong shape, values or range is one
``ConfigError`` line naming what is wrong. The digest of a plug-in is that of its source
file (``experiments.provenance.file_digest``); the run config records it and every
defender refuses a plug-in whose source differs.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import importlib.util
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Callable

import numpy as np

from dpdp.agents.defender_core import Labeller
from dpdp.agents.encoding import EncodingParams, encode_observation
from dpdp.protocol.errors import ConfigError
from dpdp.protocol.geometry import OBSERVATION_ZONES
from dpdp.worldsim.params import WorldParams
from dpdp.worldsim.scenario import episode_scenario

from .provenance import file_digest

if TYPE_CHECKING:
    from .run_config import RunConfig

__all__ = [
    "Plugin",
    "parse",
    "check",
    "labeller",
    "probe",
    "pin",
    "team_labeller",
    "PROBE_SCENARIOS",
    "FILE_MODULE_PREFIX",
]

#: The probe holds every defender's view at t = 0 of this many scenarios of seed 0 (5 views
#: each), and one view in which every input is silent.
PROBE_SCENARIOS = 2
#: Plug-in files are imported as modules of this name prefix (and a digest of their path).
FILE_MODULE_PREFIX = "dpdp_plugin_"
_MODULE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*$")


@dataclass(frozen=True)
class Plugin:
    """A parsed plug-in spec: ``target`` is a module name or an absolute file path (``is_file``),
    ``factory`` the attribute of it to call; ``spec`` is the canonical form (an absolute path
    for a file), which a process on the same host can load whatever its working directory."""

    target: str
    factory: str
    is_file: bool

    @property
    def spec(self) -> str:
        return f"{self.target}:{self.factory}"

    def load_factory(self) -> Callable[[str], object]:
        """Import the module (or execute the file) and return its factory."""
        if self.is_file:
            name = FILE_MODULE_PREFIX + hashlib.sha256(self.target.encode()).hexdigest()[:12]
            module = sys.modules.get(name)
            if module is None:
                loader_spec = importlib.util.spec_from_file_location(name, self.target)
                if loader_spec is None or loader_spec.loader is None:
                    raise ConfigError(f"--labeller {self.spec}: cannot load {self.target} as Python source")
                module = importlib.util.module_from_spec(loader_spec)
                sys.modules[name] = module  # classes of the file pickle and find their module
                try:
                    loader_spec.loader.exec_module(module)
                except BaseException as exc:  # noqa: BLE001 - any failure of the user's file is one line
                    del sys.modules[name]
                    raise ConfigError(f"--labeller {self.spec}: cannot import {self.target} ({_line(exc)})") from None
        else:
            try:
                module = importlib.import_module(self.target)
            except BaseException as exc:  # noqa: BLE001
                raise ConfigError(
                    f"--labeller {self.spec}: cannot import module {self.target!r} ({_line(exc)})"
                ) from None
        factory = getattr(module, self.factory, None)
        if factory is None:
            raise ConfigError(f"--labeller {self.spec}: {self.target} has no attribute {self.factory!r}")
        if not callable(factory):
            raise ConfigError(
                f"--labeller {self.spec}: {self.factory!r} is a {type(factory).__name__}, not a callable factory"
            )
        return factory

    def source(self) -> Path:
        """The file the plug-in's module comes from (its digest is the plug-in's)."""
        if self.is_file:
            return Path(self.target)
        found = importlib.util.find_spec(self.target)
        if found is None or not found.origin or not Path(found.origin).is_file():
            raise ConfigError(f"--labeller {self.spec}: module {self.target!r} has no source file")
        return Path(found.origin)

    def digest(self) -> str:
        return file_digest(self.source())


def _line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def parse(spec: str) -> Plugin:
    """``module:factory`` or ``path/to/file.py:factory`` (a path is resolved to an absolute
    one; it must exist)."""
    target, sep, factory = str(spec).strip().rpartition(":")
    if not sep or not target or not factory.isidentifier():
        raise ConfigError(f"--labeller {spec!r}: expected module:factory or path/to/file.py:factory")
    if target.endswith(".py") or "/" in target or "\\" in target:
        path = Path(target).expanduser().resolve()
        if not path.is_file():
            raise ConfigError(f"--labeller {spec}: no such file {target}")
        return Plugin(str(path), factory, True)
    if not _MODULE.match(target):
        raise ConfigError(f"--labeller {spec}: {target!r} is neither a module name nor a .py file")
    return Plugin(target, factory, False)


def probe(observation: str) -> np.ndarray:
    """Real views of the observation mode: every defender's t = 0 view of the first
    ``PROBE_SCENARIOS`` scenarios of seed 0, then one all-silent view; (n, 2m), NaN silent."""
    m = OBSERVATION_ZONES[observation]
    world, enc = WorldParams(), EncodingParams()
    rows = []
    for k in range(PROBE_SCENARIOS):
        sc = episode_scenario(world, 0, k)
        for i in range(sc.n_defenders):
            others = np.delete(sc.defenders, i)
            rows.append(
                encode_observation(
                    sc.n_segments, m, int(sc.defenders[i]), others, sc.intruder_segments, sc.arrival_times, enc
                )
            )
    rows.append(np.full(2 * m, np.nan))
    return np.stack(rows)


def _check_output(spec: str, method: str, out, n: int, m: int) -> None:
    """One line naming what is wrong with ``method``'s output on the probe, if anything."""
    try:
        y = np.asarray(out, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(
            f"--labeller {spec}: {method} returned {type(out).__name__}, not an array of numbers"
        ) from None
    if y.shape != (n, m):
        raise ConfigError(
            f"--labeller {spec}: {method} on a probe of shape ({n}, {2 * m}) returned shape "
            f"{y.shape}, expected ({n}, {m})"
        )
    if not np.isfinite(y).all():
        raise ConfigError(f"--labeller {spec}: {method} returned non-finite values (NaN or inf)")
    if method == "predict" and not np.isin(y, (0.0, 1.0)).all():
        bad = y[~np.isin(y, (0.0, 1.0))][0]
        raise ConfigError(f"--labeller {spec}: predict returned {bad:g}; labels must be 0 or 1")
    if y.min() < 0.0 or y.max() > 1.0:
        raise ConfigError(f"--labeller {spec}: {method} returned values in [{y.min():g}, {y.max():g}]; expected [0, 1]")


def _build(plugin: Plugin, observation: str) -> Labeller:
    spec = plugin.spec
    factory = plugin.load_factory()
    try:
        made = factory(observation)
    except BaseException as exc:  # noqa: BLE001 - the user's factory: one line
        raise ConfigError(f"--labeller {spec}: {plugin.factory}({observation!r}) raised {_line(exc)}") from None
    if not isinstance(made, Labeller):
        missing = [m for m in ("predict", "predict_proba") if not callable(getattr(made, m, None))]
        raise ConfigError(
            f"--labeller {spec}: {plugin.factory}({observation!r}) returned a {type(made).__name__}, "
            f"not a Labeller (no {' or '.join(missing)} method)"
        )
    X = probe(observation)
    m = OBSERVATION_ZONES[observation]
    for method in ("predict", "predict_proba"):
        try:
            out = getattr(made, method)(X.copy())
        except BaseException as exc:  # noqa: BLE001
            raise ConfigError(
                f"--labeller {spec}: {method} on a probe of shape {X.shape} raised {_line(exc)}"
            ) from None
        _check_output(spec, method, out, X.shape[0], m)
    return made


_LOADED: dict[tuple[str, str], tuple[Labeller, str]] = {}


def check(spec: str, observation: str) -> tuple[Plugin, str]:
    """Load and probe the plug-in of ``spec`` for ``observation`` (module doc); returns the
    parsed plug-in and the digest of its source. Every fault is one ``ConfigError`` line."""
    plugin = parse(spec)
    labeller(plugin.spec, observation)
    return plugin, plugin.digest()


def labeller(spec: str, observation: str, digest: str = "") -> Labeller:
    """The probed labeller of ``spec`` for ``observation``, built once per process; with
    ``digest``, the plug-in's source must have that digest (every process of a run plays
    the same plug-in)."""
    if observation not in OBSERVATION_ZONES:
        raise ConfigError(f"observation mode must be one of {sorted(OBSERVATION_ZONES)}, got {observation!r}")
    plugin = parse(spec)
    key = (plugin.spec, observation)
    if key not in _LOADED:
        _LOADED[key] = (_build(plugin, observation), plugin.digest())
    made, mine = _LOADED[key]
    if digest and digest != mine:
        raise ConfigError(f"--labeller {plugin.spec}: its source has digest {mine}, the run config says {digest}")
    return made


def pin(config: "RunConfig") -> "RunConfig":
    """``config`` with its plug-in labeller (if any) checked (``check``) and recorded as its
    canonical spec and the digest of its source, which every defender then insists on."""
    team = config.team
    if not team.labeller:
        return config
    plugin, digest = check(team.labeller, team.observation)
    if team.labeller_digest and team.labeller_digest != digest:
        raise ConfigError(
            f"--labeller {plugin.spec}: its source has digest {digest}, the run config says {team.labeller_digest}"
        )
    return dataclasses.replace(config, team=dataclasses.replace(team, labeller=plugin.spec, labeller_digest=digest))


def team_labeller(config: "RunConfig") -> tuple[Labeller, str, EncodingParams]:
    """What a defender of ``config`` labels with: the local expert (``labels="local-expert"``,
    ``agents.local_expert``), the plug-in (checked against the recorded digest) or the
    MLC-SEFRON of ``team.model``, with the digest it announces and the spike encoding of its
    inputs."""
    from .artifacts import encoding_of, load_model_for, resolve_model_path

    team = config.team
    if team.label_source == "local-expert":
        from dpdp.agents.local_expert import LocalExpert

        return (
            LocalExpert(config.world.n_segments, team.zones, config.world.defender_speed),
            "local-expert",
            EncodingParams(),
        )
    if team.labeller:
        made = labeller(team.labeller, team.observation, team.labeller_digest)
        return made, parse(team.labeller).digest(), EncodingParams()
    path = resolve_model_path(team.observation, team.model)
    model = load_model_for(team.observation, path, team.decision.needs_calibration)
    return model, file_digest(path), encoding_of(model)
