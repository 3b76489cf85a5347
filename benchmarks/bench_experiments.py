"""Benchmark of gaitlab.studies.experiments and gaitlab.studies.baselines: the baselines' gain sweep, the wall
time of one small study on local processes and on a 2-worker dask.distributed LocalCluster, and the tables of
the paper's studies (baselines, fig. 7, fig. 9) from study directories written by ``gaitlab experiment``.

    python -m benchmarks.bench_experiments tune                    # baselines' gains (seeds 100, 101)
    python -m benchmarks.bench_experiments walltime                # local:2 vs dask://, same small study
    python -m benchmarks.bench_experiments report --studies DIR    # tables from DIR/{baselines,three-link,fig7,...}
    python -m benchmarks.bench_experiments --write ...             # also replace RESULTS.md ## Experiments

The long studies themselves run through the CLI (resumable), e.g.
``gaitlab experiment initial-gaits --executor local:2 -o DIR/fig7``; ``report`` reads their ``runs.jsonl``,
so a study still running (or stopped) is tabulated over the runs it has finished.
"""

from __future__ import annotations

import argparse
import datetime
import itertools
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from gaitlab.studies import experiments
from gaitlab.studies.baselines import DEFAULTS, METHODS, run_baseline, search_space

HERE = Path(__file__).parent
STATE = HERE / "experiments_state.json"  # the measured parts the RESULTS section is assembled from

#: The baselines' gain grid; every point is run at 9 links from pair:1,6, 30 trials x 30 cycles, on seeds that
#: the studies do not use. The studies' defaults (baselines.DEFAULTS) are the best mean final efficiency here.
#: (A first pass over sigma0 0.05..1 and a x c = 0.5..50 x 0.05..0.2 put the best of cma and of both SPSAs on
#: the grid's edge, so it was extended there: sigma0 0.02; c 0.5 with a 5 and 20.)
GRID = {
    "cma": [{"sigma0": s} for s in (0.02, 0.05, 0.2, 0.5, 1.0)],
    "cma-fourier": [{"sigma0": s} for s in (0.05, 0.2, 0.5, 1.0)],
    "spsa": [{"a": a, "c": c} for a, c in itertools.product((0.5, 5.0, 50.0), (0.05, 0.2))]
    + [{"a": a, "c": 0.5} for a in (5.0, 20.0)],
    "spsa-fourier": [{"a": a, "c": c} for a, c in itertools.product((0.5, 5.0, 50.0), (0.05, 0.2))]
    + [{"a": a, "c": 0.5} for a in (5.0, 20.0)],
}
TUNE_SEEDS = (100, 101)


def _machine() -> str:
    return f"{platform.node()}, {os.cpu_count()} cores, Python {platform.python_version()}"


def _tune_one(args: tuple[str, dict[str, float], int]) -> tuple[str, dict[str, float], int, float]:
    method, gains, seed = args
    result = run_baseline(method, 9, "pair:1,6", 30, experiments.PAPER_CYCLES, seed, **gains)
    table = experiments._iteration_table(9, result)
    return method, gains, seed, float(table["efficiency"][-1])


def tune(executor: str = "local:1", previous: dict[str, Any] | None = None) -> dict[str, Any]:
    """Mean final true efficiency of every grid point over TUNE_SEEDS; the best per method. Grid points
    already measured in ``previous`` (an earlier tune()) are kept, not run again."""
    rows = [r for r in (previous or {}).get("rows", []) if r["gains"] in GRID[r["method"]]]
    known = {(r["method"], json.dumps(r["gains"], sort_keys=True)) for r in rows}
    jobs = [
        (m, g, s)
        for m in METHODS
        for g in GRID[m]
        for s in TUNE_SEEDS
        if (m, json.dumps(g, sort_keys=True)) not in known
    ]
    started = time.perf_counter()
    with experiments.make_executor(executor) as pool:
        out = list(pool.map(_tune_one, jobs))
    scores: dict[tuple[str, str], list[float]] = {}
    for method, gains, _, value in out:
        scores.setdefault((method, json.dumps(gains, sort_keys=True)), []).append(value)
    rows += [{"method": m, "gains": json.loads(g), "efficiency": float(np.mean(v))} for (m, g), v in scores.items()]
    rows.sort(key=lambda r: (METHODS.index(r["method"]), sorted(r["gains"].items())))
    best = {m: max((r for r in rows if r["method"] == m), key=lambda r: r["efficiency"])["gains"] for m in METHODS}
    seconds = time.perf_counter() - started + (previous or {}).get("seconds", 0.0)
    return {"rows": rows, "best": best, "seconds": seconds, "seeds": list(TUNE_SEEDS)}


def tune_table(tuned: dict[str, Any]) -> str:
    lines = [
        "| method | gains | mean final true efficiency (seeds " + ", ".join(map(str, tuned["seeds"])) + ") | chosen |",
        "|---|---|---|---|",
    ]
    for row in tuned["rows"]:
        gains = ", ".join(f"{k} = {v:g}" for k, v in row["gains"].items())
        chosen = "yes" if row["gains"] == DEFAULTS[row["method"]] else ""
        lines.append(f"| {row['method']} | {gains} | {row['efficiency']:.4f} | {chosen} |")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------- wall time
WALL_STUDY = "three-link"
WALL_RUNS, WALL_ITERATIONS = 6, 10


def walltime(repeats: int = 3) -> dict[str, Any]:
    """The same small study (3 links, 6 runs x 10 trials x 30 cycles) on local:2 and on a 2-worker dask
    LocalCluster started here (its start-up is timed apart), alternately ``repeats`` times into fresh
    directories (the machine is shared: the spread across repeats is the noise)."""
    import tempfile

    from distributed import LocalCluster

    specs = experiments.study_specs(WALL_STUDY, runs=WALL_RUNS, iterations=WALL_ITERATIONS)
    timings: dict[str, Any] = {
        "runs": len(specs),
        "iterations": WALL_ITERATIONS,
        "links": specs[0].links,
        "local:2": [],
        "dask": [],
        "run_seconds_local": [],
        "run_seconds_dask": [],
    }
    identical = True
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
            timings["dask_startup"] = time.perf_counter() - t
            address = cluster.scheduler_address.removeprefix("tcp://")
            for rep in range(repeats):
                t = time.perf_counter()
                local = experiments.run_specs(specs, Path(tmp) / f"local{rep}", executor="local:2")
                timings["local:2"].append(time.perf_counter() - t)
                t = time.perf_counter()
                remote = experiments.run_specs(specs, Path(tmp) / f"dask{rep}", executor=f"dask://{address}")
                timings["dask"].append(time.perf_counter() - t)
                timings["run_seconds_local"].append(sum(r["wall_seconds"] for r in local))
                timings["run_seconds_dask"].append(sum(r["wall_seconds"] for r in remote))
                identical &= all(
                    a["cost"] == b["cost"] and a["final_params"] == b["final_params"]
                    for a, b in zip(local, remote, strict=True)
                )
        t = time.perf_counter()
        experiments.run_specs(specs[:1], Path(tmp) / "serial", executor="local:1")
        timings["one_run_serial"] = time.perf_counter() - t
    timings["identical"] = identical
    return timings


def walltime_table(w: dict[str, Any]) -> str:
    def cell(values: list[float]) -> str:
        return f"{min(values):.1f} s (all: {', '.join(f'{v:.1f}' for v in values)})"

    return "\n".join(
        [
            f"Study: `{WALL_STUDY}`, {w['links']} links, {w['runs']} runs x {w['iterations']} trials x 30 cycles, "
            f"2 workers each, {len(w['dask'])} alternating repeats (results identical across executors: "
            + ("yes" if w["identical"] else "**no**")
            + ").",
            "",
            "| executor | study wall time (best, all repeats) | sum of per-run wall times (best) "
            "| runs / minute (best) |",
            "|---|---|---|---|",
            f"| `local:2` (process pool, started per study) | {cell(w['local:2'])} "
            f"| {min(w['run_seconds_local']):.1f} s | {60 * w['runs'] / min(w['local:2']):.1f} |",
            f"| `dask://` 2-worker LocalCluster (started once, {w['dask_startup']:.1f} s) | {cell(w['dask'])} | "
            f"{min(w['run_seconds_dask']):.1f} s | {60 * w['runs'] / min(w['dask']):.1f} |",
            f"| one run alone (`local:1`, incl. pool start) | {w['one_run_serial']:.1f} s | | |",
        ]
    )


# ---------------------------------------------------------------------------------------------- study tables
def _load(directory: Path) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    log = directory / "runs.jsonl"
    runs = [json.loads(line) for line in log.read_text().splitlines() if line.endswith("}")] if log.exists() else []
    optima_path = directory / "optima.json"
    optima = json.loads(optima_path.read_text()) if optima_path.exists() else {}
    return runs, optima


def _optimum(optima: dict[str, Any], spec: dict[str, Any]) -> float:
    key = f"{spec['links']}/{spec['start']}"
    if key not in optima:
        optima[key] = experiments._ceiling(spec["links"], spec["start"])
    return float(optima[key]["efficiency"])


def _ms(values: np.ndarray, digits: int = 3) -> str:
    values = np.asarray(values, dtype=float)
    if values.size == 1:
        return f"{values[0]:.{digits}f}"
    return f"{values.mean():.{digits}f} +- {values.std(ddof=1):.{digits}f}"


def trials_to(share: np.ndarray, level: float = 0.9) -> tuple[str, list[int | None]]:
    """Per run (rows of efficiency as a share of an optimum, entry k after k trials) the first k reaching
    ``level``, None if never; and a cell "mean (runs that reached it / runs)"."""
    reached = [int(np.argmax(row >= level)) if (row >= level).any() else None for row in share]
    hit = [k for k in reached if k is not None]
    cell = (
        f"{np.mean(hit):.1f} ({len(hit)}/{len(reached)} runs)"
        if hit
        else f"never in {share.shape[1] - 1} (0/{len(reached)})"
    )
    return cell, reached


def fourier_ceiling(links: int, start: str) -> float:
    """The true-model optimum within the Fourier baselines' own search space, from the same start
    (optimize.true_optimum in that parameterization): what the space allows, apart from the search."""
    from gaitlab.efficiency import true_optimum
    from gaitlab.swimmer import Swimmer

    parameterization, p0 = search_space("cma-fourier", links - 1, start)
    return true_optimum(Swimmer(links), parameterization, p0)[1]


def baselines_table(directory: Path) -> tuple[str, dict[str, Any]]:
    runs, optima = _load(directory)
    runs = [r for r in runs if "error" not in r]
    if not runs:
        return f"(no finished runs in {directory})", {}
    gamma_star = _optimum(optima, runs[0]["spec"])
    label = {id(r): experiments.RunSpec(**r["spec"]).label for r in runs}
    order = ("gaitlab", "gaitlab (measured cost)", *METHODS)
    methods = [m for m in order if any(label[id(r)] == m for r in runs)]
    checkpoints = [5, 10, 20, 30]
    eff = {m: np.array([r["efficiency"] for r in runs if label[id(r)] == m]) for m in methods}
    ours = {n: eff["gaitlab"][:, n].mean() if "gaitlab" in eff else float("nan") for n in (10, 30)}
    lines = [
        f"{runs[0]['spec']['links']} links from `{runs[0]['spec']['start']}`, true-model optimum efficiency "
        f"{gamma_star:.4f} (COT {1 / gamma_star:.2f}). Efficiency is the noise-free efficiency of the gait each "
        "method recommends after n trials (mean +- sd over seeds).",
        "",
        "| method | runs | "
        + " | ".join(f"after {n} trials" for n in checkpoints)
        + " | final / optimum | ours / theirs after 10 / 30 trials | trials to 90 % of optimum | s per trial |",
        "|---|---|" + "---|" * len(checkpoints) + "---|---|---|---|",
    ]
    stats: dict[str, Any] = {"optimum": gamma_star}
    for m in methods:
        e = eff[m]
        to90, reached = trials_to(e / gamma_star)
        per_trial = np.mean([np.mean(r["trial_seconds"]) for r in runs if label[id(r)] == m and r.get("trial_seconds")])
        ratio = "" if m == "gaitlab" else f"{ours[10] / e[:, 10].mean():.1f}x / {ours[30] / e[:, 30].mean():.1f}x"
        cols = [_ms(e[:, min(n, e.shape[1] - 1)], 4) for n in checkpoints]
        lines.append(
            f"| {m} | {len(e)} | "
            + " | ".join(cols)
            + f" | {e[:, -1].mean() / gamma_star:.2f} | {ratio} | {to90} | {per_trial:.2f} |"
        )
        stats[m] = {"final": float(e[:, -1].mean()), "to90": reached}
    if any(m.endswith("-fourier") for m in methods):
        spec = runs[0]["spec"]
        ceiling = fourier_ceiling(spec["links"], spec["start"])
        lines += [
            "",
            f"The first-order Fourier space's own true-model optimum from `{spec['start']}`: efficiency "
            f"{ceiling:.4f} ({ceiling / gamma_star:.3f} of the optimum above); the Fourier baselines end at "
            + " and ".join(f"{eff[m][:, -1].mean() / ceiling:.2f} ({m})" for m in methods if m.endswith("-fourier"))
            + " of it.",
        ]
        stats["fourier_ceiling"] = ceiling
    return "\n".join(lines), stats


def three_link_table(directory: Path) -> tuple[str, dict[str, Any]]:
    """Per start of the ``three-link`` study: efficiency reached against trials, as a share of the best
    true-model optimum over the starts (a start's own local search can end on a poorer optimum, shown
    beside it), and the trials each run needs to reach 90 % of the best."""
    runs, optima = _load(directory)
    runs = [r for r in runs if "error" not in r]
    if not runs:
        return f"(no finished runs in {directory})", {}
    starts = sorted({r["spec"]["start"] for r in runs})
    local = {start: _optimum(optima, next(r["spec"] for r in runs if r["spec"]["start"] == start)) for start in starts}
    best = max(local.values())
    checkpoints = [1, 5, 10, 30]
    lines = [
        f"{len(runs)} runs; 3 links (EllipseBumps, 66 parameters), 30 trials x 30 cycles, step rule `trust`. "
        f"Efficiency of the commanded gait as a share of the best true-model optimum over the starts "
        f'(efficiency {best:.4f}, COT {1 / best:.2f}), mean +- sd over runs; "local optimum" is the COT where '
        "the true-model search from that start ends.",
        "",
        "| start | runs | local optimum COT | "
        + " | ".join(f"after {n} trial{'s' * (n > 1)}" for n in checkpoints)
        + " | final COT | trials to 90 % of the best |",
        "|---|---|---|" + "---|" * len(checkpoints) + "---|---|",
    ]
    stats: dict[str, Any] = {"best": best}
    for start in starts:
        members = [r for r in runs if r["spec"]["start"] == start]
        share = np.array([r["efficiency"] for r in members]) / best
        to90, reached = trials_to(share)
        lines.append(
            f"| `{start}` | {len(members)} | {1 / local[start]:.2f} | "
            + " | ".join(_ms(share[:, min(n, share.shape[1] - 1)], 3) for n in checkpoints)
            + f" | {_ms(1 / (share[:, -1] * best), 2)} | {to90} |"
        )
        stats[start] = {"final_share": float(share[:, -1].mean()), "to90": reached}
    return "\n".join(lines), stats


def fig7_table(directory: Path) -> tuple[str, dict[str, Any]]:
    runs, optima = _load(directory)
    failed = [r for r in runs if "error" in r]
    runs = [r for r in runs if "error" not in r]
    if not runs:
        return f"(no finished runs in {directory})", {}
    eff = np.array([r["efficiency"] for r in runs])
    cost = np.array([r["cost"] for r in runs])
    disp = np.array([r["displacement"] for r in runs])
    star = np.array([_optimum(optima, r["spec"]) for r in runs])
    final_cot = 1 / eff[:, -1]
    starts = sorted({r["spec"]["start"] for r in runs})
    ratio = final_cot * star  # COT / optimum COT
    lines = [
        f"{len(runs)} of 84 runs finished ({len(starts)} of the 28 starts"
        + (f", {len(failed)} failed" if failed else "")
        + "); 9 links, 30 trials x 30 cycles, step rule `trust`. COT of a run = 1 / its noise-free efficiency; "
        '"optimum" is the true-model optimum from that run\'s start (optima.json).',
        "",
        "| quantity | ours | paper (fig. 7) |",
        "|---|---|---|",
        f"| COT after 1 trial (mean over runs of COT) | {np.mean(1 / np.clip(eff[:, 1], 1e-12, None)):.1f}"
        f" (COT of the mean gait point {cost[:, 1].mean() / disp[:, 1].mean():.1f}) | 36.9 |",
        f"| COT after 10 trials | {_ms(1 / eff[:, 10], 2)} | |",
        f"| COT after 20 trials | {_ms(1 / eff[:, 20], 2)} | |",
        f"| final COT (after 30 trials) | {_ms(final_cot, 2)} | 7.0 +- 0.7 |",
        f"| final COT, worst run | {final_cot.max():.2f} | |",
        f"| true-model optimum COT over the starts | {np.min(1 / star):.2f} .. {np.max(1 / star):.2f} | |",
        f"| final COT / optimum COT | {_ms(ratio, 3)} (max {ratio.max():.3f}) | |",
        f"| runs within 20 % of their optimum | {int((ratio <= 1.2).sum())} / {len(runs)} | |",
        f"| final cost, displacement (means) | {cost[:, -1].mean():.3f}, {disp[:, -1].mean():.4f} | |",
        f"| wall time per run (mean, 2 workers busy) | {np.mean([r['wall_seconds'] for r in runs]):.0f} s | |",
    ]
    return "\n".join(lines), {"runs": len(runs), "final_cot": float(final_cot.mean()), "ratio": float(ratio.mean())}


def fig9_table(directory: Path) -> tuple[str, dict[str, Any]]:
    runs, optima = _load(directory)
    failed = [r for r in runs if "error" in r]
    runs = [r for r in runs if "error" not in r]
    if not runs:
        return f"(no finished runs in {directory})", {}
    star = _optimum(optima, runs[0]["spec"])
    levels = sorted({r["spec"]["noise_scale"] for r in runs})
    lines = [
        f"{len(runs)} of the paper's 4 x 48 runs"
        + (f" ({len(failed)} failed)" if failed else "")
        + "; 9 links from `pair:1,6`, 60 trials x 30 cycles. True-model optimum "
        f"from this start: COT {1 / star:.2f}. Paper: final COT 7.3 +- 0.4 over all levels, mean 6.9 (low noise) "
        "to 7.7 (high noise), higher noise moving to larger, costlier gaits.",
        "",
        "| noise x | runs | final COT | COT / optimum | final cost | final displacement | COT after 30 trials |",
        "|---|---|---|---|---|---|---|",
    ]
    stats: dict[str, Any] = {}
    for level in levels:
        members = [r for r in runs if r["spec"]["noise_scale"] == level]
        eff = np.array([r["efficiency"] for r in members])
        cost = np.array([r["cost"][-1] for r in members])
        disp = np.array([r["displacement"][-1] for r in members])
        cot = 1 / eff[:, -1]
        lines.append(
            f"| {level:g} | {len(members)} | {_ms(cot, 2)} | {_ms(cot * star, 3)} | {_ms(cost, 3)} | "
            f"{_ms(disp, 4)} | {_ms(1 / eff[:, min(30, eff.shape[1] - 1)], 2)} |"
        )
        stats[str(level)] = {"cot": float(cot.mean()), "cost": float(cost.mean()), "displacement": float(disp.mean())}
    all_cot = 1 / np.array([r["efficiency"][-1] for r in runs])
    lines += ["", f"All levels: final COT {_ms(all_cot, 2)} (paper 7.3 +- 0.4)."]
    if len(levels) > 1 and len(runs) > 3:
        noise = np.array([r["spec"]["noise_scale"] for r in runs])
        trends = []
        for name, values in (
            ("cost", [r["cost"][-1] for r in runs]),
            ("displacement", [r["displacement"][-1] for r in runs]),
            ("COT", all_cot),
        ):
            (slope, _), cov = np.polyfit(
                noise, np.asarray(values, dtype=float), 1, cov="unscaled" if len(runs) < 5 else True
            )
            trends.append(f"{name} {slope:+.4f} +- {np.sqrt(cov[0, 0]):.4f}")
        lines.append(
            "Linear trend of the final gait per unit of noise multiplier (least squares over runs, +- SE): "
            + "; ".join(trends)
            + "."
        )
    return "\n".join(lines), stats


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("parts", nargs="*", choices=["tune", "walltime", "report"], default=[])
    parser.add_argument(
        "--studies", type=Path, help="directory holding baselines/, baselines3/, three-link/, fig7/, fig9/"
    )
    parser.add_argument("--executor", default="local:1", help="executor of the gain sweep")
    parser.add_argument("--write", action="store_true", help="replace RESULTS.md ## Experiments")
    args = parser.parse_args(argv)
    state = json.loads(STATE.read_text()) if STATE.exists() else {}
    if "tune" in args.parts:
        state["tune"] = tune(args.executor, state.get("tune"))
        print(tune_table(state["tune"]))
        print("best:", state["tune"]["best"])
    if "walltime" in args.parts:
        state["walltime"] = walltime()
        print(walltime_table(state["walltime"]))
    if "report" in args.parts:
        if args.studies is None:
            parser.error("report needs --studies DIR")
        tables = {}
        for name, fn in (
            ("baselines", baselines_table),
            ("baselines3", baselines_table),
            ("three-link", three_link_table),
            ("fig7", fig7_table),
            ("fig9", fig9_table),
        ):
            if (args.studies / name).exists():
                tables[name] = fn(args.studies / name)[0]
                print(f"== {name}\n{tables[name]}\n")
        state["tables"] = tables
        state["date"] = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
        state["machine"] = _machine()
    STATE.write_text(json.dumps(state, indent=1))
    if args.write:
        from benchmarks.results import write_section

        write_section("Experiments", (HERE / "experiments_section.md").read_text().format(**_fill(state)))
    return 0


def _fill(state: dict[str, Any]) -> dict[str, str]:
    tables = state.get("tables", {})
    missing = "(not measured)"
    return {
        "date": state.get("date", missing),
        "machine": state.get("machine", _machine()),
        "tune": tune_table(state["tune"]) if "tune" in state else missing,
        "walltime": walltime_table(state["walltime"]) if "walltime" in state else missing,
        **{
            name.replace("-", "_"): tables.get(name, missing)
            for name in ("baselines", "baselines3", "three-link", "fig7", "fig9")
        },
    }


if __name__ == "__main__":
    sys.exit(main())
