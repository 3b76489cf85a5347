"""N-link RFT swimmer against independent truth: the sign check of docs/ARCHITECTURE.md, force balance recomputed from
explicitly moved links, power, symmetries, scalings, finite differences and convergence."""

import numpy as np
import pytest

from gaitlab import se2
from gaitlab.swimmer import CycleEvaluation, Swimmer

RNG = np.random.default_rng(6)


# ---------------------------------------------------------------- independent reference geometry
def reference_links_world(links, total_length, frame, r, g):
    """World poses (N, 3) of the link centres for shape r and body-frame world pose g, built link by
    link from the definitions (no code shared with the swimmer's Jacobian construction)."""
    L = total_length / links
    phi = np.concatenate([[0.0], np.cumsum(r)])
    centres = [np.zeros(2)]
    for i in range(1, links):
        step = (
            0.5 * L * (np.array([np.cos(phi[i - 1]), np.sin(phi[i - 1])]) + np.array([np.cos(phi[i]), np.sin(phi[i])]))
        )
        centres.append(centres[-1] + step)
    centres = np.array(centres)
    if frame == "com":
        h = np.array([*centres.mean(0), phi.mean()])
    else:
        k = {"tail": 0, "head": links - 1, "middle": (links - 1) // 2}[frame]
        h = np.array([*centres[k], phi[k]])
    in_link0 = np.column_stack([centres, phi])
    return se2.compose(g, se2.compose(se2.inverse(h), in_link0))


def link_velocities(swimmer, r, rdot, dt=1e-5):
    """Body velocity (N, 3) of every link, in its own frame, when the shape moves at rdot and the body
    frame moves by the connection: central differences of explicitly placed links."""
    xi = swimmer.connection(r) @ rdot
    args = (swimmer.links, swimmer.total_length, swimmer.frame)
    plus = reference_links_world(*args, r + dt * rdot, se2.exp(dt * xi))
    minus = reference_links_world(*args, r - dt * rdot, se2.exp(-dt * xi))
    now = reference_links_world(*args, r, np.zeros(3))
    world_v = (plus[:, :2] - minus[:, :2]) / (2 * dt)
    w = (plus[:, 2] - minus[:, 2]) / (2 * dt)
    c, s = np.cos(now[:, 2]), np.sin(now[:, 2])
    u = c * world_v[:, 0] + s * world_v[:, 1]
    v = -s * world_v[:, 0] + c * world_v[:, 1]
    return now, np.column_stack([u, v, w])


def drag(swimmer, vel):
    L = swimmer.total_length / swimmer.links
    c_n = swimmer.drag_ratio
    return -vel * np.array([L, c_n * L, c_n * L**3 / 12])


# ---------------------------------------------------------------- the binding sign check
def test_sign_check_middle_frame():
    A = Swimmer(3, frame="middle").connection(np.zeros(2))
    np.testing.assert_allclose(A, [[0, 0], [-1 / 18, -1 / 18], [7 / 27, -7 / 27]], rtol=0, atol=1e-14)


def test_sign_check_com_frame():
    A = Swimmer(3).connection(np.zeros(2))
    np.testing.assert_allclose(A, [[0, 0], [0, 0], [-2 / 27, 2 / 27]], rtol=0, atol=1e-14)


def test_defaults():
    s = Swimmer(5)
    assert (s.links, s.dim, s.total_length, s.drag_ratio, s.frame) == (5, 4, 1.0, 2.0, "com")


# ---------------------------------------------------------------- physics
@pytest.mark.parametrize(
    "links,frame", [(3, "com"), (3, "middle"), (4, "tail"), (5, "head"), (9, "com"), (9, "middle")]
)
def test_zero_net_force_and_torque_and_power(links, frame):
    sw = Swimmer(links, drag_ratio=2.0, frame=frame)
    for _ in range(3):
        r = RNG.uniform(-1.5, 1.5, sw.dim)
        rdot = RNG.normal(size=sw.dim)
        poses, vel = link_velocities(sw, r, rdot)
        f = drag(sw, vel)
        c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        fx, fy = c * f[:, 0] - s * f[:, 1], s * f[:, 0] + c * f[:, 1]
        torque = poses[:, 0] * fy - poses[:, 1] * fx + f[:, 2]
        scale = np.abs(f).max()
        assert abs(fx.sum()) < 1e-7 * scale and abs(fy.sum()) < 1e-7 * scale and abs(torque.sum()) < 1e-7 * scale
        power = -(f * vel).sum()
        assert power > 0
        np.testing.assert_allclose(rdot @ sw.metric(r) @ rdot, power, rtol=1e-7)


def test_metric_symmetric_positive_definite():
    sw = Swimmer(9, drag_ratio=3.0)
    M = sw.metric(RNG.uniform(-2, 2, (200, 8)))
    np.testing.assert_allclose(M, np.swapaxes(M, -1, -2), atol=1e-15)
    assert np.linalg.eigvalsh(M).min() > 0
    rdot = RNG.normal(size=(200, 8))
    assert np.all(np.einsum("ni,nij,nj->n", rdot, M, rdot) > 0)


def test_metric_does_not_depend_on_frame():
    r = RNG.uniform(-1, 1, (20, 4))
    Ms = [Swimmer(5, frame=f).metric(r) for f in ("com", "middle", "tail", "head")]
    for M in Ms[1:]:
        np.testing.assert_allclose(M, Ms[0], atol=1e-14)


@pytest.mark.parametrize("links", [2, 3, 4, 9])
def test_straight_shape_has_no_forward_coupling(links):
    for frame in ("com", "tail", "head") + (("middle",) if links % 2 else ()):
        A = Swimmer(links, frame=frame).connection(np.zeros(links - 1))
        np.testing.assert_allclose(A[0], 0.0, atol=1e-15)


def test_isotropic_drag_keeps_centre_of_mass_fixed():
    sw = Swimmer(5, drag_ratio=1.0)
    A = sw.connection(RNG.uniform(-2, 2, (100, 4)))
    np.testing.assert_allclose(A[:, :2], 0.0, atol=1e-14)
    phi = np.linspace(0, 2 * np.pi, 201)
    shapes = np.stack([np.cos(phi + k) + 0.3 * np.sin(2 * phi) for k in range(4)], -1)
    shapes[-1] = shapes[0]
    ev = sw.evaluate_cycle(shapes)
    np.testing.assert_allclose(ev.displacement[:2], 0.0, atol=1e-14)
    # anisotropic drag does translate over the same cycle (the test above can fail)
    assert np.abs(Swimmer(5, drag_ratio=2.0).evaluate_cycle(shapes).displacement[:2]).max() > 1e-3


def test_connection_vectorized_matches_single():
    sw = Swimmer(4, frame="head")
    r = RNG.uniform(-1, 1, (2, 3, 3))
    A = sw.connection(r)
    assert A.shape == (2, 3, 3, 3)
    np.testing.assert_allclose(A[1, 2], sw.connection(r[1, 2]), atol=1e-15)
    assert sw.metric(np.zeros((0, 3))).shape == (0, 3, 3)


# ---------------------------------------------------------------- derivatives
def central_difference(fn, r, h=1e-6):
    cols = []
    for j in range(r.shape[-1]):
        e = np.zeros(r.shape[-1])
        e[j] = h
        cols.append((fn(r + e) - fn(r - e)) / (2 * h))
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize("links,frame", [(3, "middle"), (4, "tail"), (5, "head"), (6, "com"), (9, "com")])
def test_connection_derivative_matches_finite_differences(links, frame):
    sw = Swimmer(links, frame=frame)
    r = RNG.uniform(-1, 1, (4, sw.dim))
    dA = sw.connection_derivative(r)
    assert dA.shape == (4, 3, sw.dim, sw.dim)
    np.testing.assert_allclose(dA, central_difference(sw.connection, r), atol=1e-8)


@pytest.mark.parametrize("links", [3, 9])
def test_metric_derivative_matches_finite_differences(links):
    sw = Swimmer(links)
    r = RNG.uniform(-1, 1, (4, sw.dim))
    dM = sw.metric_derivative(r)
    assert dM.shape == (4, sw.dim, sw.dim, sw.dim)
    np.testing.assert_allclose(dM, central_difference(sw.metric, r), atol=1e-9)
    np.testing.assert_allclose(dM, np.swapaxes(dM, -2, -3), atol=1e-15)


@pytest.mark.parametrize("links,frame", [(2, "head"), (5, "middle"), (8, "com"), (9, "tail")])
def test_derivatives_match_complex_step(links, frame):
    """connection / metric are complex-analytic, so complex steps give derivatives exact to rounding."""
    sw = Swimmer(links, total_length=1.3, drag_ratio=2.7, frame=frame)
    r = RNG.uniform(-2, 2, (3, sw.dim))
    A, M, dA, dM = sw.derivatives(r)
    h = 1e-20
    steps = r[:, None, :] + 1j * h * np.eye(sw.dim)  # (3, k, d)
    np.testing.assert_allclose(dA, np.moveaxis(sw.connection(steps).imag / h, 1, -1), atol=1e-13)
    np.testing.assert_allclose(dM, np.moveaxis(sw.metric(steps).imag / h, 1, -1), atol=1e-13)
    np.testing.assert_allclose(A, sw.connection(r), atol=1e-15)
    np.testing.assert_allclose(M, sw.metric(r), atol=1e-15)
    np.testing.assert_allclose(sw.connection_derivative(r[0]), dA[0], atol=1e-15)
    M_only, dM_only = sw.metric_and_derivative(r)  # without the connection's forward mode: the same arithmetic
    np.testing.assert_allclose(dM_only, np.moveaxis(sw.metric(steps).imag / h, 1, -1), atol=1e-13)
    assert np.array_equal(M_only, M) and np.array_equal(dM_only, dM)


# ---------------------------------------------------------------- cycles
def circle(K, radius=1.0, centre=(0.0, 0.0), start=0.0):
    phi = start + np.linspace(0, 2 * np.pi, K + 1)
    shapes = np.stack([centre[0] + radius * np.cos(phi), centre[1] + radius * np.sin(phi)], -1)
    shapes[-1] = shapes[0]
    return shapes


def test_symmetric_gait_efficiency_is_frame_independent():
    shapes = circle(2000, start=np.pi / 4)  # starts at r0 == r1: com and middle frames aligned there
    evs = {f: Swimmer(3, frame=f).evaluate_cycle(shapes) for f in ("com", "middle", "tail", "head")}
    assert abs(evs["com"].displacement[2]) < 1e-12  # symmetric gait: no net rotation
    assert abs(evs["com"].efficiency) > 0.05
    np.testing.assert_allclose(evs["middle"].efficiency, evs["com"].efficiency, rtol=1e-6)
    for f, ev in evs.items():
        np.testing.assert_allclose(ev.cost, evs["com"].cost, rtol=1e-12)
        # body frames differ by h(r0): g_net^F = h^-1 g_net^com h, with h the pose of F in the com frame
        links_in_com = Swimmer(3, frame="com").link_poses(shapes[0])
        h = {"com": np.zeros(3), "middle": links_in_com[1], "tail": links_in_com[0], "head": links_in_com[2]}[f]
        expected = se2.compose(se2.compose(se2.inverse(h), evs["com"].displacement), h)
        np.testing.assert_allclose(ev.displacement, expected, atol=1e-6)


def test_length_scaling():
    shapes = circle(400, radius=0.8, centre=(0.2, -0.1))
    base = Swimmer(3).evaluate_cycle(shapes)
    k = 2.5
    scaled = Swimmer(3, total_length=k).evaluate_cycle(shapes)
    np.testing.assert_allclose(scaled.displacement[:2], k * base.displacement[:2], rtol=1e-10)
    np.testing.assert_allclose(scaled.displacement[2], base.displacement[2], rtol=1e-10)
    np.testing.assert_allclose(scaled.cost, k**1.5 * base.cost, rtol=1e-10)


def test_evaluate_cycle_second_order_convergence():
    sw = Swimmer(3)
    ref = sw.evaluate_cycle(circle(20000, centre=(0.3, -0.2)))
    errors = []
    for K in (50, 100, 200):
        ev = sw.evaluate_cycle(circle(K, centre=(0.3, -0.2)))
        errors.append([np.abs(ev.displacement - ref.displacement).max(), abs(ev.cost - ref.cost)])
    errors = np.array(errors)
    ratios = errors[:-1] / errors[1:]
    np.testing.assert_allclose(ratios, 4.0, rtol=0.05)  # measured 4.00: second order in 1/K


def test_evaluate_cycle_batched_and_dataclass():
    shapes = np.stack([circle(100, radius=a) for a in (0.5, 1.0, 1.5)])
    sw = Swimmer(3)
    ev = sw.evaluate_cycle(shapes)
    assert isinstance(ev, CycleEvaluation)
    assert ev.displacement.shape == (3, 3) and ev.cost.shape == (3,) and ev.efficiency.shape == (3,)
    single = sw.evaluate_cycle(shapes[1])
    np.testing.assert_allclose(ev.displacement[1], single.displacement, atol=1e-15)
    np.testing.assert_allclose(ev.efficiency, ev.displacement[:, 0] / ev.cost, rtol=1e-14)
    # cost of a circle of radius a scales with a exactly when M is constant; here just monotone
    assert np.all(np.diff(ev.cost) > 0)
    with pytest.raises(AttributeError):
        ev.cost = 0.0


def test_reciprocal_gait_has_no_net_displacement():
    sw = Swimmer(9)
    for K in (200, 201):  # 201: samples not symmetric about the turning points
        phi = np.linspace(0, 2 * np.pi, K + 1)
        shapes = np.zeros((K + 1, 8))
        shapes[:, 2] = shapes[:, 5] = 1.2 * np.sin(phi)
        shapes[-1] = shapes[0]
        ev = sw.evaluate_cycle(shapes)
        assert np.abs(ev.displacement).max() < 1e-9
        assert ev.cost > 0.1
    # the same pair driven out of phase encloses area and moves the swimmer
    shapes[:, 5] = 1.2 * np.cos(phi)
    shapes[-1] = shapes[0]
    assert np.abs(sw.evaluate_cycle(shapes).displacement).max() > 1e-3


# ---------------------------------------------------------------- drawing
def test_chain_points_geometry():
    sw = Swimmer(5, total_length=2.0)
    r = RNG.uniform(-1, 1, 4)
    pts = sw.chain_points(r)
    assert pts.shape == (6, 2)
    np.testing.assert_allclose(np.linalg.norm(np.diff(pts, axis=0), axis=1), 0.4, rtol=1e-12)
    np.testing.assert_allclose(0.5 * (pts[1:] + pts[:-1]).mean(0), 0.0, atol=1e-14)  # com at the origin
    seg = np.diff(pts, axis=0)
    np.testing.assert_allclose(np.diff(np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))), r, atol=1e-12)
    pose = np.array([1.0, -2.0, 0.7])
    moved = sw.chain_points(r, pose)
    c, s = np.cos(0.7), np.sin(0.7)
    np.testing.assert_allclose(moved, pts @ np.array([[c, s], [-s, c]]) + pose[:2], atol=1e-14)
    assert sw.chain_points(np.zeros((7, 4)), np.zeros((7, 3))).shape == (7, 6, 2)


def test_link_poses_in_middle_frame():
    sw = Swimmer(3, frame="middle")
    poses = sw.link_poses(np.array([0.4, -0.3]))
    np.testing.assert_allclose(poses[1], 0.0, atol=1e-15)
    np.testing.assert_allclose(poses[:, 2], [-0.4, 0.0, -0.3], atol=1e-15)


# ---------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "kwargs",
    [
        {"links": 1},
        {"links": 2.5},
        {"links": True},
        {"links": 3, "total_length": 0.0},
        {"links": 3, "total_length": np.nan},
        {"links": 3, "drag_ratio": -1.0},
        {"links": 3, "drag_ratio": "2"},
        {"links": 3, "frame": "centre"},
        {"links": 4, "frame": "middle"},
    ],
)
def test_bad_constructor_arguments(kwargs):
    with pytest.raises(ValueError):
        Swimmer(**kwargs)


def test_bad_shapes():
    sw = Swimmer(3)
    with pytest.raises(ValueError, match="trailing axis"):
        sw.connection(np.zeros(3))
    with pytest.raises(ValueError, match="NaN"):
        sw.metric(np.array([0.0, np.nan]))
    with pytest.raises(ValueError, match="closed"):
        sw.evaluate_cycle(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]))
    with pytest.raises(ValueError, match="K >= 1"):
        sw.evaluate_cycle(np.zeros((1, 2)))
    with pytest.raises(ValueError, match="direction"):
        sw.evaluate_cycle(circle(10), direction="z")
    with pytest.raises(ValueError, match="pose"):
        sw.chain_points(np.zeros(2), np.zeros(2))
