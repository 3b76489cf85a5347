"""Studies map over a real executor: local processes and a real dask.distributed cluster give identical runs."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from gaitlab.studies.experiments import RunSpec, run_specs, study_specs, summarize

SMALL = [
    RunSpec("three-link", f"pair:0,1#{k}", 3, "pair:0,1", iterations=2, cycles=12, seed=k, step="paper")
    for k in range(3)
]


def test_paper_study_sizes():
    assert len(study_specs("initial-gaits")) == 84  # 28 reciprocal starts x 3 runs (fig. 7)
    assert len({s.start for s in study_specs("initial-gaits")}) == 28
    noise = study_specs("noise")
    assert len(noise) == 4 * 48 and {s.noise_scale for s in noise} == {0.5, 1.0, 1.5, 2.0}
    assert all(s.iterations == 60 for s in noise)
    assert len({s.seed for s in study_specs("initial-gaits")}) == 84
    short = study_specs("noise", runs=8)
    assert len(short) == 8 and {s.noise_scale for s in short} == {0.5, 1.0, 1.5, 2.0}
    with pytest.raises(ValueError, match="unknown study"):
        study_specs("fig-12")


@pytest.mark.slow
def test_dask_cluster_matches_local_executor(tmp_path):
    distributed = pytest.importorskip("distributed")
    local = run_specs(SMALL, tmp_path / "local", executor="local:2")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        address = cluster.scheduler_address.removeprefix("tcp://")
        remote = run_specs(SMALL, tmp_path / "dask", executor=f"dask://{address}")
    assert [r["spec"] for r in local] == [r["spec"] for r in remote]
    for a, b in zip(local, remote, strict=True):
        assert a["cost"] == b["cost"] and a["displacement"] == b["displacement"]
        assert a["final_params"] == b["final_params"]
    summary = summarize(local)
    assert list(summary) == ["start pair:0,1"]  # three-link runs are grouped by start
    assert summary["start pair:0,1"]["runs"] == 3
    assert len(summary["start pair:0,1"]["mean_cost"]) == 3  # two trials plus the final gait


@pytest.mark.slow
def test_killed_study_resumes_only_missing_runs(tmp_path):
    out = tmp_path / "study"
    cmd = [
        sys.executable,
        "-m",
        "gaitlab.cli",
        "experiment",
        "three-link",
        "--runs",
        "4",
        "--iterations",
        "2",
        "--executor",
        "local:1",
        "-o",
        str(out),
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    log = out / "runs.jsonl"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and not (log.exists() and log.read_text().count("\n") >= 1):
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    first = log.read_text().splitlines()
    assert 1 <= len(first) < 4, "the study should have been killed midway"
    with open(log, "a") as handle:  # a torn line, as a crash mid-write leaves it
        handle.write('{"spec": {"study": "three-li')

    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, timeout=600)
    lines = [line for line in log.read_text().splitlines() if line.startswith("{") and line.endswith("}")]
    records = [json.loads(line) for line in lines]
    ids = [r["spec"]["run_id"] for r in records]
    assert sorted(ids) == sorted({s.run_id for s in study_specs("three-link", runs=4, iterations=2)})
    assert len(ids) == len(set(ids)), "a finished run was run again"
    assert lines[: len(first)] == first, "finished runs must be kept as they were"
    results = json.loads((out / "results.json").read_text())
    assert len(results["runs"]) == 4


def test_run_records_wall_time_per_trial_and_settings():
    from gaitlab.studies.experiments import execute_run

    spec = RunSpec("baselines-three-link", "spsa#0", 3, "pair:0,1", iterations=4, cycles=6, seed=0, method="spsa")
    record = execute_run(spec)
    assert len(record["trial_seconds"]) == 4 and all(t > 0 for t in record["trial_seconds"])
    assert record["wall_seconds"] >= sum(record["trial_seconds"]) * 0.99
    assert record["settings"]["method"] == "spsa" and len(record["efficiency"]) == 5  # start + after each trial
    three = study_specs("baselines-three-link")
    assert {s.links for s in three} == {3} and {s.method for s in three} >= {"gaitlab", "cma", "spsa-fourier"}


def test_runs_logged_before_a_spec_field_existed_still_count_as_finished(tmp_path):
    from dataclasses import asdict

    specs = study_specs("baselines-three-link", iterations=2)
    assert sum(s.cost == "measured" for s in specs) == 4 and len({s.run_id for s in specs}) == len(specs)
    assert {s.label for s in specs if s.method == "gaitlab"} == {"gaitlab", "gaitlab (measured cost)"}
    old = {k: v for k, v in asdict(specs[0]).items() if k != "cost"}  # a record from before the cost field
    (tmp_path / "runs.jsonl").write_text(json.dumps({"spec": old, "error": "x"}) + "\n")
    assert run_specs(specs[:1], tmp_path, executor="local:1") == [{"spec": old, "error": "x"}]  # not run again


def test_runs_are_submitted_round_robin_over_groups():
    from gaitlab.studies.experiments import _interleaved

    order = _interleaved(study_specs("noise", runs=32))
    assert sorted(order, key=str) == sorted(study_specs("noise", runs=32), key=str)
    assert [s.noise_scale for s in order[:8]] == [0.5, 1.0, 1.5, 2.0] * 2  # stopped early: every level has runs
    assert len({s.start for s in _interleaved(study_specs("initial-gaits"))[:28]}) == 28


def _blas_threads() -> int:
    import scipy.linalg  # noqa: F401  (loads scipy's own OpenBLAS after the worker started)
    from threadpoolctl import threadpool_info

    return max((info["num_threads"] for info in threadpool_info()), default=1)


def test_local_workers_run_single_threaded_blas():
    from gaitlab.studies.experiments import make_executor

    with make_executor("local:1") as pool:
        assert pool.submit(_blas_threads).result() == 1


def test_a_refused_run_is_recorded_and_a_bug_stops_the_study(monkeypatch):
    import numpy as np

    from gaitlab.errors import InputError
    from gaitlab.studies import experiments

    spec = RunSpec("three-link", "pair:0,1#0", 3, "pair:0,1", iterations=1, cycles=6, seed=0)

    def refuse(spec, on_trial):
        raise InputError("the trial holds no complete cycle")

    monkeypatch.setattr(experiments, "_optimize", refuse)
    assert experiments.execute_run(spec)["error"] == "the trial holds no complete cycle"

    def bug(spec, on_trial):
        raise np.linalg.LinAlgError("Singular matrix")  # a ValueError, but not bad input

    monkeypatch.setattr(experiments, "_optimize", bug)
    with pytest.raises(np.linalg.LinAlgError):
        experiments.execute_run(spec)
