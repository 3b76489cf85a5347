"""Calibration of the score's verdicts (issue 13): at the true-model optimum and at the optimum scaled to half
amplitude, per link count, cost and recording length, over seeds: the share of each verdict, the coverage
of the true headroom by ``headroom_ci``, headroom against the true headroom (the true swimmer's best gain in
the same trusted neighbourhood, by the same rule: ``gaitlab.score.headroom_of``), and the next gait's true
change of efficiency.

Each run is one line of JSON appended to ``--out`` (so a long study can be stopped and resumed, and cells
added later); ``--write`` renders the ``## Score calibration`` section of RESULTS.md from everything in it.

    python -m benchmarks.bench_score_calibration --links 3 --costs swimmer --cycles 30,120,480 --seeds 10
    python -m benchmarks.bench_score_calibration --report-only --write
"""

from __future__ import annotations

import argparse
import json
import platform
import time
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.results import publish
from gaitlab import efficiency as eff
from gaitlab import gaits
from gaitlab.gaits import cycle_parameterization
from gaitlab.model import LocalModel
from gaitlab.score import headroom_of, score_gait, trusted_subspace
from gaitlab.simulate import simulate
from gaitlab.studies.simulated import cached_true_optimum
from gaitlab.swimmer import Swimmer
from gaitlab.table import from_frame

HEADING = "Score calibration"
STARTS = {3: "pair:0,1", 9: "pair:1,6"}
GAITS = {"optimum": 1.0, "half amplitude": 0.5}
DEFAULT_OUT = Path(__file__).with_name("score_calibration.jsonl")
CODE = "merged main: M(r), floor-aware gradient test, two directions"  # main after 2026-12-15's fourth sitting:
# the branches measuredopt, noisepower and calib480 below together (and speed6, results equal to 3e-4)
MEASURED_SHAPE = "measured M(r) in shape coordinates"  # branch measuredopt: the measured cost's metric fitted in
# shape coordinates (metric.ShapeMetricRegression), evaluated exactly at second order in the score
TWO_DIRECTIONS = "second-order headroom, two directions where lower"  # branch calib480: the connection's second
# derivative fitted again in the span of the first and the second search's best gaits (score.CURVATURE_DIRECTIONS),
# kept where it lowers the headroom; "second-order headroom, two directions" = the same, always kept (e8bd8ec)
NOISEPOWER = "floor-aware jackknife, gradient correlation"  # branch noisepower: the gradient test's inflation from
# the gradient's own per-cycle influences (score.gradient_correlation), on top of FLOOR
FLOOR = "floor-aware jackknife"  # branch noisepower's first commit: a noise-corrected connection's
# leave-one-cycle-out replicates recompute the reliability floor without the cycle (connection._corrected_influence)
MERGED = "second-order headroom, steps beyond noise"  # merged main: branch headroom's second-order headroom and
# branch noisecalib's noise floor and gradient test gating 'not-optimal' and the step
OLDER = "older: refits"  # rows without "code": refits, before the merge of branch consistency
# newest first: "second-order headroom, steps beyond noise" = merged main 8e7b736..61790ae (branch headroom's
# second-order headroom and branch noisecalib's noise floor and gradient test gating 'not-optimal' and the step);
# "second-order headroom, P-unit directions" = branch headroom (cost hypothesis to second order, the
# connection's d2A along the best gait's direction scaled per phase to the noise, gaitlab.curvature);
# "noise floor, steps beyond noise" = branch noisecalib (a noise-corrected connection's reliability floor and
# exact jackknife, 'not-optimal' and the step only beyond the gradient's noise); "noise floor" = its first part;
# "second-order headroom" = branch headroom's first commit (directions unscaled: 1 / |w|^2 blow-up, one 3-link seed);
# "jackknife replicates" = main 10ebe8a and branch calib (replicates along each cycle's leave-one-out influence);
# "cheap replicates" = first-order one-step replicates (main 482f64f)
CODES = (
    CODE,
    MEASURED_SHAPE,
    TWO_DIRECTIONS,
    "second-order headroom, two directions",
    NOISEPOWER,
    FLOOR,
    MERGED,
    "second-order headroom, P-unit directions",
    "noise floor, steps beyond noise",
    "noise floor",
    "second-order headroom",
    "jackknife replicates",
    "cheap replicates",
)
GOALS = (
    "false not-optimal at the optimum <= 10 % at every length; near-optimal at the optimum >= 80 % at "
    "480 cycles; not-optimal at half amplitude >= 95 % at 30 cycles"
)


def tracking_noise(noise: float) -> dict:
    """simulate()'s keywords for measurement noise ``noise`` rad on the shapes (and theta), a tenth of it in
    body lengths on x, y, at 30 samples per cycle (a worm tracked at 30 Hz; issue 13 deliverable 2)."""
    if noise <= 0:
        return {}
    return {"samples_per_cycle": 30, "shape_noise": noise, "pose_noise": (noise / 10, noise / 10, noise)}


def code_commit() -> str:
    """The checkout's commit (with '+' when its tracked files differ from it), to write beside each run."""
    import subprocess

    root = Path(__file__).resolve().parents[1]
    run = lambda *a: subprocess.run(["git", *a], cwd=root, capture_output=True, text=True).stdout.strip()  # noqa: E731
    dirty = run("status", "--porcelain", "--untracked-files=no", "--", ".", ":!benchmarks/*.jsonl")
    return run("rev-parse", "--short", "HEAD") + ("+" if dirty else "")


def run_one(links: int, cost: str, gait: str, cycles: int, seed: int, noise: float, refits: int) -> dict:
    """One simulated recording scored, with the truth beside it."""
    swimmer = Swimmer(links)
    par, _ = gaits.parse_gait_spec(STARTS[links], links - 1)
    p_opt, _ = cached_true_optimum(links, STARTS[links])
    extra = tracking_noise(noise)
    sim_seed = int(np.random.SeedSequence([links, int(GAITS[gait] * 100), cycles, seed]).generate_state(1)[0])
    table = from_frame(simulate(swimmer, gaits.Gait(par, GAITS[gait] * p_opt), cycles, seed=sim_seed, **extra))
    start = time.process_time()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = LocalModel(cost=cost).fit(table)
        r = score_gait(table, cost, model=model, seed=seed, refits=refits, bootstrap=200)
    cpu = time.process_time() - start
    fpar, fp = cycle_parameterization(model.cycle_.coefficients_)
    space = trusted_subspace(fpar, fp, model.covariance)
    true_headroom = headroom_of(swimmer, space, r["threshold"])
    before, after = eff.efficiency(swimmer, fpar, np.array([r["params"], r["next_params"] or r["params"]]))
    lo, hi = r["headroom_ci"]
    mlo, mhi = r["model_efficiency_ci"]
    return {
        "links": links,
        "cost": cost,
        "gait": gait,
        "cycles": cycles,
        "seed": seed,
        "noise": noise,
        "refits": refits,
        "verdict_kind": r["verdict_kind"],
        "headroom": r["headroom"],
        "headroom_raw": r["headroom_raw"],
        "headroom_ci": [lo, hi],
        "true_headroom": true_headroom,
        "covered": bool(lo <= true_headroom <= hi),
        "step_proposed": r["step_proposed"],
        "next_true_change": float(after / before - 1.0),
        "p_value": r["p_value"],
        "model_ci_covers_true": bool(mlo <= before <= mhi),
        "true_model_efficiency": float(before),
        "model_efficiency": r["model_efficiency"],
        "model_efficiency_ci": [mlo, mhi],
        "cpu": cpu,
        "code": CODE,
        "commit": COMMIT,
        "date": time.strftime("%Y-%m-%d"),
    }


COMMIT = code_commit()


def cells(path: Path) -> dict:
    """Runs per cell (links, cost, noise, gait, cycles), one per seed, from the newest code that ran the cell
    (CODES, newest first; rows without a code are the oldest)."""
    paths = sorted(path.parent.glob(path.name)) if any(c in path.name for c in "*?[") else [path]
    rows = [json.loads(line) for p in paths if p.exists() for line in p.read_text().splitlines() if line.strip()]
    rank = lambda row: CODES.index(row["code"]) if row.get("code") in CODES else len(CODES)  # noqa: E731
    newest: dict = {}
    for row in rows:
        key = (row["links"], row["cost"], row["noise"], row["gait"], row["cycles"])
        newest[key] = min(newest.get(key, len(CODES)), rank(row))
    out: dict = {}
    seen = set()
    for row in rows:  # one run per cell and seed (parallel runs of a study may overlap)
        key = (row["links"], row["cost"], row["noise"], row["gait"], row["cycles"])
        if rank(row) == newest[key] and key + (row["seed"],) not in seen:
            seen.add(key + (row["seed"],))
            out.setdefault(key, []).append(row)
    return out


def render(path: Path, not_run: list[str], notes: Sequence[str] = ()) -> list[str]:
    groups = cells(path)
    lines = [
        f"## {HEADING}",
        "",
        f"`python -m benchmarks.bench_score_calibration` (runs in `{path.name}`), {platform.machine()}, "
        f"python {platform.python_version()}, {time.strftime('%Y-%m-%d')}, on the shared 2-core machine. "
        "Per cell: seeds; share of verdicts near-optimal / not-optimal / inconclusive; coverage of the true "
        "headroom by `headroom_ci` (95 %); median headroom (bias-corrected) and median true headroom (the "
        "true swimmer's best gain in the same neighbourhood, Z <= d); median and worst true change of "
        "efficiency of the next gait (0 when none is proposed) and the share of runs that proposed one; "
        "coverage of the fitted cycle's true efficiency by `model_efficiency_ci`; median CPU per score.",
        f"Goals (issue 13): {GOALS}.",
        "",
        "| links | cost | meas. noise | gait | cycles | seeds (replicates) | near / not / inconcl. "
        "| headroom covered | "
        "headroom (median) | true headroom (median) | next gait true change: median, worst (proposed) | "
        "model eff. CI covers | CPU s | code |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for key in sorted(groups, key=lambda k: (k[0], k[1], k[2], list(GAITS).index(k[3]), k[4])):
        rows = groups[key]
        n = len(rows)
        share = {k: sum(r["verdict_kind"] == k for r in rows) for k in ("near-optimal", "not-optimal", "inconclusive")}
        change = np.array([r["next_true_change"] for r in rows])
        lines.append(
            f"| {key[0]} | {key[1]} | {key[2]:g} | {key[3]} | {key[4]} | {n} ({rows[0]['refits']}) | "
            f"{share['near-optimal']}/{share['not-optimal']}/{share['inconclusive']} | "
            f"{sum(r['covered'] for r in rows)}/{n} | {np.median([r['headroom'] for r in rows]):.2%} | "
            f"{np.median([r['true_headroom'] for r in rows]):.2%} | {np.median(change):+.2%}, {change.min():+.2%} "
            f"({sum(r['step_proposed'] for r in rows)}/{n}) | {sum(r['model_ci_covers_true'] for r in rows)}/{n} | "
            f"{np.median([r['cpu'] for r in rows]):.1f} | {rows[0].get('code', OLDER)} |"
        )
    if not_run:
        lines += ["", "Not run: " + "; ".join(not_run) + "."]
    for note in notes:
        lines += ["", note]
    return lines


NOISE_HEADING = "Score calibration under tracking noise"
NOISE_CODES = {
    "jackknife replicates": "before (main)",
    "noise floor": "floor only",
    "noise floor, steps beyond noise": "after",
    FLOOR: "floor-aware jackknife",
    NOISEPOWER: "floor-aware jackknife + gradient's correlation",
    CODE: "merged main",
}


def noise_section(path: Path, notes: Sequence[str] = ()) -> list[str]:
    """The measurement-noise cells (``tracking_noise``) of every code in NOISE_CODES side by side, same seeds:
    the ``## Score calibration`` columns plus the median p-value and the commit and date the rows name."""
    paths = sorted(path.parent.glob(path.name)) if any(c in path.name for c in "*?[") else [path]
    rows = [json.loads(line) for p in paths if p.exists() for line in p.read_text().splitlines() if line.strip()]
    groups: dict = {}
    for row in rows:
        if row["noise"] > 0 and row.get("code") in NOISE_CODES:
            key = (row["links"], row["cost"], row["noise"], row["gait"], row["cycles"], row["code"])
            groups.setdefault(key, {}).setdefault(row["seed"], row)  # one run per seed
    lines = [
        f"## {NOISE_HEADING}",
        "",
        f"`python -m benchmarks.bench_score_calibration --noise-section` (runs in `{path.name}`), the "
        "measurement-noise cells of `## Score calibration` (`tracking_noise(0.03)`: "
        "simulate(samples_per_cycle=30, shape_noise=0.03, pose_noise=(0.003, 0.003, 0.03)), LocalModel at its "
        "default shape_noise='auto', 200 replicates) per code on the same seeds (0..n-1), columns as there; "
        "p = the gradient test's median p-value.",
        f"Goals (issue 13): {GOALS}.",
        "",
        "| links | cost | gait | cycles | code | seeds | near / not / inconcl. | headroom covered | "
        "headroom (median) | true headroom (median) | next gait true change: median, worst (proposed) | "
        "model eff. CI covers | p (median) | commit, date |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    order = list(NOISE_CODES)
    for key in sorted(groups, key=lambda k: (k[0], k[1], k[2], list(GAITS).index(k[3]), k[4], order.index(k[5]))):
        runs = list(groups[key].values())
        n = len(runs)
        share = {k: sum(r["verdict_kind"] == k for r in runs) for k in ("near-optimal", "not-optimal", "inconclusive")}
        change = np.array([r["next_true_change"] for r in runs])
        stamp = ", ".join(sorted({f"{r.get('commit', '?')} {r.get('date', '')}".strip() for r in runs}))
        lines.append(
            f"| {key[0]} | {key[1]} | {key[3]} | {key[4]} | {NOISE_CODES[key[5]]} | {n} | "
            f"{share['near-optimal']}/{share['not-optimal']}/{share['inconclusive']} | "
            f"{sum(r['covered'] for r in runs)}/{n} | {np.median([r['headroom'] for r in runs]):.2%} | "
            f"{np.median([r['true_headroom'] for r in runs]):.2%} | {np.median(change):+.2%}, {change.min():+.2%} "
            f"({sum(r['step_proposed'] for r in runs)}/{n}) | {sum(r['model_ci_covers_true'] for r in runs)}/{n} | "
            f"{np.median([r['p_value'] for r in runs]):.2f} | {stamp} |"
        )
    for note in notes:
        lines += ["", note]
    return lines


def dispersion_one(
    links: int, cycles: int, seed: int, count: int = 100, noise: float = 0.0, gait: str = "optimum"
) -> dict:
    """At the true optimum or ``gait`` (swimmer cost, the calibration's simulation of ``seed``, with tracking
    noise ``noise``): the model's error of the fitted cycle's efficiency (relative) and gradient (whitened by
    the trusted region's metric, over the efficiency) against the true swimmer's, and the spread of
    ``count`` replicates of the score (``score._replicates``: moving-block counts, LocalModel.replicates) of
    both."""
    from gaitlab.score import _Bootstrap, _replicates

    swimmer = Swimmer(links)
    par, _ = gaits.parse_gait_spec(STARTS[links], links - 1)
    p_opt, _ = cached_true_optimum(links, STARTS[links])
    sim_seed = int(np.random.SeedSequence([links, int(GAITS[gait] * 100), cycles, seed]).generate_state(1)[0])
    table = from_frame(
        simulate(swimmer, gaits.Gait(par, GAITS[gait] * p_opt), cycles, seed=sim_seed, **tracking_noise(noise))
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = LocalModel(cost="swimmer").fit(table)
    fpar, fp = cycle_parameterization(model.cycle_.coefficients_)
    basis = trusted_subspace(fpar, fp, model.covariance).basis
    shared: dict = {}
    fitted = eff.efficiency_and_gradient(eff.ModelField(model, 0.0, shared), fpar, fp, "x", phase_offset=0.0)
    truth = eff.efficiency_and_gradient(swimmer, fpar, fp, "x")
    scale = abs(truth.efficiency)
    reps = _replicates(model, _Bootstrap(model, table), count, np.random.default_rng(seed))
    evs = [eff.efficiency_and_gradient(eff.ModelField(r, 0.0, shared), fpar, fp, "x", phase_offset=0.0) for r in reps]
    effs = np.array([e.efficiency for e in evs]) / fitted.efficiency - 1.0
    grads = np.array([e.gradient for e in evs]) @ basis / scale
    return {
        "links": links,
        "cycles": cycles,
        "seed": seed,
        "efficiency_error": fitted.efficiency / truth.efficiency - 1.0,
        "gradient_error2": float(np.sum((((fitted.gradient - truth.gradient) @ basis) / scale) ** 2)),
        "replicate_sd": float(np.std(effs, ddof=1)),
        "replicate_trace": float(np.sum(np.var(grads, axis=0, ddof=1))),
    }


def dispersion(
    links: Sequence[int], lengths: Sequence[int], seeds: int, noise: float = 0.0, gait: str = "optimum"
) -> list[str]:
    """The replicates' spread against the seed-to-seed spread of the model's error (``dispersion_one``)."""
    lines = [
        f"{gait}, tracking noise {noise:g}:",
        "| links | cycles | seeds | efficiency error: mean, seed SD | replicate SD (median) | seed SD / replicate SD "
        "| covered by +-1.96 replicate SD | gradient error: E abs^2 / replicate trace |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for n_links in links:
        for cycles in lengths:
            rows = [dispersion_one(n_links, cycles, seed, noise=noise, gait=gait) for seed in range(seeds)]
            err = np.array([r["efficiency_error"] for r in rows])
            sd = np.array([r["replicate_sd"] for r in rows])
            ratio = np.mean([r["gradient_error2"] for r in rows]) / np.mean([r["replicate_trace"] for r in rows])
            lines.append(
                f"| {n_links} | {cycles} | {seeds} | {err.mean():+.5f}, {err.std(ddof=1):.5f} | {np.median(sd):.5f} | "
                f"{err.std(ddof=1) / np.median(sd):.2f} | {np.sum(np.abs(err) <= 1.96 * sd)}/{seeds} | {ratio:.2f} |"
            )
            print(lines[-1], flush=True)
    return lines


SPEED_HEADING = "Score speed"
SPEED_STAGES = (  # score_gait's stages timed by the probe: this code's names and an earlier code's
    "_replicates",
    "_over_replicates",
    "efficiencies_and_gradients",
    "efficiency_and_gradient",
    "_headroom",
    "_curvature",
    "_hessian",
    "best_gait_in_region",
    "trust_region_gain",
    "measured_cycles",
    "_cost_check",
)
SPEED_TARGETS = {"measured": 0.4, "swimmer": 0.15}
SPEED_FIT_STAGES = (  # LocalModel.fit's stages timed by the probe: (module, class, method), inclusive
    ("gaitlab.phase", "Phaser", "fit"),
    ("gaitlab.phase", "Phaser", "fit_transform"),
    ("gaitlab.phase", "Phaser", "transform"),
    ("gaitlab.cycle", "LimitCycle", "fit"),
    ("gaitlab.connection", "ConnectionRegression", "fit"),
    ("gaitlab.model", "LocalModel", "_quality"),
)


def _clocked(owner: Any, name: str, label: str, spent: dict) -> tuple:
    """Replace ``owner.name`` by a wrapper that adds each call's CPU seconds (time.process_time, inclusive of
    what it calls) to ``spent[label]``; returns the undo entry (owner, name, original)."""
    import functools

    original = owner.__dict__[name]

    @functools.wraps(original)
    def timed(*args, **kwargs):
        start = time.process_time()
        try:
            return original(*args, **kwargs)
        finally:
            spent[label] = spent.get(label, 0.0) + time.process_time() - start

    setattr(owner, name, timed)
    return owner, name, original


def _fit_stage_clock(spent: dict) -> list:
    """Wrap the SPEED_FIT_STAGES methods so that each call adds its CPU seconds to ``spent`` under
    'Class.method'; returns the undo list."""
    import importlib

    return [
        _clocked(getattr(importlib.import_module(module), cls), name, f"{cls}.{name}", spent)
        for module, cls, name in SPEED_FIT_STAGES
    ]


def _stage_clock(modules: Sequence) -> tuple[dict, list]:
    """Wrap the SPEED_STAGES functions found in ``modules`` so that each call adds its CPU seconds
    (time.process_time, inclusive of the stages it calls) to the returned dict; and the undo list."""
    spent: dict = {}
    undo = [
        _clocked(module, name, name, spent)
        for module in modules
        for name in SPEED_STAGES
        if callable(module.__dict__.get(name))
    ]
    return spent, undo


def speed_probe(stages: bool = False, costs: Sequence[str] = ("measured", "swimmer"), warm: int = 0) -> dict:
    """One LocalModel.fit and score_gait per cost at their defaults on a 9-link, 30-cycle recording
    (serpenoid:0.6,-1, 200 samples per cycle, seed 1): CPU seconds (time.process_time, one BLAS thread), the
    verdict and headline numbers; with ``warm`` > 0 also ``warm_fit`` / ``warm_score``, those of the
    fastest of ``warm`` more fits and scores in the same process (a worker's steady state, and the least
    disturbed by other jobs on a shared machine); with ``stages``, one more score per cost with its stages'
    CPU seconds (``_stage_clock``). Imports only gaitlab, so a child process can run it on another
    checkout's code."""
    from threadpoolctl import threadpool_limits

    import gaitlab.efficiency
    import gaitlab.score

    swimmer = Swimmer(9)
    par, p = gaits.parse_gait_spec("serpenoid:0.6,-1", swimmer.dim)
    table = from_frame(simulate(swimmer, gaits.Gait(par, p), 30, seed=1))
    out: dict = {}
    with threadpool_limits(1), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for cost in costs:
            t0 = time.process_time()
            model = LocalModel(cost=cost).fit(table)
            t1 = time.process_time()
            report = score_gait(table, cost, model=model)
            t2 = time.process_time()
            row = {"fit": t1 - t0, "score": t2 - t1}
            again = []
            for _ in range(warm):
                t0 = time.process_time()
                LocalModel(cost=cost).fit(table)
                t1 = time.process_time()
                score_gait(table, cost, model=model)
                again.append((t1 - t0, time.process_time() - t1))
            if again:
                row["warm_fit"], row["warm_score"] = min(again, key=sum)
            row.update({k: report[k] for k in ("verdict_kind", "model_efficiency", "p_value", "headroom")})
            row["model_efficiency_ci"] = list(report["model_efficiency_ci"])
            row["headroom_ci"] = list(report["headroom_ci"])
            if stages:
                fit_spent: dict = {}
                fit_undo = _fit_stage_clock(fit_spent)
                start = time.process_time()
                LocalModel(cost=cost).fit(table)
                row["fit_stages_total"] = time.process_time() - start
                row["fit_stages"] = fit_spent
                for owner, name, original in fit_undo:
                    setattr(owner, name, original)
                spent, undo = _stage_clock([gaitlab.score, gaitlab.efficiency])
                start = time.process_time()
                gaitlab.score.score_gait(table, cost, model=model)
                row["stages_total"] = time.process_time() - start
                row["stages"] = spent
                for module, name, original in undo:
                    setattr(module, name, original)
            out[cost] = row
    return out


def _probe(root: Path, stages: bool, costs: Sequence[str], warm: int = 0) -> dict:
    """``speed_probe`` in a child process on the gaitlab of checkout ``root`` (PYTHONPATH first)."""
    import os
    import subprocess
    import sys

    env = dict(os.environ, PYTHONPATH=str(root))
    args = [sys.executable, str(Path(__file__).resolve()), "--speed-probe", "--costs", ",".join(costs)]
    args += (["--stages"] if stages else []) + ["--warm", str(warm)]
    done = subprocess.run(args, env=env, cwd=root, capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def _cpu_row(cost: str, label: str, runs: list, prefix: str) -> str:
    """A speed table's row up to its target: the medians over ``runs`` of the probes' ``prefix``fit and
    ``prefix``score CPU seconds and of their sum."""
    fit = [r[cost][f"{prefix}fit"] for r in runs]
    score = [r[cost][f"{prefix}score"] for r in runs]
    return (
        f"| {cost} | {label} | {np.median(fit):.3f} | {np.median(score):.3f} | "
        f"{np.median(np.add(fit, score)):.3f} | {SPEED_TARGETS[cost]} |"
    )


def speed(
    repeats: int = 3, baseline: Path | None = None, costs: Sequence[str] = ("measured", "swimmer"), warm: int = 0
) -> list[str]:
    """CPU of LocalModel.fit and score_gait (``speed_probe``) on this checkout and, with ``baseline`` (an
    earlier checkout's root), on its code in the same run: child processes alternate between the two, so
    both see the same load; medians over ``repeats``; then one more score per cost and code for the stages'
    CPU seconds."""
    here = Path(__file__).resolve().parents[1]
    codes = {"this code": here} | ({"before": baseline.resolve()} if baseline is not None else {})
    runs: dict = {label: [] for label in codes}
    for _ in range(repeats):
        for label, root in codes.items():
            runs[label].append(_probe(root, stages=False, costs=costs, warm=warm))
    profiles = {label: _probe(root, stages=True, costs=costs) for label, root in codes.items()}
    lines = [
        f"## {SPEED_HEADING}",
        "",
        f"`python -m benchmarks.bench_score_calibration --speed{' --baseline ' + str(baseline) if baseline else ''} "
        f"--repeats {repeats} --speed-costs {','.join(costs)} --warm {warm}`, "
        f"{platform.machine()}, python {platform.python_version()}, {time.strftime('%Y-%m-%d')}, shared 2-core "
        "machine (other jobs running). 9 links, 30 cycles x 200 samples (`serpenoid:0.6,-1`, seed 1), defaults "
        "(200 cheap replicates, bootstrap 200, ascent 20 iterations); CPU seconds by time.process_time, BLAS "
        f"limited to one thread (threadpoolctl), median of {repeats} child processes per code, the codes "
        "alternating in one run. Target: issue 13 deliverable 6.",
        "",
        "| cost | code | LocalModel.fit CPU s | score_gait CPU s | fit + score CPU s | target s | verdict |",
        "|---|---|---|---|---|---|---|",
    ]
    for cost in costs:
        for label in codes:
            lines.append(_cpu_row(cost, label, runs[label], "") + f" {runs[label][0][cost]['verdict_kind']} |")
    if warm:
        lines += [
            "",
            f"The same children's fastest of {warm} more fits and scores in the process (after the first), median "
            "over the children:",
            "",
            "| cost | code | LocalModel.fit CPU s | score_gait CPU s | fit + score CPU s | target s |",
            "|---|---|---|---|---|---|",
        ]
        for cost in costs:
            for label in codes:
                lines.append(_cpu_row(cost, label, runs[label], "warm_"))
    lines += [
        "",
        "Each child's fit + score CPU s, in run order: "
        + "; ".join(
            f"{cost} {label}: " + ", ".join(f"{r[cost]['fit'] + r[cost]['score']:.3f}" for r in runs[label])
            for cost in costs
            for label in codes
        )
        + ".",
    ]
    stages = [
        name for name in SPEED_STAGES if any(name in profiles[c][k]["stages"] for c in codes for k in profiles[c])
    ]
    lines += [
        "",
        "CPU seconds of score_gait's stages in one more score per cost and code (time.process_time around each "
        "call, summed; inclusive: `_headroom` holds `_curvature`, `_hessian`, `best_gait_in_region` and "
        "`trust_region_gain`; the earlier code's `efficiency_and_gradient` holds its loop over the 200 replicates "
        "and the Hessian's 2k gradients, this code's `efficiencies_and_gradients` the replicates' and the "
        "Hessian's batched evaluations; `measured_cycles` is the recording's own efficiency):",
        "",
        "| cost | code | score | " + " | ".join(f"`{name}`" for name in stages) + " |",
        "|---|---|---|" + "---|" * len(stages),
    ]
    for cost in costs:
        for label in codes:
            row = profiles[label][cost]
            cells = [f"{row['stages'][name]:.3f}" if name in row["stages"] else "-" for name in stages]
            lines.append(f"| {cost} | {label} | {row['stages_total']:.3f} | " + " | ".join(cells) + " |")
    fit_stages = [f"{cls}.{name}" for _, cls, name in SPEED_FIT_STAGES]
    lines += [
        "",
        "CPU seconds of LocalModel.fit's stages in one more fit per cost and code (time.process_time around each "
        "call, summed; `Phaser.fit_transform` the Phaser's fit returning the recording's phase, `Phaser.transform` "
        "that phase computed again after `Phaser.fit`, "
        "`LocalModel._quality` the fit's diagnostics):",
        "",
        "| cost | code | fit | " + " | ".join(f"`{name}`" for name in fit_stages) + " | rest |",
        "|---|---|---|" + "---|" * (len(fit_stages) + 1),
    ]
    for cost in costs:
        for label in codes:
            row = profiles[label][cost]
            cells = [row["fit_stages"].get(name, 0.0) for name in fit_stages]
            lines.append(
                f"| {cost} | {label} | {row['fit_stages_total']:.3f} | "
                + " | ".join(f"{v:.3f}" for v in cells)
                + f" | {row['fit_stages_total'] - sum(cells):.3f} |"
            )
    if baseline is not None:
        keys = ("model_efficiency", "model_efficiency_ci", "p_value", "headroom", "headroom_ci")
        worst = {
            key: max(
                float(np.max(np.abs(np.subtract(runs["this code"][0][c][key], runs["before"][0][c][key]))))
                / max(float(np.max(np.abs(runs["before"][0][c][key]))), 1e-300)
                for c in costs
            )
            for key in keys
        }
        lines += [
            "",
            "Largest relative change from the earlier code, over both costs: "
            + ", ".join(f"{key} {value:.1e}" for key, value in worst.items())
            + ".",
        ]
    return lines


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--links", default="3", help="link counts, e.g. 3,9")
    parser.add_argument("--costs", default="swimmer", help="swimmer,measured")
    parser.add_argument("--cycles", default="30,120,480")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--first-seed", type=int, default=0, help="seeds first-seed .. first-seed + seeds - 1")
    parser.add_argument(
        "--noise", default="0", help="measurement noise levels (rad on the shapes, `tracking_noise`), e.g. 0,0.03"
    )
    parser.add_argument("--refits", type=int, default=60)
    parser.add_argument("--gaits", default=",".join(GAITS), help="optimum,half amplitude")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="JSON lines of runs (a glob for --report-only)")
    parser.add_argument("--report-only", action="store_true")
    parser.add_argument("--not-run", action="append", default=[], help="a cell not run, for the section")
    parser.add_argument("--note", action="append", default=[], help="a paragraph of findings for the section")
    parser.add_argument("--write", action="store_true", help="write the section to RESULTS.md")
    parser.add_argument("--speed", action="store_true", help="only the CPU of fit + score (## Score speed)")
    parser.add_argument("--baseline", type=Path, help="--speed: an earlier checkout's root, measured alongside")
    parser.add_argument("--repeats", type=int, default=3, help="--speed: child processes per code")
    parser.add_argument("--speed-costs", default="measured,swimmer", help="--speed: the costs measured")
    parser.add_argument("--warm", type=int, default=0, help="--speed: repeats after the first in each child")
    parser.add_argument("--speed-probe", action="store_true", help=argparse.SUPPRESS)  # a child of --speed
    parser.add_argument("--stages", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument(
        "--dispersion", action="store_true", help="only the replicates' spread against the seeds' (printed)"
    )
    parser.add_argument(
        "--noise-section", action="store_true", help=f"only the measurement-noise cells per code (## {NOISE_HEADING})"
    )
    args = parser.parse_args(argv)
    if args.speed_probe:
        print(json.dumps(speed_probe(args.stages, args.costs.split(","), args.warm)))
        return
    if args.speed:
        costs = args.speed_costs.split(",")
        lines = speed(args.repeats, args.baseline, costs, args.warm)
        lines += [line for note in args.note for line in ("", note)]
        publish(SPEED_HEADING, lines, args.write)
        return
    if args.noise_section:
        publish(NOISE_HEADING, noise_section(args.out, args.note), args.write)
        return
    if args.dispersion:
        for noise in map(float, args.noise.split(",")):
            for gait in args.gaits.split(","):
                dispersion(
                    [int(v) for v in args.links.split(",")],
                    [int(v) for v in args.cycles.split(",")],
                    args.seeds,
                    noise,
                    gait,
                )
        return
    not_run = list(args.not_run)
    if not args.report_only:
        done = {
            (r["links"], r["cost"], r["noise"], r["gait"], r["cycles"], r["seed"])
            for rows in cells(args.out).values()
            for r in rows
            if r.get("code") == CODE  # a cell and seed run by an older code is run again
        }
        for links in map(int, args.links.split(",")):
            for cost in args.costs.split(","):
                for noise in map(float, args.noise.split(",")):
                    for cycles in map(int, args.cycles.split(",")):
                        for gait in args.gaits.split(","):
                            for seed in range(args.first_seed, args.first_seed + args.seeds):
                                if (links, cost, noise, gait, cycles, seed) in done:
                                    continue
                                row = run_one(links, cost, gait, cycles, seed, noise, args.refits)
                                with args.out.open("a") as fh:
                                    fh.write(json.dumps(row) + "\n")
                                print(json.dumps(row), flush=True)
    publish(HEADING, render(args.out, not_run, args.note), args.write)


if __name__ == "__main__":
    main()
