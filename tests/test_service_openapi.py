"""The published response schemas (/openapi.json) against the real server's answers.

Every JSON answer of the service is a named object schema with properties, every error answer is
application/problem+json with the ProblemDetails schema, and real responses of each resource validate
(``jsonschema``, draft 2020-12 as OpenAPI 3.1 uses) against the schema the server publishes for them, with
every object closed to the members it declares: a key the library adds to a result without the model
declaring it fails here. The analysis and the ask/tell session are also compared with what the server
stored, byte for byte in their JSON: the response models change nothing on the wire.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import sqlite3
from typing import Any

import httpx
import jsonschema
import pytest

from tests.service_fixtures import PARQUET, parquet_bytes, simulated_frame

WAIT = {"Prefer": "wait=60"}
PROBLEM_JSON = "application/problem+json"
FILE_TYPES = {"application/vnd.apache.parquet", "application/octet-stream"}
FREE_FORM = {
    "DatasetPublic.metadata": "the table's own gaitlab metadata, as written by whoever made the table",
    "JobErrorPublic.problems[]": "the table validator's findings (gaitlab.table.TableError.problems)",
}
"""Members whose schema is any JSON object or value, on purpose (each reached from a 2xx answer)."""


@pytest.fixture
def spec(keyed_server) -> dict[str, Any]:
    r = httpx.get(keyed_server.url + "/openapi.json", timeout=30)
    assert r.status_code == 200
    return r.json()


def operations(spec: dict[str, Any]):
    for path, item in spec["paths"].items():
        for method, operation in item.items():
            yield path, method, operation


def resolve(spec: dict[str, Any], schema: dict[str, Any]) -> dict[str, Any]:
    while "$ref" in schema:
        schema = spec["components"]["schemas"][schema["$ref"].rsplit("/", 1)[1]]
    return schema


def untyped(schema: dict[str, Any]) -> bool:
    """Any JSON value ({}), or an object without properties whose members are any JSON."""
    meta = {"title", "description", "default"}
    if not set(schema) - meta:
        return True
    return (
        schema.get("type") == "object"
        and not schema.get("properties")
        and schema.get("additionalProperties", True) in (True, {})
    )


def free_form_members(spec: dict[str, Any], schema: dict[str, Any], label: str, seen: set[str]) -> set[str]:
    """Labels (Model.member, [] for items, {} for map values) of the untyped schemas reachable from ``schema``."""
    if "$ref" in schema:
        name = schema["$ref"].rsplit("/", 1)[1]
        if name in seen:
            return set()
        seen.add(name)
        return free_form_members(spec, resolve(spec, schema), name, seen)
    if untyped(schema):
        return {label}
    found: set[str] = set()
    for option in schema.get("anyOf", []) + schema.get("oneOf", []):
        found |= free_form_members(spec, option, label, seen)
    for name, member in schema.get("properties", {}).items():
        found |= free_form_members(spec, member, f"{label}.{name}", seen)
    if isinstance(schema.get("items"), dict):
        found |= free_form_members(spec, schema["items"], f"{label}[]", seen)
    if isinstance(schema.get("additionalProperties"), dict):
        found |= free_form_members(spec, schema["additionalProperties"], f"{label}{{}}", seen)
    return found


def test_every_json_answer_is_a_typed_object_and_every_error_a_problem(spec):
    json_answers, free = 0, set()
    for path, method, operation in operations(spec):
        answers = operation["responses"]
        assert any(code.startswith("2") for code in answers), (method, path)
        for code, answer in answers.items():
            content = answer.get("content", {})
            where = f"{method.upper()} {path} {code}"
            if code[0] in "45":
                assert set(content) == {PROBLEM_JSON}, where
                assert content[PROBLEM_JSON]["schema"] == {"$ref": "#/components/schemas/ProblemDetails"}, where
            elif code == "204":
                assert not content, where
            elif "application/json" in content:
                schema = content["application/json"]["schema"]
                target = resolve(spec, schema)
                assert "$ref" in schema and target["type"] == "object" and target["properties"], (where, schema)
                json_answers += 1
                free |= free_form_members(spec, schema, where, set())
            else:
                assert set(content) <= FILE_TYPES and content, where
    assert json_answers >= 14  # every JSON endpoint (12 under /v1, /healthz, /readyz), 200 and 202 alike
    assert free == set(FREE_FORM), sorted(free)
    problem = spec["components"]["schemas"]["ProblemDetails"]
    assert {"type", "title", "status", "detail"} <= set(problem["required"])


# ------------------------------------------------------------------------------------------ validation
def closed(node: Any) -> Any:
    """The schema with every object that declares properties closed to them (additionalProperties false)."""
    if isinstance(node, dict):
        out = {k: closed(v) for k, v in node.items()}
        if "properties" in out and out.get("additionalProperties", True) is True:
            out["additionalProperties"] = False
        return out
    if isinstance(node, list):
        return [closed(v) for v in node]
    return node


def published(spec: dict[str, Any], path: str, method: str, status: int, media: str = "application/json"):
    """A validator of the schema /openapi.json publishes for one answer, its objects closed (problems open)."""
    schema = spec["paths"][path][method.lower()]["responses"][str(status)]["content"][media]["schema"]
    components = spec["components"] if media == PROBLEM_JSON else closed(spec["components"])
    return jsonschema.Draft202012Validator({**schema, "components": components})


def answer(spec: dict[str, Any], r: httpx.Response, path: str, status: int) -> Any:
    """The body of ``r`` (for the operation at ``path``), after checking its status and that it validates."""
    assert r.status_code == status, r.text
    media = r.headers["content-type"].split(";")[0]
    body = r.json()
    errors = sorted(published(spec, path, r.request.method, status, media).iter_errors(body), key=str)
    assert not errors, [f"{'/'.join(map(str, e.absolute_path))}: {e.message[:200]}" for e in errors[:10]]
    return body


def fields_of(result: type) -> set[str]:
    return {f.name for f in dataclasses.fields(result)}


def stored(server, table: str, ident: str, column: str) -> Any:
    """A JSON column of the server's own SQLite row (read-only), as the server wrote it."""
    with sqlite3.connect(f"file:{server.data_dir / 'gaitlab.sqlite3'}?mode=ro", uri=True) as db:
        (text,) = db.execute(f"SELECT {column} FROM {table} WHERE id = ?", (ident,)).fetchone()
    return json.loads(text)


@pytest.fixture(scope="module")
def recording():
    return simulated_frame(links=3, cycles=12, seed=23, gait="serpenoid:1,-0.5", samples_per_cycle=100)


def test_health_and_problems_validate(keyed_server, spec):
    with keyed_server.client() as c:
        answer(spec, c.get("/healthz"), "/healthz", 200)
        answer(spec, c.get("/readyz"), "/readyz", 200)
        missing = answer(spec, c.get("/v1/datasets/ds_0000000000000000"), "/v1/datasets/{dataset_id}", 404)
        assert missing["status"] == 404 and "ds_0000000000000000" in missing["detail"]
        bad = answer(spec, c.post("/v1/analyses", json={"dataset_id": 7}), "/v1/analyses", 422)
        assert [e["location"] for e in bad["errors"]] == ["body.dataset_id"]


def test_datasets_and_simulations_validate(keyed_server, spec, recording):
    with keyed_server.client() as c:
        uploaded = answer(
            spec, c.post("/v1/datasets", content=parquet_bytes(recording), headers=PARQUET), "/v1/datasets", 201
        )
        assert uploaded["footer"]["rows"] == len(recording) and uploaded["has_power"]
        one = answer(spec, c.get(f"/v1/datasets/{uploaded['id']}"), "/v1/datasets/{dataset_id}", 200)
        assert json.dumps(one) == json.dumps(uploaded)
        row = {k: v for k, v in one.items() if k not in ("id", "name", "created", "size", "sha256")}
        assert json.dumps(row) == json.dumps(stored(keyed_server, "datasets", one["id"], "summary"))
        listing = answer(spec, c.get("/v1/datasets", params={"limit": 2}), "/v1/datasets", 200)
        assert len(listing["items"]) <= 2
        simulation = {"links": 3, "cycles": 3, "samples_per_cycle": 40, "gait": "circle:0.5", "seed": 2}
        simulated = answer(spec, c.post("/v1/simulations", json=simulation), "/v1/simulations", 201)
        assert simulated["simulation"]["gait"] == "circle:0.5" and "footer" not in simulated
        assert simulated["rows"] == 3 * 40 + 1  # both ends of the time span, as simulate() samples it


def test_an_analysis_with_its_score_report_validates_and_is_stored_as_answered(keyed_server, spec, recording):
    from gaitlab.score import ScoreReport
    from service.responses import AnalysisResultPublic

    with keyed_server.client() as c:
        ds = c.post("/v1/datasets", content=parquet_bytes(recording), headers=PARQUET).json()
        request = {"dataset_id": ds["id"], "cost": "measured", "options": {"bootstrap": 20, "refits": 10}}
        queued = c.post("/v1/analyses", json=request)
        first = answer(spec, queued, "/v1/analyses", queued.status_code)
        if first["status"] != "done":
            assert queued.status_code == 202 and "result" not in first  # absent, not null
        done = answer(spec, c.get(queued.headers["location"], headers=WAIT), "/v1/analyses/{analysis_id}", 200)
        assert done["status"] == "done", done
        result = done["result"]
        assert fields_of(ScoreReport) <= set(result)  # every field of the library's result, in a fresh answer
        assert result["verdict_kind"] in ("near-optimal", "not-optimal", "inconclusive")
        assert result["cost"]["kind"] == "measured" and result["cost_check"] is not None  # measured-cost members
        assert json.dumps(result) == json.dumps(stored(keyed_server, "jobs", done["id"], "result"))
        older = {k: v for k, v in result.items() if k != "headroom_ci"}  # stored before a field was added
        assert AnalysisResultPublic.model_validate(older).model_dump(mode="json", exclude_unset=True) == older
        listing = answer(spec, c.get("/v1/analyses", params={"limit": 3}), "/v1/analyses", 200)
        assert listing["items"]


def test_an_ask_tell_session_validates_at_every_step(keyed_server, spec):
    from gaitlab.gaits import Gait
    from gaitlab.optimize import TrialReport
    from gaitlab.simulate import simulate
    from gaitlab.swimmer import Swimmer

    with keyed_server.client() as c:
        opened = c.post("/v1/optimizations", json={"links": 3, "start": "pair:0,1", "step": "trust"})
        session = answer(spec, opened, "/v1/optimizations", 201)
        sid = session["id"]
        assert session["config"]["settings"]["step"] == "trust" and "result" not in session
        command = answer(
            spec,
            c.get(f"/v1/optimizations/{sid}/next", params={"samples": 32}),
            "/v1/optimizations/{session_id}/next",
            200,
        )
        gait = Gait.from_dict({"parameterization": command["parameterization"], "params": command["params"]})
        frame = simulate(Swimmer(3), gait, cycles=12, seed=5)
        told = c.post(
            f"/v1/optimizations/{sid}/trials", content=parquet_bytes(frame), headers=PARQUET, params={"samples": 32}
        )
        trial = answer(spec, told, "/v1/optimizations/{session_id}/trials", 200)
        assert fields_of(TrialReport) - {"rule"} | {"radius"} <= set(trial["report"])
        assert trial["report"]["trust"] == "first" and trial["report"]["power_exponent"]["fitted"]
        after = answer(spec, c.get(f"/v1/optimizations/{sid}"), "/v1/optimizations/{session_id}", 200)
        assert json.dumps(after["history"]) == json.dumps(stored(keyed_server, "sessions", sid, "history"))
        assert after["history"][0]["dataset_id"] == trial["dataset_id"]
        answer(spec, c.get("/v1/optimizations", params={"limit": 3}), "/v1/optimizations", 200)


@pytest.mark.slow
def test_a_simulated_run_validates_queued_and_done(keyed_server, spec):
    from gaitlab.studies.simulated import SimulatedOptimization

    with keyed_server.client() as c:
        body = {"links": 3, "start": "pair:0,1", "simulate": True, "iterations": 1, "cycles": 10, "seed": 4}
        queued = answer(spec, c.post("/v1/optimizations", json=body), "/v1/optimizations", 202)
        assert queued["mode"] == "simulated"
        done = answer(
            spec, c.get(f"/v1/optimizations/{queued['id']}", headers=WAIT), "/v1/optimizations/{session_id}", 200
        )
        assert done["status"] == "done", done
        assert fields_of(SimulatedOptimization) <= set(done["result"])
        assert done["result"]["settings"]["iterations"] == 1 and done["history"][0]["true_efficiency"] is not None


# ------------------------------------------------------------------------------------------ derivation
def test_a_result_model_follows_its_dataclass():
    from service.responses import Public, from_fields

    @dataclasses.dataclass(frozen=True)
    class Result:
        count: int
        value: float
        values: list[float]
        note: str | None
        extra: dict

    @from_fields(Result, types_={"extra": dict[str, int]})
    class ResultPublic(Public):
        """A toy result."""

        own: bool = False

    assert list(ResultPublic.model_fields) == ["count", "value", "values", "note", "extra", "own"]
    schema = ResultPublic.model_json_schema()["properties"]
    assert schema["value"]["type"] == ["number", "null"] and schema["values"]["items"]["type"] == ["number", "null"]
    assert schema["count"]["type"] == "integer" and schema["extra"]["additionalProperties"]["type"] == "integer"
    wire = {"count": 2, "value": 1, "values": [0.5, None], "note": None, "extra": {"a": 1}}
    assert json.loads(ResultPublic.model_validate(wire).model_dump_json(exclude_unset=True)) == wire
    assert ResultPublic.model_validate(wire).model_dump(exclude_unset=True)["value"] == 1  # an int stays an int
    assert ResultPublic.model_validate({"count": 2}).model_dump(exclude_unset=True) == {"count": 2}  # older record
    with pytest.raises(TypeError, match="renamed"):
        from_fields(Result, types_={"renamed": int})(copy.deepcopy(ResultPublic))
