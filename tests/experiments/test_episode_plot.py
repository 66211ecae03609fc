"""Pictures of episodes, checked through the figures' artists (not pixels), and ``dpdp show``."""

import json
import math

import numpy as np
import pytest
from PIL import Image

from dpdp.experiments.cli import main
from dpdp.experiments.episode_plot import (
    AnimationParams,
    picture_of_plans,
    picture_of_record,
    scenario_pictures,
    space_time_figure,
    top_view_frames,
    wrapped_line,
)
from dpdp.experiments.episode_record import read_episode
from dpdp.experiments.evaluation import SeenLabels
from dpdp.experiments.inprocess import run_episode, run_inprocess
from dpdp.experiments.run_config import RunConfig
from dpdp.protocol.channel import ChannelParams
from dpdp.worldsim.episode import execute_plans
from dpdp.worldsim.expert import expert_plans
from dpdp.worldsim.params import WorldParams
from dpdp.worldsim.scenario import episode_scenario, save_scenario
from dpdp.worldsim.world_core import EpisodeConfig

TAU = 2 * math.pi


def _image(path):
    with Image.open(path) as im:
        return im.format, im.size


def test_a_wrapping_line_is_cut_at_the_edges_never_drawn_across():
    # up through 2 pi at t = 0.5, then back down through 2 pi at t = 2.5
    t, y = wrapped_line([0.0, 1.0, 2.0, 3.0], [TAU - 0.1, TAU + 0.1, TAU + 0.1, TAU - 0.1], 36)
    k = 36 / TAU
    assert np.isnan(y).sum() == 2 and np.isnan(t).sum() == 2
    np.testing.assert_allclose(t[~np.isnan(t)], [0, 0.5, 0.5, 1, 2, 2.5, 2.5, 3])
    np.testing.assert_allclose(y[~np.isnan(y)], [36 - 0.1 * k, 36, 0, 0.1 * k, 0.1 * k, 0, 36, 36 - 0.1 * k])
    # no jump larger than what the defender really moved between two drawn points
    for a, b in ((0, 1), (3, 4), (4, 5), (5, 6), (8, 9)):
        assert abs(y[b] - y[a]) <= 0.2 * k + 1e-9
    # two laps in one step cross two edges; a line that never wraps has no break
    t2, y2 = wrapped_line([0.0, 1.0], [0.1, 2 * TAU + 0.1], 36)
    assert (
        np.isnan(y2).sum() == 2 and t2[1] == pytest.approx(0.5 - 0.1 / (2 * TAU)) and y2[-1] == pytest.approx(0.1 * k)
    )
    assert not np.isnan(wrapped_line([0, 1], [1.0, 2.0], 36)[1]).any()


@pytest.fixture(scope="module")
def lossy():
    sc = episode_scenario(WorldParams(), 1, 0)
    return sc, run_episode(
        sc, SeenLabels(15), EpisodeConfig(seed=1, channel=ChannelParams(loss=0.2), kills=((1, 2.0),))
    )


def _by_gid(ax, gid):
    return [a for a in ax.get_children() if a.get_gid() == gid]


def test_the_diagram_shows_every_defender_intruder_decision_and_loss(lossy):
    sc, r = lossy
    fig = space_time_figure(picture_of_record(r.record, "lossy"))
    ax = fig.axes[0]
    pos = np.array(r.record.positions)
    for i in range(5):
        (line,) = _by_gid(ax, f"defender:{i}")
        t, y = line.get_xdata(), line.get_ydata()
        laps = np.floor(pos[: 21 if i == 1 else None, i] / TAU)
        assert np.isnan(y).sum() == np.abs(np.diff(laps)).sum()  # one break per wrap
        assert np.nanmin(y) >= 0 and np.nanmax(y) <= 36
        assert np.nanmax(t) == pytest.approx(2.0 if i == 1 else 7.5)  # defender 1 was lost at t = 2 s
    assert sum(1 for line in ax.get_lines() if str(line.get_gid()).startswith("defender:")) == 5
    (dots,) = _by_gid(ax, "intruders")
    np.testing.assert_allclose(dots.get_offsets(), np.c_[sc.arrival_times, sc.intruder_segments + 0.5])
    face = dots.get_facecolors()
    captors = {j: i for _, j, i in r.record.captures}
    assert {j for j in range(sc.n_intruders) if face[j][3] > 0} == set(captors)  # filled exactly when captured
    for j, i in captors.items():  # in the captor's colour
        np.testing.assert_allclose(face[j][:3], _by_gid(ax, f"defender:{i}")[0].get_color()[:3])
    (decisions,) = _by_gid(ax, "decisions")
    assert len(decisions.get_segments()) == len(r.record.decision_log) == 9
    (losses,) = _by_gid(ax, "losses")
    assert [s[0][0] for s in losses.get_segments()] == [pytest.approx(2.0)]
    assert "success 72.7 % (24/33 captured)" in ax.get_title()
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels[:5] == [f"defender {i}" for i in range(5)] and "defender lost" in labels
    assert ax.get_xlabel() == "time (s)" and "segment" in ax.get_ylabel()


def test_central_plans_are_drawn_from_their_trajectories():
    sc = episode_scenario(WorldParams(), 1, 3)
    out = execute_plans(sc, expert_plans(sc))
    pic = picture_of_plans(sc, out, "expert")
    assert pic.decisions == (0.0,) and pic.losses == () and pic.success == pytest.approx(out.success)
    assert [c for _, _, c in pic.intruders] == out.captor.tolist()
    for (t, y), tr in zip(pic.lines, out.trajectories):
        ok = ~np.isnan(y)
        assert t[-1] == pytest.approx(sc.arrival_times.max())
        # every drawn point is on the trajectory (wrapped)
        np.testing.assert_allclose(np.mod(y[ok], 36), np.mod(tr.angle_at(t[ok]) * 36 / TAU, 36), atol=1e-9)


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    """An in-process run of the shipped model, 2 short episodes (horizon 2 s), one kill."""
    out = tmp_path_factory.mktemp("runs")
    cfg = RunConfig(
        run_id="short",
        seed=3,
        episodes=2,
        world=WorldParams(horizon=2.0),
        channel=ChannelParams(loss=0.2),
        kills=((2, 1.0),),
    )
    run_inprocess(cfg, out)
    return out / "short"


def test_show_draws_a_run_directory(short_run, tmp_path, capsys):
    png = tmp_path / "e1.png"
    assert main(["show", str(short_run), "--episode", "1", "--out", str(png)]) == 0
    ep = read_episode(short_run, 1)
    assert capsys.readouterr().out.strip() == f"run short, episode 1: success {ep.success:.1f} % -> {png}"
    assert _image(png)[0] == "PNG"
    assert main(["show", str(short_run)]) == 0  # default: beside the records
    assert _image(short_run / "episode_0000.png")[1][0] > 600


def test_the_top_view_animation_has_one_frame_per_tick(short_run, tmp_path):
    gif = tmp_path / "e0.gif"
    assert main(["show", str(short_run), "--out", str(tmp_path / "e0.png"), "--animate", str(gif)]) == 0
    rec = read_episode(short_run, 0).record
    with Image.open(gif) as im:
        assert im.n_frames == len(rec.positions)
    fig, draw = top_view_frames(rec, AnimationParams(sensing_zones=15))
    first, last = draw(0), draw(len(rec.positions) - 1)
    n_int = len(rec.scenario["intruders"])
    # defenders on the perimeter, each with a window of 15 segments (150 degrees) around it
    for (x, y), (a, b) in zip(first["defenders"], first["windows"]):
        assert math.hypot(x, y) == pytest.approx(1.0) and b - a == pytest.approx(150.0)
    assert all(s == "incoming" for *_, s in first["intruders"])
    assert last["defenders"][2] is None  # killed at t = 1 s
    states = [s for *_, s in last["intruders"]]
    assert len(states) == n_int and states.count("captured") == len(rec.captures)
    assert states.count("missed") == len(rec.misses)


def test_bad_run_directory_or_episode_is_one_line_and_exit_2(short_run, tmp_path, capsys):
    def err(*argv):
        assert main(["show", *argv]) == 2
        e = capsys.readouterr().err
        assert e.count("\n") == 1 and e.startswith("dpdp show: error: ")
        return e

    assert "no such run directory" in err(str(tmp_path / "nope"))
    assert "not a run directory" in err(str(tmp_path))
    assert "no episode 7 (the run holds episodes 0..1)" in err(str(short_run), "--episode", "7")
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "episode_0000.json").write_text("{not json")
    assert "not valid JSON" in err(str(bad))
    doc = json.loads((short_run / "episode_0000.json").read_text())
    old = {k: v for k, v in doc.items() if k not in ("positions", "scenario")}  # a record of the earlier format
    (bad / "episode_0000.json").write_text(json.dumps(old))
    assert "missing key(s) ['scenario', 'positions']" in err(str(bad))
    doc["captures"] = doc["captures"][1:]
    (bad / "episode_0000.json").write_text(json.dumps(doc))
    assert "does not match its record_digest" in err(str(bad))
    assert ".gif" in err(str(short_run), "--out", str(tmp_path / "x.png"), "--animate", str(tmp_path / "x.avi"))
    assert "no such directory" in err(str(short_run), "--out", str(tmp_path / "nodir" / "x.png"))
    assert "cannot write the figure" in err(str(short_run), "--out", str(tmp_path / "x.nosuchformat"))


def test_solve_plot_draws_expert_optimum_and_dsl_side_by_side(tmp_path, capsys):
    sc = episode_scenario(WorldParams(), 1, 3)
    f = tmp_path / "s.json"
    save_scenario(sc, f)
    png = tmp_path / "cmp.png"
    assert main(["solve", "--scenario", str(f), "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert f"diagrams -> {png}" in out and "  DSL (partial, in-process): success" in out and _image(png)[0] == "PNG"
    pics = scenario_pictures(sc)
    assert [p.title.split(":")[0] for p in pics] == [
        "expert (t = 0)",
        "exact optimum (t = 0)",
        "DSL (partial, in-process)",
    ]
    assert pics[0].success == pytest.approx(execute_plans(sc, expert_plans(sc)).success)
    assert len(pics[2].decisions) == 8  # the DSL re-decided every second
    assert all(len(p.lines) == 5 and len(p.intruders) == sc.n_intruders for p in pics)
    small = {
        "n_segments": 12,
        "defender_speed": 1.0,
        "defenders": [0, 6],
        "intruders": [{"segment": 2, "arrival_time": 1.0}],
    }
    f.write_text(json.dumps(small))
    assert main(["solve", "--scenario", str(f), "--json", "--plot", str(png)]) == 2
    out = capsys.readouterr()
    assert "covers 15 segments; the scenario has only 12" in out.err and out.out == ""


def test_the_readme_example_redraws_from_its_committed_record():
    ep = read_episode("docs/figures/example-lossy", 0)
    pic = picture_of_record(ep.record, "example")
    assert ep.doc["config"]["channel"]["loss"] == 0.2 and pic.losses == ((3.0, 2),)
    assert pic.success == ep.success == pytest.approx(100 * 24 / 33)
