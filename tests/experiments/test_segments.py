"""``--segments``: teams larger than the paper's 36 get a larger circle, every defender
starts in its own segment, and a team that does not fit (or a full-observation network on
another circle) is one clear line and exit 2, never silently shared segments."""

import pytest

from dpdp.experiments.cli import build_parser, main
from dpdp.experiments.commands._flags import run_config_from_args
from dpdp.experiments.evaluation import PolicySpec, SeenLabels, success_of
from dpdp.experiments.inprocess import run_episode
from dpdp.experiments.run_config import ClockConfig, RunConfig
from dpdp.protocol.errors import ConfigError
from dpdp.worldsim.params import WorldParams


def config_of(*flags):
    return run_config_from_args(build_parser().parse_args(["swarm", "--run-id", "t-seg", *flags]))


def test_segments_72_defenders_40_run_in_process_each_in_its_own_segment():
    cfg = config_of(
        "--segments", "72", "--defenders", "40", "--episodes", "3", "--replan-s", "0", "--no-replan-on-sight"
    )
    assert (cfg.world.n_segments, cfg.world.n_defenders, cfg.world.distinct_defender_segments) == (72, 40, True)
    scenarios = cfg.scenarios()
    for sc in scenarios:
        assert sc.n_segments == 72 and len(set(sc.defenders.tolist())) == 40
        assert sc.defenders.min() >= 0 and sc.defenders.max() < 72
    r = run_episode(scenarios[0], SeenLabels(cfg.team.zones), cfg.episode_config(0), cfg.team.defender_settings())
    assert r.total == scenarios[0].n_intruders > 0
    # the success is the captured share, and every capture is by one of the 40 defenders
    assert r.success == pytest.approx(100.0 * r.captured / r.total, abs=1e-9)
    assert len(r.record.captures) == r.captured > 0
    assert all(0 <= i < 40 for _, _, i in r.record.captures)
    assert len(r.record.tick_digests) > 0
    # the centralised expert on the same 72-segment world (the studies' road)
    assert success_of(PolicySpec("expert"), 2, seed=cfg.seed, world=cfg.world).shape == (2,)


def test_a_team_larger_than_the_circle_is_an_error_not_shared_segments():
    with pytest.raises(ConfigError, match="40 defenders do not fit in 36 segments.*needs --segments 40"):
        config_of("--defenders", "40")
    with pytest.raises(ConfigError, match="do not fit in 36 segments"):
        WorldParams().for_team(37)
    assert WorldParams(n_segments=40).for_team(40).distinct_defender_segments


@pytest.mark.parametrize(
    "argv, message",
    [
        (["swarm", "--defenders", "40"], "world.n_defenders: 40 defenders do not fit in 36 segments"),
        (["swarm", "--segments", "2"], "world.n_segments: must be >= 3, got 2"),
        (["swarm", "--segments", "72", "--defenders", "73"], "73 defenders do not fit in 72 segments"),
        (["swarm", "--segments", "72", "--observation", "full"], "full observation is 36 zones .* not the 72 segments"),
        (["swarm", "--segments", "10"], "partial observation sees 15 zones, more than the 10 segments"),
        (["world", "--segments", "72", "--defenders", "80", "--run-id", "x"], "80 defenders do not fit in 72"),
        (["defender", "--id", "0", "--segments", "0", "--run-id", "x"], "n_segments: must be >= 3"),
        (["table1", "--segments", "72", "--episodes", "1"], "full observation is 36 zones .* not the 72 segments"),
        (["scalability", "--teams", "5,40", "--episodes", "1"], "40 defenders do not fit in 36 segments"),
        (["faults", "--segments", "-1", "--episodes", "1"], "n_segments: must be >= 3, got -1"),
        (["generate", "--segments", "72", "--scenarios", "1"], "full observation is 36 zones"),
        (["calibrate", "--defenders", "40", "--scenarios", "1"], "40 defenders do not fit in 36 segments"),
    ],
)
def test_bad_segments_are_one_line_and_exit_2(argv, message, capsys, tmp_path):
    out = ["--out-dir", str(tmp_path)] if argv[0] in ("table1", "scalability", "faults", "generate") else []
    assert main([*argv, *out]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"dpdp {argv[0]}: error: ")
    assert __import__("re").search(message, err), err


def test_scalability_on_a_larger_circle_has_nan_full_columns(tmp_path):
    assert (
        main(
            [
                "scalability",
                "--segments",
                "40",
                "--teams",
                "3",
                "--episodes",
                "1",
                "--workers",
                "1",
                "--out-dir",
                str(tmp_path),
            ]
        )
        == 0
    )
    lines = (tmp_path / "scalability.csv").read_text().splitlines()
    row = lines[2].split(",")
    # success, then all-captured %, of expert, optimum, DSL and all seen partial, DSL and all seen full
    assert row[0] == "3" and row[5:7] == ["nan", "nan"] and all(v != "nan" for v in row[1:5])
    assert row[11:] == ["nan", "nan"] and all(v != "nan" for v in row[7:11])


def test_default_timeouts_grow_with_the_team_and_explicit_ones_stand():
    """A team of 100 joins a few defenders at a time (experiments.swarm.START_WINDOW): the
    default join and wall timeouts scale with it (run_config.JOIN_S_PER_DEFENDER,
    EPISODE_S_PER_DEFENDER); small teams keep 60 s; an explicit value is used as given."""
    small = RunConfig(world=WorldParams().for_team(5))
    assert small.join_timeout_s == 60.0 and small.wall_timeout_s == 120.0 + 60.0 + 60.0
    big = RunConfig(episodes=2, world=WorldParams(n_segments=100).for_team(100))
    assert big.join_timeout_s == 150.0 and big.wall_timeout_s == 120.0 + 150.0 + 2 * 400.0
    fixed = RunConfig(
        world=WorldParams(n_segments=100).for_team(100), clock=ClockConfig(join_timeout_s=7.0, wall_timeout_s=9.0)
    )
    assert fixed.join_timeout_s == 7.0 and fixed.wall_timeout_s == 9.0
    assert fixed.world_settings().join_timeout_s == 7.0
