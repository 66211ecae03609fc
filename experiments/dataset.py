"""The paper's training data: one sample per defender per scenario, from its own view.

Paper, "Expert policy-based data generation": 10,000 scenarios with a team of 5 give
50,000 samples; each sample is the 2m-input spike encoding of one defender's
observation (agents.encoding) with the m-zone labels of the teacher's assignment for
that defender (expert by default, the exact optimum as an option). The first
``n_train`` samples (scenario-major, defender-minor order; 10,000 as in the paper) are
the training split, the rest the test split.

Scenario k is drawn from ``protocol.seeds.stream(seed, SCENARIO, k)``, so the data set
is a pure function of (config, seed): the same seed gives the same bytes, whatever the
number of worker processes.
"""

from __future__ import annotations

import dataclasses
import io
import json
import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Callable, Literal

import numpy as np

from agents.encoding import OBSERVATION_ZONES, EncodingParams, encode_observation, zone_labels
from protocol import schema
from protocol.errors import ConfigError
from protocol.schema import Bounds
from worldsim.expert import expert_plans
from worldsim.optimal import optimal_plans
from worldsim.params import WorldParams
from worldsim.scenario import Scenario, episode_scenario

from .artifacts import default_dataset_path, load_toml
from .progress import Progress
from .provenance import code_version, config_digest

__all__ = ["DatasetConfig", "Dataset", "TEACHERS", "encode_scenario", "generate_dataset", "generate_files",
           "load_dataset", "save_dataset"]

TEACHERS: dict[str, Callable[[Scenario], list[list[int]]]] = {"expert": expert_plans, "optimal": optimal_plans}


@dataclass(frozen=True)
class DatasetConfig:
    """How a data set is made.

    Attributes:
        n_scenarios: scenarios solved by the teacher (paper: 10,000).
        n_train: samples in the training split, taken first (paper: 10,000 of 50,000).
        teacher: "expert" (the paper's) or "optimal" (the exact optimum).
        seed: run seed; scenario k uses stream (seed, SCENARIO, k).
        world: the scenario distribution.
        encoding: the spike encoding.
    """

    n_scenarios: Annotated[int, Bounds(ge=1, le=10_000_000)] = 10_000
    n_train: Annotated[int, Bounds(ge=0)] = 10_000
    teacher: Literal["expert", "optimal"] = "expert"
    seed: Annotated[int, Bounds(ge=0)] = 0
    world: WorldParams = field(default_factory=WorldParams)
    encoding: EncodingParams = field(default_factory=EncodingParams)

    def __post_init__(self) -> None:
        schema.validate(self, error=ConfigError)

    def _check(self) -> None:
        if not self.n_train <= self.n_scenarios * self.world.n_defenders:
            raise ConfigError(f"n_train={self.n_train} must be within 0..{self.n_scenarios * self.world.n_defenders}")

    @classmethod
    def from_dict(cls, data) -> "DatasetConfig":
        return schema.from_doc(cls, data, "dataset")

    @classmethod
    def load(cls, path: str | Path | None, overrides: dict | None = None) -> "DatasetConfig":
        """The ``[dataset]`` table of a TOML file (None: defaults), with non-None ``overrides``."""
        data = {}
        if path:
            doc = load_toml(path)
            unknown = sorted(set(doc) - {"dataset"})
            if unknown:
                raise ConfigError(f"{path}: unknown table(s) {unknown}; expected [dataset]")
            data = dict(doc.get("dataset", {}))
        data.update({k: v for k, v in (overrides or {}).items() if v is not None})
        return cls.from_dict(data)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True, eq=False)
class Dataset:
    """Samples of one observation mode. X: (n, 2m) spike times in ms (NaN silent); Y: (n, m) 0/1."""

    X_train: np.ndarray
    Y_train: np.ndarray
    X_test: np.ndarray
    Y_test: np.ndarray
    meta: dict


def encode_scenario(scenario: Scenario, plans: list[list[int]], m: int, enc: EncodingParams):
    """(X, Y) of every defender of a scenario, in defender order, at t = 0."""
    n = scenario.n_segments
    xs, ys = [], []
    for i, c in enumerate(scenario.defenders.tolist()):
        xs.append(encode_observation(n, m, c, np.delete(scenario.defenders, i), scenario.intruder_segments,
                                     scenario.arrival_times, enc))
        ys.append(zone_labels(c, m, scenario.intruder_segments[np.asarray(plans[i], dtype=np.int64)], n))
    return np.stack(xs), np.stack(ys)


def _chunk(args) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    config, modes, start, stop = args
    teacher = TEACHERS[config.teacher]
    out = {mode: ([], []) for mode in modes}
    for k in range(start, stop):
        sc = episode_scenario(config.world, config.seed, k)
        plans = teacher(sc)
        for mode in modes:
            x, y = encode_scenario(sc, plans, OBSERVATION_ZONES[mode], config.encoding)
            out[mode][0].append(x)
            out[mode][1].append(y)
    return {mode: (np.concatenate(xs), np.concatenate(ys)) for mode, (xs, ys) in out.items()}


def generate_dataset(config: DatasetConfig, modes=("partial", "full"), workers: int = 1,
                     progress: Callable[[int, int], None] | None = None) -> dict[str, Dataset]:
    """Data sets for the given observation modes from one pass over the scenarios."""
    for mode in modes:
        if mode not in OBSERVATION_ZONES:
            raise ConfigError(f"observation mode must be one of {sorted(OBSERVATION_ZONES)}, got {mode!r}")
    chunk = 250
    jobs = [(config, tuple(modes), s, min(s + chunk, config.n_scenarios)) for s in range(0, config.n_scenarios, chunk)]
    parts = []
    if workers > 1:
        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
            for i, part in enumerate(pool.map(_chunk, jobs)):
                parts.append(part)
                if progress:
                    progress(jobs[i][3], config.n_scenarios)
    else:
        for job in jobs:
            parts.append(_chunk(job))
            if progress:
                progress(job[3], config.n_scenarios)
    result = {}
    for mode in modes:
        X = np.concatenate([p[mode][0] for p in parts])
        Y = np.concatenate([p[mode][1] for p in parts])
        meta = {
            "format": "dpdp-dataset/1",
            "observation_mode": mode,
            "zones": OBSERVATION_ZONES[mode],
            "teacher": config.teacher,
            "seed": config.seed,
            "config": config.to_dict(),
            "config_digest": config_digest(config.to_dict()),
            "code_version": code_version(),
            "split": {"train": config.n_train, "test": int(X.shape[0]) - config.n_train},
            "sample_order": "scenario-major, defender-minor; train = first n_train samples",
        }
        n = config.n_train
        result[mode] = Dataset(X[:n], Y[:n], X[n:], Y[n:], meta)
    return result


def save_dataset(ds: Dataset, path: str | Path) -> None:
    """One .npz: X_train, Y_train, X_test, Y_test and the metadata as JSON (byte-stable)."""
    buf = io.BytesIO()
    np.savez_compressed(buf, X_train=ds.X_train, Y_train=ds.Y_train, X_test=ds.X_test, Y_test=ds.Y_test,
                        meta=np.frombuffer(json.dumps(ds.meta, sort_keys=True).encode(), dtype=np.uint8))
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_bytes(buf.getvalue())


def load_dataset(path: str | Path) -> Dataset:
    """Read a data set written by save_dataset; a clear error for anything else."""
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = sorted({"X_train", "Y_train", "X_test", "Y_test", "meta"} - set(z.files))
            if missing:
                raise ConfigError(f"{path}: not a dpdp data set (missing {missing})")
            meta = json.loads(z["meta"].tobytes().decode())
            return Dataset(z["X_train"], z["Y_train"], z["X_test"], z["Y_test"], meta)
    except (OSError, ValueError) as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(f"{path}: cannot read data set: {exc}") from exc


def generate_files(config_path: str | None, overrides: dict, modes, out_dir: str | Path = "data",
                   workers: int = 1) -> list[str]:
    """Generate the data sets of ``modes`` (one pass) and write ``<out_dir>/dataset_<mode>.npz``;
    returns one line per file written plus the timing."""
    import time

    config = DatasetConfig.load(config_path, overrides)
    t0 = time.perf_counter()
    with Progress(config.n_scenarios, "scenarios") as bar:
        sets = generate_dataset(config, modes, workers=workers, progress=lambda d, t: bar.update(d))
    lines = []
    for mode, ds in sets.items():
        path = default_dataset_path(mode, out_dir)
        save_dataset(ds, path)
        lines.append(f"{path}: {ds.X_train.shape[0]} train + {ds.X_test.shape[0]} test samples, "
                     f"{ds.Y_train.shape[1]} zones, teacher {config.teacher}, seed {config.seed}")
    lines.append(f"generated {config.n_scenarios} scenarios in {time.perf_counter() - t0:.1f} s")
    return lines
