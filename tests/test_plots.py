"""PNG plots: written atomically, the expected size, not blank; bad input -> ValueError."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from matplotlib.image import imread  # noqa: E402

from gaitlab import gaits, plots  # noqa: E402
from gaitlab.simulate import simulate  # noqa: E402
from gaitlab.swimmer import Swimmer  # noqa: E402
from gaitlab.table import from_frame  # noqa: E402


def _check_png(path: Path, width: int, height: int) -> np.ndarray:
    assert sorted(p.name for p in path.parent.iterdir()) == [path.name]  # no temp file left behind
    image = imread(path)
    assert image.shape[:2] == (height, width)
    rgb = image[..., :3]
    ink = np.any(rgb < 0.9, axis=-1).mean()  # share of pixels that are not (near) white
    assert 0.01 < ink < 0.9
    assert rgb.std() > 0.05
    return rgb


def _result(trials: int = 6) -> dict:
    param, p0 = gaits.parse_gait_spec("pair:0,1", 2)
    rng = np.random.default_rng(1)
    params = np.asarray(p0, dtype=float) + 0.05 * np.cumsum(rng.standard_normal((trials, param.n_params)), axis=0)
    history = [{"iteration": i, "params": params[i].tolist(), "cot": 10.0 + i} for i in range(trials)]
    return {
        "parameterization": param.to_dict(),
        "history": history,
        "final": {"params": params[-1].tolist()},
        "optimum": {"params": (params[-1] * 1.1).tolist(), "efficiency": 0.1},
    }


def test_optimization_plot(tmp_path: Path) -> None:
    target = tmp_path / "opt.png"
    plots.optimization_plot(_result(), target, swimmer=Swimmer(3))
    rgb = _check_png(target, 700, 500)
    orange = (np.abs(rgb[..., 0] - 1.0) < 0.1) & (np.abs(rgb[..., 1] - 0.5) < 0.1) & (rgb[..., 2] < 0.2)
    assert orange.sum() > 20  # the true-model optimum's star is drawn


def test_optimization_plot_needs_costs_or_swimmer(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="swimmer"):
        plots.optimization_plot(_result(), tmp_path / "x.png")
    with pytest.raises(ValueError, match="direction"):
        plots.optimization_plot(_result(), tmp_path / "x.png", swimmer=Swimmer(3), direction="z")
    assert not any(tmp_path.iterdir())


def test_study_plot(tmp_path: Path) -> None:
    k = 8
    cost = 1.0 + 0.1 * np.arange(k)
    group = {
        "runs": 3,
        "mean_cost": cost.tolist(),
        "mean_displacement": (0.02 * np.arange(k)).tolist(),
        "covariance": np.tile(np.diag([1e-3, 1e-5]), (k, 1, 1)).tolist(),
    }
    target = tmp_path / "study.png"
    study = {
        "study": "noise",
        "summary": {"noise 1": group, "noise 2": group},
        "optima": {"9/pair:1,6": {"links": 9, "start": "pair:1,6", "efficiency": 0.05}},
    }
    plots.study_plot(study, target)
    _check_png(target, 750, 550)
    with pytest.raises(ValueError, match="summary"):
        plots.study_plot({"runs": []}, tmp_path / "bad.png")
    with pytest.raises(ValueError, match="mean_cost"):
        plots.study_plot({"summary": {"g": {"runs": 1}}}, tmp_path / "bad.png")


def test_accuracy_plot(tmp_path: Path) -> None:
    noise = [0.5, 1, 2, 4]
    entry = {"noise": noise, "rms": {"data_driven": [1, 2, 3, 4], "analytic": [1, 3, 5, 9], "template": [9, 9, 9, 9]}}
    target = tmp_path / "accuracy.png"
    with_spread = {**entry, "rms_std": {"data_driven": [0.1, 0.2, 0.3, 0.4]}}
    plots.accuracy_plot({"links": {"3": entry, "9": with_spread}}, target)
    _check_png(target, 900, 400)
    bad = {"links": {"3": {"noise": noise, "rms": {"data_driven": [1, 2]}}}}
    with pytest.raises(ValueError, match="data_driven"):
        plots.accuracy_plot(bad, tmp_path / "bad.png")
    with pytest.raises(ValueError, match="links"):
        plots.accuracy_plot({}, tmp_path / "bad.png")


def test_phase_portrait(tmp_path: Path) -> None:
    param, p = gaits.parse_gait_spec("circle:1.0", 2)
    table = from_frame(simulate(Swimmer(3), gaits.Gait(param, p), cycles=3, seed=2, samples_per_cycle=60))
    target = tmp_path / "portrait.png"
    plots.phase_portrait(table, target, phase=table.true_phase())
    _check_png(target, 1100, 480)
    with pytest.raises(ValueError, match="phase"):
        plots.phase_portrait(table, tmp_path / "bad.png", phase=np.zeros(5))


def test_optimization_plot_of_a_real_run(tmp_path: Path) -> None:
    import warnings

    from gaitlab.studies.simulated import run_simulated_optimization

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = run_simulated_optimization(3, "pair:0,1", iterations=3, cycles=10, seed=0, optimum=False).to_dict()
    target = tmp_path / "run.png"
    plots.optimization_plot(result, target)  # cost and displacement come from the history
    _check_png(target, 700, 500)
