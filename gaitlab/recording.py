"""Rerun recordings (.rrd) of trajectory tables, fitted local models, gait scores and optimization runs.

Each public function builds one explicit ``rerun.RecordingStream`` (never the global one), logs whole
series with ``send_columns`` (one call per entity, no loop over samples), adds a blueprint so the file
opens laid out and readable without a click, and either writes the .rrd atomically (temp file + fsync +
rename) or returns its bytes (for HTTP) when ``path`` is None.

Timelines: ``time`` (seconds, the table's own clock, per trial), ``sample`` (row index in the table),
``phase`` (integer degrees 0..359 along the fitted cycle), ``iteration`` (one step per optimization trial).
Quantities that are functions of phase (the cycle point, A, dA/dr, C, the efficiency gradient) are logged
on ``phase`` and again on ``time`` at each sample's phase (as ``ENTITY/trial_k``, at most
``MAX_PHASED_ROWS`` samples per trial), so no panel is empty on the timeline a recording opens on.

Reading on first open: the blueprint opens on the tab that answers the recording's question (the score's
verdict, the fold onto the cycle, the optimization's gaits), on the timeline its content lives on, with the
blueprint and selection panels collapsed, every time axis showing the whole recording, and playback speed 0
(rerun 0.46's blueprint has no paused play state and files open playing; speed 0 keeps the cursor still).
Every quantity has one colour and width in every panel (``PALETTE``); fitted curves are bright, wide, drawn
on top and labelled; data points are small and translucent; view names carry units and the timeline.

Shape-space pictures use the plane of the first two principal components of the recorded shapes (2D
views; the signs of principal components are arbitrary, so nothing is lost to rerun's y-down 2D axes).
The body in the world plane is drawn at z = 0 in a 3D view looking down with y up, so paths and turns
are not mirrored.
"""

from __future__ import annotations

import math
import os
import re
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from gaitlab.constants import TWO_PI as _TWO_PI
from gaitlab.errors import InputError
from gaitlab.io import atomic_write_bytes

APPLICATION_ID = "gaitlab"
PHASE_STEPS = 360
"""Samples along the cycle on the ``phase`` timeline (one per degree)."""
MAX_BODY_FRAMES = 3000
"""At most this many samples per trial get the swimmer's links drawn (evenly strided)."""
MAX_FOLDED_POINTS = 20000
"""At most this many samples are drawn folded onto the cycle in the principal-component plane."""
MAX_PHASED_ROWS = 3000
"""At most this many samples per trial carry the phase-indexed quantities on the ``time`` timeline."""
ELLIPSES = 12
"""Noise-covariance ellipses drawn along the cycle."""
ARROW_QUANTILE = 0.9
"""Arrow fields are scaled so that this quantile of their lengths gets the drawn length (robust to a few
outliers); longer arrows are clipped to twice that length."""
_ELLIPSE_POINTS = 48
_COMPONENTS = ("x", "y", "theta")


# ---------------------------------------------------------------------------------------------- palette


@dataclass(frozen=True)
class Style:
    """Colour (RGBA) and width (line width or point radius, in UI points) of one quantity."""

    color: tuple[int, int, int, int]
    width: float


PALETTE: dict[str, Style] = {
    # fitted curves: bright, wide, drawn on top
    "limit cycle": Style((255, 200, 40, 255), 3.5),
    "next gait": Style((255, 70, 70, 255), 3.0),
    "gradient": Style((255, 90, 220, 255), 1.5),
    "sample": Style((255, 255, 255, 255), 5.0),
    # data: small, translucent
    "data": Style((200, 200, 200, 140), 1.0),
    "noise ellipse": Style((140, 170, 255, 90), 0.6),
    "path": Style((150, 150, 150, 200), 1.0),
    "body": Style((255, 200, 40, 255), 2.0),
    # body velocities (paper sec. 6) and efficiencies: one colour per source in every panel
    "measured": Style((225, 225, 225, 200), 1.0),
    "ground truth (eq. 15)": Style((80, 190, 255, 255), 2.5),
    "data-driven (eq. 12)": Style((255, 150, 30, 255), 1.5),
    "analytic (eq. 16)": Style((90, 220, 120, 255), 1.5),
    "template (eq. 17)": Style((190, 120, 255, 255), 1.5),
    "true (noise-free swimmer)": Style((80, 190, 255, 255), 2.5),
    "predicted (local model)": Style((255, 150, 30, 255), 1.5),
    "true-model optimum": Style((255, 200, 40, 255), 2.0),
    # optimization gaits
    "start gait": Style((150, 150, 150, 170), 6.0),
    "commanded gait": Style((80, 190, 255, 255), 2.5),
    "proposed next gait": Style((255, 70, 70, 255), 1.5),
    "true-model optimum gait": Style((255, 200, 40, 255), 2.5),
    # body-frame components (arrows of A's rows, C, displacement)
    "x": Style((240, 90, 90, 255), 1.5),
    "y": Style((90, 210, 120, 255), 1.5),
    "theta": Style((100, 150, 255, 255), 1.5),
    # phase-quality flags
    "reversal": Style((255, 80, 80, 255), 3.0),
    "pause": Style((255, 200, 40, 255), 3.0),
    # optimization progress
    "COT": Style((255, 150, 30, 255), 2.0),
    "cost": Style((190, 120, 255, 255), 2.0),
    "step size": Style((225, 225, 225, 255), 2.0),
    "Z (eq. 22)": Style((90, 220, 120, 255), 2.0),
}
"""One fixed colour and width per quantity, used in every panel of every recording."""

CHANNEL_COLORS: tuple[tuple[int, int, int, int], ...] = (
    (31, 150, 255, 255),
    (255, 127, 14, 255),
    (44, 200, 44, 255),
    (230, 60, 60, 255),
    (170, 120, 230, 255),
    (190, 120, 90, 255),
    (240, 120, 200, 255),
    (170, 170, 170, 255),
    (200, 200, 40, 255),
    (23, 200, 210, 255),
)
"""Colours of shape channels r_j (and of the j-th series of per-channel quantities), cycling."""


def _style(name: str) -> Style:
    return PALETTE[name]


def _channel_style(j: int, width: float = 1.25) -> Style:
    return Style(CHANNEL_COLORS[j % len(CHANNEL_COLORS)], width)


_WHOLE_RANGE = rrb.TimeRange(start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite())


def _plot(
    origin: str,
    name: str,
    legend: bool = True,
    contents: Any = "$origin/**",
    corner: Any = rrb.Corner2D.RightTop,
    window: float | None = None,
) -> rrb.TimeSeriesView:
    """A time-series view showing its whole timeline, legend in a corner; with ``window`` (seconds) the time
    axis shows that much from just before the cursor instead (the data stays queried whole, so zooming out
    shows all of it)."""
    view_range = _WHOLE_RANGE
    if window is not None:
        view_range = rrb.TimeRange(
            start=rrb.TimeRangeBoundary.cursor_relative(seconds=-0.05 * window),
            end=rrb.TimeRangeBoundary.cursor_relative(seconds=0.95 * window),
        )
    return rrb.TimeSeriesView(
        origin=origin,
        contents=contents,
        name=name,
        axis_x=rrb.TimeAxis(view_range=view_range),
        time_ranges=[rrb.VisibleTimeRange(t, range=_WHOLE_RANGE) for t in ("time", "phase", "iteration")],
        plot_legend=rrb.PlotLegend(corner=corner, visible=legend),
    )


WINDOW_CYCLES = 5
"""Per-sample series (shapes, body velocities) of recordings longer than twice this many cycles show a window
of this many cycles from the cursor on ``time``, named in the view's title; everything else shows the whole
recording."""


def _window(table: Any, phase: np.ndarray | None) -> tuple[float | None, str]:
    """(window in seconds, title suffix) for per-sample series: WINDOW_CYCLES periods when the recording is
    longer than 2 WINDOW_CYCLES periods, else (None, whole). The period comes from the phase when given, else
    from the dominant frequency of the first principal component of the shapes."""
    t = table.times()
    duration = float(t.max() - t.min()) if len(t) > 1 else 0.0
    period = None
    if phase is not None and len(phase) > 1:
        turns = 0.0
        for _, rows in _trial_rows(table):
            turns += abs(float(phase[rows[-1]] - phase[rows[0]])) / _TWO_PI
        span = sum(float(t[rows[-1]] - t[rows[0]]) for _, rows in _trial_rows(table))
        period = span / turns if turns > 1 else None
    elif len(t) > 16:
        shapes = table.shapes()
        pc = _Plane(shapes).points(shapes)[:, 0]
        spectrum = np.abs(np.fft.rfft(pc - pc.mean()))
        spectrum[0] = 0.0
        k = int(np.argmax(spectrum))
        dt = float(np.median(np.diff(t)))
        period = len(pc) * dt / k if k > 0 and dt > 0 else None
    if period is None or not np.isfinite(period) or duration <= 2 * WINDOW_CYCLES * period:
        return None, "whole recording"
    return WINDOW_CYCLES * period, f"{WINDOW_CYCLES} cycles from the cursor (of {duration:.0f} s; zoom out for all)"


# ---------------------------------------------------------------------------------------- the stream


class _Recording:
    """One recording stream buffered in memory, with the views collected for its blueprint, per tab."""

    def __init__(self, name: str) -> None:
        self.rec = rr.RecordingStream(APPLICATION_ID, recording_id=uuid.uuid4())
        # rerun's module functions: its RecordingStream methods of the same names are untyped aliases of them
        if not rr.is_enabled(recording=self.rec):
            raise RuntimeError(
                "rerun logging is disabled in this environment (RERUN=off?), so no recording can be written; "
                "unset RERUN to write one"
            )
        self._stream = rr.binary_stream(recording=self.rec)
        self.rec.send_recording_name(name)
        self.tabs: dict[str, Any] = {}
        self.timeline = "time"
        self.active_tab: str | None = None
        self.sampled: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]] = []
        """(trial entity, times, rows, phase steps) of the samples that carry phase-indexed quantities on
        the ``time`` timeline."""

    def tab(self, name: str, container: Any) -> None:
        self.tabs[name] = container

    def sample_phase(self, table: Any, phase: np.ndarray) -> None:
        """Remember each trial's (strided) samples and their phase steps for ``_send_phased``."""
        times = table.times()
        steps = np.round(np.mod(phase, _TWO_PI) / _TWO_PI * PHASE_STEPS).astype(np.int64) % PHASE_STEPS
        self.sampled = []
        for trial, rows in _trial_rows(table):
            sub = rows[:: max(1, int(np.ceil(len(rows) / MAX_PHASED_ROWS)))]
            self.sampled.append((trial, times[sub], sub, steps[sub]))

    def blueprint(self) -> rrb.Blueprint:
        tabs = list(self.tabs.items())
        names = [name for name, _ in tabs]
        active = names.index(self.active_tab) if self.active_tab in names else 0  # (names select views only)
        return rrb.Blueprint(
            rrb.Tabs(*(c for _, c in tabs), active_tab=active),
            rrb.TimePanel(timeline=self.timeline, playback_speed=0.0, state="collapsed"),
            rrb.BlueprintPanel(state="collapsed"),
            rrb.SelectionPanel(state="collapsed"),
            rrb.TopPanel(state="expanded"),
        )

    def finish(self, path: str | os.PathLike[str] | None) -> bytes | None:
        _send_blueprint(self.rec, self.blueprint())
        self.rec.flush()
        data = self._stream.read() or b""
        self.rec.disconnect()
        if path is None:
            return data
        atomic_write_bytes(path, data)
        return None


def _send_blueprint(rec: rr.RecordingStream, blueprint: rrb.Blueprint) -> None:
    """``rec.send_blueprint(blueprint)`` (make active and default), minus its leak in rerun-sdk 0.46: that
    buffers the blueprint in a stream whose memory sink holds the stream itself, a cycle that nothing
    disconnects, so every call kept a stream with its two batcher threads and buffers for the life of the
    process. The same steps here (rerun.blueprint.api.create_in_memory_blueprint), then the blueprint
    stream is disconnected, which lets rerun free it once it is dropped."""
    stream = rr.RecordingStream._from_native(
        rr.bindings.new_blueprint(
            application_id=APPLICATION_ID, make_default=False, make_thread_default=False, default_enabled=True
        )
    )
    stream.set_time("blueprint", sequence=0)
    blueprint._log_to_stream(stream)
    rr.bindings.send_blueprint(stream.memory_recording().storage, True, True, recording=rec.to_native())
    stream.disconnect()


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


def _series_style(rec: rr.RecordingStream, entity: str, names: Sequence[str], styles: Sequence[Style] | None) -> None:
    if styles is None:
        styles = [_channel_style(j) for j in range(len(names))]
    _static(
        rec,
        entity,
        rr.SeriesLines(names=list(names), colors=[s.color for s in styles], widths=[s.width for s in styles]),
    )


def _series(
    rec: rr.RecordingStream,
    entity: str,
    indexes: list[rr.TimeColumn],
    values: np.ndarray,
    names: Sequence[str],
    styles: Sequence[Style] | None = None,
) -> None:
    """Log an (n, m) array as m named scalar series on one entity (colours and widths from ``styles``,
    default the channel colours)."""
    values = np.asarray(values, dtype=float).reshape(len(values), -1)
    _series_style(rec, entity, names, styles)
    _send(rec, entity, indexes=indexes, columns=rr.Scalars.columns(scalars=values))


def _send_phased(R: _Recording, entity: str, columns: Callable[[np.ndarray], Any]) -> None:
    """``columns(steps)`` (a function of phase steps 0..359) on ``phase`` at ``entity``, and at each sampled
    row's phase on ``time`` at ``entity/trial_k``."""
    _send(R.rec, entity, _phase_indexes()[1], columns(np.arange(PHASE_STEPS)))
    for trial, t, rows, steps in R.sampled:
        _send(R.rec, f"{entity}/{trial}", _time_indexes(t, rows), columns(steps))


def _phased_series(
    R: _Recording, entity: str, values: np.ndarray, names: Sequence[str], styles: Sequence[Style] | None = None
) -> None:
    """A (PHASE_STEPS, m) function of phase as series, on ``phase`` and (at each sample's phase) on ``time``."""
    values = np.asarray(values, dtype=float).reshape(PHASE_STEPS, -1)
    _series_style(R.rec, entity, names, styles)
    for trial, *_ in R.sampled:
        _series_style(R.rec, f"{entity}/{trial}", names, styles)
    _send_phased(R, entity, lambda steps: rr.Scalars.columns(scalars=values[steps]))


def _hue_colors(phi: np.ndarray, alpha: int = 255) -> np.ndarray:
    """RGBA (n, 4) uint8 colours cycling once per 2 pi of phase (HSV hue, s = 0.75, v = 0.9)."""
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
    rgb = np.round(255 * (table[sector, np.arange(len(h))] + (v - c))).astype(np.uint8)
    return np.column_stack([rgb, np.full(len(h), alpha, dtype=np.uint8)])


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
        raise InputError(f"{name} must be a 1-D array with one value per table row ({n}), got shape {values.shape}")
    return values


def _check_swimmer(swimmer: Any, dim: int) -> None:
    if swimmer is not None and swimmer.dim != dim:
        raise InputError(f"swimmer has shape dimension {swimmer.dim} but the data has {dim} shape columns")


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


def robust_scale(vectors: np.ndarray, length: float, quantile: float = ARROW_QUANTILE) -> np.ndarray:
    """Scale an arrow field so that the ``quantile`` of its lengths becomes ``length``; arrows longer than
    twice ``length`` after scaling are shortened to that (a few outliers neither shrink the others to dots
    nor cross the picture). Zero fields stay zero."""
    vectors = np.asarray(vectors, dtype=float)
    norms = np.linalg.norm(vectors, axis=-1)
    positive = norms[norms > 0]
    if positive.size == 0:
        return vectors
    scaled = vectors * (length / float(np.quantile(positive, quantile)))
    lengths = np.linalg.norm(scaled, axis=-1, keepdims=True)
    return np.where(lengths > 2.0 * length, scaled * (2.0 * length / np.maximum(lengths, 1e-300)), scaled)


def _extent(points: np.ndarray) -> float:
    """Diagonal of the bounding box of (..., 2) points (1 when degenerate)."""
    flat = points.reshape(-1, 2)
    size = float(np.linalg.norm(flat.max(axis=0) - flat.min(axis=0))) if len(flat) else 0.0
    return size if size > 0 else 1.0


def _bounds(*point_sets: np.ndarray, pad: float = 0.12, robust: np.ndarray | None = None) -> rrb.VisualBounds2D:
    """2D view bounds around the given (..., 2) point sets (all of them) and the 1st-99th percentile box
    of ``robust`` (a cloud of data points whose stragglers should not shrink the picture)."""
    boxes = [np.vstack([p.reshape(-1, 2).min(axis=0), p.reshape(-1, 2).max(axis=0)]) for p in point_sets if p.size]
    if robust is not None and len(robust):
        boxes.append(np.percentile(robust.reshape(-1, 2), [1, 99], axis=0))
    box = np.vstack(boxes)
    lo, hi = box.min(axis=0), box.max(axis=0)
    span = np.maximum(hi - lo, 1e-9)
    lo, hi = lo - pad * span, hi + pad * span
    return rrb.VisualBounds2D(x_range=[float(lo[0]), float(hi[0])], y_range=[float(lo[1]), float(hi[1])])


def _label(rec: rr.RecordingStream, entity: str, at: np.ndarray, text: str, style: Style) -> None:
    """A labelled dot at ``at`` (2,) in the style of the curve it names (labels of rerun strips float at the
    strip's centre, inside a closed curve)."""
    _static(
        rec,
        entity,
        rr.Points2D(
            [at],
            labels=[text],
            colors=[style.color],
            radii=rr.Radius.ui_points(style.width + 1.0),
            show_labels=True,
            draw_order=40.0,
        ),
    )


def _styled(archetype: Any, style: Style, **fields: Any) -> Any:
    """Static colour and radius (line width or point size) of an entity logged with ``send_columns``."""
    return archetype.from_fields(colors=[style.color], radii=rr.Radius.ui_points(style.width), **fields)


def _rightmost(points: np.ndarray) -> np.ndarray:
    return points[int(np.argmax(points[:, 0]))]


# ------------------------------------------------------------------------------------- channel names


def channel_names(table: Any) -> list[str]:
    """Names of the shape channels: from the table's metadata when it describes them (``shape_names``, a
    list; or a description ``"r0..rK = <what> a1..aM"`` like the eigenworm table's, with ``units.r``;
    channels picked by ``select_shapes`` are followed through ``metadata["shape_channels"]``), else the
    column names r0, r1, ... with their unit when known."""
    meta = table.metadata or {}
    columns = list(table.shape_columns)
    picked = meta.get("shape_channels")
    original = [int(c) for c in picked] if picked is not None and len(picked) == len(columns) else None
    names = meta.get("shape_names")
    if isinstance(names, Sequence) and not isinstance(names, str):
        names = [str(n) for n in names]
        if original is not None and max(original) < len(names):
            return [names[c] for c in original]
        if len(names) == len(columns):
            return names
    unit = _shape_unit(table)
    described = re.search(r"r0\.\.r(\d+)\s*=.*?\b([A-Za-z]+)(\d+)\.\.\2(\d+)", str(meta.get("shape", "")))
    if described:
        count, prefix, first = int(described.group(1)) + 1, described.group(2), int(described.group(3))
        index = original if original is not None else (list(range(len(columns))) if len(columns) == count else None)
        if index is not None and max(index) < count:
            return [f"{prefix}{first + c} ({unit})" for c in index]
    return [f"{c} ({unit})" for c in columns]


def _shape_unit(table: Any) -> str:
    """The shape channels' unit: metadata ``units.r`` (its words before any parenthesis), rad for the
    simulator, else 'shape units'."""
    meta = table.metadata or {}
    unit = (meta.get("units") or {}).get("r") if isinstance(meta.get("units"), Mapping) else None
    if unit:
        return str(unit).split("(")[0].split(";")[0].strip() or "shape units"
    return "rad" if meta.get("source") == "simulator" else "shape units"


# ------------------------------------------------------------------------------------------ the data


def _log_table(
    R: _Recording, table: Any, phase: np.ndarray | None, swimmer: Any, flags: Any
) -> Callable[[], list[Any]]:
    """Shapes over time, phase over time (with reversal and pause flags), body path in the plane and the
    swimmer's links (per trial); returns a function making fresh views of them (a view object can sit in
    one tab only)."""
    rec = R.rec
    shapes, times = table.shapes(), table.times()
    poses = table.poses() if table.has_pose else None
    names = channel_names(table)
    phase_styles = [Style(CHANNEL_COLORS[0], 1.0), _style("reversal"), _style("pause")]
    phase_names = [
        "phase φ (rad, wrapped to 0..2π)",
        "reversal (phase runs backwards)",
        "pause (amplitude < threshold)",
    ]
    for trial, rows in _trial_rows(table):
        idx = _time_indexes(times[rows], rows)
        _series(rec, f"shape/{trial}", idx, shapes[rows], names)
        if phase is not None:
            _series(rec, f"phase/{trial}", idx, np.mod(phase[rows], _TWO_PI), phase_names[:1], phase_styles[:1])
        if flags is not None:
            for k, (kind, mask) in enumerate((("reversal", flags.reversal), ("pause", flags.pause)), start=1):
                hit = rows[np.asarray(mask, dtype=bool)[rows]]
                if hit.size:  # drawn as marks below the phase: -0.4 (reversal), -0.8 (pause)
                    _static(
                        rec,
                        f"phase/{kind}/{trial}",
                        rr.SeriesPoints(
                            names=[phase_names[k]],
                            colors=[phase_styles[k].color],
                            marker_sizes=[phase_styles[k].width],
                            markers=["square"],
                        ),
                    )
                    _send(
                        rec,
                        f"phase/{kind}/{trial}",
                        _time_indexes(times[hit], hit),
                        rr.Scalars.columns(scalars=np.full(hit.size, -0.4 * k)),
                    )
        if poses is None:
            continue
        pose = poses[rows]
        xyz = _on_ground(pose[:, :2])
        path = _style("path")
        _static(
            rec,
            f"world/{trial}/path",
            rr.LineStrips3D([xyz], radii=rr.Radius.ui_points(path.width), colors=[path.color]),
        )
        sample = _style("sample")
        _send(
            rec,
            f"world/{trial}/position",
            indexes=idx,
            columns=rr.Points3D.columns(positions=xyz),
        )
        _static(rec, f"world/{trial}/position", _styled(rr.Points3D, sample))
        sub = rows[:: max(1, int(np.ceil(len(rows) / MAX_BODY_FRAMES)))]
        sub_idx = _time_indexes(times[sub], sub)
        body = _style("body")
        if swimmer is not None:
            links = _on_ground(swimmer.chain_points(shapes[sub], poses[sub]))
            _send(rec, f"world/{trial}/body", indexes=sub_idx, columns=rr.LineStrips3D.columns(strips=links))
            _static(rec, f"world/{trial}/body", _styled(rr.LineStrips3D, body))
        else:
            length = 0.05 * _extent(pose[:, :2])
            heading = length * np.stack([np.cos(poses[sub, 2]), np.sin(poses[sub, 2])], axis=-1)
            _send(
                rec,
                f"world/{trial}/heading",
                indexes=sub_idx,
                columns=rr.Arrows3D.columns(origins=_on_ground(poses[sub, :2]), vectors=_on_ground(heading)),
            )
            _static(rec, f"world/{trial}/heading", rr.Arrows3D.from_fields(colors=[body.color]))
    unit = _shape_unit(table)
    if poses is not None:
        _static(rec, "world", rr.ViewCoordinates.RIGHT_HAND_Z_UP)
    length_unit = "body lengths" if (table.metadata or {}).get("source") == "simulator" else "table units"
    window, shown = _window(table, phase)
    phase_title = "phase φ (rad) vs time (s)"
    if flags is not None:
        counts = int(np.sum(flags.reversal)), int(np.sum(flags.pause))
        phase_title += f", {counts[0]} reversal and {counts[1]} pause samples marked below 0"

    def views() -> list[Any]:
        made: list[Any] = [
            _plot("/shape", f"shape channels ({unit}) vs time (s), {shown} · time timeline", window=window)
        ]
        if phase is not None:
            made.append(_plot("/phase", phase_title + " · time timeline"))
        if poses is not None:
            title = f"body in the world plane (x right, y up; {length_unit})"
            made.insert(0, _plane_view("/world", poses[:, :2], title))
        return made

    return views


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


def _data_tab(R: _Recording, views: list[Any]) -> None:
    """The data tab: the world plane (if any) on the left, the series stacked on the right."""
    spatial = [v for v in views if isinstance(v, rrb.Spatial3DView)]
    series = [v for v in views if not isinstance(v, rrb.Spatial3DView)]
    if spatial:
        R.tab("data", rrb.Horizontal(spatial[0], rrb.Vertical(*series), column_shares=[1, 1], name="data"))
    else:
        R.tab("data", rrb.Vertical(*series, name="data"))


def record_table(
    table: Any,
    path: str | os.PathLike[str] | None = None,
    phase: Any = None,
    swimmer: Any = None,
    cycle: Any = None,
    phaser: Any = None,
) -> bytes | None:
    """Record a trajectory table: shape channels over time, body path and links in the plane.

    ``phase`` (one value per row, e.g. ``Phaser.transform`` or ``LocalModel.phase_``) adds the phase
    over time; ``phaser`` (the fitted ``Phaser``) marks its reversal and pause flags (``Phaser.diagnose``)
    below it; ``swimmer`` (a ``Swimmer`` with ``dim`` equal to the table's; default: the simulator's
    swimmer named in the table's metadata) draws its links at each sample from ``chain_points(r, pose)``
    (at most ``MAX_BODY_FRAMES`` per trial); without one, heading arrows are drawn. ``cycle`` (a fitted
    ``LimitCycle``, with ``phase``) adds the data folded onto the cycle in the plane of the first two
    principal components of the shapes, with the noise covariance as ellipses; the recording then opens
    on that fold. Returns the .rrd bytes when ``path`` is None, else writes ``path`` atomically and
    returns None.
    """
    n = len(table.data)
    phase = None if phase is None else _check_rows("phase", phase, n)
    if cycle is not None and phase is None:
        raise InputError("cycle needs phase: pass the phase of every row to fold the data onto the cycle")
    R = _Recording("gaitlab table")
    flags = phaser.diagnose(table) if phaser is not None else None
    if phase is not None:
        R.sample_phase(table, phase)
    views = _log_table(R, table, phase, _table_swimmer(table, swimmer), flags)
    if cycle is not None:
        fold, _ = _log_fold(R, table, phase, cycle, _Plane(table.shapes()))
        series = [v for v in views() if not isinstance(v, rrb.Spatial3DView)]
        R.tab("cycle", rrb.Horizontal(fold, rrb.Vertical(*series), column_shares=[1, 1], name="cycle"))
        R.active_tab = "cycle"
    if cycle is None or table.has_pose:  # without poses the cycle tab already holds every series
        _data_tab(R, views())
    return R.finish(path)


# --------------------------------------------------------------------------------------- the model


def _log_fold(
    R: _Recording, table: Any, phase: np.ndarray, cycle: Any, plane: _Plane
) -> tuple[rrb.Spatial2DView, np.ndarray]:
    """The data folded by phase onto the limit cycle in the principal-component plane (small translucent
    points coloured by phase), the cycle theta(phi) as a bright wide labelled strip on top, thin
    one-standard-deviation ellipses of the noise covariance C(phi) (the validity region of eq. 22), and
    the cycle point on ``phase`` (the sample itself on ``time``); returns the view and the cycle's
    projected points (PHASE_STEPS, 2)."""
    rec = R.rec
    phis, _ = _phase_indexes()
    cyc = plane.points(np.asarray(cycle.shape(phis), dtype=float).reshape(PHASE_STEPS, -1))
    style = _style("limit cycle")
    _static(
        rec,
        "cycle/limit_cycle",
        rr.LineStrips2D(
            [np.vstack([cyc, cyc[:1]])], colors=[style.color], radii=rr.Radius.ui_points(style.width), draw_order=30.0
        ),
    )
    _label(rec, "cycle/limit_cycle_label", _rightmost(cyc), "fitted limit cycle θ(φ)", style)
    shapes = table.shapes()
    keep = np.arange(len(shapes))[:: max(1, int(np.ceil(len(shapes) / MAX_FOLDED_POINTS)))]
    data = _style("data")
    alpha = 150 if len(keep) < 3000 else data.color[3]
    points = plane.points(shapes[keep])
    _static(
        rec,
        "cycle/data",
        rr.Points2D(
            points, colors=_hue_colors(phase[keep], alpha), radii=rr.Radius.ui_points(data.width), draw_order=10.0
        ),
    )
    at = np.linspace(0, PHASE_STEPS, ELLIPSES, endpoint=False).astype(int)
    cov = np.asarray(cycle.covariance(phis[at]), dtype=float).reshape(ELLIPSES, table.dim, table.dim)
    rings = _ellipses(cyc[at], plane.covariances(cov))
    ring = _style("noise ellipse")
    _static(
        rec,
        "cycle/noise_1sd",
        rr.LineStrips2D(rings, colors=[ring.color], radii=rr.Radius.ui_points(ring.width), draw_order=20.0),
    )
    marker = _style("sample")
    _send(
        rec,
        "cycle/current",
        indexes=_phase_indexes()[1],
        columns=rr.Points2D.columns(positions=cyc),
    )
    _static(rec, "cycle/current", _styled(rr.Points2D, marker, draw_order=50.0))
    for trial, t, rows, _ in R.sampled:
        positions = rr.Points2D.columns(positions=plane.points(shapes[rows]))
        _send(rec, f"cycle/sample/{trial}", _time_indexes(t, rows), positions)
        _static(rec, f"cycle/sample/{trial}", _styled(rr.Points2D, marker, draw_order=50.0))
    view = rrb.Spatial2DView(
        origin="/cycle",
        name="fitted cycle (yellow) on the data coloured by phase; rings: noise 1 s.d. "
        f"(PC1, PC2; {_shape_unit(table)})",
        visual_bounds=_bounds(cyc, rings, robust=points),
    )
    return view, cyc


def _log_connection(R: _Recording, model: Any, plane: _Plane, cyc: np.ndarray, unit: str) -> rrb.TimeSeriesView:
    """The fitted connection along the cycle (eq. 12-13), on ``phase`` and at each sample's phase on
    ``time``: A, dA/dr and C as series, and A's three rows as arrows (projected on the PC plane, robustly
    scaled) at the current cycle point. Adds the connection tab; returns the view of C."""
    phis, _ = _phase_indexes()
    coef = model.coefficients(phis)
    A, dA, C = np.asarray(coef.A), np.asarray(coef.dA), np.asarray(coef.C)
    size = _extent(cyc)
    arrows = np.stack([robust_scale(plane.vectors(A[:, k]), 0.12 * size) for k in range(3)], axis=1)  # (K, 3, 2)
    colors = np.array([_style(c).color for c in _COMPONENTS], dtype=np.uint8)
    _send_phased(
        R,
        "cycle/connection_rows",
        lambda steps: rr.Arrows2D.columns(
            origins=np.repeat(cyc[steps], 3, axis=0),
            vectors=arrows[steps].reshape(-1, 2),
            colors=np.tile(colors, (len(steps), 1)),
            labels=np.tile(["A_x", "A_y", "A_θ"], len(steps)),
        ).partition(np.full(len(steps), 3)),
    )
    d = A.shape[-1]
    per = {"x": "body lengths", "y": "body lengths", "theta": "rad"}
    for k, comp in enumerate(_COMPONENTS):
        _phased_series(R, f"connection/A/{comp}", A[:, k], [f"A_{comp}[{i}]" for i in range(d)])
        _phased_series(
            R,
            f"connection/dA/{comp}",
            dA[:, k].reshape(PHASE_STEPS, -1),
            [f"dA_{comp}[{i},{j}]" for i in range(d) for j in range(d)],
            [_channel_style(i, 1.0) for i in range(d) for _ in range(d)],
        )
    _phased_series(R, "connection/C", C, [f"C_{comp}" for comp in _COMPONENTS], [_style(c) for c in _COMPONENTS])
    a_views = [
        _plot(f"/connection/A/{comp}", f"A_{comp} ({per[comp]} per {unit}) per joint · phase, or time", legend=d <= 10)
        for comp in _COMPONENTS
    ]
    da_views = [
        _plot(f"/connection/dA/{comp}", f"dA_{comp}/dr ({per[comp]} per {unit}²), {d * d} lines by joint", legend=False)
        for comp in _COMPONENTS
    ]
    R.tab("connection", rrb.Grid(*a_views, *da_views, grid_columns=3, name="connection"))
    return _plot(
        "/connection/C",
        "C(φ), template body velocity (x, y: body lengths/s; θ: rad/s) · phase; on time at each sample's phase",
    )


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
    styles = [_style(name) for name in names]
    stacked = np.stack([np.asarray(columns[name], dtype=float) for name in names], axis=-1)  # (n, 3, m)
    times = table.times()
    for trial, rows in _trial_rows(table):
        idx = _time_indexes(times[rows], rows)
        for k, comp in enumerate(_COMPONENTS):
            _series(rec, f"velocity/{comp}/{trial}", idx, stacked[rows, k], names, styles)
    unit = {"x": "body lengths/s", "y": "body lengths/s", "theta": "rad/s"}
    window, shown = _window(table, phase)
    R.tab(
        "body velocity",
        rrb.Vertical(
            *(
                _plot(
                    f"/velocity/{comp}",
                    f"body velocity ξ_{comp} ({unit[comp]}) vs time (s), {shown} · time",
                    window=window,
                )
                for comp in _COMPONENTS
            ),
            name="body velocity",
        ),
    )


def _model_recording(name: str, model: Any, table: Any, swimmer: Any) -> tuple[_Recording, _Plane, np.ndarray]:
    phase = _check_rows("model.phase_", model.phase_, len(table.data))
    swimmer = _table_swimmer(table, swimmer)
    R = _Recording(name)
    R.sample_phase(table, phase)
    phaser = getattr(model, "phaser_", None)
    flags = phaser.diagnose(table) if phaser is not None and hasattr(phaser, "diagnose") else None
    data_views = _log_table(R, table, phase, swimmer, flags)
    plane = _Plane(table.shapes())
    fold, cyc = _log_fold(R, table, phase, model.cycle_, plane)
    template = _log_connection(R, model, plane, cyc, _shape_unit(table))
    phase_view = [v for v in data_views() if isinstance(v, rrb.TimeSeriesView) and v.origin == "/phase"]
    connection = R.tabs.pop("connection")
    R.tab("cycle", rrb.Horizontal(fold, rrb.Vertical(template, *phase_view), column_shares=[1, 1], name="cycle"))
    R.tab("connection", connection)
    _log_velocities(R, model, table, swimmer)
    _data_tab(R, data_views())
    R.active_tab = "cycle"
    return R, plane, cyc


def record_model(
    model: Any, table: Any, path: str | os.PathLike[str] | None = None, swimmer: Any = None
) -> bytes | None:
    """Record a fitted ``LocalModel`` with the table it was fitted on.

    Adds to ``record_table``: the data folded by phase onto the limit cycle in the plane of the first two
    principal components of the shapes, one-standard-deviation ellipses of the noise covariance C(phi)
    projected on that plane, the connection A, dA/dr and C along the cycle (``phase`` timeline and, at each
    sample's phase, ``time``; also as arrows of A's rows at the current cycle point), and the measured /
    data-driven / template / ground-truth (with ``swimmer``) body velocities over time. Opens on the cycle.
    """
    R, _, _ = _model_recording("gaitlab model", model, table, swimmer)
    return R.finish(path)


# ------------------------------------------------------------------------------------------- scores

GRADIENT_ARROWS = 48
"""Arrows of the efficiency-gradient field drawn along the cycle."""


def _log_gradient(
    R: _Recording, score: Mapping[str, Any], plane: _Plane, size: float
) -> tuple[rrb.Spatial2DView, rrb.TimeSeriesView]:
    """The score's efficiency gradient as a shape-space field G(phi) along the scored cycle (d gamma =
    integral of G . delta_r dphi), as robustly scaled arrows in the PC plane (in a view of its own,
    ``/gradient_view``: the scored cycle, the arrows and the proposed next gait, labelled) and as series on
    ``phase`` (and at each sample's phase on ``time``); returns the two views."""
    from gaitlab.gaits import parameterization_from_dict

    rec = R.rec
    param = parameterization_from_dict(score["parameterization"])
    phi = np.asarray(score["phi"], dtype=float)
    field = np.asarray(score["field"], dtype=float)
    if phi.ndim != 1 or field.shape != (len(phi), param.dim):
        raise InputError(
            f"score field must have shape (len(phi), {param.dim}), got {field.shape} for {phi.shape} phases"
        )
    current = plane.points(param.shapes(np.asarray(score["params"], dtype=float), phi))
    at = np.unique(np.linspace(0, len(phi), GRADIENT_ARROWS, endpoint=False).astype(int))
    vectors = robust_scale(plane.vectors(field[at]), 0.08 * size)
    style = _style("gradient")
    cycle_style = _style("limit cycle")
    closed = np.vstack([current, current[:1]])
    _static(rec, "gradient_view/scored_cycle", _styled(rr.LineStrips2D, cycle_style, strips=[closed], draw_order=30.0))
    _static(
        rec,
        "gradient_view/gradient",
        rr.Arrows2D(
            origins=current[at],
            vectors=vectors,
            colors=[style.color],
            radii=rr.Radius.ui_points(style.width),
            draw_order=35.0,
        ),
    )
    _label(rec, "gradient_view/scored_cycle_label", _rightmost(current), "observed gait (fitted cycle)", cycle_style)
    phis, _ = _phase_indexes()
    order = np.argsort(np.mod(phi, _TWO_PI))
    resampled = np.stack(
        [np.interp(phis, np.mod(phi, _TWO_PI)[order], field[order, i], period=_TWO_PI) for i in range(param.dim)],
        axis=-1,
    )
    _phased_series(R, "gradient/field", resampled, [f"G[{i}]" for i in range(param.dim)])
    shown = [current]
    if score.get("next_params") is not None:
        proposed = param.shapes(np.asarray(score["next_params"], dtype=float), phis)
        strip = plane.points(np.vstack([proposed, proposed[:1]]))
        nxt = _style("next gait")
        _static(
            rec,
            "gradient_view/next_gait",
            rr.LineStrips2D([strip], colors=[nxt.color], radii=rr.Radius.ui_points(nxt.width), draw_order=32.0),
        )
        leftmost = strip[int(np.argmin(strip[:, 0]))]
        _label(rec, "gradient_view/next_gait_label", leftmost, "proposed next gait (eq. 22 step)", nxt)
        shown.append(strip)
    direction = score.get("direction", "x")
    series = _plot(
        "/gradient",
        f"efficiency gradient G(φ) along the cycle, one line per joint (per {score.get('unit', 'shape unit')}) · "
        "phase timeline; on time at each sample's phase",
        legend=param.dim <= 10,
    )
    view = rrb.Spatial2DView(
        origin="/gradient_view",
        name=f"efficiency gradient ({direction}) along the observed cycle and the next gait (PC1, PC2)",
        visual_bounds=_bounds(*shown, current[at] + vectors),
    )
    return view, series


def _cost_hypothesis(cost: Any, dim: int) -> Any:
    """A LocalModel cost from a score's ``cost`` entry (a spec string or a CostModel's ``to_dict``, read by
    gaitlab.metric.parse_cost; "measured" is fitted again from the table's power)."""
    if cost is None or (isinstance(cost, Mapping) and cost.get("kind") == "measured"):
        return "measured"
    if not isinstance(cost, Mapping):
        return cost
    from gaitlab.metric import parse_cost

    return parse_cost(cost, dim)


def cost_in_words(cost: Any) -> str:
    """A cost hypothesis (spec string or CostModel ``to_dict``) named for a person."""
    if not isinstance(cost, Mapping):
        return {
            "measured": "the metric fitted from the recording's power column",
            "identity": "joint-space path length (identity metric)",
        }.get(str(cost), f"cost '{cost}'")
    kind = cost.get("kind")
    if kind == "measured":
        return "the metric fitted from the recording's power column (eq. 14)"
    if kind == "identity":
        return "joint-space path length (identity metric)"
    if kind == "diagonal":
        weights = ", ".join(_sig(w) for w in cost.get("weights", []))
        return f"weighted joint-space path length (diagonal metric, weights {weights})"
    if kind == "matrix":
        return "a constant metric matrix (weighted joint-space path length)"
    if kind == "swimmer":
        return (
            f"the {cost.get('links')}-link viscous swimmer's dissipated power "
            f"(drag ratio {_sig(cost.get('drag_ratio', 2.0))})"
        )
    return str(kind or cost)


def _sig(value: Any, digits: int = 3) -> str:
    """A number with ``digits`` significant digits (inf, nan and non-numbers as they are)."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        return str(value)
    if not math.isfinite(x):
        return "∞" if x > 0 else ("−∞" if x < 0 else "n/a")
    return f"{x:.{digits}g}"


def _interval(ci: Any) -> str:
    try:
        lo, hi = ci
    except (TypeError, ValueError):
        return str(ci)
    return f"{_sig(lo)} to {_sig(hi)}"


def score_text(score: Mapping[str, Any]) -> str:
    """The score's answer as markdown for a person: verdict, efficiency with its interval, headroom, the
    next gait, then the evidence (gradient, p-value, Z explained) and warnings. Reads the keys
    ``score_gait`` writes and those it may add (``verdict_kind``, ``headroom``, ``headroom_ci``,
    ``margin``); absent keys are left out."""
    level = float(score.get("level", 0.95))
    pct = f"{100 * level:g} %"
    direction = score.get("direction", "x")
    lines = ["# Is this gait optimal?", ""]
    kind = score.get("verdict_kind")
    if kind:
        lines.append(f"## {str(kind).replace('_', ' ').capitalize()}")
        lines.append("")
    if "verdict" in score:
        lines += [f"**{score['verdict']}**", ""]
    cost = f"cost: {cost_in_words(score.get('cost', 'measured'))}"
    lines.append(
        f"*Efficiency = net displacement along {direction} per unit cost (body lengths per unit cost); {cost}.*"
    )
    lines.append("")
    if "efficiency" in score:
        source = {"recording": "from the recording's own cycles", "model": "from the local model"}.get(
            str(score.get("efficiency_source", "")), ""
        )
        ci = f" ({pct} interval {_interval(score['efficiency_ci'])})" if "efficiency_ci" in score else ""
        lines.append(f"- **Efficiency**: {_sig(score['efficiency'])}{ci} {source}".rstrip())
    if "model_efficiency" in score:
        ci = f" ({pct} interval {_interval(score['model_efficiency_ci'])})" if "model_efficiency_ci" in score else ""
        lines.append(f"- **Model efficiency of the fitted cycle** (eq. 9): {_sig(score['model_efficiency'])}{ci}")
    if "headroom" in score:
        ci = f" ({pct} interval {_interval(score['headroom_ci'])})" if "headroom_ci" in score else ""
        lines.append(f"- **Headroom** (efficiency still to gain nearby, predicted): {_sig(score['headroom'])}{ci}")
    if "margin" in score:
        lines.append(f"- **Margin**: {_sig(score['margin'])}")
    if score.get("next_params") is not None:
        gain = ""
        if score.get("next_efficiency") is not None:
            gain = f": predicted efficiency {_sig(score['next_efficiency'])}"
        lines.append(
            f"- **Next gait to try** (red in the picture){gain}, a step of {_sig(score.get('step'))} "
            f"in the gait's Fourier coefficients"
        )
    elif "next_params" in score or "verdict_kind" in score:
        lines.append("- **Next gait**: none proposed (no step is predicted to gain efficiency)")
    lines += ["", "### Evidence", ""]
    if "gradient_norm" in score:
        lines.append(
            f"- efficiency gradient length |∇γ| = {_sig(score['gradient_norm'])} "
            f"(magenta arrows: where moving the cycle raises efficiency; lengths scaled to their "
            f"{int(100 * ARROW_QUANTILE)}th percentile, longer ones clipped)"
        )
    if "p_value" in score:
        lines.append(
            f"- bootstrap p-value of the gradient against sampling noise: {_sig(score['p_value'], 2)}"
            f" ({score.get('refits', '?')} refits; {score.get('cycles', '?')} cycles)"
        )
    if "Z" in score:
        lines.append(
            f"- Z = {_sig(score['Z'])} (eq. 22): how many noise standard deviations (the cycle's noise "
            f"covariance C(φ)) the next gait lies from the observed one; the step is sized to "
            f"Z ≈ {_sig(score.get('threshold', 9.5))}, where the local model is still trusted"
        )
    warnings = [str(w) for w in (score.get("warnings") or [])]
    if warnings:
        lines += ["", "### Warnings", ""] + [f"- {w}" for w in warnings]
    return "\n".join(lines)


def record_score(
    score: Mapping[str, Any],
    table: Any,
    path: str | os.PathLike[str] | None = None,
    model: Any = None,
    swimmer: Any = None,
) -> bytes | None:
    """Record a gait score (``score.score_gait``'s result, or its ``to_dict()``) with its table: everything
    of ``record_model``, plus a first tab with the answer (verdict, efficiency and its interval, headroom,
    next gait, evidence, warnings; ``score_text``) beside the efficiency gradient as a shape-space field
    along the scored cycle (``field`` at ``phi``) and the proposed next gait (``next_params`` of the
    score's ``parameterization``).

    ``model`` is the LocalModel the score was computed with; when None it is refitted on ``table`` with
    the score's cost (deterministic, so the same model). Returns the .rrd bytes when ``path`` is None.
    """
    if hasattr(score, "to_dict") and not isinstance(score, Mapping):
        score = score.to_dict()
    if not isinstance(score, Mapping):
        raise InputError("score must be the mapping returned by score_gait")
    missing = [k for k in ("parameterization", "params", "phi", "field") if k not in score]
    if missing:
        raise InputError(f"score lacks {missing} (expected score_gait's result)")
    if model is None:
        from gaitlab.model import LocalModel

        model = LocalModel(cost=_cost_hypothesis(score.get("cost"), table.dim)).fit(table)
    R, plane, cyc = _model_recording("gaitlab score", model, table, swimmer)
    gradient_view, gradient_series = _log_gradient(R, {**score, "unit": _shape_unit(table)}, plane, _extent(cyc))
    _static(R.rec, "score", rr.TextDocument(score_text(score), media_type=rr.MediaType.MARKDOWN))
    answer = rrb.Horizontal(
        rrb.TextDocumentView(origin="/score", name="the answer: verdict, efficiency, next gait"),
        rrb.Vertical(gradient_view, gradient_series, row_shares=[3, 1]),
        column_shares=[2, 3],
        name="score",
    )
    R.tabs = {"score": answer, **R.tabs}
    R.active_tab = "score"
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
    """Validate an optimization result's history and rebuild its gaits (InputError naming what is wrong)."""
    from gaitlab.gaits import parameterization_from_dict

    history = result.get("history") if isinstance(result, Mapping) else None
    if not history or not all(isinstance(h, Mapping) and "params" in h for h in history):
        raise InputError("result['history'] must be a non-empty list of entries with 'params'")
    if "parameterization" not in result:
        raise InputError("result has no 'parameterization'")
    param = parameterization_from_dict(result["parameterization"])
    params = np.array([h["params"] for h in history], dtype=float)
    if params.ndim != 2 or params.shape[-1] != param.n_params:
        raise InputError(
            f"result['history'] params have shape {params.shape[1:]} but the parameterization takes {param.n_params}"
        )
    final = (result.get("final") or {}).get("params", params[-1])
    proposed = np.vstack([params[1:], np.asarray(final, dtype=float).reshape(1, -1)])
    iteration = np.array([int(h.get("iteration", i)) for i, h in enumerate(history)], dtype=np.int64)
    phis = _TWO_PI * np.arange(samples) / samples
    return CommandedGaits(param, params, iteration, proposed, phis)


def _gait_strip(rec: rr.RecordingStream, entity: str, strip: np.ndarray, name: str, order: float, at: int) -> None:
    """A static gait curve in its palette style with its label at sample ``at``."""
    style = _style(name)
    _static(
        rec,
        entity,
        rr.LineStrips2D([strip], colors=[style.color], radii=rr.Radius.ui_points(style.width), draw_order=order),
    )
    _label(rec, f"{entity}_label", strip[at % len(strip)], name, style)


def record_optimization(
    result: Mapping[str, Any], path: str | os.PathLike[str] | None = None, swimmer: Any = None
) -> bytes | None:
    """Record an optimization run (the result JSON of ``run_simulated_optimization``), one step per trial
    on the ``iteration`` timeline: the commanded gait and the proposed next one in the plane of the first
    two principal components of all commanded gaits (with the start and the true-model optimum as
    references; each curve labelled), COT, net displacement (x, y in body lengths; rotation in rad, on its
    own axis) and cost of the commanded gait, step size, Z (eq. 22) and the true / measured / predicted
    efficiency. Trials whose COT is infinite (no net displacement) are named in a note and in the COT
    view's title, not silently dropped.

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
    K = gaits.shape[1] - 1

    R = _Recording("gaitlab optimization")
    R.timeline = "iteration"
    rec = R.rec
    shown = [plane.points(gaits)]
    # the start is drawn wide and grey underneath, so the commanded gait of trial 0 (the same curve) shows on it
    _gait_strip(rec, "gait/start", plane.points(gaits[0]), "start gait", 5.0, 0)
    if optimum.get("params") is not None:
        best = plane.points(commanded.shapes(optimum["params"]))
        _gait_strip(rec, "gait/optimum", best, "true-model optimum gait", 20.0, K // 2)
        shown.append(best)
    proposed = plane.points(commanded.shapes(commanded.proposed))
    shown.append(proposed)
    for entity, strips, name, order, at in (
        ("gait/commanded", plane.points(gaits), "commanded gait", 30.0, K // 4),
        ("gait/proposed_next", proposed, "proposed next gait", 25.0, (3 * K) // 4),
    ):
        style = _style(name)
        _static(rec, entity, rr.LineStrips2D.from_fields(radii=rr.Radius.ui_points(style.width), draw_order=order))
        _send(
            rec,
            entity,
            indexes=idx,
            columns=rr.LineStrips2D.columns(strips=strips, colors=np.tile([style.color], (n, 1)).astype(np.uint8)),
        )
        _send(
            rec, f"{entity}_label", indexes=idx, columns=rr.Points2D.columns(positions=strips[:, at], labels=[name] * n)
        )
        _static(
            rec,
            f"{entity}_label",
            rr.Points2D.from_fields(
                colors=[style.color], radii=rr.Radius.ui_points(style.width + 1.0), show_labels=True, draw_order=40.0
            ),
        )
    gait_view = rrb.Spatial2DView(
        origin="/gait",
        name="gaits in shape space (PC1, PC2 of all commanded gaits; rad) at the iteration cursor",
        visual_bounds=_bounds(*shown),
    )

    efficiency = {
        name: values
        for name, values in (
            ("true (noise-free swimmer)", _floats(history, "true_efficiency")),
            ("measured", _floats(history, "measured_efficiency")),
            ("predicted (local model)", _floats(history, "predicted_efficiency")),
        )
        if values is not None
    }
    if optimum.get("efficiency") is not None:
        efficiency["true-model optimum"] = np.full(n, float(optimum["efficiency"]))
    views: list[Any] = []
    if efficiency:
        _series(
            rec,
            "efficiency",
            idx,
            np.stack(list(efficiency.values()), axis=-1),
            list(efficiency),
            [_style(k) for k in efficiency],
        )
        views.append(
            _plot(
                "/efficiency",
                "efficiency (body lengths per unit cost) vs trial · iteration timeline",
                corner=rrb.Corner2D.RightBottom,
            )
        )

    displacement = (
        np.array([h["displacement"] for h in history], dtype=float)
        if all("displacement" in h for h in history)
        else None
    )
    cost = _floats(history, "cost")
    if swimmer is not None and (displacement is None or cost is None):
        truth = swimmer.evaluate_cycle(commanded_gaits(result, _EVALUATION_SAMPLES).closed)
        displacement = np.asarray(truth.displacement) if displacement is None else displacement
        cost = np.asarray(truth.cost) if cost is None else cost
    notes: list[str] = []
    cot = _floats(history, "cot")
    if cot is not None:
        infinite = [int(i) for i, c in zip(commanded.iteration, cot, strict=True) if np.isinf(c)]
        title = "COT = cost per body length vs trial"
        if infinite:
            shown_at = ", ".join(str(i) for i in infinite)
            title += f" (∞ at trial {shown_at}, not drawn: see notes)"
            notes.append(
                f"COT is infinite at trial(s) {shown_at}: the gait made no net displacement along the "
                "direction (efficiency 0), so those points are not drawn on the COT axis."
            )
        _series(rec, "cot", idx, np.where(np.isfinite(cot), cot, np.nan), ["COT"], [_style("COT")])
        views.append(_plot("/cot", title + " · iteration timeline"))
    progress: list[Any] = []
    if displacement is not None:
        displacement = displacement.reshape(n, 3)
        _series(rec, "displacement/translation", idx, displacement[:, :2], ["x", "y"], [_style("x"), _style("y")])
        _series(rec, "displacement/rotation", idx, displacement[:, 2], ["theta"], [_style("theta")])
        progress.append(
            _plot("/displacement/translation", "net displacement per cycle x, y (body lengths) · iteration")
        )
        progress.append(_plot("/displacement/rotation", "net rotation per cycle θ (rad) · iteration"))
    for entity, values, name, title in (
        ("cost", cost, "cost", "cost per cycle ∫√P dt (cost units) · iteration"),
        ("step", _floats(history, "step"), "step size", "step size (norm of the parameter change) · iteration"),
        (
            "Z",
            _floats(history, "Z"),
            "Z (eq. 22)",
            "Z (eq. 22): noise standard deviations between the gait and the next · iteration",
        ),
    ):
        if values is not None:
            _series(rec, entity, idx, values, [name], [_style(name)])
            progress.append(_plot(f"/{entity}", title))
    if notes:
        _static(rec, "notes", rr.TextDocument("\n\n".join(notes), media_type=rr.MediaType.MARKDOWN))
        views.append(rrb.TextDocumentView(origin="/notes", name="notes"))
    shares = [3 if isinstance(v, rrb.TimeSeriesView) else 1 for v in views]
    right = rrb.Vertical(*views, row_shares=shares) if views else None
    R.tab(
        "optimization",
        rrb.Horizontal(gait_view, right, name="optimization")
        if right
        else rrb.Vertical(gait_view, name="optimization"),
    )
    if progress:
        R.tab("progress", rrb.Grid(*progress, grid_columns=2, name="progress"))
    R.active_tab = "optimization"
    return R.finish(path)


# ------------------------------------------------------------------------------------------ studies


def _entity_name(text: str) -> str:
    """A string usable as one entity-path part."""
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in str(text)) or "_"


def record_study(results: Mapping[str, Any], path: str | os.PathLike[str] | None = None) -> bytes | None:
    """Record an experiment's results.json.

    An optimization study (``run_study``: ``{"runs": [{"spec", "cost", "displacement", "efficiency",
    "measured_efficiency", ...}], "summary": {group: {...}}}``) becomes, on the ``iteration`` timeline,
    each run's true efficiency, cost and displacement per group (thin lines in the group's colour), and
    each group's mean efficiency and mean COT (wide lines, same colour). The accuracy experiment
    (``{"links": {"3": {"noise", "rms": {model: [...]}}}}``) becomes the RMS error of each model on a
    ``noise_level`` timeline (index into the noise list; the levels are named in a note). Returns the
    .rrd bytes when ``path`` is None.
    """
    if not isinstance(results, Mapping):
        raise InputError("results must be a mapping (an experiment's results.json)")
    if "links" in results:
        return _record_accuracy(results, path)
    runs = results.get("runs")
    if not runs:
        raise InputError("results has neither 'runs' (an optimization study) nor 'links' (the accuracy experiment)")
    R = _Recording(f"gaitlab study {results.get('study', '')}".strip())
    R.timeline = "iteration"
    rec = R.rec
    groups: dict[str, list[Mapping[str, Any]]] = {}
    for run in runs:
        spec = run.get("spec", {})
        group = f"noise {spec['noise_scale']:g}" if spec.get("study") == "noise" else spec.get("method", "runs")
        groups.setdefault(group, []).append(run)
    summaries = results.get("summary") or {}
    for g, (group, members) in enumerate(groups.items()):
        part = _entity_name(group)
        color = CHANNEL_COLORS[g % len(CHANNEL_COLORS)]
        thin, wide = Style((*color[:3], 150), 1.0), Style(color, 2.5)
        for i, run in enumerate(members):
            name = _entity_name(run.get("spec", {}).get("run_id", i))
            for key in ("efficiency", "cost", "displacement"):
                values = np.asarray(run.get(key, []), dtype=float)
                if values.size:
                    idx = [rr.TimeColumn("iteration", sequence=np.arange(len(values)))]
                    _series(rec, f"study/{key}/{part}/{name}", idx, values, [f"{group}: {name}"], [thin])
        summary = summaries.get(group)
        if summary:
            mean = np.asarray(summary["mean_efficiency"], dtype=float)
            idx = [rr.TimeColumn("iteration", sequence=np.arange(len(mean)))]
            _series(rec, f"study/mean_efficiency/{part}", idx, mean, [f"{group} mean"], [wide])
            cot = np.asarray(summary["mean_cot"], dtype=float)
            _series(rec, f"study/mean_cot/{part}", idx, np.where(np.isfinite(cot), cot, np.nan), [group], [wide])
    views = [
        _plot(f"/study/{key}", f"{title} · iteration timeline", legend=key.startswith("mean"))
        for key, title in (
            ("mean_efficiency", "mean efficiency per group (body lengths per unit cost)"),
            ("efficiency", "true efficiency per run (body lengths per unit cost), coloured by group"),
            ("mean_cot", "mean COT per group (cost per body length; ∞ not drawn)"),
            ("cost", "cost per cycle per run (cost units)"),
            ("displacement", "net displacement per cycle per run (body lengths)"),
        )
    ]
    R.tab("study", rrb.Grid(*views, grid_columns=2, name="study"))
    return R.finish(path)


_MODEL_STYLES = {
    "data_driven": "data-driven (eq. 12)",
    "analytic": "analytic (eq. 16)",
    "template": "template (eq. 17)",
}


def _record_accuracy(results: Mapping[str, Any], path: str | os.PathLike[str] | None) -> bytes | None:
    R = _Recording("gaitlab accuracy experiment")
    R.timeline = "noise_level"
    views: list[Any] = []
    notes = []
    for links, entry in sorted(results["links"].items(), key=lambda kv: int(kv[0])):
        noise = np.asarray(entry.get("noise", []), dtype=float)
        rms = entry.get("rms") or {}
        if noise.size == 0 or not rms:
            raise InputError(f"results['links']['{links}'] needs 'noise' and 'rms'")
        models = list(rms)
        values = np.stack([np.asarray(rms[m], dtype=float) for m in models], axis=-1)
        if values.shape[0] != noise.size:
            raise InputError(f"results['links']['{links}']['rms'] lists do not match the {noise.size} noise levels")
        idx = [rr.TimeColumn("noise_level", sequence=np.arange(noise.size))]
        styles = [
            _style(_MODEL_STYLES[m]) if m in _MODEL_STYLES else _channel_style(j, 2.0) for j, m in enumerate(models)
        ]
        _series(R.rec, f"accuracy/{_entity_name(links)}_links", idx, values, models, styles)
        levels = ", ".join(f"{i}: {v:g}" for i, v in enumerate(noise))
        notes.append(f"{links} links: noise levels (x eta) by index: {levels}")
        title = f"{links} links: held-out RMS error of x body velocity (body lengths/s) vs noise level index"
        views.append(_plot(f"/accuracy/{_entity_name(links)}_links", title))
    _static(R.rec, "notes", rr.TextDocument("\n\n".join(notes)))
    R.tab(
        "accuracy",
        rrb.Vertical(
            *views,
            rrb.TextDocumentView(origin="/notes", name="noise levels"),
            row_shares=[4] * len(views) + [1],
            name="accuracy",
        ),
    )
    return R.finish(path)
