"""API keys: 401 without or with a wrong key, tenants isolated (404), keys kept only as digests."""

from __future__ import annotations

import hashlib
import subprocess
import sys

import httpx
import pytest

from service.app import create_app
from service.auth import hash_key, load_keys
from service.settings import Settings
from tests.service_fixtures import KEY_A, KEY_B, PARQUET, ROOT, parquet_bytes, simulated_frame


@pytest.fixture(scope="module")
def body() -> bytes:
    return parquet_bytes(simulated_frame(links=3, cycles=4, seed=9, samples_per_cycle=40))


def test_missing_or_wrong_key_is_401(keyed_server):
    for key in (None, "not-a-configured-key-0000000000"):
        with keyed_server.client(key) as c:
            for method, path in (("GET", "/v1/datasets"), ("POST", "/v1/analyses"), ("GET", "/v1/optimizations")):
                r = c.request(method, path)
                assert r.status_code == 401, (key, path, r.text)
                assert r.headers["content-type"].startswith("application/problem+json")
                assert r.headers["www-authenticate"].startswith("Bearer")
    with httpx.Client(base_url=keyed_server.url, headers={"Authorization": f"Basic {KEY_A}"}) as c:
        assert c.get("/v1/datasets").status_code == 401
    assert httpx.get(keyed_server.url + "/healthz").status_code == 200  # health needs no key


def test_another_tenants_ids_answer_404(keyed_server, body):
    with keyed_server.client(KEY_A) as a, keyed_server.client(KEY_B) as b:
        ds = a.post("/v1/datasets", content=body, headers=PARQUET).json()["id"]
        for path in (f"/v1/datasets/{ds}", f"/v1/datasets/{ds}/table"):
            assert b.get(path).status_code == 404 and a.get(path).status_code == 200
        assert b.delete(f"/v1/datasets/{ds}").status_code == 404
        assert b.post("/v1/analyses", json={"dataset_id": ds, "cost": "identity"}).status_code == 404
        assert ds not in {d["id"] for d in b.get("/v1/datasets?limit=1000").json()["items"]}
        session = a.post("/v1/optimizations", json={"links": 3, "start": "pair:0,1"})
        if session.status_code == 201:  # the optimizer is available
            sid = session.json()["id"]
            assert b.get(f"/v1/optimizations/{sid}").status_code == 404
            assert b.get(f"/v1/optimizations/{sid}/next").status_code == 404
        assert a.get(f"/v1/datasets/{ds}").status_code == 200


def test_keys_are_not_stored_in_plain_text(keyed_server, body):
    with keyed_server.client(KEY_A) as a:
        assert a.post("/v1/datasets", content=body, headers=PARQUET).status_code == 201
    files = [p for p in keyed_server.data_dir.rglob("*") if p.is_file()]
    assert any(p.name.startswith("gaitlab.sqlite3") for p in files)
    stored = b"".join(p.read_bytes() for p in files)
    for key in (KEY_A, KEY_B):
        assert key.encode() not in stored
        assert hashlib.sha256(key.encode()).hexdigest().encode() in stored  # the digest is what is kept
    assert KEY_A not in keyed_server.log.read_text()


def test_key_file_with_digests_and_comments(tmp_path):
    keys = tmp_path / "keys"
    keys.write_text(f"# lab keys\nsha256:{hash_key(KEY_A)}  # robot\n{KEY_B}\n\n")
    ring = load_keys(Settings(api_keys_file=keys, data_dir=tmp_path))
    assert ring.tenant(KEY_A) and ring.tenant(KEY_B) and ring.tenant(KEY_A) != ring.tenant(KEY_B)
    assert ring.tenant("some-other-key-000000000") is None
    keys.write_text("short\n")
    with pytest.raises(ValueError, match="at least 16"):
        load_keys(Settings(api_keys_file=keys, data_dir=tmp_path))


@pytest.mark.parametrize(
    "keys, message", [(None, "refusing to bind 0.0.0.0"), ("secret", "at least 16")], ids=["no-keys", "short-key"]
)
def test_server_refuses_to_start_open_on_a_network_or_with_a_weak_key(tmp_path, keys, message):
    env = {"PATH": "/usr/bin:/bin", "PYTHONPATH": str(ROOT), **({"GAITLAB_API_KEYS": keys} if keys else {})}
    run = subprocess.run(
        [sys.executable, "-m", "service.server", "--host", "0.0.0.0", "--port", "9", "--data-dir", str(tmp_path / "d")],
        env=env,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert run.returncode == 2 and message in run.stderr, run.stderr


@pytest.mark.anyio
async def test_open_server_answers_only_loopback_clients(tmp_path):
    app = create_app(Settings(data_dir=tmp_path))
    transport = httpx.ASGITransport(app=app, client=("192.0.2.7", 4000))
    async with httpx.AsyncClient(transport=transport, base_url="http://gaitlab") as c:
        r = await c.get("/v1/datasets")
    assert r.status_code == 403 and "loopback" in r.json()["detail"]
