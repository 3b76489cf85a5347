"""Tests for gaitlab.table: validation, Parquet I/O, derivatives (sec. 4), trials and the worm recording."""

from __future__ import annotations

import io
import json
import pickle
import struct
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from gaitlab import table as tb
from gaitlab.table import (
    TableError,
    TrajectoryTable,
    describe,
    estimate_derivative,
    from_frame,
    inspect_parquet,
    read_table,
    validate,
    write_table,
)

WORM = Path(__file__).resolve().parents[1] / "datasets" / "celegans_N2_brown2013_eigenworms.parquet"


def frame(n: int = 40, d: int = 2, trials: int = 1, pose: bool = True, power: bool = False) -> pd.DataFrame:
    """A valid table: each trial restarts t at 0 (allowed: monotonic only within a trial)."""
    t = np.tile(np.arange(n) * 0.1, trials)
    cols = {"t": t}
    for j in range(d):
        cols[f"r{j}"] = np.sin(t + j)
    if pose:
        cols.update(x=0.1 * t, y=np.cos(t), theta=0.2 * t)
    if power:
        cols["power"] = 1.0 + np.sin(t) ** 2
    if trials > 1:
        cols["trial"] = np.repeat(np.arange(trials), n)
    return pd.DataFrame(cols)


def problems_of(df: pd.DataFrame, **kw) -> list[dict]:
    with pytest.raises(TableError) as info:
        validate(df, **kw)
    assert isinstance(info.value, ValueError)
    return info.value.problems


def only(problems: list[dict], column) -> dict:
    hits = [p for p in problems if p["column"] == column]
    assert len(hits) == 1, problems
    return hits[0]


# ---------------------------------------------------------------------------------------------- validation


def test_valid_frame_passes_and_properties():
    t = validate(frame(d=3, trials=2, power=True))
    assert t.dim == 3 and t.shape_columns == ["r0", "r1", "r2"]
    assert t.has_pose and t.has_power and t.trial_ids == [0, 1] and t.n_rows == 80
    assert t.shapes().shape == (80, 3) and t.poses().shape == (80, 3) and t.power().shape == (80,)
    assert t.true_phase() is None
    parts = t.trials()
    assert [p.n_rows for p in parts] == [40, 40]
    assert np.array_equal(parts[1].times(), np.arange(40) * 0.1)


def test_missing_t():
    p = only(problems_of(frame().drop(columns="t")), "t")
    assert "missing" in p["message"]


def test_no_shape_columns():
    probs = problems_of(frame().drop(columns=["r0", "r1"]))
    assert any("no shape columns" in p["message"] for p in probs)


def test_shape_columns_not_contiguous():
    df = frame(d=3).drop(columns="r1")
    p = only(problems_of(df), "r1")
    assert "r0, r2" in p["message"]


def test_non_numeric_column():
    df = frame()
    df["r1"] = ["a"] * len(df)
    p = only(problems_of(df), "r1")
    assert "not numeric" in p["message"]


@pytest.mark.parametrize("column", ["t", "r1"])
def test_non_finite_required_column_names_rows(column):
    df = frame()
    df.loc[5, column] = np.nan
    df.loc[9, column] = np.inf
    p = only(problems_of(df), column)
    assert p["rows"] == [5, 9] and "2 non-finite" in p["message"]


def test_all_nan_pose_is_shape_only_but_partial_nan_pose_is_an_error():
    df = frame()
    df[["x", "y", "theta"]] = np.nan
    t = validate(df)
    assert not t.has_pose and t.poses() is None
    assert any("shape-only" in w for w in t.metadata["warnings"])

    df = frame()
    df.loc[[3, 4, 12], "y"] = np.nan
    p = only(problems_of(df), "y")
    assert p["rows"] == [3, 12] and "3 non-finite" in p["message"]


def test_incomplete_pose_columns():
    p = only(problems_of(frame().drop(columns="theta")), "theta")
    assert "x, y, theta" in p["message"]


def test_t_not_increasing_names_trial_and_rows():
    df = frame(trials=2)
    df.loc[50, "t"] = df.loc[49, "t"]  # trial 1, rows 40..79
    df.loc[60, "t"] = 0.0
    p = only(problems_of(df), "t")
    assert p["rows"] == [50, 60] and "trial 1" in p["message"] and "2 row(s)" in p["message"]


def test_t_restarting_between_trials_is_fine():
    t = validate(frame(trials=3))
    assert t.trial_ids == [0, 1, 2]


def test_too_few_samples_per_trial():
    df = pd.concat([frame(n=40), frame(n=5).assign(t=lambda f: f.t + 10)], ignore_index=True)
    df["trial"] = [0] * 40 + [7] * 5
    p = only(problems_of(df), "trial")
    assert p["rows"] == [40, 44] and "trial 7 has 5" in p["message"]
    assert only(problems_of(frame(n=10)), "t")["rows"] == [0, 9]


def test_non_integer_trial():
    df = frame(trials=2)
    df["trial"] = df["trial"].astype(float)
    assert validate(df).data["trial"].dtype == np.int64  # integral floats are fine
    df.loc[[41, 45], "trial"] = 1.5
    p = only(problems_of(df), "trial")
    assert p["rows"] == [41, 45] and "integer" in p["message"]


def test_signed_power_is_accepted_and_non_finite_refused():
    df = frame(power=True)
    df.loc[[7, 20], "power"] = -0.5  # a spring or regenerative drive returning energy
    table = validate(df)
    assert table.power()[7] == -0.5 and table.power()[20] == -0.5
    df.loc[9, "power"] = np.inf
    p = only(problems_of(df), "power")
    assert p["rows"] == [9, 9] and "non-finite" in p["message"]


def test_incomplete_velocity_columns():
    df = frame().assign(rdot0=0.0)
    assert "rdot1" in only(problems_of(df), "rdot")["message"]
    df = frame().assign(xi_x=0.0, xi_y=0.0)
    assert "xi_theta" in only(problems_of(df), "xi_theta")["message"]


def test_unknown_columns_kept_and_listed():
    t = validate(frame().assign(label="walk"))
    assert "label" in t.data.columns
    assert any("label" in w for w in t.metadata["warnings"])


def test_error_message_names_every_problem_and_pickles():
    df = frame(d=3).drop(columns="r1")
    df.loc[2, "t"] = np.nan
    df["power"] = 1.0
    df.loc[5, "power"] = np.inf
    with pytest.raises(TableError) as info:
        validate(df)
    msg = str(info.value)
    assert "'r1'" in msg and "'t' (rows 2-2)" in msg and "'power'" in msg and "3 problems" in msg
    again = pickle.loads(pickle.dumps(info.value))
    assert again.problems == info.value.problems


def test_constructor_validates_and_input_not_modified():
    df = frame(trials=2)
    df["trial"] = df["trial"].astype(float)
    before = df.copy()
    with pytest.raises(TableError):
        TrajectoryTable(df.drop(columns="t"))
    t = TrajectoryTable(df, {"source": "test"})
    assert t.metadata["source"] == "test"
    pd.testing.assert_frame_equal(df, before)


# ---------------------------------------------------------------------------------------------- Parquet I/O


def test_not_parquet_and_truncated(tmp_path):
    text = tmp_path / "table.csv"
    text.write_text("t,r0\n0,1\n")
    with pytest.raises(TableError, match="not a Parquet file"):
        read_table(text)
    empty = tmp_path / "empty.parquet"
    empty.write_bytes(b"")
    with pytest.raises(TableError, match="not a Parquet file"):
        read_table(empty)

    good = tmp_path / "good.parquet"
    write_table(frame(), good)
    raw = good.read_bytes()
    cut = tmp_path / "cut.parquet"
    cut.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(TableError, match="truncated or corrupt Parquet"):
        read_table(cut)
    with pytest.raises(TableError, match="truncated or corrupt Parquet"):
        inspect_parquet(cut)


def test_round_trip_data_and_metadata(tmp_path):
    df = frame(trials=2, power=True).astype({"r0": np.float32})
    df["phase"] = np.linspace(0, 20, len(df))
    meta = {"source": "test", "units": {"t": "s"}, "rate": np.float64(10.0), "dims": np.arange(2)}
    path = tmp_path / "round.parquet"
    write_table(validate(df, meta), path)
    back = read_table(path)
    pd.testing.assert_frame_equal(back.data, validate(df).data)
    assert back.data["r0"].dtype == np.float32
    assert back.metadata == {"source": "test", "units": {"t": "s"}, "rate": 10.0, "dims": [0, 1]}
    assert np.array_equal(back.true_phase(), df["phase"].to_numpy())


def test_write_accepts_frame_with_attrs(tmp_path):
    df = frame()
    df.attrs["gaitlab"] = {"source": "simulator"}
    write_table(df, tmp_path / "a.parquet")
    assert read_table(tmp_path / "a.parquet").metadata == {"source": "simulator"}
    assert from_frame(df).metadata == {"source": "simulator"}


def test_write_is_atomic(tmp_path, monkeypatch):
    path = tmp_path / "table.parquet"
    write_table(frame(d=2), path)
    before = path.read_bytes()

    def broken(arrow, where, **kw):
        where.write(b"PAR1 half a table")
        raise OSError("disk full")

    monkeypatch.setattr(tb.pq, "write_table", broken)
    with pytest.raises(OSError, match="disk full"):
        write_table(frame(d=3), path)
    assert path.read_bytes() == before
    assert read_table(path).dim == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["table.parquet"]


def test_read_skips_unknown_columns(tmp_path):
    path = tmp_path / "extra.parquet"
    write_table(frame().assign(label="walk"), path)
    back = read_table(path)
    assert "label" not in back.data.columns
    assert any("label" in w for w in back.metadata["warnings"])


def test_invalid_file_contents_raise_table_error(tmp_path):
    path = tmp_path / "bad.parquet"
    df = frame()
    df.loc[3, "r0"] = np.nan
    pq.write_table(__import__("pyarrow").Table.from_pandas(df), path)
    with pytest.raises(TableError) as info:
        read_table(path)
    assert only(info.value.problems, "r0")["rows"] == [3, 3]


def test_inspect_parquet_reads_only_the_footer(tmp_path):
    path = tmp_path / "t.parquet"
    write_table(frame(n=500, d=4, power=True), path)
    raw = bytearray(path.read_bytes())
    footer_len = struct.unpack("<i", raw[-8:-4])[0]
    data_end = len(raw) - 8 - footer_len
    raw[4:data_end] = b"\xff" * (data_end - 4)  # destroy every data page, keep the footer
    path.write_bytes(bytes(raw))
    for source in (path, io.BytesIO(bytes(raw))):
        s = inspect_parquet(source)
        assert (s.rows, s.columns, s.row_groups) == (500, 9, 1)
        assert s.column_names == ("t", "r0", "r1", "r2", "r3", "x", "y", "theta", "power")
        assert s.uncompressed_bytes >= 500 * 9 * 8
    with pytest.raises(TableError, match="truncated or corrupt"):
        read_table(path)


def test_decoded_size_limit_is_enforced_before_decoding(tmp_path):
    """A constant, dictionary-encoded table is tiny on disk and large decoded: the footer's decoded size
    (rows x 8 bytes per schema column) is refused before a page is read, and the rows are read whole below it
    (several row groups, in batches, same values as a whole-file read)."""
    import pyarrow as pa

    rows = 300_000
    path = tmp_path / "bomb.parquet"
    data = frame(n=rows, d=2)
    pq.write_table(pa.Table.from_pandas(data, preserve_index=False), path, row_group_size=70_000)
    summary = inspect_parquet(path)
    assert summary.decoded_bytes == rows * 8 * 6 and summary.row_groups == 5
    with pytest.raises(tb.TableTooLarge, match="max_decoded_bytes") as refused:
        read_table(path, max_decoded_bytes=summary.decoded_bytes - 1)
    assert refused.value.limit_bytes == summary.decoded_bytes - 1
    table = read_table(path, max_decoded_bytes=summary.decoded_bytes)
    pd.testing.assert_frame_equal(table.data[list(data.columns)], data, check_dtype=True)


@pytest.mark.parametrize("depth", [33, 900, 5000])
def test_metadata_nested_too_deep_is_a_table_error(tmp_path, depth):
    import pyarrow as pa

    arrow = pa.Table.from_pandas(frame(), preserve_index=False)
    raw = '{"a":' * depth + "1" + "}" * depth
    path = tmp_path / "deep.parquet"
    pq.write_table(arrow.replace_schema_metadata({b"gaitlab": raw.encode()}), path)
    with pytest.raises(TableError, match="deeper than 32"):
        read_table(path)
    fine = '{"a":' * 31 + "1" + "}" * 31  # 31 objects inside the top-level one: 32 levels
    pq.write_table(arrow.replace_schema_metadata({b"gaitlab": fine.encode()}), path)
    assert read_table(path).metadata["a"]


def test_text_schema_column_is_refused_before_decoding(tmp_path):
    path = tmp_path / "text.parquet"
    frame().assign(r0="abc").to_parquet(path, index=False)
    with pytest.raises(TableError, match=r"column 'r0'.*not numeric \(Parquet type BYTE_ARRAY\)"):
        read_table(path)


# ---------------------------------------------------------------------------------------------- derivatives


def _max_error(t, f, df):
    return np.max(np.abs(estimate_derivative(t, f(t)) - df(t)))


def _jittered(n, seed=1):
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.uniform(0.4, 1.6, n)) * (6.0 / n)


@pytest.mark.parametrize("sampling", ["regular", "irregular"])
def test_cubic_polynomial_is_exact(sampling):
    t = np.linspace(0, 3, 80) if sampling == "regular" else _jittered(80)
    assert tb.is_regular(t) == (sampling == "regular")
    y = np.column_stack([2 - t + 0.5 * t**2 - 0.3 * t**3, t**2])
    d = estimate_derivative(t, y)
    assert np.allclose(d, np.column_stack([-1 + t - 0.9 * t**2, 2 * t]), atol=1e-8)


@pytest.mark.parametrize("sampling", ["regular", "irregular"])
def test_sine_derivative_converges(sampling):
    errors = []
    for n in (150, 300, 600):
        t = np.linspace(0, 6, n) if sampling == "regular" else _jittered(n)
        errors.append(_max_error(t, np.sin, np.cos))
    assert errors[0] < 1e-3
    assert errors[1] < errors[0] / 5 and errors[2] < errors[1] / 5, errors  # O(dt^4) -> factor ~16


def test_irregular_sampling_with_a_gap():
    t = np.concatenate([np.linspace(0, 2, 100), np.linspace(2.5, 5, 120)])
    assert _max_error(t, np.sin, np.cos) < 2e-3  # the 9-sample window spans the gap


def test_derivative_argument_errors():
    t = np.linspace(0, 1, 50)
    with pytest.raises(ValueError, match="odd"):
        estimate_derivative(t, t, window=8)
    with pytest.raises(ValueError, match="at least window"):
        estimate_derivative(t[:5], t[:5])
    with pytest.raises(ValueError, match="strictly increasing"):
        estimate_derivative(t[::-1], t)


def _arc(t, u=0.7, v=0.2, w=1.3, x0=0.5, y0=-1.0, th0=2.5):
    """Closed-form pose for constant body velocity (u, v, w); theta wrapped to [-pi, pi)."""
    th = th0 + w * t
    x = x0 + (u / w) * (np.sin(th) - np.sin(th0)) + (v / w) * (np.cos(th) - np.cos(th0))
    y = y0 - (u / w) * (np.cos(th) - np.cos(th0)) + (v / w) * (np.sin(th) - np.sin(th0))
    return pd.DataFrame({"t": t, "r0": np.sin(t), "x": x, "y": y, "theta": (th + np.pi) % (2 * np.pi) - np.pi})


@pytest.mark.parametrize("sampling", ["regular", "irregular"])
def test_body_velocity_of_circle_arc_across_theta_wrap(sampling):
    t = np.linspace(0, 6, 400) if sampling == "regular" else _jittered(400)
    df = _arc(t)
    assert np.any(np.abs(np.diff(df["theta"])) > np.pi)  # the path crosses the +-pi wrap
    xi = validate(df).body_velocities()
    assert np.allclose(xi, [0.7, 0.2, 1.3], atol=1e-4)


def test_given_velocity_columns_are_used():
    df = frame().assign(rdot0=3.0, rdot1=4.0, xi_x=1.0, xi_y=2.0, xi_theta=5.0)
    t = validate(df)
    assert np.all(t.shape_velocities() == [3.0, 4.0]) and np.all(t.body_velocities() == [1.0, 2.0, 5.0])


def test_trials_are_never_differentiated_across():
    n = 120
    t = np.arange(2 * n) * 0.05  # continuous clock; a jump in every signal between the trials
    jump = np.where(np.arange(2 * n) < n, 0.0, 50.0)
    w = 0.8
    df = pd.DataFrame(
        {
            "t": t,
            "r0": np.sin(t) + jump,
            "x": 0.3 * t + jump,
            "y": -jump,
            "theta": (w * t + jump + np.pi) % (2 * np.pi) - np.pi,
            "trial": np.repeat([3, 4], n),
        }
    )
    table = validate(df)
    assert np.allclose(table.shape_velocities()[:, 0], np.cos(t), atol=1e-3)  # across trials: error ~ 50 / (9 dt)
    c, s = np.cos(w * t + jump), np.sin(w * t + jump)
    expected = np.column_stack([0.3 * c, -0.3 * s, np.full_like(t, w)])
    assert np.allclose(table.body_velocities(), expected, atol=1e-3)
    assert table.body_velocities() is table.body_velocities()  # cached, so read-only
    with pytest.raises(ValueError, match="read-only"):
        table.shape_velocities()[0, 0] = 1.0
    # interleaved rows of two trials are grouped by trial, not by position
    shuffled = df.iloc[np.r_[0:60, n : n + 60, 60:n, n + 60 : 2 * n]].reset_index(drop=True)
    rdot = validate(shuffled).shape_velocities()[:, 0]
    assert np.allclose(rdot, np.cos(shuffled["t"]), atol=1e-3)


# ---------------------------------------------------------------------------------------------- summary, data


def test_describe():
    t = np.concatenate([np.arange(50) * 0.02, _jittered(30) + 10])
    df = pd.DataFrame({"t": t, "r0": np.sin(t), "trial": [0] * 50 + [1] * 30})
    s = describe(validate(df))
    assert json.loads(json.dumps(s)) == s  # JSON-able for the CLI and the service
    assert s["rows"] == 80 and s["trials"] == 2 and s["dim"] == 1 and not s["has_pose"]
    assert s["duration"] == pytest.approx(49 * 0.02 + np.ptp(df.t[50:]))
    assert s["regular_sampling"] is False
    assert describe(validate(frame()))["sample_rate"] == pytest.approx(10.0)
    assert describe(validate(frame()))["regular_sampling"] is True


def test_real_worm_recording_is_shape_only():
    table = read_table(WORM)
    assert table.dim == 6 and table.n_rows == 26996 and not table.has_pose and not table.has_power
    assert "MIT" in table.metadata["license"]  # from the file's gait_meta key
    assert describe(table)["sample_rate"] == pytest.approx(30.0)
    rdot = table.shape_velocities()
    assert rdot.shape == (26996, 6) and np.all(np.isfinite(rdot))
    with pytest.raises(ValueError, match=r"no pose columns \(x, y, theta\).*connection cannot be fitted"):
        table.body_velocities()


def test_sample_durations_are_trapezoid_weights_per_trial():
    df = frame(trials=2, power=True)
    table = validate(df)
    w, t, p = table.sample_durations(), table.times(), table.power()
    trial = table.trial_labels()
    for tid in np.unique(trial):
        rows = trial == tid
        assert np.sum(w[rows] * p[rows]) == pytest.approx(np.trapezoid(p[rows], t[rows]), rel=1e-13)
