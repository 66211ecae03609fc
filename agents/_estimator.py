"""The scikit-learn estimator contract of the SEFRON heads, without scikit-learn.

The heads (``agents.mlc_sefron.MLCSefron``, ``agents.mc_sefron.MCSefron``) follow the
contract of scikit-learn's developer guide ("Rolling your own estimator"):

- ``__init__`` stores its arguments as given, under their own names, and does nothing
  else; they are checked when ``fit`` (or a prediction) uses them.
- ``get_params(deep)`` / ``set_params(**params)`` read and write those arguments, so
  ``sklearn.base.clone``, ``GridSearchCV`` and ``cross_val_score`` can rebuild an
  estimator. The nested ``params__<field>`` names reach the fields of the
  ``SefronParams`` dataclass (``set_params(params__epochs=5)`` replaces ``params`` by a
  copy with that field changed: the dataclass is frozen).
- Fitted state ends in ``_`` and is set by ``fit`` (or ``load``) only.
- ``__sklearn_tags__`` describes the estimator to scikit-learn; it is only ever called
  by scikit-learn, so it imports it then (scikit-learn is an optional dependency: the
  ``sklearn`` extra).

Scikit-learn itself is never imported by this module at import time.
"""

from __future__ import annotations

import dataclasses
import inspect
from typing import Any

import numpy as np

__all__ = ["NotFittedError", "NotCalibratedError", "EstimatorContract"]


class NotFittedError(RuntimeError, ValueError, AttributeError):
    """A prediction before ``fit`` or ``load``.

    A RuntimeError (what the heads always raised), and a ValueError and AttributeError as
    scikit-learn's own ``NotFittedError`` is, so its checks and meta-estimators see the
    error they expect."""


class NotCalibratedError(RuntimeError, AttributeError):
    """``predict_proba`` of a model without a Platt calibration.

    An AttributeError so that ``hasattr(model, "predict_proba")`` is False until the model
    is calibrated (scikit-learn's ``available_if`` convention: tools that need
    probabilities then see a model without them)."""


class EstimatorContract:
    """Mix-in: ``get_params`` / ``set_params`` / ``__repr__`` / ``__sklearn_is_fitted__``
    from the signature of the subclass's ``__init__`` (module doc)."""

    #: name of the fitted attribute whose presence means "fitted"
    _fitted_attr = "weights_"

    @classmethod
    def _param_names(cls) -> list[str]:
        sig = inspect.signature(cls.__init__)
        return sorted(
            p.name
            for p in sig.parameters.values()
            if p.name != "self" and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
        )

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        """The constructor arguments by name; with ``deep`` also ``<arg>__<field>`` for the
        fields of dataclass arguments (the ``SefronParams``)."""
        out: dict[str, Any] = {}
        for name in self._param_names():
            value = getattr(self, name)
            out[name] = value
            if deep and dataclasses.is_dataclass(value) and not isinstance(value, type):
                for f in dataclasses.fields(value):
                    out[f"{name}__{f.name}"] = getattr(value, f.name)
        return out

    def set_params(self, **params: Any) -> "EstimatorContract":
        """Set constructor arguments (and ``<arg>__<field>`` dataclass fields); returns self.

        An unknown name raises ValueError naming it and the valid ones. Values are not
        checked here (``fit`` does)."""
        valid = self._param_names()
        nested: dict[str, dict[str, Any]] = {}
        for key, value in params.items():
            head, sep, sub = key.partition("__")
            if head not in valid:
                raise ValueError(
                    f"Invalid parameter {head!r} for estimator {type(self).__name__}; valid parameters are: {valid}"
                )
            if sep:
                nested.setdefault(head, {})[sub] = value
            else:
                setattr(self, key, value)
        for head, fields in nested.items():
            base = getattr(self, head)
            if not (dataclasses.is_dataclass(base) and not isinstance(base, type)):
                raise ValueError(
                    f"Invalid parameter {head}__{next(iter(fields))}: {head} is not a dataclass ({type(base).__name__})"
                )
            names = {f.name for f in dataclasses.fields(base)}
            unknown = sorted(set(fields) - names)
            if unknown:
                raise ValueError(
                    f"Invalid parameter {head}__{unknown[0]} for estimator {type(self).__name__}; "
                    f"{type(base).__name__} has fields {sorted(names)}"
                )
            setattr(self, head, dataclasses.replace(base, **fields))
        return self

    def __repr__(self) -> str:
        sig = inspect.signature(type(self).__init__)
        shown = []
        for name in self._param_names():
            value, default = getattr(self, name, None), sig.parameters[name].default
            try:
                same = value is default or bool(value == default)
            except Exception:  # noqa: BLE001 - e.g. arrays: show them
                same = False
            if not same:
                shown.append(f"{name}={value!r}")
        return f"{type(self).__name__}({', '.join(shown)})"

    def __sklearn_is_fitted__(self) -> bool:
        return hasattr(self, self._fitted_attr)

    def _check_fitted(self) -> None:
        if not hasattr(self, self._fitted_attr):
            raise NotFittedError(f"{type(self).__name__} is not fitted: call fit() or load() first")

    @property
    def n_features_in_(self) -> int:
        """Inputs seen in ``fit`` (scikit-learn's name for ``n_inputs_``)."""
        if not hasattr(self, "n_inputs_"):
            raise AttributeError(f"{type(self).__name__} is not fitted: no n_features_in_")
        return self.n_inputs_

    def _base_tags(self, *, multi_label: bool):
        """scikit-learn ``Tags`` of a spike-time classifier (NaN = a silent input)."""
        from sklearn.utils import ClassifierTags, InputTags, Tags, TargetTags

        return Tags(
            estimator_type="classifier",
            target_tags=TargetTags(required=True, multi_output=multi_label, single_output=not multi_label),
            classifier_tags=ClassifierTags(multi_class=not multi_label, multi_label=multi_label),
            input_tags=InputTags(allow_nan=True),
        )


def sample_weighted_mean(hits: np.ndarray, sample_weight) -> float:
    """Mean of per-sample 0/1 ``hits``, weighted by ``sample_weight`` (None: equal weights)."""
    hits = np.asarray(hits, dtype=np.float64)
    if sample_weight is None:
        return float(hits.mean())
    w = np.asarray(sample_weight, dtype=np.float64)
    if w.shape != hits.shape:
        raise ValueError(f"sample_weight has shape {w.shape}, expected {hits.shape}")
    return float(np.average(hits, weights=w))
