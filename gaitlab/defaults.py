"""The optimizer's defaults, read by the Python API (GaitOptimizer, run_simulated_optimization, the step
rules), the ``gaitlab`` command and the REST service, so the three agree.

- Step rule: the trust region (``TrustRegionStep``): in the benchmarks it reaches the ceiling that the paper's
  fixed-Z rule overshoots and oscillates around (benchmarks/RESULTS.md, ## Optimize).
- Cost: an optimizer fed recorded trials (``GaitOptimizer``, a REST ask/tell session) fits the metric from
  each trial's power column ("measured"): a recording's own cost, no hypothesis assumed. A recording without
  power must name a hypothesis. The simulator loop (``run_simulated_optimization``, ``gaitlab optimize``, a
  REST session with ``simulate: true``) optimizes the swimmer's viscous power ("swimmer"): the simulator's
  true cost, named as a hypothesis (cheaper: the measured cost's M(r) fit, metric.ShapeMetricRegression, is
  about 4x the CPU of a 9-link trial's fit; both reach about 0.96 of the 9-link optimum).
- The measured cost's speed exponent k is fitted per trial (``power_exponent=None``, gaitlab.exponent).
- The body lag (gaitlab.lag) is not modelled unless asked for (``body_lag=None``, "off"). "auto" estimates it
  per trial, uses it when significant (pooled over a loop's trials) and otherwise fits exactly the lag-free
  model; it raises a lagging body's loop from 0.78 to 0.99 of its optimum at 3 links and from 0.09 to 0.96 at
  9. It is not the default because its significance test is not calibrated: it found a lag in 1 of 36
  lag-free 3-link recordings at 200 samples per cycle (estimate / se spread 1.6 x a unit normal's) and in 1
  of 2 at 100 samples per cycle (0.029 +- 0.008 cycle; the connection's error then 0.30 against 0.02), and a
  false lag costs far more than the estimate's CPU (benchmarks/RESULTS.md, ## Beyond the ideal swimmer).
- The loop keeps the best gait so far by a lower confidence bound and holds it once converged (gaitlab.loop).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from gaitlab.constants import NOISE_FREE_SAMPLES, STEP_THRESHOLD, STEP_TOLERANCE

OnConvergence = Literal["hold", "explore"]  # what a converged loop does (gaitlab.optimize.GaitOptimizer)


@dataclass(frozen=True)
class OptimizerDefaults:
    """Default settings of the gait optimizer (see the module docstring for the choices)."""

    step: str = "trust"
    cost: str = "measured"
    simulated_cost: str = "swimmer"
    direction: str = "x"
    samples: int = NOISE_FREE_SAMPLES
    threshold: float = STEP_THRESHOLD
    tolerance: float = STEP_TOLERANCE
    radius_bounds: tuple[float, float] = (1.0, 200.0)
    line_search_points: int = 8
    inner_iterations: int = 20
    channel_fraction: float = 0.25
    power_exponent: float | None = None  # degree k of the power in the shape velocity; None = fitted per trial
    body_lag: float | Literal["auto", "fit"] | None = None  # LocalModel's body lag (gaitlab.lag): None off, "auto",
    # "fit", a time constant in cycles
    best_z: float = 1.0  # best so far: the gait whose efficiency's lower bound m - best_z * se is largest
    convergence_patience: int = 3  # trials at the radius floor without a significant gain before converged
    convergence_z: float = 2.0  # a gain is significant beyond convergence_z combined standard errors
    on_convergence: OnConvergence = "hold"  # "hold": command the best gait from then on; "explore": keep stepping
    exploration: dict[str, float] | None = None  # ask()'s designed exploration: {"amplitude", "correlation_cycles"}


DEFAULTS = OptimizerDefaults()
