"""Estimator consistency (issue 13): bias of the local model's efficiency and gradient at the true
optimum as the recording grows, and under measurement (tracking) noise. Writes RESULTS.md
``## Estimator consistency``.

At the true-model optimum of ``pair:0,1`` (3 links) and ``pair:1,6`` (9 links) the true gradient is zero.
Per seed the simulator records the optimal gait; a LocalModel (cost hypothesis ``swimmer``, the true cost)
is fitted and gives (a) the gradient of the commanded gait's efficiency in its own parameters (phase
aligned), whose mean over seeds divided by its standard error should not grow with the cycles, and its
derivative along the gait's amplitude (scaling the oscillation about the mean shape), and (b) the model
efficiency of the fitted cycle against the true efficiency of that same cycle (Swimmer).

Run: .venv/bin/python -m benchmarks.bench_consistency [--quick] [--write]
"""

from __future__ import annotations

import argparse
import os
import platform
import time
import warnings

import numpy as np

from benchmarks.results import publish
from gaitlab import efficiency as opt
from gaitlab.gaits import Gait, cycle_parameterization, parse_gait_spec
from gaitlab.model import LocalModel
from gaitlab.simulate import simulate
from gaitlab.studies.simulated import cached_true_optimum
from gaitlab.swimmer import Swimmer
from gaitlab.table import validate

STARTS = {3: "pair:0,1", 9: "pair:1,6"}
NOTES_LENGTHS = (
    "Before this change (eq. 13's design alone) the model efficiency of the fitted cycle ran 0.6 % low at every "
    "length (-0.16 / -0.60 / -2.3 % at 0.5 / 1 / 2 x the default noise: the noise-averaging bias 1/2 d2A : S, "
    "growing as noise^2, not shrinking with data) and the gradient's per-parameter mean/SE at the fitted cycle "
    "grew with the data (rms 6.2 at 120 cycles, 3 links); the radial companions (gaitlab.connection) remove it. "
    "The 9-link phi = 0 spike of the gradient field is not an estimator seam: the true swimmer's field of the "
    "same cycle has it (|G(0)| = 0.35 at 256 samples, 0.71 at 512: a point mass G(0) dphi = 0.0087 at the cycle's "
    "start, where the body frame of the x-displacement is set; the 9-link gait drifts in y)."
)
NOTES_NOISE = (
    "Method (gaitlab.tracking_noise, gaitlab.connection): the noise level is estimated from the second "
    "differences of the off-cycle offset r - theta(smoothed phase) (V_L = 6 sigma^2 + c L + k L^4, L = 1..4: "
    "white noise, the random-walk process noise, smooth residual motion), per contiguous block, with an "
    "interval over 10 blocks; the connection is then fitted by adjusted least squares (eq. 13's normal matrix "
    "corrected by the Hermite identity for noise sigma^2 on r and sigma^2 x the derivative filter's gain on "
    "r_dot), on the phase smoothed over half a cycle, in windows 10 times as wide as least squares' "
    "(overlapping, the same number of bins), ridge 1e-5. 'pose noise only' is the reference a fit cannot beat "
    "by removing the shape noise: the same recording and test inputs, the training trial's shapes noise-free."
)
SAMPLES = 256


def run(links: int, cycles: int, seed: int, model_options: dict | None = None, **sim) -> dict:
    """One recording of the optimal gait: model gradient at it, amplitude derivative, efficiency error."""
    start = STARTS[links]
    popt, _ = cached_true_optimum(links, start)
    par0, _ = parse_gait_spec(start, links - 1)
    swimmer = Swimmer(links)
    frame = simulate(swimmer, Gait(par0, popt), cycles, seed=seed, **sim)
    (table,) = validate(frame, frame.attrs["gaitlab"]).trials()
    t0 = time.process_time()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = LocalModel(cost="swimmer", **(model_options or {})).fit(table)
    cpu = time.process_time() - t0
    offset = opt.align_phase(model, par0, popt)
    ev = opt.efficiency_and_gradient(model, par0, popt, "x", SAMPLES, phase_offset=offset)
    shapes = par0.shapes(popt, ev.phi)
    amplitude = float(np.sum(ev.field * (shapes - shapes.mean(0))) * (2 * np.pi / SAMPLES))
    par, p = cycle_parameterization(model.cycle_.coefficients_)
    model_eff = opt.efficiency_and_gradient(model, par, p, "x", SAMPLES, phase_offset=0.0).efficiency
    true_eff = opt.efficiency(swimmer, par, p, "x", SAMPLES)
    xi = table.body_velocities()
    pred = model.predict(model.phase_, table.shapes(), table.shape_velocities())[0]
    return {
        "gradient": ev.gradient,
        "amplitude": amplitude,
        "eff_error": (model_eff - true_eff) / true_eff,
        "cpu": cpu,
        "ridge": model.connection_.ridge_,
        "bins": model.connection_.phase_bins_.size,
        "order": model.connection_.smoothing_order_,
        "rms_xi": float(np.sqrt(np.mean((pred - xi) ** 2))),
    }


NOISE = dict(samples_per_cycle=30, shape_noise=0.03, pose_noise=(0.003, 0.003, 0.03))
NOISE_FITS = (  # (recording of the training trial, fit label, LocalModel options)
    ("clean", "default (auto: no noise shown)", {}),
    ("tracked", "least squares (shape_noise=None)", {"shape_noise": None}),
    ("tracked", "default (auto: noise estimated)", {}),
    ("tracked", "known noise (shape_noise=0.03)", {"shape_noise": 0.03}),
    ("pose noise only", "default (auto)", {}),
)


def noise_run(cycles: int, seed: int, recording: str, model_options: dict) -> dict:
    """3-link optimum at 30 samples per cycle, two trials: the model is fitted on trial 0 of `recording`
    ("clean": no tracking noise; "tracked": NOISE; "pose noise only": NOISE's pose noise, noise-free
    shapes) and predicts the body velocity of trial 1 from its recorded shapes (the clean recording's for
    "clean", else the tracked recording's); the error is against trial 1's noise-free body velocity (the
    same seed without tracking noise). The floor: the swimmer's own connection A(r) r_dot on the same
    recorded inputs, against the same truth."""
    popt, _ = cached_true_optimum(3, STARTS[3])
    par0, _ = parse_gait_spec(STARTS[3], 2)
    gait, swimmer = Gait(par0, popt), Swimmer(3)
    clean = simulate(swimmer, gait, cycles, seed=seed, trials=2, samples_per_cycle=30)
    tracked = simulate(swimmer, gait, cycles, seed=seed, trials=2, **NOISE) if recording != "clean" else clean
    source = {"clean": clean, "tracked": tracked}.get(recording)
    if source is None:
        source = simulate(swimmer, gait, cycles, seed=seed, trials=2, **{**NOISE, "shape_noise": 0.0})
    train = validate(source, source.attrs["gaitlab"]).trials()[0]
    test = validate(tracked, tracked.attrs["gaitlab"]).trials()[1]
    truth = validate(clean, clean.attrs["gaitlab"]).trials()[1].body_velocities()
    t0 = time.process_time()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = LocalModel(cost="swimmer", **model_options).fit(train)
    cpu = time.process_time() - t0
    offset = opt.align_phase(model, par0, popt)
    ev = opt.efficiency_and_gradient(model, par0, popt, "x", SAMPLES, phase_offset=offset)
    shapes = par0.shapes(popt, ev.phi)
    amplitude = float(np.sum(ev.field * (shapes - shapes.mean(0))) * (2 * np.pi / SAMPLES))
    r, r_dot = test.shapes(), test.shape_velocities()
    pred = model.connection_.predict(model.phaser_.transform(test), r, r_dot)
    floor = np.einsum("nki,ni->nk", swimmer.connection(r), r_dot)
    level = model.tracking_noise_
    return {
        "gradient": ev.gradient,
        "amplitude": amplitude,
        "heldout_rms": float(np.sqrt(np.mean((pred - truth) ** 2))),
        "floor_rms": float(np.sqrt(np.mean((floor - truth) ** 2))),
        "sigma": None if level is None else float(np.mean(level.sigma)),
        "interval": None if level is None else (float(np.mean(level.low)), float(np.mean(level.high))),
        "corrected": model.shape_noise_ is not None,
        "cpu": cpu,
    }


def bench_noise(cycles_list: tuple, seeds: int) -> list[str]:
    lines = [
        "| cycles | recording | fit | corrected (seeds) | gradient mean/SE: rms over params | max | along "
        "amplitude | held-out body-velocity RMS error | floor: true A on the same inputs | error / floor | "
        "vs clean recording | noise estimate (rad), mean 95 % interval | CPU s per fit |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for cycles in cycles_list:
        base = None
        for label, fit, options in NOISE_FITS:
            rows = [noise_run(cycles, 2000 + s, label, options) for s in range(seeds)]
            z = _z([r["gradient"] for r in rows])
            err = float(np.mean([r["heldout_rms"] for r in rows]))
            floor = float(np.mean([r["floor_rms"] for r in rows]))
            base = err if base is None else base
            est = [r for r in rows if r["sigma"] is not None]
            noise = (
                f"{np.mean([r['sigma'] for r in est]):.4f} [{np.mean([r['interval'][0] for r in est]):.4f}, "
                f"{np.mean([r['interval'][1] for r in est]):.4f}]"
                if est
                else ""
            )
            lines.append(
                f"| {cycles} | {label} | {fit} | {sum(r['corrected'] for r in rows)}/{len(rows)} | "
                f"{np.sqrt(np.mean(z**2)):.2f} | {np.abs(z).max():.1f} | {_z([r['amplitude'] for r in rows]):+.2f} | "
                f"{err:.5f} | {floor:.5f} | {err / floor:.2f} | {err / base:.2f} | {noise} | "
                f"{np.mean([r['cpu'] for r in rows]):.2f} |"
            )
            print(lines[-1], flush=True)
    return lines


def _z(values: np.ndarray) -> np.ndarray:
    values = np.asarray(values, dtype=float)
    return values.mean(0) / (values.std(0, ddof=1) / np.sqrt(len(values)))


def summary(rows: list[dict]) -> dict:
    g = np.array([r["gradient"] for r in rows])
    z = _z(g)
    eff = np.array([r["eff_error"] for r in rows])
    return {
        "z_rms": float(np.sqrt(np.mean(z**2))),
        "z_max": float(np.abs(z).max()),
        "z_amp": float(_z([r["amplitude"] for r in rows])),
        "eff_bias": float(eff.mean()),
        "eff_se": float(eff.std(ddof=1) / np.sqrt(len(eff))),
        "cpu": float(np.mean([r["cpu"] for r in rows])),
        "ridge": sorted({r["ridge"] for r in rows}),
        "bins": rows[0]["bins"],
        "order": int(np.median([r["order"] for r in rows])),
    }


def bench_lengths(grid: dict, seeds: dict) -> list[str]:
    lines = [
        "| links | cycles | seeds | gradient mean/SE: rms over params | max | along amplitude | model eff. of fitted "
        "cycle / true - 1 (mean +- SE) | bins, Fourier order, ridge | CPU s per fit |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for links, lengths in grid.items():
        for cycles in lengths:
            rows = [run(links, cycles, 1000 + s) for s in range(seeds[links])]
            s = summary(rows)
            lines.append(
                f"| {links} | {cycles} | {len(rows)} | {s['z_rms']:.2f} | {s['z_max']:.1f} | "
                f"{s['z_amp']:+.2f} | {s['eff_bias']:+.5f} +- {s['eff_se']:.5f} | {s['bins']}, {s['order']}, "
                f"{'/'.join(f'{v:g}' for v in s['ridge'])} | {s['cpu']:.2f} |"
            )
            print(lines[-1], flush=True)
    return lines


def bench_replicates(repeats: int) -> list[str]:
    """CPU of LocalModel.fit and of 200 replicate models (one-step), 9 links, 30 cycles, per cost."""
    from gaitlab.studies.accuracy import accuracy_gait

    frame = simulate(Swimmer(9), accuracy_gait(9), 30, seed=1)
    (table,) = validate(frame, frame.attrs["gaitlab"]).trials()
    lines = [
        "| cost | LocalModel.fit CPU s (median) | 200 replicates CPU s | 40 replicate efficiency + gradient "
        "evaluations CPU s |",
        "|---|---|---|---|",
    ]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        LocalModel(cost="swimmer").fit(table)  # warm-up
        for cost in ("swimmer", "measured"):
            fit, rep, ev = [], [], []
            for _ in range(repeats):
                t0 = time.process_time()
                model = LocalModel(cost=cost).fit(table)
                t1 = time.process_time()
                reps = model.replicates(np.random.default_rng(0).poisson(1.0, (200, model.n_units_)).astype(float))
                t2 = time.process_time()
                par, p = cycle_parameterization(model.cycle_.coefficients_)
                for r in reps[:40]:
                    opt.efficiency_and_gradient(r, par, p, "x", SAMPLES, phase_offset=0.0)
                t3 = time.process_time()
                fit.append(t1 - t0), rep.append(t2 - t1), ev.append(t3 - t2)
            lines.append(f"| {cost} | {np.median(fit):.3f} | {np.median(rep):.3f} | {np.median(ev):.3f} |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer seeds and lengths")
    ap.add_argument("--write", action="store_true", help="write the section to RESULTS.md")
    ap.add_argument("--noise-only", action="store_true", help="only the measurement-noise table")
    ap.add_argument("--lengths-only", action="store_true", help="only the table over recording lengths (printed)")
    ap.add_argument("--speed", action="store_true", help="only the replicate timing (## Local model replicates)")
    args = ap.parse_args()
    if args.speed:
        publish(
            "Local model replicates",
            [
                "## Local model replicates",
                "",
                f"machine: {platform.machine()}, {os.cpu_count()} cores (shared), python {platform.python_version()}, "
                f"{time.strftime('%Y-%m-%d', time.gmtime())}; `python -m benchmarks.bench_consistency --speed`",
                "",
                "9 links, 30 cycles x 200 samples (sec. 6.3 serpenoid), process CPU time in one process (other jobs "
                "were running on the machine). Replicates: `LocalModel.replicates` (per-cycle sufficient "
                "statistics, one step of the reweighted normal equations; no refit).",
                "",
            ]
            + bench_replicates(3),
            args.write,
        )
        return
    grid = {3: (30, 120, 480), 9: (30, 120, 480)}
    seeds = {3: 10, 9: 5}
    if args.quick:
        grid, seeds = {3: (30, 120), 9: (30,)}, {3: 4, 9: 3}
    lines = [
        "## Estimator consistency",
        "",
        f"machine: {platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}, "
        f"{time.strftime('%Y-%m-%d', time.gmtime())}; `python -m benchmarks.bench_consistency`",
        "",
        "At the true optimum (`cached_true_optimum`: `pair:0,1` at 3 links, `pair:1,6` at 9 links), default "
        "process noise, 200 samples per cycle, cost hypothesis `swimmer`. Gradient: of the commanded (optimal) "
        "gait in its own parameters under the fitted model, truth 0; 'mean/SE' is its mean over seeds over the "
        "standard error of that mean, per parameter (rms and max over the parameters; pure noise gives rms "
        "about 1.1-1.3 with these few seeds) and along the gait's amplitude. Efficiency: model efficiency of "
        "the fitted cycle over the swimmer's efficiency of the same cycle.",
        "",
    ]
    if not args.noise_only:
        lines += bench_lengths(grid, seeds) + ["", NOTES_LENGTHS]
    if args.lengths_only:
        print("\n".join(lines))
        return
    lines += [
        "",
        "### Measurement (tracking) noise",
        "",
        "3-link optimum at 30 samples per cycle; 'tracked' adds white noise of 0.03 rad on the shapes and "
        "(0.003, 0.003, 0.03) on x, y, theta (`simulate(shape_noise=, pose_noise=)`), velocities then "
        "estimated from the positions; 'clean' is the same simulation without it; 'pose noise only' keeps the "
        "pose noise and drops the shape noise. Held-out error: the model of trial 0 predicting trial 1's body "
        "velocity from trial 1's recorded inputs (tracked for every row but 'clean'), against its noise-free "
        "body velocity; floor: the swimmer's own connection A(r) r_dot on the same inputs. 'corrected': seeds "
        "whose fit used the errors-in-variables correction (default shape_noise='auto').",
        "",
    ]
    lines += bench_noise((120,) if args.quick else (120, 480), 4 if args.quick else 8) + ["", NOTES_NOISE]
    publish("Estimator consistency", lines, args.write)


if __name__ == "__main__":
    main()
