"""Where a batch's tasks run: in this process, in joblib's loky processes, or on dask.distributed.

`Workers(jobs, backend, scheduler).map(function, tasks, options)` yields `(index, result)` as each
task ends, `function(task, options)` run on every task. In process for `jobs=1` with loky (no worker
start-up); else `jobs` loky processes (joblib reuses them between calls); with dask, a
`LocalCluster` of `jobs` one-thread worker processes, started by `__enter__` and stopped by
`__exit__`, or the cluster of a scheduler (tcp://HOST:PORT), joined and left running. Functions and
tasks must pickle (module-level functions, dataclasses); a worker imports the package itself, so on
a cluster it needs artic-est installed and the same paths. A script that starts workers runs under
`if __name__ == "__main__":` (the dask workers are spawned, and import the main module).

An interrupt (KeyboardInterrupt in the caller) stops the loky workers or the LocalCluster's processes
on the way out; a joined cluster's running tasks are cancelled, and may still finish.
"""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
from collections.abc import Callable, Generator, Iterator, Sequence
from typing import Any

from ..errors import ArticError

BACKENDS = ("loky", "dask")


def _reason(error: BaseException) -> str:
    return " ".join(f"{type(error).__name__}: {error}".split())


class Workers:
    """Tasks in this process (jobs 1, loky), in loky processes or on dask; `map` yields (index, result) as each ends."""

    def __init__(self, jobs: int, backend: str, scheduler: str | None) -> None:
        self.jobs, self.backend, self.scheduler = jobs, backend, scheduler
        self.client: Any = None
        self.cluster: Any = None
        self.running: list[Generator[tuple[int, Any], None, None]] = []

    def __enter__(self) -> Workers:
        if self.backend == "dask":
            from distributed import Client, LocalCluster

            try:
                if self.scheduler:
                    self.client = Client(self.scheduler, timeout="10s")
                else:
                    with _ignoring_sigint():  # the workers inherit it: a Ctrl-C reaches this process, which stops them
                        self.cluster = LocalCluster(n_workers=self.jobs, threads_per_worker=1, processes=True, dashboard_address=None,
                                                    silence_logs=logging.ERROR)
                    self.client = Client(self.cluster)
            except (OSError, TimeoutError) as error:
                self.__exit__()
                raise ArticError(f"scheduler {self.scheduler}: cannot connect ({_reason(error)}); give its tcp://HOST:PORT") from None
        return self

    def __exit__(self, *exc) -> None:
        """Stop what still runs (loky's workers end, dask's tasks are cancelled) and the LocalCluster started here."""
        while self.running:
            self.running.pop().close()  # an interrupt between two results leaves the generator open
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()
        self.client = self.cluster = None

    def map(self, function: Callable[[Any, Any], Any], tasks: Sequence[Any], options: Any) -> Generator[tuple[int, Any], None, None]:
        """(index, function(task, options)) for every task, in the order they end; stopped by `__exit__` if still running."""
        running = self._map(function, tasks, options)
        self.running.append(running)
        return running

    def _map(self, function: Callable[[Any, Any], Any], tasks: Sequence[Any], options: Any) -> Generator[tuple[int, Any], None, None]:
        if not tasks:
            return
        if self.client is not None:
            from distributed import as_completed

            futures = [self.client.submit(function, task, options, pure=False) for task in tasks]
            index = {future.key: i for i, future in enumerate(futures)}
            try:
                for future in as_completed(futures):
                    yield index[future.key], future.result()
            finally:
                self.client.cancel(futures)
        elif self.jobs == 1:
            for i, task in enumerate(tasks):
                yield i, function(task, options)
        else:
            from joblib import Parallel, delayed

            outputs = Parallel(n_jobs=self.jobs, backend="loky", return_as="generator_unordered")(
                delayed(_indexed)(function, i, task, options) for i, task in enumerate(tasks)
            )
            try:
                yield from outputs
            finally:
                outputs.close()  # on an interrupt: joblib stops its workers


@contextlib.contextmanager
def _ignoring_sigint() -> Iterator[None]:
    """SIGINT ignored inside (from the main thread only): processes started there ignore it too."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _indexed(function: Callable[[Any, Any], Any], i: int, task: Any, options: Any) -> tuple[int, Any]:
    return i, function(task, options)
