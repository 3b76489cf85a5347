"""README.md runs as written: its walkthrough's shell blocks in order, its Python API and Python client examples.

Blocks are taken from README.md itself, so the README cannot rot. A block may only be left out with a
`<!-- readme-test: skip (reason) -->` line above it (the set-up, which made this environment, and Docker,
which needs a container engine: the image check builds it). The one change to the text: the service's port
8000 becomes a free port, since other servers may hold 8000 on a shared machine.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.service_fixtures import ROOT, Server, free_port

README = ROOT / "README.md"
BLOCK = re.compile(
    r"(?:<!-- readme-test: skip \((?P<skip>[^)]*)\) -->\n)?^```(?P<lang>\w+)\n(?P<code>.*?)^```", re.S | re.M
)
HEADING = re.compile(r"^(#{2,3}) (.+)$", re.M)
KEY = "lab-key-0123456789abcdef"


@dataclass(frozen=True)
class Block:
    section: str  # the level-2 heading above it
    lang: str
    code: str
    skip: str | None


def readme_blocks() -> list[Block]:
    text = README.read_text()
    sections = [(m.start(), m.group(2)) for m in HEADING.finditer(text) if m.group(1) == "##"]
    out = []
    for m in BLOCK.finditer(text):
        section = [title for start, title in sections if start < m.start()][-1]
        out.append(Block(section, m.group("lang"), m.group("code"), m.group("skip")))
    return out


def on_port(code: str, port: int) -> str:
    return code.replace(":8000", f":{port}").replace("--port 8000", f"--port {port}")


def run_script(script: str, cwd: Path, timeout: float) -> subprocess.CompletedProcess:
    """bash -e in its own process group (killed whole at the end: nothing the README starts outlives it)."""
    env = {
        **os.environ,
        "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
        "PYTHONPATH": str(ROOT),
    }
    for name in ("GAITLAB_URL", "GAITLAB_API_KEY", "GAITLAB_API_KEYS", "GAITLAB_DATA_DIR"):
        env.pop(name, None)
    proc = subprocess.Popen(
        ["bash", "-e", "-c", script],
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    try:
        out, _ = proc.communicate(timeout=timeout)
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait()
    return subprocess.CompletedProcess(proc.args, proc.returncode, out)


def test_every_block_is_run_or_says_why_not():
    blocks = readme_blocks()
    assert {b.lang for b in blocks} <= {"sh", "python"}
    left_out = [b for b in blocks if b.skip]
    assert [b.section for b in left_out] == ["Set-up: two commands", "The REST API (under `/v1`)"]
    assert all(len(b.skip) > 20 for b in left_out)
    run = {b.section for b in blocks if not b.skip}
    assert run == {"Walkthrough", "Python API", "Python client"}
    assert {b.lang for b in blocks if b.section == "Walkthrough"} == {"sh"}


@pytest.mark.slow
def test_walkthrough_runs_as_written(tmp_path):
    port = free_port()
    (tmp_path / "datasets").symlink_to(ROOT / "datasets")
    steps = [on_port(b.code, port) for b in readme_blocks() if b.section == "Walkthrough"]
    done = run_script("\n".join(steps), tmp_path, timeout=1500)
    assert done.returncode == 0, done.stdout[-4000:]
    for name in (
        "worm.rrd",
        "swim.parquet",
        "score.rrd",
        "run3.json",
        "run3.rrd",
        "run9.json",
        "analysis.rrd",
        "next.json",
        "trial.parquet",
    ):
        assert (tmp_path / name).stat().st_size > 0, name
    assert '"id":"op_' in done.stdout and "verdict:" in done.stdout, done.stdout[-3000:]
    assert len(list((tmp_path / "gaitlab-data" / "datasets").glob("ds_*.parquet"))) == 2  # swim + the trial


@pytest.mark.slow
def test_python_api_example(tmp_path):
    [block] = [b for b in readme_blocks() if b.section == "Python API"]
    done = run_script(f"python - <<'EOF'\n{block.code}EOF\n", tmp_path, timeout=600)
    assert done.returncode == 0, done.stdout[-3000:]


@pytest.mark.slow
def test_python_client_robot_loop(tmp_path):
    [block] = [b for b in readme_blocks() if b.section == "Python client"]
    server = Server(tmp_path / "data", env={"GAITLAB_API_KEYS": KEY}, workers=1)
    try:
        server.start()
        done = run_script(f"python - <<'EOF'\n{on_port(block.code, server.port)}EOF\n", tmp_path, timeout=600)
    finally:
        server.stop()
    assert done.returncode == 0, done.stdout[-3000:]
    assert re.search(r"^4 trials in op_\w+$", done.stdout, re.M), done.stdout
    assert (tmp_path / "session.rrd").stat().st_size > 0
