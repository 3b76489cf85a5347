"""Recordings read back with rerun.chunk.RrdReader: entity paths, timelines, row counts and values
against what was logged; `rerun rrd verify` where the CLI is installed."""

from __future__ import annotations

import shutil
import subprocess
import sys
import uuid
import warnings
from collections import defaultdict
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

from gaitlab import gaits, recording
from gaitlab.errors import InputError
from gaitlab.simulate import simulate
from gaitlab.swimmer import Swimmer
from gaitlab.table import from_frame, read_table


def _rerun_cli() -> str | None:
    beside = Path(sys.executable).parent / "rerun"
    return str(beside) if beside.exists() else shutil.which("rerun")


def read_back(path: Path) -> dict[str, dict]:
    """Per entity: temporal row count, timelines, static row count and temporal columns (as Python lists,
    sorted by the first timeline)."""
    out: dict[str, dict] = defaultdict(
        lambda: {"rows": 0, "static": 0, "timelines": set(), "columns": defaultdict(list)}
    )
    reader = RrdReader(path)
    assert len(reader.recordings()) == 1
    for chunk in reader.store().stream():
        entry = out[chunk.entity_path]
        if chunk.is_static:
            entry["static"] += chunk.num_rows
            continue
        entry["rows"] += chunk.num_rows
        entry["timelines"] |= set(chunk.timeline_names)
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            column = batch.column(name)
            if name == "rerun.controls.RowId":
                continue
            if pa.types.is_duration(column.type):  # the "time" timeline, back to seconds
                entry["columns"][name].extend((column.cast(pa.int64()).to_numpy() / 1e9).tolist())
            else:
                entry["columns"][name].extend(column.to_pylist())
    return dict(out)


def verify(path: Path) -> None:
    cli = _rerun_cli()
    if cli is None:
        pytest.skip("rerun CLI not installed")
    done = subprocess.run([cli, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr


def blueprint_count(path: Path) -> int:
    return len(RrdReader(path).blueprints())


def blueprint_origins(path: Path) -> set[str]:
    """Space origins of the views in the file's blueprint."""
    reader = RrdReader(path)
    (store,) = reader.blueprints()
    origins = set()
    for chunk in reader.store(store=store).stream():
        batch = chunk.to_record_batch()
        if "ViewBlueprint:space_origin" in batch.schema.names:
            origins.update(v[0] for v in batch.column("ViewBlueprint:space_origin").to_pylist())
    return origins


REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def swimmer3() -> Swimmer:
    return Swimmer(3)


@pytest.fixture(scope="module")
def sim_table(swimmer3: Swimmer):
    """Two simulated trials of a 3-link swimmer (4 cycles x 50 samples each)."""
    param, p = gaits.parse_gait_spec("circle:1.0", 2)
    frame = simulate(swimmer3, gaits.Gait(param, p), cycles=4, seed=3, samples_per_cycle=50, trials=2)
    return from_frame(frame)


# ------------------------------------------------------------------------------------------ tables


def test_table_entities_timelines_and_values(tmp_path: Path, sim_table, swimmer3: Swimmer, monkeypatch) -> None:
    monkeypatch.setattr(recording, "MAX_BODY_FRAMES", 40)
    target = tmp_path / "table.rrd"
    phase = sim_table.true_phase()
    recording.record_table(sim_table, target, phase=phase, swimmer=swimmer3)
    got = read_back(target)
    trial = sim_table.data["trial"].to_numpy()
    t, r, poses = sim_table.times(), sim_table.shapes(), sim_table.poses()
    for k in sim_table.trial_ids:
        rows = np.flatnonzero(trial == k)
        for entity in (f"/shape/trial_{k}", f"/phase/trial_{k}", f"/world/trial_{k}/position"):
            assert got[entity]["rows"] == len(rows), entity
            assert got[entity]["timelines"] == {"time", "sample"}, entity
        shape = got[f"/shape/trial_{k}"]["columns"]
        np.testing.assert_array_equal(shape["sample"], rows)
        np.testing.assert_allclose(shape["time"], t[rows], atol=1e-9)
        np.testing.assert_allclose(np.array(shape["Scalars:scalars"]), r[rows])
        wrapped = np.array(got[f"/phase/trial_{k}"]["columns"]["Scalars:scalars"])[:, 0]
        assert wrapped.min() >= 0 and wrapped.max() < 2 * np.pi
        np.testing.assert_allclose(np.cos(wrapped), np.cos(phase[rows]), atol=1e-9)
        # the body is drawn at a strided subset of at most MAX_BODY_FRAMES samples
        body = got[f"/world/trial_{k}/body"]
        stride = int(np.ceil(len(rows) / 40))
        assert body["rows"] == len(rows[::stride]) <= 40
        np.testing.assert_array_equal(body["columns"]["sample"], rows[::stride])
        chains = np.array([strips[0] for strips in body["columns"]["LineStrips3D:strips"]])  # (m, links+1, 3)
        assert chains.shape[1:] == (swimmer3.links + 1, 3) and np.all(chains[..., 2] == 0)
        chains = chains[..., :2]
        links = np.linalg.norm(np.diff(chains, axis=1), axis=-1)
        np.testing.assert_allclose(links, swimmer3.total_length / swimmer3.links, rtol=1e-5)
        np.testing.assert_allclose(chains, swimmer3.chain_points(r[rows[::stride]], poses[rows[::stride]]), atol=1e-5)
        position = np.array([p[0] for p in got[f"/world/trial_{k}/position"]["columns"]["Points3D:positions"]])
        np.testing.assert_allclose(position, np.column_stack([poses[rows, :2], np.zeros(len(rows))]), atol=1e-5)
        path = got[f"/world/trial_{k}/path"]
        assert path["static"] == 1 and path["rows"] == 0
    assert {"/shape", "/phase", "/world"} <= blueprint_origins(target)
    verify(target)


def test_table_swimmer_from_metadata_else_headings(tmp_path: Path, sim_table) -> None:
    simulated, plain = tmp_path / "sim.rrd", tmp_path / "plain.rrd"
    simulated.write_bytes(recording.record_table(sim_table))  # the simulator's swimmer, from the metadata
    assert "/world/trial_1/body" in read_back(simulated)
    bare = from_frame(sim_table.data, metadata={"source": "recording"})
    plain.write_bytes(recording.record_table(bare))
    got = read_back(plain)
    assert not any(entity.endswith("/body") for entity in got)
    heading = got["/world/trial_0/heading"]
    vectors = np.array([v[0] for v in heading["columns"]["Arrows3D:vectors"]])
    theta = bare.poses()[heading["columns"]["sample"], 2]
    np.testing.assert_allclose(np.arctan2(vectors[:, 1], vectors[:, 0]), np.angle(np.exp(1j * theta)), atol=1e-5)


def test_shape_only_table(tmp_path: Path) -> None:
    worm = read_table(REPO / "datasets" / "celegans_N2_brown2013_eigenworms.parquet")
    target = tmp_path / "worm.rrd"
    recording.record_table(worm, target)
    got = read_back(target)
    assert not any(entity.startswith("/world") for entity in got)
    assert sum(v["rows"] for e, v in got.items() if e.startswith("/shape/")) == worm.n_rows
    assert "/world" not in blueprint_origins(target)
    verify(target)


def _polygon_area(points: np.ndarray) -> float:
    x, y = points[:, 0], points[:, 1]
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def test_fold_onto_cycle_in_pc_plane(tmp_path: Path, sim_table) -> None:
    from gaitlab.cycle import LimitCycle

    phase = sim_table.true_phase()
    cycle = LimitCycle(order=3).fit(phase, sim_table.shapes(), sim_table.shape_velocities(), 1.0)
    target = tmp_path / "fold.rrd"
    recording.record_table(sim_table, target, phase=phase, cycle=cycle)
    got = read_back(target)
    for entity in ("/cycle/limit_cycle", "/cycle/data", "/cycle/noise_1sd"):
        assert got[entity]["static"] == 1 and got[entity]["rows"] == 0, entity
    current = got["/cycle/current"]
    assert current["rows"] == recording.PHASE_STEPS and current["timelines"] == {"phase"}
    assert current["columns"]["phase"] == list(range(360))  # integer degrees
    # d = 2: the PC plane is a rotation (or reflection) of shape space, so lengths and areas are kept
    reader = RrdReader(target)
    static = {c.entity_path: c.to_record_batch() for c in reader.store().stream() if c.is_static}
    strip = np.array(static["/cycle/limit_cycle"].column("LineStrips2D:strips").to_pylist()[0][0])
    phis = 2 * np.pi * np.arange(recording.PHASE_STEPS) / recording.PHASE_STEPS
    theta = cycle.shape(phis)
    assert strip.shape == (recording.PHASE_STEPS + 1, 2) and np.allclose(strip[0], strip[-1])
    steps = np.linalg.norm(np.diff(np.vstack([theta, theta[:1]]), axis=0), axis=1)
    np.testing.assert_allclose(np.linalg.norm(np.diff(strip, axis=0), axis=1), steps, rtol=1e-4, atol=1e-7)
    points = static["/cycle/data"].column("Points2D:positions").to_pylist()[0]
    assert len(points) == sim_table.n_rows
    rings = [np.array(s) for s in static["/cycle/noise_1sd"].column("LineStrips2D:strips").to_pylist()[0]]
    assert len(rings) == recording.ELLIPSES
    at = phis[np.linspace(0, recording.PHASE_STEPS, recording.ELLIPSES, endpoint=False).astype(int)]
    cov = cycle.covariance(at)
    m = len(rings[0]) - 1  # closed polygon with m distinct vertices inscribed in the ellipse
    inscribed = m / (2 * np.pi) * np.sin(2 * np.pi / m)
    areas = np.array([_polygon_area(ring[:-1]) for ring in rings])
    np.testing.assert_allclose(areas, np.pi * np.sqrt(np.linalg.det(cov)) * inscribed, rtol=1e-4)
    # each ellipse is centred on the cycle point of its phase
    centres = np.array([ring[:-1].mean(axis=0) for ring in rings])
    at_idx = np.linspace(0, recording.PHASE_STEPS, recording.ELLIPSES, endpoint=False).astype(int)
    np.testing.assert_allclose(centres, strip[at_idx], atol=1e-5)
    assert "/cycle" in blueprint_origins(target)
    verify(target)


def test_table_bad_input(sim_table) -> None:
    with pytest.raises(InputError, match="phase"):
        recording.record_table(sim_table, phase=np.zeros(3))
    with pytest.raises(InputError, match="shape dimension"):
        recording.record_table(sim_table, swimmer=Swimmer(5))
    with pytest.raises(InputError, match="cycle needs phase"):
        recording.record_table(sim_table, cycle=object())


# ---------------------------------------------------------------------------------- optimization


def _result(dim: int = 2, trials: int = 7, seed: int = 0) -> dict:
    param, p0 = gaits.parse_gait_spec("pair:0,1", dim)
    rng = np.random.default_rng(seed)
    params = np.asarray(p0, dtype=float) + 0.05 * np.cumsum(rng.standard_normal((trials, param.n_params)), axis=0)
    history = [
        {
            "iteration": i,
            "params": params[i].tolist(),
            "true_efficiency": 0.01 * i,
            "measured_efficiency": 0.01 * i + 0.002,
            "predicted_efficiency": None if i == 0 else 0.011 * i,
            "cot": 100.0 / (i + 1),
            "step": 0.1 + 0.01 * i,
            "Z": 9.5,
        }
        for i in range(trials)
    ]
    final = params[-1] + 0.01
    return {
        "parameterization": param.to_dict(),
        "history": history,
        "final": {"params": final.tolist(), "true_efficiency": 0.1, "cot": 10.0},
        "optimum": {"params": final.tolist(), "efficiency": 0.2},
    }


def test_optimization_one_row_per_trial(tmp_path: Path) -> None:
    result = _result()
    swimmer = Swimmer(3)
    target = tmp_path / "opt.rrd"
    assert recording.record_optimization(result, target, swimmer=swimmer) is None
    assert sorted(p.name for p in tmp_path.iterdir()) == ["opt.rrd"]  # no temp file left behind
    got = read_back(target)
    n = len(result["history"])
    per_trial = (
        "/gait/commanded",
        "/gait/proposed_next",
        "/efficiency",
        "/cot",
        "/displacement/translation",
        "/displacement/rotation",
        "/cost",
        "/step",
        "/Z",
    )
    for entity in per_trial:
        assert got[entity]["rows"] == n, entity
        assert got[entity]["timelines"] == {"iteration"}, entity
        assert got[entity]["columns"]["iteration"] == list(range(n))
    assert got["/gait/start"]["static"] == 1 and got["/gait/optimum"]["static"] == 1
    # the values are what the run says, and displacement/cost are the swimmer's truth for each gait
    eff = np.array(got["/efficiency"]["columns"]["Scalars:scalars"], dtype=float)
    assert eff.shape == (n, 4)
    np.testing.assert_allclose(eff[:, 0], [h["true_efficiency"] for h in result["history"]])
    assert np.isnan(eff[0, 2]) and eff[1, 2] == pytest.approx(0.011)
    np.testing.assert_allclose(eff[:, 3], 0.2)
    param = gaits.parameterization_from_dict(result["parameterization"])
    P = np.array([h["params"] for h in result["history"]])
    K = recording._EVALUATION_SAMPLES
    same = swimmer.evaluate_cycle(param.shapes(P, 2 * np.pi * np.arange(K + 1) / K))
    fine = swimmer.evaluate_cycle(param.shapes(P, np.linspace(0, 2 * np.pi, 4 * K + 1)))
    disp = np.column_stack(
        [  # x, y (body lengths) and theta (rad) on separate axes
            np.array(got["/displacement/translation"]["columns"]["Scalars:scalars"], dtype=float),
            np.array(got["/displacement/rotation"]["columns"]["Scalars:scalars"], dtype=float),
        ]
    )
    cost = np.array(got["/cost"]["columns"]["Scalars:scalars"], dtype=float)[:, 0]
    np.testing.assert_allclose(disp, same.displacement, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(cost, same.cost, rtol=1e-9)
    # and the sampling is fine enough: within 1 % of a 4x finer evaluation
    np.testing.assert_allclose(disp, fine.displacement, atol=1e-2 * np.abs(fine.displacement).max())
    np.testing.assert_allclose(cost, fine.cost, rtol=1e-2)
    # each commanded gait is one closed strip; the proposal of trial i is the gait of trial i+1
    strips = got["/gait/commanded"]["columns"]["LineStrips2D:strips"]
    proposed = got["/gait/proposed_next"]["columns"]["LineStrips2D:strips"]
    assert all(len(s) == 1 and np.allclose(s[0][0], s[0][-1]) for s in strips)
    np.testing.assert_allclose(np.array(proposed[0][0]), np.array(strips[1][0]), atol=1e-5)
    assert blueprint_count(target) == 1
    verify(target)


def test_optimization_bytes_match_file(tmp_path: Path) -> None:
    data = recording.record_optimization(_result(trials=3))
    assert isinstance(data, bytes) and len(data) > 0
    target = tmp_path / "bytes.rrd"
    target.write_bytes(data)
    got = read_back(target)
    assert got["/gait/commanded"]["rows"] == 3
    assert not any(e.startswith("/displacement") for e in got)  # no swimmer, no displacement: nothing invented
    assert blueprint_count(target) == 1
    verify(target)


def test_disabled_rerun_is_an_error_not_an_empty_file(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("RERUN", "off")
    with pytest.raises(RuntimeError, match="RERUN"):
        recording.record_optimization(_result(), tmp_path / "off.rrd")
    assert not any(tmp_path.iterdir())


def test_optimization_bad_input() -> None:
    result = _result()
    with pytest.raises(InputError, match="history"):
        recording.record_optimization({**result, "history": []})
    bad = {**result, "history": [{**h, "params": h["params"][:-1]} for h in result["history"]]}
    with pytest.raises(InputError, match="parameterization takes"):
        recording.record_optimization(bad)
    with pytest.raises(InputError, match="shape dimension"):
        recording.record_optimization(result, swimmer=Swimmer(4))


# ------------------------------------------------------------------------------------------ studies


def test_study_runs_and_group_means(tmp_path: Path) -> None:
    iterations = 6
    runs = [
        {
            "spec": {"study": "noise", "run_id": f"run{i}", "noise_scale": scale, "method": "gaitlab"},
            "cost": (1.0 + np.arange(iterations)).tolist(),
            "displacement": (0.1 * i * np.arange(iterations)).tolist(),
            "efficiency": (0.1 * i * np.arange(iterations) / (1.0 + np.arange(iterations))).tolist(),
        }
        for i, scale in enumerate([0.5, 0.5, 2.0])
    ]
    summary = {
        g: {"mean_efficiency": [0.0] * iterations, "mean_cot": [1.0] * iterations} for g in ("noise 0.5", "noise 2")
    }
    target = tmp_path / "study.rrd"
    recording.record_study({"study": "noise", "runs": runs, "summary": summary}, target)
    got = read_back(target)
    for i, group in enumerate(["noise_0.5", "noise_0.5", "noise_2"]):
        entity = f"/study/efficiency/{group}/run{i}"
        assert got[entity]["rows"] == iterations and got[entity]["timelines"] == {"iteration"}
        np.testing.assert_allclose(np.array(got[entity]["columns"]["Scalars:scalars"])[:, 0], runs[i]["efficiency"])
    assert got["/study/mean_cot/noise_2"]["rows"] == iterations
    verify(target)


def test_accuracy_study(tmp_path: Path) -> None:
    results = {"links": {"3": {"noise": [0.5, 1, 2], "rms": {"data_driven": [1, 2, 3], "template": [4, 5, 6]}}}}
    target = tmp_path / "accuracy.rrd"
    recording.record_study(results, target)
    got = read_back(target)
    series = got["/accuracy/3_links"]
    assert series["rows"] == 3 and series["timelines"] == {"noise_level"}
    np.testing.assert_allclose(series["columns"]["Scalars:scalars"], [[1, 4], [2, 5], [3, 6]])
    with pytest.raises(InputError, match="noise levels"):
        recording.record_study({"links": {"3": {"noise": [1, 2], "rms": {"template": [1, 2, 3]}}}})
    with pytest.raises(InputError, match="neither"):
        recording.record_study({"study": "x"})


# ------------------------------------------------------------------------------------------- models


@pytest.fixture(scope="module")
def fitted(swimmer3: Swimmer):
    from gaitlab.model import LocalModel

    param, p = gaits.parse_gait_spec("circle:1.0", 2)
    table = from_frame(simulate(swimmer3, gaits.Gait(param, p), cycles=20, seed=5, samples_per_cycle=100))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # fit-quality warnings are not what these tests check
        model = LocalModel().fit(table)
    return model, table


def test_model_connection_along_the_cycle(tmp_path: Path, fitted, swimmer3: Swimmer) -> None:
    model, table = fitted
    target = tmp_path / "model.rrd"
    recording.record_model(model, table, target, swimmer=swimmer3)
    got = read_back(target)
    steps, d = recording.PHASE_STEPS, table.dim
    phis = 2 * np.pi * np.arange(steps) / steps
    for comp, k in (("x", 0), ("y", 1), ("theta", 2)):
        a = got[f"/connection/A/{comp}"]
        assert a["rows"] == steps and a["timelines"] == {"phase"}
        assert a["columns"]["phase"] == list(range(steps))
        A = np.array(a["columns"]["Scalars:scalars"])
        assert A.shape == (steps, d)
        # phase index k is phi = k degrees: the fitted A follows the swimmer's true A(theta(phi)) there
        truth = swimmer3.connection(model.cycle_.shape(phis))[:, k]
        assert np.sqrt(np.mean((A - truth) ** 2)) < 0.2 * np.sqrt(np.mean(truth**2)) + 1e-3
        dA = np.array(got[f"/connection/dA/{comp}"]["columns"]["Scalars:scalars"])
        assert dA.shape == (steps, d * d)
    assert np.array(got["/connection/C"]["columns"]["Scalars:scalars"]).shape == (steps, 3)
    arrows = got["/cycle/connection_rows"]
    assert arrows["rows"] == steps and all(len(o) == 3 for o in arrows["columns"]["Arrows2D:origins"])
    current = np.array([p[0] for p in got["/cycle/current"]["columns"]["Points2D:positions"]])
    np.testing.assert_allclose(np.array([o[0] for o in arrows["columns"]["Arrows2D:origins"]]), current)
    # body velocities: measured, ground truth (eq. 15) and the three models, one row per sample
    n = table.n_rows
    vel = got["/velocity/x/trial_0"]
    assert vel["rows"] == n and vel["timelines"] == {"time", "sample"}
    values = np.array(vel["columns"]["Scalars:scalars"])
    assert values.shape == (n, 5)
    np.testing.assert_allclose(values[:, 0], table.body_velocities()[:, 0])
    ground_truth = np.einsum("nki,ni->nk", swimmer3.connection(table.shapes()), table.shape_velocities())
    np.testing.assert_allclose(values[:, 1], ground_truth[:, 0], rtol=1e-9, atol=1e-12)
    # the data-driven model tracks the ground truth better than the template (paper sec. 6)
    err = lambda j: np.sqrt(np.mean((values[:, j] - ground_truth[:, 0]) ** 2))  # noqa: E731
    assert err(2) < err(4)
    assert {"/cycle", "/connection/A/x", "/velocity/x", "/world"} <= blueprint_origins(target)
    verify(target)


def test_model_without_swimmer_bytes(tmp_path: Path, fitted) -> None:
    model, table = fitted
    bare = from_frame(table.data, metadata={"source": "recording"})
    target = tmp_path / "bare.rrd"
    target.write_bytes(recording.record_model(model, bare))
    got = read_back(target)
    values = np.array(got["/velocity/y/trial_0"]["columns"]["Scalars:scalars"])
    assert values.shape == (table.n_rows, 3)  # measured, data-driven, template
    np.testing.assert_allclose(values[:, 2], model.coefficients(np.mod(model.phase_, 2 * np.pi)).C[:, 1])
    assert not any(e.endswith("/body") for e in got)
    with pytest.raises(InputError, match="phase_"):
        recording.record_model(model, from_frame(table.data.iloc[:50]))


# ------------------------------------------------------------------------------------------- scores


@pytest.fixture(scope="module")
def scored(fitted):
    from gaitlab.score import score_gait

    model, table = fitted
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return score_gait(table, model=model, bootstrap=10, seed=0)


def test_score_gradient_field_and_next_gait(tmp_path: Path, fitted, scored, swimmer3: Swimmer) -> None:
    from gaitlab.efficiency import shape_field_gradient

    model, table = fitted
    target = tmp_path / "score.rrd"
    recording.record_score(scored, table, target, model=model, swimmer=swimmer3)
    got = read_back(target)
    field = got["/gradient/field"]
    assert field["rows"] == recording.PHASE_STEPS and field["timelines"] == {"phase"}
    G = np.array(field["columns"]["Scalars:scalars"])
    # the score's field, resampled to whole degrees, points where the swimmer's true gradient does
    phis = 2 * np.pi * np.arange(recording.PHASE_STEPS) / recording.PHASE_STEPS
    theta = model.cycle_.shape(phis)
    _, truth = shape_field_gradient(swimmer3, np.vstack([theta, theta[:1]]), "x")
    cosine = np.sum(G * truth) / (np.linalg.norm(G) * np.linalg.norm(truth))
    assert cosine > 0.9
    reader = RrdReader(target)
    static = {c.entity_path: c.to_record_batch() for c in reader.store().stream() if c.is_static}
    origins = np.array(static["/gradient_view/gradient"].column("Arrows2D:origins").to_pylist()[0])
    assert len(origins) == recording.GRADIENT_ARROWS
    # arrows sit on the fitted cycle: each origin is within a hair of the limit-cycle strip
    strip = np.array(static["/cycle/limit_cycle"].column("LineStrips2D:strips").to_pylist()[0][0])
    gap = np.min(np.linalg.norm(origins[:, None] - strip[None], axis=-1), axis=1)
    assert gap.max() < 0.02 * np.linalg.norm(strip.max(0) - strip.min(0))
    # d = 2: the PC plane is an isometry, so the proposed gait keeps its perimeter
    param = gaits.parameterization_from_dict(scored["parameterization"])
    proposed_shapes = param.shapes(np.array(scored["next_params"]), phis)
    proposed = np.array(static["/gradient_view/next_gait"].column("LineStrips2D:strips").to_pylist()[0][0])
    perimeter = lambda s: np.linalg.norm(np.diff(s, axis=0), axis=1).sum()  # noqa: E731
    assert perimeter(proposed) == pytest.approx(perimeter(np.vstack([proposed_shapes, proposed_shapes[:1]])), rel=1e-4)
    text = static["/score"].column("TextDocument:text").to_pylist()[0][0]
    assert scored["verdict"] in text
    assert "/connection/A/x" in got and "/velocity/x/trial_0" in got  # everything of record_model
    verify(target)


def test_a_scores_cost_entry_is_read_by_the_librarys_cost_parser() -> None:
    from gaitlab.metric import DiagonalCost, IdentityCost, MatrixCost, SwimmerCost

    r = np.array([[0.3, -0.2], [0.1, 0.5]])
    for cost in (IdentityCost(2), DiagonalCost([1.0, 2.0]), MatrixCost([[2.0, 0.5], [0.5, 1.0]]), SwimmerCost(3, 3.0)):
        back = recording._cost_hypothesis(cost.to_dict(), 2)
        assert type(back) is type(cost) and np.allclose(back.metric(r), cost.metric(r))
    assert recording._cost_hypothesis(None, 2) == recording._cost_hypothesis({"kind": "measured"}, 2) == "measured"
    with pytest.raises(InputError, match="dimension 3"):
        recording._cost_hypothesis(IdentityCost(3).to_dict(), 2)


def test_score_refits_its_model(tmp_path: Path, fitted, scored) -> None:
    model, table = fitted
    target = tmp_path / "refit.rrd"
    target.write_bytes(recording.record_score(scored, table))  # the score's cost dict -> the same model
    A = np.array(read_back(target)["/connection/A/x"]["columns"]["Scalars:scalars"])
    phis = 2 * np.pi * np.arange(recording.PHASE_STEPS) / recording.PHASE_STEPS
    np.testing.assert_allclose(A, model.coefficients(phis).A[:, 0], rtol=1e-6, atol=1e-9)
    with pytest.raises(InputError, match="field"):
        recording.record_score({k: v for k, v in scored.items() if k != "field"}, table, model=model)


def test_real_optimization_run(tmp_path: Path) -> None:
    from gaitlab.studies.simulated import run_simulated_optimization

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = run_simulated_optimization(3, "pair:0,1", iterations=3, cycles=10, seed=0, optimum=False).to_dict()
    target = tmp_path / "run.rrd"
    recording.record_optimization(result, target)
    got = read_back(target)
    for entity in ("/gait/commanded", "/efficiency", "/cot", "/displacement/translation", "/cost", "/step", "/Z"):
        assert got[entity]["rows"] == 3 and got[entity]["columns"]["iteration"] == [0, 1, 2], entity
    displacement = np.array([h["displacement"] for h in result["history"]])
    np.testing.assert_allclose(
        np.array(got["/displacement/translation"]["columns"]["Scalars:scalars"]), displacement[:, :2]
    )
    np.testing.assert_allclose(
        np.array(got["/displacement/rotation"]["columns"]["Scalars:scalars"])[:, 0], displacement[:, 2]
    )
    assert "/gait/optimum" not in got
    verify(target)


# ------------------------------------------------------------------------------- reading on first open


def read_blueprint(path: Path) -> dict[str, dict]:
    """The file's blueprint as {entity path: {component: first value}} (one row each)."""
    reader = RrdReader(path)
    (store,) = reader.blueprints()
    out: dict[str, dict] = defaultdict(dict)
    for chunk in reader.store(store=store).stream():
        row = chunk.to_record_batch().to_pylist()[-1]
        for key, value in row.items():
            if ":" in key and not key.startswith("rerun.controls"):
                out[chunk.entity_path][key] = value[0] if isinstance(value, list) and len(value) == 1 else value
    return dict(out)


def layout(path: Path) -> dict:
    """Tabs (name -> [(view class, origin, name)]), the active tab's name, the time panel and side panels."""
    bp = read_blueprint(path)
    root = f"/container/{uuid.UUID(bytes=bytes(bp['/viewport']['ViewportBlueprint:root_container']))}"

    def norm(p: str) -> str:
        return p if p.startswith("/") else f"/{p}"

    def views_under(p: str) -> list[tuple[str, str, str]]:
        entry = bp[norm(p)]
        if "ViewBlueprint:class_identifier" in entry:
            return [
                (
                    entry["ViewBlueprint:class_identifier"],
                    entry["ViewBlueprint:space_origin"],
                    entry.get("ViewBlueprint:display_name", ""),
                )
            ]
        contents = entry.get("ContainerBlueprint:contents") or []
        contents = [contents] if isinstance(contents, str) else contents
        return [v for c in contents for v in views_under(c)]

    tabs_entry = bp[root]
    assert tabs_entry["ContainerBlueprint:container_kind"] == 1  # Tabs
    contents = tabs_entry["ContainerBlueprint:contents"]
    contents = [contents] if isinstance(contents, str) else contents
    names = [bp[norm(c)].get("ContainerBlueprint:display_name") for c in contents]
    active = names[[norm(c) for c in contents].index(norm(tabs_entry["ContainerBlueprint:active_tab"]))]
    time_axes = {p.split("/")[2]: e["TimeAxis:view_range"] for p, e in bp.items() if p.endswith("/TimeAxis")}
    series_views = {
        p.split("/")[2]: e.get("ViewBlueprint:display_name", "")
        for p, e in bp.items()
        if e.get("ViewBlueprint:class_identifier") == "TimeSeries"
    }
    return {
        "tabs": {n: views_under(c) for n, c in zip(names, contents, strict=True)},
        "active": active,
        "timeline": bp["/time_panel"]["TimePanelBlueprint:timeline"],
        "speed": bp["/time_panel"]["TimePanelBlueprint:playback_speed"],
        "collapsed": {p for p in ("/blueprint_panel", "/selection_panel") if bp[p]["PanelBlueprint:state"] == 2},
        # the whole recording on the time axis, or a window the view's title states
        "whole_time_axis": all(
            time_axes.get(v) == {"start": None, "end": None} or "cycles from the cursor" in name
            for v, name in series_views.items()
        ),
        "windowed": sorted(
            name for v, name in series_views.items() if time_axes.get(v) != {"start": None, "end": None}
        ),
    }


def assert_no_empty_view(path: Path, timeline: str, tab_views: list[tuple[str, str, str]]) -> None:
    """Every view has data under its origin on ``timeline`` (or static data)."""
    got = read_back(path)
    for kind, origin, name in tab_views:
        under = [v for e, v in got.items() if e == origin or e.startswith(origin.rstrip("/") + "/")]
        shown = [v for v in under if v["static"] and kind != "TimeSeries" or timeline in v["timelines"]]
        assert shown, f"view {name!r} ({origin}) is empty on the {timeline} timeline"


def test_blueprints_open_on_the_answer(tmp_path: Path, sim_table, fitted, scored, swimmer3: Swimmer) -> None:
    from gaitlab.cycle import LimitCycle

    model, table = fitted
    phase = sim_table.true_phase()
    cycle = LimitCycle(order=3).fit(phase, sim_table.shapes(), sim_table.shape_velocities(), 1.0)
    cases = {
        "table": (lambda p: recording.record_table(sim_table, p), "data", "time", {"/world", "/shape"}),
        "fold": (
            lambda p: recording.record_table(sim_table, p, phase=phase, cycle=cycle),
            "cycle",
            "time",
            {"/cycle", "/shape", "/phase"},
        ),
        "model": (
            lambda p: recording.record_model(model, table, p, swimmer=swimmer3),
            "cycle",
            "time",
            {"/cycle", "/connection/C", "/phase"},
        ),
        "score": (
            lambda p: recording.record_score(scored, table, p, model=model, swimmer=swimmer3),
            "score",
            "time",
            {"/score", "/gradient_view", "/gradient"},
        ),
        "optimization": (
            lambda p: recording.record_optimization(_result(), p, swimmer=swimmer3),
            "optimization",
            "iteration",
            {"/gait", "/efficiency", "/cot"},
        ),
    }
    for label, (write, active, timeline, origins) in cases.items():
        target = tmp_path / f"{label}.rrd"
        write(target)
        got = layout(target)
        assert got["active"] == active, label
        assert got["timeline"] == timeline and got["speed"] == 0.0, label  # opens still, on its own timeline
        assert got["collapsed"] == {"/blueprint_panel", "/selection_panel"}, label
        assert got["whole_time_axis"], label
        # only per-sample series of long recordings (20 cycles here) are windowed, to WINDOW_CYCLES cycles
        assert all(n.startswith(("shape channels", "body velocity")) for n in got["windowed"]), label
        assert bool(got["windowed"]) == (label in ("model", "score")), label
        opening = got["tabs"][active]
        assert {origin for _, origin, _ in opening} == origins, label
        for views in got["tabs"].values():  # every panel of every tab shows something on the opening timeline
            assert_no_empty_view(target, timeline, views)
        assert all(name for views in got["tabs"].values() for _, _, name in views), label
    # the score's gradient has a view of its own: neither data points nor A arrows in it
    score_entities = read_back(tmp_path / "score.rrd")
    assert {e for e in score_entities if e.startswith("/gradient_view/")} >= {
        "/gradient_view/scored_cycle",
        "/gradient_view/gradient",
        "/gradient_view/next_gait",
    }
    assert not any(e.startswith("/gradient_view/") and ("data" in e or "connection" in e) for e in score_entities)


def test_phase_quantities_also_on_time(tmp_path: Path, fitted, swimmer3: Swimmer) -> None:
    model, table = fitted
    target = tmp_path / "model.rrd"
    recording.record_model(model, table, target, swimmer=swimmer3)
    got = read_back(target)
    on_time = got["/connection/A/x/trial_0"]
    assert on_time["timelines"] == {"time", "sample"}
    rows = np.array(on_time["columns"]["sample"])
    values = np.array(on_time["columns"]["Scalars:scalars"])
    # each sample carries A at its own phase, rounded to the whole degree of the phase timeline
    degrees = np.round(np.degrees(np.mod(model.phase_[rows], 2 * np.pi))) % 360
    expected = model.coefficients(np.radians(degrees)).A[:, 0]
    np.testing.assert_allclose(values, expected, rtol=1e-6, atol=1e-9)
    assert on_time["rows"] == len(rows) <= recording.MAX_PHASED_ROWS


def test_score_text_for_a_person() -> None:
    score = {
        "verdict": "not optimal: the gradient is significant",
        "verdict_kind": "not_optimal",
        "direction": "x",
        "cost": {"kind": "swimmer", "dim": 2, "links": 3, "drag_ratio": 2.0},
        "efficiency": 0.0123456789,
        "efficiency_ci": [0.0101010101, 0.0145454545],
        "efficiency_source": "recording",
        "level": 0.95,
        "headroom": 0.00212345,
        "headroom_ci": [0.001, 0.0031],
        "gradient_norm": 1.23456,
        "p_value": 0.001,
        "Z": 9.4321,
        "threshold": 9.5,
        "step": 0.123456,
        "next_params": [0.0],
        "next_efficiency": 0.0145678,
        "warnings": ["phase runs backwards in 3.6% of samples (reversals)"],
    }
    text = recording.score_text(score)
    assert "0.0123 (95 % interval 0.0101 to 0.0145)" in text  # 3 significant digits, interval named
    assert "0.0123456789" not in text and "{" not in text  # no raw floats, no raw dicts
    assert "3-link viscous swimmer" in text and "Headroom" in text and "0.00212" in text
    assert "Not optimal" in text and "Next gait to try" in text and "0.0146" in text
    assert "noise standard deviations" in text  # Z explained
    assert "- phase runs backwards in 3.6% of samples (reversals)" in text
    # no proposal (the next gait would not gain): said so, not left out silently
    assert "none proposed" in recording.score_text({**score, "next_params": None})
    assert recording.cost_in_words({"kind": "measured"}).startswith("the metric fitted from the recording's power")


def test_robust_arrow_scale() -> None:
    rng = np.random.default_rng(0)
    field = rng.standard_normal((48, 2))
    field[0] *= 1e4  # one outlier (as the gradient at phi = 0)
    scaled = recording.robust_scale(field, 1.0)
    lengths = np.linalg.norm(scaled, axis=1)
    assert np.quantile(lengths[1:], 0.5) > 0.3  # the others are not shrunk to dots by the outlier
    assert lengths.max() == pytest.approx(2.0)  # the outlier is clipped to twice the drawn length
    np.testing.assert_allclose(
        np.quantile(np.linalg.norm(field, axis=1), 0.9) * lengths[1] / np.linalg.norm(field[1]), 1.0, rtol=1e-9
    )  # the 90th percentile of the lengths is drawn at length 1
    cos = np.sum(scaled * field, axis=1) / (lengths * np.linalg.norm(field, axis=1))
    np.testing.assert_allclose(cos, 1.0)  # directions kept
    assert np.all(recording.robust_scale(np.zeros((3, 2)), 1.0) == 0)


def test_worm_channels_and_phase_flags(tmp_path: Path) -> None:
    from gaitlab.phase import Phaser

    worm = read_table(REPO / "datasets" / "celegans_N2_brown2013_eigenworms.parquet")
    assert recording.channel_names(worm)[:2] == ["a1 (eigenworm amplitude)", "a2 (eigenworm amplitude)"]
    picked = worm.select_shapes([2, 3])
    assert recording.channel_names(picked) == ["a3 (eigenworm amplitude)", "a4 (eigenworm amplitude)"]
    assert recording.channel_names(picked.select_shapes([1])) == ["a4 (eigenworm amplitude)"]
    bare = from_frame(worm.data.iloc[:2000], metadata={"source": "recording"})
    assert recording.channel_names(bare)[0] == "r0 (shape units)"

    table = worm.select_shapes([0, 1])
    table = from_frame(table.data.iloc[:6000], metadata=dict(table.metadata))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        phaser = Phaser().fit(table)
    phase = phaser.transform(table)
    target = tmp_path / "worm.rrd"
    recording.record_table(table, target, phase=phase, phaser=phaser)
    got = read_back(target)
    flags = phaser.diagnose(table)
    for kind, mask in (("reversal", flags.reversal), ("pause", flags.pause)):
        entity = got.get(f"/phase/{kind}/trial_0")
        assert mask.any() and entity is not None, kind
        np.testing.assert_array_equal(entity["columns"]["sample"], np.flatnonzero(mask))
    reader = RrdReader(target)
    names = [
        c.to_record_batch().column("SeriesLines:names").to_pylist()[0]
        for c in reader.store().stream()
        if c.entity_path == "/shape/trial_0" and c.is_static
    ]
    assert names == [["a1 (eigenworm amplitude)", "a2 (eigenworm amplitude)"]]


def test_infinite_cot_is_noted_not_dropped(tmp_path: Path) -> None:
    result = _result(trials=4)
    result["history"][0]["cot"] = float("inf")
    target = tmp_path / "cot.rrd"
    recording.record_optimization(result, target)
    got = read_back(target)
    cot = np.array(got["/cot"]["columns"]["Scalars:scalars"])[:, 0]
    assert got["/cot"]["rows"] == 4 and np.isnan(cot[0]) and np.all(np.isfinite(cot[1:]))
    reader = RrdReader(target)
    (note,) = [
        c.to_record_batch().column("TextDocument:text").to_pylist()[0][0]
        for c in reader.store().stream()
        if c.entity_path == "/notes"
    ]
    assert "infinite at trial(s) 0" in note
    names = [n for views in layout(target)["tabs"].values() for _, _, n in views]
    assert any("∞ at trial 0" in n for n in names)
    # each gait curve is labelled (the legend of a 2D view)
    labels = {e for e in got if e.endswith("_label")}
    assert labels == {"/gait/start_label", "/gait/optimum_label", "/gait/commanded_label", "/gait/proposed_next_label"}


def test_long_series_show_a_stated_window_of_cycles(tmp_path: Path, fitted) -> None:
    _, table = fitted  # 20 cycles of the simulator at 1 rad/s: period 2 pi s
    expected = recording.WINDOW_CYCLES * 2 * np.pi
    for phase in (None, table.true_phase()):  # from the shapes' spectrum, or from the phase
        window, title = recording._window(table, phase)
        assert window == pytest.approx(expected, rel=0.01)
        assert f"{recording.WINDOW_CYCLES} cycles from the cursor" in title
    target = tmp_path / "long.rrd"
    recording.record_table(table, target)
    (axis,) = [e["TimeAxis:view_range"] for p, e in read_blueprint(target).items() if p.endswith("/TimeAxis")]
    assert (axis["end"] - axis["start"]) / 1e9 == pytest.approx(expected, rel=0.01)
    short = from_frame(table.data.iloc[:600])  # 6 cycles: shown whole
    assert recording._window(short, None) == (None, "whole recording")
