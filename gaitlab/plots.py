"""PNG plots (the optional extra ``plots``). This module imports matplotlib (Agg canvas, no pyplot
state); nothing else in gaitlab imports this module, so importing it is how a caller learns whether
matplotlib is installed (ImportError otherwise).

- ``optimization_plot``: cost against net displacement of every trial of an optimization run, where a
  cost of transport is a slope (the paper's fig. 7), with the true-model optimum marked;
- ``study_plot``: the same axes for a study of many runs: per group the mean over runs at every
  iteration with one-standard-deviation ellipses (figs. 7 and 9);
- ``accuracy_plot``: held-out RMS error of the x body velocity against noise for the data-driven,
  analytic and template models (figs. 4c and 5), from the accuracy experiment's results.json;
- ``phase_portrait``: a table's shapes in the plane of their first two principal components coloured
  by phase, and each shape channel against its velocity.

Each writes a PNG atomically (temp file + rename) and returns None.
"""

from __future__ import annotations

import io
import os
from collections.abc import Mapping
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from gaitlab.constants import DIRECTIONS
from gaitlab.errors import InputError
from gaitlab.io import atomic_write_bytes

_MODEL_STYLE = {
    "data_driven": ("data-driven (eq. 12)", "teal", "o"),
    "analytic": ("analytic Taylor (eq. 16)", "tab:red", "s"),
    "template": ("template (eq. 17)", "black", "^"),
}


def _figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: str | os.PathLike[str]) -> None:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png")
    atomic_write_bytes(path, buffer.getvalue())


def optimization_plot(
    result: Mapping[str, Any], path: str | os.PathLike[str], swimmer: Any = None, direction: str = "x"
) -> None:
    """Cost (horizontal) against net displacement in ``direction`` (vertical) of each trial's commanded
    gait, coloured by iteration; lines through the origin mark the last trial's and the optimum's
    cost of transport (COT = cost / displacement, a line of slope 1/COT); the true-model optimum is a star.

    Per-trial cost and displacement are taken from the history (``cost``, ``displacement``) or, failing
    that, from ``swimmer.evaluate_cycle`` of the commanded gaits (the swimmer given, or the simulated run's,
    ``result["settings"]["links"]``; required then). The optimum is evaluated with that swimmer too.
    """
    from gaitlab.recording import commanded_gaits, result_swimmer

    k = DIRECTIONS.get(direction)
    if k is None:
        raise InputError(f"direction must be x, y or theta, got {direction!r}")
    gaits = commanded_gaits(result)
    history = result["history"]
    swimmer = result_swimmer(result, swimmer)
    cost = np.array([h["cost"] for h in history], dtype=float) if all("cost" in h for h in history) else None
    disp = (
        np.array([h["displacement"] for h in history], dtype=float)
        if all("displacement" in h for h in history)
        else None
    )
    if cost is None or disp is None:
        if swimmer is None:
            raise InputError("history has no cost/displacement per trial: pass the swimmer to evaluate the gaits")
        truth = swimmer.evaluate_cycle(gaits.closed)
        cost, disp = np.asarray(truth.cost), np.asarray(truth.displacement)
    forward = disp[:, k] if disp.ndim == 2 else disp

    fig = _figure(7.0, 5.0)
    ax = fig.add_subplot()
    ax.plot(cost, forward, color="0.6", lw=0.8, zorder=1)
    points = ax.scatter(cost, forward, c=gaits.iteration, cmap="viridis", s=28, zorder=2)
    fig.colorbar(points, ax=ax, label="iteration")
    slopes = {"last trial": forward[-1] / cost[-1] if cost[-1] > 0 else np.nan}
    optimum = result.get("optimum") or {}
    star = None
    if optimum.get("params") is not None and swimmer is not None:
        best = swimmer.evaluate_cycle(gaits.shapes(optimum["params"]))
        star = (float(best.cost), float(np.asarray(best.displacement)[k]))
    elif optimum.get("cost") is not None and optimum.get("displacement") is not None:
        star = (float(optimum["cost"]), float(np.asarray(optimum["displacement"], dtype=float).reshape(-1)[k]))
    if star is not None:
        ax.scatter(
            [star[0]],
            [star[1]],
            marker="*",
            s=220,
            color="tab:orange",
            edgecolor="k",
            zorder=3,
            label="true-model optimum",
        )
        slopes["optimum"] = star[1] / star[0] if star[0] > 0 else np.nan
    elif optimum.get("efficiency") is not None:
        slopes["optimum"] = float(optimum["efficiency"])
    top = max(float(np.nanmax(cost)), star[0] if star else 0.0) * 1.05
    for (name, slope), style in zip(slopes.items(), ("--", ":"), strict=False):  # one or two slopes
        if np.isfinite(slope) and slope != 0:
            ax.plot([0, top], [0, slope * top], style, color="k", lw=1, label=f"{name}: COT = {1 / slope:.3g}")
    ax.set_xlim(0, top)
    ax.set_xlabel("cost s per cycle")
    ax.set_ylabel(f"net displacement {direction} per cycle (body lengths)")
    ax.set_title("optimization: cost against displacement (COT is a slope)")
    ax.axhline(0, color="0.8", lw=0.6, zorder=0)
    ax.legend(loc="best", fontsize=8)
    _save(fig, path)


def _ellipse_rings(centres: np.ndarray, covariances: np.ndarray, points: int = 60) -> np.ndarray:
    """One-standard-deviation ellipses (k, points, 2) of 2x2 covariances (k, 2, 2) around centres (k, 2)."""
    w, u = np.linalg.eigh(covariances)
    a = np.linspace(0.0, 2 * np.pi, points)
    circle = np.stack([np.cos(a), np.sin(a)], axis=-1)
    return centres[:, None, :] + np.einsum("kij,kj,pj->kpi", u, np.sqrt(np.clip(w, 0.0, None)), circle)


def study_plot(results: Mapping[str, Any], path: str | os.PathLike[str]) -> None:
    """Cost against net displacement for a study of optimization runs (``run_study``'s results.json), as
    in figs. 7 and 9: per group the mean over runs at every iteration (line, first iteration hollow) with
    one-standard-deviation ellipses of the runs about it, the final mean COT of each group as a line
    through the origin, and the true-model optimum's COT (``optima``; the best over starts, since the local
    search from some starts ends on a poorer optimum) dotted."""
    summary = results.get("summary") if isinstance(results, Mapping) else None
    if not summary:
        raise InputError("results must have a non-empty 'summary' (a study's results.json)")
    fig = _figure(7.5, 5.5)
    ax = fig.add_subplot()
    colours = [f"C{i % 10}" for i in range(len(summary))]
    top = 0.0
    for colour, (group, s) in zip(colours, summary.items(), strict=True):
        try:
            cost = np.asarray(s["mean_cost"], dtype=float)
            disp = np.asarray(s["mean_displacement"], dtype=float)
            cov = np.asarray(s["covariance"], dtype=float).reshape(len(cost), 2, 2)
        except (KeyError, ValueError) as exc:
            raise InputError(f"results['summary']['{group}'] needs mean_cost, mean_displacement, covariance") from exc
        for ring in _ellipse_rings(np.stack([cost, disp], axis=-1), cov):
            ax.plot(ring[:, 0], ring[:, 1], color=colour, lw=0.5, alpha=0.35)
        ax.plot(cost, disp, "-o", ms=3, color=colour, label=f"{group} ({s.get('runs', '?')} runs)")
        ax.plot(cost[:1], disp[:1], "o", ms=7, mfc="white", color=colour)
        top = max(top, float(np.nanmax(cost)))
        if cost[-1] > 0 and disp[-1] != 0:
            slope = disp[-1] / cost[-1]
            ax.plot(
                [0, 1.1 * top],
                [0, 1.1 * top * slope],
                "--",
                color=colour,
                lw=0.8,
                label=f"{group} final: COT = {1 / slope:.3g}",
            )
    optima = [float(o["efficiency"]) for o in (results.get("optima") or {}).values()]
    if optima:
        optimum = max(optima)
        where = "" if len(optima) == 1 else f", best over {len(optima)} starts"
        ax.plot(
            [0, 1.1 * top],
            [0, 1.1 * top * optimum],
            ":",
            color="k",
            lw=1.2,
            label=f"true-model optimum{where}: COT = {1 / optimum:.3g}",
        )
    ax.set_xlim(0, 1.1 * top if top > 0 else 1.0)
    ax.axhline(0, color="0.8", lw=0.6, zorder=0)
    ax.set_xlabel("cost s per cycle")
    ax.set_ylabel("net displacement per cycle (body lengths)")
    ax.set_title(f"study {results.get('study', '')}: mean over runs per iteration (COT is a slope)")
    ax.legend(loc="best", fontsize=7)
    _save(fig, path)


def accuracy_plot(results: Mapping[str, Any], path: str | os.PathLike[str]) -> None:
    """Held-out RMS error of the x body velocity against noise, one panel per swimmer (figs. 4c, 5).

    ``results`` is the accuracy experiment's results.json:
    ``{"links": {"3": {"noise": [...], "rms": {"data_driven": [...], "analytic": [...], "template": [...]}}}}``;
    an ``rms_std`` mapping of the same shape (spread over trials) is drawn as error bars.
    """
    links = results.get("links") if isinstance(results, Mapping) else None
    if not links:
        raise InputError("results must have a non-empty 'links' mapping")
    fig = _figure(4.5 * len(links), 4.0)
    axes = fig.subplots(1, len(links), squeeze=False)[0]
    for ax, (name, entry) in zip(axes, sorted(links.items(), key=lambda kv: int(kv[0])), strict=True):
        noise = np.asarray(entry.get("noise", []), dtype=float)
        rms = entry.get("rms") or {}
        if noise.size == 0 or not rms:
            raise InputError(f"results['links']['{name}'] needs 'noise' and 'rms'")
        for model, values in rms.items():
            values = np.asarray(values, dtype=float)
            if values.shape != noise.shape:
                raise InputError(
                    f"results['links']['{name}']['rms']['{model}'] has {values.size} values "
                    f"for {noise.size} noise levels"
                )
            label, color, marker = _MODEL_STYLE.get(model, (model, None, "x"))
            spread = (entry.get("rms_std") or {}).get(model)
            if spread is not None and np.shape(spread) == noise.shape:
                ax.errorbar(
                    noise,
                    values,
                    yerr=np.asarray(spread, dtype=float),
                    marker=marker,
                    color=color,
                    label=label,
                    capsize=3,
                )
            else:
                ax.plot(noise, values, marker=marker, color=color, label=label)
        ax.set_yscale("log")
        ax.set_xlabel("noise (multiples of eta)")
        ax.set_ylabel("held-out RMS error of x body velocity")
        ax.set_title(f"{name}-link swimmer")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    _save(fig, path)


def phase_portrait(table: Any, path: str | os.PathLike[str], phase: Any = None, channels: int = 4) -> None:
    """Left: shapes in the plane of their first two principal components, coloured by phase (``phase``,
    one value per row, wrapped) or by time. Right: the first ``channels`` shape channels against their
    velocities (``table.shape_velocities()``)."""
    shapes = np.asarray(table.shapes(), dtype=float)
    n = len(shapes)
    if phase is not None:
        phase = np.asarray(phase, dtype=float)
        if phase.shape != (n,):
            raise InputError(f"phase must have one value per table row ({n}), got shape {phase.shape}")
    centred = shapes - shapes.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    pcs = centred @ vt[:2].T
    if pcs.shape[1] < 2:
        pcs = np.hstack([pcs, np.zeros((n, 1))])
    velocities = np.asarray(table.shape_velocities(), dtype=float)

    fig = _figure(11.0, 4.8)
    left, right = fig.subplots(1, 2)
    if phase is not None:
        colour, cmap, label = np.mod(phase, 2 * np.pi), "hsv", "phase (rad)"
    else:
        colour, cmap, label = np.asarray(table.times(), dtype=float), "viridis", "time (s)"
    dots = left.scatter(pcs[:, 0], pcs[:, 1], c=colour, cmap=cmap, s=2, linewidths=0)
    fig.colorbar(dots, ax=left, label=label)
    left.set_xlabel("PC1")
    left.set_ylabel("PC2")
    left.set_title("shapes on their first two principal components")
    left.set_aspect("equal", adjustable="datalim")
    names = list(table.shape_columns)
    for i in range(min(channels, shapes.shape[1])):
        right.plot(shapes[:, i], velocities[:, i], lw=0.5, label=names[i])
    right.set_xlabel("shape r_i")
    right.set_ylabel("shape velocity dr_i/dt")
    right.set_title("phase portrait per channel")
    right.legend(fontsize=8, markerscale=4)
    _save(fig, path)
