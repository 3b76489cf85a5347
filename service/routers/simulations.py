"""Simulations: the noisy N-link swimmer (gaitlab.simulate) producing a stored dataset."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Response
from starlette.concurrency import run_in_threadpool

from .. import tasks, validation
from ..deps import Config, Runner, Store, Tenant
from ..problems import RESPONSES, from_worker
from ..responses import DatasetPublic
from ..schemas import SimulationRequest
from ..storage import Storage
from ..uploads import file_sha256

router = APIRouter(prefix="/simulations", tags=["simulations"])


def _store(storage: Storage, tenant: str, temp, name: str, summary: dict[str, Any]) -> dict[str, Any]:
    return storage.add_dataset(tenant, temp, name, file_sha256(temp), summary)


@router.post(
    "",
    status_code=201,
    summary="Simulate a noisy swimmer trial set; returns the stored dataset",
    response_model=DatasetPublic,
    response_model_exclude_unset=True,
    responses=RESPONSES,
)
async def create_simulation(
    body: SimulationRequest, response: Response, tenant: Tenant, storage: Store, runner: Runner, settings: Config
) -> dict[str, Any]:
    samples = body.cycles * body.trials * body.samples_per_cycle
    validation.bounded("body.cycles x body.trials x body.samples_per_cycle", samples, settings.max_simulated_samples)
    validation.gait(body.gait, body.links - 1, "body.gait")
    params = body.model_dump(exclude={"name"})
    temp = storage.temp_path(".parquet")
    try:
        await run_in_threadpool(storage.reserve, 0)
        outcome = await runner.call(tasks.simulate_table, params, str(temp))
        if "error" in outcome:
            raise from_worker(outcome["error"])
        dataset = await run_in_threadpool(
            _store, storage, tenant, temp, body.name, {**outcome["result"], "simulation": params}
        )
    finally:
        temp.unlink(missing_ok=True)
    response.headers["Location"] = f"/v1/datasets/{dataset['id']}"
    return dataset
