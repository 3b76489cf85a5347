"""Named constants shared by the pipeline (one definition each; docs/ARCHITECTURE.md, Conventions)."""

from __future__ import annotations

import numpy as np

from gaitlab.errors import InputError

#: One cycle of phase, in radians.
TWO_PI = 2.0 * np.pi

#: Body-frame components of an SE(2) displacement or body velocity, in (x, y, theta) order.
DIRECTIONS = {"x": 0, "y": 1, "theta": 2}

#: Segments K of the closed sampling phi_k = 2 pi k / K at which a gait's noise-free efficiency, its
#: gradient and the step metric are evaluated (midpoint rule, error O(K^-2)).
NOISE_FREE_SAMPLES = 256

#: The paper's step threshold Z(alpha) = 9.5 (sec. 7.2, eq. 22) and the relative tolerance of its bisection.
STEP_THRESHOLD = 9.5
STEP_TOLERANCE = 0.05


def direction_index(direction: str) -> int:
    """Index of a direction name ("x", "y" or "theta") in a displacement (ValueError otherwise)."""
    if direction not in DIRECTIONS:
        raise InputError(f"direction must be one of {tuple(DIRECTIONS)}; got {direction!r}")
    return DIRECTIONS[direction]


def cost_of_transport(gamma: float) -> float:
    """Cost of transport COT = cost / displacement = 1 / gamma along the direction of interest (negative for
    a gait that moves backwards); infinite where the gait makes no net progress (|gamma| <= 1e-12)."""
    return 1.0 / gamma if abs(gamma) > 1e-12 else float("inf")
