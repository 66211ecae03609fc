"""benchmarks/host_load.py: the host's steal and busy shares from two /proc/stat readings."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.host_load import HostLoad, parse_cpu_line  # noqa: E402

# the aggregate line of /proc/stat: user nice system idle iowait irq softirq steal guest guest_nice
BEFORE = "cpu  1000 10 200 5000 50 5 15 100 0 0\ncpu0 1 2 3 4 5 6 7 8 0 0\n"
AFTER = "cpu  1600 10 300 5300 70 5 15 300 40 0\ncpu0 1 2 3 4 5 6 7 8 0 0\n"


def test_parse_cpu_line_sums_the_states():
    t = parse_cpu_line(BEFORE.splitlines()[0])
    assert (t.busy, t.idle, t.steal) == (1000 + 10 + 200 + 5 + 15, 5000 + 50, 100)
    assert t.total == 1230 + 5050 + 100


@pytest.mark.parametrize("line", ["cpu0 1 2 3 4 5 6 7 8", "cpu 1 2 3", "intr 5 6", ""])
def test_parse_cpu_line_refuses_other_lines(line):
    with pytest.raises(ValueError):
        parse_cpu_line(line)


def test_shares_of_the_interval(tmp_path):
    stat = tmp_path / "stat"
    stat.write_text(BEFORE)
    load = HostLoad(str(stat))
    assert load.steal is None  # not stopped yet
    stat.write_text(AFTER)
    load.stop()
    # busy +700 (user 600, system 100; guest time is inside user), idle +320, steal +200: 1220 ticks
    assert load.steal == pytest.approx(200 / 1220)
    assert load.busy == pytest.approx(700 / 1220)
    assert load.describe() == "host: steal 16.4 %, busy 57.4 % of the CPUs' time"


def test_without_proc_stat(tmp_path):
    with HostLoad(str(tmp_path / "missing")) as load:
        pass
    assert load.steal is None and load.busy is None
    assert "not available" in load.describe()


@pytest.mark.skipif(not Path("/proc/stat").is_file(), reason="no /proc/stat (not Linux)")
def test_this_hosts_proc_stat_parses_into_shares():
    load = HostLoad()
    sum(i * i for i in range(200_000))  # let some clock ticks pass
    load.stop()
    assert load.start is not None and load.end is not None  # the real first line parses
    assert load.end.total >= load.start.total
    if load.steal is not None:  # None only if no tick passed
        assert 0.0 <= load.steal <= 1.0 and 0.0 <= load.busy <= 1.0 and load.steal + load.busy <= 1.0 + 1e-12


def test_speed_probe_times_both_workloads():
    from benchmarks.host_load import HostSpeed, probe_speed

    speed = probe_speed(repeats=1)
    assert isinstance(speed, HostSpeed)
    # a 32 MB copy and a 40,000-step loop take at least microseconds and far less than a minute
    assert 0.001 < speed.interpreter_ms < 60_000 and 0.001 < speed.memory_ms < 60_000
    assert speed.describe().startswith("speed probe: interpreter ")
    later = HostSpeed(interpreter_ms=2.5, memory_ms=9.0)
    assert HostSpeed(1.25, 8.0).describe_with(later, "the fits") == (
        "speed probe before / after the fits: interpreter 1.25 / 2.50 ms, memory 8.00 / 9.00 ms")
    with pytest.raises(ValueError):
        probe_speed(repeats=0)
