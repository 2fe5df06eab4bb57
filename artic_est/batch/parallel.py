"""Where a batch's tasks run: in this process, in joblib's loky processes, or on dask.distributed.

`Workers(jobs, backend, scheduler, warm_up).map(function, tasks, options, costs)` yields `(index,
result)` as each task ends, `function(task, options)` run on every task. In process for `jobs=1`
with loky (no worker start-up); else `jobs` loky processes (joblib reuses them between calls); with
dask, a `LocalCluster` of `jobs` one-thread worker processes, started by `__enter__` and stopped by
`__exit__`, or the cluster of a scheduler (tcp://HOST:PORT), joined and left running. Functions and
tasks must pickle (module-level functions, dataclasses); a worker imports the package itself, so on
a cluster it needs artic-est installed and the same paths. A script that starts workers runs under
`if __name__ == "__main__":` (the dask workers are spawned, and import the main module).

loky's processes start in `__enter__`, each running `warm_up` (function, args) once before any task
(joblib's initializer), so their start-up overlaps what the caller does before its first `map`;
each runs one BLAS / OpenMP / numba thread (dask's nannies set these too; its workers load what
they need at their first task). With `costs`, the workers take the costliest tasks first, so that
the last to end is a short one.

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

    def __init__(self, jobs: int, backend: str, scheduler: str | None,
                 warm_up: tuple[Callable[..., None], tuple[Any, ...]] | None = None) -> None:
        self.jobs, self.backend, self.scheduler, self.warm_up = jobs, backend, scheduler, warm_up
        self.client: Any = None
        self.cluster: Any = None
        self.parallel: Any = None  # loky's, for jobs > 1: one joblib.Parallel from __enter__ to __exit__
        self.starting: Any = None  # its no-op tasks that start the processes, drained by the first map
        self.running: list[Generator[tuple[int, Any], None, None]] = []

    def __enter__(self) -> Workers:
        if self.backend == "loky" and self.jobs > 1:
            from joblib import Parallel, delayed, parallel_config

            initializer, initargs = self.warm_up or (None, ())
            with parallel_config(backend="loky", inner_max_num_threads=1, initializer=initializer, initargs=initargs):
                self.parallel = Parallel(n_jobs=self.jobs, return_as="generator_unordered").__enter__()
            self.starting = self.parallel(delayed(int)() for _ in range(self.jobs))  # the processes start now, not at map
        elif self.backend == "dask":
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
        if self.starting is not None:
            self.starting.close()
        if self.parallel is not None:
            self.parallel.__exit__(None, None, None)  # the processes stay for the next Parallel (joblib's reuse) unless stopped
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()
        self.client = self.cluster = self.parallel = self.starting = None

    def map(self, function: Callable[[Any, Any], Any], tasks: Sequence[Any], options: Any,
            costs: Sequence[float] | None = None) -> Generator[tuple[int, Any], None, None]:
        """(index in `tasks`, function(task, options)) for every task, in the order they end; stopped by `__exit__` if still running.

        In process the tasks run in their order; the workers take them by decreasing `costs` (any unit, one per task).
        """
        order = list(range(len(tasks)))
        if costs is not None and (self.parallel is not None or self.client is not None):
            order.sort(key=lambda i: -costs[i])
        running = self._map(function, [(i, tasks[i]) for i in order], options)
        self.running.append(running)
        return running

    def _map(self, function: Callable[[Any, Any], Any], tasks: list[tuple[int, Any]],
             options: Any) -> Generator[tuple[int, Any], None, None]:
        if not tasks:
            return
        if self.client is not None:
            from distributed import as_completed

            futures = [self.client.submit(function, task, options, pure=False) for _, task in tasks]
            index = {future.key: i for (i, _), future in zip(tasks, futures)}
            try:
                for future in as_completed(futures):
                    yield index[future.key], future.result()
            finally:
                self.client.cancel(futures)
        elif self.parallel is None:
            for i, task in tasks:
                yield i, function(task, options)
        else:
            from joblib import delayed

            if self.starting is not None:  # the start-up's no-op tasks end first (one call at a time on a joblib.Parallel)
                list(self.starting)
                self.starting = None
            outputs = self.parallel(delayed(_indexed)(function, i, task, options) for i, task in tasks)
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
