"""Rerun recordings (.rrd) of trajectory tables, fitted local models, gait scores and optimization runs.

Each public function builds one explicit ``rerun.RecordingStream`` (never the global one), logs whole
series with ``send_columns`` (one call per entity, no loop over samples), adds a default blueprint so
the file opens laid out, and either writes the .rrd atomically (temp file + fsync + rename) or returns
its bytes (for HTTP) when ``path`` is None.

Timelines: ``time`` (seconds, the table's own clock, per trial), ``sample`` (row index in the table),
``phase`` (integer degrees 0..359 along the fitted cycle), ``iteration`` (one step per optimization trial).
Shape-space pictures use the plane of the first two principal components of the recorded shapes (2D
views; the signs of principal components are arbitrary, so nothing is lost to rerun's y-down 2D axes).
The body in the world plane is drawn at z = 0 in a 3D view looking down with y up, so paths and turns
are not mirrored.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from gaitlab.constants import TWO_PI as _TWO_PI
from gaitlab.io import atomic_write_bytes

APPLICATION_ID = "gaitlab"
PHASE_STEPS = 360
"""Samples along the cycle on the ``phase`` timeline (one per degree)."""
MAX_BODY_FRAMES = 3000
"""At most this many samples per trial get the swimmer's links drawn (evenly strided)."""
MAX_FOLDED_POINTS = 20000
"""At most this many samples are drawn folded onto the cycle in the principal-component plane."""
ELLIPSES = 24
"""Noise-covariance ellipses drawn along the cycle."""
_ELLIPSE_POINTS = 48
_COMPONENTS = ("x", "y", "theta")


class _Recording:
    """One recording stream buffered in memory, with the views collected for its blueprint, per tab."""

    def __init__(self, name: str) -> None:
        self.rec = rr.RecordingStream(APPLICATION_ID, recording_id=uuid.uuid4())
        if not self.rec.is_enabled():
            raise RuntimeError(
                "rerun logging is disabled in this environment (RERUN=off?), so no recording can be written; "
                "unset RERUN to write one"
            )
        self._stream = self.rec.binary_stream()
        self.rec.send_recording_name(name)
        self.tabs: dict[str, list[Any]] = {}
        self.timeline = "time"

    def view(self, tab: str, view: Any) -> None:
        self.tabs.setdefault(tab, []).append(view)

    def finish(self, path: str | os.PathLike[str] | None) -> bytes | None:
        containers = [_arrange(name, views) for name, views in self.tabs.items()]
        self.rec.send_blueprint(
            rrb.Blueprint(rrb.Tabs(*containers), rrb.TimePanel(timeline=self.timeline), collapse_panels=False)
        )
        self.rec.flush()
        data = self._stream.read() or b""
        self.rec.disconnect()
        if path is None:
            return data
        atomic_write_bytes(path, data)
        return None


def _arrange(name: str, views: list[Any]) -> Any:
    """Lay out a tab: spatial views on the left, time series stacked on the right."""
    spatial = [v for v in views if isinstance(v, (rrb.Spatial2DView, rrb.Spatial3DView))]
    series = [v for v in views if not isinstance(v, (rrb.Spatial2DView, rrb.Spatial3DView))]
    if spatial and series:
        left = spatial[0] if len(spatial) == 1 else rrb.Vertical(*spatial)
        return rrb.Horizontal(left, rrb.Vertical(*series), name=name)
    return rrb.Vertical(*(spatial or series), name=name)


# ---------------------------------------------------------------------------------------------- helpers


def _time_indexes(t: np.ndarray, rows: np.ndarray) -> list[rr.TimeColumn]:
    return [rr.TimeColumn("time", duration=t), rr.TimeColumn("sample", sequence=rows)]


def _phase_indexes(steps: int = PHASE_STEPS) -> tuple[np.ndarray, list[rr.TimeColumn]]:
    phis = _TWO_PI * np.arange(steps) / steps
    return phis, [rr.TimeColumn("phase", sequence=np.round(np.degrees(phis)).astype(np.int64))]


def _send(rec: rr.RecordingStream, entity: str, indexes: list[rr.TimeColumn], columns: Any) -> None:
    """send_columns in strict mode: a malformed column raises instead of being dropped with a warning."""
    rec.send_columns(entity, indexes=indexes, columns=columns, strict=True)


def _static(rec: rr.RecordingStream, entity: str, archetype: Any) -> None:
    """Log static data (visible on every timeline) in strict mode."""
    rec.log(entity, archetype, static=True, strict=True)


def _series(
    rec: rr.RecordingStream, entity: str, indexes: list[rr.TimeColumn], values: np.ndarray, names: Sequence[str]
) -> None:
    """Log an (n, m) array as m named scalar series on one entity."""
    values = np.asarray(values, dtype=float).reshape(len(values), -1)
    _static(rec, entity, rr.SeriesLines(names=list(names)))
    _send(rec, entity, indexes=indexes, columns=rr.Scalars.columns(scalars=values))


def _hue_colors(phi: np.ndarray) -> np.ndarray:
    """RGB (n, 3) uint8 colours cycling once per 2 pi of phase (HSV hue, s = 0.75, v = 0.9)."""
    h = (np.mod(phi, _TWO_PI) / _TWO_PI) * 6.0
    s, v = 0.75, 0.9
    c = v * s
    x = c * (1.0 - np.abs(np.mod(h, 2.0) - 1.0))
    sector = np.floor(h).astype(int) % 6
    zero = np.zeros_like(h)
    table = np.stack(
        [
            np.stack([c + zero, x, zero], -1),
            np.stack([x, c + zero, zero], -1),
            np.stack([zero, c + zero, x], -1),
            np.stack([zero, x, c + zero], -1),
            np.stack([x, zero, c + zero], -1),
            np.stack([c + zero, zero, x], -1),
        ],
        axis=0,
    )
    rgb = table[sector, np.arange(len(h))] + (v - c)
    return np.round(255 * rgb).astype(np.uint8)


class _Plane:
    """Projection onto the first two principal components of a set of shapes (d = 1: PC1 and 0)."""

    def __init__(self, shapes: np.ndarray) -> None:
        shapes = np.asarray(shapes, dtype=float)
        self.mean = shapes.mean(axis=0)
        centred = shapes - self.mean
        _, vectors = np.linalg.eigh(centred.T @ centred)  # ascending eigenvalues: PCs are the last columns
        basis = vectors[:, ::-1][:, :2]
        if basis.shape[1] < 2:
            basis = np.hstack([basis, np.zeros((basis.shape[0], 2 - basis.shape[1]))])
        self.basis = basis  # (d, 2)

    def points(self, r: np.ndarray) -> np.ndarray:
        return (np.asarray(r, dtype=float) - self.mean) @ self.basis

    def vectors(self, v: np.ndarray) -> np.ndarray:
        return np.asarray(v, dtype=float) @ self.basis

    def covariances(self, cov: np.ndarray) -> np.ndarray:
        return np.einsum("ia,...ij,jb->...ab", self.basis, cov, self.basis)


def _ellipses(centers: np.ndarray, cov2: np.ndarray) -> np.ndarray:
    """Closed one-standard-deviation ellipses (m, P, 2) of 2x2 covariances (m, 2, 2) about centers (m, 2)."""
    w, u = np.linalg.eigh(cov2)
    radii = np.sqrt(np.clip(w, 0.0, None))
    a = np.linspace(0.0, _TWO_PI, _ELLIPSE_POINTS)
    circle = np.stack([np.cos(a), np.sin(a)], axis=-1)  # (P, 2)
    return centers[:, None, :] + np.einsum("mij,mj,pj->mpi", u, radii, circle)


def _trial_rows(table: Any) -> list[tuple[str, np.ndarray]]:
    """(entity name, row indices) per trial, in the table's row order."""
    frame = table.data
    if "trial" not in frame.columns:
        return [("trial_0", np.arange(len(frame)))]
    trial = frame["trial"].to_numpy()
    return [(f"trial_{int(k)}", np.flatnonzero(trial == k)) for k in np.unique(trial)]


def _check_rows(name: str, values: Any, n: int) -> np.ndarray:
    values = np.asarray(values, dtype=float)
    if values.ndim != 1 or len(values) != n:
        raise ValueError(f"{name} must be a 1-D array with one value per table row ({n}), got shape {values.shape}")
    return values


def _check_swimmer(swimmer: Any, dim: int) -> None:
    if swimmer is not None and swimmer.dim != dim:
        raise ValueError(f"swimmer has shape dimension {swimmer.dim} but the data has {dim} shape columns")


def _table_swimmer(table: Any, swimmer: Any) -> Any:
    """The given swimmer, else the simulator's swimmer named in the table's metadata, else None."""
    if swimmer is not None:
        _check_swimmer(swimmer, table.dim)
        return swimmer
    meta = table.metadata or {}
    if meta.get("source") != "simulator" or meta.get("links") != table.dim + 1:
        return None
    from gaitlab.swimmer import Swimmer

    keys = ("total_length", "drag_ratio", "frame")
    return Swimmer(int(meta["links"]), **{k: meta[k] for k in keys if k in meta})


def _scale_to(vectors: np.ndarray, length: float) -> np.ndarray:
    """Scale a set of vectors so that the longest has ``length`` (zero vectors stay zero)."""
    longest = float(np.max(np.linalg.norm(vectors, axis=-1))) if vectors.size else 0.0
    return vectors * (length / longest) if longest > 0 else vectors


def _extent(points: np.ndarray) -> float:
    """Diagonal of the bounding box of (..., 2) points (1 when degenerate)."""
    flat = points.reshape(-1, 2)
    size = float(np.linalg.norm(flat.max(axis=0) - flat.min(axis=0))) if len(flat) else 0.0
    return size if size > 0 else 1.0


# ------------------------------------------------------------------------------------------ the data


def _log_table(R: _Recording, table: Any, phase: np.ndarray | None, swimmer: Any) -> None:
    """Shapes over time, phase over time, body path in the plane and the swimmer's links (per trial)."""
    rec = R.rec
    shapes, times = table.shapes(), table.times()
    poses = table.poses() if table.has_pose else None
    names = list(table.shape_columns)
    for trial, rows in _trial_rows(table):
        idx = _time_indexes(times[rows], rows)
        _series(rec, f"shape/{trial}", idx, shapes[rows], names)
        if phase is not None:
            _series(rec, f"phase/{trial}", idx, np.mod(phase[rows], _TWO_PI), ["phase (rad, wrapped)"])
        if poses is None:
            continue
        pose = poses[rows]
        xyz = _on_ground(pose[:, :2])
        _static(rec, f"world/{trial}/path", rr.LineStrips3D([xyz], radii=rr.Radius.ui_points(1.0)))
        _send(rec, f"world/{trial}/position", indexes=idx, columns=rr.Points3D.columns(positions=xyz))
        sub = rows[:: max(1, int(np.ceil(len(rows) / MAX_BODY_FRAMES)))]
        sub_idx = _time_indexes(times[sub], sub)
        if swimmer is not None:
            links = _on_ground(swimmer.chain_points(shapes[sub], poses[sub]))
            _send(rec, f"world/{trial}/body", indexes=sub_idx, columns=rr.LineStrips3D.columns(strips=links))
        else:
            length = 0.05 * _extent(pose[:, :2])
            heading = length * np.stack([np.cos(poses[sub, 2]), np.sin(poses[sub, 2])], axis=-1)
            _send(
                rec,
                f"world/{trial}/heading",
                indexes=sub_idx,
                columns=rr.Arrows3D.columns(origins=_on_ground(poses[sub, :2]), vectors=_on_ground(heading)),
            )
    R.view("data", rrb.TimeSeriesView(origin="/shape", name="shape"))
    if phase is not None:
        R.view("data", rrb.TimeSeriesView(origin="/phase", name="phase"))
    if poses is not None:
        _static(rec, "world", rr.ViewCoordinates.RIGHT_HAND_Z_UP)
        R.view("data", _plane_view("/world", poses[:, :2], "body in the plane (x right, y up)"))


def _on_ground(xy: np.ndarray) -> np.ndarray:
    """(..., 2) plane points as (..., 3) points at z = 0."""
    return np.concatenate([xy, np.zeros(xy.shape[:-1] + (1,))], axis=-1)


def _plane_view(origin: str, xy: np.ndarray, name: str) -> rrb.Spatial3DView:
    """A 3D view looking straight down on the z = 0 plane with y up (rerun's 2D views draw y downwards,
    which would mirror the body's path and turn left turns into right turns)."""
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    centre = 0.5 * (lo + hi)
    height = 1.5 * max(float(np.max(hi - lo)), 1.0)
    return rrb.Spatial3DView(
        origin=origin,
        name=name,
        eye_controls=rrb.EyeControls3D(
            position=[float(centre[0]), float(centre[1]), height],
            look_target=[float(centre[0]), float(centre[1]), 0.0],
            eye_up=[0.0, 1.0, 0.0],
        ),
    )


def record_table(
    table: Any,
    path: str | os.PathLike[str] | None = None,
    phase: Any = None,
    swimmer: Any = None,
    cycle: Any = None,
) -> bytes | None:
    """Record a trajectory table: shape channels over time, body path and links in the plane.

    ``phase`` (one value per row, e.g. ``Phaser.transform`` or ``LocalModel.phase_``) adds the phase
    over time; ``swimmer`` (a ``Swimmer`` with ``dim`` equal to the table's; default: the simulator's
    swimmer named in the table's metadata) draws its links at each sample from ``chain_points(r, pose)``
    (at most ``MAX_BODY_FRAMES`` per trial); without one, heading arrows are drawn. ``cycle`` (a fitted
    ``LimitCycle``, with ``phase``) adds the data folded onto the cycle in the plane of the first two
    principal components of the shapes, with the noise covariance as ellipses. Returns the .rrd bytes
    when ``path`` is None, else writes ``path`` atomically and returns None.
    """
    n = len(table.data)
    phase = None if phase is None else _check_rows("phase", phase, n)
    if cycle is not None and phase is None:
        raise ValueError("cycle needs phase: pass the phase of every row to fold the data onto the cycle")
    R = _Recording("gaitlab table")
    _log_table(R, table, phase, _table_swimmer(table, swimmer))
    if cycle is not None:
        _log_fold(R, table, phase, cycle, _Plane(table.shapes()))
    return R.finish(path)


# --------------------------------------------------------------------------------------- the model


def _log_fold(R: _Recording, table: Any, phase: np.ndarray, cycle: Any, plane: _Plane) -> np.ndarray:
    """The data folded by phase onto the limit cycle in the principal-component plane (points coloured
    by phase), the cycle theta(phi) as a strip, one-standard-deviation ellipses of the noise covariance
    C(phi) (the validity region of eq. 22) and the cycle point on the ``phase`` timeline; returns the
    cycle's projected points (PHASE_STEPS, 2)."""
    rec = R.rec
    phis, pidx = _phase_indexes()
    cyc = plane.points(np.asarray(cycle.shape(phis), dtype=float).reshape(PHASE_STEPS, -1))
    _static(rec, "cycle/limit_cycle", rr.LineStrips2D([np.vstack([cyc, cyc[:1]])], colors=[[20, 20, 20]]))
    shapes = table.shapes()
    keep = np.arange(len(shapes))[:: max(1, int(np.ceil(len(shapes) / MAX_FOLDED_POINTS)))]
    _static(
        rec,
        "cycle/data",
        rr.Points2D(plane.points(shapes[keep]), colors=_hue_colors(phase[keep]), radii=rr.Radius.ui_points(1.5)),
    )
    at = np.linspace(0, PHASE_STEPS, ELLIPSES, endpoint=False).astype(int)
    cov = np.asarray(cycle.covariance(phis[at]), dtype=float).reshape(ELLIPSES, table.dim, table.dim)
    rings = _ellipses(cyc[at], plane.covariances(cov))
    _static(rec, "cycle/noise_1sd", rr.LineStrips2D(rings, colors=_hue_colors(phis[at])))
    _send(
        rec,
        "cycle/current",
        indexes=pidx,
        columns=rr.Points2D.columns(positions=cyc, radii=np.full(PHASE_STEPS, 0.01 * _extent(cyc))),
    )
    R.view("cycle", rrb.Spatial2DView(origin="/cycle", name="cycle (PC1, PC2)"))
    return cyc


def _log_connection(R: _Recording, model: Any, plane: _Plane, cyc: np.ndarray) -> None:
    """The fitted connection along the cycle (eq. 12-13) on the ``phase`` timeline: A, dA/dr and C as
    series, and A's three rows as arrows (projected on the PC plane) at the current cycle point."""
    rec = R.rec
    phis, pidx = _phase_indexes()
    coef = model.coefficients(phis)
    A, dA, C = np.asarray(coef.A), np.asarray(coef.dA), np.asarray(coef.C)
    size = _extent(cyc)
    arrows = np.stack([_scale_to(plane.vectors(A[:, k]), 0.2 * size) for k in range(3)], axis=1)  # (K, 3, 2)
    _send(
        rec,
        "cycle/connection_rows",
        indexes=pidx,
        columns=rr.Arrows2D.columns(
            origins=np.repeat(cyc, 3, axis=0),
            vectors=arrows.reshape(-1, 2),
            colors=np.tile([[230, 60, 60], [60, 160, 60], [60, 90, 230]], (PHASE_STEPS, 1)),
            labels=np.tile(["A_x", "A_y", "A_theta"], PHASE_STEPS),
        ).partition(np.full(PHASE_STEPS, 3)),
    )
    d = A.shape[-1]
    for k, comp in enumerate(_COMPONENTS):
        _series(rec, f"connection/A/{comp}", pidx, A[:, k], [f"A_{comp}[{i}]" for i in range(d)])
        _series(
            rec,
            f"connection/dA/{comp}",
            pidx,
            dA[:, k].reshape(PHASE_STEPS, -1),
            [f"dA_{comp}[{i},{j}]" for i in range(d) for j in range(d)],
        )
    _series(rec, "connection/C", pidx, C, [f"C_{comp}" for comp in _COMPONENTS])
    for comp in _COMPONENTS:
        R.view("connection", rrb.TimeSeriesView(origin=f"/connection/A/{comp}", name=f"A, {comp} row"))
    for comp in _COMPONENTS:
        R.view("connection", rrb.TimeSeriesView(origin=f"/connection/dA/{comp}", name=f"dA/dr, {comp} row"))
    R.view("cycle", rrb.TimeSeriesView(origin="/connection/C", name="C = A(theta) theta_dot"))


def _log_velocities(R: _Recording, model: Any, table: Any, swimmer: Any) -> None:
    """Body velocities over time, one plot per component: measured (from the poses), data-driven
    (eq. 12) and template (eq. 17); with a swimmer also ground truth (eq. 15) and the analytic Taylor
    model (eq. 16), as in ``model.section61_predictions``. Without a swimmer the template uses the
    fitted connection: C(phi) = A(theta) theta_dot."""
    rec = R.rec
    phase = np.asarray(model.phase_, dtype=float)
    if swimmer is not None:
        from gaitlab.model import section61_predictions

        pred = section61_predictions(model, table, swimmer)
        columns = {
            "ground truth (eq. 15)": pred["ground_truth"],
            "data-driven (eq. 12)": pred["data_driven"],
            "analytic (eq. 16)": pred["analytic"],
            "template (eq. 17)": pred["template"],
        }
    else:
        columns = {
            "data-driven (eq. 12)": model.predict(phase, table.shapes(), table.shape_velocities())[0],
            "template (eq. 17)": model.coefficients(np.mod(phase, _TWO_PI)).C,
        }
    if table.has_pose or table.has_body_velocities:
        columns = {"measured": table.body_velocities(), **columns}
    names = list(columns)
    stacked = np.stack([np.asarray(columns[name], dtype=float) for name in names], axis=-1)  # (n, 3, m)
    times = table.times()
    for trial, rows in _trial_rows(table):
        idx = _time_indexes(times[rows], rows)
        for k, comp in enumerate(_COMPONENTS):
            _series(rec, f"velocity/{comp}/{trial}", idx, stacked[rows, k], names)
    for comp in _COMPONENTS:
        R.view("body velocity", rrb.TimeSeriesView(origin=f"/velocity/{comp}", name=f"body velocity {comp}"))


def _model_recording(name: str, model: Any, table: Any, swimmer: Any) -> tuple[_Recording, _Plane, np.ndarray]:
    phase = _check_rows("model.phase_", model.phase_, len(table.data))
    swimmer = _table_swimmer(table, swimmer)
    R = _Recording(name)
    _log_table(R, table, phase, swimmer)
    plane = _Plane(table.shapes())
    cyc = _log_fold(R, table, phase, model.cycle_, plane)
    _log_connection(R, model, plane, cyc)
    _log_velocities(R, model, table, swimmer)
    return R, plane, cyc


def record_model(
    model: Any, table: Any, path: str | os.PathLike[str] | None = None, swimmer: Any = None
) -> bytes | None:
    """Record a fitted ``LocalModel`` with the table it was fitted on.

    Adds to ``record_table``: the data folded by phase onto the limit cycle in the plane of the first two
    principal components of the shapes, one-standard-deviation ellipses of the noise covariance C(phi)
    projected on that plane, the connection A, dA/dr and C along the cycle (``phase`` timeline, also as
    arrows of A's rows at the current cycle point), and the measured / data-driven / template /
    ground-truth (with ``swimmer``) body velocities over time.
    """
    R, _, _ = _model_recording("gaitlab model", model, table, swimmer)
    return R.finish(path)


# ------------------------------------------------------------------------------------------- scores

GRADIENT_ARROWS = 48
"""Arrows of the efficiency-gradient field drawn along the cycle."""


def _log_gradient(R: _Recording, score: Mapping[str, Any], plane: _Plane, size: float) -> None:
    """The score's efficiency gradient as a shape-space field G(phi) along the scored cycle (d gamma =
    integral of G . delta_r dphi), as arrows in the PC plane and as series on the ``phase`` timeline, and
    the proposed next gait (``next_params``) beside the cycle."""
    from gaitlab.gaits import parameterization_from_dict

    rec = R.rec
    param = parameterization_from_dict(score["parameterization"])
    phi = np.asarray(score["phi"], dtype=float)
    field = np.asarray(score["field"], dtype=float)
    if phi.ndim != 1 or field.shape != (len(phi), param.dim):
        raise ValueError(
            f"score field must have shape (len(phi), {param.dim}), got {field.shape} for {phi.shape} phases"
        )
    current = param.shapes(np.asarray(score["params"], dtype=float), phi)
    at = np.unique(np.linspace(0, len(phi), GRADIENT_ARROWS, endpoint=False).astype(int))
    vectors = _scale_to(plane.vectors(field[at]), 0.15 * size)
    arrows = rr.Arrows2D(origins=plane.points(current[at]), vectors=vectors, colors=[[200, 40, 160]])
    _static(rec, "cycle/gradient", arrows)
    phis, pidx = _phase_indexes()
    order = np.argsort(np.mod(phi, _TWO_PI))
    resampled = np.stack(
        [np.interp(phis, np.mod(phi, _TWO_PI)[order], field[order, i], period=_TWO_PI) for i in range(param.dim)],
        axis=-1,
    )
    _series(rec, "gradient/field", pidx, resampled, [f"G[{i}]" for i in range(param.dim)])
    if score.get("next_params") is not None:
        proposed = param.shapes(np.asarray(score["next_params"], dtype=float), phis)
        strip = plane.points(np.vstack([proposed, proposed[:1]]))
        _static(rec, "cycle/next_gait", rr.LineStrips2D([strip], colors=[[220, 50, 50]], labels=["proposed next gait"]))
    direction = score.get("direction", "x")
    R.view("gradient", rrb.Spatial2DView(origin="/cycle", name=f"gradient of efficiency ({direction}) along the cycle"))
    R.view("gradient", rrb.TimeSeriesView(origin="/gradient", name="gradient field G(phi)"))


def _cost_hypothesis(cost: Any, dim: int) -> Any:
    """A LocalModel cost from a score's ``cost`` entry (a spec string or a CostModel's ``to_dict``)."""
    if not isinstance(cost, Mapping):
        return "measured" if cost is None else cost
    from gaitlab import metric

    kind = cost.get("kind")
    if kind == "measured":
        return "measured"
    if kind == "identity":
        return metric.IdentityCost(dim)
    if kind == "diagonal":
        return metric.DiagonalCost(cost["weights"])
    if kind == "matrix":
        return metric.MatrixCost(np.asarray(cost["matrix"], dtype=float))
    if kind == "swimmer":
        return metric.SwimmerCost(int(cost["links"]), float(cost.get("drag_ratio", 2.0)))
    raise ValueError(f"score cost {cost!r} is not a known cost hypothesis")


def _score_text(score: Mapping[str, Any]) -> str:
    """The score's headline figures as markdown."""
    lines = ["# Gait score", ""]
    for key in ("cost", "direction", "efficiency", "efficiency_ci", "gradient_norm", "p_value", "verdict", "step",
                "Z", "next_efficiency"):
        if key in score:
            value = score[key]
            text = f"{value:.4g}" if isinstance(value, float) else str(value)
            lines.append(f"- **{key}**: {text}")
    return "\n".join(lines)


def record_score(
    score: Mapping[str, Any],
    table: Any,
    path: str | os.PathLike[str] | None = None,
    model: Any = None,
    swimmer: Any = None,
) -> bytes | None:
    """Record a gait score (``score.score_gait``'s result) with its table: everything of ``record_model``,
    plus the efficiency gradient as a shape-space field along the scored cycle (``field`` at ``phi``), the
    proposed next gait (``next_params`` of the score's ``parameterization``) beside the current one and the
    score's figures (efficiency and its interval, verdict, step) as a text panel.

    ``model`` is the LocalModel the score was computed with; when None it is refitted on ``table`` with
    the score's cost (deterministic, so the same model). Returns the .rrd bytes when ``path`` is None.
    """
    if not isinstance(score, Mapping):
        raise ValueError("score must be the mapping returned by score_gait")
    missing = [k for k in ("parameterization", "params", "phi", "field") if k not in score]
    if missing:
        raise ValueError(f"score lacks {missing} (expected score_gait's result)")
    if model is None:
        from gaitlab.model import LocalModel

        model = LocalModel(cost=_cost_hypothesis(score.get("cost"), table.dim)).fit(table)
    R, plane, cyc = _model_recording("gaitlab score", model, table, swimmer)
    _log_gradient(R, score, plane, _extent(cyc))
    _static(R.rec, "score", rr.TextDocument(_score_text(score), media_type=rr.MediaType.MARKDOWN))
    R.view("gradient", rrb.TextDocumentView(origin="/score", name="score"))
    return R.finish(path)


# -------------------------------------------------------------------------------- optimization runs

_GAIT_SAMPLES = 120
"""Samples per cycle for drawing gaits."""
_EVALUATION_SAMPLES = 720
"""Samples per cycle for the swimmer's evaluation of a commanded gait (second-order accurate)."""


def _closed(strips: np.ndarray) -> np.ndarray:
    return np.concatenate([strips, strips[..., :1, :]], axis=-2)


def _floats(history: Sequence[Mapping[str, Any]], key: str) -> np.ndarray | None:
    """history[i][key] as floats (None -> NaN), or None when no entry has the key."""
    if not any(key in h for h in history):
        return None
    return np.array([np.nan if h.get(key) is None else float(h[key]) for h in history])


@dataclass(frozen=True)
class CommandedGaits:
    """The gaits of an optimization result: parameterization, params per trial (I, n), iteration numbers,
    closed shape samples (I, K+1, d) and the proposed next gait of each trial (the next trial's, the
    final one for the last)."""

    parameterization: Any
    params: np.ndarray
    iteration: np.ndarray
    proposed: np.ndarray
    phis: np.ndarray

    def shapes(self, params: Any) -> np.ndarray:
        """Closed samples (..., K+1, d) of the gait(s) with these parameters."""
        return _closed(self.parameterization.shapes(np.asarray(params, dtype=float), self.phis))

    @property
    def closed(self) -> np.ndarray:
        return self.shapes(self.params)


def result_swimmer(result: Mapping[str, Any], swimmer: Any = None) -> Any:
    """The given swimmer, else the simulator's swimmer of a simulated run (``result["settings"]["links"]``),
    else None."""
    if swimmer is not None:
        return swimmer
    links = (result.get("settings") or {}).get("links")
    if links is None:
        return None
    from gaitlab.swimmer import Swimmer

    return Swimmer(int(links))


def commanded_gaits(result: Mapping[str, Any], samples: int = _GAIT_SAMPLES) -> CommandedGaits:
    """Validate an optimization result's history and rebuild its gaits (ValueError naming what is wrong)."""
    from gaitlab.gaits import parameterization_from_dict

    history = result.get("history") if isinstance(result, Mapping) else None
    if not history or not all(isinstance(h, Mapping) and "params" in h for h in history):
        raise ValueError("result['history'] must be a non-empty list of entries with 'params'")
    if "parameterization" not in result:
        raise ValueError("result has no 'parameterization'")
    param = parameterization_from_dict(result["parameterization"])
    params = np.array([h["params"] for h in history], dtype=float)
    if params.ndim != 2 or params.shape[-1] != param.n_params:
        raise ValueError(
            f"result['history'] params have shape {params.shape[1:]} but the parameterization takes {param.n_params}"
        )
    final = (result.get("final") or {}).get("params", params[-1])
    proposed = np.vstack([params[1:], np.asarray(final, dtype=float).reshape(1, -1)])
    iteration = np.array([int(h.get("iteration", i)) for i, h in enumerate(history)], dtype=np.int64)
    phis = _TWO_PI * np.arange(samples) / samples
    return CommandedGaits(param, params, iteration, proposed, phis)


def record_optimization(
    result: Mapping[str, Any], path: str | os.PathLike[str] | None = None, swimmer: Any = None
) -> bytes | None:
    """Record an optimization run (the result JSON of ``run_simulated_optimization``), one step per trial
    on the ``iteration`` timeline: the commanded gait and the proposed next one in the plane of the first
    two principal components of all commanded gaits (with the start and the true-model optimum as
    references), COT, net displacement and cost of the commanded gait, step size, Z (eq. 22) and the
    true / measured / predicted efficiency.

    Displacement and cost come from the history entries when they hold ``displacement`` / ``cost``;
    otherwise from ``swimmer.evaluate_cycle`` of the commanded gaits (the noiseless truth) when a swimmer
    is given or named by ``result["settings"]["links"]``. Returns the .rrd bytes when ``path`` is None.
    """
    commanded = commanded_gaits(result)
    history = result["history"]
    swimmer = result_swimmer(result, swimmer)
    _check_swimmer(swimmer, commanded.parameterization.dim)
    optimum = result.get("optimum") or {}
    gaits = commanded.closed  # (I, K+1, d)
    plane = _Plane(gaits[:, :-1].reshape(-1, gaits.shape[-1]))
    n = len(history)
    idx = [rr.TimeColumn("iteration", sequence=commanded.iteration)]

    R = _Recording("gaitlab optimization")
    R.timeline = "iteration"
    rec = R.rec
    _static(
        rec,
        "gait/start", rr.LineStrips2D([plane.points(gaits[0])], colors=[[150, 150, 150]])
    )
    if optimum.get("params") is not None:
        best = plane.points(commanded.shapes(optimum["params"]))
        _static(rec, "gait/optimum", rr.LineStrips2D([best], colors=[[240, 170, 0]]))
    _send(
        rec,
        "gait/commanded",
        indexes=idx,
        columns=rr.LineStrips2D.columns(strips=plane.points(gaits), colors=np.tile([[30, 90, 200]], (n, 1))),
    )
    _send(
        rec,
        "gait/proposed_next",
        indexes=idx,
        columns=rr.LineStrips2D.columns(
            strips=plane.points(commanded.shapes(commanded.proposed)), colors=np.tile([[220, 50, 50]], (n, 1))
        ),
    )
    R.view("optimization", rrb.Spatial2DView(origin="/gait", name="gait (PC1, PC2)"))

    efficiency = {
        name: values
        for name, values in (
            ("true", _floats(history, "true_efficiency")),
            ("measured", _floats(history, "measured_efficiency")),
            ("predicted", _floats(history, "predicted_efficiency")),
        )
        if values is not None
    }
    if optimum.get("efficiency") is not None:
        efficiency["true-model optimum"] = np.full(n, float(optimum["efficiency"]))
    if efficiency:
        _series(rec, "efficiency", idx, np.stack(list(efficiency.values()), axis=-1), list(efficiency))
        R.view("optimization", rrb.TimeSeriesView(origin="/efficiency", name="efficiency"))

    displacement = np.array([h["displacement"] for h in history], dtype=float) if all(
        "displacement" in h for h in history
    ) else None
    cost = _floats(history, "cost")
    if swimmer is not None and (displacement is None or cost is None):
        truth = swimmer.evaluate_cycle(commanded_gaits(result, _EVALUATION_SAMPLES).closed)
        displacement = np.asarray(truth.displacement) if displacement is None else displacement
        cost = np.asarray(truth.cost) if cost is None else cost
    cot = _floats(history, "cot")
    for entity, values, names in (
        ("cot", cot, ["COT"]),
        ("displacement", displacement, ["x", "y", "theta"]),
        ("cost", cost, ["cost"]),
        ("step", _floats(history, "step"), ["step size"]),
        ("Z", _floats(history, "Z"), ["Z (eq. 22)"]),
    ):
        if values is not None:
            _series(rec, entity, idx, values, names)
            R.view("progress", rrb.TimeSeriesView(origin=f"/{entity}", name=names[0] if len(names) == 1 else entity))
    return R.finish(path)


# ------------------------------------------------------------------------------------------ studies


def _entity_name(text: str) -> str:
    """A string usable as one entity-path part."""
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in str(text)) or "_"


def record_study(results: Mapping[str, Any], path: str | os.PathLike[str] | None = None) -> bytes | None:
    """Record an experiment's results.json.

    An optimization study (``run_study``: ``{"runs": [{"spec", "cost", "displacement", "efficiency",
    "measured_efficiency", ...}], "summary": {group: {...}}}``) becomes, on the ``iteration`` timeline,
    each run's true efficiency, cost and displacement per group, and each group's mean efficiency and mean
    COT. The accuracy experiment (``{"links": {"3": {"noise", "rms": {model: [...]}}}}``) becomes the RMS
    error of each model on a ``noise_level`` timeline (index into the noise list; the levels are named in
    the series). Returns the .rrd bytes when ``path`` is None.
    """
    if not isinstance(results, Mapping):
        raise ValueError("results must be a mapping (an experiment's results.json)")
    if "links" in results:
        return _record_accuracy(results, path)
    runs = results.get("runs")
    if not runs:
        raise ValueError("results has neither 'runs' (an optimization study) nor 'links' (the accuracy experiment)")
    R = _Recording(f"gaitlab study {results.get('study', '')}".strip())
    R.timeline = "iteration"
    rec = R.rec
    groups: dict[str, list[Mapping[str, Any]]] = {}
    for run in runs:
        spec = run.get("spec", {})
        group = f"noise {spec['noise_scale']:g}" if spec.get("study") == "noise" else spec.get("method", "runs")
        groups.setdefault(group, []).append(run)
    summaries = results.get("summary") or {}
    for group, members in groups.items():
        part = _entity_name(group)
        for i, run in enumerate(members):
            name = _entity_name(run.get("spec", {}).get("run_id", i))
            for key in ("efficiency", "cost", "displacement"):
                values = np.asarray(run.get(key, []), dtype=float)
                if values.size:
                    idx = [rr.TimeColumn("iteration", sequence=np.arange(len(values)))]
                    _series(rec, f"study/{key}/{part}/{name}", idx, values, [name])
        summary = summaries.get(group)
        if summary:
            mean = np.asarray(summary["mean_efficiency"], dtype=float)
            idx = [rr.TimeColumn("iteration", sequence=np.arange(len(mean)))]
            _series(rec, f"study/mean_efficiency/{part}", idx, mean, [f"{group} mean"])
            _series(rec, f"study/mean_cot/{part}", idx, np.asarray(summary["mean_cot"], dtype=float), [group])
    for key, title in (
        ("efficiency", "true efficiency per run"),
        ("mean_efficiency", "mean efficiency per group"),
        ("mean_cot", "mean COT per group"),
        ("cost", "cost per run"),
        ("displacement", "displacement per run"),
    ):
        R.view("study", rrb.TimeSeriesView(origin=f"/study/{key}", name=title))
    return R.finish(path)


def _record_accuracy(results: Mapping[str, Any], path: str | os.PathLike[str] | None) -> bytes | None:
    R = _Recording("gaitlab accuracy experiment")
    R.timeline = "noise_level"
    for links, entry in sorted(results["links"].items(), key=lambda kv: int(kv[0])):
        noise = np.asarray(entry.get("noise", []), dtype=float)
        rms = entry.get("rms") or {}
        if noise.size == 0 or not rms:
            raise ValueError(f"results['links']['{links}'] needs 'noise' and 'rms'")
        models = list(rms)
        values = np.stack([np.asarray(rms[m], dtype=float) for m in models], axis=-1)
        if values.shape[0] != noise.size:
            raise ValueError(f"results['links']['{links}']['rms'] lists do not match the {noise.size} noise levels")
        idx = [rr.TimeColumn("noise_level", sequence=np.arange(noise.size))]
        _series(R.rec, f"accuracy/{_entity_name(links)}_links", idx, values, models)
        levels = ", ".join(f"{i}: {v:g}" for i, v in enumerate(noise))
        note = rr.TextDocument(f"noise levels (x eta) by index: {levels}")
        _static(R.rec, f"notes/{_entity_name(links)}_links", note)
        title = f"{links} links: held-out RMS error of x body velocity"
        R.view("accuracy", rrb.TimeSeriesView(origin=f"/accuracy/{_entity_name(links)}_links", name=title))
    R.view("accuracy", rrb.TextDocumentView(origin="/notes", name="noise levels"))
    return R.finish(path)
