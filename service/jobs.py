"""The job runner: CPU work in worker processes (or on a Dask cluster), never on the event loop.

Two pools (service.pools): ``settings.workers`` job workers run analyses and simulated optimizations, and
``settings.interactive_workers`` run the short calls of interactive requests (uploads, simulations, ask/tell,
recordings), so those never wait behind an analysis.

Jobs live in SQLite. A job is ``queued`` until a job worker takes it, ``running`` while it is there, then
``done`` or ``failed`` with a reason. A job whose worker died (killed, out of memory) runs once more, then
fails with the reason; the others are untouched (each worker is its own process pool). A job past its time
limit is stopped in its worker (tasks.time_limit); if the worker does not stop it, the worker is killed. A
failed or timed-out job's files are removed at once. On a Dask cluster (service.pools.ClusterSlot) the
scheduler itself retries a job whose worker died on other workers, so such a job then fails at once with the
reason, and a job past its time limit has its Dask worker restarted. At start, jobs a crash left ``queued``
run again and jobs left ``running`` run again until ``job_max_attempts`` starts were interrupted, then are
marked failed.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from typing import Any

from . import tasks
from .pools import ClusterWorkersDied, WorkerDied, WorkerOverMemory, WorkerPool, unbounded_workers
from .problems import Problem, worker_died
from .settings import Settings
from .storage import Storage

log = logging.getLogger("gaitlab.service")
TIMEOUT_GRACE_S = 30.0  # past a job's limit, how long the server waits for its worker to report the timeout


class JobRunner:
    """Dispatches persisted jobs to the job pool, at most one per job worker (the pool's bound; a spare slot
    dispatches the next job while another records the last one); runs interactive calls."""

    def __init__(self, storage: Storage, settings: Settings) -> None:
        self.storage = storage
        self.settings = settings
        self.jobs: WorkerPool | None = None
        self.interactive: WorkerPool | None = None
        self._client: Any = None
        self._queue: asyncio.Queue[str] = asyncio.Queue()
        self._slots: list[asyncio.Task] = []
        self._events: dict[str, asyncio.Event] = {}
        self._warm: asyncio.Task | None = None

    def _make_pools(self) -> tuple[WorkerPool, WorkerPool]:
        """The pool for jobs and the pool for interactive requests."""
        settings = self.settings
        if settings.dask_scheduler:
            from distributed import Client

            self._client = Client(settings.dask_scheduler, timeout="10s")
            for worker in unbounded_workers(self._client):
                log.warning("Dask worker %s: start it with service.pools.dask_worker_options", worker)
            return (
                WorkerPool.cluster(self._client, settings.workers, "job"),
                WorkerPool.cluster(self._client, settings.interactive_workers, "live"),
            )
        return (
            WorkerPool.local(settings, settings.workers, "job", tasks.warm),
            WorkerPool.local(settings, settings.interactive_workers, "live", tasks.warm),
        )

    async def start(self) -> dict[str, int]:
        self.jobs, self.interactive = self._make_pools()
        recovered = {"requeued": 0, "failed": 0}
        for job in await asyncio.to_thread(self.storage.active_jobs):
            if job["status"] == "running":
                if job["attempts"] >= self.settings.job_max_attempts:
                    await asyncio.to_thread(
                        self._fail,
                        job["id"],
                        {
                            "status": 500,
                            "title": "Job interrupted",
                            "detail": f"the server stopped during each of {job['attempts']} attempts; not retried",
                        },
                    )
                    recovered["failed"] += 1
                    continue
                await asyncio.to_thread(
                    self.storage.requeue, job["id"], f"attempt {job['attempts']} interrupted by a server stop; re-run"
                )
            recovered["requeued"] += 1
            self._queue.put_nowait(job["id"])
        self._warm = asyncio.create_task(self._warm_up())
        # one slot more than workers: while a slot writes a finished job to SQLite, another hands the next job
        # to the worker just freed (the pool still runs one call per worker)
        self._slots = [asyncio.create_task(self._slot()) for _ in range(self.settings.workers + 1)]
        return recovered

    async def _warm_up(self) -> None:
        """Start every worker process and import the library there before answering ready."""
        assert self.jobs is not None and self.interactive is not None
        await asyncio.gather(
            *(self.jobs.run(tasks.warm) for _ in self.jobs.workers),
            *(self.interactive.run(tasks.warm) for _ in self.interactive.workers),
        )

    async def stop(self) -> None:
        """Stop at once: running jobs stay 'running' in SQLite and run again at the next start."""
        for pool in (self.jobs, self.interactive):
            if pool is not None:
                pool.closing = True
        for task in [*self._slots, self._warm]:
            if task is not None:
                task.cancel()
        await asyncio.gather(*self._slots, *([self._warm] if self._warm else []), return_exceptions=True)
        for pool in (self.jobs, self.interactive):
            if pool is not None:
                await asyncio.to_thread(pool.close)
        if self._client is not None:
            self._client.close()

    def waiting_for(self) -> list[str]:
        """What the runner still needs before it can take a job; empty when it can. Workers still starting
        and importing the library (the warm-up) do not hold it back: a job queued meanwhile starts as soon
        as its worker has, as it would on a warm pool."""
        waits = []
        if self.jobs is None:
            waits.append("the job workers are not started")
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
        job = await asyncio.to_thread(self.storage.get_job, job_id)
        if job is None or job["status"] not in ("queued", "running"):
            return
        try:
            await asyncio.wait_for(event.wait(), timeout)
        except TimeoutError:
            pass

    async def call(self, fn: Callable[..., Any], *args: Any) -> Any:
        """Run one short function of an interactive request on the interactive pool and await it; a worker
        that dies meanwhile is answered 503 + Retry-After (the pool has already replaced it)."""
        assert self.interactive is not None
        try:
            return await self.interactive.run(fn, *args)
        except WorkerOverMemory as exc:
            raise Problem(
                413, str(exc), title="Over the memory limit", limits={"memory_bytes": exc.limit_bytes}
            ) from None
        except WorkerDied:
            raise worker_died() from None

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

    def _fail(self, job_id: str, error: dict[str, Any]) -> None:
        self.storage.finish_job(job_id, None, error)
        self.storage.remove_job_files(job_id)

    async def _run(self, job_id: str) -> None:
        assert self.jobs is not None
        job = await asyncio.to_thread(self.storage.get_job, job_id)
        if job is None or job["status"] != "queued":
            return
        attempt = job["attempts"] + 1
        limit = self.settings.job_timeout_s

        async def started() -> None:  # 'running' once a worker has it
            await asyncio.to_thread(self.storage.mark_running, job_id)

        try:  # the worker stops the job at the limit (tasks.time_limit); this deadline is the backstop
            outcome = await self.jobs.run(
                tasks.run_job,
                job["kind"],
                str(self.storage.root),
                job_id,
                job["params"],
                limit,
                timeout=limit + TIMEOUT_GRACE_S,
                started=started,
            )
        except TimeoutError:  # the pool killed the worker
            outcome = {
                "error": {
                    "status": 504,
                    "title": "Job timed out",
                    "detail": f"no result within {limit:g} s; the worker was stopped",
                }
            }
        except WorkerOverMemory as exc:  # not retried: it would need the same memory again
            outcome = {
                "error": {
                    "status": 413,
                    "title": "Over the memory limit",
                    "detail": str(exc),
                    "limits": {"memory_bytes": exc.limit_bytes},
                }
            }
        except ClusterWorkersDied as exc:  # not retried: the scheduler has already tried it on several workers
            outcome = {"error": {"status": 500, "title": "Worker died", "detail": str(exc)}}
            if exc.memory_limit:
                outcome["error"]["limits"] = {"memory_bytes": exc.memory_limit}
        except WorkerDied:
            if attempt < self.settings.job_max_attempts:
                await asyncio.to_thread(
                    self.storage.requeue,
                    job_id,
                    f"attempt {attempt}: the worker process died (killed or out of memory); re-run",
                )
                self._queue.put_nowait(job_id)
                return
            outcome = {
                "error": {
                    "status": 500,
                    "title": "Worker died",
                    "detail": (
                        f"the worker process running this job died on each of {attempt} attempts (killed or crashed)"
                    ),
                }
            }
        except Exception as exc:
            log.exception("job %s failed in the executor", job_id)
            outcome = {"error": {"status": 500, "title": "Job failed", "detail": f"{type(exc).__name__}: {exc}"}}
        error = outcome.get("error")
        if error and "trace" in error:
            log.error("job %s: %s\n%s", job_id, error["detail"], error.pop("trace"))
        if error:
            await asyncio.to_thread(self._fail, job_id, error)
        else:
            await asyncio.to_thread(self.storage.finish_job, job_id, outcome.get("result"), None)
        log.info("job %s %s", job_id, f"failed ({error['status']} {error['title']})" if error else "done")
