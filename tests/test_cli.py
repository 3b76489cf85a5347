"""The `gaitlab` command as a user runs it: real processes, exit codes, JSON output, no tracebacks."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gaitlab.swimmer import Swimmer
from gaitlab.table import read_table

WORM = Path(__file__).resolve().parents[1] / "datasets" / "celegans_N2_brown2013_eigenworms.parquet"


def gaitlab(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gaitlab.cli", *args], capture_output=True, text=True, timeout=timeout)


def test_evaluate_json_is_the_swimmer_cycle():
    out = gaitlab("evaluate", "--links", "3", "--gait", "circle:1", "--json")
    assert out.returncode == 0, out.stderr
    payload = json.loads(out.stdout)
    phi = np.linspace(0.0, 2.0 * np.pi, 4001)
    truth = Swimmer(3).evaluate_cycle(np.stack([np.cos(phi), np.sin(phi)], axis=-1))
    assert payload["displacement"]["x"] == pytest.approx(float(truth.displacement[0]), rel=1e-4)
    assert payload["cost"] == pytest.approx(float(truth.cost), rel=1e-4)
    assert payload["cot"] == pytest.approx(payload["cost"] / payload["displacement"]["x"])


def test_evaluate_and_simulate_a_modified_body(tmp_path):
    """The body flags reach gaitlab.bodies: evaluate gives the modified body's cycle, simulate records the
    departures in the table's metadata and writes the spring's signed power."""
    from gaitlab.bodies import Body, Departures
    from gaitlab.table import read_table

    out = gaitlab(
        "evaluate",
        "--links",
        "3",
        "--gait",
        "circle:1",
        "--drag-exponent",
        "3",
        "--lag-cycles",
        "0.1",
        "--joint-stiffness",
        "0.2",
        "--negative-work",
        "full",
        "--samples",
        "400",
        "--json",
    )
    assert out.returncode == 0, out.stderr
    payload = json.loads(out.stdout)
    dep = Departures(drag_exponent=3.0, lag_cycles=0.1, joint_stiffness=0.2)
    phi = np.linspace(0.0, 2.0 * np.pi, 401)
    truth = Body(Swimmer(3), dep, negative_work="full").evaluate_cycle(np.stack([np.cos(phi), np.sin(phi)], axis=-1))
    assert payload["displacement"]["x"] == pytest.approx(float(truth.displacement[0]), rel=1e-12)
    assert payload["cost"] == pytest.approx(float(truth.cost), rel=1e-12)
    assert (
        payload["body"]["departures"] == dep.to_dict()
        and "all of the negative work" in payload["body"]["negative_work_rule"]
    )
    path = tmp_path / "spring.parquet"
    out = gaitlab(
        "simulate",
        "--links",
        "3",
        "--gait",
        "circle:1",
        "--cycles",
        "2",
        "--joint-stiffness",
        "0.5",
        "--noise-correlation-cycles",
        "0.05",
        "-o",
        str(path),
        "--json",
    )
    assert out.returncode == 0, out.stderr
    table = read_table(path)
    assert table.metadata["departures"] == Departures(joint_stiffness=0.5, noise_correlation_cycles=0.05).to_dict()
    assert table.power().min() < 0
    bad = gaitlab("evaluate", "--links", "3", "--gait", "circle:1", "--drag-exponent", "1")
    assert bad.returncode == 2 and "drag_exponent" in bad.stderr


def test_reciprocal_gait_has_no_cost_of_transport():
    out = gaitlab("evaluate", "--links", "9", "--gait", "pair:1,6", "--json")
    assert out.returncode == 0, out.stderr
    payload = json.loads(out.stdout)
    assert abs(payload["displacement"]["x"]) < 1e-12 and payload["cot"] is None


@pytest.mark.parametrize(
    "args, message",
    [
        (["evaluate", "--links", "3", "--gait", "spiral:2"], "unknown gait spec"),
        (["evaluate", "--links", "1", "--gait", "circle:1"], "links"),
        (["evaluate", "--links", "3", "--gait", "pair:0,5"], "out of range"),
        (["fit", "no-such-file.parquet"], "no-such-file.parquet"),
        (["simulate", "--links", "3", "--gait", "circle:1", "--cycles", "0", "-o", "x.parquet"], "cycles"),
        (["simulate", "--links", "3", "--gait", "circle:1", "--pose-noise", "0.1,0.1", "-o", "x.parquet"], "X,Y,THETA"),
    ],
)
def test_bad_input_exits_2_with_one_clear_line(args, message, tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "gaitlab.cli", *args], capture_output=True, text=True, cwd=tmp_path, timeout=120
    )
    assert out.returncode == 2
    assert "Traceback" not in out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0]


def test_not_parquet_is_a_clear_error(tmp_path):
    bogus = tmp_path / "notes.parquet"
    bogus.write_text("t,r0\n0,1\n")
    out = gaitlab("fit", str(bogus))
    assert out.returncode == 2 and "Parquet" in out.stderr and "Traceback" not in out.stderr


def test_simulate_then_fit(tmp_path):
    table = tmp_path / "swim.parquet"
    out = gaitlab(
        "simulate", "--links", "3", "--gait", "circle:1", "--cycles", "20", "--seed", "4", "-o", str(table), "--json"
    )
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["rows"] == 20 * 200 + 1
    read = read_table(table)
    assert read.has_pose and read.has_power and read.metadata["seed"] == 4
    fit = gaitlab("fit", str(table), "--json")
    assert fit.returncode == 0, fit.stderr
    summary = json.loads(fit.stdout)
    assert summary["phase"]["cycles"] == pytest.approx(20, abs=1.5)
    assert summary["phase"]["period"] == pytest.approx(2 * np.pi, rel=0.1)
    r2 = summary["model"]["r2_heldout"]
    assert r2["data_driven"]["x"] > r2["template"]["x"]


def test_worm_walkthrough_flags_reversals():
    out = gaitlab("fit", str(WORM), "--channels", "0,1", "--json")
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)
    assert summary["model"] is None and "no pose columns" in summary["model_skipped"]
    assert 2.0 < summary["phase"]["period"] < 6.0  # crawling N2 undulates at a few seconds per cycle
    assert summary["phase"]["reversal_fraction"] > 0.01
    assert any("reversals" in w for w in summary["warnings"])


@pytest.mark.slow
def test_optimize_writes_the_result_json_plot_and_recording(tmp_path):
    out = gaitlab(
        "optimize",
        "--links",
        "3",
        "--start",
        "pair:0,1",
        "--iterations",
        "2",
        "--cycles",
        "12",
        "--seed",
        "2",
        "--json",
        str(tmp_path / "run.json"),
        "--plot",
        str(tmp_path / "run.png"),
        "--record",
        str(tmp_path / "run.rrd"),
    )
    assert out.returncode == 0, out.stderr
    result = json.loads((tmp_path / "run.json").read_text())
    assert set(result) >= {"parameterization", "history", "final", "optimum"}
    keys = {"iteration", "params", "true_efficiency", "measured_efficiency", "predicted_efficiency", "cot", "step", "Z"}
    assert [h["iteration"] for h in result["history"]] == [0, 1] and keys <= set(result["history"][0])
    phi = np.linspace(0.0, 2.0 * np.pi, 2001)
    from gaitlab.gaits import parameterization_from_dict

    shapes = parameterization_from_dict(result["parameterization"]).shapes(np.array(result["final"]["params"]), phi)
    truth = Swimmer(3).evaluate_cycle(shapes)
    # 256 samples (the optimizer's) against 2001: a 30-bump gait's discretization differs by ~1e-3
    assert result["final"]["true_efficiency"] == pytest.approx(float(truth.efficiency), rel=2e-3)
    assert (tmp_path / "run.png").stat().st_size > 10_000 and (tmp_path / "run.rrd").stat().st_size > 1_000
    again = gaitlab("evaluate", "--links", "3", "--gait", str(tmp_path / "run.json"), "--json")
    assert json.loads(again.stdout)["efficiency"] == pytest.approx(result["final"]["true_efficiency"], rel=1e-3)


def test_simulate_with_tracking_noise_records_it(tmp_path):
    table = tmp_path / "tracked.parquet"
    out = gaitlab(
        "simulate",
        "--links",
        "3",
        "--gait",
        "circle:1",
        "--cycles",
        "12",
        "--samples-per-cycle",
        "30",
        "--shape-noise",
        "0.03",
        "--pose-noise",
        "0.003,0.003,0.03",
        "-o",
        str(table),
        "--json",
    )
    assert out.returncode == 0, out.stderr
    read = read_table(table)
    assert read.metadata["shape_noise"] == 0.03 and read.metadata["pose_noise"] == [0.003, 0.003, 0.03]
    assert not read.has_shape_velocities and not read.has_body_velocities  # estimated from the noisy positions


def test_optimize_on_a_modified_body(tmp_path):
    """gaitlab optimize --drag-exponent: the run simulates and judges the modified body (settings record it)."""
    out = gaitlab(
        "optimize",
        "--links",
        "3",
        "--start",
        "pair:0,1",
        "--iterations",
        "1",
        "--cycles",
        "6",
        "--drag-exponent",
        "3",
        "--negative-work",
        "full",
        "--json",
        str(tmp_path / "run.json"),
        "--quiet",
    )
    assert out.returncode == 0, out.stderr
    result = json.loads((tmp_path / "run.json").read_text())
    assert result["settings"]["departures"]["drag_exponent"] == 3.0 and result["settings"]["negative_work"] == "full"
    assert result["optimum"]["efficiency"] > result["final"]["true_efficiency"]


def test_fit_a_lagging_body_with_body_lag(tmp_path):
    table = tmp_path / "lag.parquet"
    out = gaitlab(
        "simulate",
        "--links",
        "3",
        "--gait",
        "serpenoid:0.9,-0.5",
        "--cycles",
        "15",
        "--lag-cycles",
        "0.1",
        "-o",
        str(table),
    )
    assert out.returncode == 0, out.stderr
    fit = gaitlab("fit", str(table), "--cost", "swimmer", "--body-lag", "fit", "--json")
    assert fit.returncode == 0, fit.stderr
    lag = json.loads(fit.stdout)["model"]["body_lag"]
    assert lag["rule"] == "fitted" and lag["cycles"] == pytest.approx(0.1, abs=0.01)
    words = gaitlab("fit", str(table), "--cost", "swimmer", "--body-lag", "0.1")
    assert words.returncode == 0 and "body lag:         tau = 0.1 cycle (named)" in words.stdout, words.stderr
    auto = gaitlab("fit", str(table), "--cost", "swimmer", "--body-lag", "auto", "--json")
    assert json.loads(auto.stdout)["model"]["body_lag"]["rule"] == "fitted", auto.stderr
    off = gaitlab("fit", str(table), "--cost", "swimmer", "--body-lag", "off", "--json")
    assert json.loads(off.stdout)["model"]["body_lag"]["rule"] == "off", off.stderr
    bad = gaitlab("fit", str(table), "--body-lag", "soon")
    assert bad.returncode == 2 and "--body-lag" in bad.stderr and "Traceback" not in bad.stderr


def _one_error_line(out: subprocess.CompletedProcess) -> str:
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    return lines[0]


def test_empty_file_and_csv_are_named_as_such(tmp_path):
    empty = tmp_path / "empty.parquet"
    empty.write_bytes(b"")
    line = _one_error_line(gaitlab("fit", str(empty)))
    assert "empty (0 bytes)" in line and "empty.parquet" in line
    csv = tmp_path / "trial.csv"
    csv.write_text("t,r0,r1\n0,1,0\n0.1,0,1\n")
    line = _one_error_line(gaitlab("score", str(csv), "--cost", "identity"))
    assert "trial.csv" in line and "not a Parquet file" in line and "CSV" in line


def test_score_of_a_shape_only_table_points_to_fit(tmp_path):
    """A posture-only recording (like the worm's eigenworms) cannot be scored: the error says why and what
    command does work on it, in the user's words (no internal class names)."""
    import pandas as pd

    from gaitlab.table import from_frame, write_table

    t = np.arange(2000) / 30.0
    frame = pd.DataFrame({"t": t, "r0": np.cos(2 * np.pi * 0.3 * t), "r1": np.sin(2 * np.pi * 0.3 * t)})
    path = tmp_path / "posture.parquet"
    write_table(from_frame(frame), path)
    line = _one_error_line(gaitlab("score", str(path), "--cost", "identity"))
    assert "shape-only" in line and "gaitlab fit" in line and "LocalModel" not in line


def test_score_prints_its_warnings_once_and_the_model_error_in_units(tmp_path):
    """The human summary lists the report's warnings (the unreliable phase of a recording of 6 cycles) exactly
    once, none of them again on standard error, and the held-out RMS error in body lengths beside R^2."""
    table = tmp_path / "short.parquet"
    sim = gaitlab("simulate", "--links", "3", "--gait", "circle:1", "--cycles", "6", "--seed", "3", "-o", str(table))
    assert sim.returncode == 0, sim.stderr
    common = ("score", str(table), "--cost", "measured", "--refits", "10", "--bootstrap", "20")
    report = json.loads(gaitlab(*common, "--json").stdout)
    assert report["warnings"], "this recording should carry at least one warning"
    human = gaitlab(*common)
    assert human.returncode == 0, human.stderr
    for w in report["warnings"]:
        assert human.stdout.count(w) == 1 and w not in human.stderr
    (error_line,) = [line for line in human.stdout.splitlines() if line.startswith("model error:")]
    assert "body lengths" in error_line and "rad" in error_line and "R^2" in error_line


def test_help_texts_name_defaults_and_do_not_stutter():
    score_help = gaitlab("score", "--help").stdout
    assert "default 0.02" in score_help and "default 200" in score_help
    assert "gait: gait:" not in gaitlab("optimize", "--help").stdout


def test_fit_help_example_is_the_readme_worm_command():
    """`fit --help` shows the walkthrough's worm command (the undulation pair a1, a2), not the fit on all six
    eigenworm channels, whose phase runs backwards in several times more samples."""
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    example = gaitlab("fit", "--help").stdout.split("example:")[1].strip().splitlines()[0]
    assert example in readme and "--channels 0,1" in example
