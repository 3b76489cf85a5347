"""Worker bounds against real processes: rerun recordings leave nothing behind in a job worker, a worker
reuses the memory its calls free, the memory check of a busy worker, and a real dask.distributed LocalCluster
started with the service's worker bounds (a job over its memory limit fails with the reason, a timed-out call
restarts its Dask worker, and the cluster goes on serving)."""

from __future__ import annotations

import asyncio
import ctypes
import multiprocessing
import os
import resource
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from service import tasks
from service.pools import WorkerPool, dask_worker_options
from service.settings import Settings
from tests.service_fixtures import PARQUET, Server, parquet_bytes, simulated_frame
from tests.test_service_jobs import GONE, with_runner


@pytest.mark.slow
def test_analyses_with_recordings_leave_no_rerun_stream_in_the_worker(tmp_path):
    """Each rerun recording stream left alive keeps two threads and its buffers in the worker (rerun-sdk
    keeps dropped streams in a process-wide list): after the first analysis, more analyses with their .rrd
    must not add a thread, and the worker's resident memory must not grow with them. An analysis's .rrd is
    made on first request, in the interactive worker: that is the one watched."""
    body = parquet_bytes(simulated_frame(links=3, cycles=8, seed=2, gait="serpenoid:1,-0.5", samples_per_cycle=100))
    server = Server(tmp_path / "data", env={"GAITLAB_API_KEYS": "k" * 20}, workers=1).start()
    threads, rss = [], []
    try:
        with server.client(key="k" * 20, timeout=120) as c:
            ds = c.post("/v1/datasets", content=body, headers=PARQUET).json()["id"]
            for _ in range(6):
                r = c.post(
                    "/v1/analyses",
                    json={"dataset_id": ds, "cost": "measured", "options": {"refits": 10, "bootstrap": 20}},
                    headers={"Prefer": "wait=60"},
                )
                assert r.status_code == 200 and r.json()["status"] == "done", r.text
                assert c.get(f"/v1/analyses/{r.json()['id']}/recording").status_code == 200
                (worker,) = server.worker_processes("live")
                threads.append(worker.num_threads())
                rss.append(worker.memory_info().rss)
    finally:
        server.stop()
    assert len(set(threads[1:])) == 1, threads  # before the fix: +4 threads per analysis
    assert rss[-1] - rss[1] < 4 * 2**20 * 4, rss  # before: about 5 MiB more per analysis


def _threads() -> int:
    return len(os.listdir("/proc/self/task"))


@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="counts threads in Linux /proc")
def test_writing_recordings_leaves_no_rerun_stream_behind(tmp_path):
    """Each recording written through the worker's path frees its streams (data and blueprint): the
    process's thread count is back where it was, which it is not after rerun's own send_blueprint."""
    import rerun as rr
    import rerun.blueprint as rrb

    from gaitlab.recording import record_table
    from gaitlab.table import validate

    frame = simulated_frame(links=3, cycles=3, seed=1, gait="serpenoid:1,-0.5", samples_per_cycle=40)
    table = validate(frame, frame.attrs.get("gaitlab"))
    tasks.release_recordings()
    before = _threads()
    for k in range(3):
        tasks._write_recording(tmp_path, f"r{k}", lambda path: record_table(table, path=path))
        assert (tmp_path / "recordings" / f"r{k}.rrd").stat().st_size > 0
    assert _threads() == before

    rec = rr.RecordingStream("gaitlab", recording_id="probe")
    rec.binary_stream()
    rec.send_blueprint(rrb.Blueprint(rrb.TimePanel(state="collapsed")))
    rec.disconnect()
    del rec
    tasks.release_recordings()
    # the check above can see a leak: rerun's own blueprint stream stays (once this fails, rerun-sdk has
    # fixed it and gaitlab.recording._send_blueprint can go back to RecordingStream.send_blueprint)
    assert _threads() > before, "rerun-sdk's send_blueprint no longer leaks its stream"


def _blueprint_rows(data: bytes, tmp_path) -> list:
    from rerun.chunk import RrdReader

    path = tmp_path / "b.rrd"
    path.write_bytes(data)
    reader = RrdReader(path)
    (store,) = reader.blueprints()
    rows = []
    for chunk in reader.store(store=store).stream():
        batch = chunk.to_record_batch()
        rows.append(sorted((n, str(batch.column(n).to_pylist())) for n in batch.schema.names if ":" in n))
    return sorted(rows)


def test_the_blueprint_sent_without_the_leak_is_rerun_s_own(tmp_path):
    """gaitlab.recording._send_blueprint writes the same blueprint store as RecordingStream.send_blueprint."""
    import rerun as rr
    import rerun.blueprint as rrb

    from gaitlab.recording import APPLICATION_ID, _send_blueprint

    blueprint = rrb.Blueprint(
        rrb.Tabs(rrb.Spatial2DView(origin="/a", name="a"), rrb.TimeSeriesView(origin="/b"), active_tab=1),
        rrb.TimePanel(timeline="phase", playback_speed=0.0, state="collapsed"),
    )
    files = []
    for send in (lambda rec: rec.send_blueprint(blueprint), lambda rec: _send_blueprint(rec, blueprint)):
        rec = rr.RecordingStream(APPLICATION_ID, recording_id=f"probe-{len(files)}")
        stream = rec.binary_stream()
        rec.log("a", rr.Points2D([[0.0, 1.0]]))
        send(rec)
        files.append(stream.read() or b"")
        rec.disconnect()
    ours, theirs = (_blueprint_rows(data, tmp_path) for data in files[::-1])
    assert len(ours) >= 4 and ours == theirs


def _hog(megabytes: int, seconds: float) -> int:
    """Hold ``megabytes`` of touched memory for ``seconds`` (a call over the worker's memory cap)."""
    block = np.ones(megabytes * 2**17)
    time.sleep(seconds)
    return int(block.size)


def _heap_churn(rounds: int = 5) -> tuple[int, int]:
    """Minor page faults while 100 arrays of 1 MiB are written and freed ``rounds`` times (after one round
    that grows the heap), and the pages those rounds write."""

    def churn() -> None:
        blocks = [np.ones(2**17) for _ in range(100)]
        del blocks

    churn()
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(rounds):
        churn()
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before, rounds * 100 * 2**20 // os.sysconf(
        "SC_PAGE_SIZE"
    )


def test_a_worker_reuses_the_memory_its_calls_free(tmp_path):
    """In a pool's worker (service.pools.keep_freed_memory) memory freed by one call is reused by the next
    without faulting its pages in again; a plain spawned process under glibc's defaults returns it to the
    kernel and faults nearly every page again (what cost a 9-link analysis 0.1-0.5 s of system time)."""
    if not hasattr(ctypes.CDLL(None), "mallopt"):
        pytest.skip("not glibc")

    async def in_worker():
        pool = WorkerPool.local(Settings(data_dir=tmp_path, worker_address_space_bytes=None), 1, "test")
        try:
            return await pool.run(_heap_churn)
        finally:
            pool.close()

    kept, pages = asyncio.run(in_worker())
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as plain:
        returned, _ = plain.submit(_heap_churn).result()
    assert kept < 0.01 * pages, (kept, pages)
    assert returned > 0.5 * pages, (returned, pages)


def test_a_busy_worker_over_its_memory_cap_is_stopped_and_replaced(tmp_path):
    """The memory check runs in the call's own wait: a call holding more than worker_memory_bytes fails
    with WorkerOverMemory, and the pool's next call runs on a fresh process."""
    from service.pools import WorkerOverMemory

    settings = Settings(data_dir=tmp_path, worker_memory_bytes=400 * 2**20, worker_address_space_bytes=None)

    async def scenario():
        pool = WorkerPool.local(settings, 1, "test", tasks.warm)
        try:
            first = await pool.run(tasks.warm)
            start = time.monotonic()
            with pytest.raises(WorkerOverMemory):
                await pool.run(_hog, 800, 30.0)
            stopped_after = time.monotonic() - start
            return first, stopped_after, await pool.run(tasks.warm)
        finally:
            pool.close()

    first, stopped_after, second = asyncio.run(scenario())
    assert stopped_after < 20, stopped_after  # not the 30 s the call would have held its memory
    assert second != first


def test_a_call_whose_start_fails_does_not_run_on(tmp_path):
    """``started()`` runs while the call is already on its worker (a job's 'running' is written meanwhile):
    when it fails, the error propagates and the call is abandoned, its worker killed and replaced, so the
    next call runs at once on a fresh process rather than behind the abandoned one."""
    settings = Settings(data_dir=tmp_path, worker_address_space_bytes=None)

    async def fails() -> None:
        raise RuntimeError("the job store is unavailable")

    async def scenario():
        pool = WorkerPool.local(settings, 1, "test", tasks.warm)
        try:
            first = await pool.run(tasks.warm)
            with pytest.raises(RuntimeError, match="store is unavailable"):
                await pool.run(time.sleep, 60.0, started=fails)
            start = time.monotonic()
            second = await pool.run(tasks.warm)
            return first, second, time.monotonic() - start
        finally:
            pool.close()

    first, second, waited = asyncio.run(scenario())
    assert second != first
    assert waited < 40, waited  # not behind the 60 s call


@pytest.fixture
def cluster_settings(tmp_path):
    distributed = pytest.importorskip("distributed")
    import dask

    settings = Settings(data_dir=tmp_path, workers=1, worker_memory_bytes=700 * 2**20)
    options = dask_worker_options(settings)
    assert options["memory_limit"] == 700 * 2**20 and options["lifetime_restart"]
    with (
        dask.config.set({"distributed.scheduler.allowed-failures": 1}),
        distributed.LocalCluster(n_workers=1, processes=True, dashboard_address=None, **options) as cluster,
    ):
        yield settings.model_copy(update={"dask_scheduler": cluster.scheduler_address})


def test_workers_without_the_bounds_are_named(cluster_settings):
    from distributed import Client, LocalCluster

    from service.pools import unbounded_workers

    with Client(cluster_settings.dask_scheduler) as client:
        assert unbounded_workers(client) == []
    with (
        LocalCluster(n_workers=1, threads_per_worker=2, memory_limit=0, processes=False, dashboard_address=":0") as c,
        Client(c) as client,
    ):
        (found,) = unbounded_workers(client)
    assert found.endswith(": no memory_limit, 2 threads"), found


def _big_table(path, rows: int, columns: int) -> None:
    """A valid-looking table of constant columns, small on disk, ``rows x columns x 8`` bytes decoded."""
    names = ["t", "x", "y", "theta", *[f"r{k}" for k in range(columns - 4)]]
    schema = pa.schema([(name, pa.float64()) for name in names])
    per = rows // 4
    column = pa.array(np.zeros(per))
    with pq.ParquetWriter(path, schema, compression="zstd", use_dictionary=True) as writer:
        for _ in range(4):
            writer.write_table(pa.table([column] * len(names), schema=schema))


@pytest.mark.slow
def test_a_dask_job_over_the_memory_limit_fails_with_the_reason_and_the_cluster_serves_on(cluster_settings):
    """On a LocalCluster with the service's bounds (memory_limit = worker_memory_bytes, one thread, lifetime
    restarts): an analysis whose table decodes to 1.2 GB kills its Dask worker (its nanny restarts it past
    95% of 700 MiB) on each allowed attempt; the job fails 'Worker died' naming the memory limit, is not
    retried, and the restarted worker then runs the next job."""
    settings = cluster_settings
    (settings.data_dir / "datasets").mkdir(parents=True)
    _big_table(settings.data_dir / "datasets" / "ds_big.parquet", 6_000_000, 25)

    async def work(runner, storage):
        before = await runner.call(tasks.warm)
        big = storage.add_job("t", "analysis", {**GONE, "dataset_id": "ds_big"}, "an")
        runner.submit(big)
        await runner.wait(big, 240)
        after = storage.add_job("t", "analysis", GONE, "an")
        runner.submit(after)
        await runner.wait(after, 120)
        return before, storage.get_job(big), storage.get_job(after), await runner.call(tasks.warm)

    before, big, after, pid = with_runner(settings, work)
    assert big["status"] == "failed" and big["attempts"] == 1, big
    error = big["error"]
    assert error["title"] == "Worker died" and "2 attempts" in error["detail"], error
    assert str(700 * 2**20) in error["detail"] and error["limits"] == {"memory_bytes": 700 * 2**20}
    assert after["status"] == "failed" and after["error"]["status"] == 422  # ran: its dataset is gone
    assert pid != before  # on the Dask worker the nanny started anew


def test_a_timed_out_call_on_dask_restarts_its_worker(cluster_settings):
    """A call past its time limit cannot be stopped in a Dask worker's thread: its worker is restarted, so
    the next call runs on a new process at once, not after the abandoned one."""
    settings = cluster_settings

    async def work(runner, storage):
        before = await runner.call(tasks.warm)
        pool = runner.jobs
        with pytest.raises(TimeoutError):
            await pool.run(time.sleep, 120, timeout=2)
        start = time.monotonic()
        after = await pool.run(tasks.warm, timeout=90)
        return before, after, time.monotonic() - start

    before, after, waited = with_runner(settings, work)
    assert after != before and waited < 90, (before, after, waited)
