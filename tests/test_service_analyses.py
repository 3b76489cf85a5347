"""Analyses over HTTP: upload a simulated recording, analyse it under the measured cost, fetch the result and
the recording; every bad analysis request is a 4xx problem+json."""

from __future__ import annotations

import numpy as np
import pytest

from tests.service_fixtures import PARQUET, parquet_bytes, simulated_frame

WAIT = {"Prefer": "wait=60"}


@pytest.fixture(scope="module")
def recording():
    return simulated_frame(links=3, cycles=20, seed=21, gait="serpenoid:1,-0.5", samples_per_cycle=100)


def _upload(c, frame) -> dict:
    r = c.post("/v1/datasets", content=parquet_bytes(frame), headers=PARQUET)
    assert r.status_code == 201, r.text
    return r.json()


def _problem(r, status: int, *words: str) -> dict:
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    body = r.json()
    for word in words:
        assert word in body["detail"], (word, body)
    return body


def test_upload_analyse_result_and_recording(keyed_server, recording):
    from gaitlab.gaits import Gait, parse_gait_spec
    from gaitlab.swimmer import Swimmer

    swimmer = Swimmer(3)
    gait = Gait(*parse_gait_spec("serpenoid:1,-0.5", 2))
    truth = swimmer.evaluate_cycle(gait.shape(np.linspace(0, 2 * np.pi, 401))).efficiency
    with keyed_server.client() as c:
        ds = _upload(c, recording)
        queued = c.post("/v1/analyses", json={"dataset_id": ds["id"], "cost": "measured"})
        assert queued.status_code == 202 and queued.json()["status"] in ("queued", "running", "done")
        location = queued.headers["location"]
        done = c.get(location, headers=WAIT).json()
        assert done["status"] == "done", done
        result = done["result"]
        low, high = result["efficiency_ci"]
        assert low <= result["efficiency"] <= high
        assert result["efficiency"] == pytest.approx(truth, rel=0.25)  # the swimmer's noise-free efficiency
        assert result["verdict"] and np.isfinite(result["gradient_norm"])
        recordings = keyed_server.data_dir / "recordings"
        assert not (recordings / f"{done['id']}.rrd").exists()  # made on first request, not by the job
        rrd = c.get(done["links"]["recording"])
        assert rrd.status_code == 200 and rrd.content[:4] == b"RRF2"
        assert c.get(done["links"]["recording"]).content == rrd.content  # written once, then served
        listed = c.get("/v1/analyses?limit=1000").json()["items"]
        assert done["id"] in {a["id"] for a in listed}


def test_analysis_of_a_hypothesized_cost_waits_inline(keyed_server, recording):
    with keyed_server.client() as c:
        ds = _upload(c, recording.drop(columns=["power"]))
        r = c.post("/v1/analyses", json={"dataset_id": ds["id"], "cost": "swimmer", "direction": "x"}, headers=WAIT)
        assert r.status_code == 200 and r.json()["status"] == "done", r.text
        assert np.isfinite(r.json()["result"]["efficiency"])
        assert c.delete(f"/v1/datasets/{ds['id']}").status_code == 204
        # the recording is made from the dataset on first request: once it is deleted there is none, and
        # the analysis's result stays
        _problem(c.get(r.json()["links"]["recording"]), 404, "deleted")
        assert c.get(f"/v1/analyses/{r.json()['id']}").json()["result"] == r.json()["result"]


def test_bad_analysis_requests(keyed_server, recording):
    with keyed_server.client() as c:
        ds = _upload(c, recording)
        no_power = _upload(c, recording.drop(columns=["power"]))
        shape_only = _upload(c, recording.drop(columns=["x", "y", "theta", "xi_x", "xi_y", "xi_theta"]))
        assert not shape_only["has_pose"]
        post = lambda body: c.post("/v1/analyses", json=body, headers=WAIT)  # noqa: E731
        _problem(post({"dataset_id": "ds_0000000000000000"}), 404, "ds_0000000000000000")
        unknown = _problem(post({"dataset_id": ds["id"], "cost": "entropy"}), 422, "entropy", "cost kind")
        assert [e["location"] for e in unknown["errors"]] == ["body.cost"]
        _problem(post({"dataset_id": ds["id"], "cost": "diagonal:1"}), 422, "body.cost", "2-dimensional")
        _problem(post({"dataset_id": ds["id"], "cost": {"kind": "matrix", "matrix": [[1.0]]}}), 422, "dimension 1")
        _problem(post({"dataset_id": ds["id"], "direction": "z"}), 422, "direction")
        _problem(post({"dataset_id": no_power["id"], "cost": "measured"}), 422, "power")
        body = _problem(post({"dataset_id": shape_only["id"], "cost": "identity"}), 422, "shape-only")
        assert body["columns"] == ["x", "y", "theta"]
        few = _upload(c, simulated_frame(links=3, cycles=3, seed=4, samples_per_cycle=100))
        failed = _problem(post({"dataset_id": few["id"], "cost": "identity"}), 422, "cycle")
        assert failed["status"] == 422
        job = c.get(
            c.post("/v1/analyses", json={"dataset_id": few["id"], "cost": "identity"}).headers["location"], headers=WAIT
        ).json()
        assert job["status"] == "failed" and "cycle" in job["error"]["detail"] and job["error"]["status"] == 422
        _problem(c.get(f"/v1/analyses/{job['id']}/recording"), 409, "failed")
        _problem(c.get("/v1/analyses/an_0000000000000000"), 404)
