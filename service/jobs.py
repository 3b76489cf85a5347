"""The job runner: CPU work in a process pool (or on a Dask cluster), never on the event loop.

Jobs live in SQLite. A job is ``queued`` until a worker slot takes it, ``running`` while it is in the
executor, then ``done`` or ``failed`` with a reason. At start, jobs a crash left ``queued`` run again and
jobs left ``running`` run again until ``job_max_attempts`` starts were interrupted, then are marked failed.
"""

from __future__ import annotations

import asyncio
import logging
import multiprocessing
import os
import threading
import time
from concurrent.futures import Executor, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Callable

from . import tasks
from .settings import Settings
from .storage import Storage

log = logging.getLogger("gaitlab.service")
TIMEOUT_GRACE_S = 30.0  # past a job's limit, how long the server waits for its worker to report the timeout


def make_executor(settings: Settings) -> tuple[Executor, Any]:
    """A process pool, or a Dask ``ClientExecutor`` when ``GAITLAB_DASK_SCHEDULER`` names a scheduler."""
    if settings.dask_scheduler:
        from distributed import Client

        client = Client(settings.dask_scheduler, timeout="10s")
        return client.get_executor(pure=False), client
    context = multiprocessing.get_context("spawn")  # workers are the server's own children (see _init_worker)
    return ProcessPoolExecutor(max_workers=settings.workers, mp_context=context, initializer=_init_worker,
                               initargs=(os.getpid(),)), None


def _init_worker(parent: int) -> None:
    """Worker initializer: one BLAS thread per worker (the workers share the machine's cores), and exit as
    soon as the server process is gone (e.g. after kill -9), so no orphan keeps running a job that the
    restarted server runs again."""
    from gaitlab.workers import single_threaded_worker

    single_threaded_worker()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="die-with-parent", daemon=True).start()


class JobRunner:
    """Dispatches persisted jobs to the executor with at most ``settings.workers`` running at once."""

    def __init__(self, storage: Storage, settings: Settings) -> None:
        self.storage = storage
        self.settings = settings
        self.executor: Executor | None = None
        self._client: Any = None
        self._queue: asyncio.Queue[str] = asyncio.Queue()
        self._slots: list[asyncio.Task] = []
        self._events: dict[str, asyncio.Event] = {}
        self._warm: asyncio.Task | None = None

    async def start(self) -> dict[str, int]:
        self.executor, self._client = make_executor(self.settings)
        recovered = {"requeued": 0, "failed": 0}
        for job in self.storage.active_jobs():
            if job["status"] == "running":
                if job["attempts"] >= self.settings.job_max_attempts:
                    self.storage.finish_job(job["id"], None, {
                        "status": 500, "title": "Job interrupted",
                        "detail": f"the server stopped during each of {job['attempts']} attempts; not retried"})
                    recovered["failed"] += 1
                    continue
                self.storage.requeue(job["id"], f"attempt {job['attempts']} interrupted by a server stop; re-run")
            recovered["requeued"] += 1
            self._queue.put_nowait(job["id"])
        self._warm = asyncio.create_task(self._warm_up())
        self._slots = [asyncio.create_task(self._slot()) for _ in range(self.settings.workers)]
        return recovered

    async def _warm_up(self) -> None:
        """Start every worker process and import the library there before answering ready."""
        await asyncio.gather(*(self.call(tasks.warm) for _ in range(self.settings.workers)))

    async def stop(self) -> None:
        for slot in [*self._slots, self._warm]:
            slot.cancel()
        await asyncio.gather(*self._slots, return_exceptions=True)
        if isinstance(self.executor, ProcessPoolExecutor):
            # Running jobs stay 'running' in SQLite and run again at the next start: do not wait for them.
            for process in list((self.executor._processes or {}).values()):
                process.terminate()
            self.executor.shutdown(wait=False, cancel_futures=True)
        elif self.executor is not None:  # a Dask ClientExecutor
            self.executor.shutdown(wait=False)
        if self._client is not None:
            self._client.close()

    def waiting_for(self) -> list[str]:
        """What the runner still needs before it can take a job; empty when it can. Workers still starting
        and importing the library (the warm-up) do not hold it back: a job queued meanwhile starts as soon
        as its worker has, as it would on a warm pool."""
        waits = []
        if self.executor is None:
            waits.append("the job executor is not started")
        if not self._slots or any(s.done() for s in self._slots):
            waits.append("the job slots are not running")
        if self._warm is not None and self._warm.done() and not self._warm.cancelled() and self._warm.exception():
            waits.append(f"the job workers failed to start: {self._warm.exception()!r}")
        return waits

    @property
    def warming(self) -> bool:
        """True while the worker processes are still starting (see waiting_for)."""
        return self._warm is not None and not self._warm.done()

    def submit(self, job_id: str) -> None:
        """Queue a job already stored as ``queued``."""
        self._queue.put_nowait(job_id)

    async def wait(self, job_id: str, timeout: float) -> None:
        """Return when the job ends or ``timeout`` passes."""
        event = self._events.setdefault(job_id, asyncio.Event())
        job = self.storage.get_job(job_id)
        if job is None or job["status"] not in ("queued", "running"):
            return
        try:
            await asyncio.wait_for(event.wait(), timeout)
        except TimeoutError:
            pass

    async def call(self, fn: Callable[..., Any], *args: Any) -> Any:
        """Run one function in the executor and await it (for short synchronous requests)."""
        loop = asyncio.get_running_loop()
        try:
            return await loop.run_in_executor(self.executor, fn, *args)
        except BrokenProcessPool:
            self._renew()
            raise

    def _renew(self) -> None:
        log.error("a worker process died; starting a new pool")
        if self._client is None:
            old = self.executor
            self.executor, _ = make_executor(self.settings)
            if old is not None:
                old.shutdown(wait=False, cancel_futures=True)

    async def _slot(self) -> None:
        while True:
            job_id = await self._queue.get()
            try:
                await self._run(job_id)
            except asyncio.CancelledError:
                raise
            except Exception:  # a bug in the runner must not stop the slot
                log.exception("job %s: runner error", job_id)
            finally:
                event = self._events.pop(job_id, None)
                if event is not None:
                    event.set()

    async def _run(self, job_id: str) -> None:
        job = self.storage.get_job(job_id)
        if job is None or job["status"] != "queued":
            return
        self.storage.mark_running(job_id)
        limit = self.settings.job_timeout_s
        try:  # the worker stops the job at the limit (tasks.time_limit); this deadline is the backstop
            outcome = await asyncio.wait_for(
                self.call(tasks.run_job, job["kind"], str(self.storage.root), job_id, job["params"], limit),
                limit + TIMEOUT_GRACE_S)
        except TimeoutError:
            outcome = {"error": {"status": 504, "title": "Job timed out",
                                 "detail": f"no result within {limit:g} s (the worker did not stop it)"}}
        except BrokenProcessPool:
            outcome = {"error": {"status": 500, "title": "Worker died",
                                 "detail": "the worker process running this job died (out of memory?)"}}
        except Exception as exc:
            log.exception("job %s failed in the executor", job_id)
            outcome = {"error": {"status": 500, "title": "Job failed", "detail": f"{type(exc).__name__}: {exc}"}}
        if "trace" in (outcome.get("error") or {}):
            log.error("job %s: %s\n%s", job_id, outcome["error"]["detail"], outcome["error"]["trace"])
        self.storage.finish_job(job_id, outcome.get("result"), outcome.get("error"))
        log.info("job %s %s", job_id, "failed" if outcome.get("error") else "done")
