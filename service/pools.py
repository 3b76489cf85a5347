"""Worker processes: pools of one-process executors, so a worker's death touches only the call it was running.

Each `Worker` is a ``ProcessPoolExecutor(max_workers=1)`` whose process is replaced after
``settings.worker_max_tasks`` calls (memory stays flat), runs one BLAS thread, keeps the memory its calls free
for the next (`keep_freed_memory`), and exits when the server process is gone. One request cannot take the
server's memory: while a call runs, its wait checks the worker's resident memory every ``WATCH_INTERVAL_S``
and stops the worker past ``worker_memory_bytes`` (the call fails with `WorkerOverMemory`; Linux gives no
event for a resident size crossing a bound outside a cgroup, so this one check polls, and only busy workers),
and an address-space cap (``RLIMIT_AS``, ``worker_address_space_bytes``) makes a single huge allocation fail
at once. The call's end and a worker's death wake the wait at once (the executor watches its process's
sentinel). The worker writes its pid into a shared slot at start, so the server can kill exactly that process
(a call whose caller gave up, a job past its deadline, shutdown) without reading the executor's private state.

A `WorkerPool` hands each call to a free worker. Worker processes are named `gaitlab-job-N` (jobs) and
`gaitlab-live-N` (interactive requests) in `ps`. When the worker dies mid-call (killed, out of memory) the
pool starts a new executor for that worker and raises `WorkerDied`; calls on the other workers go on.
"""

from __future__ import annotations

import asyncio
import logging
import multiprocessing
import os
import resource
import signal
import threading
import time
from collections.abc import Awaitable, Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from .settings import Settings

log = logging.getLogger("gaitlab.service")


WATCH_INTERVAL_S = 0.2
MMAP_THRESHOLD_BYTES = 32 * 2**20  # glibc's largest: blocks above it are still mapped and unmapped
TRIM_THRESHOLD_BYTES = 256 * 2**20  # free memory a worker keeps at the top of its heap
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # mallopt parameters (malloc.h)


class WorkerDied(Exception):
    """The worker process running a call died (killed, out of memory, crashed)."""


class WorkerOverMemory(WorkerDied):
    """The pool stopped the worker during the call: its resident memory passed ``limit_bytes``."""

    def __init__(self, limit_bytes: int) -> None:
        super().__init__(
            f"the call needed more than {limit_bytes} bytes of memory (worker_memory_bytes); its worker was stopped"
        )
        self.limit_bytes = limit_bytes


def resident_bytes(pid: int) -> int:
    """Resident set size of a process (Linux /proc; 0 when unknown)."""
    try:
        with open(f"/proc/{pid}/statm") as handle:
            return int(handle.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return 0


def keep_freed_memory() -> None:
    """Keep the memory a call frees in the worker's heap for the next call, rather than returning it to the
    kernel and faulting it in again, zeroed, page by page (glibc ``mallopt``; nothing elsewhere).

    By default glibc maps each block over its adaptive mmap threshold on its own and trims the heap's free
    top past twice that threshold. A 9-link 30-cycle analysis then took 17,000-20,000 page faults and
    0.1-0.5 s of system time per job (10-40 % of its CPU, the most under load); with the thresholds fixed
    here, about 1,500 and 0.01 s (RESULTS.md ``## Service``). The worker holds its heap at its largest call's
    size, at most ``TRIM_THRESHOLD_BYTES`` above what is in use. numpy's transparent huge pages (arrays of
    4 MiB and more) are turned off too: the kernel compacts memory to provide them, 0.5-0.7 s of system time
    on a worker's first analysis on this shared machine against 0.1-0.2 s with 4 KiB pages, the same later;
    the cost is more faults on arrays above 32 MiB, which are still mapped and unmapped each time."""
    import ctypes
    import importlib

    try:
        multiarray = importlib.import_module("numpy._core.multiarray")
    except ImportError:  # numpy 1.x
        multiarray = importlib.import_module("numpy.core.multiarray")
    multiarray._set_madvise_hugepage(False)
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # not glibc
        return
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)
    mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES)


def _init_worker(parent: int, pid_slot: Any, memory_bytes: int | None, title: str) -> None:
    """Worker initializer: publish the pid, name the process (``ps`` shows e.g. ``gaitlab-job-0``), one BLAS
    thread, freed memory kept for the next call (keep_freed_memory), the memory cap, and exit as soon as the
    server process is gone (e.g. after kill -9), so no orphan keeps running a job that the restarted server
    runs again."""
    from gaitlab.workers import single_threaded_worker

    pid_slot.value = os.getpid()
    try:
        with open("/proc/self/comm", "w") as comm:
            comm.write(title[:15])
    except OSError:  # not Linux: the name is only for operators
        pass
    single_threaded_worker()
    keep_freed_memory()
    if memory_bytes:
        resource.setrlimit(resource.RLIMIT_AS, (memory_bytes, memory_bytes))

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="die-with-parent", daemon=True).start()


def _is_child(pid: int) -> bool:
    """Whether ``pid`` is still a child of this process (so a recycled pid is never signalled)."""
    try:
        with open(f"/proc/{pid}/stat") as handle:
            return int(handle.read().rsplit(")", 1)[1].split()[1]) == os.getpid()
    except (OSError, ValueError, IndexError):
        return False


class Worker:
    """One worker process behind its own single-process executor."""

    def __init__(self, settings: Settings, name: str) -> None:
        self.name = name
        self._settings = settings
        self._context = multiprocessing.get_context("spawn")
        self._pid = self._context.RawValue("q", 0)
        self.over_memory = False
        self.executor = self._new_executor()

    def _new_executor(self) -> ProcessPoolExecutor:
        self._pid.value = 0
        self.over_memory = False
        return ProcessPoolExecutor(
            max_workers=1,
            mp_context=self._context,
            initializer=_init_worker,
            initargs=(os.getpid(), self._pid, self._settings.worker_address_space_bytes, f"gaitlab-{self.name}"),
            max_tasks_per_child=self._settings.worker_max_tasks,
        )

    @property
    def pid(self) -> int | None:
        """The worker process's pid, once it has started."""
        return self._pid.value or None

    def died(self, error: BaseException) -> WorkerDied | None:
        """None: a dead process shows as BrokenProcessPool, which `WorkerPool.run` handles itself."""
        return None

    def kill(self) -> None:
        """SIGKILL the worker process (the executor then reports the pool broken)."""
        pid = self.pid
        if pid and _is_child(pid):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass

    def renew(self) -> None:
        """Replace a broken executor by a new one (its process starts on the next call)."""
        old, self.executor = self.executor, self._new_executor()
        old.shutdown(wait=False, cancel_futures=True)

    def close(self) -> None:
        """Stop the process at once (a running call is abandoned) and release the executor's resources."""
        self.kill()
        self.executor.shutdown(wait=True, cancel_futures=True)


def dask_worker_options(settings: Settings, lifetime_s: float = 3600.0) -> dict[str, Any]:
    """This service's worker bounds as the dask.distributed worker options that offer them, for a
    ``LocalCluster(n_workers=N, processes=True, **options)`` or the ``dask worker`` flags ``--nthreads 1
    --memory-limit BYTES --lifetime SECONDSs --lifetime-restart``: one call at a time per worker process, the
    nanny restarts a worker past 95% of ``memory_limit`` (``worker_memory_bytes``; dask's
    ``distributed.worker.memory.terminate``), and each worker is restarted after ``lifetime_s`` (dask counts
    no calls per worker: its lifetime stands in for ``worker_max_tasks``)."""
    return {
        "threads_per_worker": 1,
        "memory_limit": settings.worker_memory_bytes or 0,
        "lifetime": f"{lifetime_s:g}s",
        "lifetime_stagger": f"{lifetime_s / 10:g}s",
        "lifetime_restart": True,
    }


def unbounded_workers(client: Any) -> list[str]:
    """The cluster's workers that lack a bound of `dask_worker_options` (no memory limit, or more than one
    thread, so calls share a process and its memory), each with what it lacks."""
    found = []
    for address, info in client.scheduler_info(n_workers=-1)["workers"].items():
        lacks = [
            *(["no memory_limit"] if not info.get("memory_limit") else []),
            *([f"{info['nthreads']} threads"] if info.get("nthreads", 1) > 1 else []),
        ]
        if lacks:
            found.append(f"{address}: {', '.join(lacks)}")
    return found


class ClusterWorkersDied(WorkerDied):
    """Every Dask worker that ran the call died (killed, crashed, or restarted by its nanny past its
    ``memory_limit``) and the scheduler gave up after its allowed failures: not worth another attempt."""

    def __init__(self, attempts: int, memory_limit: int | None) -> None:
        limit = f", or past their memory_limit of {memory_limit} bytes" if memory_limit else ""
        super().__init__(
            f"the Dask workers running the call died on each of its {attempts} attempts (killed, crashed{limit})"
        )
        self.memory_limit = memory_limit


class ClusterSlot:
    """A stand-in `Worker` for one call at a time on a dask.distributed cluster, whose workers (started with
    `dask_worker_options`) have their own memory cap and recycling. ``kill`` stops the slot's call: it is
    cancelled and the Dask worker running it restarted through its nanny (a running task's thread cannot
    be stopped otherwise)."""

    def __init__(self, client: Any, name: str) -> None:
        self.name = name
        self.executor = self
        self.pid: int | None = None
        self.over_memory = False
        self._client = client
        self._task: Any = None  # the distributed.Future of the call in progress

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        """Send ``fn(*args)`` to the cluster; a Future of its outcome, running from the start (so cancelling
        it does not pretend to stop the task: only `kill` does)."""
        task = self._task = self._client.submit(fn, *args, pure=False)
        outcome: Future = Future()
        outcome.set_running_or_notify_cancel()

        def finished(task: Any) -> None:  # in a thread of the client's
            try:
                outcome.set_result(task.result())
            except BaseException as exc:
                outcome.set_exception(exc)

        task.add_done_callback(finished)
        return outcome

    def died(self, error: BaseException) -> WorkerDied | None:
        """The `WorkerDied` that a call's ``error`` stands for (None when the call itself failed)."""
        from distributed import KilledWorker

        if not isinstance(error, KilledWorker):
            return None
        return ClusterWorkersDied(error.allowed_failures + 1, getattr(error.last_worker, "memory_limit", None))

    def kill(self) -> None:
        task = self._task
        if task is not None and not task.done():
            threading.Thread(target=self._stop, args=(task,), name=f"stop-{self.name}", daemon=True).start()

    def _stop(self, task: Any) -> None:
        try:
            running_on = [where for where, keys in self._client.processing().items() if task.key in keys]
            task.cancel()
            if running_on:
                self._client.restart_workers(running_on, raise_for_error=False)
            log.warning("slot %s: call stopped, Dask worker(s) %s restarted", self.name, running_on)
        except Exception as exc:  # the cluster is gone or busy: its own timeouts apply
            log.warning("slot %s: could not stop its call on the cluster: %r", self.name, exc)

    def renew(self) -> None:
        pass

    def close(self) -> None:
        pass


class WorkerPool:
    """Runs calls on ``size`` workers, at most one call per worker at a time."""

    def __init__(
        self,
        workers: Sequence[Worker | ClusterSlot],
        warm: Callable[[], Any] | None = None,
        memory_bytes: int | None = None,
    ) -> None:
        self.workers: list[Worker | ClusterSlot] = list(workers)
        self._warm = warm
        self.memory_bytes = memory_bytes
        self.closing = False  # set before a shutdown: a worker lost then is not replaced
        self._free: asyncio.Queue[Any] = asyncio.Queue()
        for worker in self.workers:
            self._free.put_nowait(worker)

    @classmethod
    def local(cls, settings: Settings, size: int, name: str, warm: Callable[[], Any] | None = None) -> WorkerPool:
        """``warm`` runs first in every new worker process (e.g. imports), also in the one replacing a dead one."""
        return cls([Worker(settings, f"{name}-{k}") for k in range(size)], warm, settings.worker_memory_bytes)

    @classmethod
    def cluster(cls, client: Any, size: int, name: str) -> WorkerPool:
        """``size`` slots on a dask.distributed cluster (a ``Client``), which runs its own workers."""
        return cls([ClusterSlot(client, f"{name}-{k}") for k in range(size)])

    async def _outcome(self, worker: Worker | ClusterSlot, future: Future) -> Any:
        """The result of ``future`` running on ``worker``, the moment it is done; meanwhile, every
        ``WATCH_INTERVAL_S``, the worker is stopped if its resident memory passed ``memory_bytes`` (the future
        then fails with BrokenProcessPool)."""
        waiting = asyncio.wrap_future(future)
        try:
            while not waiting.done():
                await asyncio.wait({waiting}, timeout=WATCH_INTERVAL_S if self.memory_bytes else None)
                limit, pid = self.memory_bytes, worker.pid
                if limit and pid and not waiting.done() and not worker.over_memory and resident_bytes(pid) > limit:
                    log.warning("worker %s (pid %s) passed %d bytes resident; stopping it", worker.name, pid, limit)
                    worker.over_memory = True
                    worker.kill()
            return waiting.result()
        finally:
            waiting.cancel()  # given up (cancelled, timed out): nobody is left to read its outcome

    def _replace(self, worker: Worker | ClusterSlot) -> None:
        """Give ``worker`` a new process and put it back in service once ``warm`` has run there (callers wait
        for a free worker meanwhile, rather than on a cold one that their own time limit would kill again)."""
        if self.closing:
            return
        worker.renew()
        if self._warm is None:
            self._free.put_nowait(worker)
            return
        warming = asyncio.wrap_future(worker.executor.submit(self._warm))

        def back(done: asyncio.Future) -> None:
            error = None if done.cancelled() else done.exception()
            if isinstance(error, BrokenProcessPool):  # killed while starting: start another
                self._replace(worker)
                return
            if error is not None:
                log.warning("worker %s did not start: %s", worker.name, error)
            self._free.put_nowait(worker)

        warming.add_done_callback(back)

    async def run(
        self,
        fn: Callable[..., Any],
        *args: Any,
        timeout: float | None = None,
        started: Callable[[], Awaitable[None]] | None = None,
    ) -> Any:
        """Run ``fn(*args)`` on the next free worker (``started()`` is awaited once the call is on it, while it
        runs: e.g. a job's 'running' written to SQLite does not keep the worker waiting). A worker that dies
        raises `WorkerDied` (and is replaced); when the caller is cancelled, ``timeout`` passes or
        ``started()`` fails, the worker is killed at once (its work is abandoned, nothing of it runs on) and
        replaced, and the cancellation, TimeoutError or error propagates."""
        worker = await self._free.get()
        healthy, future = True, None
        try:
            try:
                future = worker.executor.submit(fn, *args)
                if started is not None:
                    await started()
                return await asyncio.wait_for(self._outcome(worker, future), timeout)
            except BrokenProcessPool:
                healthy = False
                if worker.over_memory and self.memory_bytes:
                    raise WorkerOverMemory(self.memory_bytes) from None
                log.warning(
                    "worker %s (pid %s) died during %s; starting a new one",
                    worker.name,
                    worker.pid,
                    getattr(fn, "__name__", fn),
                )
                raise WorkerDied(f"the worker process died during {getattr(fn, '__name__', 'a call')}") from None
            except (asyncio.CancelledError, TimeoutError):
                if future is not None and not future.done():
                    worker.kill()
                    healthy = False
                raise
            except Exception as exc:
                died = worker.died(exc)
                if died is None:
                    if future is not None and not future.done():  # started() failed: nobody awaits the call
                        worker.kill()
                        healthy = False
                    raise
                log.warning("%s during %s", died, getattr(fn, "__name__", fn))
                raise died from None
        finally:
            if healthy:
                self._free.put_nowait(worker)
            else:
                self._replace(worker)

    def close(self) -> None:
        """Stop every worker process at once (a running call is abandoned)."""
        self.closing = True
        for worker in self.workers:
            worker.close()
