"""gaitlab: data-driven geometric gait analysis (Bittner, Hatton & Revzen, Nonlinear Dynamics 2018).

Modules in pipeline order, one concern each: constants and fourier (shared definitions, the one Fourier
basis), se2 (the plane's rigid motions), swimmer (the N-link viscous swimmer), bodies (the simulator's
departures from the ideal swimmer, each with its true cycle evaluation), power (power to cost rate, how
negative work counts), gaits (gait parameterizations), simulate (the noisy oscillator of eq. 18), table
(trajectory tables), phase (the Phaser estimator, cutting phase into cycles), cycle (the limit cycle),
connection and metric (the per-phase regressions of eq. 12-14), model (LocalModel), efficiency (efficiency
and its exact gradient, measured cycles), steps (step rules of eq. 22), optimize (the ask/tell optimizer),
score (scoring a recorded gait), studies (the paper's studies: simulated, experiments, baselines,
accuracy), recording and plots (Rerun and PNG output), analysis (the fit summary), cli (the ``gaitlab``
command).
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("gaitlab")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0+unknown"
