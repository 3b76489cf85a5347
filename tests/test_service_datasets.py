"""Datasets and simulations over HTTP against a real uvicorn server: the upload flow and each bad input."""

from __future__ import annotations

import hashlib

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from tests.service_fixtures import PARQUET, parquet_bytes, simulated_frame

PROBLEM = "application/problem+json"


@pytest.fixture(scope="module")
def frame() -> pd.DataFrame:
    return simulated_frame(links=3, cycles=8, seed=3)


def assert_problem(response, status: int, *words: str) -> dict:
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith(PROBLEM)
    body = response.json()
    assert body["status"] == status and body["title"] and body["detail"]
    assert body["type"] == "about:blank" or body["type"].startswith("tag:gaitlab,2026:problem:")
    for word in words:
        assert word in body["detail"] or word in body.get("columns", []), (word, body)
    return body


def test_upload_summary_and_byte_identical_read_back(keyed_server, frame):
    body = parquet_bytes(frame)
    with keyed_server.client() as c:
        r = c.post("/v1/datasets", params={"name": "swim"}, content=body, headers=PARQUET)
        assert r.status_code == 201, r.text
        ds = r.json()
        assert r.headers["location"] == f"/v1/datasets/{ds['id']}"
        t = frame["t"].to_numpy()
        assert ds["name"] == "swim" and ds["rows"] == len(frame) and ds["trials"] == 1 and ds["dim"] == 2
        assert ds["has_pose"] and ds["has_power"]
        assert ds["duration"] == pytest.approx(t[-1] - t[0])
        assert ds["sample_rate"] == pytest.approx(1 / np.median(np.diff(t)))
        assert ds["sha256"] == hashlib.sha256(body).hexdigest()
        back = c.get(f"/v1/datasets/{ds['id']}/table")
        assert back.status_code == 200 and back.content == body
        rrd = c.get(f"/v1/datasets/{ds['id']}/recording")
        assert rrd.status_code == 200 and rrd.content[:4] == b"RRF2"
        assert c.get(f"/v1/datasets/{ds['id']}/recording").content == rrd.content  # made once, then served
        assert c.get(f"/v1/datasets/{ds['id']}").json() == ds


def test_listing_pages_and_delete(keyed_server, frame):
    body = parquet_bytes(frame.iloc[:400])
    with keyed_server.client() as c:
        ids = [c.post("/v1/datasets", content=body, headers=PARQUET).json()["id"] for _ in range(3)]
        seen, url = [], "/v1/datasets?limit=2"
        while url:
            page = c.get(url).json()
            assert len(page["items"]) <= 2
            seen += [d["id"] for d in page["items"]]
            url = page["next"]
        assert set(ids) <= set(seen) and len(seen) == len(set(seen))
        assert c.delete(f"/v1/datasets/{ids[0]}").status_code == 204
        assert_problem(c.get(f"/v1/datasets/{ids[0]}"), 404, ids[0])
        assert_problem(c.get(f"/v1/datasets/{ids[0]}/table"), 404)
        assert_problem(c.get(f"/v1/datasets/{ids[0]}/recording"), 404)
        assert_problem(c.delete(f"/v1/datasets/{ids[0]}"), 404)


def test_simulation_through_the_api(keyed_server):
    with keyed_server.client() as c:
        r = c.post(
            "/v1/simulations",
            json={"links": 4, "gait": "pair:0,2", "cycles": 6, "trials": 2, "samples_per_cycle": 50, "seed": 5},
        )
        assert r.status_code == 201, r.text
        ds = r.json()
        assert ds["dim"] == 3 and ds["trials"] == 2 and ds["rows"] == 2 * (6 * 50 + 1)
        assert ds["has_pose"] and ds["has_power"] and ds["simulation"]["gait"] == "pair:0,2"
        table = pq.read_table(pa.BufferReader(c.get(f"/v1/datasets/{ds['id']}/table").content))
        assert {"t", "r0", "r1", "r2", "x", "y", "theta", "power", "trial"} <= set(table.column_names)
        assert_problem(c.post("/v1/simulations", json={"links": 4, "gait": "pair:0,9"}), 422, "pair:0,9")
        assert_problem(c.post("/v1/simulations", json={"links": 4, "gait": "/etc/passwd"}), 422, "/etc/passwd")
        assert_problem(c.post("/v1/simulations", json={"links": 1}), 422, "links")


def test_simulation_departures_through_the_api(keyed_server):
    """A modified body over HTTP: its settings reach the simulator (the table's metadata, the signed power
    of a joint spring) and out-of-range values are a 422 naming the field."""
    import json

    departures = {"drag_exponent": 3.0, "lag_cycles": 0.1, "joint_stiffness": 0.2, "noise_correlation_cycles": 0.05}
    with keyed_server.client() as c:
        r = c.post(
            "/v1/simulations",
            json={
                "links": 3,
                "gait": "circle:1",
                "cycles": 4,
                "samples_per_cycle": 50,
                "seed": 2,
                "departures": departures,
            },
        )
        assert r.status_code == 201, r.text
        ds = r.json()
        assert ds["simulation"]["departures"] == departures
        raw = c.get(f"/v1/datasets/{ds['id']}/table").content
        meta = json.loads(pq.read_schema(pa.BufferReader(raw)).metadata[b"gaitlab"])
        assert meta["departures"] == departures
        assert set(meta["departures_description"]) == set(departures)
        power = pq.read_table(pa.BufferReader(raw)).column("power").to_numpy()
        assert (power < 0).any()  # the spring returns energy on part of the cycle: accepted, not refused
        assert_problem(c.post("/v1/simulations", json={"departures": {"drag_exponent": 1.5}}), 422, "drag_exponent")
        assert_problem(c.post("/v1/simulations", json={"departures": {"mass": 1.0}}), 422, "mass")


def _nan_frame(frame):
    bad = frame.copy()
    bad.loc[10:12, "r1"] = np.nan
    bad.loc[20, "x"] = np.inf
    return bad


def _backwards(frame):
    bad = frame.copy()
    bad.loc[30, "t"] = bad.loc[28, "t"]
    return bad


@pytest.mark.parametrize(
    "make, words",
    [
        (lambda f: f.drop(columns=["t"]), ["t"]),
        (lambda f: f.drop(columns=["r0", "r1", "rdot0", "rdot1"]), ["no shape columns"]),
        (lambda f: f.drop(columns=["r0"]), ["r0"]),
        (_nan_frame, ["r1", "x", "non-finite"]),
        (_backwards, ["t", "strictly increasing"]),
        (lambda f: f.iloc[:5], ["5 sample"]),
        (lambda f: f.assign(r0=f["r0"].astype(str)), ["r0", "not numeric"]),
    ],
    ids=["missing-t", "no-shape", "missing-r0", "nan-inf", "t-backwards", "too-few-samples", "text-column"],
)
def test_invalid_tables_are_422_naming_the_column(keyed_server, frame, make, words):
    with keyed_server.client() as c:
        before = c.get("/v1/datasets?limit=1000").json()["items"]
        body = assert_problem(c.post("/v1/datasets", content=parquet_bytes(make(frame)), headers=PARQUET), 422, *words)
        assert body["problems"] and all("message" in p for p in body["problems"])
        assert c.get("/v1/datasets?limit=1000").json()["items"] == before


def test_not_parquet_truncated_empty_and_wrong_type(keyed_server, frame):
    body = parquet_bytes(frame)
    with keyed_server.client() as c:
        assert_problem(c.post("/v1/datasets", content=b"t,r0\n0,1\n" * 50, headers=PARQUET), 422, "not a Parquet")
        assert_problem(c.post("/v1/datasets", content=body[: len(body) // 2], headers=PARQUET), 422, "truncated")
        assert_problem(c.post("/v1/datasets", content=body[:-100] + body[-8:], headers=PARQUET), 422)
        assert_problem(c.post("/v1/datasets", content=b"", headers=PARQUET), 422, "empty")
        assert_problem(c.post("/v1/datasets", content=body, headers={"Content-Type": "text/csv"}), 415, "Parquet")


def test_oversized_body_is_413_declared_or_streamed(keyed_server):
    big = b"PAR1" + bytes(5 * 2**20)
    with keyed_server.client() as c:
        assert_problem(c.post("/v1/datasets", content=big, headers=PARQUET), 413, "limit")

        def chunks():  # no Content-Length: the limit is enforced while streaming
            for _ in range(6):
                yield bytes(2**20)

        assert_problem(c.post("/v1/datasets", content=chunks(), headers=PARQUET), 413, "limit")
        assert_problem(
            c.post("/v1/simulations", content=b"{" + b" " * 2**21 + b"}", headers={"Content-Type": "application/json"}),
            413,
        )


def test_decompression_bomb_refused_from_the_footer(keyed_server):
    rows = 1_000_000  # five times the test server's row limit, in a file of a few kB
    frame = pd.DataFrame({"t": np.zeros(rows), "r0": np.zeros(rows)})
    body = parquet_bytes(frame, compression="zstd")
    assert len(body) < 100_000
    with keyed_server.client() as c:
        problem = assert_problem(
            c.post("/v1/datasets", content=body, headers=PARQUET), 413, "rows", "nothing was decoded"
        )
        assert problem["declared"]["rows"] == rows
        wide = pd.DataFrame({f"c{k}": np.zeros(20) for k in range(100)})
        assert_problem(c.post("/v1/datasets", content=parquet_bytes(wide), headers=PARQUET), 413, "columns")


def test_request_validation_errors_are_problems_not_500(keyed_server):
    with keyed_server.client() as c:
        assert_problem(c.get("/v1/datasets?limit=0"), 422, "limit")
        assert_problem(c.get("/v1/datasets?cursor=abc"), 422, "cursor")
        assert_problem(
            c.post("/v1/simulations", content=b"{nope", headers={"Content-Type": "application/json"}), 422, "JSON"
        )
        assert_problem(c.post("/v1/simulations", json={"cycles": -1}), 422, "cycles")
        assert_problem(c.get("/v1/nothing-here"), 404, "/v1/nothing-here")
        assert_problem(c.put("/v1/datasets"), 405)
        schema = c.get("/openapi.json").json()
        assert {"/v1/datasets", "/v1/analyses", "/v1/optimizations", "/v1/simulations"} <= set(schema["paths"])
