"""Tests of gaitlab.score: the observed cycle's Fourier parameters, the block bootstrap, and the verdicts
on simulated trials of the true-model optimum (stationary) and of a circle (not)."""

from __future__ import annotations

import numpy as np
import pytest

from gaitlab import gaits
from gaitlab import efficiency as opt
from gaitlab.model import LocalModel
from gaitlab.gaits import cycle_parameterization
from gaitlab.score import block_indices, score_gait
from gaitlab.simulate import simulate
from gaitlab.swimmer import Swimmer
from gaitlab.table import from_frame


@pytest.fixture(scope="module")
def swimmer():
    return Swimmer(3)


@pytest.fixture(scope="module")
def optimum():
    par, p0 = gaits.parse_gait_spec("pair:0,1", 2)
    p, gamma = opt.true_optimum(Swimmer(3), par, p0, samples=128)
    return par, p, gamma


def _trial(swimmer, par, p, seed, cycles=30):
    return from_frame(simulate(swimmer, gaits.Gait(par, p), cycles, seed=seed))


def test_cycle_fourier_params_reproduce_the_fitted_cycle(swimmer):
    par, p = gaits.circle(0.9)
    table = _trial(swimmer, par, p, seed=1, cycles=12)
    model = LocalModel(cost="swimmer").fit(table)
    fpar, fp = cycle_parameterization(model.cycle_.coefficients_)
    phi = np.linspace(0, 2 * np.pi, 50)
    np.testing.assert_allclose(fpar.shapes(fp, phi), model.cycle_.shape(phi), atol=1e-12)


def test_block_indices_are_runs_of_consecutive_cycles():
    rng = np.random.default_rng(0)
    idx = block_indices(rng, 30, 4, 500)
    assert idx.shape == (500, 30) and idx.min() >= 0 and idx.max() <= 29
    runs = idx[:, :28].reshape(500, 7, 4)
    assert np.all(np.diff(runs, axis=-1) == 1)
    # every cycle is drawn about equally often away from the ends
    counts = np.bincount(idx.ravel(), minlength=30)
    assert counts[5:25].min() > 0.8 * counts[5:25].mean()


def test_verdicts_optimum_versus_circle(swimmer, optimum):
    par, p, _ = optimum
    stationary = [score_gait(_trial(swimmer, par, p, seed), "swimmer", refits=20, bootstrap=100, seed=seed)
                  for seed in range(3)]
    assert sum(r["stationary"] for r in stationary) >= 2
    assert all("consistent with optimal" in r["verdict"] for r in stationary if r["stationary"])

    cpar, cp = gaits.circle(0.6)
    circles = [score_gait(_trial(swimmer, cpar, cp, seed), "swimmer", refits=20, bootstrap=100, seed=seed)
               for seed in range(2)]
    for r in circles:
        assert not r["stationary"] and r["verdict"].startswith("not optimal") and r["p_value"] < 0.05
        # the proposed change improves the true (noise-free) efficiency of the observed cycle
        fpar = gaits.parameterization_from_dict(r["parameterization"])
        before, after = opt.efficiency(swimmer, fpar, np.array([r["params"], r["next_params"]]))
        assert after > before
        truth = opt.efficiency_and_gradient(swimmer, fpar, np.array(r["params"]))
        g = np.array(r["gradient"])
        assert g @ truth.gradient / np.linalg.norm(g) / np.linalg.norm(truth.gradient) > 0.9
        assert abs(r["Z"] / 9.5 - 1) <= 0.05
    # the circle's gradient is far larger, relative to its noise, than the optimum's
    assert min(r["t2"] for r in circles) > 10 * max(r["t2"] for r in stationary)


def test_efficiency_interval_covers_the_long_run_efficiency(swimmer):
    cpar, cp = gaits.circle(0.8)
    long = _trial(swimmer, cpar, cp, seed=99, cycles=600)
    truth = opt.measured_cycles(long, long.true_phase()).efficiency
    covered = 0
    for seed in range(10):
        r = score_gait(_trial(swimmer, cpar, cp, seed, cycles=20), "swimmer", refits=10, bootstrap=200, seed=seed)
        lo, hi = r["efficiency_ci"]
        covered += lo <= truth <= hi
        assert r["efficiency_source"] == "recording" and lo < r["efficiency"] < hi
    assert covered >= 8  # nominal 95 %: P(covered <= 7) is about 1 %


def test_score_rejects_bad_settings(swimmer):
    cpar, cp = gaits.circle(0.8)
    table = _trial(swimmer, cpar, cp, seed=0, cycles=10)
    with pytest.raises(ValueError, match="refits"):
        score_gait(table, "swimmer", refits=3)
    with pytest.raises(ValueError, match="level"):
        score_gait(table, "swimmer", level=1.5)
