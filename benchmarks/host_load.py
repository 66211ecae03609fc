"""How busy the host was while a benchmark ran: the CPU time the hypervisor gave to others.

On a virtual machine ``/proc/stat`` counts, per CPU, the time spent in each state in
clock ticks; ``steal`` is the time this VM's virtual CPUs were ready to run but the
hypervisor ran someone else. A busy host slows the swarm more than the in-process run
(six processes on two cores refill their caches at every message: README, known gaps,
and ``benchmarks/bench_cold.py``), so the benchmarks print the steal share of each
interval beside its ratio. It shows one kind of contention only: what neighbours do to
the shared caches and memory does not appear in it, so read it with the in-process times
the benchmarks print too (the same in-process episodes are a fixed workload).

    load = HostLoad()  # or: with HostLoad() as load:
    ...
    load.stop()
    print(load.describe())  # "host: steal 12.3 %, busy 71.0 % of the CPUs' time"

Steal is not the whole story: on this VM the iris fit of ``bench_iris_fit`` read 0.076 s
and 0.210 s (medians of 7) within the same hour with steal under 0.5 % (docs/benchmarks.md).
``probe_speed`` times two fixed workloads in this process, an interpreter loop and a
32 MB memory copy, so a benchmark can print how fast the host was around its figures:

    print(probe_speed().describe())  # "speed probe: interpreter 3.71 ms, memory 12.80 ms"
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

__all__ = ["CpuTimes", "HostLoad", "HostSpeed", "probe_speed", "read_cpu_times"]

_STAT = "/proc/stat"


@dataclass(frozen=True)
class CpuTimes:
    """The aggregate ``cpu`` line of ``/proc/stat``, in clock ticks: ``busy`` (user, nice,
    system, irq, softirq; guest time is already inside user and nice), ``idle`` (idle,
    iowait) and ``steal``."""

    busy: int
    idle: int
    steal: int

    @property
    def total(self) -> int:
        return self.busy + self.idle + self.steal


def parse_cpu_line(line: str) -> CpuTimes:
    """``CpuTimes`` of the aggregate ``cpu`` line; ValueError for anything else."""
    parts = line.split()
    if not parts or parts[0] != "cpu" or len(parts) < 9:
        raise ValueError(f"not the aggregate cpu line of /proc/stat: {line[:80]!r}")
    user, nice, system, idle, iowait, irq, softirq, steal = (int(v) for v in parts[1:9])
    return CpuTimes(busy=user + nice + system + irq + softirq, idle=idle + iowait, steal=steal)


def read_cpu_times(path: str = _STAT) -> CpuTimes | None:
    """The host's CPU times now, or None where there is no ``/proc/stat`` (not Linux)."""
    try:
        with open(path) as fh:
            return parse_cpu_line(fh.readline())
    except (OSError, ValueError):
        return None


class HostLoad:
    """CPU times when made and at ``stop()`` (or over a ``with`` block); ``steal`` and
    ``busy`` are the shares (0..1) of the interval's CPU time (every CPU's), None where they
    cannot be read or before ``stop()``."""

    def __init__(self, path: str = _STAT) -> None:
        self.path = path
        self.start: CpuTimes | None = read_cpu_times(path)
        self.end: CpuTimes | None = None

    def stop(self) -> "HostLoad":
        self.end = read_cpu_times(self.path)
        return self

    def __enter__(self) -> "HostLoad":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def _share(self, field: str) -> float | None:
        if self.start is None or self.end is None:
            return None
        total = self.end.total - self.start.total
        return None if total <= 0 else (getattr(self.end, field) - getattr(self.start, field)) / total

    @property
    def steal(self) -> float | None:
        return self._share("steal")

    @property
    def busy(self) -> float | None:
        return self._share("busy")

    def describe(self) -> str:
        """``host: steal S %, busy B % of the CPUs`` (or that it could not be read)."""
        steal, busy = self.steal, self.busy
        if steal is None or busy is None:
            return "host: CPU shares not available (no /proc/stat)"
        return f"host: steal {100 * steal:.1f} %, busy {100 * busy:.1f} % of the CPUs' time"


#: The speed probe's workloads: an interpreter loop of this many steps (a dict store, a
#: look-up and an addition each, what a swarm process's message handling is made of) and
#: copies of an array of this many MB, larger than the caches (what SEFRON's batched
#: forward pass streams through memory).
PROBE_LOOP_STEPS = 40_000
PROBE_COPY_MB = 32
PROBE_COPIES = 4


@dataclass(frozen=True)
class HostSpeed:
    """What the two fixed workloads of ``probe_speed`` took, ms (the best of its runs)."""

    interpreter_ms: float
    memory_ms: float

    def describe(self) -> str:
        return f"speed probe: interpreter {self.interpreter_ms:.2f} ms, memory {self.memory_ms:.2f} ms"

    def describe_with(self, after: "HostSpeed", what: str) -> str:
        """This probe, taken before ``what``, and ``after``, taken after it, side by side."""
        return (f"speed probe before / after {what}: interpreter {self.interpreter_ms:.2f} / "
                f"{after.interpreter_ms:.2f} ms, memory {self.memory_ms:.2f} / {after.memory_ms:.2f} ms")


def _loop(steps: int) -> int:
    table, total = {}, 0
    for i in range(steps):
        table[i & 255] = i
        total += table.get(i & 127, 0)
    return total


def probe_speed(repeats: int = 3) -> HostSpeed:
    """Time ``PROBE_LOOP_STEPS`` interpreter steps and ``PROBE_COPIES`` copies of a
    ``PROBE_COPY_MB`` MB array in this process, each the best of ``repeats`` runs (a run
    takes a few ms; the best one is the host's speed at that moment, not a scheduling
    hiccup). A slower host reads higher on both; the figures compare runs on one machine,
    not machines."""
    if repeats < 1:
        raise ValueError(f"repeats must be at least 1, got {repeats}")
    src = np.ones(PROBE_COPY_MB << 17)  # float64: 8 bytes each
    dst = np.empty_like(src)

    def best(run) -> float:
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            run()
            times.append(time.perf_counter() - t0)
        return 1e3 * min(times)

    def copies() -> None:
        for _ in range(PROBE_COPIES):
            np.copyto(dst, src)

    interpreter = best(lambda: _loop(PROBE_LOOP_STEPS))
    memory = best(copies)
    if not np.array_equal(dst[:: 1 << 16], src[:: 1 << 16]):  # pragma: no cover - numpy broke
        raise RuntimeError("the speed probe's copy did not copy")
    return HostSpeed(interpreter_ms=interpreter, memory_ms=memory)
