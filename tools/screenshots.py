"""Regenerate docs/images/: the recordings gaitlab writes, as a reader first sees them in the Rerun viewer.

    make screenshots            (or: .venv/bin/python tools/screenshots.py [OUTDIR] [--keep-rrd DIR])

Builds each recording from seeded inputs (a 9-link simulation, 30 cycles: fit and measured-cost score; a
3-link 10-trial optimization; the worm's first two eigenworms; a simulated table as the service serves
it), opens it in the native viewer (the ``rerun`` binary of rerun-sdk, on Xvfb when there is no
display; the viewer renders with Vulkan, e.g. Mesa's lavapipe on a machine without a GPU), and saves, through
the viewer's control API, the first-open view (nothing clicked) and the tab a reader needs next.
Needs Xvfb (Debian: xvfb mesa-vulkan-drivers) when no DISPLAY is set; CI does not run it. CPU heavy:
one recording at a time, about a minute each.
"""

from __future__ import annotations

import argparse
import io
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import rerun as rr
import rerun_cli

REPO = Path(__file__).resolve().parents[1]
WINDOW = (1600, 1000)
MAX_SIZE = 1280
"""Screenshots are downscaled to at most this many pixels wide (a few hundred KB per PNG)."""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def _display() -> Iterator[dict[str, str]]:
    """The environment for the viewer: the current DISPLAY, else a private Xvfb server."""
    if os.environ.get("DISPLAY"):
        yield dict(os.environ)
        return
    if shutil.which("Xvfb") is None:
        sys.exit("no DISPLAY and no Xvfb: install xvfb and mesa-vulkan-drivers (Debian) or run under a display")
    number = 90
    while Path(f"/tmp/.X11-unix/X{number}").exists() or Path(f"/tmp/.X{number}-lock").exists():
        number += 1
    server = subprocess.Popen(
        ["Xvfb", f":{number}", "-screen", "0", "1920x1080x24", "-nolisten", "tcp"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        time.sleep(2)
        yield dict(os.environ, DISPLAY=f":{number}")
    finally:
        server.terminate()
        server.wait(10)


def _write_small_png(png: bytes, target: Path) -> None:
    """The screenshot as a 256-colour PNG (Pillow, which matplotlib brings; about a third of the size)."""
    from PIL import Image

    with Image.open(io.BytesIO(png)) as image:
        image.convert("RGB").quantize(colors=256, method=Image.Quantize.FASTOCTREE).save(target, optimize=True)


def _tabs(viewer: rr.Viewer) -> tuple[Any, str, list[str], list[str]]:
    """(blueprint info, root container path, tab container paths, tab names) of the viewer's blueprint."""
    info = viewer.get_blueprint()
    entries = info.blueprint
    root = entries["/viewport"]["ViewportBlueprint"]["root_container"]
    root_path = root if str(root).startswith("/container/") else f"/container/{root}"
    contents = entries[root_path]["ContainerBlueprint"]["contents"]
    contents = [contents] if isinstance(contents, str) else list(contents)
    contents = [c if c.startswith("/") else f"/{c}" for c in contents]
    names = []
    for path in contents:
        entry = entries.get(path, {})
        part = entry.get("ContainerBlueprint") or entry.get("ViewBlueprint") or {}
        names.append(str(part.get("display_name", path)))
    return info, root_path, contents, names


def shoot(rrd: Path, out: Path, name: str, next_tabs: list[str], env: dict[str, str]) -> list[Path]:
    """Open ``rrd`` in a fresh viewer (fresh HOME: no remembered layout), save ``NAME_open.png`` as opened
    and ``NAME_TAB.png`` for each of ``next_tabs`` (``TAB@TIMELINE``: on that timeline, cursor at its start)."""
    port = _free_port()
    home = Path(tempfile.mkdtemp(prefix="gaitlab-shot-"))
    binary = Path(rerun_cli.__file__).parent / "rerun"
    env = dict(env, HOME=str(home), XDG_RUNTIME_DIR=str(home), WGPU_BACKEND=env.get("WGPU_BACKEND", "vulkan"))
    viewer_proc = subprocess.Popen(
        [
            str(binary),
            "--bind",
            "127.0.0.1",
            "--port",
            str(port),
            "--window-size",
            f"{WINDOW[0]}x{WINDOW[1]}",
            str(rrd),
        ],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    written: list[Path] = []
    try:
        if shutil.which("xdotool"):  # the pointer at the screen centre would hover a plot and draw a tooltip
            subprocess.run(["xdotool", "mousemove", "1050", "16"], env=env, check=False)
        viewer = None
        for _ in range(90):
            try:
                viewer = rr.Viewer.connect(f"rerun+http://127.0.0.1:{port}/proxy")
                state = viewer.get_state()
                if state.recordings and not state.loading:
                    break
            except Exception:  # the viewer is still starting
                pass
            time.sleep(1)
        if viewer is None:
            raise RuntimeError(f"the viewer did not come up for {rrd}")
        time.sleep(8)  # let every chunk arrive and the plots settle

        def save(label: str) -> None:
            time.sleep(1.5)
            target = out / f"{name}_{label}.png"
            _write_small_png(viewer.take_screenshot(max_size=MAX_SIZE), target)
            written.append(target)
            print(f"{target.relative_to(REPO) if target.is_relative_to(REPO) else target}", flush=True)

        save("open")
        opening = viewer.get_state().recordings[0].current_timeline
        info, root, tabs, names = _tabs(viewer)
        for spec in next_tabs:
            tab, _, timeline = spec.partition("@")
            if tab not in names:
                raise RuntimeError(f"{rrd.name} has no tab {tab!r} (tabs: {names})")
            viewer.set_blueprint(
                {root: {"ContainerBlueprint": {"active_tab": tabs[names.index(tab)]}}},
                store_id=info.store_id,
                mode="partial",
            )
            if timeline:  # plots keep the previous timeline's y range for a few frames: move the cursor twice
                viewer.set_time(timeline, sequence=0, play_state="paused")
                time.sleep(3)
                viewer.set_time(timeline, sequence=1, play_state="paused")
                time.sleep(3)
            elif viewer.get_state().recordings[0].current_timeline != opening:
                viewer.set_time(opening)
                time.sleep(3)
            save(tab.replace(" ", "_") + (f"_on_{timeline}" if timeline else ""))
    finally:
        viewer_proc.terminate()
        try:
            viewer_proc.wait(10)
        except subprocess.TimeoutExpired:
            viewer_proc.kill()
        shutil.rmtree(home, ignore_errors=True)
    return written


def recordings(directory: Path) -> list[tuple[str, Path, list[str]]]:
    """Write the recordings to ``directory``: (name, path, tabs to shoot after the first-open view)."""
    from gaitlab.analysis import fit_summary
    from gaitlab.gaits import Gait, parse_gait_spec
    from gaitlab.model import LocalModel
    from gaitlab.recording import record_model, record_optimization, record_score, record_table
    from gaitlab.score import score_gait
    from gaitlab.simulate import simulate
    from gaitlab.studies.simulated import run_simulated_optimization
    from gaitlab.swimmer import Swimmer
    from gaitlab.table import from_frame, read_table

    made: list[tuple[str, Path, list[str]]] = []

    def make(name: str, tabs: list[str], write: Callable[[Path], Any]) -> None:
        path = directory / f"{name}.rrd"
        write(path)
        made.append((name, path, tabs))

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # fit-quality warnings are shown inside the recordings
        worm = read_table(REPO / "datasets" / "celegans_N2_brown2013_eigenworms.parquet")
        make("worm_fit", [], lambda p: fit_summary(worm, record=str(p), channels=[0, 1]))
        swimmer = Swimmer(9)
        table = from_frame(simulate(swimmer, Gait(*parse_gait_spec("serpenoid:0.6,1", 8)), 30, seed=0))
        model = LocalModel().fit(table)
        make("nine_link_fit", ["connection@phase", "body velocity"], lambda p: record_model(model, table, p))
        score = score_gait(table, cost="measured", bootstrap=50, refits=20, seed=0, model=model)
        make("nine_link_score", ["cycle"], lambda p: record_score(score, table, p, model=model))
        result = run_simulated_optimization(3, "pair:0,1", iterations=10, cycles=10, seed=0).to_dict()
        make("three_link_optimization", ["progress"], lambda p: record_optimization(result, p))
        make("served_table", [], lambda p: record_table(table, p))
    return made


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", nargs="?", default=str(REPO / "docs" / "images"))
    parser.add_argument("--keep-rrd", default=None, help="also keep the .rrd files in this directory")
    parser.add_argument("--only", default=None, help="comma-separated recording names to shoot")
    args = parser.parse_args(argv)
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        directory = Path(args.keep_rrd).resolve() if args.keep_rrd else Path(tmp)
        directory.mkdir(parents=True, exist_ok=True)
        made = recordings(directory)
        only = set(args.only.split(",")) if args.only else None
        with _display() as env:
            for name, path, tabs in made:
                if only is None or name in only:
                    shoot(path, out, name, tabs, env)


if __name__ == "__main__":
    main()
