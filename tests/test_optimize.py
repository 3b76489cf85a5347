"""Tests of gaitlab.optimize: the ask/tell optimizer's argument checks."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gaitlab import efficiency, gaits
from gaitlab import optimize as opt
from gaitlab.steps import PaperStep, TrustRegionStep
from gaitlab.swimmer import Swimmer


def test_bad_arguments_raise_value_errors():
    par, p0 = gaits.parse_gait_spec("pair:0,1", 2)
    with pytest.raises(ValueError, match="step"):
        opt.GaitOptimizer(par, p0, step="newton")
    with pytest.raises(ValueError, match="p0"):
        opt.GaitOptimizer(par, p0[:-1])
    with pytest.raises(ValueError, match="direction"):
        efficiency.efficiency_and_gradient(Swimmer(3), par, p0 + 0.1, direction="z")
    with pytest.raises(ValueError, match="state"):
        opt.GaitOptimizer.from_json("{}")


def test_step_rules_by_shorthand_and_object_and_state_versions():
    par, p0 = gaits.parse_gait_spec("pair:0,1", 2)
    rule = TrustRegionStep(threshold=4.0, inner_iterations=0)
    optimizer = opt.GaitOptimizer(par, p0, step=rule, cost="swimmer")
    assert optimizer.step is rule and optimizer.radius == 4.0
    assert isinstance(opt.GaitOptimizer(par, p0, step="paper").step, PaperStep)
    restored = opt.GaitOptimizer.from_json(optimizer.to_json())
    assert restored.step == rule and restored.to_json() == optimizer.to_json()
    # a version-1 state (flat settings of both rules, as saved before the step rules were objects) still loads
    state = json.loads(optimizer.to_json())
    state["version"] = 1
    state["settings"] = {
        "step": "paper",
        "direction": "x",
        "threshold": 7.0,
        "tolerance": 0.05,
        "samples": 256,
        "radius_bounds": [1.0, 200.0],
        "model_options": {},
        "line_search_points": 8,
        "inner_iterations": 20,
        "channel_fraction": 0.25,
    }
    old = opt.GaitOptimizer.from_json(json.dumps(state))
    assert old.step == PaperStep(threshold=7.0, tolerance=0.05) and old.samples == 256


def test_loop_settings_are_checked_and_round_trip():
    from gaitlab.defaults import DEFAULTS

    par, p0 = gaits.parse_gait_spec("pair:0,1", 2)
    default = opt.GaitOptimizer(par, p0)
    assert (
        default.step.name,
        default.cost,
        default.power_exponent,
        default.best_z,
        default.convergence_patience,
        default.convergence_z,
        default.on_convergence,
        default.exploration,
    ) == (
        DEFAULTS.step,
        DEFAULTS.cost,
        DEFAULTS.power_exponent,
        DEFAULTS.best_z,
        DEFAULTS.convergence_patience,
        DEFAULTS.convergence_z,
        DEFAULTS.on_convergence,
        DEFAULTS.exploration,
    )
    for bad, match in [
        ({"power_exponent": 0.5}, "power_exponent"),
        ({"best_z": -1}, "best_z"),
        ({"convergence_patience": 0}, "convergence_patience"),
        ({"convergence_z": "2"}, "convergence_z"),
        ({"on_convergence": "stop"}, "on_convergence"),
        ({"exploration": {"amplitude": 0.1}}, "exploration"),
    ]:
        with pytest.raises(ValueError, match=match):
            opt.GaitOptimizer(par, p0, **bad)
    custom = opt.GaitOptimizer(
        par,
        p0,
        cost="swimmer",
        power_exponent=3.0,
        best_z=0.5,
        convergence_patience=4,
        on_convergence="explore",
        exploration={"amplitude": 0.05, "correlation_cycles": 1.0},
    )
    restored = opt.GaitOptimizer.from_json(custom.to_json())
    assert restored.to_json() == custom.to_json() and restored.exploration == custom.exploration
    gait = custom.ask()
    assert np.allclose(gait.nominal.params, p0) and gait.correlation_cycles == 1.0


def test_tell_measures_in_the_hypothesis_cost_and_holds_the_best_gait_once_converged():
    from gaitlab.efficiency import measured_cycles
    from gaitlab.metric import IdentityCost
    from gaitlab.simulate import simulate
    from gaitlab.table import from_frame

    par, p0 = gaits.parse_gait_spec("circle:0.8", 2)
    # the radius can neither grow nor shrink (floor = threshold) and its steps are tiny (Z = 0.01), so no gain
    # is significant at convergence_z = 9: the loop converges after convergence_patience + 1 = 2 trials and
    # then holds the best gait
    rule = TrustRegionStep(threshold=0.01, radius_bounds=(0.01, 0.01), inner_iterations=0)
    optimizer = opt.GaitOptimizer(par, p0, step=rule, cost="identity", convergence_patience=1, convergence_z=9.0)
    reports = []
    for i in range(3):
        frame = simulate(Swimmer(3), optimizer.ask(), 12, seed=i)
        reports.append(optimizer.tell(frame).to_dict())
    table = from_frame(frame)
    model = optimizer.fit_model(table)
    identity = measured_cycles(table, model.phase_, "x", IdentityCost(2), source="cost")
    assert reports[-1]["measured_efficiency"] == pytest.approx(identity.efficiency)
    assert "hypothesis" in reports[-1]["measured_cost"]
    assert [r["converged"] for r in reports] == [False, True, True]
    assert [r["action"] for r in reports] == ["step", "hold", "hold"]
    best = optimizer.best()
    assert np.allclose(optimizer.params, best.params)  # ask() commands the best gait
    final = optimizer.final()
    assert final["best"]["params"] == best.params and final["proposal"] == reports[-1]["proposal"]


def test_the_loop_model_keeps_the_gradient_direction_on_a_tracked_recording():
    """On a tracked trial (0.03 rad at 30 samples per cycle) the optimizer's model detects the noise and
    corrects for it (LocalModel's shape_noise="auto"), and its efficiency gradient points along the swimmer's
    true gradient (the step needs the direction); least squares is honoured when named."""
    from gaitlab.simulate import simulate
    from gaitlab.table import from_frame

    swimmer = Swimmer(3)
    par, p0 = gaits.parse_gait_spec("pair:0,1", 2)
    truth = efficiency.efficiency_and_gradient(swimmer, par, p0, "x", 256).gradient
    for seed in (0, 1):
        frame = simulate(
            swimmer,
            gaits.Gait(par, p0),
            30,
            seed=seed,
            samples_per_cycle=30,
            shape_noise=0.03,
            pose_noise=(0.003, 0.003, 0.03),
        )
        table = from_frame(frame)
        model = opt.GaitOptimizer(par, p0, cost="swimmer").fit_model(table)
        assert model.shape_noise_ is not None and 0.025 < float(np.mean(model.shape_noise_)) < 0.035
        field = efficiency.ModelField(model, efficiency.align_phase(model, par, p0))
        g = efficiency.efficiency_and_gradient(field, par, p0, "x", 256).gradient
        assert g @ truth / np.linalg.norm(g) / np.linalg.norm(truth) > 0.5  # a random direction: about 0.1
        named = opt.GaitOptimizer(par, p0, cost="swimmer", model_options={"shape_noise": None}).fit_model(table)
        assert named.shape_noise_ is None
