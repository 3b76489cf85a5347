"""Running the service: ``run(host, port, data_dir, workers)`` (used by ``gaitlab serve``)."""

from __future__ import annotations

import argparse
import logging
import os
from pathlib import Path
from typing import Any

from . import auth
from .middleware import is_loopback
from .settings import Settings

log = logging.getLogger("gaitlab.service")


def run(
    host: str = "127.0.0.1",
    port: int = 8000,
    data_dir: str | os.PathLike[str] | None = None,
    workers: int | None = None,
) -> None:
    """Serve on uvicorn. ``workers`` is the number of job worker processes (one HTTP process).

    With no API keys configured the server refuses any host but loopback.
    """
    import uvicorn

    from .app import create_app

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    overrides: dict[str, Any] = {
        k: v for k, v in (("data_dir", Path(data_dir) if data_dir else None), ("workers", workers)) if v is not None
    }
    settings = Settings(**overrides)
    try:
        keys = auth.load_keys(settings)
    except (ValueError, OSError) as exc:
        log.error("cannot load API keys: %s", exc)
        raise SystemExit(2) from None
    if keys.open and not is_loopback(host):
        log.error(
            "refusing to bind %s: no API keys configured (GAITLAB_API_KEYS or GAITLAB_API_KEYS_FILE); "
            "an open server binds only to loopback",
            host,
        )
        raise SystemExit(2)
    uvicorn.run(
        create_app(settings),
        host=host,
        port=port,
        log_level="info",
        timeout_keep_alive=10,
        timeout_graceful_shutdown=10,
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m service.server", description="gaitlab REST service")
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=8000)
    parser.add_argument("--data-dir", default=None)
    parser.add_argument("--workers", type=int, default=None)
    args = parser.parse_args(argv)
    run(args.host, args.port, args.data_dir, args.workers)


if __name__ == "__main__":
    main()
