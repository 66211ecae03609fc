import hashlib

import numpy as np
import pytest

from dpdp.agents.encoding import encode_zones, segment_channels, zone_labels
from dpdp.experiments.dataset import DatasetConfig, generate_dataset, load_dataset, save_dataset
from dpdp.protocol.errors import ConfigError
from dpdp.worldsim.expert import expert_plans
from dpdp.worldsim.scenario import episode_scenario


def digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_same_seed_same_bytes_and_workers_do_not_matter(tmp_path):
    cfg = DatasetConfig(n_scenarios=30, n_train=50, seed=5)
    a = generate_dataset(cfg, ("partial",), workers=1)["partial"]
    b = generate_dataset(cfg, ("partial",), workers=2)["partial"]
    save_dataset(a, tmp_path / "a.npz")
    save_dataset(b, tmp_path / "b.npz")
    assert digest(tmp_path / "a.npz") == digest(tmp_path / "b.npz")
    c = generate_dataset(DatasetConfig(n_scenarios=30, n_train=50, seed=6), ("partial",))["partial"]
    assert not np.array_equal(np.nan_to_num(a.X_train, nan=-1), np.nan_to_num(c.X_train, nan=-1))


def test_shapes_split_and_samples_match_the_teacher(tmp_path):
    cfg = DatasetConfig(n_scenarios=12, n_train=20, seed=1, replan_s=0.0)  # the paper's t = 0 data
    sets = generate_dataset(cfg)
    p, f = sets["partial"], sets["full"]
    assert p.X_train.shape == (20, 30) and p.X_test.shape == (40, 30)
    assert f.Y_train.shape == (20, 36) and f.Y_test.shape == (40, 36)
    assert p.meta["observation_mode"] == "partial" and f.meta["zones"] == 36
    # sample 7 = scenario 1, defender 2 (scenario-major, defender-minor)
    sc = episode_scenario(cfg.world, 1, 1)
    plans = expert_plans(sc)
    dch, ich = segment_channels(36, sc.defenders, sc.intruder_segments, sc.arrival_times, cfg.encoding)
    c = int(sc.defenders[2])
    np.testing.assert_array_equal(p.X_train[7], encode_zones(c, 15, dch, ich))
    np.testing.assert_array_equal(f.Y_train[7], zone_labels(c, 36, sc.intruder_segments[plans[2]], 36))
    # every sample's own zone has the defender spike at 0
    assert np.all(p.X_train[:, 7] == 0.0) and np.all(f.X_test[:, 18] == 0.0)
    save_dataset(p, tmp_path / "p.npz")
    back = load_dataset(tmp_path / "p.npz")
    np.testing.assert_array_equal(back.Y_test, p.Y_test)
    assert back.meta == p.meta


def test_full_labels_count_every_planned_capture():
    cfg = DatasetConfig(n_scenarios=20, n_train=0, seed=2, replan_s=0.0)
    full = generate_dataset(cfg, ("full",))["full"]
    total = 0
    for k in range(20):
        sc = episode_scenario(cfg.world, 2, k)
        total += sum(map(len, expert_plans(sc)))
    assert int(full.Y_test.sum()) == total


def test_bad_config_and_files(tmp_path):
    with pytest.raises(ConfigError, match="teacher"):
        DatasetConfig(teacher="oracle")
    with pytest.raises(ConfigError, match="unknown key"):
        DatasetConfig.from_dict({"scenarios": 3})
    with pytest.raises(ConfigError, match="n_train=11 exceeds the 10 samples"):
        generate_dataset(DatasetConfig(n_scenarios=2, n_train=11, replan_s=0.0), ("partial",))
    with pytest.raises(ConfigError, match="observation mode"):
        generate_dataset(DatasetConfig(n_scenarios=1, n_train=0), ("half",))
    bad = tmp_path / "x.npz"
    np.savez(bad, X=np.zeros(3))
    with pytest.raises(ConfigError, match="not a dpdp data set"):
        load_dataset(bad)
    (tmp_path / "y.npz").write_bytes(b"garbage")
    with pytest.raises(ConfigError, match="cannot read data set"):
        load_dataset(tmp_path / "y.npz")


def test_generate_config_files(tmp_path, capsys):
    from dpdp.experiments.cli import main

    good = tmp_path / "good.toml"
    good.write_text("[dataset]\nn_scenarios = 3\nn_train = 5\nseed = 4\n[dataset.world]\nn_defenders = 4\n")
    assert (
        main(
            [
                "generate",
                "--config",
                str(good),
                "--out-dir",
                str(tmp_path / "d"),
                "--workers",
                "1",
                "--observation",
                "partial",
            ]
        )
        == 0
    )
    assert "3 scenarios" in capsys.readouterr().out
    for text, message in [
        ("[dataset\n", "not valid TOML"),
        ("[dataset]\nscenarios = 3\n", "unknown key"),
        ("[datasets]\n", "unknown table"),
        ("[dataset.world]\ndefender_speed = 'fast'\n", "dataset.world.defender_speed: expected a number"),
    ]:
        bad = tmp_path / "bad.toml"
        bad.write_text(text)
        assert main(["generate", "--config", str(bad), "--out-dir", str(tmp_path / "d")]) == 2
        assert message in capsys.readouterr().err


def test_rollout_sampling_labels_every_decision_with_the_re_solved_teacher():
    """With replan_s = 1 s the samples of a scenario are its teacher rollout's decisions
    (every 10 ticks while intruders remain), each alive defender once per decision, labelled
    by the expert re-solved from the world's state then; the first five are the t = 0 data."""
    from dpdp.experiments.dataset import scenario_samples
    from dpdp.experiments.rollout import teacher_episode

    t0 = DatasetConfig(n_scenarios=1, n_train=0, seed=4, replan_s=0.0)
    cfg = DatasetConfig(n_scenarios=1, n_train=0, seed=4, replan_s=1.0)
    for k in range(4):
        X, Y = scenario_samples(cfg, "partial", k)
        X0, Y0 = scenario_samples(t0, "partial", k)
        sc = episode_scenario(cfg.world, 4, k)
        success, decided = teacher_episode(sc, cfg.episode_config("partial", k))
        ticks = sorted({d.observation.tick for d in decided})
        assert ticks == list(range(0, 10 * len(ticks), 10)) and len(ticks) >= 6
        assert X.shape == (5 * len(ticks), 30) and len(decided) == X.shape[0]
        np.testing.assert_array_equal(X[:5], X0)
        np.testing.assert_array_equal(Y[:5], Y0)
        d = decided[-1]
        segs = sc.intruder_segments[list(d.plan)]
        np.testing.assert_array_equal(Y[-1], zone_labels(d.observation.own_segment, 15, segs, 36))
        # later decisions see defenders mid-flight and intruders nearer: earlier intruder spikes
        assert np.nanmax(X[-5:, 15:]) < np.nanmax(X0[:, 15:])


def test_t0_rollouts_stop_after_their_one_decision_with_the_same_samples():
    """The paper's data (replan_s = 0, no on-sight): sampling stops after the one decision
    at t = 0 and gives exactly the decisions of the whole rollout."""
    from dpdp.experiments.rollout import teacher_episode

    config = DatasetConfig(n_scenarios=20, n_train=0, replan_s=0.0, replan_on_sight=False)
    for k in range(20):
        sc = episode_scenario(config.world, config.seed, k)
        for mode in ("partial", "full"):
            success, whole = teacher_episode(sc, config.episode_config(mode, k))
            none, sampled = teacher_episode(sc, config.episode_config(mode, k), samples_only=True)
            assert none is None and success is not None
            assert sampled == whole and len(sampled) == len(sc.defenders)
    # re-deciding configs keep flying: more than one decision per defender
    redecide = DatasetConfig(n_scenarios=1, n_train=0)
    sc = episode_scenario(redecide.world, redecide.seed, 0)
    _, sampled = teacher_episode(sc, redecide.episode_config("partial", 0), samples_only=True)
    assert len(sampled) > len(sc.defenders)


def test_local_expert_labels_are_the_local_expert_on_each_rows_own_view():
    """labels = local-expert: the same rollouts (X bitwise the teacher data set's), and every
    label row is the local expert's chain on that row's X, in both observation modes."""
    from dpdp.agents.local_expert import LocalExpert

    teacher = DatasetConfig(n_scenarios=6, n_train=40, seed=3)
    local = DatasetConfig(n_scenarios=6, n_train=40, seed=3, labels="local-expert")
    a, b = generate_dataset(teacher), generate_dataset(local)
    for mode, m in (("partial", 15), ("full", 36)):
        np.testing.assert_array_equal(a[mode].X_train, b[mode].X_train)
        np.testing.assert_array_equal(a[mode].X_test, b[mode].X_test)
        le = LocalExpert(36, m, local.world.defender_speed, local.encoding)
        X = np.concatenate([b[mode].X_train, b[mode].X_test])
        Y = np.concatenate([b[mode].Y_train, b[mode].Y_test])
        assert X.shape[0] > 200
        for x, y in zip(X, Y):
            assert sorted(np.flatnonzero(y).tolist()) == sorted(le.chain(x))
        # the labels differ from the teacher's somewhere (they see less), and only on seen zones
        Ya = np.concatenate([a[mode].Y_train, a[mode].Y_test])
        assert (Ya != Y).any()
        assert not (Y.astype(bool) & np.isnan(X[:, m:])).any()
        assert b[mode].meta["labels"] == "local-expert" and a[mode].meta["labels"] == "teacher"
