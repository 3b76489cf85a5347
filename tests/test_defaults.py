"""The one defaults object is what the Python API, the CLI and the REST request schema use."""

import inspect

from gaitlab import gaits
from gaitlab.cli import build_parser
from gaitlab.defaults import DEFAULTS
from gaitlab.optimize import GaitOptimizer
from gaitlab.steps import TrustRegionStep
from gaitlab.studies.simulated import run_simulated_optimization


def test_python_api_cli_and_service_share_the_defaults():
    par, p0 = gaits.parse_gait_spec("pair:0,1", 2)
    optimizer = GaitOptimizer(par, p0)
    assert optimizer.step == TrustRegionStep() and optimizer.step.name == DEFAULTS.step
    assert optimizer.cost == DEFAULTS.cost and optimizer.samples == DEFAULTS.samples
    assert optimizer.radius == DEFAULTS.threshold
    assert TrustRegionStep().radius_bounds == DEFAULTS.radius_bounds
    simulated = inspect.signature(run_simulated_optimization).parameters
    assert simulated["step"].default == DEFAULTS.step and simulated["cost"].default == DEFAULTS.simulated_cost
    args = build_parser().parse_args(["optimize"])
    assert (args.step, args.cost) == (DEFAULTS.step, DEFAULTS.simulated_cost)
    # the body lag: one default for the model, the optimizer, the fit and score commands and the simulator loop
    from gaitlab.model import LocalModel

    assert LocalModel().body_lag == optimizer.body_lag == DEFAULTS.body_lag
    for command in (["optimize"], ["fit", "t.parquet"], ["score", "t.parquet"]):
        assert build_parser().parse_args(command).body_lag == DEFAULTS.body_lag, command
    assert build_parser().parse_args(["fit", "t.parquet", "--body-lag", "off"]).body_lag is None


def test_service_request_schema_reads_the_defaults():
    from service.schemas import OptimizationRequest

    request = OptimizationRequest()
    assert request.step == DEFAULTS.step and request.cost is None  # resolved per mode by the router
    assert request.body_lag == DEFAULTS.body_lag


def test_service_request_schema_has_every_optimizer_setting():
    from typing import get_args

    from gaitlab.steps import STEP_RULES
    from service.schemas import OptimizationRequest, StepShorthand

    fields = set(OptimizationRequest.model_fields)
    assert set(GaitOptimizer.SETTINGS) - {"model_options"} <= fields  # model_options: estimators, not JSON
    settings = OptimizationRequest(on_convergence="explore", samples=64).optimizer_settings()
    assert set(settings) == set(GaitOptimizer.SETTINGS) - {"model_options"} | {"step"}
    assert (settings["on_convergence"], settings["samples"]) == ("explore", 64)
    assert set(get_args(StepShorthand)) == set(STEP_RULES)
