"""The trajectory table: schema, validation, Parquet I/O, trials and derivative estimation (paper sec. 4).

A trajectory table has one row per sample (docs/ARCHITECTURE.md, "The trajectory table"):

- ``t`` seconds, strictly increasing within a trial (sampling may be irregular);
- shape ``r0 .. r{d-1}`` (d >= 1, contiguous from 0);
- optional pose ``x, y, theta`` (world pose of the body frame). A table without them, or with all three
  entirely NaN, is *shape-only*: phase and cycle analysis work on it, body velocities (and therefore the
  connection) cannot be had from it;
- optional ``trial`` (integer; separate recordings, never differentiated across), ``power`` (drive power;
  signed: negative where the body returns energy, counted by the cost hypothesis' negative-work rule,
  gaitlab.power), ``phase`` (a simulator's true phase, for validation only), velocities ``rdot0 .. rdot{d-1}`` and
  ``xi_x, xi_y, xi_theta`` (estimated per trial when absent).

Decisions documented here:

- Row numbers in problems and messages are 0-based positions in the frame as given.
- Unknown extra columns: `validate` keeps them in ``data`` and lists them in ``metadata["warnings"]``;
  `read_table` does not read them from the file (only the schema columns are decoded) and lists them as
  skipped. ``metadata["warnings"]`` is recomputed by every validation and is not written to files.
- A ``trial`` column of floats is accepted when every value is integral; it is stored as int64.
- Optional float columns (pose, power, phase) are either finite everywhere or NaN everywhere (= absent).
- Velocity columns come as complete sets (all of ``rdot0..rdot{d-1}``, all three ``xi_*``) or not at all.
- Each trial needs at least `MIN_SAMPLES` samples.

Derivatives (sec. 4: the paper augments the samples with velocities by numerical differentiation) are
estimated per trial by `estimate_derivative`: Savitzky-Golay on regular sampling, a weighted local
polynomial on irregular sampling.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import IO, Any

import numpy as np
import pandas as pd  # type: ignore[import-untyped]  # pandas has no inline types; pandas-stubs is not a dev dependency
import pyarrow as pa
import pyarrow.parquet as pq
from numpy.lib.stride_tricks import sliding_window_view
from numpy.typing import ArrayLike, NDArray
from scipy.signal import savgol_filter

from gaitlab import se2
from gaitlab.errors import InputError
from gaitlab.io import atomic_write

__all__ = [
    "MIN_SAMPLES",
    "METADATA_KEY",
    "TableError",
    "TableTooLarge",
    "MAX_METADATA_DEPTH",
    "TrajectoryTable",
    "ParquetSummary",
    "validate",
    "from_frame",
    "read_table",
    "write_table",
    "inspect_parquet",
    "estimate_derivative",
    "default_window",
    "is_regular",
    "describe",
]

MIN_SAMPLES = 16
"""Fewest samples a trial may have."""

METADATA_KEY = "gaitlab"
"""Parquet key-value metadata key holding the table's metadata as JSON."""

_LEGACY_METADATA_KEYS = ("gait_meta",)  # used by the shipped C. elegans recording
REGULAR_RTOL = 1e-6
"""Sampling counts as regular when max(dt) - min(dt) <= REGULAR_RTOL * median(dt)."""

POSE_COLUMNS = ("x", "y", "theta")
BODY_VELOCITY_COLUMNS = ("xi_x", "xi_y", "xi_theta")
_OPTIONAL_FLOAT_COLUMNS = ("power", "phase")
_FIXED_COLUMNS = frozenset(("t", "trial", *POSE_COLUMNS, *BODY_VELOCITY_COLUMNS, *_OPTIONAL_FLOAT_COLUMNS))
_SHAPE_RE = re.compile(r"^r(0|[1-9][0-9]*)$")
_RDOT_RE = re.compile(r"^rdot(0|[1-9][0-9]*)$")
_CHUNK = 1 << 15  # samples per block in the irregular-sampling derivative


class TableError(InputError):
    """A table failed validation or could not be read.

    ``problems`` is a list of ``{"column": str | None, "rows": [first, last] | None, "message": str}``;
    ``str(error)`` names every problem.
    """

    def __init__(self, problems: str | list[dict[str, Any]]):
        if isinstance(problems, str):
            problems = [_problem(None, None, problems)]
        super().__init__(problems)  # type: ignore[arg-type]  # args keep the problem list (the error re-raises and pickles whole); __str__ formats it
        self.problems: list[dict[str, Any]] = list(problems)

    def __str__(self) -> str:
        parts = []
        for p in self.problems:
            where = f"column {p['column']!r}" if p["column"] is not None else "table"
            if p["rows"] is not None:
                where += f" (rows {p['rows'][0]}-{p['rows'][1]})"
            parts.append(f"{where}: {p['message']}")
        head = "invalid trajectory table" if len(parts) == 1 else f"invalid trajectory table ({len(parts)} problems)"
        return head + ": " + "; ".join(parts)


class TableTooLarge(TableError):
    """A table that would decode to more than a caller's limit (refused before decoding).

    ``limit_bytes`` is the limit and ``decoded_bytes`` what the footer (or the row groups read so far) declares.
    """

    def __init__(self, decoded_bytes: int, limit_bytes: int, when: str = "the Parquet footer declares") -> None:
        super().__init__(
            f"{when} {decoded_bytes} bytes of decoded columns, over the limit of {limit_bytes} "
            "bytes (max_decoded_bytes)"
        )
        self.decoded_bytes = int(decoded_bytes)
        self.limit_bytes = int(limit_bytes)


def _problem(column: str | None, rows: tuple[int, int] | list[int] | None, message: str) -> dict[str, Any]:
    return {"column": column, "rows": None if rows is None else [int(rows[0]), int(rows[1])], "message": message}


def _row_span(mask: NDArray) -> tuple[int, int, int]:
    idx = np.flatnonzero(mask)
    return int(idx[0]), int(idx[-1]), int(idx.size)


# ----------------------------------------------------------------------------------------------------------
# Derivatives (sec. 4)


def default_window(polyorder: int = 3) -> int:
    """Default derivative window in samples: ``2 * polyorder + 3`` (9 for the default cubic).

    The window is a number of neighbouring samples, so its length in time follows the sampling: 9 sample
    intervals on regular sampling, the local spacing of the 9 nearest (by index) samples on irregular
    sampling. The bias of a cubic fit shrinks as O(dt^4) when sampling gets finer, and 9 points average
    measurement noise down (derivative noise ~ sigma / (dt * 9^1.5)) while spanning only ~5 % of a cycle
    at 200 samples per cycle (the simulator's default) or ~8 % at 120 (the C. elegans recording).
    """
    return 2 * int(polyorder) + 3


def is_regular(t: ArrayLike) -> bool:
    """True when the sample intervals of ``t`` agree to within ``REGULAR_RTOL`` of their median."""
    dt = np.diff(np.asarray(t, dtype=float))
    if dt.size == 0:
        return True
    return bool(np.ptp(dt) <= REGULAR_RTOL * np.median(dt))


def estimate_derivative(
    t: ArrayLike, values: ArrayLike, window: int | None = None, polyorder: int = 3
) -> NDArray[np.float64]:
    """d values / dt along axis 0 for one trial (t strictly increasing).

    Regular sampling: Savitzky-Golay (``scipy.signal.savgol_filter(deriv=1, delta=dt, mode="interp")``).
    Irregular sampling: at each sample a polynomial of degree ``polyorder`` is fitted by weighted least
    squares to ``window`` neighbouring samples (centred by index, shifted inwards at the ends like
    Savitzky-Golay's "interp" mode) with tricube weights in time distance, and its slope is taken. Batched
    normal equations over blocks of samples, no loop over samples. ``window`` defaults to
    `default_window` (odd, > polyorder). values: (n,) or (n, c); returns float64 of the same shape.
    """
    t = np.asarray(t, dtype=np.float64)
    y = np.asarray(values, dtype=np.float64)
    if t.ndim != 1:
        raise InputError(f"t must be 1-D; got shape {t.shape}")
    if y.ndim not in (1, 2) or y.shape[0] != t.shape[0]:
        raise InputError(f"values must have shape ({t.shape[0]},) or ({t.shape[0]}, c); got shape {y.shape}")
    polyorder = int(polyorder)
    window = default_window(polyorder) if window is None else int(window)
    n = t.shape[0]
    if polyorder < 1:
        raise InputError(f"polyorder must be >= 1 to estimate a derivative; got {polyorder}")
    if window % 2 == 0 or window <= polyorder:
        raise InputError(f"window must be odd and greater than polyorder={polyorder}; got {window}")
    if n < window:
        raise InputError(f"need at least window={window} samples to estimate a derivative; got {n}")
    if not np.all(np.isfinite(t)) or not np.all(np.isfinite(y)):
        raise InputError("t and values must be finite to estimate a derivative")
    dt = np.diff(t)
    if np.any(dt <= 0):
        first = int(np.flatnonzero(dt <= 0)[0])
        raise InputError(f"t must be strictly increasing; rows {first}-{first + 1} are not")
    if is_regular(t):
        return savgol_filter(y, window, polyorder, deriv=1, delta=float(np.mean(dt)), axis=0, mode="interp")
    return _local_polynomial_derivative(t, y, window, polyorder)


def _local_polynomial_derivative(t: NDArray, y: NDArray, window: int, polyorder: int) -> NDArray:
    """Slope at each t_i of a tricube-weighted degree-``polyorder`` fit to ``window`` neighbours."""
    n = t.shape[0]
    half = window // 2
    flat = y.reshape(n, -1)
    t_win = sliding_window_view(t, window)  # (n - window + 1, window), a view
    y_win = sliding_window_view(flat, window, axis=0)  # (n - window + 1, c, window), a view
    powers = np.arange(polyorder + 1)
    hankel = powers[:, None] + powers[None, :]
    e1 = np.zeros(polyorder + 1)
    e1[1] = 1.0
    bandwidth = (half + 1) / half  # centred regular window: weights tricube(k / (half + 1)), all > 0
    out = np.empty_like(flat)
    for lo in range(0, n, _CHUNK):  # blocks of samples, bounding memory; vectorized within a block
        hi = min(lo + _CHUNK, n)
        i = np.arange(lo, hi)
        start = np.clip(i - half, 0, n - window)
        tau = t_win[start] - t[i, None]  # (m, window), increasing along the window
        scale = np.maximum(-tau[:, 0], tau[:, -1])  # max |tau| > 0 (t strictly increasing)
        u = tau / scale[:, None]
        a = np.abs(u) / bandwidth
        a = 1.0 - a * a * a
        wu = np.empty((2 * polyorder + 1,) + u.shape)  # wu[k] = w u^k, tricube weights w
        wu[0] = a * a * a
        for k in range(1, 2 * polyorder + 1):  # loop over polynomial degree, not samples
            np.multiply(wu[k - 1], u, out=wu[k])
        moments = wu.sum(axis=2).T  # sum_w w u^k, (m, 2p + 1)
        gram = moments[:, hankel]  # normal equations V^T W V, (m, p + 1, p + 1)
        z = np.linalg.solve(gram, np.broadcast_to(e1, (i.size, polyorder + 1))[..., None])[..., 0]
        h = np.einsum("kmw,mk->mw", wu[: polyorder + 1], z) / scale[:, None]  # slope weights
        out[lo:hi] = (y_win[start] @ h[..., None])[..., 0]
    return out.reshape(y.shape)


# ----------------------------------------------------------------------------------------------------------
# The table


@dataclass(frozen=True, eq=False)
class TrajectoryTable:
    """A validated trajectory table: ``data`` (pandas DataFrame) and ``metadata`` (JSON-able dict).

    Constructing one validates ``data`` (raising `TableError`); `validate`, `from_frame` and `read_table`
    are the usual entry points. Estimated velocities are cached on the instance.
    """

    data: pd.DataFrame
    metadata: dict = field(default_factory=dict)
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        data, metadata = _checked(self.data, self.metadata)
        object.__setattr__(self, "data", data)
        object.__setattr__(self, "metadata", metadata)

    @classmethod
    def _trusted(cls, data: pd.DataFrame, metadata: dict) -> TrajectoryTable:
        """Build from already validated parts (no second validation)."""
        obj = cls.__new__(cls)
        object.__setattr__(obj, "data", data)
        object.__setattr__(obj, "metadata", metadata)
        object.__setattr__(obj, "_cache", {})
        return obj

    # --- schema ------------------------------------------------------------------------------------------
    @property
    def shape_columns(self) -> list[str]:
        """``["r0", ..., "r{d-1}"]``."""
        return _shape_columns(self.data.columns)

    @property
    def dim(self) -> int:
        """Shape-space dimension d."""
        return len(self.shape_columns)

    @property
    def n_rows(self) -> int:
        return len(self.data)

    @property
    def has_pose(self) -> bool:
        """x, y and theta present and not all NaN."""
        return _has_values(self.data, POSE_COLUMNS)

    @property
    def has_power(self) -> bool:
        return _has_values(self.data, ("power",))

    @property
    def has_shape_velocities(self) -> bool:
        return _has_values(self.data, [f"rdot{j}" for j in range(self.dim)])

    @property
    def has_body_velocities(self) -> bool:
        return _has_values(self.data, BODY_VELOCITY_COLUMNS)

    @property
    def trial_ids(self) -> list[int]:
        """Sorted trial ids (``[0]`` without a trial column)."""
        if "trial" not in self.data.columns:
            return [0]
        return [int(v) for v in np.unique(self.data["trial"].to_numpy())]

    # --- trials ------------------------------------------------------------------------------------------
    def trial_labels(self) -> NDArray[np.int64]:
        """The trial id of every row (zeros without a trial column)."""
        if "trial" not in self.data.columns:
            return np.zeros(self.n_rows, dtype=np.int64)
        return self.data["trial"].to_numpy(dtype=np.int64)

    def _trial_rows(self) -> list[slice | NDArray[np.intp]]:
        """Row positions of each trial (in trial_ids order, rows in table order)."""
        if "rows" not in self._cache:
            self._cache["rows"] = _group_rows(self.data)
        return self._cache["rows"]

    def trials(self) -> list[TrajectoryTable]:
        """One table per trial, in `trial_ids` order."""
        groups = self._trial_rows()
        if len(groups) == 1:
            return [self]
        return [
            TrajectoryTable._trusted(self.data.iloc[rows].reset_index(drop=True), dict(self.metadata))
            for rows in groups
        ]

    def select_shapes(self, channels: Sequence[int]) -> TrajectoryTable:
        """The table with only the shape channels ``channels`` (0-based, in that order), renumbered r0.. (their
        rdot columns too); the other channels are dropped, every non-shape column is kept. The metadata's
        ``shape_channels`` lists the original index of each kept channel (so names in the metadata still apply)."""
        d = self.dim
        chosen = [int(c) for c in channels]
        if not chosen or len(set(chosen)) != len(chosen) or any(not 0 <= c < d for c in chosen):
            raise InputError(f"shape channels must be distinct indices in 0..{d - 1}, got {list(channels)}")
        shape_like = {f"r{j}" for j in range(d)} | {f"rdot{j}" for j in range(d)}
        kept = [c for c in self.data.columns if c not in shape_like]
        renamed = {f"r{c}": f"r{k}" for k, c in enumerate(chosen)}
        if self.has_shape_velocities:
            renamed |= {f"rdot{c}": f"rdot{k}" for k, c in enumerate(chosen)}
        data = self.data[kept + list(renamed)].rename(columns=renamed)
        before = self.metadata.get("shape_channels")
        original = [int(before[c]) for c in chosen] if before is not None and len(before) == d else chosen
        return TrajectoryTable._trusted(data, {**self.metadata, "shape_channels": original})

    # --- columns as arrays -------------------------------------------------------------------------------
    def times(self) -> NDArray[np.float64]:
        """t, (n,)."""
        return self.data["t"].to_numpy(dtype=np.float64)

    def sample_durations(self) -> NDArray[np.float64]:
        """Trapezoid weights (n,) of each row within its trial: half the time to each neighbour, so
        ``sum(w * y)`` is the trapezoid integral of y over each trial."""
        t, w = self.times(), np.zeros(self.n_rows)
        for rows in self._trial_rows():
            gaps = np.diff(t[rows])
            w[rows] = 0.5 * (np.concatenate([[0.0], gaps]) + np.concatenate([gaps, [0.0]]))
        return w

    def shapes(self) -> NDArray[np.float64]:
        """Shapes r, (n, d)."""
        return self.data[self.shape_columns].to_numpy(dtype=np.float64)

    def poses(self) -> NDArray[np.float64] | None:
        """World poses (x, y, theta), (n, 3), or None for a shape-only table."""
        return self.data[list(POSE_COLUMNS)].to_numpy(dtype=np.float64) if self.has_pose else None

    def power(self) -> NDArray[np.float64] | None:
        """Instantaneous cost rate P, (n,), or None."""
        return self.data["power"].to_numpy(dtype=np.float64) if self.has_power else None

    def true_phase(self) -> NDArray[np.float64] | None:
        """A simulator's true phase, (n,), or None."""
        return self.data["phase"].to_numpy(dtype=np.float64) if _has_values(self.data, ("phase",)) else None

    # --- velocities --------------------------------------------------------------------------------------
    def shape_velocities(self) -> NDArray[np.float64]:
        """dr/dt, (n, d): the rdot columns, else estimated per trial (`estimate_derivative`). Cached and
        read-only (copy before modifying in place)."""
        if "rdot" not in self._cache:
            if self.has_shape_velocities:
                rdot = self.data[[f"rdot{j}" for j in range(self.dim)]].to_numpy(dtype=np.float64)
            else:
                rdot = self._per_trial(self.shapes())
            rdot.flags.writeable = False  # cached: shared by every caller
            self._cache["rdot"] = rdot
        return self._cache["rdot"]

    def body_velocities(self) -> NDArray[np.float64]:
        """Body velocity xi = g^-1 g_dot, (n, 3) rows (x, y, theta): the xi columns, else from the poses.

        Per trial: theta is unwrapped, x, y and unwrapped theta are differentiated (`estimate_derivative`),
        and xi = (R(-theta) (x_dot, y_dot), theta_dot) = Ad_{(0, 0, theta)^-1} (x_dot, y_dot, theta_dot)
        (through `gaitlab.se2`). Cached and read-only. Raises ValueError on a shape-only table.
        """
        if "xi" not in self._cache:
            if self.has_body_velocities:
                xi = self.data[list(BODY_VELOCITY_COLUMNS)].to_numpy(dtype=np.float64)
            elif (poses := self.poses()) is None:
                raise InputError(
                    "the table has no pose columns (x, y, theta) with data (absent or all NaN: a shape-only "
                    "recording) and no xi_x, xi_y, xi_theta columns, so body velocities cannot be estimated "
                    "and a connection cannot be fitted; phase and cycle analysis still work on the shapes"
                )
            else:
                theta = np.empty(len(poses))
                for rows in self._trial_rows():
                    theta[rows] = np.unwrap(poses[rows, 2])
                rates = self._per_trial(np.column_stack([poses[:, :2], theta]))
                rotation = np.zeros_like(poses)
                rotation[:, 2] = theta
                xi = np.einsum("nij,nj->ni", se2.adjoint(se2.inverse(rotation)), rates)
            xi.flags.writeable = False  # cached: shared by every caller
            self._cache["xi"] = xi
        return self._cache["xi"]

    def _per_trial(self, values: NDArray) -> NDArray[np.float64]:
        """estimate_derivative applied to each trial separately (never across trials)."""
        t = self.times()
        out = np.empty(values.shape, dtype=np.float64)
        for rows in self._trial_rows():
            out[rows] = estimate_derivative(t[rows], values[rows])
        return out


def _shape_columns(columns: pd.Index) -> list[str]:
    idx = sorted(int(m.group(1)) for c in columns if isinstance(c, str) and (m := _SHAPE_RE.match(c)))
    return [f"r{j}" for j in idx]


def _has_values(data: pd.DataFrame, columns) -> bool:
    columns = list(columns)
    if not columns or any(c not in data.columns for c in columns):
        return False
    return bool(data[columns[0]].notna().any())  # validation makes each column all-finite or all-NaN


def _group_rows(data: pd.DataFrame) -> list[slice | NDArray[np.intp]]:
    """Rows of each trial: a slice when the trial's rows are contiguous (no copies when indexing)."""
    if "trial" not in data.columns:
        return [slice(0, len(data))]
    codes, _ = pd.factorize(data["trial"], sort=True)
    order = np.argsort(codes, kind="stable")
    bounds = np.flatnonzero(np.diff(codes[order])) + 1
    return [
        slice(int(rows[0]), int(rows[-1]) + 1) if rows[-1] - rows[0] + 1 == rows.size else rows
        for rows in np.split(order, bounds)
    ]


# ----------------------------------------------------------------------------------------------------------
# Validation


def validate(frame: pd.DataFrame, metadata: Mapping | None = None) -> TrajectoryTable:
    """Check ``frame`` against the schema and return a `TrajectoryTable`; raise `TableError` listing every
    problem (column, 0-based rows [first, last], message). ``metadata`` defaults to
    ``frame.attrs["gaitlab"]``. The input frame is not modified."""
    data, meta = _checked(frame, metadata)
    return TrajectoryTable._trusted(data, meta)


def from_frame(frame: pd.DataFrame, metadata: Mapping | None = None) -> TrajectoryTable:
    """A table from a DataFrame such as `gaitlab.simulate.simulate` returns (metadata in attrs["gaitlab"])."""
    return validate(frame, metadata)


def _checked(frame: Any, metadata: Mapping | None, copy: bool = True) -> tuple[pd.DataFrame, dict]:
    """The checked frame and metadata; ``copy=False`` (a frame the caller owns, e.g. just decoded) keeps the
    frame's arrays instead of copying them."""
    if not isinstance(frame, pd.DataFrame):
        raise TableError(f"expected a pandas DataFrame, got {type(frame).__name__}")
    if metadata is None:
        metadata = frame.attrs.get(METADATA_KEY, {})
    if not isinstance(metadata, Mapping):
        raise TableError(f"metadata must be a dict, got {type(metadata).__name__}")
    meta = {k: v for k, v in metadata.items() if k != "warnings"}
    problems: list[dict[str, Any]] = []
    warnings: list[str] = []
    columns = list(frame.columns)

    dupes = sorted({str(c) for c in columns if columns.count(c) > 1})
    for c in dupes:
        problems.append(_problem(c, None, "column name appears more than once"))
    if dupes:
        raise TableError(problems)

    shape_idx = sorted(int(m.group(1)) for c in columns if isinstance(c, str) and (m := _SHAPE_RE.match(c)))
    rdot_idx = sorted(int(m.group(1)) for c in columns if isinstance(c, str) and (m := _RDOT_RE.match(c)))
    known = set(_FIXED_COLUMNS) | {f"r{j}" for j in shape_idx} | {f"rdot{j}" for j in rdot_idx}
    unknown = [str(c) for c in columns if c not in known]
    if unknown:
        warnings.append(f"unknown columns kept but not used: {', '.join(unknown)}")

    if "t" not in columns:
        problems.append(_problem("t", None, "missing column 't' (time in seconds)"))
    if not shape_idx:
        problems.append(_problem(None, None, "no shape columns: expected r0 .. r{d-1} (d >= 1)"))
    else:
        missing = sorted(set(range(shape_idx[-1] + 1)) - set(shape_idx))
        for j in missing:
            problems.append(
                _problem(
                    f"r{j}",
                    None,
                    f"missing shape column r{j}: shape columns must be r0 .. r{{d-1}} without gaps "
                    f"(found {', '.join(f'r{k}' for k in shape_idx)})",
                )
            )
    if rdot_idx and shape_idx and rdot_idx != list(range(len(shape_idx))):
        problems.append(
            _problem(
                "rdot",
                None,
                f"shape velocity columns must be all of rdot0 .. rdot{len(shape_idx) - 1} to match the shape "
                f"columns, or none (found {', '.join(f'rdot{k}' for k in rdot_idx)})",
            )
        )
    group: Sequence[str]
    for group in (POSE_COLUMNS, BODY_VELOCITY_COLUMNS):
        present = [c for c in group if c in columns]
        if present and len(present) < len(group):
            absent = [c for c in group if c not in columns]
            problems.append(
                _problem(
                    absent[0],
                    None,
                    f"columns {', '.join(group)} come together: {', '.join(present)} present but "
                    f"{', '.join(absent)} missing",
                )
            )

    numeric: dict[str, NDArray] = {}
    for c in columns:
        if c not in known:
            continue
        s = frame[c]
        if pd.api.types.is_bool_dtype(s.dtype) or not pd.api.types.is_numeric_dtype(s.dtype):
            problems.append(_problem(c, None, f"column is not numeric (dtype {s.dtype})"))
            continue
        numeric[c] = s.to_numpy(dtype=np.float64, na_value=np.nan)  # a view when already float64

    required = ["t"] + [f"r{j}" for j in shape_idx]
    for c in required:
        if c in numeric:
            bad = ~np.isfinite(numeric[c])
            if bad.any():
                first, last, count = _row_span(bad)
                problems.append(_problem(c, (first, last), f"{count} non-finite value(s) (NaN or inf)"))

    optional_groups: list[tuple[Sequence[str], str]] = [
        (POSE_COLUMNS, "pose"),
        (BODY_VELOCITY_COLUMNS, "body velocity"),
        ([f"rdot{j}" for j in rdot_idx], "shape velocity"),
        (("power",), "power"),
        (("phase",), "phase"),
    ]
    for group, label in optional_groups:
        arrays = [(c, numeric[c]) for c in group if c in numeric]
        if not arrays:
            continue
        if all(np.isnan(a).all() for _, a in arrays):
            if label == "pose":
                warnings.append("pose columns x, y, theta are all NaN: shape-only table")
            continue
        for c, a in arrays:
            bad = ~np.isfinite(a)
            if bad.any():
                first, last, count = _row_span(bad)
                problems.append(
                    _problem(
                        c,
                        (first, last),
                        f"{count} non-finite value(s) in {label} column; {label} columns must be finite in every "
                        f"row or entirely NaN (absent)",
                    )
                )

    n = len(frame)
    trial = None
    if "trial" in numeric:
        tr = numeric["trial"]
        bad = ~np.isfinite(tr) | (tr != np.round(tr))
        if bad.any():
            first, last, count = _row_span(bad)
            problems.append(_problem("trial", (first, last), f"{count} non-integer value(s); trial must be an integer"))
        else:
            trial = tr.astype(np.int64)
    elif "trial" not in columns:
        trial = np.zeros(n, dtype=np.int64)

    if trial is not None:
        if "trial" in columns:
            codes, uniques = pd.factorize(trial, sort=True)
        else:  # one trial: nothing to factorize (the zeros above are never touched, so take no memory)
            codes, uniques = np.zeros(n, dtype=np.int8), np.zeros(min(n, 1), dtype=np.int64)
        grouped = n < 2 or bool((codes[1:] >= codes[:-1]).all())  # trials in order: no sorted copies needed
        order = None if grouped else np.argsort(codes, kind="stable")
        sorted_codes = codes if order is None else codes[order]
        starts = np.concatenate([[0], np.flatnonzero(np.diff(sorted_codes)) + 1]) if n else np.zeros(0, int)
        counts = np.diff(np.concatenate([starts, [n]])) if n else np.zeros(0, int)
        label_col = "trial" if "trial" in columns else "t"
        if n == 0:
            problems.append(_problem(None, None, f"the table has no rows; each trial needs >= {MIN_SAMPLES} samples"))
        for k in np.flatnonzero(counts < MIN_SAMPLES):
            span = slice(starts[k], starts[k] + counts[k])
            rows = np.arange(n)[span] if order is None else order[span]
            problems.append(
                _problem(
                    label_col,
                    (rows.min(), rows.max()),
                    f"trial {int(uniques[k])} has {int(counts[k])} sample(s); at least {MIN_SAMPLES} are needed",
                )
            )
        if "t" in numeric and n > 1:
            ts = numeric["t"] if order is None else numeric["t"][order]
            finite = np.isfinite(ts)
            pairs_ok = finite[1:] & finite[:-1]  # non-finite t is reported above, not twice
            bad_pair = (np.diff(ts) <= 0) & (np.diff(sorted_codes) == 0) & pairs_ok
            if bad_pair.any():
                bad_rows = np.flatnonzero(bad_pair) + 1 if order is None else order[1:][bad_pair]
                bad_codes = sorted_codes[1:][bad_pair]
                for k in np.unique(bad_codes):
                    rows = bad_rows[bad_codes == k]
                    problems.append(
                        _problem(
                            "t",
                            (rows.min(), rows.max()),
                            f"t is not strictly increasing within trial {int(uniques[k])} "
                            f"({rows.size} row(s) not later than the previous row of the trial)",
                        )
                    )

    if problems:
        raise TableError(problems)

    default_index = isinstance(frame.index, pd.RangeIndex) and frame.index.equals(pd.RangeIndex(len(frame)))
    data = frame if not copy and default_index else frame.reset_index(drop=True)
    if "trial" in columns and data["trial"].dtype != np.int64:
        data = data.assign(trial=trial)
    data.attrs = {}
    if warnings:
        meta["warnings"] = warnings
    return data, meta


# ----------------------------------------------------------------------------------------------------------
# Parquet I/O


MAX_METADATA_DEPTH = 32
"""Deepest nesting of arrays and objects accepted in the "gaitlab" metadata JSON."""

_DECODED_WIDTH = 8  # bytes per value of a decoded numeric column (the schema's columns are read as float64)
_BATCH_ROWS = 1 << 16  # rows decoded at a time by read_table
_NUMERIC_PHYSICAL = frozenset(("BOOLEAN", "INT32", "INT64", "INT96", "FLOAT", "DOUBLE"))


@dataclass(frozen=True)
class ParquetSummary:
    """What a Parquet footer says, read without decoding any data.

    ``uncompressed_bytes`` is the footer's encoded (uncompressed page) size; ``decoded_bytes`` is what the
    columns `read_table` decodes take in memory (rows x 8 bytes per schema column), which a dictionary- or
    run-length-encoded file can make far larger than the file or its pages.
    """

    rows: int
    columns: int
    row_groups: int
    uncompressed_bytes: int
    column_names: tuple[str, ...] = ()
    decoded_bytes: int = 0


Source = str | os.PathLike | IO[bytes]


def _check_magic(source: Source) -> None:
    """Raise TableError unless source starts and ends with the Parquet magic bytes."""
    if isinstance(source, (str, os.PathLike)):
        try:
            with open(source, "rb") as f:
                _check_magic_handle(f, f"{os.fspath(source)!r}")
        except OSError as exc:
            raise TableError(f"cannot open {os.fspath(source)!r}: {exc.strerror or exc}") from exc
    else:
        pos = source.tell()
        try:
            _check_magic_handle(source)
        finally:
            source.seek(pos)


def _check_magic_handle(f: IO[bytes], name: str = "the data") -> None:
    f.seek(0, os.SEEK_END)
    size = f.tell()
    f.seek(0)
    head = f.read(4)
    if size == 0:
        raise TableError(f"{name} is empty (0 bytes), not a Parquet file")
    if head != b"PAR1":
        raise TableError(
            f"{name} is not a Parquet file (no PAR1 magic bytes at the start); a CSV must be converted first, "
            "e.g. pandas.read_csv(IN).to_parquet(OUT)"
        )
    if size < 12:
        raise TableError("truncated or corrupt Parquet: the file is too short to hold a footer")
    f.seek(size - 4)
    if f.read(4) != b"PAR1":
        raise TableError("truncated or corrupt Parquet: no PAR1 footer at the end of the file")


def _open_parquet(source: Source) -> pq.ParquetFile:
    _check_magic(source)
    try:
        return pq.ParquetFile(source)
    except (pa.ArrowException, OSError, ValueError) as exc:
        raise TableError(f"truncated or corrupt Parquet: {exc}") from exc


def _schema_columns(names: Sequence[str]) -> list[str]:
    """The columns `read_table` decodes (the others are skipped and named in a warning)."""
    return [c for c in names if c in _FIXED_COLUMNS or _SHAPE_RE.match(c) or _RDOT_RE.match(c)]


def _summary(pf: pq.ParquetFile) -> ParquetSummary:
    md = pf.metadata
    uncompressed = sum(md.row_group(i).total_byte_size for i in range(md.num_row_groups))
    names = tuple(pf.schema_arrow.names)
    decoded = int(md.num_rows) * _DECODED_WIDTH * len(_schema_columns(names))
    return ParquetSummary(
        int(md.num_rows), int(md.num_columns), int(md.num_row_groups), int(uncompressed), names, decoded
    )


def inspect_parquet(path_or_file: Source) -> ParquetSummary:
    """Rows, columns, row groups, encoded and decoded data size from the footer only (no data decoded), so a
    caller can enforce limits before reading (e.g. against decompression bombs)."""
    return _summary(_open_parquet(path_or_file))


def _json_depth(value: Any) -> int:
    """Nesting depth of a parsed JSON value (iterative: no recursion limit)."""
    depth, stack = 0, [(value, 1)]
    while stack:
        item, level = stack.pop()
        if isinstance(item, dict):
            item = list(item.values())
        if isinstance(item, list):
            depth = max(depth, level)
            stack.extend((child, level + 1) for child in item if isinstance(child, (dict, list)))
    return depth


def _metadata_from_schema(schema: pa.Schema) -> dict:
    kv = schema.metadata or {}
    for key in (METADATA_KEY, *_LEGACY_METADATA_KEYS):
        raw = kv.get(key.encode())
        if raw is None:
            continue
        too_deep = TableError(
            f"Parquet metadata key {key!r} nests arrays or objects deeper than {MAX_METADATA_DEPTH} levels"
        )
        try:
            meta = json.loads(raw)
        except RecursionError:
            raise too_deep from None
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise TableError(f"Parquet metadata key {key!r} is not valid JSON: {exc}") from exc
        if not isinstance(meta, dict):
            raise TableError(f"Parquet metadata key {key!r} must hold a JSON object, got {type(meta).__name__}")
        if _json_depth(meta) > MAX_METADATA_DEPTH:
            raise too_deep
        return meta
    return {}


def _non_numeric(pf: pq.ParquetFile, columns: Sequence[str]) -> list[dict[str, Any]]:
    """Schema columns stored as bytes or strings (refused before decoding: their decoded size is unbounded)."""
    physical = {pf.schema.column(i).name: pf.schema.column(i).physical_type for i in range(len(pf.schema))}
    return [
        _problem(c, None, f"column is not numeric (Parquet type {physical[c]})")
        for c in columns
        if physical.get(c, "DOUBLE") not in _NUMERIC_PHYSICAL
    ]


def _column_dtype(arrow_type: pa.DataType) -> np.dtype:
    """The NumPy dtype pandas gives a column of ``arrow_type`` (validation then names a non-numeric one)."""
    try:
        return np.dtype(arrow_type.to_pandas_dtype())
    except (NotImplementedError, TypeError):
        return np.dtype(object)


def _decode(pf: pq.ParquetFile, columns: list[str], rows: int, max_decoded_bytes: int | None) -> pd.DataFrame:
    """Decode ``columns`` in batches of `_BATCH_ROWS` into preallocated arrays, so peak memory is the decoded
    table plus one batch (a whole-file read holds Arrow's copy and pandas' at once), and stop as soon as the
    rows read pass the footer's count or ``max_decoded_bytes``."""
    schema = pf.schema_arrow
    out = {c: np.empty(rows, dtype=_column_dtype(schema.field(c).type)) for c in columns}
    limit = rows if max_decoded_bytes is None else min(rows, max_decoded_bytes // (_DECODED_WIDTH * len(columns)))
    start = 0
    try:
        for batch in pf.iter_batches(batch_size=_BATCH_ROWS, columns=columns, use_threads=False):
            n = batch.num_rows
            if start + n > limit:
                raise TableTooLarge(
                    (start + n) * _DECODED_WIDTH * len(columns),
                    max_decoded_bytes or rows * _DECODED_WIDTH * len(columns),
                    "the row groups hold",
                )
            for c in columns:
                values = batch.column(c)
                if values.null_count and out[c].dtype.kind in "iub":  # nulls in an integer column: NaN
                    out[c] = out[c].astype(np.float64)
                if out[c].dtype.kind == "f" and values.type != pa.float64():
                    values = values.cast(pa.float64())
                out[c][start : start + n] = values.to_numpy(zero_copy_only=False)
            start += n
    except MemoryError:  # pyarrow's ArrowMemoryError is also an ArrowException: not a corrupt file
        raise
    except TableError:
        raise
    except (pa.ArrowException, OSError, ValueError) as exc:
        raise TableError(f"truncated or corrupt Parquet: {exc}") from exc
    if start != rows:
        raise TableError(f"truncated or corrupt Parquet: the footer declares {rows} rows, the row groups hold {start}")
    return pd.DataFrame(out, columns=columns, copy=False)


def read_table(path: Source, max_decoded_bytes: int | None = None) -> TrajectoryTable:
    """Read and validate a trajectory table from Parquet.

    Only schema columns are decoded (unknown columns are skipped and listed in metadata["warnings"]), one row
    group at a time into preallocated arrays (`_decode`), so peak memory stays near one copy. With
    ``max_decoded_bytes``, a table whose footer declares more decoded bytes (see `ParquetSummary.decoded_bytes`)
    is refused before any page is decoded, and so is one whose row groups turn out larger while reading
    (`TableTooLarge`). Metadata comes from the key-value key "gaitlab" (JSON, at most
    MAX_METADATA_DEPTH levels deep), else "gait_meta". Raises `TableError` for a file that is not Parquet, is
    truncated or corrupt, or fails validation.
    """
    pf = _open_parquet(path)
    summary = _summary(pf)
    if max_decoded_bytes is not None and summary.decoded_bytes > max_decoded_bytes:
        raise TableTooLarge(summary.decoded_bytes, max_decoded_bytes)
    schema = pf.schema_arrow
    meta = _metadata_from_schema(schema)
    names = list(schema.names)
    wanted = _schema_columns(names)
    skipped = [c for c in names if c not in wanted]
    refused = _non_numeric(pf, wanted)
    if refused:
        raise TableError(refused)
    frame = _decode(pf, wanted, summary.rows, max_decoded_bytes)
    table = TrajectoryTable._trusted(*_checked(frame, meta, copy=False))
    if skipped:
        table.metadata.setdefault("warnings", []).append(f"columns not read (not in the schema): {', '.join(skipped)}")
    return table


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON-serializable")


def write_table(table_or_frame: TrajectoryTable | pd.DataFrame, path: str | os.PathLike) -> None:
    """Write a table to Parquet with its metadata as JSON under key "gaitlab".

    A DataFrame is validated first (metadata from attrs["gaitlab"]). The file is written to a temporary
    file in the same directory, flushed, fsynced and renamed into place (`gaitlab.io.atomic_write`): on any
    error the previous file, if any, is untouched and no temporary file remains.
    """
    table = table_or_frame if isinstance(table_or_frame, TrajectoryTable) else validate(table_or_frame)
    meta = {k: v for k, v in table.metadata.items() if k != "warnings"}
    try:
        meta_json = json.dumps(meta, default=_json_default)
    except (TypeError, ValueError) as exc:
        raise InputError(f"table metadata cannot be written as JSON: {exc}") from exc
    arrow = pa.Table.from_pandas(table.data, preserve_index=False)
    arrow = arrow.replace_schema_metadata({**(arrow.schema.metadata or {}), METADATA_KEY.encode(): meta_json.encode()})
    with atomic_write(path, "wb") as handle:
        pq.write_table(arrow, handle)


# ----------------------------------------------------------------------------------------------------------
# Summary


def describe(table: TrajectoryTable) -> dict[str, Any]:
    """JSON-able summary for the CLI and the service."""
    t = table.times()
    spans, intervals, regular = [], [], True
    for rows in table._trial_rows():
        tr = t[rows]
        spans.append(tr[-1] - tr[0])
        intervals.append(np.diff(tr))
        regular = regular and is_regular(tr)
    dt = np.concatenate(intervals)
    median_dt = float(np.median(dt))
    return {
        "rows": table.n_rows,
        "trials": len(spans),
        "dim": table.dim,
        "shape_columns": table.shape_columns,
        "has_pose": table.has_pose,
        "has_power": table.has_power,
        "has_shape_velocities": table.has_shape_velocities,
        "has_body_velocities": table.has_body_velocities,
        "has_true_phase": table.true_phase() is not None,
        "duration": float(np.sum(spans)),
        "sample_rate": 1.0 / median_dt,
        "regular_sampling": bool(regular),
        "warnings": list(table.metadata.get("warnings", [])),
    }
