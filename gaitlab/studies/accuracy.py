"""The model-accuracy experiment (paper sec. 6.3, figs. 4-5): the local model's body-velocity prediction
against the simulator's ground truth at growing noise."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from gaitlab.errors import InputError
from gaitlab.gaits import Fourier, Gait, serpenoid
from gaitlab.model import LocalModel, section61_predictions
from gaitlab.simulate import simulate
from gaitlab.swimmer import Swimmer
from gaitlab.table import validate

MAX_DISPLACEMENT_3LINK = (2.01796, 1.35339, 0.01311, 0.26382, -0.03146, -0.00363)  # a1, b1, a3, b3, a5, b5


def accuracy_gait(links: int):
    """The sec. 6.3 reference gait: the 3-link sysplotter max-displacement gait (time reversed, rotated by
    45 degrees: r = Rot [a1 cos + a3 cos 3 + a5 cos 5, -(b1 sin + b3 sin 3 + b5 sin 5)]), else serpenoid:0.6,1."""
    if links == 3:
        a1, b1, a3, b3, a5, b5 = MAX_DISPLACEMENT_3LINK
        s = np.sqrt(0.5)
        p = np.zeros((2, 11))  # per joint: a0, a1, b1, ..., a5, b5 (cos n, sin n)
        for n, a, b in ((1, a1, b1), (3, a3, b3), (5, a5, b5)):
            p[:, 2 * n - 1] = s * a
            p[0, 2 * n], p[1, 2 * n] = s * b, -s * b
        return Gait(Fourier(2, 5), p.ravel())
    return Gait(*serpenoid(links - 1, 0.6, 1.0))


def accuracy_experiment(
    links: Sequence[int] = (3, 9),
    noise_levels: Sequence[float] = (0.5, 1.0, 2.0, 4.0),
    trials: int = 5,
    cycles: int = 30,
    seed: int = 0,
    samples_per_cycle: int = 200,
) -> dict:
    """Model accuracy against noise (sec. 6.3, fig. 5): per link count and noise multiplier of eta, `trials`
    independent runs; each fits a LocalModel on one simulated trial and measures the RMS error of the x body
    velocity against the ground truth (eq. 15) on a second, held-out trial, for the data-driven (eq. 12),
    analytic (eq. 16) and template (eq. 17) predictions. Returns {"links": {"3": {"noise": [...], "rms":
    {"data_driven": [...], "analytic": [...], "template": [...]}, "rms_std": {...}, "failures": [...]}}, ...}."""
    kinds = ("data_driven", "analytic", "template")
    out: dict = {
        "links": {},
        "settings": {
            "trials": int(trials),
            "cycles": int(cycles),
            "seed": int(seed),
            "samples_per_cycle": int(samples_per_cycle),
            "component": "x",
            "truth": "eq. 15 on a held-out trial",
        },
    }
    for n_links in links:
        swimmer, gait = Swimmer(int(n_links)), accuracy_gait(int(n_links))
        rms: dict[str, list[float]] = {k: [] for k in kinds}
        rms_std: dict[str, list[float]] = {k: [] for k in kinds}
        all_failures: list[list[str]] = []
        for i_noise, noise in enumerate(noise_levels):
            errors: list[list[float]] = []
            failures: list[str] = []
            for trial in range(int(trials)):
                run_seed = int(np.random.SeedSequence([int(seed), int(n_links), i_noise, trial]).generate_state(1)[0])
                df = simulate(
                    swimmer,
                    gait,
                    cycles,
                    seed=run_seed,
                    noise_scale=float(noise),
                    trials=2,
                    samples_per_cycle=samples_per_cycle,
                )
                train, test = validate(df, df.attrs.get("gaitlab")).trials()
                try:
                    model = LocalModel(cost="swimmer").fit(train)
                except InputError as exc:
                    failures.append(str(exc))
                    continue
                pred = section61_predictions(model, test, swimmer)
                truth = pred["ground_truth"][:, 0]
                errors.append([np.sqrt(np.mean((pred[k][:, 0] - truth) ** 2)) for k in kinds])
            table = np.array(errors).reshape(-1, len(kinds))
            for j, k in enumerate(kinds):
                rms[k].append(float(table[:, j].mean()) if table.size else float("nan"))
                rms_std[k].append(float(table[:, j].std()) if table.size else float("nan"))
            all_failures.append(failures)
        out["links"][str(n_links)] = {
            "noise": [float(v) for v in noise_levels],
            "rms": rms,
            "rms_std": rms_std,
            "failures": all_failures,
        }
    return out
