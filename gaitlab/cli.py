"""The ``gaitlab`` command: simulate, evaluate, fit, score, optimize, experiment, serve, remote, demo.

Every sub-command prints a short human summary, or JSON with ``--json``. Bad input (gaitlab.errors.InputError,
or a file that cannot be opened) exits with status 2 and one line on standard error that names what is wrong;
anything else is a bug and ends with its traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from gaitlab.constants import NOISE_FREE_SAMPLES, TWO_PI, cost_of_transport
from gaitlab.defaults import DEFAULTS
from gaitlab.errors import InputError
from gaitlab.studies.experiments import STUDIES

EXAMPLES = {
    "simulate": "gaitlab simulate --links 3 --gait circle:1 --cycles 30 --seed 1 -o swim.parquet",
    "evaluate": "gaitlab evaluate --links 9 --gait serpenoid:0.6,1 --json",
    "fit": "gaitlab fit datasets/celegans_N2_brown2013_eigenworms.parquet --channels 0,1 --record worm.rrd",
    "score": "gaitlab score swim.parquet --cost measured --json",
    "optimize": "gaitlab optimize --links 9 --start pair:1,6 --iterations 30 --cycles 30 --seed 0 --json run.json",
    "experiment": "gaitlab experiment accuracy --links 3 9 --noise 0.5 1 2 4 --trials 20 -o out/accuracy",
    "serve": 'GAITLAB_API_KEYS="$(openssl rand -hex 24)" gaitlab serve --host 0.0.0.0 --port 8000 --data-dir /data',
    "demo": "gaitlab demo --out out/demo",
    "remote": 'GAITLAB_API_KEY=... gaitlab remote analyze "$(gaitlab remote upload swim.parquet)" --cost swimmer',
}


def _emit(payload: dict[str, Any], as_json: bool, human: Callable[[dict[str, Any]], str]) -> None:
    if as_json:
        print(json.dumps(payload, indent=2, default=_json_default))
    else:
        print(human(payload))


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serializable: {type(value).__name__}")


def _progress(total: int, description: str):
    """A tqdm bar on a terminal, nothing otherwise."""
    from tqdm import tqdm

    return tqdm(total=total, desc=description, disable=not sys.stderr.isatty(), leave=False)


def _summarize_warnings(caught: list[warnings.WarningMessage], reported: frozenset[str] = frozenset()) -> None:
    """One line per kind of library warning (the first message of each), not one per refit or trial; those
    the command's own output already lists (`reported`) are left out."""
    kinds: dict[str, list[str]] = {}
    for w in caught:
        if str(w.message) in reported:
            continue
        kinds.setdefault(str(w.message).split(":")[0], []).append(str(w.message))
    for messages in kinds.values():
        more = f" (and {len(messages) - 1} similar)" if len(messages) > 1 else ""
        print(f"warning: {messages[0]}{more}", file=sys.stderr)


def _write_json(path: str | Path, payload: dict[str, Any]) -> None:
    from gaitlab.io import atomic_write_text

    atomic_write_text(Path(path), json.dumps(payload, indent=2, default=_json_default))


# ---------------------------------------------------------------------------------------------- simulate
def _three_floats(text: str) -> tuple[float, float, float]:
    """--pose-noise 'X,Y,THETA' as three floats (ValueError naming the flag otherwise)."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3:
        raise InputError(f"--pose-noise: expected three numbers X,Y,THETA (e.g. 0.003,0.003,0.03), got {text!r}")
    return values


def _cmd_simulate(args: argparse.Namespace) -> int:
    from gaitlab.gaits import Gait, parse_gait_spec
    from gaitlab.simulate import simulate
    from gaitlab.swimmer import Swimmer
    from gaitlab.table import describe, from_frame, write_table

    swimmer = Swimmer(args.links, drag_ratio=args.drag_ratio, frame=args.frame)
    parameterization, params = parse_gait_spec(args.gait, swimmer.dim)
    frame = simulate(
        swimmer,
        Gait(parameterization, params),
        cycles=args.cycles,
        seed=args.seed,
        noise_scale=args.noise_scale,
        samples_per_cycle=args.samples_per_cycle,
        trials=args.trials,
        shape_noise=args.shape_noise,
        pose_noise=_three_floats(args.pose_noise),
        departures=_departures(args),
    )
    table = from_frame(frame)
    write_table(table, args.output)
    summary = {"output": str(args.output), **describe(table)}
    _emit(summary, args.json, lambda s: "\n".join(f"{k:>14}: {v}" for k, v in s.items()))
    return 0


def _departures(args: argparse.Namespace) -> Any:
    from gaitlab.bodies import Departures

    return Departures(**{name: getattr(args, name) for name in Departures.__dataclass_fields__ if hasattr(args, name)})


# ---------------------------------------------------------------------------------------------- evaluate
def _cmd_evaluate(args: argparse.Namespace) -> int:
    from gaitlab.bodies import Body
    from gaitlab.gaits import parse_gait_spec
    from gaitlab.swimmer import Swimmer

    swimmer = Swimmer(args.links, drag_ratio=args.drag_ratio, frame=args.frame)
    departures = _departures(args)
    body = swimmer if departures.body_is_ideal else Body(swimmer, departures, negative_work=args.negative_work)
    parameterization, params = parse_gait_spec(args.gait, swimmer.dim)
    phi = np.linspace(0.0, TWO_PI, args.samples + 1)
    result = body.evaluate_cycle(parameterization.shapes(np.asarray(params), phi))
    displacement = np.asarray(result.displacement)
    efficiency = float(result.efficiency)
    payload = {
        "links": args.links,
        "gait": args.gait,
        "displacement": {"x": displacement[0], "y": displacement[1], "theta": displacement[2]},
        "cost": float(result.cost),
        "efficiency": efficiency,
        "cot": _json_cost_of_transport(efficiency),
    }
    if isinstance(body, Body):
        payload["body"] = body.to_dict()

    def human(p: dict[str, Any]) -> str:
        d = p["displacement"]
        cot = "inf (no net forward motion)" if p["cot"] is None else f"{p['cot']:.4g}"
        return (
            f"displacement per cycle: x={d['x']:.6g} y={d['y']:.6g} theta={d['theta']:.6g} (body lengths, rad)\n"
            f"cost per cycle:         {p['cost']:.6g}\n"
            f"efficiency:             {p['efficiency']:.6g} body lengths per unit cost\n"
            f"cost of transport:      {cot}"
        )

    _emit(payload, args.json, human)
    return 0


def _json_cost_of_transport(gamma: float) -> float | None:
    """gaitlab.constants.cost_of_transport as JSON: None (null) where the gait makes no net progress."""
    cot = cost_of_transport(gamma)
    return cot if np.isfinite(cot) else None


# ---------------------------------------------------------------------------------------------- fit
def _cmd_fit(args: argparse.Namespace) -> int:
    from gaitlab.analysis import fit_summary
    from gaitlab.table import read_table

    table = read_table(args.table)
    summary = fit_summary(
        table,
        cost=args.cost,
        record=args.record,
        channels=args.channels,
        power_exponent=args.power_exponent,
        body_lag=args.body_lag,
    ).to_dict()

    def human(s: dict[str, Any]) -> str:
        phase = s["phase"]
        lines = [
            f"table:            {args.table} ({s['table']['rows']} rows, {s['table']['trials']} trial(s), "
            f"d={s['table']['dim']})",
            f"cycles:           {phase['cycles']:.1f}  "
            f"(per trial: {', '.join(f'{c:.1f}' for c in phase['cycles_per_trial'])})",
            f"period:           {phase['period']:.4g} s",
            f"phase-rate CV:    {phase['rate_cv']:.3f}",
            f"reversals/pauses: {phase['reversal_fraction']:.1%} / {phase['pause_fraction']:.1%} of samples",
            f"cycle order:      {s['cycle']['order']}   residual RMS: {s['cycle']['residual_rms']:.4g}",
        ]
        lines += [f"warning:          {w}" for w in s["warnings"]]
        model = s.get("model")
        if model is None:
            lines.append(f"connection:       not fitted: {s['model_skipped']}")
        else:
            lines.append("held-out R^2      data-driven   template")
            for comp in ("x", "y", "theta"):
                lines.append(
                    f"  xi_{comp:<6}        {model['r2_heldout']['data_driven'][comp]:>8.3f}   "
                    f"{model['r2_heldout']['template'][comp]:>8.3f}"
                )
            if model.get("metric_r2_heldout") is not None:
                lines.append(f"metric R^2 (held-out): {model['metric_r2_heldout']:.3f}")
            exponent = model["cost"].get("power_exponent") if isinstance(model.get("cost"), dict) else None
            if exponent:
                lines.append(f"power exponent:   {_exponent_text(exponent)}")
            lag = model.get("body_lag") or {}
            if lag.get("rule", "off") != "off":
                lines.append(f"body lag:         {_lag_text(lag)}")
        if args.record:
            lines.append(f"recording:        {args.record}")
        return "\n".join(lines)

    _emit(summary, args.json, human)
    return 0


def _lag_text(lag: dict) -> str:
    """A LagEstimate.to_dict in words: the time constant used and, when fitted, the estimate and interval."""
    if lag["estimate"] is None:
        return f"tau = {lag['cycles']:g} cycle ({lag['rule']})"
    interval = lag["interval_95"]
    spread = f", 95% interval [{interval[0]:.4f}, {interval[1]:.4f}]" if interval is not None else ""
    return f"tau = {lag['cycles']:.4f} cycle ({lag['rule']}; estimate {lag['estimate']:.4f}{spread})"


def _exponent_text(exponent: dict) -> str:
    if not exponent.get("fitted"):
        return f"k = {exponent['value']:g} (named; cost integral P^(1/k) dt)"
    lo, hi = exponent["interval"]
    return (
        f"k = {exponent['value']:.3f}  {100 * exponent['level']:.0f}% interval [{lo:.3f}, {hi:.3f}] "
        "(fitted; cost integral P^(1/k) dt)"
    )


# ---------------------------------------------------------------------------------------------- score
def _direction_list(text: str) -> list[str]:
    from gaitlab.score import NAMED_DIRECTIONS

    names = [t.strip() for t in text.split(",") if t.strip()]
    bad = [n for n in names if n.lower().replace("_", "").replace("-", "") not in NAMED_DIRECTIONS]
    if not names or bad:
        raise argparse.ArgumentTypeError(f"directions must be among {', '.join(NAMED_DIRECTIONS)}; got {text!r}")
    return names


def _cmd_score(args: argparse.Namespace) -> int:
    from gaitlab.score import score_gait
    from gaitlab.table import read_table

    table = read_table(args.table)
    if not (table.has_pose or table.has_body_velocities):
        raise InputError(
            f"{args.table} is shape-only (no x, y, theta pose columns): a score needs the body's motion to fit "
            f"the connection; `gaitlab fit {args.table}` gives its phase and limit cycle"
        )
    report = score_gait(
        table,
        cost=args.cost,
        direction=args.direction,
        bootstrap=args.bootstrap,
        refits=args.refits,
        seed=args.seed,
        record=args.record,
        margin=args.margin,
        radius=args.radius,
        directions=args.along,
        negative_work=args.negative_work,
        power_exponent=args.power_exponent,
        body_lag=args.body_lag,
    ).to_dict()

    def human(r: dict[str, Any]) -> str:
        lo, hi = r["efficiency_ci"]
        hlo, hhi = r["headroom_ci"]
        exponent = r["cost"].get("power_exponent") if isinstance(r.get("cost"), dict) else None
        lines = [
            f"efficiency ({args.direction}): {r['efficiency']:.4g}  95% CI [{lo:.4g}, {hi:.4g}]  "
            f"under cost {args.cost}",
        ]
        if exponent:
            lines.append(f"power exponent:     {_exponent_text(exponent)}")
        if r["efficiency_measured_power"] is not None and args.cost != "measured":
            plo, phi = r["efficiency_measured_power_ci"]
            lines.append(
                f"efficiency from the power column: {r['efficiency_measured_power']:.4g}  95% CI [{plo:.4g}, {phi:.4g}]"
            )
        lines += [
            f"headroom:           {r['headroom']:.2%}  95% CI [{hlo:.2%}, {hhi:.2%}]  (margin {r['margin']:.2%})",
            f"gradient norm:      {r['gradient_norm']:.4g}  (bootstrap p = {r['p_value']:.3g})",
            f"verdict:            {r['verdict']}",
        ]
        if r["step_proposed"]:
            lines.append(
                f"next gait:          step {r['step']:.4g} (Z = {r['Z']:.3g}), predicted efficiency "
                f"{r['next_efficiency']:.4g}"
            )
        else:
            lines.append("next gait:          none proposed (no predicted gain beyond the noise)")
        if r["directions"] is not None:
            d = r["directions"]
            lines.append(
                f"along {', '.join(d['names'])}: gradient {', '.join(f'{g:.3g}' for g in d['gradient'])}; "
                f"{d['verdict']}"
            )
        error = r["model_error"]
        lines.append(
            "model error:        held-out RMS per cycle "
            + ", ".join(
                f"{c} {error[c]['rms_heldout']:.3g} {error[c]['unit'].removesuffix(' per cycle')} "
                f"(R^2 {error[c]['r2_heldout']:.3f})"
                for c in ("x", "y", "theta")
            )
        )
        lines += [f"note: {n}" for n in error["notes"]]
        lines += [f"warning:            {w}" for w in r["warnings"]]
        return "\n".join(lines)

    args.reported_warnings = frozenset(report["warnings"])
    _emit(report, args.json, human)
    return 0


# ---------------------------------------------------------------------------------------------- optimize
def _cmd_optimize(args: argparse.Namespace) -> int:
    from gaitlab.studies.simulated import run_simulated_optimization

    bar = _progress(args.iterations, "trials")
    started = time.perf_counter()

    def on_trial(entry: dict[str, Any]) -> None:
        bar.update(1)
        if not args.quiet:
            cot = entry["cot"]
            print(
                f"trial {entry['iteration']:>3}  COT {cot:>9.3f}  true efficiency {entry['true_efficiency']:.4f}"
                f"  measured {entry['measured_efficiency']:.4f}  step {entry['step']:.3g}  Z {entry['Z']:.3g}"
                + (f"  k {entry['power_exponent']['value']:.3f}" if entry.get("power_exponent") else "")
                + ("  converged" if entry.get("converged") else ""),
                file=sys.stderr if args.json == "-" else sys.stdout,
            )

    result = run_simulated_optimization(
        links=args.links,
        start=args.start,
        iterations=args.iterations,
        cycles=args.cycles,
        seed=args.seed,
        noise_scale=args.noise_scale,
        step=args.step,
        cost=args.cost,
        progress=on_trial,
        state_path=args.state,
        departures=_departures(args),
        negative_work=getattr(args, "negative_work", "none"),
        power_exponent=args.power_exponent,
        body_lag=getattr(args, "body_lag", DEFAULTS.body_lag),
    ).to_dict()
    bar.close()
    result["wall_seconds"] = time.perf_counter() - started
    if args.json and args.json != "-":
        _write_json(args.json, result)
    elif args.json == "-":
        print(json.dumps(result, indent=2, default=_json_default))
    if args.record:
        from gaitlab.recording import record_optimization

        record_optimization(result, args.record)
    if args.plot:
        _try_plot("optimization_plot", result, Path(args.plot))
    if args.json != "-":
        final, optimum, proposal = result["final"], result["optimum"], result["proposal"]
        print(
            f"final = best gait ({final['rule']}): trial(s) {final['trials']}, COT {final['cot']:.3f} (true "
            f"efficiency {final['true_efficiency']:.4f}) = {final['true_efficiency'] / optimum['efficiency']:.0%} of "
            f"the ceiling; last proposal: COT {proposal['cot']:.3f} "
            f"(true efficiency {proposal['true_efficiency']:.4f}); "
            f"true-model optimum COT {optimum['cot']:.3f} (efficiency {optimum['efficiency']:.4f}); "
            f"{'converged' if result['converged'] else 'not converged'}; {result['wall_seconds']:.1f} s"
        )
    return 0


# ---------------------------------------------------------------------------------------------- experiment
def _cmd_experiment(args: argparse.Namespace) -> int:
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    if args.name == "accuracy":
        from gaitlab.studies.accuracy import accuracy_experiment

        results = accuracy_experiment(
            links=args.links, noise_levels=args.noise, trials=args.trials, cycles=args.cycles, seed=args.seed
        )
        _write_json(out / "results.json", results)
        _try_plot("accuracy_plot", results, out / "accuracy.png")
    else:
        from gaitlab.studies.experiments import run_study

        results = run_study(
            args.name, out, runs=args.runs, executor=args.executor, iterations=args.iterations, seed=args.seed
        )
        for run_id, error in results["failed"].items():
            print(f"run {run_id} failed: {error}", file=sys.stderr)
        _try_plot("study_plot", results, out / f"{args.name}.png")
    if args.record:
        from gaitlab.recording import record_study

        record_study(results, args.record)
    print(f"wrote {out / 'results.json'}")
    return 0


def _try_plot(name: str, results: dict[str, Any], path: Path) -> None:
    """Plots need the optional matplotlib extra; without it the JSON is still written."""
    try:
        from gaitlab import plots
    except ImportError:
        print("matplotlib not installed: no plot written (pip install 'gaitlab[plots]')", file=sys.stderr)
        return
    getattr(plots, name)(results, path)


# ---------------------------------------------------------------------------------------------- serve
def _cmd_serve(args: argparse.Namespace) -> int:
    try:
        from service.server import run
    except ImportError as exc:  # the service extra is optional
        raise InputError(f"the service needs the 'service' extra: pip install 'gaitlab[service]' ({exc})") from exc
    run(host=args.host, port=args.port, data_dir=args.data_dir, workers=args.workers)
    return 0


# ---------------------------------------------------------------------------------------------- remote
def _cmd_remote(args: argparse.Namespace) -> int:
    raise InputError("name an action: upload, analyze or optimize-step")


def _remote_client(args: argparse.Namespace) -> Any:
    from gaitlab.client import Client

    return Client(args.url, key=args.key, timeout=args.timeout)


def _remote_call(args: argparse.Namespace, call: Callable[[Any], int]) -> int:
    """Run ``call(client)``; a service error or an unreachable server is one line and exit status 2."""
    from gaitlab.client import ServiceError

    with _remote_client(args) as client:
        try:
            return call(client)
        except (ServiceError, TimeoutError) as exc:
            raise InputError(str(exc)) from None


def _cmd_remote_upload(args: argparse.Namespace) -> int:
    """Prints the new dataset's id alone on standard output (for ``ID=$(gaitlab remote upload ...)``)."""

    def call(client: Any) -> int:
        dataset = client.upload(args.table, name=args.name or Path(args.table).stem)
        if args.json:
            _emit(dataset.summary, True, str)
        else:
            print(dataset.id)
            print(
                f"{dataset.id}: {dataset.rows} rows, {dataset.trials} trial(s), shape dim {dataset.dim}, "
                f"pose {'yes' if dataset.has_pose else 'no'}, power {'yes' if dataset.has_power else 'no'}",
                file=sys.stderr,
            )
        return 0

    return _remote_call(args, call)


def _cmd_remote_analyze(args: argparse.Namespace) -> int:
    def call(client: Any) -> int:
        options = {
            k: v
            for k, v in (("bootstrap", args.bootstrap), ("refits", args.refits), ("seed", args.seed))
            if v is not None
        }
        analysis = client.analyze(args.dataset, cost=args.cost, direction=args.direction, wait=args.wait, **options)
        if args.record:
            client.recording(analysis, args.record)
        if args.json:
            _emit({"id": analysis.id, "dataset_id": analysis.dataset_id, **(analysis.result or {})}, True, str)
            return 0
        low, high = analysis.efficiency_ci
        print(
            f"{analysis.id} of {analysis.dataset_id}: efficiency {analysis.efficiency:.4g} "
            f"(CI {low:.4g} .. {high:.4g})\nverdict: {analysis.verdict}"
        )
        if args.record:
            print(f"recording: {args.record}")
        return 0

    return _remote_call(args, call)


def _cmd_remote_optimize_step(args: argparse.Namespace) -> int:
    """Opens a session (without --session) or reports a trial to one; prints the session id alone on
    standard output and writes the next gait to --gait-out (the gait file ``gaitlab simulate --gait`` reads)."""

    def call(client: Any) -> int:
        if args.trial and not args.session:
            raise InputError("a trial is reported to a session: give --session op_...")
        if args.session:
            session = client.session(args.session)
        else:
            settings = {k: v for k, v in (("step", args.step), ("cost", args.cost)) if v is not None}
            session = client.optimization(links=args.links, start=args.start, **settings)
        report = None
        if args.trial:
            told = session.tell(args.trial)
            command, report = told.next, told.report
        else:
            command = session.next()
        if args.gait_out:
            _write_json(args.gait_out, command.to_gait_file())
        if args.json:
            _emit(
                {
                    "session": session.id,
                    "iteration": command.iteration,
                    "report": report,
                    "next": command.to_gait_file(),
                },
                True,
                str,
            )
            return 0
        print(session.id)
        done = (
            f"trial {command.iteration - 1}: measured efficiency {report['measured_efficiency']:.4g}; "
            if report
            else ""
        )
        print(
            f"{session.id}: {done}next gait is trial {command.iteration}"
            + (f", written to {args.gait_out}" if args.gait_out else ""),
            file=sys.stderr,
        )
        return 0

    return _remote_call(args, call)


# ---------------------------------------------------------------------------------------------- demo
def _cmd_demo(args: argparse.Namespace) -> int:
    """The main job: a 9-link optimization from a reciprocal start, with the true-model ceiling."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(
        f"gaitlab demo: optimizing a {args.links}-link viscous swimmer from the reciprocal start {args.start}\n"
        f"({args.iterations} trials x {args.cycles} noisy cycles; 264 gait parameters for 9 links);\n"
        f"connection fitted from each trial's data, cost hypothesis: {args.cost}"
    )
    ns = argparse.Namespace(
        links=args.links,
        start=args.start,
        iterations=args.iterations,
        cycles=args.cycles,
        seed=args.seed,
        noise_scale=1.0,
        step=args.step,
        cost=args.cost,
        json=str(out / "optimization.json"),
        record=str(out / "optimization.rrd"),
        plot=str(out / "optimization.png"),
        state=None,
        quiet=False,
        power_exponent=args.power_exponent,
        body_lag=args.body_lag,
    )
    status = _cmd_optimize(ns)
    print(
        f"result: {out / 'optimization.json'}\nplot: {out / 'optimization.png'}\n"
        f"recording: {out / 'optimization.rrd'} (open with: rerun {out / 'optimization.rrd'})"
    )
    return status


# ---------------------------------------------------------------------------------------------- parser
def _channel_list(text: str) -> list[int]:
    try:
        return [int(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated channel numbers such as 0,1; got {text!r}"
        ) from None


def _body_lag(text: str) -> str | float | None:
    """--body-lag: auto, fit, off (None) or a time constant in cycles."""
    from gaitlab.lag import LAG_RULES, check_lag

    try:
        return check_lag(text if text in LAG_RULES else float(text))
    except (ValueError, InputError):
        raise argparse.ArgumentTypeError(
            f"expected auto, fit, off or a time constant in cycles in [0, 10]; got {text!r}"
        ) from None


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gaitlab",
        description="Data-driven geometric gait analysis: phase, limit cycle, local connection and metric, "
        "efficiency gradients and gait optimization (Bittner, Hatton & Revzen 2018).",
        epilog="examples:\n  " + "\n  ".join(EXAMPLES.values()),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(name: str, help_text: str, handler: Callable[[argparse.Namespace], int]) -> argparse.ArgumentParser:
        p = sub.add_parser(
            name,
            help=help_text,
            description=help_text,
            epilog=f"example:\n  {EXAMPLES[name]}",
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        p.set_defaults(handler=handler)
        return p

    def swimmer_options(p: argparse.ArgumentParser) -> None:
        p.add_argument("--links", type=int, default=3, help="number of links N (shape dimension N-1); default 3")
        p.add_argument("--drag-ratio", type=float, default=2.0, help="lateral/longitudinal drag ratio; default 2")
        p.add_argument("--frame", default="com", choices=["com", "middle", "tail", "head"], help="body frame")

    def body_options(p: argparse.ArgumentParser) -> None:
        p.add_argument(
            "--drag-exponent",
            type=float,
            default=2.0,
            help="k in drag ~ |v|^(k-2) v, power ~ speed^k (2 = viscous, 3 = quadratic drag); default 2",
        )
        p.add_argument(
            "--lag-cycles",
            type=float,
            default=0.0,
            help="body inertia: lag of the body velocity toward A(r) rdot, in cycles; default 0",
        )
        p.add_argument(
            "--joint-stiffness",
            type=float,
            default=0.0,
            help="joint springs k_s: power includes the signed k_s r . rdot; default 0",
        )

    def negative_work_option(p: argparse.ArgumentParser) -> None:
        p.add_argument(
            "--negative-work",
            default="none",
            help="how negative power counts: none (costs nothing) | full (credited) | a recovered "
            "fraction in [0, 1]; default none",
        )

    def power_exponent_option(p: argparse.ArgumentParser) -> None:
        p.add_argument(
            "--power-exponent",
            type=float,
            default=DEFAULTS.power_exponent,
            help="degree k of the power in the shape velocity (2 viscous, 3 quadratic drag); the cost "
            "is integral P^(1/k) dt. Default: estimated from the power column with --cost measured",
        )

    def body_lag_option(p: argparse.ArgumentParser) -> None:
        p.add_argument(
            "--body-lag",
            type=_body_lag,
            default=DEFAULTS.body_lag,
            help="a body whose velocity lags its shape changes (inertia): auto (estimate the lag's time constant "
            "and, when it is significant, fit the connection to the de-lagged velocity; else the fit without a "
            "lag model) | fit (the same, asked for: refuses a recording the estimate cannot use) | a time "
            "constant in cycles | off (default: no lag model)",
        )

    gait_specs = "pair:I,J | circle:A | serpenoid:A,WAVES | a gait JSON file"
    gait_help = "gait: " + gait_specs

    p = command("simulate", "simulate the noisy swimmer (eq. 18) and write a trajectory table", _cmd_simulate)
    swimmer_options(p)
    p.add_argument("--gait", required=True, help=gait_help)
    p.add_argument("--cycles", type=int, default=30)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--noise-scale", type=float, default=1.0, help="multiplier of eta = 0.025")
    p.add_argument("--samples-per-cycle", type=int, default=200)
    p.add_argument("--trials", type=int, default=1)
    p.add_argument(
        "--shape-noise",
        type=float,
        default=0.0,
        metavar="RAD",
        help="tracking noise (standard deviation) on the shape angles; velocities are then estimated",
    )
    p.add_argument(
        "--pose-noise", default="0,0,0", metavar="L,L,RAD", help="tracking noise on x, y (body lengths) and theta (rad)"
    )
    body_options(p)
    p.add_argument(
        "--noise-correlation-cycles",
        type=float,
        default=0.0,
        help="exploration noise bandwidth: correlation time of delta's driving noise in cycles "
        "(0 = white, eq. 18); delta's stationary spread is kept",
    )
    p.add_argument("-o", "--output", required=True, help="output Parquet file")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")

    p = command("evaluate", "noise-free displacement, cost, efficiency and COT of a gait", _cmd_evaluate)
    swimmer_options(p)
    p.add_argument("--gait", required=True, help=gait_help)
    p.add_argument("--samples", type=int, default=NOISE_FREE_SAMPLES, help="segments of the sampled cycle")
    body_options(p)
    negative_work_option(p)
    p.add_argument("--json", action="store_true")

    p = command("fit", "phase, limit cycle and (with pose) the local model of a recording", _cmd_fit)
    p.add_argument("table", help="trajectory table (Parquet)")
    p.add_argument(
        "--cost", default="measured", help="cost for the metric: measured | identity | swimmer[:RATIO] | ..."
    )
    p.add_argument(
        "--channels", type=_channel_list, help="analyse only these shape channels, e.g. 0,1 (0-based; default all)"
    )
    power_exponent_option(p)
    body_lag_option(p)
    p.add_argument("--record", help="write a Rerun recording (.rrd)")
    p.add_argument("--json", action="store_true")

    p = command("score", "efficiency of a recorded gait, its gradient and an optimality verdict", _cmd_score)
    p.add_argument("table", help="trajectory table (Parquet) with pose")
    p.add_argument(
        "--cost",
        default="measured",
        help="measured | identity | diagonal:w1,...,wd | matrix:FILE.json | swimmer[:RATIO]",
    )
    p.add_argument("--direction", default="x", choices=["x", "y", "theta"], help="body displacement scored; default x")
    p.add_argument("--bootstrap", type=int, default=200, help="bootstrap resamples over cycles; default 200")
    p.add_argument(
        "--refits",
        type=int,
        help="model replicates for the gradient and headroom (default 200 cheap re-weighted replicates, or 40 refits)",
    )
    p.add_argument(
        "--margin",
        type=float,
        default=0.02,
        help="relative efficiency gain worth a change, in (0, 1): near-optimal below it, not-optimal above; "
        "default 0.02",
    )
    p.add_argument("--radius", type=float, help="trusted neighbourhood Z <= RADIUS (eq. 22; default: shape dimension)")
    p.add_argument(
        "--along",
        type=_direction_list,
        help="also score along named directions only: amplitude, wavenumber (comma-separated)",
    )
    negative_work_option(p)
    power_exponent_option(p)
    body_lag_option(p)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--record", help="write a Rerun recording (.rrd)")
    p.add_argument("--json", action="store_true")

    def optimize_options(p: argparse.ArgumentParser) -> None:
        p.add_argument("--links", type=int, default=9)
        p.add_argument("--start", default="pair:1,6", help="start gait: " + gait_specs)
        p.add_argument("--iterations", type=int, default=30, help="trials")
        p.add_argument("--cycles", type=int, default=30, help="cycles per trial")
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--step", default=DEFAULTS.step, help=f"step rule: paper | trust (default {DEFAULTS.step})")
        p.add_argument(
            "--cost",
            default=DEFAULTS.simulated_cost,
            help="cost to optimize: swimmer[:RATIO] (the viscous power hypothesis, default), measured (the metric "
            "fitted from each trial's power column, its power exponent k fitted unless --power-exponent), "
            "identity, diagonal:w1,...,wd",
        )
        power_exponent_option(p)
        body_lag_option(p)

    p = command("optimize", "optimize a gait with the simulator in the loop", _cmd_optimize)
    optimize_options(p)
    p.add_argument("--noise-scale", type=float, default=1.0)
    p.add_argument("--json", help="write the result JSON to this file ('-' for standard output)")
    p.add_argument("--record", help="write a Rerun recording (.rrd)")
    p.add_argument("--plot", help="write the cost-against-displacement plot (PNG; needs matplotlib)")
    p.add_argument("--state", help="save optimizer state here after each trial and resume from it")
    p.add_argument("--quiet", action="store_true", help="no per-trial table")
    body_options(p)
    p.add_argument(
        "--noise-correlation-cycles",
        type=float,
        default=0.0,
        help="exploration noise bandwidth: correlation time of delta's driving noise in cycles",
    )
    negative_work_option(p)

    p = command("experiment", "the paper's experiments as ensembles of independent runs", _cmd_experiment)
    p.add_argument("name", choices=["accuracy", *STUDIES])
    p.add_argument("--links", type=int, nargs="+", default=[3, 9], help="accuracy: link counts")
    p.add_argument("--noise", type=float, nargs="+", default=[0.5, 1.0, 2.0, 4.0], help="accuracy: noise multipliers")
    p.add_argument("--trials", type=int, default=20, help="accuracy: trials per noise level")
    p.add_argument("--cycles", type=int, default=30, help="accuracy: cycles per trial")
    p.add_argument("--runs", type=int, default=None, help="studies: number of runs (default: the paper's)")
    p.add_argument("--iterations", type=int, default=None, help="studies: trials per run (default: the paper's)")
    p.add_argument("--executor", default="local", help="local[:N] | dask://HOST:PORT")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--record", help="write a Rerun recording (.rrd)")
    p.add_argument("-o", "--output", required=True, help="output directory")

    p = command("serve", "run the REST service", _cmd_serve)
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--data-dir", default=None, help="data directory (default $GAITLAB_DATA_DIR or ./gaitlab-data)")
    p.add_argument("--workers", type=int, default=None, help="analysis worker processes")

    p = command("remote", "use a gaitlab service over HTTP (upload, analyze, optimize-step)", _cmd_remote)
    p.add_argument("--url", default=None, help="service URL (default $GAITLAB_URL, else http://127.0.0.1:8000)")
    p.add_argument("--key", default=None, help="API key (default $GAITLAB_API_KEY; an option shows in ps)")
    p.add_argument("--timeout", type=float, default=60.0, help="seconds to wait for each read; default 60")
    remote = p.add_subparsers(dest="remote_command", required=True, metavar="ACTION")
    r = remote.add_parser("upload", help="upload a trajectory table; prints its dataset id")
    r.set_defaults(handler=_cmd_remote_upload)
    r.add_argument("table", help="trajectory table (Parquet)")
    r.add_argument("--name", help="a label (default: the file name)")
    r.add_argument("--json", action="store_true", help="print the dataset summary as JSON")
    r = remote.add_parser("analyze", help="score an uploaded dataset's gait; waits for the result")
    r.set_defaults(handler=_cmd_remote_analyze)
    r.add_argument("dataset", help="dataset id (ds_...)")
    r.add_argument("--cost", default="measured", help="measured | identity | diagonal:w1,...,wd | swimmer[:RATIO]")
    r.add_argument("--direction", default="x", choices=["x", "y", "theta"])
    r.add_argument("--bootstrap", type=int, help="bootstrap resamples over cycles (default: the server's)")
    r.add_argument("--refits", type=int, help="model refits for the gradient's significance")
    r.add_argument("--seed", type=int)
    r.add_argument("--wait", type=float, default=600.0, help="seconds to wait for the result; default 600")
    r.add_argument("--record", help="also download the analysis recording (.rrd) here")
    r.add_argument("--json", action="store_true")
    r = remote.add_parser(
        "optimize-step", help="open an ask/tell session, or report a trial to one; writes the next gait"
    )
    r.set_defaults(handler=_cmd_remote_optimize_step)
    r.add_argument("trial", nargs="?", help="the executed trial (Parquet) to report (with --session)")
    r.add_argument("--session", help="the session id (op_...); without it a new session is opened")
    r.add_argument("--links", type=int, default=3, help="new session: number of links")
    r.add_argument("--start", default="pair:0,1", help="new session: start gait spec")
    r.add_argument("--step", help="new session: step rule paper | trust (default: the library's)")
    r.add_argument("--cost", help="new session: cost hypothesis (default: the library's)")
    r.add_argument("--gait-out", help="write the next gait as a gait file (for gaitlab simulate --gait FILE)")
    r.add_argument("--json", action="store_true")

    p = command("demo", "the main job: a 9-link optimization from a reciprocal start", _cmd_demo)
    optimize_options(p)
    p.add_argument("--out", default="out/demo", help="output directory")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                return args.handler(args)
            finally:
                _summarize_warnings(caught, getattr(args, "reported_warnings", frozenset()))
    except (InputError, FileNotFoundError, IsADirectoryError, PermissionError) as exc:
        print(f"gaitlab {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into head and the like
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print(f"gaitlab {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
