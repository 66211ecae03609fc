"""A lock-step swarm run and the in-process run of the same config write the same episode
files (but for the world process's wall-clock measurements), so ``dpdp show`` draws the
same picture from either run directory."""

from __future__ import annotations

from swarm_helpers import swarm_run, unique_run_id

from dpdp.experiments.cli import main
from dpdp.experiments.episode_plot import picture_of_record
from dpdp.experiments.episode_record import MEASUREMENTS, read_episode, same_run_part
from dpdp.experiments.inprocess import run_inprocess
from dpdp.experiments.run_config import RunConfig


def test_show_draws_the_same_picture_from_a_swarm_run_and_an_inprocess_run(tiny_models, tmp_path, capsys):
    run_id = unique_run_id("show")
    swarm_dir = tmp_path / "swarm"
    s = swarm_run(
        swarm_dir,
        tiny_models["partial"],
        run_id,
        "--defenders",
        "3",
        "--episodes",
        "2",
        "--seed",
        "4",
        "--loss",
        "0.25",
        "--kill",
        "1@1.5",
    )
    assert (s["episodes_completed"], s["episodes_planned"], s["aborted"], s["defender_failures"]) == (2, 2, None, {})
    config = RunConfig.load(swarm_dir / run_id / "run.json")
    run_inprocess(config, tmp_path / "inprocess")
    for e in range(2):
        a = read_episode(swarm_dir / run_id, e)
        b = read_episode(tmp_path / "inprocess" / run_id, e)
        assert set(MEASUREMENTS) - {"wall_s"} <= set(a.doc)  # the world process measured, the loop did not
        assert same_run_part(a.doc) == same_run_part(b.doc)
        pa, pb = picture_of_record(a.record, "x"), picture_of_record(b.record, "x")
        assert pa.plain() == pb.plain()
        assert len(pa.lines) == 3 and len(pa.intruders) == len(a.record.scenario["intruders"]) > 10
        assert pa.losses == ((1.5, 1),) if e == 0 else pa.losses == ((0.0, 1),)
        for d in (swarm_dir / run_id, tmp_path / "inprocess" / run_id):
            assert main(["show", str(d), "--episode", str(e), "--out", str(tmp_path / f"{d.parent.name}{e}.png")]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split(" -> ")[0] == out[1].split(" -> ")[0]  # same run, episode and success
