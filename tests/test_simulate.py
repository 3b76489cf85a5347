"""Noisy swimmer simulator (eq. 18): noise-free limit, noise statistics, reproducibility, arguments."""

import json

import numpy as np
import pandas as pd
import pytest

from gaitlab import se2
from gaitlab.gaits import Gait, circle, serpenoid
from gaitlab.simulate import simulate
from gaitlab.swimmer import Swimmer

THREE = Swimmer(3)
CIRCLE = Gait(*circle(1.0))


def poses(frame):
    return frame[["x", "y", "theta"]].to_numpy()


def shapes(frame, d):
    return frame[[f"r{i}" for i in range(d)]].to_numpy()


def per_cycle(frame, samples_per_cycle, cycles):
    """Per-cycle net displacement (SE(2) composition between whole cycles) and cost (integral sqrt(P) dt)."""
    h = 2 * np.pi / samples_per_cycle
    p = poses(frame)[::samples_per_cycle]
    disp = se2.compose(se2.inverse(p[:-1]), p[1:])
    cost = np.sqrt(frame["power"].to_numpy()[:-1]).reshape(cycles, samples_per_cycle).sum(axis=1) * h
    return disp, cost


def test_columns_and_metadata():
    df = simulate(Swimmer(4), Gait(*serpenoid(3, 0.8, 1.0)), cycles=2, seed=3, samples_per_cycle=20, trials=2)
    expected = ["t", "r0", "r1", "r2", "x", "y", "theta", "power", "phase", "trial"]
    expected += ["rdot0", "rdot1", "rdot2", "xi_x", "xi_y", "xi_theta"]
    assert list(df.columns) == expected
    assert len(df) == 2 * (2 * 20 + 1) and df["trial"].dtype == np.int64
    assert sorted(df["trial"].unique()) == [0, 1]
    meta = json.loads(json.dumps(df.attrs["gaitlab"]))  # JSON-able
    assert meta["source"] == "simulator" and meta["links"] == 4 and meta["frame"] == "com"
    assert meta["drag_ratio"] == 2.0 and meta["seed"] == 3 and meta["cycles"] == 2
    assert meta["samples_per_cycle"] == 20 and meta["alpha"] == 0.05 and meta["eta"] == 0.025
    gait = Gait.from_dict(meta["gait"])
    np.testing.assert_array_equal(gait.params, serpenoid(3, 0.8, 1.0)[1])
    for _, trial in df.groupby("trial"):
        np.testing.assert_allclose(trial["t"].to_numpy(), np.arange(41) * 2 * np.pi / 20)
        np.testing.assert_array_equal(poses(trial)[0], 0.0)
        assert trial["phase"].iloc[0] == 0.0


@pytest.mark.parametrize("swimmer, gait", [(THREE, CIRCLE), (Swimmer(5), Gait(*serpenoid(4, 0.7, -1.0)))])
def test_noise_free_matches_evaluate_cycle(swimmer, gait):
    spc, cycles, substeps = 60, 3, 2
    df = simulate(swimmer, gait, cycles, seed=0, eta=0.0, samples_per_cycle=spc, substeps=substeps)
    np.testing.assert_allclose(df["phase"].to_numpy(), df["t"].to_numpy(), atol=1e-12)
    np.testing.assert_allclose(shapes(df, swimmer.dim), gait.shape(df["t"].to_numpy()), atol=1e-12)
    disp, cost = per_cycle(df, spc, cycles)
    # the body integration uses the internal grid (spc * substeps steps per cycle, starting at phase 0)
    internal = swimmer.evaluate_cycle(gait.shape(np.linspace(0, 2 * np.pi, spc * substeps + 1)))
    np.testing.assert_allclose(disp, np.broadcast_to(internal.displacement, disp.shape), atol=1e-12)
    # against the converged cycle: second order in the step (measured 1e-4 relative at 120 steps/cycle)
    fine = swimmer.evaluate_cycle(gait.shape(np.linspace(0, 2 * np.pi, 20001)))
    assert np.abs(disp - fine.displacement).max() < 1e-3 * np.abs(fine.displacement).max()
    np.testing.assert_allclose(cost, fine.cost, rtol=1e-3)


def test_noise_free_velocities_are_consistent():
    spc = 100
    df = simulate(THREE, CIRCLE, 1, seed=0, eta=0.0, samples_per_cycle=spc)
    t = df["t"].to_numpy()
    r, rdot = shapes(df, 2), df[["rdot0", "rdot1"]].to_numpy()
    np.testing.assert_allclose(rdot, CIRCLE.velocity(t), atol=1e-3)  # secant over one sample: O(h^2)
    xi = df[["xi_x", "xi_y", "xi_theta"]].to_numpy()
    np.testing.assert_allclose(xi, np.einsum("nkd,nd->nk", THREE.connection(r), rdot), atol=1e-4)
    np.testing.assert_allclose(df["power"], np.einsum("ni,nij,nj->n", rdot, THREE.metric(r), rdot), rtol=1e-12)
    # the recorded body velocity integrates to the recorded poses
    np.testing.assert_allclose(se2.body_velocity(poses(df), t)[5:-5], xi[5:-5], atol=2e-3 * np.abs(xi).max())


@pytest.mark.parametrize("noise_scale, tolerance", [(1.0, 0.05), (0.25, 0.005)])
def test_noisy_efficiency_close_to_noise_free(noise_scale, tolerance):
    cycles, spc, trials = 30, 200, 6
    fine = THREE.evaluate_cycle(CIRCLE.shape(np.linspace(0, 2 * np.pi, 4001)))
    df = simulate(THREE, CIRCLE, cycles, seed=11, noise_scale=noise_scale, samples_per_cycle=spc, trials=trials)
    ratios = []
    for _, trial in df.groupby("trial"):
        disp, cost = per_cycle(trial, spc, cycles)
        ratios.append(disp[:, 0].sum() / cost.sum() / fine.efficiency)
        assert np.all(np.abs(disp[:, 0] - fine.displacement[0]) > 0)  # the noise does reach the body
    # measured: efficiency ratio 0.977 at noise 1 (cost +1.4 %, displacement -0.9 %), bias scales as eta^2
    assert abs(np.mean(ratios) - 1.0) < tolerance


def test_stationary_spread_and_correlation_of_delta():
    trials, cycles, spc = 2000, 3, 4
    alpha, eta = 0.05, 0.025
    df = simulate(THREE, CIRCLE, cycles, seed=5, samples_per_cycle=spc, trials=trials, substeps=2)
    delta = (shapes(df, 2) - CIRCLE.shape(df["phase"].to_numpy())).reshape(trials, cycles * spc + 1, 2)
    first, last = delta[:, 0].ravel(), delta[:, -1].ravel()
    n = first.size
    sigma2 = eta**2 / (2 * alpha)
    for sample in (first, last):
        # variance of a sample variance of n normals: 2 sigma^4 / n; 4 standard errors
        assert abs(sample.var() / sigma2 - 1) < 4 * np.sqrt(2 / n)
        assert abs(sample.mean()) < 4 * np.sqrt(sigma2 / n)
    rho = np.exp(-alpha * cycles * 2 * np.pi)
    corr = np.mean(first * last) / sigma2
    assert abs(corr - rho) < 4 * np.sqrt((1 + rho**2) / n)


def test_phase_increments():
    spc, cycles, eta, rate = 200, 30, 0.025, 2.0
    df = simulate(THREE, CIRCLE, cycles, seed=8, samples_per_cycle=spc, eta=eta, noise_scale=2.0, phase_rate=rate)
    dt = 2 * np.pi / (rate * spc)
    assert np.allclose(np.diff(df["t"]), dt)
    inc = np.diff(df["phase"].to_numpy())
    n, var = inc.size, (2 * eta) ** 2 * dt
    assert abs(inc.mean() - rate * dt) < 4 * np.sqrt(var / n)
    assert abs(inc.var(ddof=1) / var - 1) < 4 * np.sqrt(2 / n)


def test_reproducible_and_independent_trials():
    kwargs = dict(cycles=2, samples_per_cycle=30)
    a = simulate(THREE, CIRCLE, seed=42, trials=3, **kwargs)
    b = simulate(THREE, CIRCLE, seed=42, trials=3, **kwargs)
    pd.testing.assert_frame_equal(a, b)
    c = simulate(THREE, CIRCLE, seed=43, trials=3, **kwargs)
    assert not np.allclose(a["r0"], c["r0"])
    trial0 = a[a["trial"] == 0].reset_index(drop=True)
    single = simulate(THREE, CIRCLE, seed=42, trials=1, **kwargs)
    pd.testing.assert_frame_equal(trial0, single, check_like=False)  # trial k's seed is child k
    r = shapes(a, 2).reshape(3, -1, 2)
    assert not np.allclose(r[0], r[1]) and not np.allclose(r[1], r[2])


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(cycles=0),
        dict(cycles=1.5),
        dict(seed=-1),
        dict(seed=None),
        dict(noise_scale=-1.0),
        dict(noise_scale=float("nan")),
        dict(samples_per_cycle=3),
        dict(trials=0),
        dict(alpha=0.0),
        dict(eta=-0.1),
        dict(phase_rate=0.0),
        dict(substeps=3),
        dict(substeps=True),
    ],
)
def test_bad_arguments(kwargs):
    args = dict(cycles=1, seed=0, samples_per_cycle=10) | kwargs
    with pytest.raises(ValueError):
        simulate(THREE, CIRCLE, **args)


def test_bad_swimmer_or_gait():
    with pytest.raises(ValueError, match="dimension needs"):
        simulate(Swimmer(4), CIRCLE, 1, 0)
    with pytest.raises(ValueError, match="gait"):
        simulate(THREE, object(), 1, 0)
    with pytest.raises(ValueError, match="swimmer"):
        simulate(object(), CIRCLE, 1, 0)


def test_theta_is_unwrapped_for_a_turning_gait():
    param, p = circle(1.0)
    p = p.copy()
    p[[0, param.n_params // 2]] = 1.0  # c_0 = c_1 = 1: the circle centred at (1, 1) turns the body each cycle
    gait = Gait(param, p)
    cycles, spc = 20, 40
    df = simulate(THREE, gait, cycles, seed=2, eta=0.0, samples_per_cycle=spc)
    theta = df["theta"].to_numpy()
    turn = THREE.evaluate_cycle(gait.shape(np.linspace(0, 2 * np.pi, 2 * spc + 1))).displacement[2]
    assert abs(turn) > 0.3
    np.testing.assert_allclose(theta[::spc], turn * np.arange(cycles + 1), atol=1e-9)
    assert abs(theta[-1]) > 2 * np.pi and np.abs(np.diff(theta)).max() < 0.2


def test_tracking_noise_is_white_on_positions_and_drops_recorded_velocities():
    swimmer, gait = Swimmer(3), Gait(*circle(1.0))
    clean = simulate(swimmer, gait, 20, seed=5, samples_per_cycle=30)
    noisy = simulate(swimmer, gait, 20, seed=5, samples_per_cycle=30, shape_noise=0.03, pose_noise=(0.003, 0.002, 0.02))
    meta = noisy.attrs["gaitlab"]
    assert meta["shape_noise"] == 0.03 and meta["pose_noise"] == [0.003, 0.002, 0.02]
    assert not any(c.startswith(("rdot", "xi_")) for c in noisy.columns)  # a tracker records positions only
    np.testing.assert_array_equal(noisy["power"], clean["power"])  # same process path, power sensor
    errors = {c: (noisy[c] - clean[c]).to_numpy() for c in ("r0", "r1", "x", "y", "theta")}
    n = len(noisy)
    for c, sd in (("r0", 0.03), ("r1", 0.03), ("x", 0.003), ("y", 0.002), ("theta", 0.02)):
        assert abs(errors[c].std() / sd - 1) < 4 / np.sqrt(2 * n)  # standard deviation as asked
        assert abs(np.corrcoef(errors[c][1:], errors[c][:-1])[0, 1]) < 4 / np.sqrt(n)  # white
    assert abs(np.corrcoef(errors["r0"], errors["r1"])[0, 1]) < 4 / np.sqrt(n)
    assert "xi_x" in clean and clean.attrs["gaitlab"]["shape_noise"] == 0.0


def test_tracking_noise_rejects_bad_levels():
    with pytest.raises(ValueError, match="pose_noise"):
        simulate(Swimmer(3), Gait(*circle(1.0)), 2, seed=0, pose_noise=(0.1, -1.0, 0.0))
    with pytest.raises(ValueError, match="shape_noise"):
        simulate(Swimmer(3), Gait(*circle(1.0)), 2, seed=0, shape_noise=float("nan"))
