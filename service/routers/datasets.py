"""Datasets: Parquet trajectory tables, streamed to disk, footer-checked, validated by gaitlab.table."""

from __future__ import annotations

import asyncio
import logging
from typing import Annotated, Any

from fastapi import APIRouter, Query, Request, Response
from fastapi.responses import FileResponse

from .. import tasks
from ..deps import Config, Cursor, Limit, Runner, Store, Tenant, page
from ..problems import PROBLEM_JSON, Problem, not_found
from ..storage import Storage
from ..uploads import check_content_type, check_footer, receive_body

router = APIRouter(prefix="/datasets", tags=["datasets"])
log = logging.getLogger("gaitlab.service")

PROBLEMS = {code: {"description": text, "content": {PROBLEM_JSON: {}}} for code, text in
            ((401, "missing or unknown API key"), (404, "unknown dataset"), (413, "body or table too large"),
             (415, "not sent as Parquet"), (422, "not a valid trajectory table"))}
PARQUET_BODY = {"requestBody": {"required": True, "content": {
    "application/vnd.apache.parquet": {"schema": {"type": "string", "format": "binary"}},
    "application/octet-stream": {"schema": {"type": "string", "format": "binary"}}}}}


async def store_upload(request: Request, tenant: str, name: str, storage: Storage, runner, settings) -> dict[str, Any]:
    """Stream, check the footer, validate in a worker process, then make the dataset visible."""
    check_content_type(request)
    temp = storage.temp_path(".parquet")
    upload = await receive_body(request, temp, settings.max_upload_bytes)
    try:
        facts = await asyncio.to_thread(check_footer, temp, settings)
        outcome = await runner.call(tasks.inspect_table, str(temp))
        if "error" in outcome:
            raise Problem(**_problem_args(outcome["error"]))
        summary = {**outcome["result"], "footer": facts}
        return storage.add_dataset(tenant, temp, name, upload.sha256, summary)
    finally:
        temp.unlink(missing_ok=True)


def _problem_args(error: dict[str, Any]) -> dict[str, Any]:
    """Problem arguments from a worker's error dict (an internal error's traceback goes to the log only)."""
    if "trace" in error:
        log.error("worker error: %s\n%s", error["detail"], error["trace"])
    extras = {k: v for k, v in error.items() if k not in ("status", "title", "detail", "trace")}
    return {"status": int(error["status"]), "detail": error["detail"], "title": error.get("title"), **extras}


@router.post("", status_code=201, summary="Upload a trajectory table (Parquet body)",
             responses=PROBLEMS, openapi_extra=PARQUET_BODY)
async def upload_dataset(request: Request, response: Response, tenant: Tenant, storage: Store, runner: Runner,
                         settings: Config,
                         name: Annotated[str, Query(max_length=200, description="a label")] = "upload"
                         ) -> dict[str, Any]:
    dataset = await store_upload(request, tenant, name, storage, runner, settings)
    response.headers["Location"] = f"/v1/datasets/{dataset['id']}"
    return dataset


@router.get("", summary="List datasets (paged)", responses=PROBLEMS)
async def list_datasets(request: Request, tenant: Tenant, storage: Store, settings: Config,
                        limit: Limit = None, cursor: Cursor = 0) -> dict[str, Any]:
    items, nxt = storage.list_datasets(tenant, cursor, limit or settings.page_size)
    return page(items, nxt, request)


@router.get("/{dataset_id}", summary="One dataset's summary", responses=PROBLEMS)
async def get_dataset(dataset_id: str, tenant: Tenant, storage: Store) -> dict[str, Any]:
    dataset = storage.get_dataset(tenant, dataset_id)
    if dataset is None:
        raise not_found("dataset", dataset_id)
    return dataset


@router.get("/{dataset_id}/table", summary="The stored Parquet file, byte-identical to the upload",
            response_class=FileResponse, responses={200: {"content": {"application/vnd.apache.parquet": {}}},
                                                    **PROBLEMS})
async def get_table(dataset_id: str, tenant: Tenant, storage: Store) -> FileResponse:
    dataset = storage.get_dataset(tenant, dataset_id)
    if dataset is None:
        raise not_found("dataset", dataset_id)
    return FileResponse(storage.dataset_path(dataset_id), media_type="application/vnd.apache.parquet",
                        filename=f"{dataset_id}.parquet", headers={"ETag": f'"{dataset["sha256"]}"'})


@router.delete("/{dataset_id}", status_code=204, summary="Delete a dataset", responses=PROBLEMS)
async def delete_dataset(dataset_id: str, tenant: Tenant, storage: Store) -> Response:
    if not storage.delete_dataset(tenant, dataset_id):
        raise not_found("dataset", dataset_id)
    return Response(status_code=204)
