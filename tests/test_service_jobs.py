"""The job runner against real executors: a Dask cluster (GAITLAB_DASK_SCHEDULER) and the local process pool."""

from __future__ import annotations

import asyncio
import os
import time

from service import tasks
from service.jobs import JobRunner
from service.settings import Settings
from service.storage import Storage

GONE = {"dataset_id": "ds_gone", "cost": "identity", "direction": "x"}  # an analysis that fails at once (422)


def with_runner(settings: Settings, work):
    """Start a JobRunner over a real Storage in settings.data_dir, await work(runner, storage), stop it."""
    storage = Storage(settings.data_dir)

    async def use():
        runner = JobRunner(storage, settings)
        await runner.start()
        try:
            return await work(runner, storage)
        finally:
            await runner.stop()

    try:
        return asyncio.run(use())
    finally:
        storage.close()


def test_jobs_run_on_a_dask_scheduler(tmp_path):
    from distributed import LocalCluster

    async def work(runner, storage):
        pid = await runner.call(tasks.warm)
        job = storage.add_job("t", "analysis", GONE, "an")
        runner.submit(job)
        await runner.wait(job, 30)
        return pid, storage.get_job(job)

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        settings = Settings(data_dir=tmp_path, workers=1, dask_scheduler=cluster.scheduler_address)
        pid, job = with_runner(settings, work)
    assert pid != os.getpid()  # ran in the Dask worker process
    assert job["status"] == "failed" and job["error"]["status"] == 422 and "deleted" in job["error"]["detail"]


def test_a_timed_out_job_stops_and_frees_its_worker(tmp_path):
    """With one worker and a 1 s job limit, a long simulated optimization fails with 504 and the same worker
    process then runs the next job at once (it does not run on in the background)."""

    async def work(runner, storage):
        before = await runner.call(tasks.warm)
        long = storage.add_job(
            "t",
            "optimization",
            {
                "links": 9,
                "start": "pair:1,6",
                "iterations": 200,
                "cycles": 30,
                "seed": 0,
                "noise_scale": 1.0,
                "step": "trust",
                "cost": "swimmer",
            },
            "op",
        )
        short = storage.add_job("t", "analysis", GONE, "an")
        start = time.monotonic()
        runner.submit(long)
        runner.submit(short)
        await runner.wait(long, 60)
        await runner.wait(short, 60)
        elapsed = time.monotonic() - start
        after = await runner.call(tasks.warm)
        return before, after, elapsed, storage.get_job(long), storage.get_job(short)

    before, after, elapsed, long, short = with_runner(Settings(data_dir=tmp_path, workers=1, job_timeout_s=1.0), work)
    assert long["status"] == "failed" and long["error"]["status"] == 504 and "1 s" in long["error"]["detail"]
    assert short["status"] == "failed" and short["error"]["status"] == 422  # it ran: the dataset is gone
    assert elapsed < 10  # 200 nine-link trials take minutes: the worker stopped the first job at its limit
    assert after == before  # the same worker process, not a replacement
    assert not list((tmp_path / "recordings").glob("*"))  # nothing half-written


def _blas_threads() -> int:
    import scipy.linalg  # noqa: F401  (scipy's own OpenBLAS, loaded after the worker started)
    from threadpoolctl import threadpool_info

    return max((info["num_threads"] for info in threadpool_info()), default=1)


def test_process_pool_workers_run_single_threaded_blas(tmp_path):
    """The job workers share the machine's cores: each runs one BLAS thread (oversubscribed OpenBLAS threads
    spin and multiply the CPU time of every analysis under load)."""

    async def work(runner, storage):
        return await runner.call(_blas_threads)

    assert with_runner(Settings(data_dir=tmp_path, workers=1), work) == 1
