"""gaitlab: data-driven geometric gait analysis (Bittner, Hatton & Revzen, Nonlinear Dynamics 2018).

Modules, one concern each: se2 (the plane's rigid motions), swimmer (the N-link viscous swimmer), gaits
(gait parameterizations), simulate (the noisy oscillator of eq. 18), table (trajectory tables), phase
(the Phaser estimator), cycle (the limit cycle), connection and metric (the per-phase regressions of
eq. 12-14), model (LocalModel), optimize and score (efficiency gradients, steps, the optimizer, scoring a
recorded gait), experiments and baselines (the paper's studies), recording and plots (Rerun and PNG
output), analysis (the fit summary), cli (the ``gaitlab`` command).
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("gaitlab")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0+unknown"
