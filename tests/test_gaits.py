"""Gait parameterizations (eq. 19-21): closed forms, finite differences, round trips, errors."""

import json

import numpy as np
import pytest

from gaitlab.gaits import (
    EllipseBumps,
    Fourier,
    Gait,
    circle,
    parameterization_from_dict,
    parse_gait_spec,
    reciprocal_pair,
    serpenoid,
)

PHI = np.linspace(0.0, 2 * np.pi, 97, endpoint=False) + 0.013
PARAMS = [EllipseBumps(2, 30), EllipseBumps(3, 7), Fourier(2, 4), Fourier(3, 1)]


def random_params(param, rng, batch=()):
    return rng.normal(size=batch + (param.n_params,))


def test_ellipse_bumps_sizes():
    assert EllipseBumps(2).n_params == 66
    assert EllipseBumps(8).n_params == 264
    assert Fourier(8, 3).n_params == 8 * 7


def test_bumps_eq20_windows_and_their_sum():
    order = 30
    param = EllipseBumps(1, order)
    phi = np.linspace(0, 2 * np.pi, 3001)
    w = param.bumps(phi)
    # independent evaluation of eq. 20 with the window centred on each 2 pi k / N_o (periodic)
    for k in (0, 1, 17, 29):
        x = np.angle(np.exp(1j * (phi - 2 * np.pi * k / order)))
        expected = np.where(np.abs(x * order) < np.pi, 1 + np.cos(x * order), 0.0)
        np.testing.assert_allclose(w[:, k], expected, atol=1e-12)
    # eq. 20 windows touch without overlapping: at most one non-zero, and they sum to 1 + cos(N_o phi)
    assert np.all((w > 1e-12).sum(axis=1) <= 1)
    np.testing.assert_allclose(w.sum(axis=1), 1 + np.cos(order * phi), atol=1e-12)
    # each bump has integral 2 pi / N_o, so the bumps average to exactly 1 over a cycle
    grid = np.linspace(0, 2 * np.pi, 30000, endpoint=False)
    np.testing.assert_allclose(param.bumps(grid).mean(axis=0) * 2 * np.pi, 2 * np.pi / order, rtol=1e-9)


def test_ellipse_bumps_matches_eq19_by_hand():
    rng = np.random.default_rng(1)
    param = EllipseBumps(2, 5)
    p = random_params(param, rng)
    blocks = p.reshape(2, 8)
    r = param.shapes(p, PHI)
    for i in range(2):
        c, a, ph, u = blocks[i, 0], blocks[i, 1], blocks[i, 2], blocks[i, 3:]
        expected = c + a * np.sin(PHI + ph)
        for k in range(5):
            x = np.angle(np.exp(1j * (PHI - 2 * np.pi * k / 5)))
            expected += u[k] * np.where(np.abs(5 * x) < np.pi, 1 + np.cos(5 * x), 0.0)
        np.testing.assert_allclose(r[:, i], expected, atol=1e-12)


def test_fourier_matches_series_by_hand():
    rng = np.random.default_rng(2)
    param = Fourier(2, 3)
    p = random_params(param, rng)
    blocks = p.reshape(2, 7)
    r = param.shapes(p, PHI)
    for i in range(2):
        expected = blocks[i, 0] + sum(
            blocks[i, 2 * n - 1] * np.cos(n * PHI) + blocks[i, 2 * n] * np.sin(n * PHI) for n in range(1, 4)
        )
        np.testing.assert_allclose(r[:, i], expected, atol=1e-12)


@pytest.mark.parametrize("param", PARAMS, ids=lambda p: f"{type(p).__name__}{p.dim}x{p.order}")
def test_velocities_against_finite_differences(param):
    rng = np.random.default_rng(3)
    p = random_params(param, rng)
    h = 1e-6
    fd = (param.shapes(p, PHI + h) - param.shapes(p, PHI - h)) / (2 * h)
    np.testing.assert_allclose(param.velocities(p, PHI), fd, atol=1e-6 * (1 + np.abs(fd).max()))


@pytest.mark.parametrize("param", PARAMS, ids=lambda p: f"{type(p).__name__}{p.dim}x{p.order}")
def test_jacobian_against_finite_differences(param):
    rng = np.random.default_rng(4)
    p = random_params(param, rng)
    jac = param.jacobian(p, PHI)
    assert jac.shape == (len(PHI), param.dim, param.n_params)
    h = 1e-6
    eye = np.eye(param.n_params) * h
    fd = (param.shapes(p + eye, PHI) - param.shapes(p - eye, PHI)) / (2 * h)  # (n_params, K, d)
    np.testing.assert_allclose(jac, np.moveaxis(fd, 0, -1), atol=1e-7)


@pytest.mark.parametrize("param", PARAMS, ids=lambda p: f"{type(p).__name__}{p.dim}x{p.order}")
def test_batched_parameters(param):
    rng = np.random.default_rng(5)
    p = random_params(param, rng, batch=(2, 3))
    r, v, jac = param.shapes(p, PHI), param.velocities(p, PHI), param.jacobian(p, PHI)
    assert r.shape == v.shape == (2, 3, len(PHI), param.dim)
    assert jac.shape == (2, 3, len(PHI), param.dim, param.n_params)
    np.testing.assert_allclose(r[1, 2], param.shapes(p[1, 2], PHI))
    np.testing.assert_allclose(v[0, 1], param.velocities(p[0, 1], PHI))
    np.testing.assert_allclose(jac[1, 0], param.jacobian(p[1, 0], PHI))


@pytest.mark.parametrize("param", [EllipseBumps(8, 30), Fourier(8, 2)], ids=["bumps", "fourier"])
def test_reciprocal_pair_closed_form(param):
    pz, p = reciprocal_pair(8, 2, 5, amplitude=0.7, parameterization=param)
    assert pz == param
    r = Gait(pz, p).shape(PHI)
    expected = np.zeros((len(PHI), 8))
    expected[:, [2, 5]] = 0.7 * np.sin(PHI)[:, None]
    np.testing.assert_allclose(r, expected, atol=1e-12)


def test_reciprocal_pair_default_is_ellipse_bumps_30():
    pz, p = reciprocal_pair(8, 0, 1)
    assert pz == EllipseBumps(8, 30) and p.shape == (264,)


@pytest.mark.parametrize("param", [None, Fourier(2, 1)], ids=["bumps", "fourier"])
def test_circle_closed_form(param):
    gait = Gait(*circle(1.3, parameterization=param))
    np.testing.assert_allclose(gait.shape(PHI), 1.3 * np.stack([np.cos(PHI), np.sin(PHI)], -1), atol=1e-12)
    np.testing.assert_allclose(gait.velocity(PHI), 1.3 * np.stack([-np.sin(PHI), np.cos(PHI)], -1), atol=1e-12)


@pytest.mark.parametrize("param", [None, Fourier(8, 1)], ids=["bumps", "fourier"])
def test_serpenoid_closed_form(param):
    gait = Gait(*serpenoid(8, 0.9, 1.5, parameterization=param))
    j = np.arange(8)
    expected = 0.9 * np.sin(PHI[:, None] - 2 * np.pi * 1.5 * j / 8)
    np.testing.assert_allclose(gait.shape(PHI), expected, atol=1e-12)


def test_gait_shape_accepts_any_phase_shape():
    gait = Gait(*serpenoid(3, 1.0, 1.0))
    assert gait.shape(0.5).shape == (3,)
    assert gait.velocity(np.zeros((4, 5))).shape == (4, 5, 3)
    with pytest.raises(ValueError):
        gait.params[0] = 1.0  # frozen


def test_dict_and_file_round_trip(tmp_path):
    rng = np.random.default_rng(6)
    for param in PARAMS:
        assert parameterization_from_dict(json.loads(json.dumps(param.to_dict()))) == param
        gait = Gait(param, random_params(param, rng))
        path = tmp_path / "g.json"
        gait.save(path)
        back = Gait.load(path)
        assert back.parameterization == param
        np.testing.assert_array_equal(back.params, gait.params)
        pz, p = parse_gait_spec(str(path), param.dim)
        assert pz == param
        np.testing.assert_array_equal(p, gait.params)
    assert list(tmp_path.iterdir()) == [tmp_path / "g.json"]  # no temporary files left


def test_from_dict_accepts_numeric_arrays_only():
    param, p = serpenoid(3, 1.0, 1.0)
    gait = Gait.from_dict({"parameterization": param.to_dict(), "params": p})
    np.testing.assert_array_equal(gait.params, p)
    for bad in (p.astype(str), p.astype(str).tolist(), [True] * len(p), "1,2"):
        with pytest.raises(ValueError, match="list of numbers"):
            Gait.from_dict({"parameterization": param.to_dict(), "params": bad})


def test_parse_gait_spec_forms():
    pz, p = parse_gait_spec("pair:1,3", 4)
    r = Gait(pz, p).shape(PHI)
    np.testing.assert_allclose(r[:, 1], np.sin(PHI), atol=1e-12)
    np.testing.assert_allclose(r[:, [0, 2]], 0.0, atol=1e-12)
    pz, p = parse_gait_spec("circle:0.5", 2)
    np.testing.assert_allclose(Gait(pz, p).shape(np.array([0.0])), [[0.5, 0.0]], atol=1e-12)
    pz, p = parse_gait_spec("serpenoid:1,2", 8)
    np.testing.assert_allclose(p, serpenoid(8, 1.0, 2.0)[1])


@pytest.mark.parametrize(
    "spec, dim",
    [
        ("pair:0,8", 8),  # out of range
        ("pair:-1,2", 8),
        ("pair:2,2", 8),  # same joint
        ("pair:1", 8),
        ("pair:a,b", 8),
        ("circle:1", 3),  # wrong dim
        ("circle:x", 2),
        ("serpenoid:1", 8),
        ("serpenoid:1,nan", 8),
        ("ellipse:1", 2),  # unknown
        ("/nonexistent/gait.json", 2),
    ],
)
def test_parse_gait_spec_errors(spec, dim):
    with pytest.raises(ValueError):
        parse_gait_spec(spec, dim)


def test_parse_gait_spec_bad_files(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        parse_gait_spec(str(bad), 2)
    wrong_dim = tmp_path / "dim.json"
    Gait(*circle(1.0)).save(wrong_dim)
    with pytest.raises(ValueError, match="dim"):
        parse_gait_spec(str(wrong_dim), 3)
    for payload in (
        {"parameterization": {"kind": "ellipse_bumps", "dim": 2, "order": 30}, "params": [0.0] * 65},
        {"parameterization": {"kind": "spline", "dim": 2, "order": 3}, "params": []},
        {"parameterization": {"kind": "fourier", "dim": 2}, "params": [0.0] * 2},
        {"parameterization": {"kind": "fourier", "dim": 1, "order": 0}, "params": ["a"]},
        {"params": [0.0]},
    ):
        bad.write_text(json.dumps(payload))
        with pytest.raises(ValueError):
            parse_gait_spec(str(bad), payload.get("parameterization", {}).get("dim", 2))


def test_bad_arguments():
    with pytest.raises(ValueError):
        EllipseBumps(0)
    with pytest.raises(ValueError):
        EllipseBumps(2, order=1.5)
    with pytest.raises(ValueError):
        EllipseBumps(2).shapes(np.zeros(65), PHI)
    with pytest.raises(ValueError):
        EllipseBumps(2).shapes(np.zeros(66), np.zeros((2, 2)))
    with pytest.raises(ValueError):
        Gait(Fourier(2, 1), np.zeros(5))
    with pytest.raises(ValueError):
        reciprocal_pair(3, 0, 1, parameterization=EllipseBumps(2))
    with pytest.raises(ValueError):
        serpenoid(2, 1.0, 1.0, parameterization=Fourier(2, 0))


def test_an_optimization_result_is_a_gait_file(tmp_path):
    parameterization, params = parse_gait_spec("pair:0,1", 2)
    final = params + 0.1
    result = {"parameterization": parameterization.to_dict(), "history": [], "final": {"params": final.tolist()}}
    path = tmp_path / "run.json"
    path.write_text(json.dumps(result))
    loaded, p = parse_gait_spec(str(path), 2)
    assert loaded.to_dict() == parameterization.to_dict()
    np.testing.assert_array_equal(p, final)


def test_parse_gait_reads_specs_and_objects_and_names_the_field(tmp_path):
    from gaitlab.errors import InputError
    from gaitlab.gaits import parse_gait

    gait = parse_gait("serpenoid:0.6,1", 8)
    assert parse_gait(gait.to_dict(), 8).to_dict() == gait.to_dict()
    path = tmp_path / "g.json"
    gait.save(path)
    assert parse_gait(str(path), 8).to_dict() == gait.to_dict()
    for spec, kwargs, message in (
        (str(path), {"files": False}, "expected pair"),
        ("pair:0,9", {}, "out of range"),
        (gait.to_dict(), {"dim": 2}, "dim 8"),
        (3, {}, "spec string"),
    ):
        with pytest.raises(InputError, match=message) as info:
            parse_gait(spec, kwargs.pop("dim", 8), **kwargs)
        assert info.value.field == "gait"
