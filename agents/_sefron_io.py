"""Model files of the SEFRON heads: one ``.npz`` per model (the only file I/O of the heads).

Layout: ``format`` (FORMAT string), ``kind`` ("mlc_sefron" / "mc_sefron"), ``params_json``
(``SefronParams.to_dict``), ``meta_json`` (the caller's metadata, e.g. observation mode,
dataset digest, code version) and the head's float64/int arrays. Loaded with
``allow_pickle=False``; every mismatch is a ValueError naming the file and the field.
"""

from __future__ import annotations

import json
import os
from typing import Mapping

import numpy as np

from dpdp.agents.sefron import SefronParams

__all__ = ["FORMAT", "save_model", "load_model"]

FORMAT = "dpdp-sefron-model-v1"


def _meta_json(meta: Mapping) -> str:
    if not isinstance(meta, Mapping):
        raise TypeError(f"meta must be a dict, got {type(meta).__name__}")
    try:
        return json.dumps(dict(meta), sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"meta must be JSON-serialisable: {exc}") from exc


def save_model(
    path: str | os.PathLike, kind: str, params: SefronParams, meta: Mapping, arrays: Mapping[str, np.ndarray]
) -> None:
    """Write one .npz at exactly ``path`` (no suffix is added)."""
    payload = {
        "format": np.array(FORMAT),
        "kind": np.array(kind),
        "params_json": np.array(json.dumps(params.to_dict(), sort_keys=True)),
        "meta_json": np.array(_meta_json(meta)),
    }
    for name, arr in arrays.items():
        payload[name] = np.asarray(arr)
    with open(path, "wb") as fh:
        np.savez(fh, **payload)


def load_model(
    path: str | os.PathLike,
    kind: str,
    required: tuple[str, ...],
    expected: Mapping | None,
    optional: tuple[str, ...] = (),
) -> tuple[SefronParams, dict, dict[str, np.ndarray]]:
    """Read a model file written by ``save_model``; check format, kind, arrays and metadata.

    ``expected``: metadata key -> required value; a missing key or different value raises
    ValueError naming the key, the file's value and the expected one. Arrays named in
    ``optional`` are returned when present (files of older versions may lack them).
    """
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: not a readable SEFRON model file ({exc})") from exc
    for key in ("format", "kind", "params_json", "meta_json"):
        if key not in data:
            raise ValueError(f"{path}: not a SEFRON model file (missing {key!r})")
    if str(data["format"]) != FORMAT:
        raise ValueError(f"{path}: model format {str(data['format'])!r}, this code reads {FORMAT!r}")
    if str(data["kind"]) != kind:
        raise ValueError(f"{path}: holds a {str(data['kind'])!r} model, expected a {kind!r} model")
    missing = [k for k in required if k not in data]
    if missing:
        raise ValueError(f"{path}: model file lacks arrays {missing}")
    params = SefronParams.from_dict(json.loads(str(data["params_json"])))
    meta = json.loads(str(data["meta_json"]))
    for key, want in (expected or {}).items():
        if key not in meta:
            raise ValueError(f"{path}: model metadata has no {key!r} (expected {want!r}); keys: {sorted(meta)}")
        if meta[key] != want:
            raise ValueError(f"{path}: model metadata {key!r} is {meta[key]!r}, expected {want!r}")
    return params, meta, {k: data[k] for k in required + tuple(k for k in optional if k in data)}
