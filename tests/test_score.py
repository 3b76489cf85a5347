"""Tests of gaitlab.score: the observed cycle's Fourier parameters, the block bootstrap, the trust-region
subproblem against brute force, the whitened neighbourhood against eq. 22, named directions against the
serpenoid family's own derivatives, and the verdicts on simulated trials where the truth is known (the
true-model optimum, the optimum at half amplitude, the best serpenoid amplitude at a fixed wave number)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import optimize as sp_optimize

from gaitlab import efficiency as eff
from gaitlab import gaits
from gaitlab.gaits import cycle_parameterization
from gaitlab.model import LocalModel
from gaitlab.score import (
    VERDICT_KINDS,
    ScoreReport,
    block_indices,
    direction_vectors,
    headroom_of,
    noise_excess,
    score_gait,
    trust_region_gain,
    trusted_subspace,
)
from gaitlab.simulate import simulate
from gaitlab.steps import mahalanobis_distance
from gaitlab.studies.simulated import cached_true_optimum
from gaitlab.swimmer import Swimmer
from gaitlab.table import from_frame


@pytest.fixture(scope="module")
def swimmer():
    return Swimmer(3)


@pytest.fixture(scope="module")
def optimum():
    par, _ = gaits.parse_gait_spec("pair:0,1", 2)
    p, gamma = cached_true_optimum(3, "pair:0,1")
    return par, p, gamma


def _trial(swimmer, par, p, seed, cycles=30):
    return from_frame(simulate(swimmer, gaits.Gait(par, p), cycles, seed=seed))


def _true_change(swimmer, r) -> float:
    if r["next_params"] is None:
        return 0.0
    fpar = gaits.parameterization_from_dict(r["parameterization"])
    before, after = eff.efficiency(swimmer, fpar, np.array([r["params"], r["next_params"]]))
    return float(after / before - 1.0)


def test_cycle_parameterization_reproduces_the_fitted_cycle(swimmer):
    par, p = gaits.circle(0.9)
    table = _trial(swimmer, par, p, seed=1, cycles=12)
    model = LocalModel(cost="swimmer").fit(table)
    fpar, fp = cycle_parameterization(model.cycle_.coefficients_)
    phi = np.linspace(0, 2 * np.pi, 50)
    np.testing.assert_allclose(fpar.shapes(fp, phi), model.cycle_.shape(phi), atol=1e-12)


def test_block_indices_are_runs_of_consecutive_cycles():
    rng = np.random.default_rng(0)
    idx = block_indices(rng, 30, 4, 500)
    assert idx.shape == (500, 30) and idx.min() >= 0 and idx.max() <= 29
    runs = idx[:, :28].reshape(500, 7, 4)
    assert np.all(np.diff(runs, axis=-1) == 1)
    counts = np.bincount(idx.ravel(), minlength=30)
    assert counts[5:25].min() > 0.8 * counts[5:25].mean()


def test_trust_region_gain_ends_when_the_gap_is_below_the_curvatures_rounding():
    """A curvature so large that |g| / sqrt(radius) is below its ulp (a degenerate curvature fit gave 3.7e39
    at 3 links) once kept the boundary search's bracket from growing, forever. The maximum on the ball is
    then on the top eigenvector's axis: lam / 2 * radius (closed form), at |x|^2 = radius."""
    lam, radius = 3.7e39, 2.0
    H, g = np.diag([lam, -1.0]), np.array([1.0, 1.0])
    value, x = trust_region_gain(g, H, radius)
    assert value == pytest.approx(0.5 * lam * radius, rel=1e-9)
    assert x @ x == pytest.approx(radius, rel=1e-9)


def test_trust_region_gain_matches_brute_force_on_the_ball():
    rng = np.random.default_rng(3)
    radius = 2.0
    # dense sample of the closed ball |x|^2 <= radius in 3 dimensions
    u = rng.normal(size=(200000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    pts = u * np.sqrt(radius) * rng.uniform(size=(200000, 1)) ** (1 / 3)
    pts = np.concatenate([pts, u * np.sqrt(radius)])
    for case in range(4):
        g = rng.normal(size=3) * (0.05 if case == 0 else 1.0)
        A = rng.normal(size=(3, 3))
        H = -(A @ A.T) if case < 2 else A + A.T  # concave (interior when g is small) and indefinite
        value, x = trust_region_gain(g, H, radius)
        f = pts @ g + 0.5 * np.einsum("ni,ij,nj->n", pts, H, pts)
        # the best sample refined by SLSQP on the ball: an independent maximum
        res = sp_optimize.minimize(
            lambda y, g, H: -(g @ y + 0.5 * y @ H @ y),
            pts[np.argmax(f)],
            args=(g, H),
            method="SLSQP",
            constraints=[{"type": "ineq", "fun": lambda y: radius - y @ y}],
            options={"ftol": 1e-14},
        )
        brute = max(f.max(), -res.fun)
        assert x @ x <= radius * (1 + 1e-9)
        assert value == pytest.approx(brute, rel=1e-6, abs=1e-10)
        assert value == pytest.approx(g @ x + 0.5 * x @ H @ x, abs=1e-12)
    # concave with a small gradient: the interior maximizer -H^-1 g
    H = -np.diag([1.0, 2.0, 4.0])
    g = np.array([0.1, -0.2, 0.3])
    value, x = trust_region_gain(g, H, radius)
    np.testing.assert_allclose(x, -np.linalg.solve(H, g), atol=1e-12)
    # batched over gradients and Hessians gives the same as one at a time
    G = rng.normal(size=(5, 3))
    Hs = np.stack([-(np.eye(3) * (k + 1)) for k in range(5)])
    batch, _ = trust_region_gain(G, Hs, radius)
    np.testing.assert_allclose(batch, [trust_region_gain(G[k], Hs[k], radius)[0] for k in range(5)], rtol=1e-9)


def test_whitened_neighbourhood_is_the_eq22_ball(swimmer, optimum):
    par, p, _ = optimum
    model = LocalModel(cost="swimmer").fit(_trial(swimmer, par, p, seed=2))
    fpar, fp = cycle_parameterization(model.cycle_.coefficients_)
    space = trusted_subspace(fpar, fp, model.covariance)
    x = np.random.default_rng(0).normal(size=(6, space.n_params))
    z = mahalanobis_distance(fpar, fp, space.params(x), model.covariance)
    np.testing.assert_allclose(z, np.sum(x**2, axis=1), rtol=1e-9)


def test_headroom_hessian_is_the_central_difference_of_the_exact_gradient(swimmer, optimum):
    from gaitlab.score import HESSIAN_STEP, _hessian

    par, p, _ = optimum
    model = LocalModel(cost="swimmer").fit(_trial(swimmer, par, p, seed=2))
    fpar, fp = cycle_parameterization(model.cycle_.coefficients_)
    space = trusted_subspace(fpar, fp, model.covariance)
    field = eff.ModelField(model)
    H = _hessian(field, space, "x", 128)
    k = space.n_params
    columns = []
    for i in range(k):  # one gait at a time, d gamma / dx by the single-gait evaluation
        e = HESSIAN_STEP * np.eye(k)[i]
        up = eff.efficiency_and_gradient(field, space, e, "x", 128).gradient
        down = eff.efficiency_and_gradient(field, space, -e, "x", 128).gradient
        columns.append((up - down) / (2 * HESSIAN_STEP))
    one_by_one = np.array(columns).T
    np.testing.assert_allclose(H, 0.5 * (one_by_one + one_by_one.T), rtol=1e-10, atol=1e-12 * np.abs(H).max())
    # the subspace's Jacobian (one product per grid for a Fourier parent) is the parent's times the basis
    phi = eff.cycle_phases(128)
    x = np.random.default_rng(1).normal(size=(3, k))
    np.testing.assert_allclose(space.jacobian(x, phi), fpar.jacobian(space.params(x), phi) @ space.basis, rtol=1e-12)


def test_named_directions_are_the_serpenoid_family_derivatives():
    par = gaits.Fourier(4, 1)
    amp, waves, eps = 0.7, 0.8, 1e-6
    _, p = gaits.serpenoid(4, amp, waves, par)

    class Cycle:  # the serpenoid itself as the fitted cycle
        def shape(self, phi):
            return par.shapes(p, phi)

        def derivative(self, phi):
            return par.velocities(p, phi)

    names, V, represented = direction_vectors(par, p, Cycle(), ["amplitude", "wave_number"])
    d_amp = (gaits.serpenoid(4, amp * (1 + eps), waves, par)[1] - p) / eps  # d p / d log A
    d_wave = (gaits.serpenoid(4, amp, waves + eps, par)[1] - p) / eps
    assert names == ["amplitude", "wavenumber"]
    np.testing.assert_allclose(V[:, 0], d_amp, atol=1e-5)
    np.testing.assert_allclose(V[:, 1], d_wave, atol=1e-5)
    np.testing.assert_allclose(represented, 1.0, atol=1e-9)
    with pytest.raises(ValueError, match="not a named direction"):
        direction_vectors(par, p, Cycle(), ["speed"])
    with pytest.raises(ValueError, match="shape"):
        direction_vectors(par, p, Cycle(), [np.ones((10, 3))])


def test_verdicts_at_the_optimum_and_at_half_amplitude(swimmer, optimum):
    par, p, _ = optimum
    for seed in range(3):
        r = score_gait(_trial(swimmer, par, p, seed), "swimmer", refits=30, bootstrap=100, seed=seed)
        assert r["verdict_kind"] in VERDICT_KINDS and r["verdict_kind"] != "not-optimal"
        assert r["next_efficiency"] >= r["model_efficiency"]
        assert _true_change(swimmer, r) >= -0.01  # the next gait loses at most 1 % at the optimum
        if not r["step_proposed"]:
            assert r["next_params"] is None and r["next_efficiency"] == r["model_efficiency"]
            assert "no change is proposed" in r["verdict"]
    for seed in range(2):
        r = score_gait(_trial(swimmer, par, 0.5 * p, seed), "swimmer", refits=30, bootstrap=100, seed=seed)
        assert r["verdict_kind"] == "not-optimal" and r["verdict"].startswith("not optimal")
        assert r["headroom_ci"][0] > r["margin"] and r["step_proposed"]
        assert r["next_efficiency"] > r["model_efficiency"]
        # the proposed change improves the true (noise-free) efficiency, by about what the model predicts
        gain = _true_change(swimmer, r)
        assert gain > 0.1 and gain == pytest.approx(r["next_efficiency"] / r["model_efficiency"] - 1, rel=0.3)
        assert r["p_value"] == pytest.approx(1 / 31)  # at the resolution of its 30 replicates


def test_report_is_frozen_and_json_ready(swimmer, optimum):
    par, p, _ = optimum
    r = score_gait(_trial(swimmer, par, p, 0, cycles=20), "swimmer", refits=10, bootstrap=50, directions=["amplitude"])
    assert isinstance(r, ScoreReport)
    with pytest.raises(AttributeError):
        r.verdict = "x"  # type: ignore[misc]
    d = json.loads(json.dumps(r.to_dict()))
    for key in (
        "stationary",
        "verdict",
        "p_value",
        "efficiency_ci",
        "gradient",
        "field",
        "phi",
        "next_params",
        "verdict_kind",
        "verdict_reason",
        "headroom",
        "headroom_ci",
        "margin",
        "efficiency_measured_power",
        "model_error",
        "cost_check",
        "directions",
    ):
        assert key in d and key in r
    assert d["margin"] == 0.02 and d["directions"]["names"] == ["amplitude"]
    assert dict(r) == r.to_dict()


def test_headline_efficiency_is_under_the_named_cost(swimmer, optimum):
    par, p, _ = optimum
    table = _trial(swimmer, par, 0.5 * p, 4, cycles=20)
    r = score_gait(table, "identity", refits=10, bootstrap=50)
    model = LocalModel(cost="identity").fit(table)
    # the identity cost of the recording by hand: integral |r_dot| dt per whole cycle of the model's phase
    phase, t = model.phase_, table.times()
    speed = np.linalg.norm(table.shape_velocities(), axis=1)
    count = np.floor(phase / (2 * np.pi))
    cuts = np.flatnonzero(np.diff(count) > 0) + 1
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(t))])
    poses = table.poses()
    from gaitlab import se2

    disp = se2.compose(se2.inverse(poses[cuts[:-1]]), poses[cuts[1:]])[:, 0].sum()
    assert r["efficiency"] == pytest.approx(disp / (cum[cuts[-1]] - cum[cuts[0]]), rel=1e-9)
    power = eff.measured_cycles(table, phase, "x").efficiency  # the power column's own efficiency
    assert r["efficiency_measured_power"] == pytest.approx(power, rel=1e-9)
    assert abs(r["efficiency"] / r["efficiency_measured_power"] - 1) > 0.1  # they differ: not relabelled
    assert r["cost_check"] is None


def test_measured_cost_far_from_the_recorded_cost_is_inconclusive(swimmer, optimum):
    par, p, _ = optimum
    table = _trial(swimmer, par, 0.5 * p, 5, cycles=30)
    honest = score_gait(table, "measured", refits=10, bootstrap=50)
    assert honest["cost_check"]["consistent"]
    assert honest["cost_check"]["predicted_over_recorded"] == pytest.approx(1.0, abs=0.1)
    # a metric fitted to 1/9 of the power predicts a third of the recorded cost
    frame = table.data.copy()
    frame["power"] = frame["power"] / 9.0
    weak = LocalModel(cost="measured").fit(from_frame(frame, table.metadata))
    r = score_gait(table, "measured", refits=10, bootstrap=50, model=weak)
    assert r["cost_check"]["predicted_over_recorded"] == pytest.approx(1 / 3, rel=0.1)
    assert not r["cost_check"]["consistent"]
    assert r["verdict_kind"] == "inconclusive" and "model not trustworthy" in r["verdict_reason"]


def test_model_error_in_physical_units(swimmer, optimum):
    par, p, _ = optimum
    table = _trial(swimmer, par, p, 6, cycles=30)
    model = LocalModel(cost="swimmer").fit(table)
    err = score_gait(table, "swimmer", refits=10, bootstrap=50, model=model)["model_error"]
    # against the ground truth A(r) r_dot (eq. 15) on the recording, per cycle
    truth = np.einsum("nki,ni->nk", swimmer.connection(table.shapes()), table.shape_velocities())
    rms_truth = np.sqrt(
        np.mean(
            (model.connection_.predict(model.phase_, table.shapes(), table.shape_velocities()) - truth) ** 2, axis=0
        )
    )
    for k, name in enumerate(("x", "y", "theta")):
        assert err[name]["unit"] == ("rad per cycle" if name == "theta" else "body lengths per cycle")
        # the regression's error to the data bounds its error to the truth (the data add the noise's part)
        assert err[name]["rms_heldout"] >= 0.8 * rms_truth[k] * err["period"]
        assert err[name]["rms_heldout"] < err[name]["spread"] * (1.2 if err[name]["r2_heldout"] < 0 else 1.0)
    negative = [name for name in ("x", "y", "theta") if err[name]["r2_heldout"] < 0]
    assert len(err["notes"]) == len(negative) and all(
        n.startswith(name) for n, name in zip(err["notes"], negative, strict=True)
    )


def test_along_the_serpenoid_amplitude_at_its_restricted_optimum():
    """Serpenoid amplitude at a fixed wave number (3 links): the true best amplitude by scalar optimization of
    the true model; scored along 'amplitude' there the verdict is not 'not-optimal'; at half that amplitude
    it is, with a positive gradient along amplitude."""
    swimmer = Swimmer(3)
    par = gaits.Fourier(2, 1)
    waves = -0.5  # joint 1 a quarter cycle behind joint 0

    def true_eff(a):
        return float(eff.efficiency(swimmer, par, gaits.serpenoid(2, a, waves, par)[1]))

    best = sp_optimize.minimize_scalar(lambda a: -true_eff(a), bounds=(0.2, 3.0), method="bounded").x
    assert true_eff(best) > true_eff(0.5 * best) and true_eff(best) > true_eff(min(1.5 * best, 3.0))
    kinds, small = [], []
    for seed in range(2):
        table = _trial(swimmer, par, gaits.serpenoid(2, best, waves, par)[1], seed)
        r = score_gait(table, "swimmer", refits=30, bootstrap=50, seed=seed, directions=["amplitude"])
        kinds.append(r["directions"]["verdict_kind"])
        table = _trial(swimmer, par, gaits.serpenoid(2, 0.5 * best, waves, par)[1], seed)
        small.append(score_gait(table, "swimmer", refits=30, bootstrap=50, seed=seed, directions=["amplitude"]))
    assert "not-optimal" not in kinds
    for r in small:
        assert r["directions"]["verdict_kind"] == "not-optimal" and r["directions"]["gradient"][0] > 0


def test_cli_score_reports_the_verdict_and_margin(tmp_path, swimmer, optimum, capsys):
    from gaitlab.cli import main
    from gaitlab.table import write_table

    par, p, _ = optimum
    path = tmp_path / "t.parquet"
    write_table(_trial(swimmer, par, 0.5 * p, 1, cycles=20), path)
    assert (
        main(
            [
                "score",
                str(path),
                "--cost",
                "swimmer",
                "--margin",
                "0.05",
                "--refits",
                "10",
                "--along",
                "amplitude",
                "--json",
            ]
        )
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert (
        out["margin"] == 0.05 and out["verdict_kind"] in VERDICT_KINDS and out["directions"]["names"] == ["amplitude"]
    )
    assert main(["score", str(path), "--cost", "swimmer", "--refits", "10"]) == 0
    text = capsys.readouterr().out
    assert "headroom:" in text and "verdict:" in text
    with pytest.raises(SystemExit):
        main(["score", str(path), "--along", "speed"])


def test_score_rejects_bad_settings(swimmer):
    cpar, cp = gaits.circle(0.8)
    table = _trial(swimmer, cpar, cp, seed=0, cycles=10)
    with pytest.raises(ValueError, match="refits"):
        score_gait(table, "swimmer", refits=3)
    with pytest.raises(ValueError, match="level"):
        score_gait(table, "swimmer", level=1.5)
    with pytest.raises(ValueError, match="margin"):
        score_gait(table, "swimmer", margin=0.0)
    with pytest.raises(ValueError, match="radius"):
        score_gait(table, "swimmer", radius=-1.0)


def test_noise_excess_unbiases_the_maximum_of_a_noisy_quadratic():
    """A known quadratic gain g . x + x^T H x / 2 over |x|^2 <= R, its gradient seen with noise of
    covariance S (k = 24, tr S = |g|^2): over many draws the noisy maximum is biased up (+55 %); minus the
    replicates' excess about the debiased gradient it keeps less than a tenth of that bias (measured -7 %
    of it), while the excess about the noisy gradient itself leaves a quarter (measured 25 %)."""
    rng = np.random.default_rng(0)
    k, radius, draws, B = 24, 8.0, 300, 200
    g = rng.normal(size=k)
    g *= 0.01 / np.linalg.norm(g)
    H = -0.001 * np.eye(k)
    sd = 0.01 * np.sqrt(1.0 / k) * rng.uniform(0.5, 1.5, k)  # tr S about |g|^2
    truth = trust_region_gain(g, H, radius)[0]
    H_b = np.broadcast_to(H, (B, k, k))
    raw, new, old = [], [], []
    for _ in range(draws):
        g_hat = g + sd * rng.normal(size=k)
        reps = g_hat + sd * rng.normal(size=(B, k))
        q_hat = trust_region_gain(g_hat, H, radius)[0]
        q_tilde, q_b = noise_excess(g_hat, H, reps, H_b, radius)
        raw.append(q_hat)
        new.append(q_hat - (q_b.mean() - q_tilde))
        old.append(q_hat - (trust_region_gain(reps, H_b, radius)[0].mean() - q_hat))
    bias = np.mean(raw) - truth
    assert bias > 0.3 * truth
    assert abs(np.mean(new) - truth) < 0.15 * bias
    assert np.mean(old) - truth > 0.15 * bias


@pytest.mark.slow
def test_calibration_small(swimmer, optimum):
    """A small version of benchmarks/bench_score_calibration.py (3 links, swimmer cost, 30 cycles): no false
    'not-optimal' at the optimum in 5 seeds, 'not-optimal' at half amplitude in 5 of 5, the next gait at the
    optimum loses at most 1 %, the headroom is the true headroom's to 5 % at half amplitude and within 0.2 point
    of it at the optimum (median), and
    model_efficiency_ci covers the fitted cycle's true efficiency in at least 8 of the 10 runs (replicates
    without the units' leverage covered about half of them: RESULTS.md, ## Score calibration)."""
    par, p, _ = optimum
    covered, excess = 0, []
    for seed in range(5):
        for scale in (1.0, 0.5):
            table = _trial(swimmer, par, scale * p, (100 if scale == 1.0 else 200) + seed)
            model = LocalModel(cost="swimmer").fit(table)
            r = score_gait(table, "swimmer", refits=100, seed=seed, model=model)
            fpar, fp = cycle_parameterization(model.cycle_.coefficients_)
            lo, hi = r["model_efficiency_ci"]
            covered += lo <= eff.efficiency(swimmer, fpar, fp) <= hi
            truth = headroom_of(swimmer, trusted_subspace(fpar, fp, model.covariance), r["threshold"])
            if scale == 1.0:
                assert r["verdict_kind"] != "not-optimal" and _true_change(swimmer, r) >= -0.01
                excess.append(r["headroom"] - truth)
            else:
                assert r["verdict_kind"] == "not-optimal"
                assert truth == pytest.approx(r["headroom"], rel=0.05)
    assert covered >= 8
    # the model's headroom at the optimum against the true swimmer's in the same neighbourhood: the first-order
    # model (linearized cost, no second derivative of A) ran 0.5-0.9 point above it (RESULTS.md)
    assert np.median(excess) < 0.002


@pytest.mark.slow
def test_replicates_under_tracking_noise_spread_as_the_models_error(swimmer, optimum):
    """3-link optimum at half amplitude, 30 cycles at 30 samples per cycle, 0.03 rad tracking noise (the
    calibration's simulations of seeds 0, 3 and 4): the score's replicate spread of the gradient
    (``gradient_bootstrap_std``) against the model's error, the independent truth being the swimmer's
    gradient of the same fitted cycle: mean |error|^2 over mean replicate variance, over the seeds, within
    0.4-2.5 (1 = calibrated). Before the replicates left a cycle out with its own reliability floor
    (connection._corrected_influence) they spread 5-16 x too far here (ratio 0.06 in Z units)."""
    par, p, _ = optimum
    errors, spreads = [], []
    for seed in (2354511305, 1648132004, 155354277):
        noisy = simulate(
            swimmer, gaits.Gait(par, 0.5 * p), 30, seed=seed, samples_per_cycle=30, shape_noise=0.03,
            pose_noise=(0.003, 0.003, 0.03),
        )  # fmt: skip
        table = from_frame(noisy)
        model = LocalModel(cost="swimmer").fit(table)
        assert model.shape_noise_ is not None  # the errors-in-variables fit
        r = score_gait(table, "swimmer", refits=100, bootstrap=50, seed=0, model=model)
        fpar = gaits.parameterization_from_dict(r["parameterization"])
        truth = eff.efficiency_and_gradient(swimmer, fpar, np.array(r["params"]), "x").gradient
        errors.append(np.sum((np.array(r["gradient"]) - truth) ** 2))
        spreads.append(np.sum(np.array(r["gradient_bootstrap_std"]) ** 2))
    assert 0.4 < np.mean(errors) / np.mean(spreads) < 2.5


@pytest.mark.slow
def test_measured_cost_at_the_nine_link_optimum():
    """The measured cost at the 9-link true optimum (30 cycles; the calibration's simulations of seeds 0-1):
    the metric fitted in shape coordinates (LocalModel's default) has dM along the cycle within 40 % of the
    swimmer's (the per-phase eq. 24 fit's dM was all noise, 100 % off), the verdict is not 'not-optimal', and
    the headroom is the true swimmer's best gain in the same neighbourhood to 0.6 point (the per-phase
    first-order metric ran 2-3 points above it, 4 of 5 seeds 'not-optimal': RESULTS.md, ## Score
    calibration); at half amplitude the verdict is 'not-optimal'."""
    nine = Swimmer(9)
    par, _ = gaits.parse_gait_spec("pair:1,6", 8)
    p, _ = cached_true_optimum(9, "pair:1,6")
    for seed, scale in ((0, 1.0), (1, 1.0), (0, 0.5)):
        sim = int(np.random.SeedSequence([9, int(scale * 100), 30, seed]).generate_state(1)[0])
        table = _trial(nine, par, scale * p, sim)
        model = LocalModel(cost="measured").fit(table)
        r = score_gait(table, "measured", seed=seed, model=model)
        if scale == 0.5:
            assert r["verdict_kind"] == "not-optimal"
            continue
        theta = model.cycle_.shape(np.linspace(0.0, 2 * np.pi, 16, endpoint=False))
        dM, true_dM = model.cost_.metric_derivative(theta, np.zeros(16)), nine.metric_derivative(theta)
        assert np.linalg.norm(dM - true_dM) < 0.4 * np.linalg.norm(true_dM)
        fpar, fp = cycle_parameterization(model.cycle_.coefficients_)
        truth = headroom_of(nine, trusted_subspace(fpar, fp, model.covariance), r["threshold"])
        assert r["verdict_kind"] != "not-optimal"
        assert abs(r["headroom"] - truth) < 0.006
