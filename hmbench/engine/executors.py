"""Executors: where the runner's tasks run. In-process, a local process pool, or a Dask cluster.

An executor knows no estimator and no dataset: it runs calls ``fn(*args)`` and hands back
their results (for ``process`` and ``dask``, ``fn`` and ``args`` must pickle). What every
executor shares lives in ``run_tasks``: a failed task is retried a bounded number of
times, then reported as failed instead of raised, and whatever is still pending is
cancelled when the caller stops listening.

- ``local`` (``LocalExecutor``): runs each task in this process when ``wait_any`` asks
  for it, in submission order. Tasks may use live objects (nothing is pickled).
- ``process`` (``ProcessExecutor``): a pool of ``--workers`` spawned Python processes on
  this machine; a pool broken by a dying worker is rebuilt for the retries.
- ``dask`` (``DaskExecutor``): an existing ``dask.distributed`` cluster at ``--scheduler
  ADDRESS``, or a ``LocalCluster`` of ``--workers`` processes for ``--scheduler local``.
  Needs the optional extra: ``pip install 'hmbench[dask]'``.
"""

from __future__ import annotations

import concurrent.futures
import logging
import multiprocessing
import os
from collections.abc import Callable, Collection, Iterator, Sequence
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any

from hmbench.errors import HmbenchError

EXECUTORS = ("local", "process", "dask")
#: Retries of a failed task on ``process`` and ``dask`` (``local`` retries none: a failure in
#: this process is the estimator's own and would only repeat).
DEFAULT_RETRIES = 2
#: How long ``--scheduler ADDRESS`` may take to answer, and to show at least one worker.
CONNECT_TIMEOUT_S = 10.0
#: Thread caps for pool workers, as Dask's nanny sets them: one worker per core, not four threads each.
_ONE_THREAD_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
_DASK_HINT = "pip install 'hmbench[dask]'"


class TaskInterrupted(Exception):
    """A task was interrupted (Ctrl-C, or SIGINT on its worker): the run stops; nothing is retried."""


#: Exceptions of a lost Dask worker, by name (dask is optional: nothing is imported for them).
_LOST_WORKER = ("KilledWorker", "CommClosedError")


def passing(exc: BaseException) -> bool:
    """Whether a failure can pass by itself, so that running the job again may help: memory ran
    out, a worker was lost. Bad input and bugs do not pass (``JobResult.retryable``)."""
    return isinstance(exc, (MemoryError, BrokenProcessPool)) or type(exc).__name__ in _LOST_WORKER


class TaskError(Exception):
    """A task's own failure, carried back from any worker as text (its exception may not pickle).

    Attributes:
        error: one line, ``"TypeName: message"``.
        traceback: the formatted traceback, or None for errors a user can fix.
        passing: the failure can pass by itself (``passing``: memory ran out).
    """

    def __init__(self, error: str, traceback: str | None = None, passing: bool = False):
        super().__init__(error)
        self.error = error
        self.traceback = traceback
        self.passing = passing

    def __reduce__(self) -> tuple[Any, ...]:
        return (TaskError, (self.error, self.traceback, self.passing))


@dataclass
class TaskOutcome:
    """How one task ended: its ``value``, or its ``error`` after ``attempts`` tries (``passing``:
    a failure that can pass by itself, a lost worker or memory that ran out)."""

    key: Any
    value: Any = None
    error: str | None = None
    traceback: str | None = None
    attempts: int = 1
    passing: bool = False

    @property
    def ok(self) -> bool:
        return self.error is None


class Executor:
    """Runs submitted calls somewhere and says when they finish.

    Attributes:
        name: ``"local"``, ``"process"`` or ``"dask"``.
        in_process: tasks run in the caller's process, so they may use live objects.
        workers: how many tasks run at once (for choosing shard sizes).
    """

    name: str = ""
    in_process: bool = False
    workers: int = 1

    def submit(self, fn: Callable[..., Any], *args: Any) -> Any:
        """Start ``fn(*args)``; returns a future (``result()``, ``cancel()``)."""
        raise NotImplementedError

    def wait_any(self, pending: Collection[Any]) -> Any:
        """Block until one of ``pending`` has finished; return it (the earliest submitted, on ties)."""
        raise NotImplementedError

    def share(self, obj: Any) -> Any:
        """A handle to pass one large read-only argument to many tasks (sent to each worker once)."""
        return obj

    def describe(self) -> dict[str, Any]:
        """What run.json records about where the tasks ran."""
        return {"name": self.name, "workers": self.workers}

    def close(self) -> None:
        """Stop the workers this executor started (an external cluster is only disconnected)."""

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class _Deferred(concurrent.futures.Future[Any]):
    """A future that runs its call when first waited for (``LocalExecutor``)."""

    def __init__(self, fn: Callable[..., Any], args: tuple[Any, ...]):
        super().__init__()
        self._call = (fn, args)

    def run(self) -> None:
        fn, args = self._call
        if not self.set_running_or_notify_cancel():
            return
        try:
            self.set_result(fn(*args))
        except Exception as exc:  # KeyboardInterrupt passes: in-process, it is the user's
            self.set_exception(exc)


class LocalExecutor(Executor):
    """Runs every task in this process, one at a time, when it is waited for."""

    name = "local"
    in_process = True

    def submit(self, fn: Callable[..., Any], *args: Any) -> _Deferred:
        return _Deferred(fn, args)

    def wait_any(self, pending: Collection[Any]) -> Any:
        future = next(iter(pending))
        future.run()
        return future


def _first_done(pending: Collection[Any], done: Collection[Any]) -> Any:
    return next(f for f in pending if f in done)


def _limit_threads() -> None:
    """Pool worker initializer: one compute thread per worker process (torch reads the env on import)."""
    os.environ.update(_ONE_THREAD_ENV)
    from hmbench import threads

    threads.configure(1)  # torch, OpenCV and hmbench's own pool alike


class ProcessExecutor(Executor):
    """A pool of ``workers`` spawned processes on this machine, one compute thread each.

    Processes are spawned, not forked: a fork of a process that has run torch or OpenCV
    threads can deadlock. A worker that dies breaks the pool; the next ``submit`` builds a
    new one, so retries of the lost tasks run.
    """

    name = "process"

    def __init__(self, workers: int | None = None):
        self.workers = _check_workers(workers, "process")
        self._pool = self._new_pool()

    def _new_pool(self) -> concurrent.futures.ProcessPoolExecutor:
        return concurrent.futures.ProcessPoolExecutor(max_workers=self.workers, initializer=_limit_threads,
                                                      mp_context=multiprocessing.get_context("spawn"))

    def submit(self, fn: Callable[..., Any], *args: Any) -> concurrent.futures.Future[Any]:
        try:
            return self._pool.submit(fn, *args)
        except BrokenProcessPool:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = self._new_pool()
            return self._pool.submit(fn, *args)

    def wait_any(self, pending: Collection[Any]) -> Any:
        done, _ = concurrent.futures.wait(pending, return_when=concurrent.futures.FIRST_COMPLETED)
        return _first_done(pending, done)

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "workers": self.workers, "threads_per_worker": 1}

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


class DaskExecutor(Executor):
    """Tasks on a ``dask.distributed`` cluster: an existing one, or a ``LocalCluster``.

    Args:
        scheduler: ``"tcp://HOST:PORT"`` of a running scheduler, or ``"local"``.
        workers: worker processes of the ``LocalCluster`` (``"local"`` only; default: cores).
        processes: False runs a ``LocalCluster``'s workers as threads of this process
            (tests); the command line always uses processes.

    Raises:
        HmbenchError: dask is not installed, ``--workers`` given with a remote scheduler,
            or the scheduler cannot be reached or has no worker.
    """

    name = "dask"

    def __init__(self, scheduler: str, workers: int | None = None, processes: bool = True):
        try:
            import distributed
        except ImportError:
            raise HmbenchError("--executor dask needs dask.distributed, which is not installed",
                               hint=f"{_DASK_HINT}, or use --executor process") from None
        self._distributed = distributed
        self._cluster = None
        if scheduler == "local":
            n = _check_workers(workers, "dask --scheduler local")
            self._cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=processes,
                                                     dashboard_address=None, silence_logs=logging.WARNING)
            self.client = distributed.Client(self._cluster)
        else:
            if workers is not None:
                raise HmbenchError(f"--workers applies to --scheduler local; the cluster at {scheduler} has its own",
                                   hint="leave out --workers, or start more workers with `dask worker ADDRESS`")
            self.client = self._connect(distributed, scheduler)
        self.scheduler = scheduler
        self.workers = max(1, sum(w.get("nthreads", 1) for w in self.client.scheduler_info()["workers"].values()))

    @staticmethod
    def _connect(distributed: Any, scheduler: str) -> Any:
        hint = ("check the address (e.g. tcp://HOST:8786); start a cluster with `dask scheduler` and "
                "`dask worker tcp://HOST:8786`, or try --scheduler local")
        try:
            client = distributed.Client(scheduler, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError, ValueError, TypeError) as exc:
            raise HmbenchError(f"--scheduler {scheduler}: cannot reach a Dask scheduler there "
                               f"({type(exc).__name__}: {exc})", hint=hint) from None
        try:
            client.wait_for_workers(1, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError) as exc:
            client.close()
            raise HmbenchError(f"--scheduler {scheduler}: the scheduler has no worker "
                               f"({type(exc).__name__}: {exc})",
                               hint=f"start one with `dask worker {scheduler}`") from None
        return client

    def submit(self, fn: Callable[..., Any], *args: Any) -> Any:
        return self.client.submit(fn, *args, pure=False)

    def wait_any(self, pending: Collection[Any]) -> Any:
        done, _ = self._distributed.wait(list(pending), return_when="FIRST_COMPLETED")
        return _first_done(pending, done)

    def share(self, obj: Any) -> Any:
        return obj if obj is None else self.client.scatter(obj, hash=False)

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "workers": self.workers, "scheduler": self.scheduler,
                "dask_version": self._distributed.__version__}

    def close(self) -> None:
        self.client.close()
        if self._cluster is not None:
            self._cluster.close()


def _check_workers(workers: int | None, executor: str) -> int:
    if workers is None:
        return os.cpu_count() or 1
    if workers < 1:
        raise HmbenchError(f"--workers {workers}: {executor} needs at least one worker", hint="e.g. --workers 2")
    return int(workers)


def create(name: str, workers: int | None = None, scheduler: str | None = None) -> Executor:
    """The executor for ``--executor NAME [--workers N] [--scheduler ADDRESS]``.

    Raises:
        HmbenchError: an unknown name, or options that do not fit it (each message names
            the option and the fix).
    """
    if name not in EXECUTORS:
        raise HmbenchError(f"--executor {name!r} is not one of {', '.join(EXECUTORS)}",
                           hint="e.g. --executor process --workers 2")
    if scheduler is not None and name != "dask":
        raise HmbenchError(f"--scheduler is for --executor dask, not {name}", hint="add --executor dask")
    if name == "local":
        if workers is not None:
            raise HmbenchError("--workers is for --executor process or dask; local runs in this process",
                               hint="add --executor process")
        return LocalExecutor()
    if name == "process":
        return ProcessExecutor(workers)
    if scheduler is None:
        raise HmbenchError("--executor dask needs --scheduler ADDRESS (a running Dask scheduler) or local",
                           hint="e.g. --executor dask --scheduler local, or --scheduler tcp://HOST:8786")
    return DaskExecutor(scheduler, workers)


def run_tasks(executor: Executor, calls: Sequence[tuple[Any, Callable[..., Any], tuple[Any, ...]]],
              retries: int) -> Iterator[TaskOutcome]:
    """Run ``(key, fn, args)`` calls on ``executor``; yield one outcome per call as each finishes.

    A call that raises is submitted again, up to ``retries`` more times, then yielded as
    failed (``TaskError`` text, or the exception's type and message). ``TaskInterrupted``
    is raised at once. Stopping the iteration early cancels every call still pending.
    """
    pending: dict[Any, tuple[Any, Callable[..., Any], tuple[Any, ...], int]] = {}

    def submit(key: Any, fn: Callable[..., Any], args: tuple[Any, ...], attempt: int) -> None:
        pending[executor.submit(fn, *args)] = (key, fn, args, attempt)

    try:
        for key, fn, args in calls:
            submit(key, fn, args, 1)
        while pending:
            future = executor.wait_any(pending)
            key, fn, args, attempt = pending.pop(future)
            try:
                value = future.result()
            except TaskInterrupted:
                raise
            except Exception as exc:  # the task's own error, or its worker was lost
                if attempt <= retries:
                    submit(key, fn, args, attempt + 1)
                    continue
                if isinstance(exc, TaskError):
                    yield TaskOutcome(key, error=exc.error, traceback=exc.traceback, attempts=attempt,
                                      passing=exc.passing)
                else:  # not the task's own error: its worker (or the way back from it) was lost
                    yield TaskOutcome(key, error=f"{type(exc).__name__}: {exc}", attempts=attempt, passing=True)
                continue
            yield TaskOutcome(key, value=value, attempts=attempt)
    finally:
        for future in pending:
            future.cancel()
