"""``perimeter_v0``: version 0 of the d-PDP PettingZoo environment (``experiments.envs.perimeter``).

``parallel_env(**kwargs)`` gives the ``ParallelEnv``, ``env(**kwargs)`` its AEC form."""

from .perimeter import ACTIONS, LEVELS, POLICIES, SILENT_MS, PerimeterEnv, env, parallel_env, raw_env

__all__ = ["ACTIONS", "LEVELS", "POLICIES", "SILENT_MS", "PerimeterEnv", "env", "parallel_env", "raw_env"]
