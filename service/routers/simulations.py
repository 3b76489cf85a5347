"""Simulations: the noisy N-link swimmer (gaitlab.simulate) producing a stored dataset."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Response

from .. import tasks
from ..deps import Config, Runner, Store, Tenant
from ..problems import Problem
from ..schemas import SimulationRequest
from ..uploads import file_sha256
from .datasets import PROBLEMS, _problem_args

router = APIRouter(prefix="/simulations", tags=["simulations"])


@router.post("", status_code=201, summary="Simulate a noisy swimmer trial set; returns the stored dataset",
             responses=PROBLEMS)
async def create_simulation(body: SimulationRequest, response: Response, tenant: Tenant, storage: Store,
                            runner: Runner, settings: Config) -> dict[str, Any]:
    samples = body.cycles * body.trials * body.samples_per_cycle
    if samples > settings.max_simulated_samples:
        raise Problem(422, f"cycles x trials x samples_per_cycle = {samples} is over the limit of "
                           f"{settings.max_simulated_samples}")
    params = body.model_dump(exclude={"name"})
    temp = storage.temp_path(".parquet")
    try:
        outcome = await runner.call(tasks.simulate_table, params, str(temp))
        if "error" in outcome:
            raise Problem(**_problem_args(outcome["error"]))
        dataset = storage.add_dataset(tenant, temp, body.name, file_sha256(temp), {**outcome["result"], "simulation": params})
    finally:
        temp.unlink(missing_ok=True)
    response.headers["Location"] = f"/v1/datasets/{dataset['id']}"
    return dataset
