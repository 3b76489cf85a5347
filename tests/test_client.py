"""gaitlab.client and Idempotency-Key against a real uvicorn server on loopback (tests/service_fixtures.py)."""

from __future__ import annotations

import inspect
import json
import re
import socket
import threading
import time
import uuid

import httpx
import numpy as np
import pytest

from gaitlab.client import Client, ServiceError
from tests.service_fixtures import KEY_A, KEY_B, PARQUET, Server, free_port, parquet_bytes, simulated_frame


def dataset_ids(http) -> list[str]:
    ids, params = [], {"limit": 1000}
    while True:
        page = http.get("/v1/datasets", params=params).json()
        ids += [d["id"] for d in page["items"]]
        if page["cursor"] is None:
            return ids
        params["cursor"] = page["cursor"]


def test_replayed_upload_is_stored_once(keyed_server):
    body = parquet_bytes(simulated_frame(cycles=6))
    key = {"Idempotency-Key": uuid.uuid4().hex, **PARQUET}
    with keyed_server.client() as c, keyed_server.client(KEY_B) as other:
        before = dataset_ids(c)
        first = c.post("/v1/datasets", content=body, headers=key)
        again = c.post("/v1/datasets", content=body, headers=key)
        assert first.status_code == again.status_code == 201, again.text
        assert again.json() == first.json() and again.headers["location"] == first.headers["location"]
        assert again.headers["idempotent-replayed"] == "true" and "idempotent-replayed" not in first.headers
        assert dataset_ids(c) == before + [first.json()["id"]]  # one dataset, not two
        changed = c.post("/v1/datasets", content=body + b"x", headers=key)
        assert changed.status_code == 422 and "Idempotency-Key" in changed.json()["detail"]
        elsewhere = other.post("/v1/datasets", content=body, headers=key)  # keys are per tenant
        assert elsewhere.status_code == 201 and elsewhere.json()["id"] != first.json()["id"]
        assert "idempotent-replayed" not in elsewhere.headers
        too_long = {**PARQUET, "Idempotency-Key": "k" * 300}
        assert c.post("/v1/datasets", content=body, headers=too_long).status_code == 400


def test_replayed_trial_is_told_once(keyed_server):
    from gaitlab.gaits import Gait
    from gaitlab.simulate import simulate
    from gaitlab.swimmer import Swimmer

    with keyed_server.client() as c:
        sid = c.post("/v1/optimizations", json={"links": 3, "start": "pair:0,1", "cost": "swimmer"}).json()["id"]
        command = c.get(f"/v1/optimizations/{sid}/next").json()
        gait = Gait.from_dict({"parameterization": command["parameterization"], "params": command["params"]})
        trial = parquet_bytes(simulate(Swimmer(3), gait, cycles=10, seed=5))
        key = {"Idempotency-Key": uuid.uuid4().hex, **PARQUET}
        first = c.post(f"/v1/optimizations/{sid}/trials", content=trial, headers=key)
        again = c.post(f"/v1/optimizations/{sid}/trials", content=trial, headers=key)
        assert first.status_code == again.status_code == 200, again.text
        assert again.json() == first.json() and first.json()["iteration"] == 0
        assert c.get(f"/v1/optimizations/{sid}").json()["iterations"] == 1  # not told twice
        # without the header the same trial is a new report (the session moved on by one)
        assert c.post(f"/v1/optimizations/{sid}/trials", content=trial, headers=PARQUET).json()["iteration"] == 1


def test_a_key_in_flight_answers_409_then_replays(keyed_server):
    body = parquet_bytes(simulated_frame(cycles=6))
    headers = {"Idempotency-Key": uuid.uuid4().hex, **PARQUET, "Content-Length": str(len(body))}

    def slow_body():  # the first request is still arriving while the second comes in
        for k in range(0, len(body), len(body) // 4):
            time.sleep(0.4)
            yield body[k : k + len(body) // 4]

    answers = {}
    with keyed_server.client() as c, keyed_server.client() as c2:
        thread = threading.Thread(
            target=lambda: answers.update(first=c.post("/v1/datasets", content=slow_body(), headers=headers))
        )
        thread.start()
        time.sleep(0.5)
        busy = c2.post("/v1/datasets", content=body, headers=headers)
        thread.join()
        assert busy.status_code == 409 and busy.headers["retry-after"] == "1", busy.text
        assert answers["first"].status_code == 201, answers["first"].text
        replay = c2.post("/v1/datasets", content=body, headers=headers)
        assert replay.json()["id"] == answers["first"].json()["id"]


class LosingProxy:
    """A TCP proxy on loopback that forwards requests to the server but, on its first ``lose`` connections,
    drops the server's answer and closes: the client sees a dropped connection after the server did the work.
    With ``busy`` it first answers that many connections itself with 503 and Retry-After (an overloaded
    gateway) without forwarding; ``silent`` takes requests and never answers."""

    def __init__(self, target_port: int, lose: int = 0, busy: int = 0, silent: bool = False) -> None:
        self.target_port, self.lose, self.busy, self.silent = target_port, lose, busy, silent
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self.connections = 0
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                client, _ = self.listener.accept()
            except OSError:
                return
            self.connections += 1
            if self.silent:  # takes the request and never answers
                continue
            if self.connections <= self.busy:
                client.recv(65536)
                client.sendall(
                    b"HTTP/1.1 503 Service Unavailable\r\nRetry-After: 0.2\r\nContent-Length: 0\r\n"
                    b"Connection: close\r\n\r\n"
                )
                client.close()
                continue
            upstream = socket.create_connection(("127.0.0.1", self.target_port))
            lose = self.connections <= self.lose
            threading.Thread(target=self._pump, args=(client, upstream, False), daemon=True).start()
            threading.Thread(target=self._pump, args=(upstream, client, lose), daemon=True).start()

    @staticmethod
    def _pump(src: socket.socket, dst: socket.socket, lose: bool) -> None:
        try:
            while data := src.recv(65536):
                if lose:  # the server answered: drop it and cut the client off
                    break
                dst.sendall(data)
        except OSError:
            pass
        for s in (src, dst):
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            s.close()

    def close(self) -> None:
        self.listener.close()


def test_client_retry_after_a_lost_answer_creates_no_duplicate(keyed_server):
    with keyed_server.client() as c:
        before = dataset_ids(c)
        proxy = LosingProxy(keyed_server.port, lose=2)
        try:
            with Client(f"http://127.0.0.1:{proxy.port}", key=KEY_A, backoff=0.1) as lab:
                dataset = lab.upload(simulated_frame(cycles=6), name="lost answers")
        finally:
            proxy.close()
        assert proxy.connections == 3  # two answers lost, the third attempt replayed
        assert dataset_ids(c) == before + [dataset.id]
        assert c.get(f"/v1/datasets/{dataset.id}").json()["name"] == "lost answers"


def test_client_lab_path(keyed_server, tmp_path):
    """upload (file, frame), simulate, analyze -> typed result, recording to a path, the robot loop."""
    from rerun.chunk import RrdReader

    from gaitlab.simulate import simulate
    from gaitlab.swimmer import Swimmer

    path = tmp_path / "swim.parquet"
    path.write_bytes(parquet_bytes(simulated_frame(cycles=8)))
    with Client(keyed_server.url, key=KEY_A) as lab:
        from_file = lab.upload(path, name="file")
        assert from_file.rows == 801 and from_file.has_pose and from_file.dim == 2
        lab.table(from_file, tmp_path / "back.parquet")
        assert (tmp_path / "back.parquet").read_bytes() == path.read_bytes()
        simulated = lab.simulate(links=3, gait="serpenoid:1,1", cycles=12, seed=2)
        analysis = lab.analyze(simulated, cost="swimmer", refits=10, bootstrap=20)
        assert analysis.done and analysis.efficiency_ci[0] <= analysis.efficiency <= analysis.efficiency_ci[1]
        assert analysis.gradient.shape == (len(analysis.result["params"]),) and isinstance(analysis.verdict, str)
        # a next gait exactly when the score proposes a step
        assert (analysis.next_params is not None) == analysis.result["step_proposed"]
        rrd = lab.recording(analysis, tmp_path / "analysis.rrd")
        assert any(c.num_rows for c in RrdReader(rrd).store().stream())
        with pytest.raises(ServiceError) as bad:  # 'measured' needs a power column
            lab.analyze(lab.upload(simulated_frame(cycles=6).drop(columns="power")), cost="measured")
        assert bad.value.status == 422 and "power" in bad.value.detail

        robot = Swimmer(3)
        session = lab.optimization(links=3, start="pair:0,1", step="trust", cost="swimmer")
        for k in range(2):
            command = session.next()
            assert np.allclose(command.shapes, command.gait().shape(command.phase))
            told = session.tell(simulate(robot, command.gait(), cycles=10, seed=k))
            assert told.iteration == k and np.isfinite(told.report["measured_efficiency"])
        assert [h["iteration"] for h in session.history()] == [0, 1]
        assert np.allclose(lab.session(session.id).next().params, told.next.params)


def test_every_optimizer_setting_over_rest(keyed_server):
    """Each setting of GaitOptimizer and of its step rules is a documented request field with the library's
    default, validated with the field named, and reaches the optimizer."""
    import dataclasses

    from gaitlab.defaults import DEFAULTS
    from gaitlab.optimize import GaitOptimizer
    from gaitlab.simulate import simulate
    from gaitlab.steps import PaperStep, TrustRegionStep
    from gaitlab.swimmer import Swimmer

    def documented(properties: dict, name: str, default) -> None:
        # FastAPI's OpenAPI leaves a null default out: a missing default stands for None
        assert properties[name].get("default") == (list(default) if isinstance(default, tuple) else default), name
        assert properties[name].get("description"), name

    signature = inspect.signature(GaitOptimizer).parameters
    with keyed_server.client() as c:
        schemas = c.get("/openapi.json").json()["components"]["schemas"]
        request = schemas["OptimizationRequest"]["properties"]
        for name in set(signature) - {"parameterization", "p0", "model_options", "cost"}:
            documented(request, name, signature[name].default)
        # the cost's default depends on the mode (gaitlab.defaults): the ask/tell one is GaitOptimizer's
        assert signature["cost"].default == DEFAULTS.cost and repr(DEFAULTS.cost) in request["cost"]["description"]
        for rule, spec in ((PaperStep, "PaperStepSpec"), (TrustRegionStep, "TrustStepSpec")):
            for f in dataclasses.fields(rule):
                documented(schemas[spec]["properties"], f.name, f.default)
        for body, where in (
            ({"samples": 3}, "body.samples"),
            ({"channel_fraction": 0}, "body.channel_fraction"),
            ({"step": "sideways"}, "body.step"),
            ({"step": {"rule": "paper", "threshold": -1}}, "body.step.paper.threshold"),
            ({"step": {"rule": "paper", "tolerance": 1.5}}, "body.step.paper.tolerance"),
            ({"step": {"rule": "trust", "radius_bounds": [5, 1]}}, "body.step.trust.radius_bounds"),
            ({"step": {"rule": "trust", "line_search_points": 0}}, "body.step.trust.line_search_points"),
            ({"step": {"rule": "sideways"}}, "body.step"),
        ):
            r = c.post("/v1/optimizations", json={"links": 3, **body})
            assert r.status_code == 422 and r.json()["detail"].startswith(where), (body, r.text)
        opened = c.post(
            "/v1/optimizations",
            json={"links": 3, "cost": "swimmer", "samples": 128, "step": {"rule": "paper", "threshold": 4.0}},
        )
        assert opened.status_code == 201, opened.text
        assert opened.json()["config"]["step"] == {"rule": "paper", "threshold": 4.0, "tolerance": 0.05}
    with Client(keyed_server.url, key=KEY_A) as lab:
        session = lab.session(opened.json()["id"])
        told = session.tell(simulate(Swimmer(3), session.next().gait(), cycles=10, seed=1))
        assert told.report["radius"] == 4.0  # the paper step's Z target is the threshold sent


def test_ready_as_soon_as_a_job_can_be_taken(tmp_path):
    server = Server(tmp_path / "data", env={"GAITLAB_API_KEYS": KEY_A}, workers=1)
    try:
        server.start()
        ready = server.client().get("/readyz")
        assert ready.status_code == 200 and ready.json()["workers"] in ("starting", "started")
        with Client(server.url, key=KEY_A) as lab:  # a job queued at once runs
            assert lab.simulate(links=3, cycles=4, seed=1).rows == 801
        assert server.client().get("/readyz").json()["workers"] == "started"
    finally:
        server.stop()


def test_client_waits_out_503_and_gives_up_honestly(keyed_server):
    proxy = LosingProxy(keyed_server.port, busy=2)
    try:
        with Client(f"http://127.0.0.1:{proxy.port}", key=KEY_A) as lab:
            started = time.monotonic()
            assert lab.simulate(links=3, cycles=4, seed=3).rows == 801
            assert time.monotonic() - started >= 0.4  # Retry-After 0.2 s, twice
        with Client(f"http://127.0.0.1:{proxy.port}", key=KEY_A, retries=1) as lab:
            proxy.busy = proxy.connections + 5
            with pytest.raises(ServiceError) as busy:
                lab.simulate(links=3, cycles=4)
            assert busy.value.status == 503 and proxy.connections == proxy.busy - 3  # 2 attempts, then it says so
    finally:
        proxy.close()
    with Client(f"http://127.0.0.1:{free_port()}", key=KEY_A, retries=2, backoff=0.05) as lab:
        with pytest.raises(ServiceError, match="Unreachable.*3 attempts"):
            lab.dataset("ds_0000000000000000")


def test_remote_command_line(keyed_server, tmp_path, capsys):
    from gaitlab import cli

    path = tmp_path / "swim.parquet"
    path.write_bytes(parquet_bytes(simulated_frame(cycles=10)))
    remote = ["remote", "--url", keyed_server.url, "--key", KEY_A]
    assert cli.main([*remote, "upload", str(path)]) == 0
    dataset_id = capsys.readouterr().out.strip()
    assert dataset_id.startswith("ds_")
    assert (
        cli.main(
            [
                *remote,
                "analyze",
                dataset_id,
                "--cost",
                "swimmer",
                "--refits",
                "10",
                "--bootstrap",
                "20",
                "--record",
                str(tmp_path / "a.rrd"),
            ]
        )
        == 0
    )
    assert "verdict:" in capsys.readouterr().out and (tmp_path / "a.rrd").stat().st_size > 0
    assert (
        cli.main(
            [*remote, "optimize-step", "--links", "3", "--cost", "swimmer", "--gait-out", str(tmp_path / "next.json")]
        )
        == 0
    )
    session_id = capsys.readouterr().out.strip()
    assert (
        cli.main(
            [
                "simulate",
                "--links",
                "3",
                "--gait",
                str(tmp_path / "next.json"),
                "--cycles",
                "10",
                "-o",
                str(tmp_path / "trial.parquet"),
            ]
        )
        == 0
    )
    capsys.readouterr()
    assert cli.main([*remote, "optimize-step", "--session", session_id, str(tmp_path / "trial.parquet"), "--json"]) == 0
    told = json.loads(capsys.readouterr().out)
    assert told["iteration"] == 1 and np.isfinite(told["report"]["measured_efficiency"])
    assert cli.main([*remote, "analyze", "ds_0000000000000000"]) == 2
    assert "404" in capsys.readouterr().err


def test_keys_survive_a_restart_and_a_crash_frees_a_key_in_flight(tmp_path):
    server = Server(tmp_path / "data", env={"GAITLAB_API_KEYS": KEY_A}, workers=1)
    body = parquet_bytes(simulated_frame(cycles=6))
    done_key = {"Idempotency-Key": "done-before-the-crash", **PARQUET}
    cut_key = {"Idempotency-Key": "cut-by-the-crash", **PARQUET, "Content-Length": str(len(body))}

    def half_body():
        yield body[: len(body) // 2]
        time.sleep(30)  # the server is killed meanwhile
        yield body[len(body) // 2 :]

    try:
        server.start()
        with server.client() as c:
            first = c.post("/v1/datasets", content=body, headers=done_key).json()

        def send_half() -> None:
            with pytest.raises(httpx.TransportError), server.client(timeout=40) as c:
                c.post("/v1/datasets", content=half_body(), headers=cut_key)

        cut = threading.Thread(target=send_half, daemon=True)
        cut.start()
        time.sleep(1.0)
        server.kill()
        server.start()
        with server.client() as c:
            replay = c.post("/v1/datasets", content=body, headers=done_key)
            assert replay.headers["idempotent-replayed"] == "true" and replay.json() == first  # kept in SQLite
            retried = c.post("/v1/datasets", content=body, headers=cut_key)
            assert retried.status_code == 201 and "idempotent-replayed" not in retried.headers  # ran, no 409
            assert sorted(dataset_ids(c)) == sorted([first["id"], retried.json()["id"]])
    finally:
        server.stop()


def test_timeouts_are_honest(keyed_server):
    """A server that never answers: TimeoutError after the read timeout, and the POST is not sent again. An
    analysis still running after ``wait``: TimeoutError naming it, and Client.analysis picks it up."""
    proxy = LosingProxy(keyed_server.port, silent=True)
    try:
        with Client(f"http://127.0.0.1:{proxy.port}", key=KEY_A, timeout=0.5) as lab:
            started = time.monotonic()
            with pytest.raises(TimeoutError, match="no answer within 0.5 s"):
                lab.simulate(links=3, cycles=4)
            assert time.monotonic() - started < 5 and proxy.connections == 1
    finally:
        proxy.close()
    with Client(keyed_server.url, key=KEY_A) as lab:
        nine = lab.upload(simulated_frame(links=9, cycles=30, samples_per_cycle=200))
        with pytest.raises(TimeoutError, match=r"analysis (an_\w+) is still") as late:
            lab.analyze(nine, cost="measured", wait=0.3)  # about 2 s of CPU (benchmarks/RESULTS.md, Service)
        analysis_id = re.search(r"an_\w+", str(late.value)).group(0)
        assert lab.analysis(analysis_id, wait=300).done
