"""Environments of the d-PDP for multi-agent learning libraries (the ``pettingzoo`` extra).

``perimeter_v0``: the PettingZoo ``ParallelEnv`` (docs/env.md). Importing this package
registers it with PettingZoo's registry when the installed PettingZoo has one, as
``dpdp/perimeter_v0`` (parallel and AEC).
"""

from __future__ import annotations

from . import perimeter_v0

__all__ = ["perimeter_v0", "ENV_ID"]

ENV_ID = "dpdp/perimeter_v0"


def _register() -> None:
    try:
        from pettingzoo.env_registry.registration import aec_registry, parallel_registry, register
    except ImportError:  # a PettingZoo without a registry (before 1.28)
        return
    if ENV_ID not in parallel_registry:
        register("parallel", ENV_ID, entry_point="dpdp.experiments.envs.perimeter_v0:parallel_env")
    if ENV_ID not in aec_registry:
        register("aec", ENV_ID, entry_point="dpdp.experiments.envs.perimeter_v0:env")


_register()
