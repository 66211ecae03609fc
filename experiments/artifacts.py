"""Where the project's files live and how they are read: models, data sets, config files.

The one place that knows the default paths (``experiments/models/mlc_sefron_<mode>.npz``,
``data/dataset_<mode>.npz``) and turns a missing or foreign file into one ``ConfigError``
line: ``load_model_for(mode)`` refuses a model trained for the other observation mode.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

from dpdp.agents.encoding import EncodingParams
from dpdp.agents.mlc_sefron import MLCSefron
from dpdp.protocol.errors import ConfigError
from dpdp.protocol.fields import from_doc

__all__ = [
    "MODEL_DIR",
    "default_model_path",
    "resolve_model_path",
    "default_dataset_path",
    "load_model_for",
    "encoding_of",
    "load_toml",
    "LABEL_SOURCES",
]

#: Where a defender's zone labels can come from in a run (its own process: nothing that
#: reads the world): its MLC-SEFRON, or the expert solved on its own view.
LABEL_SOURCES = ("network", "local-expert")

MODEL_DIR = Path(__file__).resolve().parent / "models"


def default_model_path(mode: str) -> Path:
    """The shipped model of an observation mode: experiments/models/mlc_sefron_<mode>.npz."""
    return MODEL_DIR / f"mlc_sefron_{mode}.npz"


def resolve_model_path(mode: str, path: str | Path | None = None) -> Path:
    """``path`` if given (and not empty), else the shipped model of ``mode``."""
    return Path(path) if path else default_model_path(mode)


def default_dataset_path(mode: str, out_dir: str | Path = "data") -> Path:
    """Where ``dpdp generate`` writes the data set of an observation mode."""
    return Path(out_dir) / f"dataset_{mode}.npz"


def load_model_for(mode: str, path: str | Path | None = None, calibrated: bool = False) -> MLCSefron:
    """Load a model (default: the shipped one) and insist that it was trained for ``mode``
    (and, with ``calibrated``, that it carries the calibration its confidences need)."""
    path = resolve_model_path(mode, path)
    if not path.exists():
        raise ConfigError(f"{path}: no {mode}-observation model; run `dpdp train --observation {mode}` first")
    try:
        model = MLCSefron.load(path, expected={"observation_mode": mode})
    except (ValueError, OSError, KeyError) as exc:
        text = str(exc)
        raise ConfigError(text if str(path) in text else f"{path}: {text}") from exc
    if calibrated and model.calibration_ is None:
        raise ConfigError(
            f"{path}: the model carries no calibration, which soft confidences need; "
            f"retrain it with `dpdp train --observation {mode}` or use --confidence hard"
        )
    return model


def encoding_of(model: MLCSefron) -> EncodingParams:
    """The spike encoding a model was trained with (recorded in its file; default if none),
    which the defenders using it must apply."""
    recorded = model.meta_.get("encoding")
    return EncodingParams() if not recorded else from_doc(EncodingParams, recorded, "model encoding")


def load_toml(path: str | Path) -> dict:
    """Read a TOML file; a missing file or a syntax error is a ConfigError naming the file."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from exc
