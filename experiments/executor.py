"""The one seam through which the studies run their scenarios.

``make_executor(workers, dask)`` opens a ``concurrent.futures.Executor``:

- ``dask`` given: a client of an existing Dask distributed cluster at that address
  (``distributed.Client.get_executor()``; the package is optional and imported only
  here, only then). Its workers must import this project at the same code version
  (checked on connecting), and see the model files at the same paths (a shared file
  system, or the same checkout);
- ``workers`` > 1: a local pool of that many spawned processes;
- otherwise: ``InProcess``, every job run in this process, one after the other.

``map_ordered(executor, fn, items)`` submits every job at once and returns the results in
submission order, never in completion order, so a study reduces them in a fixed order
and its results are the same whichever executor ran the jobs. Every job must be a
module-level function of picklable arguments whose result depends on its arguments only
(the scenarios are seeded by (seed, episode)).
"""

from __future__ import annotations

import multiprocessing as mp
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from typing import Callable, Iterator, Sequence, TypeVar

from dpdp.protocol.errors import ConfigError

from .progress import Progress

__all__ = ["InProcess", "make_executor", "map_ordered", "worker_code_version", "DASK_CONNECT_TIMEOUT_S"]

T = TypeVar("T")
R = TypeVar("R")

#: How long ``--dask ADDRESS`` waits for the scheduler before giving up, s.
DASK_CONNECT_TIMEOUT_S = 10.0


class InProcess(Executor):
    """Runs each job in this process, at once (``map_ordered`` runs them one by one itself,
    to advance its progress bar between jobs)."""

    def submit(self, fn, /, *args, **kwargs) -> Future:
        future: Future = Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # noqa: BLE001 - delivered through the future, as a pool does
            future.set_exception(exc)
        return future


def _dask_client(address: str, timeout_s: float):
    try:
        from distributed import Client
    except ImportError:
        raise ConfigError(
            "--dask needs the 'distributed' package: pip install 'dask[distributed]' (or the project's [dask] extra)"
        ) from None
    try:
        client = Client(address, timeout=timeout_s, set_as_default=False)
    except Exception as exc:  # noqa: BLE001 - any failure to connect is one line for the user
        raise ConfigError(
            f"--dask {address}: cannot reach a Dask scheduler within {timeout_s:g} s ({_first_line(exc)})"
        ) from None
    try:
        _check_workers(client, address, timeout_s)
    except BaseException:
        client.close()
        raise
    return client


def _first_line(exc: BaseException) -> str:
    return (str(exc).strip().splitlines() or [type(exc).__name__])[0]


def worker_code_version() -> str:
    """The code version a worker runs (``experiments.provenance.code_version``)."""
    from .provenance import code_version

    return code_version()


def _check_workers(client, address: str, timeout_s: float) -> None:
    """At least one worker, and every worker imports this project at this code version."""
    from .provenance import code_version

    try:
        client.wait_for_workers(1, timeout=timeout_s)
    except Exception:  # noqa: BLE001
        raise ConfigError(f"--dask {address}: the cluster has no workers (waited {timeout_s:g} s)") from None
    try:
        versions = client.run(worker_code_version)
    except Exception as exc:  # noqa: BLE001 - typically a worker that cannot import this project
        raise ConfigError(
            f"--dask {address}: a worker cannot run this project ({_first_line(exc)}); install it on every worker"
        ) from None
    mine = code_version()
    other = sorted({v for v in versions.values() if v != mine})
    if other:
        raise ConfigError(f"--dask {address}: workers run code version {', '.join(other)}, this process {mine}")


@contextmanager
def make_executor(workers: int = 1, dask: str | None = None, timeout_s: float | None = None) -> Iterator[Executor]:
    """The executor of ``--workers`` / ``--dask`` (module doc), closed on exit; connecting
    to the scheduler waits ``timeout_s`` (default ``DASK_CONNECT_TIMEOUT_S``)."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"--workers: must be an integer >= 1, got {workers!r}")
    if dask is not None:
        if not dask.strip():
            raise ConfigError("--dask: expected a scheduler address such as tcp://10.0.0.5:8786")
        client = _dask_client(dask, DASK_CONNECT_TIMEOUT_S if timeout_s is None else timeout_s)
        try:
            with client.get_executor(pure=False) as executor:
                yield executor
        finally:
            client.close()
    elif workers > 1:
        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
            yield pool
    else:
        yield InProcess()


def map_ordered(
    executor: Executor,
    fn: Callable[[T], R],
    items: Sequence[T],
    progress: Progress | None = None,
    sizes: Sequence[int] | None = None,
) -> list[R]:
    """``[fn(x) for x in items]`` on ``executor``, in the order of ``items``.

    ``progress`` is advanced by ``sizes[i]`` (default 1) when job i completes.
    """
    items = list(items)
    sizes = [1] * len(items) if sizes is None else list(sizes)
    done = 0
    if isinstance(executor, InProcess):
        out = []
        for item, size in zip(items, sizes):
            out.append(fn(item))
            done += size
            if progress is not None:
                progress.update(done)
        return out
    futures = [executor.submit(fn, item) for item in items]
    size_of = {id(f): s for f, s in zip(futures, sizes)}
    try:
        for future in as_completed(futures):
            future.result()  # the first failure stops the study
            done += size_of[id(future)]
            if progress is not None:
                progress.update(done)
    except BaseException:
        for future in futures:
            future.cancel()
        raise
    return [f.result() for f in futures]
