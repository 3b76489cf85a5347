"""Tests of gaitlab.optimize: the ask/tell optimizer's argument checks."""

from __future__ import annotations

import json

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
    state["settings"] = {"step": "paper", "direction": "x", "threshold": 7.0, "tolerance": 0.05, "samples": 256,
                         "radius_bounds": [1.0, 200.0], "model_options": {}, "line_search_points": 8,
                         "inner_iterations": 20, "channel_fraction": 0.25}
    old = opt.GaitOptimizer.from_json(json.dumps(state))
    assert old.step == PaperStep(threshold=7.0, tolerance=0.05) and old.samples == 256
