"""Parquet uploads: the body streamed to disk under a size and free-space limit, the footer checked before
any decoding, the table validated in an interactive worker, then stored as one unit (service.storage)."""

from __future__ import annotations

import hashlib
import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fastapi import Request
from starlette.concurrency import run_in_threadpool
from starlette.requests import ClientDisconnect

from gaitlab.table import inspect_parquet

from . import tasks
from .problems import Problem, from_worker
from .settings import Settings
from .storage import Storage

PARQUET_TYPES = ("application/vnd.apache.parquet", "application/octet-stream", "application/x-parquet")
PARQUET_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            "application/vnd.apache.parquet": {"schema": {"type": "string", "format": "binary"}},
            "application/octet-stream": {"schema": {"type": "string", "format": "binary"}},
        },
    }
}
"""OpenAPI ``openapi_extra`` of an endpoint whose body is a Parquet file."""
MAGIC = b"PAR1"
WRITE_BLOCK = 2**16  # bytes gathered before each write to the temp file (written off the event loop)


@dataclass(frozen=True)
class Upload:
    path: Path
    size: int
    sha256: str


def check_content_type(request: Request) -> None:
    ctype = request.headers.get("content-type", "application/octet-stream").split(";")[0].strip().lower()
    if ctype not in PARQUET_TYPES:
        raise Problem(
            415,
            f"send the table as Parquet with Content-Type {PARQUET_TYPES[0]} (or {PARQUET_TYPES[1]}); got {ctype!r}",
        )


def _write(handle, block: bytes, storage: Storage) -> None:
    storage.reserve(len(block))
    handle.write(block)


def _finish(handle) -> None:
    handle.flush()
    os.fsync(handle.fileno())
    handle.close()


async def receive_body(request: Request, target: Path, limit: int, storage: Storage) -> Upload:
    """Write the body to ``target`` in blocks (never whole in memory); 413 past ``limit`` bytes, 507 when
    the disk would fill; on any failure the temp file is removed."""
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise Problem(
            413, f"body of {int(declared)} bytes exceeds the upload limit of {limit} bytes", limit_bytes=limit
        )
    if declared is not None and declared.isdigit():
        await run_in_threadpool(storage.reserve, int(declared))
    digest = hashlib.sha256()
    size = 0
    block = bytearray()
    handle = await run_in_threadpool(open, target, "wb")
    try:
        try:
            async for chunk in request.stream():
                size += len(chunk)
                if size > limit:
                    raise Problem(413, f"body exceeds the upload limit of {limit} bytes", limit_bytes=limit)
                digest.update(chunk)
                block += chunk
                if len(block) >= WRITE_BLOCK:
                    await run_in_threadpool(_write, handle, bytes(block), storage)
                    block.clear()
        except ClientDisconnect:
            raise Problem(
                400, f"the client disconnected after {size} bytes; nothing was stored", title="Client disconnected"
            ) from None
        if block:
            await run_in_threadpool(_write, handle, bytes(block), storage)
        await run_in_threadpool(_finish, handle)
    except BaseException:
        handle.close()
        target.unlink(missing_ok=True)
        raise
    if size == 0:
        target.unlink(missing_ok=True)
        raise Problem(422, "empty body: send a Parquet file", title="Not a Parquet file")
    return Upload(target, size, digest.hexdigest())


async def store_upload(
    request: Request, tenant: str, name: str, storage: Storage, runner: Any, settings: Settings
) -> dict[str, Any]:
    """Stream, check the footer, validate in an interactive worker, then make the dataset visible (or
    nothing: the temp file is removed on every path)."""
    check_content_type(request)
    temp = storage.temp_path(".parquet")
    try:
        upload = await receive_body(request, temp, settings.max_upload_bytes, storage)
        facts = await run_in_threadpool(check_footer, temp, settings)
        outcome = await runner.call(tasks.inspect_table, str(temp), settings.max_decoded_bytes)
        if "error" in outcome:
            raise from_worker(outcome["error"])
        summary = {**outcome["result"], "footer": facts}
        return await run_in_threadpool(storage.add_dataset, tenant, temp, name, upload.sha256, summary)
    finally:
        temp.unlink(missing_ok=True)


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(2**20), b""):
            digest.update(block)
    return digest.hexdigest()


def check_footer(path: Path, settings: Settings) -> dict[str, int]:
    """Read only the Parquet footer and refuse tables whose declared size is over the limits.

    A small file can declare millions of highly compressed rows (a decompression bomb, e.g. dictionary-encoded
    constant columns), so rows, columns, the encoded size and the decoded size (rows x 8 bytes per schema
    column) are checked here, before a single page is decoded.
    """
    size = path.stat().st_size
    with open(path, "rb") as handle:
        head = handle.read(4)
        if size < 12 or head != MAGIC:
            raise Problem(
                422, "the body is not a Parquet file (no PAR1 magic at the start)", title="Not a Parquet file"
            )
        handle.seek(size - 8)
        tail = handle.read(8)
    footer_len = struct.unpack("<I", tail[:4])[0]
    if tail[4:] != MAGIC:
        raise Problem(
            422, "the Parquet file is truncated or damaged (no PAR1 magic at the end)", title="Truncated Parquet file"
        )
    if footer_len > size - 12:
        raise Problem(
            422, f"the Parquet footer claims {footer_len} bytes but the file has {size}", title="Truncated Parquet file"
        )
    if footer_len > 16 * 2**20:
        raise Problem(413, f"Parquet footer of {footer_len} bytes is over the 16 MiB limit")
    try:
        summary = inspect_parquet(path)
    except ValueError as exc:
        raise Problem(422, str(exc), title="Damaged Parquet file") from None
    facts = {
        "rows": summary.rows,
        "columns": summary.columns,
        "uncompressed_bytes": summary.uncompressed_bytes,
        "decoded_bytes": summary.decoded_bytes,
    }
    for key, limit in (
        ("rows", settings.max_rows),
        ("columns", settings.max_columns),
        ("uncompressed_bytes", settings.max_uncompressed_bytes),
        ("decoded_bytes", settings.max_decoded_bytes),
    ):
        if facts[key] > limit:
            raise Problem(
                413,
                f"the Parquet footer declares {facts[key]} {key.replace('_', ' ')}, over the "
                f"limit of {limit} (max_{key}); nothing was decoded",
                title="Table too large",
                declared=facts,
                limits={key: limit},
            )
    if summary.rows == 0:
        raise Problem(422, "the table has no rows", title="Empty table")
    return facts
