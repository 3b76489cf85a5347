"""Crashes: kill -9 the server (and its workers) during an upload and during a running analysis, restart."""

from __future__ import annotations

import asyncio
import os
import signal
import threading
import time

import httpx
import psutil
import pytest

from service.jobs import JobRunner
from service.settings import Settings
from service.storage import Storage
from tests.service_fixtures import KEY_A, PARQUET, Server, parquet_bytes, simulated_frame, wait_for


@pytest.fixture(scope="module")
def crashy(tmp_path_factory):
    server = Server(tmp_path_factory.mktemp("crash") / "data", env={"GAITLAB_API_KEYS": KEY_A}, workers=1)
    yield server.start()
    server.stop()


def test_kill_during_upload_and_during_analysis(crashy):
    frame = simulated_frame(links=3, cycles=20, seed=11, gait="serpenoid:1,-0.5")
    body = parquet_bytes(frame)
    with crashy.client() as c:
        stored = c.post("/v1/datasets", content=body, headers=PARQUET).json()["id"]
        queued = c.post("/v1/analyses", json={"dataset_id": stored, "cost": "measured"}).json()["id"]
    tmp = crashy.data_dir / "tmp"

    def slow_body():
        yield body[: len(body) // 2]
        time.sleep(30)  # the server dies meanwhile
        yield body[len(body) // 2 :]

    def upload():
        try:
            httpx.post(
                crashy.url + "/v1/datasets",
                content=slow_body(),
                headers={**PARQUET, "Authorization": f"Bearer {KEY_A}"},
                timeout=60,
            )
        except httpx.TransportError:
            pass

    uploader = threading.Thread(target=upload, daemon=True)
    uploader.start()
    wait_for(lambda: any(p.stat().st_size > 0 for p in tmp.iterdir()), timeout=30)  # half a table on disk
    with crashy.client() as c:
        wait_for(lambda: c.get(f"/v1/analyses/{queued}").json()["status"] == "running", timeout=30)
    workers = psutil.Process(crashy.proc.pid).children(recursive=True)
    assert workers
    os.kill(crashy.proc.pid, signal.SIGKILL)  # the server process only: its workers must not outlive it
    crashy.proc.wait(10)
    gone, alive = psutil.wait_procs(workers, timeout=10)
    assert not alive, [p.cmdline() for p in alive]
    crashy.kill()  # nothing left in the process group
    assert any(tmp.iterdir())

    crashy.start()
    with crashy.client() as c:
        items = c.get("/v1/datasets?limit=1000").json()["items"]
        assert [d["id"] for d in items] == [stored]  # no partial dataset became visible
        assert c.get(f"/v1/datasets/{stored}/table").content == body
        assert not any(tmp.iterdir())
        assert sorted(p.name for p in (crashy.data_dir / "datasets").iterdir()) == [f"{stored}.parquet"]
        done = c.get(f"/v1/analyses/{queued}", headers={"Prefer": "wait=50"}).json()
        assert done["status"] == "done", done
        assert done["attempts"] == 2 and "interrupted" in done["notes"][0]
        assert done["result"] and c.get(f"/v1/analyses/{queued}/recording").status_code == 200


def test_interrupted_too_often_is_marked_failed_with_the_reason(tmp_path):
    settings = Settings(data_dir=tmp_path, workers=1, job_max_attempts=2)
    storage = Storage(tmp_path)
    again = storage.add_job("t", "analysis", {"dataset_id": "ds_x"}, "an")
    exhausted = storage.add_job("t", "analysis", {"dataset_id": "ds_y"}, "an")
    for job_id, starts in ((again, 1), (exhausted, 2)):
        for _ in range(starts):
            storage.mark_running(job_id)

    async def recover():
        runner = JobRunner(storage, settings)
        counts = await runner.start()
        await runner.stop()  # before a slot ran: only the recovery decision is under test here
        return counts

    counts = asyncio.run(recover())
    assert counts == {"requeued": 1, "failed": 1}
    failed = storage.get_job(exhausted)
    assert failed["status"] == "failed" and "each of 2 attempts" in failed["error"]["detail"]
    assert storage.get_job(again)["status"] == "queued"
    storage.close()
