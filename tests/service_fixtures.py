"""A real uvicorn server in a subprocess on a free loopback port, with a temporary data directory."""

from __future__ import annotations

import atexit
import io
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]
KEY_A = "test-key-alpha-0123456789abcdef"
KEY_B = "test-key-bravo-0123456789abcdef"
PARQUET = {"Content-Type": "application/vnd.apache.parquet"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """Start, kill -9 (the whole process group) and restart ``python -m service.server`` (of the source tree
    ``root``: this one unless a benchmark compares another)."""

    def __init__(
        self,
        data_dir: Path,
        env: dict[str, str] | None = None,
        workers: int = 1,
        log_dir: Path | None = None,
        root: Path = ROOT,
    ) -> None:
        self.data_dir = data_dir
        self.root = root
        self.env = {**os.environ, "PYTHONPATH": str(root), **(env or {})}
        self.workers = workers
        self.port = free_port()
        self.proc: subprocess.Popen | None = None
        self.log = (log_dir or data_dir.parent) / f"server-{self.port}.log"

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self, timeout: float = 60.0, poll_s: float = 0.1, warm: bool = True) -> Server:
        """Start the server and return once /readyz says ready (and, with ``warm``, its workers started, so
        tests that look at worker processes find them)."""
        log = open(self.log, "ab")
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "service.server",
                "--host",
                "127.0.0.1",
                "--port",
                str(self.port),
                "--data-dir",
                str(self.data_dir),
                "--workers",
                str(self.workers),
            ],
            cwd=self.root,
            env=self.env,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited with {self.proc.returncode}:\n{self.log.read_text()[-3000:]}")
            try:
                ready = httpx.get(self.url + "/readyz", timeout=1)
                if ready.status_code == 200 and (not warm or ready.json().get("workers") == "started"):
                    return self
            except httpx.TransportError:
                pass
            time.sleep(poll_s)
        raise RuntimeError(f"server did not become ready:\n{self.log.read_text()[-3000:]}")

    def kill(self) -> None:
        """SIGKILL the server and its worker processes at once (a crash, not a shutdown)."""
        if self.proc is not None:
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.proc.wait(10)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.kill()
        if self.proc is not None:
            try:  # worker processes left in the group
                os.killpg(self.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass

    def worker_processes(self, pool: str) -> list:
        """The server's live worker processes of one pool ("job" or "live"), by their process names."""
        import psutil

        return [
            p
            for p in psutil.Process(self.proc.pid).children(recursive=True)
            if p.is_running() and p.name().startswith(f"gaitlab-{pool}-")
        ]

    def client(self, key: str | None = KEY_A, timeout: float = 60.0) -> httpx.Client:
        headers = {"Authorization": f"Bearer {key}"} if key else {}
        return httpx.Client(base_url=self.url, headers=headers, timeout=timeout)


def reset_peak_rss(pid: int) -> None:
    """Reset a process's peak resident set size (VmHWM) to its current one (Linux, /proc/PID/clear_refs)."""
    Path(f"/proc/{pid}/clear_refs").write_text("5")


def peak_rss(pid: int) -> int:
    """A process's peak resident set size in bytes since start or the last reset_peak_rss."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) * 1024
    raise RuntimeError("no VmHWM")


def parquet_bytes(frame: pd.DataFrame, **kwargs) -> bytes:
    buffer = io.BytesIO()
    frame.to_parquet(buffer, index=False, **kwargs)
    return buffer.getvalue()


def simulated_frame(
    links: int = 3, cycles: int = 12, seed: int = 1, gait: str = "serpenoid:1,1", samples_per_cycle: int = 100
) -> pd.DataFrame:
    from gaitlab.gaits import Gait, parse_gait_spec
    from gaitlab.simulate import simulate
    from gaitlab.swimmer import Swimmer

    swimmer = Swimmer(links)
    return simulate(
        swimmer,
        Gait(*parse_gait_spec(gait, swimmer.dim)),
        cycles=cycles,
        seed=seed,
        samples_per_cycle=samples_per_cycle,
    )


LIMITS = {"GAITLAB_MAX_UPLOAD_BYTES": str(4 * 2**20), "GAITLAB_MAX_ROWS": "200000", "GAITLAB_MAX_COLUMNS": "64"}
_shared: dict[str, Server] = {}


@pytest.fixture
def keyed_server(tmp_path_factory):
    """One server shared by all service test modules: tenants KEY_A and KEY_B, small limits (LIMITS)."""
    if "server" not in _shared:
        root = tmp_path_factory.mktemp("svc-shared")
        _shared["server"] = Server(
            root / "data", env={"GAITLAB_API_KEYS": f"{KEY_A},{KEY_B}", **LIMITS}, workers=2
        ).start()
        atexit.register(_shared["server"].stop)
    return _shared["server"]


def wait_for(predicate, timeout: float = 60.0, step: float = 0.05):
    """Poll ``predicate`` every ``step`` seconds until it returns something truthy (returned), or fail."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(step)
    raise AssertionError("condition not reached")
