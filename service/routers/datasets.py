"""Datasets: Parquet trajectory tables, streamed to disk, footer-checked, validated by gaitlab.table."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, Request, Response
from fastapi.responses import StreamingResponse

from ..deps import Config, Runner, Store, Tenant
from ..files import stream_file
from ..paging import Cursor, Limit, page
from ..problems import RESPONSES, not_found
from ..responses import DatasetPublic, DatasetsPublic
from ..uploads import PARQUET_BODY, store_upload

router = APIRouter(prefix="/datasets", tags=["datasets"])


@router.post(
    "",
    status_code=201,
    summary="Upload a trajectory table (Parquet body)",
    response_model=DatasetPublic,
    response_model_exclude_unset=True,
    responses=RESPONSES,
    openapi_extra=PARQUET_BODY,
)
async def upload_dataset(
    request: Request,
    response: Response,
    tenant: Tenant,
    storage: Store,
    runner: Runner,
    settings: Config,
    name: Annotated[str, Query(max_length=200, description="a label")] = "upload",
) -> dict[str, Any]:
    dataset = await store_upload(request, tenant, name, storage, runner, settings)
    response.headers["Location"] = f"/v1/datasets/{dataset['id']}"
    return dataset


@router.get(
    "",
    summary="List datasets (paged)",
    response_model=DatasetsPublic,
    response_model_exclude_unset=True,
    responses=RESPONSES,
)
def list_datasets(
    request: Request, tenant: Tenant, storage: Store, settings: Config, limit: Limit = None, cursor: Cursor = None
) -> dict[str, Any]:
    return page(request, lambda after, n: storage.list_datasets(tenant, after, n), cursor, limit or settings.page_size)


@router.get(
    "/{dataset_id}",
    summary="One dataset's summary",
    response_model=DatasetPublic,
    response_model_exclude_unset=True,
    responses=RESPONSES,
)
def get_dataset(dataset_id: str, tenant: Tenant, storage: Store) -> dict[str, Any]:
    dataset = storage.get_dataset(tenant, dataset_id)
    if dataset is None:
        raise not_found("dataset", dataset_id)
    return dataset


@router.get(
    "/{dataset_id}/table",
    summary="The stored Parquet file, byte-identical to the upload",
    response_class=StreamingResponse,
    responses={200: {"content": {"application/vnd.apache.parquet": {}}}, **RESPONSES},
)
def get_table(dataset_id: str, tenant: Tenant, storage: Store) -> StreamingResponse:
    opened = storage.open_dataset_file(tenant, dataset_id)
    if opened is None:
        raise not_found("dataset", dataset_id)
    dataset, handle = opened
    return stream_file(
        handle, "application/vnd.apache.parquet", f"{dataset_id}.parquet", {"ETag": f'"{dataset["sha256"]}"'}
    )


@router.delete("/{dataset_id}", status_code=204, summary="Delete a dataset", responses=RESPONSES)
def delete_dataset(dataset_id: str, tenant: Tenant, storage: Store) -> Response:
    if not storage.delete_dataset(tenant, dataset_id):
        raise not_found("dataset", dataset_id)
    return Response(status_code=204)
