"""Phaser and baseline phase estimators against oscillators whose phase is known exactly."""

import warnings

import numpy as np
import pytest

from gaitlab.phase import Phaser, analytic_signal, circular_rms_error, hilbert_phase, kralemann_phase

SPC = 100  # samples per cycle
DT = 2 * np.pi / SPC


def true_phase(seed: int, cycles: float = 30, sigma: float = 0.05) -> np.ndarray:
    """Phase oscillator with phase noise: d psi = dt + sigma dW (psi is the exact asymptotic phase)."""
    rng = np.random.default_rng(seed)
    n = int(cycles * SPC)
    steps = DT + sigma * np.sqrt(DT) * rng.standard_normal(n - 1)
    return np.cumsum(np.concatenate([[rng.uniform(0, 2 * np.pi)], steps]))


def nonlinear_observation(psi: np.ndarray, b: float = 0.5) -> np.ndarray:
    """Channels of a non-uniformly turning angle phi = psi + b sin psi through nonlinear observations."""
    phi = psi + b * np.sin(psi)
    return np.column_stack([np.cos(phi) + 0.3 * np.cos(2 * phi), np.tanh(2 * np.sin(phi)), np.cos(phi - 1) ** 3])


def quiet_fit(*args, **kwargs) -> Phaser:
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # clean data must not warn
        return Phaser(**kwargs).fit(*args)


def test_circular_rms_error_closed_form():
    true = np.linspace(0, 40, 1000)
    assert circular_rms_error(true + 2.5 + 4 * np.pi, true) == pytest.approx(0.0, abs=1e-12)
    signs = np.where(np.arange(1000) % 2 == 0, 1.0, -1.0)
    assert circular_rms_error(true + 1.0 + 0.1 * signs, true) == pytest.approx(0.1, rel=1e-9)
    with pytest.raises(ValueError, match="same shape"):
        circular_rms_error(true[:5], true)


def test_analytic_signal_has_no_edge_artifact():
    t = np.arange(2063) * DT / 2  # 10.3 cycles of 200 samples: the ends do not match
    a = analytic_signal(np.cos(t + 0.4))
    assert np.max(np.abs(np.angle(a * np.exp(-1j * (t + 0.4))))) < 0.03
    assert np.max(np.abs(np.abs(a) - 1)) < 0.03


def test_analytic_signal_at_uneven_times():
    """Jittered sample times (steps 0.1..1.9 x the mean): with the times the angle follows the cosine's own
    phase, as on even sampling; without them the Hilbert transform sees a distorted signal."""
    rng = np.random.default_rng(5)
    t = np.cumsum(DT * (1 + 0.9 * rng.uniform(-1, 1, 3000)))
    a, blind = analytic_signal(np.cos(t), t), analytic_signal(np.cos(t))
    inner = slice(200, -200)  # away from the ends
    error, blind_error = (np.sqrt(np.mean(np.angle(s * np.exp(-1j * t))[inner] ** 2)) for s in (a, blind))
    assert error < 0.01 and blind_error > 5 * error


def test_phaser_on_uneven_sampling_matches_even_sampling():
    """The nonlinear oscillator observed at jittered times: the phase error stays at the even-sampling level."""
    rng = np.random.default_rng(6)
    n = 30 * SPC
    even = np.arange(n) * DT
    jittered = np.cumsum(DT * (1 + 0.9 * rng.uniform(-1, 1, n)))
    errors = []
    for t in (even, jittered):
        X = nonlinear_observation(t) + 0.02 * rng.standard_normal((n, 3))
        errors.append(circular_rms_error(Phaser().fit_transform([X], [t]), t))
    assert errors[1] < 0.05 and errors[1] < 1.5 * errors[0]


def test_phaser_beats_hilbert_on_held_out_nonlinear_oscillator():
    phaser = quiet_fit([nonlinear_observation(true_phase(0))])
    psi = true_phase(1)
    X = nonlinear_observation(psi)
    err = circular_rms_error(phaser.transform(X), psi)
    err_hilbert = circular_rms_error(hilbert_phase(X), psi)
    assert err < 0.05
    assert err < 0.5 * err_hilbert
    assert circular_rms_error(kralemann_phase(X), psi) < err_hilbert


def test_non_uniform_phase_speed_is_corrected():
    """phi = psi + 0.5 sin psi turns at a phase-dependent speed; the estimate must be psi, not phi."""
    psi = true_phase(2)
    phi = psi + 0.5 * np.sin(psi)
    X = np.column_stack([np.cos(phi), np.sin(phi)])
    raw = circular_rms_error(phi, psi)  # what an estimator that does not correct would get
    phaser = quiet_fit([X[: len(X) // 2]])
    err = circular_rms_error(phaser.transform(X[len(X) // 2 :]), psi[len(X) // 2 :])
    assert raw > 0.3
    assert err < 0.04
    assert phaser.correction_.order >= 1 or min(c.order for c in phaser.channel_corrections_) >= 1


def test_output_is_unwrapped_and_trials_are_concatenated():
    trials = [nonlinear_observation(true_phase(s, cycles=12)) for s in (3, 4)]
    phaser = quiet_fit(trials)
    out = phaser.fit_transform(trials)
    assert np.allclose(out, phaser.transform(trials))
    assert out.shape == (sum(len(x) for x in trials),)
    first = out[: len(trials[0])]
    assert np.ptp(first) > 2 * np.pi * 10  # unwrapped across ~12 cycles
    assert np.all(np.diff(first) > -0.5)
    assert phaser.quality_["cycles_per_trial"] == pytest.approx([12, 12], abs=1.0)


@pytest.mark.parametrize("section, zero_at", [(0, -np.pi / 2), (1, 0.0)])
def test_section_sets_phase_zero(section, zero_at):
    """Phase zero is the upward zero crossing of the section channel: cos psi crosses at psi = -pi/2, sin psi
    at psi = 0."""
    psi = true_phase(5, sigma=0.02)
    X = np.column_stack([np.cos(psi), np.sin(psi)])
    est = quiet_fit([X], section=section).transform(X)
    offset = np.angle(np.mean(np.exp(1j * (est - (psi - zero_at)))))
    assert abs(offset) < 0.05


def test_warns_on_short_data():
    X = nonlinear_observation(true_phase(6, cycles=4))
    with pytest.warns(UserWarning, match="fewer than 7 cycles"):
        phaser = Phaser().fit([X])
    assert any("fewer than" in w for w in phaser.warnings_)


def test_warns_on_noise():
    X = np.random.default_rng(7).standard_normal((3000, 3))
    with pytest.warns(UserWarning, match="not rhythmic"):
        phaser = Phaser().fit([X])
    assert phaser.quality_["phase_rate_cv"] > 0.5


def test_diagnose_flags_reversal_and_pause():
    n = 30 * SPC
    step = np.full(n, DT)
    step[1500:1600] = -DT  # one cycle backwards
    psi = np.cumsum(step)
    amp = np.ones(n)
    amp[2200:2300] = 0.02  # a pause
    train = np.column_stack([np.cos(np.arange(n) * DT), np.sin(np.arange(n) * DT)])
    diag = quiet_fit([train]).diagnose(np.column_stack([amp * np.cos(psi), amp * np.sin(psi)]))
    assert diag.reversal[1515:1585].mean() > 0.9
    assert diag.reversal[:1450].mean() < 0.02 and diag.reversal[1650:2150].mean() < 0.02
    assert diag.pause[2210:2290].mean() > 0.9
    assert diag.pause[:2150].mean() < 0.05
    with pytest.warns(UserWarning, match="reversals"):
        Phaser().fit([np.column_stack([amp * np.cos(psi), amp * np.sin(psi)])])


def test_non_convex_cycle_is_not_a_reversal():
    """A harmonic-rich cycle whose channel-space angle wobbles backwards within the cycle is still forward."""
    psi = true_phase(9, sigma=0.02)
    X = np.column_stack(
        [np.cos(psi) + 0.5 * np.cos(2 * psi) + 0.25 * np.sin(3 * psi), np.sin(psi) - 0.4 * np.sin(2 * psi)]
    )
    phaser = quiet_fit([X])  # no reversal (or other) warning
    assert phaser.quality_["reversal_fraction"] < 0.01
    assert circular_rms_error(phaser.transform(X), psi) < 0.03


def test_bad_input_raises():
    X = nonlinear_observation(true_phase(8, cycles=10))
    with pytest.raises(ValueError, match="constant"):
        Phaser().fit([np.column_stack([X[:, 0], np.ones(len(X))])])
    with pytest.raises(ValueError, match="rows 5..5"):
        Y = X.copy()
        Y[5, 1] = np.nan
        Phaser().fit([Y])
    phaser = quiet_fit([X])
    with pytest.raises(ValueError, match="2 channels; the Phaser was fitted on 3"):
        phaser.transform(X[:, :2])
    with pytest.raises(ValueError, match="section"):
        Phaser(section=3).fit([X])
    with pytest.raises(ValueError, match="not fitted"):
        Phaser().transform(X)


# ------------------------------------------------------------------------- on the simulator
@pytest.fixture(scope="module")
def simulated():
    simulate = pytest.importorskip("gaitlab.simulate").simulate
    from gaitlab import gaits
    from gaitlab.swimmer import Swimmer

    gait = gaits.Gait(*gaits.circle(1.0, gaits.Fourier(2, 3)))
    swimmer = Swimmer(3)
    return gait, simulate(swimmer, gait, 15, seed=11, trials=2), simulate(swimmer, gait, 30, seed=12)


def test_phaser_on_simulator_within_0p1_rad(simulated):
    from gaitlab.table import validate

    _, train, test = simulated
    phaser = quiet_fit(validate(train))  # a TrajectoryTable: its shape columns are the channels
    assert len(phaser.quality_["cycles_per_trial"]) == 2
    in_sample = phaser.transform(validate(train))  # per trial, in row order
    assert np.allclose(Phaser().fit_transform(validate(train)), in_sample)
    for k in (0, 1):
        rows = train["trial"].to_numpy() == k
        assert circular_rms_error(in_sample[rows], train["phase"].to_numpy()[rows]) < 0.1
    est = phaser.transform(validate(test))
    err = circular_rms_error(est, test["phase"].to_numpy())
    assert err < 0.1
    assert err < circular_rms_error(hilbert_phase(test[["r0", "r1"]].to_numpy()), test["phase"].to_numpy())
    assert phaser.quality_["phase_rate_units"] == "rad/s"
    assert phaser.quality_["mean_phase_rate"] == pytest.approx(1.0, rel=0.03)


def test_channels_off_the_rhythm_get_no_weight():
    """Two oscillating channels beside four slowly drifting, smaller noise channels (joints held still): the
    largest channel sets the rhythm."""
    psi = true_phase(5)
    rng = np.random.default_rng(5)
    drift = np.cumsum(rng.normal(size=(psi.size, 4)), axis=0) * 0.01  # random walks: no rhythm
    X = np.column_stack([drift[:, :2], np.cos(psi), np.sin(psi) + 0.1 * np.cos(2 * psi), drift[:, 2:]])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ph = Phaser().fit([X])
    assert ph.rhythmic_.tolist() == [False, False, True, True, False, False]
    assert np.all(np.abs(ph.weights_[[0, 1, 4, 5]]) == 0)
    assert any("do not oscillate at the gait's rhythm" in str(w.message) for w in caught)
    assert circular_rms_error(ph.transform(X), psi) < 0.1


def test_a_recording_too_short_for_a_phase_is_an_input_error_naming_its_cycles():
    """Under 2 cycles the phase has no held-out cycles to choose its correction's order: a plain InputError
    (was LinAlgError 'Singular matrix' or ValueError 'All-NaN slice'); from 2.4 cycles on it fits."""
    from gaitlab.errors import InputError

    rng = np.random.default_rng(0)
    for n, fits in ((16, False), (50, False), (200, False), (480, True), (560, True)):
        t = np.arange(n) * 0.01
        ph = 2 * np.pi * t / 2.0
        X = np.c_[np.cos(ph), np.sin(ph), np.cos(2 * ph)] + 0.01 * rng.standard_normal((n, 3))
        if fits:
            phase = Phaser().fit([X], [t]).transform(X, t)
            assert circular_rms_error(phase, ph) < 0.2  # rad, against the simulated phase
        else:
            with pytest.raises(InputError, match=r"too short for a phase estimate: .* cycles; at least 2"):
                Phaser().fit([X], [t])


def test_order_selection_over_a_single_cycle_returns_the_smallest_order():
    from gaitlab.fourier import select_order

    phi = np.linspace(0, 2 * np.pi, 50, endpoint=False)
    order, errors = select_order(phi, np.cos(phi), np.zeros(50, dtype=int), max_order=4, min_order=1)
    assert order == 1 and np.isnan(errors).all()
