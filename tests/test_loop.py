"""The loop's best-so-far and convergence rules on made-up histories (expectations computed by hand), and the
designed exploration's statistics against the Ornstein-Uhlenbeck process's closed forms."""

import numpy as np
import pytest

from gaitlab.gaits import Gait, parse_gait_spec
from gaitlab.loop import ExploringGait, best_so_far, converged, pooled_gaits


def trial(params, m, se, radius=1.0):
    return {"params": list(params), "measured_efficiency": m, "measured_se": se, "radius": radius}


LUCKY = [trial([0.0], 0.10, 0.01), trial([1.0], 0.15, 0.05), trial([2.0], 0.14, 0.005)]


def test_best_is_the_largest_lower_bound_not_the_largest_measurement():
    # bounds m - se: 0.09, 0.10, 0.135 -> gait [2]; by the raw measurement (z = 0) the lucky [1]
    best = best_so_far(LUCKY, z=1.0)
    assert best.params == [2.0] and best.trials == [2]
    assert best.bound == pytest.approx(0.135)
    assert best_so_far(LUCKY, z=0.0).params == [1.0]


def test_repeated_gaits_are_pooled_by_inverse_variance():
    history = LUCKY + [trial([1.0], 0.13, 0.05), trial([2.0], 0.12, 0.005)]
    pooled = {p: (m, se, idx) for p, m, se, idx in pooled_gaits(history)}
    m1, se1, idx1 = pooled[(1.0,)]
    assert (m1, se1, idx1) == (pytest.approx(0.14), pytest.approx(0.05 / np.sqrt(2)), [1, 3])
    m2, se2, idx2 = pooled[(2.0,)]
    assert (m2, se2, idx2) == (pytest.approx(0.13), pytest.approx(0.005 / np.sqrt(2)), [2, 4])
    best = best_so_far(history)  # bounds: [0] 0.09, [1] 0.10464, [2] 0.12646
    assert best.params == [2.0] and best.bound == pytest.approx(0.13 - 0.005 / np.sqrt(2))
    # unequal errors: weights 1/se^2 = 400 and 100 -> (400 * 0.2 + 100 * 0.1) / 500 = 0.18, se = 1/sqrt(500)
    m, se = pooled_gaits([trial([5.0], 0.2, 0.05), trial([5.0], 0.1, 0.1)])[0][1:3]
    assert m == pytest.approx(0.18) and se == pytest.approx(1 / np.sqrt(500))


def test_best_of_an_empty_history_is_none_and_z_is_checked():
    assert best_so_far([]) is None
    with pytest.raises(ValueError, match="z must be"):
        best_so_far(LUCKY, z=-1.0)


def plateau(m3=0.126, radii=(9.5, 4.0, 1.0, 1.0, 1.0)):
    ms = [0.10, 0.12, 0.125, m3, 0.124]
    return [trial([float(i)], m, 0.002, r) for i, (m, r) in enumerate(zip(ms, radii, strict=True))]


def test_converged_at_the_radius_floor_without_a_significant_gain():
    # significance 2 * hypot(0.002, 0.002) = 0.00566: gains 0.005 (vs 0.12), 0.001 (vs 0.125), -0.002 (vs 0.126)
    assert converged(plateau(), radius_floor=1.0, patience=3, z_gain=2.0)


def test_a_significant_gain_or_a_radius_above_the_floor_is_not_convergence():
    assert not converged(plateau(m3=0.135), radius_floor=1.0)  # gain 0.010 over 0.125 > 0.00566
    assert not converged(plateau(radii=(9.5, 4.0, 2.0, 1.0, 1.0)), radius_floor=1.0)
    assert converged(plateau(radii=(9.5, 4.0, 2.0, 1.0, 1.0)), radius_floor=1.0, patience=2)
    assert converged(plateau(radii=(9.5,) * 5), radius_floor=None)  # a rule without a floor: gains only
    assert not converged(plateau()[:3], radius_floor=1.0, patience=3)  # too short to tell
    with pytest.raises(ValueError, match="patience"):
        converged(plateau(), 1.0, patience=0)


def test_exploring_gait_is_an_ou_process_in_phase():
    par, p = parse_gait_spec("pair:0,1", 2)
    gait = Gait(par, p)
    tau = 0.5
    explore = ExploringGait(gait, amplitude=0.05, correlation_cycles=tau, seed=4)
    phi = np.arange(1024 * 64) * (2 * np.pi / 64)
    assert np.allclose(explore.shape(phi) - gait.shape(phi), explore.perturbation(phi))
    e = explore.perturbation(phi)
    assert np.std(e, axis=0) == pytest.approx([0.05, 0.05], rel=0.1)
    lag = 64  # one cycle: autocorrelation exp(-1 / tau)
    rho = np.mean(e[lag:] * e[:-lag], axis=0) / np.var(e, axis=0)
    assert rho == pytest.approx(np.exp(-1 / tau), abs=0.06)
    again = ExploringGait(gait, amplitude=0.05, correlation_cycles=tau, seed=4)
    assert np.array_equal(again.perturbation(phi[:100]), e[:100])
    with pytest.raises(ValueError, match="correlation_cycles"):
        ExploringGait(gait, amplitude=0.05, correlation_cycles=0.0)
