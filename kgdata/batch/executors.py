"""Where work units run: local processes (the default) or a Dask distributed cluster.

Both run the same units through :func:`kgdata.batch.units.run_unit`, so the outputs are the
same byte for byte: every unit seeds its own generator and writes its own files. An executor
yields results as units finish and keeps a bounded window of units in flight, so memory stays
flat on long batches. ``use_executor`` makes one executor serve every stage of a pipeline run.
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import multiprocessing
import os
import re
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import PurePath
from typing import Any, Protocol

from pydantic import BaseModel

from kgdata.batch.units import UnitResult, run_unit
from kgdata.errors import ConfigError

_CURRENT: contextvars.ContextVar[Executor | None] = contextvars.ContextVar(
    "kgdata_executor", default=None)

#: Units in flight per worker.
WINDOW_PER_WORKER = 2
#: Seconds a Dask scheduler has to answer before its address is refused.
SCHEDULER_TIMEOUT = 10.0
#: A scheduler address: ``[PROTOCOL://]HOST:PORT`` (an IPv6 host in brackets).
_ADDRESS = re.compile(r"(?:(?:tcp|tls|ws|wss|ucx)://)?(?:[\w.\-]+|\[[0-9a-fA-F:]+\]):(\d{1,5})")


def default_workers() -> int:
    """Worker processes used when none are asked for: the usable CPU count."""
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
               else os.cpu_count() or 1)


class Executor(Protocol):
    """Runs ``fn`` over ``(key, unit)`` pairs, yielding each :class:`UnitResult` as it ends."""

    def map(self, fn: Callable[[Any], UnitResult],
            units: Sequence[tuple[str, Any]]) -> Iterator[UnitResult]: ...


def check_workers(option: str, workers: int | None) -> None:
    """Refuse a worker count below 1 (``None``: the default), naming ``option``.

    Raises
    ------
    ConfigError
        ``option: N: ...``.
    """
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
        raise ConfigError(f"{option}: {workers!r}: give at least 1 worker process")


def check_scheduler_address(address: str) -> None:
    """Refuse what is no scheduler address (``[tcp|tls|ws|wss|ucx://]HOST:PORT``, port 1 to
    65535), naming it.

    Raises
    ------
    ConfigError
        ``scheduler 'ADDRESS': ...``.
    """
    match = _ADDRESS.fullmatch(address)
    if match is None or not 1 <= int(match.group(1)) <= 65535:
        raise ConfigError(f"scheduler {address!r}: not a Dask scheduler address (give "
                          "tcp://HOST:PORT, e.g. tcp://10.0.0.5:8786)")


def current_executor() -> Executor | None:
    """The executor set by :func:`use_executor`, if any."""
    return _CURRENT.get()


@contextlib.contextmanager
def use_executor(executor: Executor) -> Iterator[Executor]:
    """Run every batch inside the block on ``executor``."""
    token = _CURRENT.set(executor)
    try:
        yield executor
    finally:
        _CURRENT.reset(token)


class LocalExecutor:
    """Local worker processes (``forkserver``: safe beside open3d's and rich's threads).

    Parameters
    ----------
    workers
        Processes, at least 1 (:class:`ConfigError` otherwise); 1 runs the units in this
        process. Default: the usable CPU count.
    """

    def __init__(self, workers: int | None = None):
        check_workers("workers", workers)
        self.workers = default_workers() if workers is None else workers

    def map(self, fn, units):
        workers = min(self.workers, max(1, len(units)))
        if workers == 1:
            for key, unit in units:
                yield run_unit(fn, key, unit)
            return
        context = multiprocessing.get_context("forkserver")
        context.set_forkserver_preload([fn.__module__])  # pay the stage's imports once
        with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
            pending = iter(units)
            in_flight: set = set()
            try:
                while True:
                    for key, unit in pending:
                        in_flight.add(pool.submit(run_unit, fn, key, unit))
                        if len(in_flight) >= WINDOW_PER_WORKER * workers:
                            break
                    if not in_flight:
                        return
                    finished, in_flight = wait(in_flight, return_when=FIRST_COMPLETED)
                    for future in finished:
                        yield future.result()
            finally:
                for future in in_flight:
                    future.cancel()


class DaskExecutor:
    """A Dask distributed cluster: an existing scheduler, or a local cluster of processes.

    A unit whose worker dies is rerun on another worker by the scheduler (up to
    ``retries`` times more for units that raise inside Dask itself).

    Parameters
    ----------
    scheduler
        Address such as ``tcp://HOST:8786``; ``None`` starts a ``LocalCluster``. A malformed
        address, or a scheduler that does not answer within :data:`SCHEDULER_TIMEOUT` seconds,
        is a :class:`ConfigError` naming it.
    n_workers
        Worker processes of the local cluster (one thread each), at least 1.
    """

    def __init__(self, scheduler: str | None = None, n_workers: int | None = None,
                 retries: int = 2):
        check_workers("n_workers", n_workers)
        if scheduler is not None:
            check_scheduler_address(scheduler)
        from distributed import Client, LocalCluster

        self.retries = retries
        if scheduler is None:
            self._cluster = LocalCluster(n_workers=n_workers or default_workers(),
                                         threads_per_worker=1, processes=True,
                                         dashboard_address=None)
            self.client = Client(self._cluster)
        else:
            self._cluster = None
            try:
                self.client = Client(scheduler, timeout=SCHEDULER_TIMEOUT)
            except (OSError, ValueError) as exc:
                raise ConfigError(f"scheduler {scheduler!r}: no Dask scheduler answered within "
                                  f"{SCHEDULER_TIMEOUT:g} s ({exc})") from None

    @property
    def workers(self) -> int:
        return max(1, len(self.client.scheduler_info()["workers"]))

    def map(self, fn, units):
        from distributed import as_completed

        pending = iter(units)
        submitted = [self._submit(fn, key, unit)
                     for key, unit in _take(pending, WINDOW_PER_WORKER * self.workers)]
        stream = as_completed(submitted)
        try:
            for future in stream:
                yield future.result()
                for key, unit in _take(pending, 1):
                    submitted.append(self._submit(fn, key, unit))
                    stream.add(submitted[-1])
        finally:
            self.client.cancel([f for f in submitted if not f.done()])

    def _submit(self, fn, key, unit):
        return self.client.submit(run_unit, fn, key, absolute_paths(unit), pure=False,
                                  retries=self.retries)

    def close(self) -> None:
        self.client.close()
        if self._cluster is not None:
            self._cluster.close()

    def __enter__(self) -> DaskExecutor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def absolute_paths(value: Any) -> Any:
    """``value`` with every relative :class:`~pathlib.Path` in it made absolute against this
    process's folder: a unit leaves the client with paths that mean the same on any worker,
    whatever that worker's working folder (a cluster needs a shared file system, mounted at
    the same place everywhere).

    Walks dataclasses, pydantic models, tuples, lists and dicts; other values are returned as
    they are. Objects without relative paths come back unchanged (the same object).
    """
    if isinstance(value, PurePath):
        return value if value.is_absolute() else type(value)(os.path.abspath(value))
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        changes = {}
        for f in dataclasses.fields(value):
            if not f.init:
                continue
            old = getattr(value, f.name)
            new = absolute_paths(old)
            if new is not old:
                changes[f.name] = new
        return dataclasses.replace(value, **changes) if changes else value
    if isinstance(value, BaseModel):
        changes = {}
        for name in type(value).model_fields:
            old = getattr(value, name)
            new = absolute_paths(old)
            if new is not old:
                changes[name] = new
        return value.model_copy(update=changes) if changes else value
    if isinstance(value, tuple | list):
        items = [absolute_paths(v) for v in value]
        if all(a is b for a, b in zip(items, value, strict=True)):
            return value
        return type(value)(items) if not hasattr(value, "_fields") else type(value)(*items)
    if isinstance(value, dict):
        items = {k: absolute_paths(v) for k, v in value.items()}
        return value if all(items[k] is value[k] for k in value) else items
    return value


def _take(iterator: Iterator, count: int) -> list:
    out = []
    for item in iterator:
        out.append(item)
        if len(out) >= count:
            break
    return out
