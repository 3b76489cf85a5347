"""The job runner on a Dask cluster (GAITLAB_DASK_SCHEDULER) instead of the local process pool."""

from __future__ import annotations

import asyncio
import os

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
