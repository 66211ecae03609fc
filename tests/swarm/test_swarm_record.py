"""``dpdp swarm --record``: every process of a lock-step swarm records (the world its truth,
each defender its belief, all with the run's recording id) and the launcher merges their
files into one recording; the in-process driver records the same truth. Read back with
rerun's own loader and dataframe API."""

from __future__ import annotations

import pytest
from swarm_helpers import swarm_run, unique_run_id

from dpdp.experiments.episode_record import read_episode
from dpdp.experiments.inprocess import run_inprocess
from dpdp.experiments.recording import RecordTarget, recording_id
from dpdp.experiments.run_config import RunConfig

rr = pytest.importorskip("rerun")
pytest.importorskip("datafusion")

BELIEF = ("view", "view/neighbours", "view/self", "confidence", "cbba/bundle", "cbba/bundle_size", "cbba/path", "plan")


def _store(path):
    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    return reader.recordings(), reader.stream().collect()


def _rows(store, entity: str, index: str = "tick"):
    return store.reader(index=index, contents=entity).to_arrow_table().to_pylist()


def _texts(path, entity: str) -> list[str]:
    from rerun.chunk import RrdReader

    out = []
    for chunk in RrdReader(str(path)).stream():
        if chunk.entity_path == entity:
            batch = chunk.to_record_batch()
            col = [n for n in batch.schema.names if n.endswith("TextLog:text")][0]
            out += [t for row in batch.column(col).to_pylist() if row for t in row]
    return out


def _plan_of(text: str) -> tuple[int, int]:
    """(tick, rounds played) of a plan row: "tick K: plan after round R: [...]"."""
    head = text.split(":")
    return int(head[0].split()[1]), int(head[1].split()[-1]) + 1


def test_a_recorded_swarm_holds_the_truth_and_every_defenders_belief(tiny_models, tmp_path):
    run_id = unique_run_id("record")
    out = tmp_path / "ep.rrd"
    s = swarm_run(
        tmp_path / "swarm",
        tiny_models["partial"],
        run_id,
        "--defenders",
        "3",
        "--seed",
        "4",
        "--loss",
        "0.25",
        "--record",
        str(out),
    )
    assert s["recordings"] == [str(out)]
    parts = sorted(p.name for p in (tmp_path / "swarm" / run_id / "recording").iterdir())
    assert parts == ["defender_0.rrd", "defender_1.rrd", "defender_2.rrd", "world.rrd"]
    stores, store = _store(out)
    assert [(e.application_id, e.recording_id) for e in stores] == [("dpdp", recording_id(run_id, 0))]
    entities = {line.split()[0] for line in store.summary().splitlines()}
    for i in range(3):
        assert {f"/defenders/{i}/{e}" for e in BELIEF} <= entities, i
    assert {
        "/world/defenders",
        "/world/trails",
        "/world/intruders/incoming",
        "/world/intruders/captured",
        "/world/intruders/missed",
        "/world/events",
        "/world/perimeter",
    } <= entities
    rec = read_episode(tmp_path / "swarm" / run_id, 0).record
    # truth: one row per tick; belief: one view and one confidence per decision (nobody is lost)
    assert len(_rows(store, "/world/defenders")) == len(rec.positions)
    for i in range(3):
        views = _rows(store, f"/defenders/{i}/view")
        assert [r["tick"] for r in views] == [d.tick for d in rec.decision_log]
        bars = _rows(store, f"/defenders/{i}/confidence")
        tensors = [t for r in bars for t in r[f"/defenders/{i}/confidence:BarChart:values"]]
        assert len(tensors) == len(views) and all(t["shape"] == [15] for t in tensors)  # one value per zone
        assert all(0.0 <= x <= 1.0 for t in tensors for x in t["buffer"])  # calibrated probabilities
        # a plan per AuctionEnd heard before the next decision's Observation (the world publishes both
        # at once, on two keys: one read in the other order is late), of the round the world ended on
        plans = {_plan_of(t) for t in _texts(out, f"/defenders/{i}/plan")}
        assert plans and plans <= set(rec.decisions), i
    # the in-process driver of the same config records the same truth
    config = RunConfig.load(tmp_path / "swarm" / run_id / "run.json")
    inproc = tmp_path / "inprocess.rrd"
    run_inprocess(config, tmp_path / "inprocess", RecordTarget(str(inproc)))
    _, other = _store(inproc)
    for entity in ("/world/defenders", "/world/intruders/captured", "/world/intruders/missed", "/world/score/captured"):
        a = [{k: v for k, v in r.items() if k != "log_time"} for r in _rows(store, entity)]
        b = [{k: v for k, v in r.items() if k != "log_time"} for r in _rows(other, entity)]
        assert a == b, entity  # the same record through the same code: equal values
    assert _texts(out, "/world/events") == _texts(inproc, "/world/events")
    for i in range(3):
        assert _texts(out, f"/defenders/{i}/cbba/bundle") == _texts(inproc, f"/defenders/{i}/cbba/bundle")
        assert [_plan_of(t) for t in _texts(inproc, f"/defenders/{i}/plan")] == rec.decisions  # in-process: every one
