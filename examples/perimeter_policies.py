"""A random policy and the expert in the d-PDP PettingZoo environment (docs/env.md).

Plays scenarios 0..n-1 of a seed with each policy and prints their mean success %:

    python examples/perimeter_policies.py --episodes 10 --seed 1 --level labels

Needs the pettingzoo extra (pip install -e '.[pettingzoo]').
"""

from __future__ import annotations

import argparse

import numpy as np

from dpdp.experiments.envs import perimeter_v0


def play(env, policy: str, seed: int, k: int) -> float:
    """Success % of scenario k of ``seed`` under ``policy`` ("random" or a reference policy)."""
    env.reset(seed=seed, options={"episode": k})
    for agent in env.possible_agents:
        env.action_space(agent).seed(seed * 100_003 + k)  # a reproducible random policy
    info = {}
    while env.agents:
        if policy == "random":
            actions = {a: env.action_space(a).sample() for a in env.agents}
        else:
            actions = env.reference_actions(policy)
        _, _, _, _, infos = env.step(actions)
        info = next(iter(infos.values()))
    return info["success"]


def main(argv: list[str] | None = None) -> dict[str, float]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=10, help="scenarios 0..n-1 of the seed")
    ap.add_argument("--seed", type=int, default=1, help="scenario seed (the studies' evaluation seed is 1)")
    ap.add_argument("--level", choices=perimeter_v0.LEVELS, default="labels", help="action level")
    args = ap.parse_args(argv)
    env = perimeter_v0.parallel_env(level=args.level)
    means = {
        p: float(np.mean([play(env, p, args.seed, k) for k in range(args.episodes)])) for p in ("random", "expert")
    }
    print(
        f"perimeter_v0, {args.level} level, seed {args.seed}, {args.episodes} scenarios: "
        + ", ".join(f"{p} {m:.1f} % success" for p, m in means.items())
    )
    return means


if __name__ == "__main__":
    main()
