"""Faults and abuse against a real server on loopback with real files: requests that cannot succeed, nested
metadata, decompression bombs, oversize chunked JSON, a full disk (a tmpfs the test mounts), killed workers,
interactive requests beside busy job workers, reads racing deletes, request timeouts, and the server log."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import httpx
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from tests.service_fixtures import (
    KEY_A,
    KEY_B,
    PARQUET,
    Server,
    parquet_bytes,
    peak_rss,
    reset_peak_rss,
    simulated_frame,
    wait_for,
)

PROBLEM = "application/problem+json"
MiB = 2**20
DECODED_LIMIT = 64 * MiB
ABUSE_ENV = {
    "GAITLAB_API_KEYS": f"{KEY_A},{KEY_B}",
    "GAITLAB_MAX_ROWS": "5000000",
    "GAITLAB_MAX_DECODED_BYTES": str(DECODED_LIMIT),
    "GAITLAB_MAX_UPLOAD_BYTES": str(4 * MiB),
    "GAITLAB_MAX_SIMULATED_SAMPLES": "5000000",
    "GAITLAB_MAX_JSON_BYTES": str(MiB),
}
WORKER_MEMORY = 500_000_000  # resident bytes per worker on the capped server
LONG_SIMULATION = {"links": 9, "gait": "serpenoid:1,1", "cycles": 100, "trials": 20, "samples_per_cycle": 200}


@pytest.fixture(scope="module")
def abuse(tmp_path_factory):
    """One job worker and one interactive worker."""
    server = Server(tmp_path_factory.mktemp("abuse") / "data", env=ABUSE_ENV, workers=1)
    yield server.start()
    server.stop()


@pytest.fixture(scope="module")
def frame():
    return simulated_frame(links=3, cycles=20, seed=5, gait="serpenoid:1,-0.5")


@pytest.fixture(scope="module")
def slow_frame():
    """A recording whose measured-cost analysis takes seconds of CPU (9 links, 40 cycles: about 2.7 s of CPU with the
    options of `_slow_analysis`), so a test can kill its worker mid-job, twice."""
    return simulated_frame(links=9, cycles=40, seed=5, gait="serpenoid:0.6,-1")


def problem(response: httpx.Response, status: int, *words: str) -> dict:
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith(PROBLEM), response.headers
    body = response.json()
    assert body["status"] == status and body["request_id"] == response.headers["x-request-id"]
    for word in words:
        assert word in body["detail"], (word, body)
    return body


def counts(c: httpx.Client) -> tuple[int, int, int]:
    return tuple(
        len(c.get(f"/v1/{kind}?limit=1000").json()["items"]) for kind in ("datasets", "analyses", "optimizations")
    )


# -- 1. refused at the door -------------------------------------------------------------------------------
def test_requests_that_cannot_succeed_are_refused_at_the_door_and_create_nothing(abuse, frame, tmp_path):
    from gaitlab.gaits import Gait, parse_gait_spec

    gait_file = tmp_path / "gait.json"  # a valid gait file on the server's own disk
    gait_file.write_text(json.dumps(Gait(*parse_gait_spec("pair:0,1", 2)).to_dict()))
    with abuse.client() as c:
        ds = c.post("/v1/datasets", content=parquet_bytes(frame.drop(columns=["power"])), headers=PARQUET).json()
        before = counts(c)
        opt = lambda **body: c.post("/v1/optimizations", json={"links": 3, **body})  # noqa: E731
        for body, field, word in (
            ({"cost": "diagonal:1"}, "body.cost", "2-dimensional"),
            ({"cost": "swimmer:-1"}, "body.cost", "> 0"),
            ({"cost": "swimmer:abc"}, "body.cost", "number"),
            ({"cost": "matrix:/etc/passwd"}, "body.cost", "matrix"),
            ({"simulate": True, "step": "bogus"}, "body.step", "paper"),
            ({"simulate": True, "start": "bogus"}, "body.start", "bogus"),
            ({"simulate": True, "iterations": 500, "cycles": 1000}, "body.iterations x body.cycles", "limit"),
            ({"step": "bogus"}, "body.step", "paper"),
        ):
            refused = problem(opt(**body), 422, field, word)
            assert refused["errors"][0]["location"].startswith(field)
        # a path names no file: the same words whether it exists, is a valid gait file, or is missing
        answers: dict[str, set[str]] = {"run": set(), "session": set(), "simulation": set()}
        for path in ("/etc/passwd", "/proc/self/environ", str(gait_file), str(tmp_path / "missing.json")):
            for where, answer in (
                ("run", opt(simulate=True, start=path)),
                ("session", opt(start=path)),
                ("simulation", c.post("/v1/simulations", json={"links": 3, "gait": path})),
            ):
                answers[where].add(problem(answer, 422, path)["detail"].replace(path, "PATH"))
        assert all(len(words) == 1 for words in answers.values()), answers
        analyse = lambda cost, **extra: c.post(
            "/v1/analyses",
            json={
                "dataset_id": ds["id"],
                "cost": cost,  # noqa: E731
                **extra,
            },
        )
        problem(analyse({"kind": "matrix", "matrix": [[1.0, 2.0], [0.0, 1.0]]}), 422, "body.cost", "symmetric")
        problem(analyse({"kind": "matrix", "matrix": [[1.0, 0.0], [0.0, -1.0]]}), 422, "body.cost", "positive")
        problem(analyse("measured"), 422, "body.cost", "power")
        problem(analyse("identity", options={"refits": 1000}), 422, "body.options.refits", "limit of 200")
        assert counts(c) == before  # nothing was created


# -- 2. nested metadata, bombs, oversize JSON ---------------------------------------------------------------
def _with_metadata(frame, raw: str) -> bytes:
    table = pa.Table.from_pandas(frame, preserve_index=False)
    table = table.replace_schema_metadata({b"gaitlab": raw.encode()})
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    return sink.getvalue().to_pybytes()


def test_deeply_nested_metadata_is_refused_and_listing_keeps_working(abuse, frame):
    small = frame.iloc[:300]
    with abuse.client() as c:
        before = counts(c)
        for depth in (40, 400, 990, 5000):
            raw = '{"a":' * depth + "1" + "}" * depth
            problem(c.post("/v1/datasets", content=_with_metadata(small, raw), headers=PARQUET), 422, "deeper than 32")
        assert counts(c) == before
        fine = c.post(
            "/v1/datasets",
            content=_with_metadata(small, json.dumps({"source": {"units": {"t": "s"}}})),
            headers=PARQUET,
        )
        assert fine.status_code == 201 and fine.json()["metadata"]["source"] == {"units": {"t": "s"}}
        assert c.get("/v1/datasets?limit=1000").status_code == 200


def _constant_table(path, rows: int, columns: list[str], groups: int) -> int:
    """A Parquet file of constant, dictionary-encoded columns (a 'dictionary bomb'), written group by group."""
    per = rows // groups
    column = pa.array(np.zeros(per))
    schema = pa.schema([(name, pa.float64()) for name in columns])
    with pq.ParquetWriter(path, schema, compression="zstd", use_dictionary=True) as writer:
        for _ in range(groups):
            writer.write_table(pa.table([column] * len(columns), schema=schema))
    return per * groups


def test_decompression_bomb_is_refused_before_memory_is_spent(abuse, tmp_path):
    bomb = tmp_path / "bomb.parquet"
    columns = ["t", "x", "y", "theta", *[f"r{k}" for k in range(27)]]  # 31 schema columns
    rows = _constant_table(bomb, 4_900_000, columns, groups=10)
    assert bomb.stat().st_size < MiB  # 1.2 GB once decoded
    (live,) = abuse.worker_processes("live")
    server = abuse.proc.pid
    for pid in (live.pid, server):
        reset_peak_rss(pid)
    base = {pid: peak_rss(pid) for pid in (live.pid, server)}
    with abuse.client() as c:
        refused = problem(
            c.post("/v1/datasets", content=bomb.read_bytes(), headers=PARQUET),
            413,
            "max_decoded_bytes",
            str(DECODED_LIMIT),
        )
        assert refused["declared"]["decoded_bytes"] == rows * 8 * len(columns)
        # just under the limit: decoded one row group at a time (then refused by validation: t is constant)
        under = tmp_path / "under.parquet"
        rows = _constant_table(under, 1_100_000, ["t", "r0", "r1", "x", "y", "theta", "power"], groups=10)
        assert rows * 8 * 7 < DECODED_LIMIT
        problem(c.post("/v1/datasets", content=under.read_bytes(), headers=PARQUET), 422, "t")
        assert c.get("/v1/datasets?limit=1").status_code == 200
    growth = {pid: peak_rss(pid) - base[pid] for pid in base}
    assert growth[live.pid] < 2 * DECODED_LIMIT, growth  # the worker decoded 62 MB at most once over
    assert growth[server] < DECODED_LIMIT, growth  # the server process itself never decodes


def test_oversize_chunked_json_is_413_naming_the_limit(abuse):
    def chunks():
        yield b'{"links": 3, "name": "'
        for _ in range(3):
            yield b"x" * MiB
        yield b'"}'

    with abuse.client() as c:
        body = problem(
            c.post("/v1/simulations", content=chunks(), headers={"Content-Type": "application/json"}),
            413,
            "max_json_bytes",
            str(MiB),
        )
        assert body["limits"] == {"json_bytes": MiB}


# -- 3. a full disk ----------------------------------------------------------------------------------------
@pytest.fixture
def small_disk(tmp_path):
    """A 40 MiB tmpfs mounted for the test (root only; skipped where mounting is not permitted)."""
    mount = tmp_path / "disk"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=40m", "tmpfs", str(mount)], capture_output=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode().strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


def _consistent(server: Server, c: httpx.Client) -> set[str]:
    """Every dataset row has its file and every file its row; no temp file is left."""
    rows = {d["id"] for d in c.get("/v1/datasets?limit=1000").json()["items"]}
    files = {p.stem for p in (server.data_dir / "datasets").iterdir()}
    assert rows == files, (rows, files)
    assert not list((server.data_dir / "tmp").iterdir())
    return rows


def test_a_full_disk_is_507_and_leaves_no_orphan(small_disk, tmp_path, frame):
    server = Server(
        small_disk / "data",
        env={"GAITLAB_API_KEYS": KEY_A, "GAITLAB_MIN_FREE_BYTES": "0", "GAITLAB_MAX_UPLOAD_BYTES": str(4 * MiB)},
        log_dir=tmp_path,
    ).start()
    body = parquet_bytes(simulated_frame(links=3, cycles=60, seed=2), compression="none")  # about 0.9 MB
    try:
        with server.client() as c:
            assert c.post("/v1/datasets", content=body, headers=PARQUET).status_code == 201
            free = shutil.disk_usage(small_disk).free
            ballast = small_disk / "ballast"
            with open(ballast, "wb") as handle:  # real writes fill the disk to 1.5 MB from full
                handle.write(bytes(free - int(1.5 * MiB)))
            answers = [c.post("/v1/datasets", content=body, headers=PARQUET) for _ in range(4)]
            statuses = [a.status_code for a in answers]
            assert 507 in statuses, statuses
            full = problem(answers[statuses.index(507)], 507, "disk is full")
            assert answers[statuses.index(507)].headers["retry-after"] and full["title"] == "Insufficient Storage"
            assert set(statuses) <= {201, 507}
            problem(c.post("/v1/simulations", json={"links": 3, "cycles": 200, "samples_per_cycle": 200}), 507)
            stored = _consistent(server, c)
            ballast.unlink()  # space freed: everything works again
            again = c.post("/v1/datasets", content=body, headers=PARQUET)
            assert again.status_code == 201, again.text
            assert c.get(f"/v1/datasets/{again.json()['id']}/table").content == body
            assert _consistent(server, c) == stored | {again.json()["id"]}
        server.stop()
        server.start()  # the start-up sweep finds nothing to reconcile
        swept = [line for line in server.log.read_text().splitlines() if "swept" in line][-1]
        assert "{'temporary': 0, 'orphan': 0, 'row without file': 0}" in swept, swept
        with server.client() as c:
            assert _consistent(server, c) == stored | {again.json()["id"]}
            with open(small_disk / "ballast", "wb") as handle:  # a reserve is refused before writing
                handle.write(bytes(shutil.disk_usage(small_disk).free - 3 * MiB))
    finally:
        server.stop()
    reserved = Server(
        small_disk / "data", env={"GAITLAB_API_KEYS": KEY_A, "GAITLAB_MIN_FREE_BYTES": str(4 * MiB)}, log_dir=tmp_path
    ).start()
    try:
        with reserved.client() as c:
            problem(c.post("/v1/datasets", content=body, headers=PARQUET), 507)
            _consistent(reserved, c)
    finally:
        reserved.stop()


# -- 4-5. workers: killed, isolated, interactive apart ------------------------------------------------------
def _busy(process, seconds: float = 0.5):
    """Wait until ``process`` has spent ``seconds`` more CPU time (it is working on our request)."""
    start = sum(process.cpu_times()[:2])
    wait_for(lambda: sum(process.cpu_times()[:2]) - start > seconds, timeout=60)


def test_a_worker_killed_mid_request_is_503_and_replaced(abuse):
    (live,) = abuse.worker_processes("live")
    result = {}

    def simulate():
        with abuse.client(timeout=120) as c:
            result["r"] = c.post("/v1/simulations", json=LONG_SIMULATION)

    thread = threading.Thread(target=simulate)
    thread.start()
    _busy(live)
    live.send_signal(signal.SIGKILL)
    thread.join(60)
    died = problem(result["r"], 503, "died")
    assert result["r"].headers["retry-after"] == "1" and died["title"] == "Worker died"
    with abuse.client() as c:
        assert c.post("/v1/simulations", json={"links": 3, "cycles": 6}).status_code == 201
    (new,) = abuse.worker_processes("live")
    assert new.pid != live.pid
    assert not list((abuse.data_dir / "tmp").iterdir())


def _slow_analysis(c: httpx.Client, dataset_id: str) -> str:
    r = c.post(
        "/v1/analyses",
        json={"dataset_id": dataset_id, "cost": "measured", "options": {"refits": 200, "bootstrap": 2000}},
    )
    assert r.status_code == 202, r.text
    return r.json()["id"]


@pytest.fixture(scope="module")
def two_job_workers(tmp_path_factory):
    server = Server(
        tmp_path_factory.mktemp("two") / "data", env={**ABUSE_ENV, "GAITLAB_REQUEST_TIMEOUT_S": "6"}, workers=2
    )
    yield server.start()
    server.stop()


def test_a_dying_job_worker_affects_only_its_own_job(two_job_workers, slow_frame):
    server = two_job_workers
    with server.client() as c:
        ds = c.post("/v1/datasets", content=parquet_bytes(slow_frame), headers=PARQUET).json()["id"]
        first, second = _slow_analysis(c, ds), _slow_analysis(c, ds)
        wait_for(lambda: all(c.get(f"/v1/analyses/{j}").json()["status"] == "running" for j in (first, second)))
        victim = server.worker_processes("job")[0]
        _busy(victim, 0.2)
        victim.send_signal(signal.SIGKILL)
        done = {j: c.get(f"/v1/analyses/{j}", headers={"Prefer": "wait=60"}).json() for j in (first, second)}
        for j in (first, second):
            while done[j]["status"] in ("queued", "running"):
                done[j] = c.get(f"/v1/analyses/{j}", headers={"Prefer": "wait=60"}).json()
        assert all(d["status"] == "done" for d in done.values()), done
        assert sorted(d["attempts"] for d in done.values()) == [1, 2]  # only the victim's job ran again
        (retried,) = [d for d in done.values() if d["attempts"] == 2]
        assert "died" in retried["notes"][0]


def test_a_job_whose_worker_dies_twice_fails_with_the_reason(abuse, slow_frame):
    with abuse.client() as c:
        ds = c.post("/v1/datasets", content=parquet_bytes(slow_frame), headers=PARQUET).json()["id"]
        doomed = _slow_analysis(c, ds)
        for attempt in (1, 2):  # the abuse server has one job worker: the one running it
            wait_for(lambda n=attempt: c.get(f"/v1/analyses/{doomed}").json()["attempts"] == n)
            (victim,) = wait_for(lambda: abuse.worker_processes("job"))  # the replacement may be starting
            _busy(victim, 0.2)
            victim.send_signal(signal.SIGKILL)
            wait_for(lambda pid=victim.pid: pid not in {p.pid for p in abuse.worker_processes("job")})
        failed = c.get(f"/v1/analyses/{doomed}", headers={"Prefer": "wait=30"}).json()
        assert failed["status"] == "failed" and "each of 2 attempts" in failed["error"]["detail"], failed
        assert not (abuse.data_dir / "recordings" / f"{doomed}.rrd").exists()
        assert (
            c.post("/v1/analyses", json={"dataset_id": ds, "cost": "identity"}, headers={"Prefer": "wait=50"}).json()[
                "status"
            ]
            == "done"
        )  # the replacement works


def test_interactive_requests_never_wait_behind_analyses(abuse, frame, slow_frame):
    with abuse.client() as c:
        ds = c.post("/v1/datasets", content=parquet_bytes(slow_frame), headers=PARQUET).json()["id"]
        job = _slow_analysis(c, ds)  # the only job worker is busy with it
        wait_for(lambda: c.get(f"/v1/analyses/{job}").json()["status"] == "running")
        start = time.monotonic()
        assert c.post("/v1/datasets", content=parquet_bytes(frame.iloc[:500]), headers=PARQUET).status_code == 201
        assert c.post("/v1/simulations", json={"links": 3, "cycles": 6}).status_code == 201
        session = c.post("/v1/optimizations", json={"links": 3, "start": "pair:0,1"}).json()["id"]
        assert c.get(f"/v1/optimizations/{session}/next").status_code == 200
        assert c.get(f"/v1/datasets/{ds}/recording").status_code == 200
        elapsed = time.monotonic() - start
        assert c.get(f"/v1/analyses/{job}").json()["status"] == "running", "the analysis ended first: not a test"
        assert elapsed < 30, elapsed


def test_one_request_cannot_take_the_servers_memory(tmp_path):
    """A table under the decoded-size limit (2 GiB here) that needs 500 MB: its worker is stopped at the
    resident-memory cap, the request is 413 naming it, and the server and its other workers go on."""
    big = tmp_path / "big.parquet"
    _constant_table(big, 2_500_000, ["t", "x", "y", "theta", *[f"r{k}" for k in range(21)]], groups=5)
    env = {**ABUSE_ENV, "GAITLAB_WORKER_MEMORY_BYTES": str(WORKER_MEMORY), "GAITLAB_MAX_DECODED_BYTES": str(2**31)}
    server = Server(tmp_path / "data", env=env, workers=1).start()
    try:
        _over_the_memory_cap(server, big)
    finally:
        server.stop()


def _over_the_memory_cap(server: Server, big) -> None:
    jobs_before = {p.pid for p in server.worker_processes("job")}
    with server.client(timeout=120) as c:
        over = problem(
            c.post("/v1/datasets", content=big.read_bytes(), headers=PARQUET),
            413,
            "worker_memory_bytes",
            str(WORKER_MEMORY),
        )
        assert over["limits"] == {"memory_bytes": WORKER_MEMORY}
        wait_for(lambda: c.post("/v1/simulations", json={"links": 3, "cycles": 6}).status_code == 201, 60, 1)
    assert {p.pid for p in server.worker_processes("job")} == jobs_before  # the job workers were untouched
    assert not list((server.data_dir / "tmp").iterdir())


# -- 6. reads racing deletes --------------------------------------------------------------------------------
def test_reads_racing_deletes_get_404_or_the_whole_file(abuse, frame):
    body = parquet_bytes(frame)
    with abuse.client() as c:
        ids = [c.post("/v1/datasets", content=body, headers=PARQUET).json()["id"] for _ in range(30)]

    def call(method: str, ident: str) -> tuple[str, int, bytes]:
        with abuse.client() as c:
            if method == "GET":
                r = c.get(f"/v1/datasets/{ident}/table")
            else:
                r = c.delete(f"/v1/datasets/{ident}")
            return method, r.status_code, r.content

    work = [(m, i) for i in ids for m in ("GET", "DELETE", "GET", "DELETE", "GET")]
    with ThreadPoolExecutor(max_workers=16) as pool:
        answers = list(pool.map(lambda args: call(*args), work))
    gets = [(s, b) for m, s, b in answers if m == "GET"]
    deletes = sorted(s for m, s, _ in answers if m == "DELETE")
    assert {s for s, _ in gets} <= {200, 404}
    assert all(b == body for s, b in gets if s == 200)  # never torn
    assert deletes == [204] * 30 + [404] * 30
    assert not {p.stem for p in (abuse.data_dir / "datasets").iterdir()} & set(ids)


# -- 7. timeouts, degenerate tables, cursors, the log --------------------------------------------------------
def test_a_request_timeout_stops_its_work_and_cleans_its_files(two_job_workers):
    server = two_job_workers
    (live,) = server.worker_processes("live")
    with server.client() as c:
        start = time.monotonic()
        problem(c.post("/v1/simulations", json=LONG_SIMULATION), 504, "6.0 s")
        assert time.monotonic() - start < 15
    wait_for(lambda: not live.is_running() or live.status() == "zombie", timeout=5)  # stopped at once
    assert not list((server.data_dir / "tmp").iterdir())
    with server.client() as c:  # a new worker serves the next request (once it has started)
        wait_for(lambda: c.post("/v1/simulations", json={"links": 3, "cycles": 6}).status_code == 201, 60, 1)


def test_a_degenerate_table_gets_a_plain_reason():
    from numpy.linalg import LinAlgError

    from service import tasks

    for exc in (LinAlgError("Singular matrix"), ValueError("All-NaN slice encountered")):
        error = tasks._guard(lambda e=exc: (_ for _ in ()).throw(e))["error"]
        assert error["status"] == 422 and error["title"] == "Degenerate table"
        assert str(exc) not in error["detail"] and "degenerate" in error["detail"]
    assert tasks._guard(lambda: 1 + "x")["error"]["status"] == 500  # a bug stays an internal error


def test_cursors_reveal_nothing_about_other_tenants(abuse, frame):
    body = parquet_bytes(frame.iloc[:300])
    with abuse.client(KEY_A) as a, abuse.client(KEY_B) as b:
        mine = [a.post("/v1/datasets", content=body, headers=PARQUET).json()["id"]]
        for _ in range(3):
            b.post("/v1/datasets", content=body, headers=PARQUET)
        mine.append(a.post("/v1/datasets", content=body, headers=PARQUET).json()["id"])
        pages, url = [], "/v1/datasets?limit=1"
        while url:
            page = a.get(url).json()
            pages.append(page)
            url = page["next"]
        listed = [d["id"] for p in pages for d in p["items"]]
        assert listed[-2:] == mine
        cursors = [p["cursor"] for p in pages if p["cursor"]]
        assert not any(cursor.isdigit() for cursor in cursors)
        b_ids = {d["id"] for d in b.get("/v1/datasets?limit=1000").json()["items"]}
        for cursor in cursors:  # another tenant's cursor pages over its own items only
            assert {d["id"] for d in b.get(f"/v1/datasets?cursor={cursor}").json()["items"]} <= b_ids
        problem(a.get("/v1/datasets?cursor=12"), 422, "cursor")


def test_zz_the_log_has_one_line_per_error_and_no_leaks_at_shutdown(abuse):
    with abuse.client() as c:
        r = c.get("/v1/datasets/ds_nope", headers={"X-Request-ID": "abuse-check-1"})
        problem(r, 404)
        assert r.headers["x-request-id"] == "abuse-check-1"
    abuse.stop()
    log = abuse.log.read_text()
    assert log.count("abuse-check-1") == 1
    assert "Traceback" not in log, log[log.find("Traceback") - 2000 :][:4000]
    assert "leaked semaphore" not in log and "resource_tracker" not in log
