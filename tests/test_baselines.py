"""Model-free baselines: they climb a known concave objective, and they measure trials as the swimmer's truth."""

from __future__ import annotations

import numpy as np
import pytest

from gaitlab.baselines import TrialEvaluator, cma_es, run_baseline, spsa
from gaitlab.gaits import parse_gait_spec
from gaitlab.swimmer import Swimmer

OPTIMUM = np.array([0.3, -0.2, 0.5, 0.1])


def concave(p: np.ndarray) -> float:
    return 1.0 - float(np.sum((np.asarray(p) - OPTIMUM) ** 2))


@pytest.mark.parametrize("search", [cma_es, spsa])
def test_search_climbs_a_concave_objective(search):
    p0 = np.zeros(4)
    recommended = search(concave, p0, budget=200, seed=3)
    assert len(recommended) == 200
    assert concave(recommended[-1]) > concave(p0) + 0.9 * (1.0 - concave(p0))


def test_trial_measurement_matches_noise_free_truth():
    parameterization, p = parse_gait_spec("circle:1", 2)
    evaluate = TrialEvaluator(3, parameterization, cycles=4, seed=0, noise_scale=0.0)
    phi = np.linspace(0.0, 2.0 * np.pi, 2001)
    truth = Swimmer(3).evaluate_cycle(parameterization.shapes(p, phi))
    assert evaluate(p) == pytest.approx(float(truth.efficiency), rel=2e-3)
    assert evaluate.trials == 1


def test_baseline_result_layout_and_budget():
    result = run_baseline("spsa-fourier", 3, "pair:0,1", iterations=5, cycles=8, seed=1)
    assert result["parameterization"]["kind"] == "fourier"
    assert [h["iteration"] for h in result["history"]] == list(range(5))
    with pytest.raises(ValueError, match="unknown baseline"):
        run_baseline("random-search", 3, "pair:0,1", 5, 8, 1)
