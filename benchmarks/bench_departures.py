"""The ceiling of each simulator departure (gaitlab.bodies): the modified body's true optimum beside the
ideal swimmer's optimum, and how far the ideal optimum falls short when the body is the modified one.

For each body, ``cached_true_optimum`` (gaitlab.studies.simulated: L-BFGS-B on the exact gradient of
gaitlab.efficiency's BodyField from the ideal optimum and from the start gait; the better is the modified
optimum). Reported: its efficiency (in
the modified body's own cost, integral P_eff^(1/k) dt), the ideal optimum's efficiency under the modified
body as a fraction of it (what an optimizer that converged on the ideal model's optimum would reach), and
the distance between the two gaits (RMS over phase of the shape difference, relative to the modified
optimum's RMS shape, minimized over phase origin and mirror image; RMS size ratio ideal / modified).

Run: ``python -m benchmarks.bench_departures [--links 3,9]``; ``--write`` replaces the ``## Simulator
departures`` section of benchmarks/RESULTS.md.
"""

from __future__ import annotations

import datetime
import os
import platform
import sys
import time

import numpy as np

from benchmarks.results import publish
from gaitlab.bodies import Body, Departures
from gaitlab.efficiency import cycle_phases, efficiency
from gaitlab.gaits import parse_gait_spec
from gaitlab.studies.simulated import cached_true_optimum
from gaitlab.swimmer import Swimmer

STARTS = {3: "pair:0,1", 9: "pair:1,6"}
SPRING = 0.05  # joint stiffness: about 15 % of the 3-link ideal optimum's power samples negative
BODIES = [
    ("drag exponent k = 3 (quadratic drag)", Departures(drag_exponent=3.0), "none"),
    ("lag 0.1 cycle", Departures(lag_cycles=0.1), "none"),
    ("lag 0.25 cycle", Departures(lag_cycles=0.25), "none"),
    ("k = 3 and lag 0.1 cycle", Departures(drag_exponent=3.0, lag_cycles=0.1), "none"),
    (f"joint springs k_s = {SPRING:g}, negative work none", Departures(joint_stiffness=SPRING), "none"),
    (f"joint springs k_s = {SPRING:g}, negative work full", Departures(joint_stiffness=SPRING), "full"),
]


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(x**2, axis=-1))))


def _distance(a: np.ndarray, b: np.ndarray) -> float:
    """RMS shape difference of two sampled gaits (K, d) minimized over the gait's free phase origin and the
    mirror image r -> -r (both leave the efficiency along x unchanged)."""
    return min(_rms(sign * np.roll(a, k, axis=0) - b) for k in range(a.shape[0]) for sign in (1.0, -1.0))


NINE_LINK_BODIES = 1  # at 9 links only the first body (k = 3): each 264-parameter search takes minutes of CPU


def _rows(links: int) -> list[str]:
    swimmer = Swimmer(links)
    parameterization, _ = parse_gait_spec(STARTS[links], links - 1)
    t0 = time.process_time()
    p_ideal, g_ideal = cached_true_optimum(links, STARTS[links])
    cpu_ideal = time.process_time() - t0
    phi = cycle_phases(256)[:-1]
    r_ideal = parameterization.shapes(p_ideal, phi)
    negative = Body(swimmer, Departures(joint_stiffness=SPRING))
    rows = [
        f"| {links} | ideal swimmer (also: any exploration-noise bandwidth) | {g_ideal:.5f} | 1 | 0 | 1 | "
        f"{cpu_ideal:.1f} |"
    ]
    for label, departures, rule in BODIES if links < 9 else BODIES[:NINE_LINK_BODIES]:
        body = Body(swimmer, departures, negative_work=rule)
        t0 = time.process_time()
        p_body, g_body = cached_true_optimum(links, STARTS[links], departures=departures, negative_work=rule)
        cpu = time.process_time() - t0
        at_ideal = float(efficiency(body, parameterization, p_ideal))
        r_body = parameterization.shapes(p_body, phi)
        rows.append(
            f"| {links} | {label} | {g_body:.5f} | {at_ideal / g_body:.3f} | "
            f"{_distance(r_ideal, r_body) / _rms(r_body):.2f} | {_rms(r_ideal) / _rms(r_body):.2f} | {cpu:.1f} |"
        )
        print(rows[-1], flush=True)
    if links == 3:
        r = parameterization.shapes(p_ideal, phi)
        v = parameterization.velocities(p_ideal, phi)
        share = float(np.mean(negative.power(r, v) < 0))
        rows.append(
            f"| | (at the ideal 3-link optimum the springs make {share:.0%} of the power samples negative) | | | | | |"
        )
    return rows


def main(write: bool = False, links: tuple[int, ...] = (3, 9)) -> str:
    rows: list[str] = []
    for n in links:  # the section is written after each link count (the 9-link searches are long)
        rows += _rows(n)
        section = _section(rows)
        publish("Simulator departures", section, write)
    return "\n".join(section)


def _section(rows: list[str]) -> list[str]:
    return [
        "## Simulator departures",
        "",
        f"Measured {datetime.date.today().isoformat()} on {platform.machine()} ({os.cpu_count()} cores, shared; "
        f"Python {platform.python_version()}) by `python -m benchmarks.bench_departures --write`. The ceiling "
        "each departure of the simulator sets (gaitlab.bodies; issue 14): the modified body's true optimum "
        "(ellipse + bumps, 66 parameters at 3 links, 264 at 9; L-BFGS-B on the exact gradient from the ideal "
        f"optimum and from the start, {', '.join(f'{k} links {v}' for k, v in STARTS.items())}; the better "
        "kept), its efficiency in the body's own cost (integral P_draw^(1/k) dt, gaitlab.power; not "
        "comparable across k), "
        "the ideal swimmer's optimum evaluated on the modified body as a fraction of that ceiling, the shape "
        "distance between the two optima (RMS over phase of the difference, minimized over the free phase "
        "origin and the mirror image, / RMS of the modified optimum) and "
        "their size ratio (RMS ideal / RMS modified). CPU = process time of the optimizations.",
        "",
        "| links | body | true optimum efficiency | ideal optimum / ceiling | distance | size ratio | CPU s |",
        "|---|---|---|---|---|---|---|",
        *rows,
        "",
        "The exploration noise's bandwidth (`noise_correlation_cycles`) changes the data, not the body: its "
        "ceiling is the ideal swimmer's. At 9 links only k = 3 is measured (each 264-parameter search of a "
        "drag-law body takes minutes of CPU). Reading the table: under power ~ speed^3 the ideal optimum is "
        "larger than the modified optimum (2.07x at 3 links, 1.53x at 9) and reaches 0.71-0.73 of its ceiling "
        "(the issue measured 2.4x larger gaits from the quadratic-metric loop). A first-order lag has unit "
        "gain at zero frequency, so "
        "it changes a cycle's net motion only through the Lie-bracket (second-order) terms: the ceiling and "
        "its gait barely move, and the lag's harm is to the data the connection is fitted from (issue 14, "
        "cause 2). With joint springs the optimum has nearly the same shape (distance 0.02-0.04) yet the "
        "ideal optimum reaches only 0.76-0.85 of the ceiling: the k-th root of the drawn power is steep "
        "near zero power, so the timing of where the spring's power crosses zero matters.",
        "",
    ]


if __name__ == "__main__":
    chosen = (3, 9)
    if "--links" in sys.argv:
        chosen = tuple(int(x) for x in sys.argv[sys.argv.index("--links") + 1].split(","))
    main(write="--write" in sys.argv, links=chosen)
