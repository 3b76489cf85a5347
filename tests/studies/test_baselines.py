"""Model-free baselines: they climb a known concave objective, and they measure trials as the swimmer's truth."""

from __future__ import annotations

import numpy as np
import pytest

from gaitlab.gaits import parse_gait_spec
from gaitlab.studies.baselines import DEFAULTS, TrialEvaluator, cma_es, run_baseline, spsa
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
    assert result["settings"] == {"method": "spsa-fourier", **DEFAULTS["spsa-fourier"]}  # the studies' gains
    with pytest.raises(ValueError, match="unknown baseline"):
        run_baseline("random-search", 3, "pair:0,1", 5, 8, 1)


def test_recommendations_move_only_after_whole_generations_and_pairs():
    calls = []

    def counted(p):
        calls.append(np.asarray(p).copy())
        return concave(p)

    recommended = cma_es(counted, np.zeros(4), budget=30, seed=0)
    assert len(calls) == 30  # population 6 x 5 generations: the whole budget is measured
    for generation in range(5):  # within a generation the mean (the recommendation) stays put
        block = recommended[6 * generation : 6 * generation + 5]
        assert all(np.array_equal(block[0], r) for r in block)
    assert not np.array_equal(recommended[4], recommended[5])
    calls.clear()
    recommended = spsa(counted, np.zeros(4), budget=7, seed=0)
    assert len(calls) == 6 and len(recommended) == 7
    assert np.array_equal(recommended[0], np.zeros(4))  # after the first trial of a pair nothing has moved


def test_run_baseline_history_starts_at_the_start_gait_and_counts_trials():
    stamps = []
    result = run_baseline(
        "cma", 3, "pair:0,1", iterations=8, cycles=6, seed=2, on_trial=lambda: stamps.append(1), sigma0=0.05
    )
    _, p0 = parse_gait_spec("pair:0,1", 2)
    assert np.allclose(result["history"][0]["params"], p0)  # entry k: recommended after k trials
    assert len(result["history"]) == 8 and result["trials"] == len(stamps) == 8
    assert result["settings"] == {"method": "cma", "sigma0": 0.05}
    with pytest.raises(ValueError, match="no setting"):
        run_baseline("spsa", 3, "pair:0,1", 4, 6, 0, sigma0=0.1)
