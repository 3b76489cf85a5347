"""Modified bodies (gaitlab.bodies) and the simulator's departures, each against independent truth: the
ideal swimmer in the limits (k = 2, lag 0, no spring), homogeneity, an independent force balance, the lag
ODE's closed-form periodic response, exact sums of the spring's power, finite differences of the
efficiency, noise statistics over many seeds."""

import numpy as np
import pytest

from gaitlab import efficiency, se2
from gaitlab.bodies import Body, Departures, lag_filter, lag_filter_adjoint, lagged_steps
from gaitlab.gaits import Fourier, Gait, circle, parse_gait_spec, serpenoid
from gaitlab.power import cycle_cost, describe_negative_work, drawn_power
from gaitlab.simulate import simulate
from gaitlab.swimmer import Swimmer
from gaitlab.table import from_frame, read_table, write_table

THREE = Swimmer(3)
CIRCLE = Gait(*circle(1.0))
RNG = np.random.default_rng(20261215)


def closed(gait, samples):
    return gait.shape(np.linspace(0.0, 2 * np.pi, samples + 1))


# ------------------------------------------------------------------------------------------ settings
def test_departures_validation_and_round_trip():
    d = Departures(drag_exponent=3, lag_cycles=0.1, joint_stiffness=0.5, noise_correlation_cycles=0.02)
    assert Departures.from_dict(d.to_dict()) == d and Departures.from_dict(None) == Departures()
    assert Departures().body_is_ideal and not d.body_is_ideal
    for bad, word in [
        ({"drag_exponent": 1.5}, "drag_exponent"),
        ({"lag_cycles": -0.1}, "lag_cycles"),
        ({"joint_stiffness": np.nan}, "joint_stiffness"),
        ({"noise_correlation_cycles": True}, "noise"),
    ]:
        with pytest.raises(ValueError, match=word):
            Departures(**bad)
    with pytest.raises(ValueError, match="keys among"):
        Departures.from_dict({"mass": 1.0})
    with pytest.raises(ValueError, match="negative_work"):
        Body(THREE, negative_work="some")


def test_negative_work_rules():
    """Closed forms of the cycle cost with recovery (gaitlab.power) and its derivative against differences."""
    p = np.array([-2.0, -0.5, 0.0, 0.25, 4.0])
    dt = np.array([0.1, 0.2, 0.3, 0.2, 0.2])
    e_plus, e_minus = 0.25 * 0.2 + 4.0 * 0.2, 2.0 * 0.1 + 0.5 * 0.2
    rate = np.sqrt(0.25) * 0.2 + 2.0 * 0.2
    assert cycle_cost(p, dt, 2, "none") == pytest.approx(rate, rel=1e-15)
    assert cycle_cost(p, dt, 2, "full") == pytest.approx(np.sqrt(1 - e_minus / e_plus) * rate, rel=1e-15)
    assert cycle_cost(p, dt, 3, 0.25) == pytest.approx(
        (1 - 0.25 * e_minus / e_plus) ** (1 / 3) * (0.25 ** (1 / 3) * 0.2 + 4 ** (1 / 3) * 0.2), rel=1e-15
    )
    assert np.allclose(drawn_power(p, "full", dt), np.maximum(p, 0) * (1 - e_minus / e_plus))
    assert np.array_equal(drawn_power(p, "none", dt), np.maximum(p, 0))
    spring_only = np.array([1.0, -1.0, 2.0, -2.0])  # no dissipation: full recovery costs nothing
    assert cycle_cost(spring_only, np.ones(4), 2, "full") == pytest.approx(0.0, abs=1e-15)
    q = np.array([-1.3, 0.7, 2.0, -0.2, 0.9])
    for rule in ("none", "full", 0.4):
        _, grad = cycle_cost(q, dt, 3, rule, derivative=True)
        for i in range(q.size):
            e = np.zeros(q.size)
            e[i] = 1e-7
            fd = (cycle_cost(q + e, dt, 3, rule) - cycle_cost(q - e, dt, 3, rule)) / 2e-7
            assert grad[i] == pytest.approx(fd, rel=1e-6, abs=1e-9)
    assert "nothing" in describe_negative_work("none") and "0.3" in describe_negative_work(0.3)
    for bad in ("most", 1.5, -0.1, True):
        with pytest.raises(ValueError, match="negative_work"):
            drawn_power(p, bad)


# ------------------------------------------------------------------------------------------ drag law
@pytest.mark.parametrize("links,frame", [(3, "com"), (4, "tail"), (5, "middle")])
def test_quadratic_exponent_is_the_ideal_swimmer(links, frame):
    """The Newton force balance and its derivatives at k = 2 equal the swimmer's A r_dot, r_dot^T M r_dot
    and their analytic derivatives (the general path is exercised, not the k = 2 shortcut)."""
    sw = Swimmer(links, frame=frame)
    r, v = RNG.normal(size=(40, sw.dim)), RNG.normal(size=(40, sw.dim))
    out = Body(sw)._nonlinear(r, v, derivatives=True)
    A, M, dA, dM = sw.derivatives(r)
    assert np.allclose(out["xi"], np.einsum("naj,nj->na", A, v), rtol=0, atol=1e-12)
    assert np.allclose(out["power"], np.einsum("ni,nij,nj->n", v, M, v), rtol=1e-12, atol=0)
    assert np.allclose(out["dxi_drdot"], A, rtol=0, atol=1e-12)
    assert np.allclose(out["dpower_drdot"], 2 * np.einsum("nij,nj->ni", M, v), rtol=0, atol=1e-12)
    assert np.allclose(out["dxi_dr"], np.einsum("naij,ni->naj", dA, v), rtol=0, atol=1e-8)
    assert np.allclose(out["dpower_dr"], np.einsum("ni,nijk,nj->nk", v, dM, v), rtol=0, atol=1e-8)
    shapes = closed(Gait(*serpenoid(sw.dim, 0.8, 1.0)), 200)
    ideal, body = sw.evaluate_cycle(shapes), Body(sw).evaluate_cycle(shapes)
    assert np.allclose(body.displacement, ideal.displacement, rtol=0, atol=1e-15)
    assert abs(body.cost - ideal.cost) < 1e-12 * ideal.cost


@pytest.mark.parametrize("k", [2.5, 3.0, 4.0])
def test_drag_law_homogeneity(k):
    """xi is homogeneous of degree 1 in r_dot (odd: reversing the stroke reverses the motion) and the
    power of degree k; the power is positive."""
    body = Body(Swimmer(4), Departures(drag_exponent=k))
    r, v = RNG.normal(size=(30, 3)), RNG.normal(size=(30, 3))
    xi, p = body.body_velocity(r, v), body.dissipation(r, v)
    assert np.allclose(body.body_velocity(r, 2 * v), 2 * xi, rtol=1e-12, atol=1e-15)
    assert np.allclose(body.body_velocity(r, -v), -xi, rtol=1e-12, atol=1e-15)
    assert np.allclose(body.dissipation(r, 2 * v), 2**k * p, rtol=1e-12)
    assert np.all(p > 0) and np.all(body.body_velocity(r, 0 * v) == 0)


def test_drag_law_balances_forces_independently():
    """At the solved body velocity the drag on every link, computed here from link poses and finite
    differences of them along r_dot (not the body's velocity rows), has zero net force and torque; the same
    drag at the linear (k = 2) velocity does not balance."""
    k, sw = 3.0, Swimmer(4, frame="com")
    body = Body(sw, Departures(drag_exponent=k))
    L, x, w = sw.total_length / sw.links, *np.polynomial.legendre.leggauss(body.nodes)
    for _ in range(5):
        r, v = RNG.normal(size=3), RNG.normal(size=3)
        poses = sw.link_poses(r)
        rel_vel = (sw.link_poses(r + 1e-6 * v) - sw.link_poses(r - 1e-6 * v)) / 2e-6  # body frame

        def net(xi, poses=poses, rel_vel=rel_vel):
            force, torque = np.zeros(2), 0.0
            for (cx, cy, a), (dcx, dcy, da) in zip(poses, rel_vel, strict=True):
                e, n = np.array([np.cos(a), np.sin(a)]), np.array([-np.sin(a), np.cos(a)])
                for s, ws in zip(0.5 * L * x, 0.5 * L * w, strict=True):
                    p = np.array([cx, cy]) + s * e
                    vel = xi[:2] + xi[2] * np.array([-p[1], p[0]]) + np.array([dcx, dcy]) + s * da * n
                    ut, un = vel @ e, vel @ n
                    f = -ws * (np.abs(ut) ** (k - 2) * ut * e + sw.drag_ratio * np.abs(un) ** (k - 2) * un * n)
                    force += f
                    torque += p[0] * f[1] - p[1] * f[0]
            return np.array([*force, torque])

        xi = body.body_velocity(r, v)
        scale = np.abs(net(np.zeros(3))).max()
        assert np.abs(net(xi)).max() < 1e-7 * scale
        assert np.abs(net(sw.connection(r) @ v)).max() > 1e-3 * scale


def test_drag_law_quadrature_converges():
    """The lateral drag's Gauss-Legendre rule converges as nodes are added (cycle efficiency at k = 3)."""
    shapes = closed(CIRCLE, 128)
    eff = [
        float(Body(THREE, Departures(drag_exponent=3), nodes=n).evaluate_cycle(shapes).efficiency) for n in (4, 8, 32)
    ]
    assert abs(eff[1] - eff[2]) < 1e-3 * abs(eff[2]) and abs(eff[1] - eff[2]) < abs(eff[0] - eff[2])


# ------------------------------------------------------------------------------------------ lag
def test_lag_filter_is_the_lag_ode_periodic_response():
    """For a sinusoidal quasi-static velocity u = cos(w t) the periodic solution of tau xi' = u - xi is
    Re(e^{iwt} / (1 + i w tau)); the filter's segment integrals converge to its integrals at second order."""
    tau_cycles = 0.12
    errors = []
    for K in (64, 128, 256):
        t = np.linspace(0.0, 2 * np.pi, K + 1)  # one cycle, w = 1
        exact_u = np.diff(np.sin(t))  # integral of cos over each segment: the quasi-static steps
        steps = np.stack([exact_u, np.zeros(K), np.zeros(K)], -1)
        y = lag_filter(steps, tau_cycles)[:, 0]
        H = 1.0 / (1.0 + 1j * tau_cycles * 2 * np.pi)
        truth = np.real(H * (np.exp(1j * t[1:]) - np.exp(1j * t[:-1])) / 1j)
        errors.append(np.abs(y - truth).max() / np.abs(truth).max())
    assert errors[-1] < 1e-4 and errors[0] / errors[1] > 3.5 and errors[1] / errors[2] > 3.5


def test_lag_periodic_state_matches_a_long_run_and_limits():
    steps = RNG.normal(size=(50, 3))
    lag = 0.3
    y = lag_filter(steps, lag)
    run = lagged_steps(np.tile(steps, (40, 1)), lag, 1.0 / 50, np.zeros(3))  # from rest, 40 cycles
    assert np.abs(run[-50:] - y).max() < 1e-12 and np.abs(run[:50] - y).max() > 1e-3
    assert np.allclose(y.sum(0), steps.sum(0), atol=1e-12)  # DC gain 1
    assert np.array_equal(lag_filter(steps, 0.0), steps)
    assert np.abs(lag_filter(steps, 1e-9) - steps).max() < 1e-6  # continuous at lag -> 0
    w = RNG.normal(size=(50, 3))  # adjoint: <F s, w> = <s, F^T w>
    assert abs(np.sum(y * w) - np.sum(steps * lag_filter_adjoint(w, lag))) < 1e-12


def test_lag_simulation_matches_its_periodic_steady_state():
    """Noise-free simulation of a lagged body: every cycle's displacement equals the periodic steady state
    (the run starts in it), and a lag of 1e-9 cycle reproduces today's trajectory."""
    dep = Departures(lag_cycles=0.15)
    spc, cycles = 100, 4
    df = simulate(THREE, CIRCLE, cycles, seed=0, noise_scale=0.0, samples_per_cycle=spc, departures=dep)
    p = df[["x", "y", "theta"]].to_numpy()[::spc]
    per_cycle = se2.compose(se2.inverse(p[:-1]), p[1:])
    truth = Body(THREE, dep).evaluate_cycle(closed(CIRCLE, 2 * spc)).displacement
    ideal = THREE.evaluate_cycle(closed(CIRCLE, 2 * spc)).displacement
    assert np.abs(per_cycle - truth).max() < 1e-6 * np.abs(truth).max()
    assert np.abs(truth - ideal).max() > 1e-4 * np.abs(truth).max()  # the lag does change the motion
    base = simulate(THREE, CIRCLE, 3, seed=4)
    tiny = simulate(THREE, CIRCLE, 3, seed=4, departures=Departures(lag_cycles=1e-9))
    assert np.abs(base[["x", "y", "theta"]].to_numpy() - tiny[["x", "y", "theta"]].to_numpy()).max() < 1e-6


# ------------------------------------------------------------------------------------------ spring
def test_spring_power_is_signed_and_zero_over_a_cycle():
    ks = 0.3
    body = Body(THREE, Departures(joint_stiffness=ks))
    phi = np.linspace(0.0, 2 * np.pi, 2001)
    r, v = CIRCLE.shape(phi), CIRCLE.velocity(phi)
    spring = body.power(r, v) - np.einsum("ni,nij,nj->n", v, THREE.metric(r), v)
    assert np.allclose(spring, ks * np.sum(r * v, -1), atol=1e-12)
    gait = Gait(*serpenoid(2, 1.0, 1.0))
    df = simulate(
        THREE, gait, 3, seed=1, noise_scale=0.0, samples_per_cycle=400, departures=Departures(joint_stiffness=ks)
    )
    t, power = df["t"].to_numpy(), df["power"].to_numpy()
    rr, rd = df[["r0", "r1"]].to_numpy(), df[["rdot0", "rdot1"]].to_numpy()
    dissipation = power - ks * np.sum(rr * rd, -1)
    cycle = slice(0, 401)
    assert abs(np.trapezoid(power[cycle] - dissipation[cycle], t[cycle])) < 1e-5 * np.trapezoid(
        dissipation[cycle], t[cycle]
    )
    assert (power < 0).mean() > 0.05 and np.all(dissipation > 0)
    table = from_frame(df)  # signed power is accepted
    assert table.has_power and table.power().min() < 0


def test_spring_cost_follows_the_negative_work_rule():
    shapes = closed(Gait(*serpenoid(2, 1.0, 1.0)), 256)
    costs = {
        rule: float(Body(THREE, Departures(joint_stiffness=0.3), negative_work=rule).evaluate_cycle(shapes).cost)
        for rule in ("none", 0.5, "full")
    }
    ideal = float(THREE.evaluate_cycle(shapes).cost)
    assert costs["none"] > costs[0.5] > costs["full"] > 0
    assert costs["none"] > ideal  # without recovery the spring's returned energy is lost
    # with full recovery the energy drawn is the dissipation: P_draw integrates to the ideal swimmer's work
    body = Body(THREE, Departures(joint_stiffness=0.3), negative_work="full")
    mid, dr = 0.5 * (shapes[1:] + shapes[:-1]), np.diff(shapes, axis=0)
    dt = np.full(256, 2 * np.pi / 256)
    power = body.power(mid, dr / dt[:, None])
    work = np.sum(np.einsum("ki,kij,kj->k", dr / dt[:, None], THREE.metric(mid), dr / dt[:, None]) * dt)
    assert np.sum(drawn_power(power, "full", dt) * dt) == pytest.approx(work, rel=1e-9)
    stiff_free = Body(THREE, Departures(joint_stiffness=0.0), negative_work="none").evaluate_cycle(shapes).cost
    assert abs(stiff_free - ideal) < 1e-12 * ideal


# ------------------------------------------------------------------------------------------ efficiency
@pytest.mark.parametrize(
    "dep,rule",
    [
        (Departures(drag_exponent=3.0), "none"),
        (Departures(lag_cycles=0.1), "none"),
        (Departures(drag_exponent=2.5, lag_cycles=0.2), "none"),
        (Departures(joint_stiffness=0.05), "none"),
        (Departures(joint_stiffness=0.05), "full"),
    ],
)
def test_body_efficiency_gradient_matches_finite_differences(dep, rule):
    par, p0 = parse_gait_spec("pair:0,1", 2)
    p = p0 + 0.05 * RNG.normal(size=p0.shape)
    body = Body(THREE, dep, negative_work=rule)
    ev = efficiency.efficiency_and_gradient(body, par, p, samples=128)
    phi = efficiency.cycle_phases(128)

    def gamma(q):
        return float(body.evaluate_cycle(par.shapes(q, phi)).efficiency)

    assert abs(ev.efficiency - gamma(p)) < 1e-14
    for i in RNG.choice(par.n_params, 6, replace=False):
        e = np.zeros(par.n_params)
        e[i] = 1e-6
        fd = (gamma(p + e) - gamma(p - e)) / 2e-6
        assert abs(ev.gradient[i] - fd) < 1e-7 * np.abs(ev.gradient).max()


def test_ideal_body_gradient_is_todays():
    par, p0 = parse_gait_spec("pair:0,1", 2)
    a, b = efficiency.efficiency_and_gradient(THREE, par, p0), efficiency.efficiency_and_gradient(Body(THREE), par, p0)
    assert abs(a.efficiency - b.efficiency) < 1e-15 and np.abs(a.gradient - b.gradient).max() < 1e-15


def test_true_optimum_of_a_modified_body_is_stationary_and_beats_the_ideal_optimum():
    """The optimum of the k = 3 body (a small Fourier gait) has zero gradient and is better, under that
    body, than the ideal swimmer's optimum, which is not stationary there."""
    par = Fourier(2, 1)
    p0 = circle(0.8, par)[1]
    body = Body(THREE, Departures(drag_exponent=3.0))
    p_ideal, _ = efficiency.true_optimum(THREE, par, p0, samples=64)
    p_body, g_body = efficiency.true_optimum(body, par, p0, samples=64)
    at_ideal = efficiency.efficiency_and_gradient(body, par, p_ideal, samples=64)
    at_body = efficiency.efficiency_and_gradient(body, par, p_body, samples=64)
    assert abs(at_body.efficiency - g_body) < 1e-12
    assert np.linalg.norm(at_body.gradient) < 1e-5 * np.linalg.norm(at_ideal.gradient)
    assert g_body > at_ideal.efficiency * 1.001


# ------------------------------------------------------------------------------------------ noise bandwidth
def test_default_departures_are_todays_simulator():
    base = simulate(THREE, CIRCLE, 2, seed=9, trials=2)
    same = simulate(THREE, CIRCLE, 2, seed=9, trials=2, departures=Departures())
    assert base.equals(same) and same.attrs["gaitlab"]["departures"] == Departures().to_dict()


def test_low_pass_noise_keeps_the_spread_and_has_its_autocovariance():
    """delta's stationary variance stays eta^2 / (2 alpha) and its autocovariance at lag s follows the
    closed form for OU-driven OU, eta'^2 (beta / 2) [(beta / alpha) e^{-alpha s} - e^{-beta s}] /
    (beta^2 - alpha^2), eta'^2 = eta^2 (alpha + beta) / beta, over 1500 seeded trials."""
    alpha, eta, tau_cycles = 0.05, 0.025, 0.05
    trials, spc = 1500, 40
    dep = Departures(noise_correlation_cycles=tau_cycles)
    df = simulate(THREE, CIRCLE, 1, seed=11, samples_per_cycle=spc, trials=trials, departures=dep)
    delta = (df[["r0", "r1"]].to_numpy() - CIRCLE.shape(df["phase"].to_numpy())).reshape(trials, spc + 1, 2)
    beta = 1.0 / (tau_cycles * 2 * np.pi)
    h = 2 * np.pi / spc
    sigma2 = eta**2 / (2 * alpha)
    for lag in (0, 1, 2, 8):
        s = lag * h
        truth = (
            eta**2
            * (alpha + beta)
            / beta
            * (beta / 2)
            * ((beta / alpha) * np.exp(-alpha * s) - np.exp(-beta * s))
            / (beta**2 - alpha**2)
        )
        est = np.mean(delta[:, 0] * delta[:, lag])
        n = delta[:, 0].size
        assert abs(est - truth) < 4 * sigma2 * np.sqrt(2 / n), (lag, est, truth)
    # the increments are far smoother than with white driving (no rough path)
    white = simulate(THREE, CIRCLE, 1, seed=11, samples_per_cycle=spc, trials=200)
    d_white = (white[["r0", "r1"]].to_numpy() - CIRCLE.shape(white["phase"].to_numpy())).reshape(200, spc + 1, 2)
    assert np.var(np.diff(delta, axis=1)) < 0.5 * np.var(np.diff(d_white, axis=1))


def test_departures_seeded_reproducible_and_recorded(tmp_path):
    dep = Departures(drag_exponent=3.0, lag_cycles=0.1, joint_stiffness=0.2, noise_correlation_cycles=0.05)
    a = simulate(THREE, CIRCLE, 2, seed=3, samples_per_cycle=40, trials=2, departures=dep)
    b = simulate(THREE, CIRCLE, 2, seed=3, samples_per_cycle=40, trials=2, departures=dep)
    c = simulate(THREE, CIRCLE, 2, seed=4, samples_per_cycle=40, trials=2, departures=dep)
    assert a.equals(b) and not a.equals(c)
    path = tmp_path / "departed.parquet"
    write_table(from_frame(a), path)
    meta = read_table(path).metadata
    assert meta["departures"] == dep.to_dict() and Departures.from_dict(meta["departures"]) == dep
    assert set(meta["departures_description"]) == set(dep.to_dict())
    with pytest.raises(ValueError, match="Departures"):
        simulate(THREE, CIRCLE, 1, seed=0, departures={"lag_cycles": 0.1})


# ------------------------------------------------------------------------------------------ measured path
def test_measured_cycles_count_negative_power_by_the_rule():
    from gaitlab.model import LocalModel

    dep = Departures(joint_stiffness=0.4)
    df = simulate(THREE, CIRCLE, 12, seed=2, departures=dep)
    table = from_frame(df)
    assert table.power().min() < 0
    model = LocalModel(cost="measured", negative_work="full").fit(table)
    assert "all of the negative work is recovered" in model.quality_["negative_work"]
    none = efficiency.measured_cycles(table, model.phase_, "x", negative_work="none")
    full = efficiency.measured_cycles(table, model.phase_, "x", negative_work="full")
    assert np.all(full.cost <= none.cost) and np.all(full.cost >= 0) and full.cost.sum() < 0.8 * none.cost.sum()
    # independent: the "none" cost of the whole table is the trapezoid of sqrt(max(P, 0)) between cuts
    phase, t, rate = model.phase_, table.times(), np.sqrt(np.maximum(table.power(), 0))
    cut = np.flatnonzero(np.diff(np.floor(phase / (2 * np.pi))) > 0) + 1
    seg = slice(cut[0], cut[-1] + 1)
    assert abs(none.cost.sum() - np.trapezoid(rate[seg], t[seg])) < 1e-12 * none.cost.sum()


def test_drag_law_newton_converges_on_hard_shapes():
    """Large, random shapes at 9 links with some joints at rest: the force residual at the solution is at
    rounding level relative to the drag forces."""
    body = Body(Swimmer(9), Departures(drag_exponent=3.0))
    r, v = 4.0 * RNG.normal(size=(300, 8)), RNG.normal(size=(300, 8))
    v[::3, 2:] = 0.0
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    xi_tail, V, K, wts, _ = body._solve(r, v)
    residual = body._residual(r, xi_tail, v)[0]
    scale = np.einsum("nra,nr->na", np.abs(K[..., :3]), wts * np.abs(V) ** 2).max(axis=-1)
    assert np.all(np.abs(residual).max(axis=-1) < 1e-12 * scale)


def test_drag_law_tends_to_the_ideal_swimmer_as_k_tends_to_two():
    """At 9 links on hard shapes the Newton force balance is continuous in k at 2: xi and P^(2/k) (the
    quadratic form of the cost) move from the swimmer's A r_dot and r_dot^T M r_dot by O(k - 2) (ten times
    smaller at a ten times smaller k - 2) and converge at every k (no RuntimeError)."""
    sw = Swimmer(9)
    r, v = 2.0 * RNG.normal(size=(200, 8)), RNG.normal(size=(200, 8))
    v[::4, 3:] = 0.0
    A, M = sw.connection_and_metric(r)
    xi2, p2 = np.einsum("naj,nj->na", A, v), np.einsum("ni,nij,nj->n", v, M, v)
    gaps = []
    for h in (1e-2, 1e-3):
        body = Body(sw, Departures(drag_exponent=2.0 + h))
        xi, p = body.body_velocity(r, v), body.dissipation(r, v)
        gaps.append((np.abs(xi - xi2).max() / np.abs(xi2).max(), np.abs(p ** (2 / (2 + h)) / p2 - 1).max()))
    for coarse, fine in zip(*gaps, strict=True):
        assert 0.05 < fine / coarse < 0.2  # first order in k - 2
    assert gaps[1][0] < 1e-2 and gaps[1][1] < 1e-2
