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
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["CpuTimes", "HostLoad", "read_cpu_times"]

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
