"""Streaming a Parquet request body to disk under a size limit, and footer checks before any decoding."""

from __future__ import annotations

import hashlib
import os
import struct
from dataclasses import dataclass
from pathlib import Path

from fastapi import Request
from gaitlab.table import inspect_parquet

from .problems import Problem
from .settings import Settings

PARQUET_TYPES = ("application/vnd.apache.parquet", "application/octet-stream", "application/x-parquet")
MAGIC = b"PAR1"


@dataclass(frozen=True)
class Upload:
    path: Path
    size: int
    sha256: str


def check_content_type(request: Request) -> None:
    ctype = request.headers.get("content-type", "application/octet-stream").split(";")[0].strip().lower()
    if ctype not in PARQUET_TYPES:
        raise Problem(415, f"send the table as Parquet with Content-Type {PARQUET_TYPES[0]} "
                           f"(or {PARQUET_TYPES[1]}); got {ctype!r}")


async def receive_body(request: Request, target: Path, limit: int) -> Upload:
    """Write the body to ``target`` chunk by chunk (never whole in memory); 413 past ``limit`` bytes."""
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise Problem(413, f"body of {int(declared)} bytes exceeds the upload limit of {limit} bytes",
                      limit_bytes=limit)
    digest = hashlib.sha256()
    size = 0
    try:
        with open(target, "wb") as handle:
            async for chunk in request.stream():
                size += len(chunk)
                if size > limit:
                    raise Problem(413, f"body exceeds the upload limit of {limit} bytes", limit_bytes=limit)
                digest.update(chunk)
                handle.write(chunk)
            handle.flush()
            os.fsync(handle.fileno())
    except BaseException:
        target.unlink(missing_ok=True)
        raise
    if size == 0:
        target.unlink(missing_ok=True)
        raise Problem(422, "empty body: send a Parquet file", title="Not a Parquet file")
    return Upload(target, size, digest.hexdigest())


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(2**20), b""):
            digest.update(block)
    return digest.hexdigest()


def check_footer(path: Path, settings: Settings) -> dict[str, int]:
    """Read only the Parquet footer and refuse tables whose declared size is over the limits.

    A small file can declare millions of highly compressed rows (a decompression bomb), so rows, columns and
    the declared uncompressed size are checked here, before a single page is decoded.
    """
    size = path.stat().st_size
    with open(path, "rb") as handle:
        head = handle.read(4)
        if size < 12 or head != MAGIC:
            raise Problem(422, "the body is not a Parquet file (no PAR1 magic at the start)",
                          title="Not a Parquet file")
        handle.seek(size - 8)
        tail = handle.read(8)
    footer_len = struct.unpack("<I", tail[:4])[0]
    if tail[4:] != MAGIC:
        raise Problem(422, "the Parquet file is truncated or damaged (no PAR1 magic at the end)",
                      title="Truncated Parquet file")
    if footer_len > size - 12:
        raise Problem(422, f"the Parquet footer claims {footer_len} bytes but the file has {size}",
                      title="Truncated Parquet file")
    if footer_len > 16 * 2**20:
        raise Problem(413, f"Parquet footer of {footer_len} bytes is over the 16 MiB limit")
    try:
        summary = inspect_parquet(path)
    except ValueError as exc:
        raise Problem(422, str(exc), title="Damaged Parquet file") from None
    facts = {"rows": summary.rows, "columns": summary.columns, "uncompressed_bytes": summary.uncompressed_bytes}
    for key, limit in (("rows", settings.max_rows), ("columns", settings.max_columns),
                       ("uncompressed_bytes", settings.max_uncompressed_bytes)):
        if facts[key] > limit:
            raise Problem(413, f"the Parquet footer declares {facts[key]} {key.replace('_', ' ')}, over the "
                               f"limit of {limit}; nothing was decoded", title="Table too large",
                          declared=facts, limits={key: limit})
    if summary.rows == 0:
        raise Problem(422, "the table has no rows", title="Empty table")
    return facts
