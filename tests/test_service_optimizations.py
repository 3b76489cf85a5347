"""Optimization sessions over HTTP: a client runs the simulator as its 'robot' and posts each trial."""

from __future__ import annotations

import numpy as np
import pytest

from tests.service_fixtures import PARQUET, parquet_bytes


def iteration_rows(rrd: bytes, tmp_path) -> int:
    """Rows of the commanded-gait entity on the iteration timeline, read back with rerun's own reader."""
    from rerun.chunk import RrdReader

    path = tmp_path / "session.rrd"
    path.write_bytes(rrd)
    chunks = RrdReader(path).store().stream()
    return sum(c.num_rows for c in chunks if c.entity_path == "/gait/commanded" and "iteration" in c.timeline_names)


def test_ask_tell_session_raises_the_true_efficiency(keyed_server, tmp_path):
    from gaitlab.gaits import Gait
    from gaitlab.simulate import simulate
    from gaitlab.swimmer import Swimmer

    swimmer = Swimmer(3)
    phi = np.linspace(0, 2 * np.pi, 401)
    with keyed_server.client() as c:
        r = c.post("/v1/optimizations", json={"links": 3, "start": "pair:0,1", "step": "trust"})
        assert r.status_code == 201, r.text
        session = r.json()
        assert session["mode"] == "ask_tell" and session["status"] == "open"
        sid = session["id"]
        command = c.get(f"/v1/optimizations/{sid}/next", params={"samples": 64}).json()
        true = []
        for k in range(4):
            gait = Gait.from_dict({"parameterization": command["parameterization"], "params": command["params"]})
            assert np.allclose(command["shapes"], gait.shape(np.asarray(command["phase"])))  # the sampled cycle
            true.append(swimmer.evaluate_cycle(gait.shape(phi)).efficiency)
            frame = simulate(swimmer, gait, cycles=15, seed=40 + k)
            told = c.post(
                f"/v1/optimizations/{sid}/trials", content=parquet_bytes(frame), headers=PARQUET, params={"samples": 64}
            )
            assert told.status_code == 200, told.text
            body = told.json()
            assert body["iteration"] == k and np.isfinite(body["report"]["measured_efficiency"])
            assert body["report"]["action"] == "step" and body["report"]["best"]["trials"]  # the loop's verdict
            assert c.get(f"/v1/datasets/{body['dataset_id']}").status_code == 200  # the trial is kept
            command = body["next"]
        history = c.get(f"/v1/optimizations/{sid}").json()["history"]
        assert [h["iteration"] for h in history] == [0, 1, 2, 3]
        rrd = c.get(f"/v1/optimizations/{sid}/recording")
        assert rrd.status_code == 200, rrd.text
        assert iteration_rows(rrd.content, tmp_path) == 4  # one row per trial on the iteration timeline
        final = Gait.from_dict({"parameterization": command["parameterization"], "params": command["params"]})
        true.append(swimmer.evaluate_cycle(final.shape(phi)).efficiency)
        # noise-free truth of the commanded gaits: up from the (zero-efficiency) reciprocal start, still rising
        assert true[-1] > true[0] + 0.02 and true[-1] > true[1], true


def test_session_bad_input(keyed_server):
    with keyed_server.client() as c:
        for body, word in (
            ({"links": 3, "start": "pair:0,5"}, "pair:0,5"),
            ({"links": 3, "start": "bogus"}, "bogus"),
            ({"links": 3, "step": "sideways"}, "step"),
            ({"links": 3, "cost": "matrix:/etc/passwd"}, "matrix"),
            ({"links": 3, "on_convergence": "stop"}, "on_convergence"),
            ({"links": 3, "power_exponent": 1.0}, "power_exponent"),
            ({"links": 3, "body_lag": "sometimes"}, "body_lag"),
            ({"links": 3, "body_lag": -0.1}, "body_lag"),
            ({"links": 3, "exploration": {"amplitude": 2.0, "correlation_cycles": 1}}, "amplitude"),
            ({"links": 3, "simulate": True, "start": {"parameterization": {}, "params": []}}, "spec"),
        ):
            r = c.post("/v1/optimizations", json=body)
            assert r.status_code == 422 and word in r.json()["detail"], r.text
        sid = c.post("/v1/optimizations", json={"links": 3, "start": "pair:0,1"}).json()["id"]
        assert c.get(f"/v1/optimizations/{sid}/recording").status_code == 409  # no trials yet
        r = c.post(f"/v1/optimizations/{sid}/trials", content=b"nope", headers=PARQUET)
        assert r.status_code == 422 and r.headers["content-type"].startswith("application/problem+json")
        assert c.get(f"/v1/optimizations/{sid}").json()["iterations"] == 0
        assert c.get("/v1/optimizations/op_0000000000000000/next").status_code == 404


def test_session_loop_settings_reach_the_optimizer(keyed_server):
    from gaitlab.gaits import Gait

    exploration = {"amplitude": 0.05, "correlation_cycles": 1.0}
    with keyed_server.client() as c:
        r = c.post(
            "/v1/optimizations",
            json={
                "links": 3,
                "start": "pair:0,1",
                "exploration": exploration,
                "convergence_patience": 2,
                "on_convergence": "explore",
                "body_lag": "auto",
            },
        )
        assert r.status_code == 201, r.text
        command = c.get(f"/v1/optimizations/{r.json()['id']}/next", params={"samples": 64}).json()
    assert command["exploration"] == {**exploration, "seed": 0}
    nominal = Gait.from_dict({"parameterization": command["parameterization"], "params": command["params"]})
    offset = np.asarray(command["shapes"]) - nominal.shape(np.asarray(command["phase"]))
    assert 0.01 < offset.std() < 0.2  # the commanded cycle carries the designed perturbation (spread 0.05 rad)


@pytest.mark.slow
def test_simulated_run_as_a_job(keyed_server):
    with keyed_server.client() as c:
        r = c.post(
            "/v1/optimizations",
            json={"links": 3, "start": "pair:0,1", "simulate": True, "iterations": 2, "cycles": 12, "seed": 3},
        )
        assert r.status_code == 202, r.text
        location = r.headers["location"]
        run = c.get(location, headers={"Prefer": "wait=60"}).json()
        assert run["status"] == "done", run
        history = run["history"]
        assert [h["iteration"] for h in history] == [0, 1]
        assert run["result"]["optimum"]["efficiency"] >= max(h["true_efficiency"] for h in history)
        assert c.get(run["links"]["recording"]).content[:4] == b"RRF2"
        assert c.get(f"{location}/next").status_code == 409
