"""Serving stored files: open first, then answer, so a delete racing a read gives 404 or the whole file."""

from __future__ import annotations

import os
from pathlib import Path
from typing import BinaryIO

from fastapi.responses import StreamingResponse
from starlette.background import BackgroundTask

CHUNK = 2**16


def open_or_none(path: Path) -> BinaryIO | None:
    """The file opened for reading, or None when it is not there (deleted, or never made)."""
    try:
        return open(path, "rb")
    except FileNotFoundError:
        return None


def stream_file(
    handle: BinaryIO,
    media_type: str,
    filename: str,
    headers: dict[str, str] | None = None,
) -> StreamingResponse:
    """Stream an already open file whole (a delete meanwhile unlinks only the name: the reader keeps the
    bytes), with its length; the handle is closed when the response ends."""
    size = os.fstat(handle.fileno()).st_size

    def chunks():
        while block := handle.read(CHUNK):
            yield block

    return StreamingResponse(
        chunks(),
        media_type=media_type,
        background=BackgroundTask(handle.close),
        headers={
            "Content-Length": str(size),
            "Content-Disposition": f'attachment; filename="{filename}"',
            **(headers or {}),
        },
    )
