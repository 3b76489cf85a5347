"""A Python client for the gaitlab REST service: upload, simulate, analyse, record, and the robot's loop.

    from gaitlab.client import Client

    with Client("http://127.0.0.1:8000", key="lab-key-0123456789abcdef") as lab:
        session = lab.optimization(links=3, start="pair:0,1", step="trust", cost="swimmer")
        for trial in range(10):
            command = session.next()              # the gait to run: command.shapes at command.phase
            result = session.tell(robot(command))  # the executed trial: DataFrame, TrajectoryTable or Parquet file

Retries: connection errors and answers 429 and 503 (and 409 "in progress" of an idempotent retry) are retried
``retries`` times, waiting as the server's ``Retry-After`` says or with exponential backoff and jitter. Every
POST carries an ``Idempotency-Key`` made once per call and kept over its retries, so a retried upload,
analysis or trial runs once on the server. Timeouts: ``connect_timeout`` to connect, ``timeout`` for each
read and write; a call that asks the server to wait (``Prefer: wait``) reads for that much longer; an
analysis not done within ``wait`` raises ``TimeoutError`` naming it, and ``Client.analysis(id)`` picks it up.
Uploads stream from the file in chunks (a DataFrame or table is written to a temporary Parquet file first).
Errors from the service (problem+json) raise ``ServiceError`` with its status, title and detail.
"""

from __future__ import annotations

import os
import random
import tempfile
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np

PARQUET = "application/vnd.apache.parquet"
RETRIED_STATUS = (429, 503)
CHUNK_BYTES = 1 << 20
MAX_SERVER_WAIT_S = 60.0  # one 'Prefer: wait' at most this long (the service's default GAITLAB_MAX_WAIT_S)


class ServiceError(Exception):
    """An error answer of the service (RFC 9457 problem details), or no answer after the retries."""

    def __init__(self, status: int, title: str, detail: str, problem: dict[str, Any] | None = None) -> None:
        super().__init__(f"{status} {title}: {detail}")
        self.status, self.title, self.detail = status, title, detail
        self.problem = problem or {}

    @classmethod
    def from_response(cls, response: httpx.Response) -> ServiceError:
        try:
            problem = response.json()
        except ValueError:
            problem = {}
        if not isinstance(problem, dict):
            problem = {}
        return cls(
            response.status_code,
            problem.get("title", response.reason_phrase),
            problem.get("detail", response.text[:500]),
            problem,
        )


# ---------------------------------------------------------------------------------------------- results
@dataclass(frozen=True)
class Dataset:
    """A stored trajectory table (``GET /v1/datasets/{id}``)."""

    id: str
    name: str
    rows: int
    trials: int
    dim: int
    has_pose: bool
    has_power: bool
    summary: dict[str, Any] = field(repr=False)

    @classmethod
    def from_dict(cls, body: dict[str, Any]) -> Dataset:
        return cls(
            body["id"],
            body.get("name", ""),
            int(body.get("rows", 0)),
            int(body.get("trials", 1)),
            int(body.get("dim", 0)),
            bool(body.get("has_pose")),
            bool(body.get("has_power")),
            body,
        )


@dataclass(frozen=True)
class Analysis:
    """An analysis (``GET /v1/analyses/{id}``); the score's main figures are fields, ``result`` has it all."""

    id: str
    status: str
    dataset_id: str
    efficiency: float | None = None
    efficiency_ci: tuple[float, float] | None = None
    verdict: str | None = None
    stationary: bool | None = None
    p_value: float | None = None
    gradient: np.ndarray | None = field(default=None, repr=False)
    next_params: np.ndarray | None = field(default=None, repr=False)
    parameterization: dict[str, Any] | None = field(default=None, repr=False)
    result: dict[str, Any] | None = field(default=None, repr=False)
    error: dict[str, Any] | None = None

    @property
    def done(self) -> bool:
        return self.status == "done"

    @classmethod
    def from_dict(cls, body: dict[str, Any]) -> Analysis:
        result = body.get("result")
        if not result:
            return cls(body["id"], body["status"], body["dataset_id"], error=body.get("error"))
        ci = result.get("efficiency_ci")
        return cls(
            body["id"],
            body["status"],
            body["dataset_id"],
            result.get("efficiency"),
            tuple(ci) if ci else None,
            result.get("verdict"),
            result.get("stationary"),
            result.get("p_value"),
            _array(result.get("gradient")),
            _array(result.get("next_params")),
            result.get("parameterization"),
            result,
        )


@dataclass(frozen=True)
class Command:
    """The gait to command next: its parameters and one cycle sampled at ``phase`` (``shapes[k]`` at
    ``phase[k]``; phase 0 is the gait's own origin)."""

    iteration: int
    parameterization: dict[str, Any]
    params: np.ndarray = field(repr=False)
    phase: np.ndarray = field(repr=False)
    shapes: np.ndarray = field(repr=False)

    def gait(self) -> Any:
        """The command as a ``gaitlab.gaits.Gait`` (for the simulator, or to sample it more finely)."""
        from gaitlab.gaits import Gait

        return Gait.from_dict(self.to_gait_file())

    def to_gait_file(self) -> dict[str, Any]:
        """The gait file that ``gaitlab simulate --gait FILE`` and ``gaitlab evaluate --gait FILE`` read."""
        return {"parameterization": self.parameterization, "params": self.params.tolist()}

    @classmethod
    def from_dict(cls, body: dict[str, Any], iteration: int) -> Command:
        return cls(
            iteration,
            body["parameterization"],
            np.asarray(body["params"], dtype=float),
            np.asarray(body["phase"], dtype=float),
            np.asarray(body["shapes"], dtype=float),
        )


@dataclass(frozen=True)
class Trial:
    """What the service made of a reported trial: the fit and step ``report``, and the ``next`` command."""

    iteration: int
    dataset_id: str
    report: dict[str, Any]
    next: Command


def _array(values: Any) -> np.ndarray | None:
    return None if values is None else np.asarray(values, dtype=float)


def _id(resource: Any) -> str:
    return resource if isinstance(resource, str) else resource.id


# ---------------------------------------------------------------------------------------------- bodies
@dataclass
class _Body:
    """A request body that can be sent again on a retry: a file streamed in chunks, or bytes."""

    path: Path | None = None
    data: bytes | None = None

    def size(self) -> int:
        return self.path.stat().st_size if self.path is not None else len(self.data or b"")

    def content(self) -> Iterator[bytes] | bytes:
        path = self.path
        if path is None:
            return self.data or b""

        def chunks() -> Iterator[bytes]:
            with open(path, "rb") as handle:
                while chunk := handle.read(CHUNK_BYTES):
                    yield chunk

        return chunks()


def _with_parquet(table: Any, send: Callable[[_Body], Any]) -> Any:
    """Call ``send`` with a body for a Parquet path, bytes, a DataFrame or a TrajectoryTable (the last two
    written to a temporary file by ``gaitlab.table.write_table``, so a bad frame fails here, before upload)."""
    if isinstance(table, (str, os.PathLike)):
        path = Path(table)
        if not path.is_file():
            raise FileNotFoundError(f"no such table file: {path}")
        return send(_Body(path=path))
    if isinstance(table, (bytes, bytearray)):
        return send(_Body(data=bytes(table)))
    from gaitlab.table import write_table

    with tempfile.TemporaryDirectory(prefix="gaitlab-upload-") as tmp:
        path = Path(tmp) / "table.parquet"
        write_table(table, path)
        return send(_Body(path=path))


# ---------------------------------------------------------------------------------------------- client
class Client:
    """The service at ``url`` with API key ``key`` (defaults: $GAITLAB_URL, else http://127.0.0.1:8000, and
    $GAITLAB_API_KEY). See the module docstring for retries, idempotency and timeouts."""

    def __init__(
        self,
        url: str | None = None,
        key: str | None = None,
        timeout: float = 60.0,
        connect_timeout: float = 5.0,
        retries: int = 6,
        backoff: float = 0.5,
        max_backoff: float = 10.0,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        self.url = (url or os.environ.get("GAITLAB_URL") or "http://127.0.0.1:8000").rstrip("/")
        key = key if key is not None else os.environ.get("GAITLAB_API_KEY")
        self.timeout, self.connect_timeout = float(timeout), float(connect_timeout)
        self.retries, self.backoff, self.max_backoff = int(retries), float(backoff), float(max_backoff)
        headers = {"Authorization": f"Bearer {key}"} if key else {}
        self._http = httpx.Client(base_url=self.url, headers=headers, timeout=self._timeout(0.0), transport=transport)

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    def __repr__(self) -> str:
        return f"Client({self.url!r})"

    # -- transport -------------------------------------------------------------------------------------
    def _timeout(self, wait: float) -> httpx.Timeout:
        return httpx.Timeout(self.timeout + wait, connect=self.connect_timeout)

    def _pause(self, attempt: int, response: httpx.Response | None) -> float:
        """Seconds before the next attempt: the server's Retry-After if it gave one, else 2^attempt x backoff
        with full jitter, at most ``max_backoff``."""
        if response is not None:
            try:
                return min(max(float(response.headers["retry-after"]), 0.0), self.max_backoff)
            except (KeyError, ValueError):
                pass
        return random.uniform(0.5, 1.0) * min(self.backoff * 2**attempt, self.max_backoff)

    def request(
        self,
        method: str,
        path: str,
        *,
        json: Any = None,
        body: _Body | None = None,
        params: dict[str, Any] | None = None,
        wait: float = 0.0,
        content_type: str | None = None,
        stream_to: Path | None = None,
    ) -> httpx.Response:
        """One call with retries; error answers raise ServiceError. A POST gets one Idempotency-Key for all
        its attempts. ``wait`` asks the server to wait that long (Prefer: wait) and reads that much longer.
        ``stream_to`` writes a successful answer's body to that file."""
        headers: dict[str, str] = {}
        if method == "POST":
            headers["Idempotency-Key"] = uuid.uuid4().hex
        if wait > 0:
            headers["Prefer"] = f"wait={wait:g}"
        if body is not None:
            headers["Content-Type"] = content_type or PARQUET
            headers["Content-Length"] = str(body.size())
        last_error: Exception | None = None
        for attempt in range(self.retries + 1):
            response = None
            try:
                request = self._http.build_request(
                    method,
                    path,
                    json=json,
                    params=params,
                    headers=headers,
                    content=body.content() if body is not None else None,
                    timeout=self._timeout(wait),
                )
                response = self._http.send(request, stream=True)
                try:
                    if response.status_code in RETRIED_STATUS or (
                        response.status_code == 409 and "retry-after" in response.headers
                    ):
                        response.read()
                        last_error = ServiceError.from_response(response)
                    elif response.is_success and stream_to is not None:
                        _save_stream(response, stream_to)
                        return response
                    else:
                        response.read()
                        if response.is_error:
                            raise ServiceError.from_response(response)
                        return response
                finally:
                    response.close()
            except httpx.ReadTimeout:
                raise TimeoutError(f"{method} {path}: no answer within {self.timeout + wait:g} s") from None
            except (httpx.TransportError, httpx.StreamError) as exc:  # connect, pool, write, dropped connection
                last_error = exc
            if attempt < self.retries:
                time.sleep(self._pause(attempt, response))
        if isinstance(last_error, ServiceError):
            raise last_error
        raise ServiceError(
            0, "Unreachable", f"{method} {self.url}{path}: {last_error!r} after {self.retries + 1} attempts"
        ) from last_error

    # -- datasets --------------------------------------------------------------------------------------
    def upload(self, table: Any, name: str = "upload") -> Dataset:
        """Upload a table: a Parquet file path, Parquet bytes, a pandas DataFrame or a TrajectoryTable."""
        return _with_parquet(
            table,
            lambda body: Dataset.from_dict(
                self.request("POST", "/v1/datasets", params={"name": name}, body=body).json()
            ),
        )

    def dataset(self, dataset: Dataset | str) -> Dataset:
        return Dataset.from_dict(self.request("GET", f"/v1/datasets/{_id(dataset)}").json())

    def table(self, dataset: Dataset | str, path: str | os.PathLike[str]) -> Path:
        """Download a stored table (byte-identical to the upload) to ``path``."""
        return self._download(f"/v1/datasets/{_id(dataset)}/table", path)

    def simulate(
        self,
        links: int = 3,
        gait: str | dict[str, Any] = "serpenoid:1,1",
        cycles: int = 30,
        seed: int = 0,
        **settings: Any,
    ) -> Dataset:
        """Simulate the noisy swimmer on the server (trials, samples_per_cycle, noise_scale, drag_ratio, name)
        and keep the table as a dataset."""
        body = {"links": links, "gait": gait, "cycles": cycles, "seed": seed, **settings}
        return Dataset.from_dict(self.request("POST", "/v1/simulations", json=body).json())

    # -- analyses --------------------------------------------------------------------------------------
    def analyze(
        self,
        dataset: Dataset | str,
        cost: str | dict[str, Any] = "measured",
        direction: str = "x",
        wait: float = 600.0,
        **options: Any,
    ) -> Analysis:
        """Score a dataset's gait under ``cost`` (options: bootstrap, seed, refits). Waits up to ``wait``
        seconds for the result (0: return the queued analysis); a failed analysis raises ServiceError."""
        body = {"dataset_id": _id(dataset), "cost": cost, "direction": direction, "options": options}
        deadline = time.monotonic() + wait
        answer = self.request("POST", "/v1/analyses", json=body, wait=min(wait, MAX_SERVER_WAIT_S)).json()
        return self._await(Analysis.from_dict(answer), deadline, wait)

    def analysis(self, analysis: Analysis | str, wait: float = 0.0) -> Analysis:
        """An analysis by id, waiting up to ``wait`` seconds for it to finish."""
        answer = Analysis.from_dict(self.request("GET", f"/v1/analyses/{_id(analysis)}").json())
        return self._await(answer, time.monotonic() + wait, wait)

    def _await(self, analysis: Analysis, deadline: float, wait: float) -> Analysis:
        while analysis.status in ("queued", "running"):
            left = deadline - time.monotonic()
            if wait <= 0:
                return analysis
            if left <= 0:
                raise TimeoutError(
                    f"analysis {analysis.id} is still {analysis.status} after {wait:g} s; "
                    f"Client.analysis({analysis.id!r}, wait=...) picks it up"
                )
            answer = self.request("GET", f"/v1/analyses/{analysis.id}", wait=min(left, MAX_SERVER_WAIT_S))
            analysis = Analysis.from_dict(answer.json())
        if analysis.status == "failed":
            error = analysis.error or {}
            raise ServiceError(
                int(error.get("status", 500)),
                error.get("title", "Analysis failed"),
                f"analysis {analysis.id}: {error.get('detail', 'failed')}",
                error,
            )
        return analysis

    # -- recordings ------------------------------------------------------------------------------------
    def recording(self, resource: Analysis | Dataset | OptimizationSession | str, path: str | os.PathLike[str]) -> Path:
        """Write the Rerun recording (.rrd) of an analysis (``an_...``), a dataset (``ds_...``) or an
        optimization (``op_...``) to ``path``."""
        ident = _id(resource)
        kind = {"an": "analyses", "ds": "datasets", "op": "optimizations"}.get(ident.partition("_")[0])
        if kind is None:
            raise ValueError(f"{ident!r} is not an analysis, dataset or optimization id")
        return self._download(f"/v1/{kind}/{ident}/recording", path)

    def _download(self, url: str, path: str | os.PathLike[str]) -> Path:
        target = Path(path)
        self.request("GET", url, stream_to=target)
        return target

    # -- optimizations ---------------------------------------------------------------------------------
    def optimization(
        self, links: int = 3, start: str | dict[str, Any] = "pair:0,1", **settings: Any
    ) -> OptimizationSession:
        """Open an ask/tell session; ``settings`` are GaitOptimizer's (step: "paper", "trust" or a rule
        dict such as ``{"rule": "trust", "threshold": 5.0}``; cost, direction, samples, channel_fraction; see
        /openapi.json) and default to the library's."""
        body = self.request("POST", "/v1/optimizations", json={"links": links, "start": start, **settings}).json()
        return OptimizationSession(self, body["id"], body["config"])

    def session(self, session_id: str) -> OptimizationSession:
        """An existing session, e.g. to go on after a restart of the robot's controller."""
        body = self.request("GET", f"/v1/optimizations/{session_id}").json()
        return OptimizationSession(self, body["id"], body["config"])


def _save_stream(response: httpx.Response, target: Path) -> None:
    """Write a streamed body next to ``target``, then rename it into place (no partial file on failure)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    handle = tempfile.NamedTemporaryFile(dir=target.parent, prefix=f".{target.name}.", delete=False)
    try:
        with handle:
            for chunk in response.iter_bytes(CHUNK_BYTES):
                handle.write(chunk)
        os.replace(handle.name, target)
    except BaseException:
        Path(handle.name).unlink(missing_ok=True)
        raise


class OptimizationSession:
    """An ask/tell optimization on the service: ``next()`` the gait to run, ``tell(trial)`` what happened."""

    def __init__(self, client: Client, session_id: str, config: dict[str, Any]) -> None:
        self.client, self.id, self.config = client, session_id, config

    def __repr__(self) -> str:
        return f"OptimizationSession({self.id!r})"

    def next(self, samples: int = 100) -> Command:
        """The gait to command next, with one cycle sampled at ``samples`` phases."""
        body = self.client.request("GET", f"/v1/optimizations/{self.id}/next", params={"samples": samples}).json()
        return Command.from_dict(body, body["iteration"])

    def tell(self, trial: Any, samples: int = 100) -> Trial:
        """Report the executed trial (a DataFrame, TrajectoryTable, or Parquet path or bytes): the service fits
        it, steps, and returns the report and the next command. A retry never reports a trial twice."""

        def send(body: _Body) -> Trial:
            answer = self.client.request(
                "POST", f"/v1/optimizations/{self.id}/trials", body=body, params={"samples": samples}
            ).json()
            return Trial(
                answer["iteration"],
                answer["dataset_id"],
                answer["report"],
                Command.from_dict(answer["next"], answer["iteration"] + 1),
            )

        return _with_parquet(trial, send)

    def history(self) -> list[dict[str, Any]]:
        """One entry per reported trial: its dataset, parameters, measured and predicted efficiency, step..."""
        return self.client.request("GET", f"/v1/optimizations/{self.id}").json()["history"]

    def recording(self, path: str | os.PathLike[str]) -> Path:
        """The session's trials so far as a Rerun recording."""
        return self.client.recording(self.id, path)
