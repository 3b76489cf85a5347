"""Tests of gaitlab.studies.simulated: the simulated optimization loop, resumable from its state file."""

from __future__ import annotations

import numpy as np
import pytest

from gaitlab import gaits
from gaitlab.constants import NOISE_FREE_SAMPLES
from gaitlab.efficiency import cycle_phases
from gaitlab.optimize import GaitOptimizer
from gaitlab.studies.simulated import run_simulated_optimization
from gaitlab.swimmer import Swimmer


@pytest.fixture(scope="module")
def three():
    return Swimmer(3)


@pytest.mark.slow
def test_optimizer_state_round_trips_and_resumes(tmp_path):
    state = tmp_path / "state.json"
    kw = {
        "links": 3,
        "start": "pair:0,1",
        "iterations": 4,
        "cycles": 10,
        "seed": 5,
        "noise_scale": 1.0,
        "step": "trust",
        "cost": "swimmer",
        "optimum": False,
    }
    whole = run_simulated_optimization(**kw)

    class Kill(Exception):
        pass

    def die(entry):
        if entry["iteration"] == 1:
            raise Kill

    with pytest.raises(Kill):
        run_simulated_optimization(**kw, state_path=state, progress=die)
    saved = GaitOptimizer.load(state)
    assert saved.iteration == 2 and len(saved.history) == 2
    assert GaitOptimizer.from_json(saved.to_json()).to_json() == saved.to_json()
    resumed = run_simulated_optimization(**kw, state_path=state)
    assert resumed.final == whole.final
    assert [h["params"] for h in resumed.history] == [h["params"] for h in whole.history]
    assert [h["true_efficiency"] for h in resumed.history] == [h["true_efficiency"] for h in whole.history]


@pytest.mark.slow
def test_three_link_optimization_reaches_the_ceiling(three):
    result = run_simulated_optimization(
        3, "pair:0,1", iterations=6, cycles=30, seed=0, cost="swimmer", step="trust"
    ).to_dict()
    history = result["history"]
    assert len(history) == 6 and set(history[0]) >= {
        "iteration",
        "params",
        "true_efficiency",
        "measured_efficiency",
        "predicted_efficiency",
        "cot",
        "step",
        "Z",
    }
    par, _ = gaits.parse_gait_spec("pair:0,1", 2)
    # true_efficiency is the noise-free evaluation of the commanded gait
    p5 = np.array(history[5]["params"])
    assert history[5]["true_efficiency"] == pytest.approx(
        float(three.evaluate_cycle(par.shapes(p5, cycle_phases(NOISE_FREE_SAMPLES))).efficiency)
    )
    assert result["final"]["true_efficiency"] >= 0.9 * result["optimum"]["efficiency"]
    assert result["optimum"]["efficiency"] > 0.1


def test_simulated_loop_on_a_modified_body_is_judged_by_that_body():
    """With departures the loop simulates the modified body and its true efficiency is that body's own
    noise-free efficiency of the commanded gait (not the ideal swimmer's); the settings record them."""
    from gaitlab.bodies import Body, Departures

    dep = Departures(drag_exponent=3.0, lag_cycles=0.1)
    result = run_simulated_optimization(
        3, "pair:0,1", iterations=2, cycles=6, seed=1, cost="swimmer", optimum=False, samples=64, departures=dep
    ).to_dict()
    assert result["settings"]["departures"] == dep.to_dict()
    par = gaits.parameterization_from_dict(result["parameterization"])
    body, phi = Body(Swimmer(3), dep), cycle_phases(64)
    for entry in result["history"]:
        shapes = par.shapes(np.asarray(entry["params"]), phi)
        truth = body.evaluate_cycle(shapes)
        assert entry["true_efficiency"] == pytest.approx(float(truth.efficiency), rel=1e-12, abs=1e-15)
        assert entry["cost"] == pytest.approx(float(truth.cost), rel=1e-12)
        assert entry["cost"] != pytest.approx(float(Swimmer(3).evaluate_cycle(shapes).cost), rel=1e-2)


def test_simulated_loop_records_its_trials_through_the_tracker():
    """shape_noise / pose_noise reach every trial's recording (the measured efficiency changes) but not the
    body: the commanded start gait's true efficiency is the clean run's to the last bit."""
    kw = dict(iterations=1, cycles=12, seed=2, cost="swimmer", optimum=False, samples=64, samples_per_cycle=30)
    clean = run_simulated_optimization(3, "pair:0,1", **kw).to_dict()
    tracked = run_simulated_optimization(3, "pair:0,1", shape_noise=0.03, pose_noise=(0.003, 0.003, 0.03), **kw)
    first, first_clean = tracked.to_dict()["history"][0], clean["history"][0]
    assert first["params"] == first_clean["params"]
    assert first["true_efficiency"] == first_clean["true_efficiency"]
    assert first["measured_efficiency"] != pytest.approx(first_clean["measured_efficiency"], rel=1e-6)
