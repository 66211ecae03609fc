"""The PettingZoo environment of the d-PDP (experiments/envs/perimeter.py, docs/env.md)."""

from __future__ import annotations

import functools
import types
import warnings

import numpy as np
import pytest

pytest.importorskip("pettingzoo")
with warnings.catch_warnings():  # pettingzoo.test imports PettingZoo's classic envs by their deprecated names
    warnings.simplefilter("ignore", DeprecationWarning)
    from pettingzoo.test import max_cycles_test, parallel_api_test, parallel_seed_test, render_test  # noqa: E402
    from pettingzoo.test.state_test import state_test  # noqa: E402
from pettingzoo.utils.conversions import parallel_to_aec  # noqa: E402

from dpdp.experiments.envs import ENV_ID, perimeter_v0  # noqa: E402
from dpdp.experiments.envs.perimeter import SILENT_MS  # noqa: E402
from dpdp.experiments.run_config import RunConfig  # noqa: E402
from dpdp.experiments.studies import StudySettings  # noqa: E402
from dpdp.protocol.channel import ChannelParams  # noqa: E402
from dpdp.protocol.geometry import segment_centre  # noqa: E402
from dpdp.worldsim.params import WorldParams  # noqa: E402
from dpdp.worldsim.scenario import episode_scenario  # noqa: E402

LEVELS = ("labels", "motion")


def run(env, policy, seed: int, k: int) -> tuple[float, float, int]:
    """Play scenario k of seed with a reference policy (or "random"): (success %, summed team reward, steps)."""
    env.reset(seed=seed, options={"episode": k})
    for a in env.possible_agents:
        env.action_space(a).seed(k)
    total, steps, info = 0.0, 0, None
    while env.agents:
        acts = (
            {a: env.action_space(a).sample() for a in env.agents}
            if policy == "random"
            else env.reference_actions(policy)
        )
        _, rew, _, _, infos = env.step(acts)
        total += next(iter(rew.values()))
        info = next(iter(infos.values()))
        steps += 1
    return info["success"], total, steps


# ---------------------------------------------------------------- PettingZoo's own tests


@pytest.mark.parametrize("level", LEVELS)
def test_parallel_api(level):
    parallel_api_test(perimeter_v0.parallel_env(level=level), num_cycles=120)


@pytest.mark.parametrize("level", LEVELS)
def test_parallel_seed(level):
    parallel_seed_test(functools.partial(perimeter_v0.parallel_env, level=level), num_cycles=100)


@pytest.mark.parametrize("level", LEVELS)
def test_max_cycles(level):
    mod = types.SimpleNamespace(
        parallel_env=functools.partial(perimeter_v0.parallel_env, level=level),
        env=functools.partial(perimeter_v0.env, level=level),
    )
    max_cycles_test(mod)


@pytest.mark.parametrize("level", LEVELS)
def test_render_through_parallel_to_aec(level):
    def env_fn(render_mode=None):
        # render_test first builds a "human" env only to read metadata["render_modes"]; this env
        # has no human mode (it is headless), so that one is built without rendering
        mode = None if render_mode == "human" else render_mode
        return parallel_to_aec(perimeter_v0.parallel_env(level=level, render_mode=mode))

    render_test(env_fn)
    e = perimeter_v0.parallel_env(level=level, render_mode="rgb_array")
    e.reset(seed=1)
    frame = e.render()
    assert frame.shape == (320, 320, 3) and frame.dtype == np.uint8
    assert (frame == (40, 80, 220)).all(axis=2).any() and (frame == (210, 40, 40)).all(axis=2).any()


@pytest.mark.parametrize("level", LEVELS)
def test_state(level):
    state_test(perimeter_v0.env(level=level), perimeter_v0.parallel_env(level=level))


def test_registered_with_pettingzoo():
    from pettingzoo.env_registry.registration import make

    e = make("parallel", ENV_ID, level="motion")
    assert e.possible_agents == [f"defender_{i}" for i in range(5)]


# ---------------------------------------------------------------- what the env says


def test_spaces_observations_and_state_at_reset():
    e = perimeter_v0.parallel_env()
    obs, infos = e.reset(seed=3, options={"episode": 2})
    sc = episode_scenario(WorldParams(), 3, 2)
    assert e.observation_space("defender_0").shape == (30,) and e.action_space("defender_0").n == 15
    for a, o in obs.items():
        assert e.observation_space(a).contains(o) and np.isfinite(o).all()
        assert o[7] == 0.0  # the defender channel of its own (central) zone spikes at 0 ms
        assert (o == SILENT_MS).any()
    s = e.state()
    n = sc.n_defenders
    np.testing.assert_allclose(s[:n], [segment_centre(d, 36) for d in sc.defenders], atol=1e-12)
    assert (s[n : 2 * n] == 1).all()
    tta = s[2 * n :]
    assert (tta >= 0).sum() == sc.n_intruders  # one intruder per segment
    np.testing.assert_allclose(tta[sc.intruder_segments], sc.arrival_times, atol=1e-12)
    assert e.state_space.contains(s)
    assert infos["defender_0"] == {"tick": 0, "time_s": 0.0, "captured": 0, "intruders": sc.n_intruders, "success": 0.0}


@pytest.mark.parametrize("level", LEVELS)
def test_team_reward_counts_the_captures(level):
    e = perimeter_v0.parallel_env(level=level)
    success, total, _ = run(e, "expert", 1, 0)
    n = episode_scenario(WorldParams(), 1, 0).n_intruders
    assert total == round(success * n / 100) and total > 0


def test_holding_still_captures_exactly_the_intruders_of_the_start_segments():
    """Motion level, everyone holds: the capture rule gives the intruders whose segment a
    defender starts in, and nothing else (a hand-countable oracle)."""
    e = perimeter_v0.parallel_env(level="motion")
    for k in range(3):
        e.reset(seed=5, options={"episode": k})
        sc = e.scenario
        while e.agents:
            _, _, _, _, infos = e.step({a: 1 for a in e.agents})
        want = np.isin(sc.intruder_segments, sc.defenders).sum()
        assert infos["defender_0"]["captured"] == want


def test_expert_motion_beats_random_motion():
    e = perimeter_v0.parallel_env(level="motion")
    expert = np.mean([run(e, "expert", 1, k)[0] for k in range(3)])
    rand = np.mean([run(e, "random", 1, k)[0] for k in range(3)])
    e.reset(seed=1)
    assert expert > rand + 20  # random motion drifts off the arrivals; the expert flies to its plan


@pytest.mark.parametrize("level", LEVELS)
def test_a_crashed_defender_is_terminated_for_good(level):
    e = perimeter_v0.parallel_env(level=level, config=RunConfig(kills=((1, 2.0),)))
    e.reset(seed=1)
    gone_at = None
    while e.agents:
        before = list(e.agents)
        acts = e.reference_actions("expert")
        _, _, term, _, infos = e.step(acts)
        if gone_at is None and term.get("defender_1"):
            gone_at = infos["defender_1"]["time_s"]
            assert not any(term[a] for a in before if a != "defender_1")
        if gone_at is not None:
            assert "defender_1" not in e.agents
    assert gone_at is not None and 2.0 <= gone_at <= 3.0 + 1e-9  # it dies at the first tick at or after 2 s
    assert e.state()[6] == 0.0 and e.state()[5] == 1.0  # alive flags of defenders 1 and 0


def test_bad_arguments_and_actions_are_one_clear_error():
    from dpdp.protocol.errors import ConfigError

    with pytest.raises(ConfigError, match="level must be one of"):
        perimeter_v0.parallel_env(level="torque")
    with pytest.raises(ConfigError, match="render_mode"):
        perimeter_v0.parallel_env(render_mode="human")
    e = perimeter_v0.parallel_env()
    e.reset(seed=0)
    with pytest.raises(ValueError, match="defender_0: labels action must be 15 values"):
        e.step({"defender_0": np.ones(3)})
    with pytest.raises(ConfigError, match="motion level takes expert or optimum"):
        perimeter_v0.parallel_env(level="motion").reference_actions("dsl")


# ---------------------------------------------------------------- the same success as the studies


def _table1_dsl(mode: str, n: int) -> np.ndarray:
    """Per-scenario success of ``dpdp table1``'s DSL column (the study's own cell)."""
    s = StudySettings(episodes=n, seed=1)
    return s.successes({"dsl": s.dsl(mode)})["dsl"]


def _env_dsl(mode: str, n: int, config: RunConfig | None = None) -> np.ndarray:
    config = config or RunConfig(team=dict_team(mode))
    e = perimeter_v0.parallel_env(config=config, actions="confidence")
    return np.array([run(e, "dsl", 1, k)[0] for k in range(n)])


def dict_team(mode: str):
    """The team of table1's DSL column: the priority pipeline on MLC-SEFRON confidences."""
    from dpdp.agents.defender_core import DecisionSettings
    from dpdp.experiments.run_config import TeamConfig

    return TeamConfig(observation=mode, decision=DecisionSettings(pipeline="priority"))


def test_dsl_policy_gives_table1s_dsl_success():
    """Same cores, same scenarios, same path: the per-scenario success is equal exactly."""
    np.testing.assert_array_equal(_env_dsl("partial", 10), _table1_dsl("partial", 10))


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["partial", "full"])
def test_dsl_policy_gives_table1s_dsl_success_on_50(mode):
    np.testing.assert_array_equal(_env_dsl(mode, 50), _table1_dsl(mode, 50))


def test_dsl_policy_over_a_lossy_channel_equals_the_lossy_study():
    from dpdp.experiments.evaluation import PolicySpec, success_of

    s = StudySettings(episodes=3, seed=1)
    want = success_of(PolicySpec("dsl", "partial", s.model("partial"), loss=0.3), 3, seed=1)
    got = _env_dsl("partial", 3, RunConfig(team=dict_team("partial"), channel=ChannelParams(loss=0.3)))
    np.testing.assert_array_equal(got, want)


def test_the_example_prints_random_and_expert_success(capsys):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "examples" / "perimeter_policies.py"
    spec = importlib.util.spec_from_file_location("perimeter_policies", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    means = mod.main(["--episodes", "2", "--seed", "1", "--level", "motion"])
    out = capsys.readouterr().out
    assert out.startswith("perimeter_v0, motion level, seed 1, 2 scenarios: random ")
    assert f"expert {means['expert']:.1f} % success" in out and means["expert"] > means["random"]


def test_dsl_policy_with_latency_and_a_crash_equals_the_in_process_run():
    """The run config's channel (loss, delays in rounds) and crash faults act inside step as
    in the in-process driver: the same episodes, decision for decision."""
    from dpdp.experiments.envs.perimeter import episode_config
    from dpdp.experiments.inprocess import run_episode

    config = RunConfig(channel=ChannelParams(loss=0.2, latency_kind="uniform", latency_rounds=2), kills=((2, 1.5),))
    e = perimeter_v0.parallel_env(config=config, actions="confidence")
    for k in range(2):
        success, _, steps = run(e, "dsl", 1, k)
        ref = run_episode(e.scenario, e.model, episode_config(config, 1, k), e.settings)
        assert success == ref.success
        assert steps == len(ref.record.decision_log)  # one step per decision
        assert (ref.record.lost[0][1], ref.record.lost[0][0]) == (2, 15)  # defender 2 dies at tick 15 (1.5 s)
