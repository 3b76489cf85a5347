"""One paging helper for every listing: opaque keyset cursors over the caller's own items.

A cursor encodes the (created, id) of the last item of the previous page (service.storage keyset-pages on
that pair within one tenant), so it reveals nothing about other tenants' items, and a forged one only moves
within the caller's own listing.
"""

from __future__ import annotations

import base64
import binascii
import json
from collections.abc import Callable
from typing import Annotated, Any

from fastapi import Query, Request

from .problems import Problem
from .storage import Page, Position

Limit = Annotated[int | None, Query(ge=1, le=1000, description="page size")]
Cursor = Annotated[str | None, Query(max_length=200, description="opaque cursor from the previous page's 'next'")]


def encode_cursor(position: Position) -> str:
    raw = json.dumps([position[0], position[1]], separators=(",", ":")).encode()
    return base64.urlsafe_b64encode(raw).decode().rstrip("=")


def decode_cursor(cursor: str | None) -> Position | None:
    """The position a cursor names; 422 naming the parameter for anything this server did not give out."""
    if not cursor:
        return None
    try:
        created, ident = json.loads(base64.urlsafe_b64decode(cursor + "=" * (-len(cursor) % 4)))
        if isinstance(created, (int, float)) and not isinstance(created, bool) and isinstance(ident, str):
            return float(created), ident
    except (ValueError, TypeError, binascii.Error):
        pass
    raise Problem(
        422,
        "query.cursor: not a cursor from this listing's 'next' link",
        title="Invalid request",
        errors=[{"location": "query.cursor", "message": "unknown cursor", "type": "value_error"}],
    )


def page(
    request: Request,
    listing: Callable[[Position | None, int], Page],
    cursor: str | None,
    limit: int,
    render: Callable[[dict[str, Any]], dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """``{"items", "next", "cursor"}``: one page of ``listing(after, limit)``; ``next`` is the URL of the
    following page (null on the last one)."""
    items, position = listing(decode_cursor(cursor), limit)
    token = encode_cursor(position) if position is not None else None
    return {
        "items": [render(i) for i in items] if render else items,
        "next": str(request.url.include_query_params(cursor=token)) if token else None,
        "cursor": token,
    }
