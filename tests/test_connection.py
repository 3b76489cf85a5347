"""ConnectionRegression (eq. 12-13) against a known analytic connection A(r) = A0 + A1 r (+ A2 r r)."""

import numpy as np
import pytest

from gaitlab.connection import ConnectionRegression, connection_features, count_cycles, cycle_units, interpolate_bins
from gaitlab.metric import MetricRegression


class EllipseCycle:
    """theta_i(phi) = a_i cos(phi + c_i), phase rate 1 (a LimitCycle stand-in)."""

    phase_rate_ = 1.0

    def __init__(self, d):
        self.amp = np.linspace(1.0, 0.6, d)
        self.off = np.linspace(0.0, np.pi / 2, d)

    def shape(self, phi):
        return self.amp * np.cos(np.asarray(phi, float)[..., None] + self.off)

    def derivative(self, phi):
        return -self.amp * np.sin(np.asarray(phi, float)[..., None] + self.off)


def synthetic(d, cycles, seed=0, noise=0.01, spread=0.1, quad=0.0, spc=200):
    """Samples near the cycle (smooth random offsets with exact derivatives) and xi = A(r) r_dot + noise."""
    rng = np.random.default_rng(seed)
    cyc = EllipseCycle(d)
    t = np.arange(cycles * spc) * 2 * np.pi / spc
    J = 12
    w = rng.uniform(0.15, 3.0, (d, J))
    ph = rng.uniform(0, 2 * np.pi, (d, J))
    s = spread / np.sqrt(J / 2) * rng.uniform(0.5, 1.5, (d, J))
    arg = w * t[:, None, None] + ph
    r = cyc.shape(t) + (s * np.sin(arg)).sum(-1)
    r_dot = cyc.derivative(t) + (s * w * np.cos(arg)).sum(-1)
    truth = np.random.default_rng(123)
    A0, A1 = truth.normal(size=(3, d)), truth.normal(size=(3, d, d))
    A2 = quad * truth.normal(size=(3, d, d, d))

    def A(x):
        return A0 + np.einsum("kij,...j->...ki", A1, x) + np.einsum("kijl,...j,...l->...ki", A2, x, x)

    def dA(x):
        return A1 + 2 * np.einsum("kijl,...l->...kij", A2, x)

    xi = np.einsum("nki,ni->nk", A(r), r_dot) + noise * rng.normal(size=(t.size, 3))
    return t, r, r_dot, xi, cyc, A, dA


PHI = np.linspace(0, 2 * np.pi, 40, endpoint=False)


def recovery_errors(d, cycles, seed=0):
    t, r, r_dot, xi, cyc, A, dA = synthetic(d, cycles, seed=seed)
    co = ConnectionRegression().fit(t, r, r_dot, xi, cyc).coefficients(PHI)
    th, thd = cyc.shape(PHI), cyc.derivative(PHI)
    return (
        np.abs(co.A - A(th)).max(),
        np.abs(co.dA - dA(th)).max(),
        np.abs(co.C - np.einsum("pki,pi->pk", A(th), thd)).max(),
        np.abs(co.B - np.einsum("pkij,pi->pkj", dA(th), thd)).max(),
    )


def test_recovers_A_and_dA_with_error_shrinking_in_cycles():
    few = np.array([recovery_errors(2, 8, seed) for seed in (0, 1)]).mean(0)
    many = np.array([recovery_errors(2, 32, seed) for seed in (0, 1)]).mean(0)
    eA, edA, eC, eB = many
    assert eA < 0.01 and edA < 0.1  # |A1| ~ 1: a few percent
    assert eC < 0.005 and eB < 0.05  # C = A(theta) theta_dot, B = dA(theta) theta_dot
    assert many[0] < 0.7 * few[0] and many[1] < 0.7 * few[1]


def test_recovers_d4_connection():
    eA, edA, eC, _ = recovery_errors(4, 40)
    assert eA < 0.03 and edA < 0.3 and eC < 0.01


def test_predict_is_eq12_at_own_phase_and_matches_truth_on_new_data():
    t, r, r_dot, xi, cyc, A, dA = synthetic(3, 30, quad=0.05)
    model = ConnectionRegression().fit(t, r, r_dot, xi, cyc)
    t2, r2, rd2, xi2, *_ = synthetic(3, 5, seed=7, quad=0.05)
    phase = t2 + 0.3  # any phase labels: eq. 12 is expanded at the sample's own phase
    co = model.coefficients(phase)
    delta, delta_dot = r2 - cyc.shape(phase), rd2 - cyc.derivative(phase)
    rc, rb, ra = model.radial_coefficients(phase)
    q = np.einsum("ni,nij,nj->n", delta, interpolate_bins(model.precision_, phase), delta)
    manual = (
        co.C
        + np.einsum("nkj,nj->nk", co.B, delta)
        + np.einsum("nki,ni->nk", co.A, delta_dot)
        + np.einsum("nkij,ni,nj->nk", co.dA, delta_dot, delta)
        + q[:, None] * (rc + np.einsum("nkj,nj->nk", rb, delta) + np.einsum("nki,ni->nk", ra, delta_dot))
    )
    np.testing.assert_allclose(model.predict(phase, r2, rd2), manual, rtol=1e-10, atol=1e-12)
    truth = np.einsum("nki,ni->nk", A(r2), rd2)
    pred = model.predict(t2, r2, rd2)
    rms = np.sqrt(np.mean((pred - truth) ** 2, axis=0))
    assert (rms < 0.05 * np.std(truth, axis=0)).all()


def test_predict_broadcasts_over_leading_axes():
    t, r, r_dot, xi, cyc, *_ = synthetic(2, 10)
    model = ConnectionRegression().fit(t, r, r_dot, xi, cyc)
    flat = model.predict(t[:400], r[:400], r_dot[:400])
    batched = model.predict(t[:400].reshape(2, 200), r[:400].reshape(2, 200, 2), r_dot[:400].reshape(2, 200, 2))
    np.testing.assert_allclose(batched.reshape(400, 3), flat)
    assert model.coefficients(np.zeros((4, 5))).dA.shape == (4, 5, 3, 2, 2)
    shared = model.predict(t[:200], r[:400].reshape(2, 200, 2), r_dot[:400].reshape(2, 200, 2))  # phase (200,)
    np.testing.assert_allclose(shared[0], flat[:200])
    with pytest.raises(ValueError, match=r"phase broadcastable.*phase \(7,\)"):
        model.predict(t[:7], r[:400].reshape(2, 200, 2), r_dot[:400].reshape(2, 200, 2))


def test_binned_fit_predict_is_the_design_times_the_coefficients_at_each_phase():
    """BinnedFit.predict (design rows times every Fourier term's coefficients, then the series) equals the
    coefficients interpolated at each phase (``at``) applied to the rows, on any leading axes."""
    t, r, r_dot, xi, cyc, *_ = synthetic(2, 10)
    fit = ConnectionRegression().fit(t, r, r_dot, xi, cyc).fit_
    X = np.random.default_rng(2).standard_normal((2, 150, fit.fourier.shape[1]))
    phase = t[:300].reshape(2, 150)
    direct = np.einsum("...p,...pq->...q", X, fit.at(phase))
    np.testing.assert_allclose(fit.predict(phase, X), direct, rtol=1e-12, atol=1e-12 * np.abs(direct).max())


def test_diagnostics_shapes_and_sizes():
    t, r, r_dot, xi, cyc, *_ = synthetic(2, 12)
    model = ConnectionRegression(phase_bins=16, smoothing_order=3).fit(t, r, r_dot, xi, cyc)
    assert model.phase_bins_.shape == (16,) and model.smoothing_order_ == 3
    assert model.conditioning_.shape == (16,) and (model.conditioning_ >= 1).all()
    assert model.residuals_.shape == (16, 3)
    assert 0.005 < model.residuals_.mean() < 0.02  # the xi noise is 0.01
    assert model.samples_per_bin_.sum() == t.size  # default window = bin width: each sample in one bin
    assert model.n_cycles_ == pytest.approx(12, abs=0.01)
    raw, smooth = model.bin_coefficients(), model.coefficients(model.phase_bins_)
    assert raw.dA.shape == (16, 3, 2, 2)
    assert np.abs(raw.C - smooth.C).max() < 0.1 * np.abs(smooth.C).max()  # Fourier smoothing of the bins


def test_refuses_too_few_cycles_with_count_needed():
    t, r, r_dot, xi, cyc, *_ = synthetic(8, 5)
    with pytest.raises(ValueError, match=r"d=8.*need at least \d+ cycles"):
        ConnectionRegression().fit(t, r, r_dot, xi, cyc)


def test_refuses_few_cycles_even_when_densely_sampled():
    t, r, r_dot, xi, cyc, *_ = synthetic(4, 4, spc=2000)  # 8000 samples, but every bin visited only 4 times
    with pytest.raises(ValueError, match=r"at least 6 cycles.*need at least 6 cycles"):
        ConnectionRegression().fit(t, r, r_dot, xi, cyc)
    t, r, r_dot, xi, cyc, *_ = synthetic(4, 7, spc=100)
    assert ConnectionRegression().fit(t, r, r_dot, xi, cyc).n_cycles_ == pytest.approx(7, abs=0.02)


def test_rejects_bad_inputs():
    t, r, r_dot, xi, cyc, *_ = synthetic(2, 6)
    bad = xi.copy()
    bad[10, 1] = np.nan
    with pytest.raises(ValueError, match=r"xi: 1 non-finite rows \(first rows \[10\]\)"):
        ConnectionRegression().fit(t, r, r_dot, bad, cyc)
    with pytest.raises(ValueError, match="r_dot"):
        ConnectionRegression().fit(t, r, r_dot[:, :1], xi, cyc)
    with pytest.raises(ValueError, match="xi"):
        ConnectionRegression().fit(t, r, r_dot, xi[:-1], cyc)
    with pytest.raises(ValueError, match="smoothing_order"):
        ConnectionRegression(phase_bins=8, smoothing_order=9).fit(t, r, r_dot, xi, cyc)
    with pytest.raises(ValueError, match="window"):
        ConnectionRegression(window=7.0).fit(t, r, r_dot, xi, cyc)


def test_ridge_choice_beats_least_squares_on_held_out_data_when_ill_posed():
    t, r, r_dot, xi, cyc, A, _ = synthetic(4, 12, noise=0.2, spread=0.05)
    t2, r2, rd2, *_ = synthetic(4, 6, seed=3, noise=0.0, spread=0.05)
    truth = np.einsum("nki,ni->nk", A(r2), rd2)
    cv = ConnectionRegression().fit(t, r, r_dot, xi, cyc)
    ols = ConnectionRegression(ridge=0.0).fit(t, r, r_dot, xi, cyc)
    assert cv.ridge_ > 0
    err = [np.mean((m.predict(t2, r2, rd2) - truth) ** 2) for m in (cv, ols)]
    assert err[0] < err[1]


def test_count_cycles():
    phase = np.concatenate([np.linspace(0, 4 * np.pi, 400), np.linspace(0, 2 * np.pi, 200)])
    assert count_cycles(phase) == pytest.approx(3.0, abs=1e-9)
    assert count_cycles(np.mod(np.linspace(0, 10 * np.pi, 1000), 2 * np.pi)) == pytest.approx(5.0, abs=1e-9)


def test_default_window_widens_where_the_phase_runs_fast():
    t, r, r_dot, xi, cyc, A, dA = synthetic(2, 12, seed=3)
    wrapped = np.mod(t, 2 * np.pi)
    fast = (wrapped > 1.0) & (wrapped < 2.0)
    keep = ~fast | (np.arange(t.size) % 4 == 0)  # a quarter of the samples where the phase runs 4x faster
    t, r, r_dot, xi = t[keep], r[keep], r_dot[keep], xi[keep]
    narrow = 2 * np.pi * ConnectionRegression.TARGET_PER_UNKNOWN * 9 / t.size
    with pytest.raises(ValueError, match="phase bin"):
        ConnectionRegression(window=narrow).fit(t, r, r_dot, xi, cyc)
    reg = ConnectionRegression().fit(t, r, r_dot, xi, cyc)
    assert reg.window_ > narrow
    assert reg.samples_per_bin_.min() >= ConnectionRegression.MIN_PER_UNKNOWN * 9
    phi = np.linspace(1.0, 2.0, 5)
    assert np.abs(reg.coefficients(phi).A - A(cyc.shape(phi))).max() < 0.05


def test_refit_without_diagnostics_solves_the_same_normal_equations():
    """A coefficients-only refit (the bootstrap's) with a fit's own settings gives that fit's coefficients."""
    t, r, r_dot, xi, cyc, *_ = synthetic(3, 16, seed=4)
    full = ConnectionRegression().fit(t, r, r_dot, xi, cyc)
    lean = ConnectionRegression(
        phase_bins=full.phase_bins_.size,
        window=full.window_,
        smoothing_order=full.smoothing_order_,
        ridge=full.ridge_,
        diagnostics=False,
    ).fit(t, r, r_dot, xi, cyc)
    a, b = full.coefficients(PHI), lean.coefficients(PHI)
    for name in ("C", "B", "A", "dA"):
        np.testing.assert_allclose(
            getattr(b, name), getattr(a, name), rtol=1e-8, atol=1e-10 * np.abs(getattr(a, name)).max()
        )
    assert lean.conditioning_ is None and lean.fit_.heldout_r2 is None and lean.fit_.bin_std_errors is None
    with pytest.raises(ValueError, match="ridge and smoothing_order"):
        ConnectionRegression(diagnostics=False).fit(t, r, r_dot, xi, cyc)


def _repeat_units(units, weights):
    """Row indices of the data with unit u repeated weights[u] times (integer weights)."""
    return np.concatenate([np.flatnonzero(units == u) for u in range(units.max() + 1) for _ in range(int(weights[u]))])


def test_exact_replicates_equal_refits_on_repeated_cycles():
    """MetricRegression (the same engine; its design, unlike the connection's radial metric, is fixed by
    the cycle) with a synthetic response."""
    t, r, r_dot, xi, cyc, *_ = synthetic(2, 12, seed=3)
    xi = xi[:, 0] ** 2
    model = MetricRegression(exact_replicates=True).fit(t, r, r_dot, xi, cyc)
    units = cycle_units(t)
    weights = np.random.default_rng(0).integers(0, 3, (3, model.n_units_)).astype(float)
    weights[:, 0] = 1.0  # every phase bin keeps samples
    replicas = model.bootstrap_coefficients(weights, exact=True)
    for w, rep in zip(weights, replicas, strict=True):
        rows = _repeat_units(units, w)
        refit = MetricRegression(
            phase_bins=model.phase_bins_.size,
            window=model.window_,
            smoothing_order=model.smoothing_order_,
            ridge=model.ridge_,
            diagnostics=False,
        ).fit(t[rows], r[rows], r_dot[rows], xi[rows], cyc)
        np.testing.assert_allclose(rep, refit.fit_.fourier, rtol=1e-8, atol=1e-8 * np.abs(rep).max())
    assert np.abs(replicas[0] - model.fit_.fourier).max() > 1e-3 * np.abs(model.fit_.fourier).max()


def test_one_step_replicates_leave_a_cycle_out_like_the_exact_refit():
    """Weights that drop one cycle: the one-step replicate is that cycle's leave-one-out fit (the units'
    influences carry their leverage, Woodbury), against the exact re-solve without it. The residuals alone
    (no leverage) miss most of the change (76 % median error measured); what is left is the standardization
    and ridge the exact re-solve recomputes."""
    t, r, r_dot, xi, cyc, *_ = synthetic(2, 12, seed=4)
    model = ConnectionRegression(exact_replicates=True).fit(t, r, r_dot, xi, cyc)
    U = model.n_units_
    drop_one = np.ones((U, U)) - np.eye(U)
    change = model.bootstrap_coefficients(drop_one, exact=True) - model.fit_.fourier
    error = model.bootstrap_coefficients(drop_one) - model.fit_.fourier - change
    relative = np.abs(error).reshape(U, -1).max(1) / np.abs(change).reshape(U, -1).max(1)
    assert np.median(relative) < 0.08 and relative.max() < 0.2


def test_replicates_are_fitted_copies_with_replicate_coefficients():
    t, r, r_dot, xi, cyc, *_ = synthetic(2, 10, seed=5)
    model = ConnectionRegression().fit(t, r, r_dot, xi, cyc)
    weights = np.ones((2, model.n_units_))
    weights[1, :3] = 0.0
    reps = model.replicates(weights)
    np.testing.assert_allclose(reps[0].coefficients(PHI).A, model.coefficients(PHI).A, atol=1e-12)
    assert not np.allclose(reps[1].coefficients(PHI).A, model.coefficients(PHI).A)
    with pytest.raises(ValueError, match="weights"):
        model.bootstrap_coefficients(np.ones((2, model.n_units_ + 1)))
    with pytest.raises(ValueError, match="exact_replicates"):
        model.bootstrap_coefficients(weights, exact=True)


def test_noise_correction_makes_the_normal_matrix_unbiased():
    d, n = 2, 400_000
    rng = np.random.default_rng(0)
    z = 0.1 * rng.normal(size=(n, 2 * d)) + 0.05
    var = np.array([0.03, 0.02, 0.05, 0.04]) ** 2
    noisy = z + np.sqrt(var) * rng.normal(size=z.shape)
    G = (lambda X: X.T @ X)(connection_features(z[:, :d], z[:, d:]))
    Gn = (lambda X: X.T @ X)(connection_features(noisy[:, :d], noisy[:, d:]))
    Gh = ConnectionRegression.noise_correction(d, var[:d], var[d:])(Gn)
    scale = np.sqrt(np.outer(np.diag(G), np.diag(G)))
    assert np.abs((Gn - G) / scale).max() > 0.05  # the attenuation the correction removes
    assert np.abs((Gh - G) / scale).max() < 0.005  # sampling error only (n = 4e5)


def test_errors_in_variables_fit_is_unbiased_under_known_regressor_noise():
    """Linear regression with noisy regressors: least squares attenuates A; the corrected fit does not."""
    ratios = {False: [], True: []}
    for seed in range(4):
        t, r, r_dot, xi, cyc, A, _ = synthetic(2, 40, seed=seed, spread=0.1)
        rng = np.random.default_rng(100 + seed)
        noise_r, noise_rd = 0.03, 0.1
        r_obs = r + noise_r * rng.normal(size=r.shape)
        rd_obs = r_dot + noise_rd * rng.normal(size=r.shape)
        for corrected in (False, True):
            model = ConnectionRegression(ridge=1e-6).fit(
                t, r_obs, rd_obs, xi, cyc, noise=(noise_r**2, noise_rd**2) if corrected else None
            )
            true_A = A(cyc.shape(PHI))
            ratios[corrected].append(np.sum(model.coefficients(PHI).A * true_A) / np.sum(true_A**2))
    assert np.mean(ratios[False]) < 0.97  # attenuated toward zero
    assert abs(np.mean(ratios[True]) - 1.0) < 0.03  # small-sample bias of the corrected solve ~1 %
