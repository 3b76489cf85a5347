"""The job runner on a Dask cluster (GAITLAB_DASK_SCHEDULER) instead of the local process pool."""

from __future__ import annotations

import asyncio
import os
import time

from service import tasks
from service.jobs import JobRunner
from service.settings import Settings
from service.storage import Storage


def test_jobs_run_on_a_dask_scheduler(tmp_path):
    from distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        settings = Settings(data_dir=tmp_path, workers=1, dask_scheduler=cluster.scheduler_address)
        storage = Storage(tmp_path)

        async def use():
            runner = JobRunner(storage, settings)
            await runner.start()
            try:
                pid = await runner.call(tasks.warm)
                job = storage.add_job("t", "analysis", {"dataset_id": "ds_gone", "cost": "identity",
                                                         "direction": "x"}, "an")
                runner.submit(job)
                await runner.wait(job, 30)
                return pid, storage.get_job(job)
            finally:
                await runner.stop()

        pid, job = asyncio.run(use())
        storage.close()
    assert pid != os.getpid()  # ran in the Dask worker process
    assert job["status"] == "failed" and job["error"]["status"] == 422 and "deleted" in job["error"]["detail"]


def test_a_timed_out_job_stops_and_frees_its_worker(tmp_path):
    """With one worker and a 1 s job limit, a long simulated optimization fails with 504 and the same worker
    process then runs the next job at once (it does not run on in the background)."""
    settings = Settings(data_dir=tmp_path, workers=1, job_timeout_s=1.0)
    storage = Storage(tmp_path)

    async def use():
        runner = JobRunner(storage, settings)
        await runner.start()
        try:
            before = await runner.call(tasks.warm)
            long = storage.add_job("t", "optimization", {"links": 9, "start": "pair:1,6", "iterations": 200,
                                                          "cycles": 30, "seed": 0, "noise_scale": 1.0,
                                                          "step": "trust", "cost": "swimmer"}, "op")
            short = storage.add_job("t", "analysis", {"dataset_id": "ds_gone", "cost": "identity",
                                                      "direction": "x"}, "an")
            start = time.monotonic()
            runner.submit(long)
            runner.submit(short)
            await runner.wait(long, 60)
            await runner.wait(short, 60)
            elapsed = time.monotonic() - start
            after = await runner.call(tasks.warm)
            return before, after, elapsed, storage.get_job(long), storage.get_job(short)
        finally:
            await runner.stop()

    before, after, elapsed, long, short = asyncio.run(use())
    storage.close()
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
    settings = Settings(data_dir=tmp_path, workers=1)
    storage = Storage(tmp_path)

    async def use():
        runner = JobRunner(storage, settings)
        await runner.start()
        try:
            return await runner.call(_blas_threads)
        finally:
            await runner.stop()

    assert asyncio.run(use()) == 1
    storage.close()
