"""Where the score's second-order headroom misses the true headroom (issue 13; RESULTS.md ## Score calibration):
the true swimmer's connection swapped in, order by order and direction by direction.

Per seed (bench_score_calibration's simulation of the optimum), on the fitted cycle's trusted region Z <= d:
raw headroom (best_gait_in_region, 50 ascent iterations) and the true gain at its maximizer, for
  truth       the swimmer
  T1          the swimmer's first-order Taylor connection about the fitted cycle, exact cost
  T2          T1 + 1/2 d2A[delta, delta] (the true second derivative, every direction)
  M1          the fitted first-order model (cost to 2nd order)
  M1+K*(u1)   M1 + the true 1/2 d2A in the span of the first search's best direction
  M1+K*(all)  M1 + the true 1/2 d2A in every direction
  curved(u1)  the code's CurvedField along u1 (fitted K)
  M1+K*(itN)  M1 + the true 1/2 d2A in the span of the first N searches' best gaits
  curved(itN) the code's CurvedField fitted in the span of the first N searches' best gaits
Each entry: (headroom, the true swimmer's gain at that field's best gait, cosine to the true best gait).
Printed as JSON lines.

    python -m benchmarks.bench_curvature_swap 9 120 0,1,2
"""

from __future__ import annotations

import json
import sys
import time
import warnings

import numpy as np

from gaitlab import efficiency as eff
from gaitlab import gaits
from gaitlab.gaits import cycle_parameterization
from gaitlab.model import LocalModel
from gaitlab.score import (
    _Bootstrap,
    _curvature_stage,
    _hessian,
    best_gait_in_region,
    trust_region_gain,
    trusted_subspace,
)
from gaitlab.simulate import simulate
from gaitlab.studies.simulated import cached_true_optimum
from gaitlab.swimmer import Swimmer
from gaitlab.table import from_frame

STARTS = {3: "pair:0,1", 9: "pair:1,6"}
H = 1e-4


class Augmented:
    """base field's motion (or the swimmer's first-order Taylor about theta) + 1/2 d2A*[P delta, P delta] dr."""

    offset = 0.0

    def __init__(self, swimmer, model, base=None, proj=None, second=True):
        self.sw, self.model, self.base, self.proj, self.second = swimmer, model, base, proj, second
        self.dim = swimmer.dim
        self._g = {}

    def _grid(self, phi):
        key = phi.tobytes()
        if key not in self._g:
            theta = np.asarray(self.model.cycle_.shape(phi), dtype=float)
            A, _, dA, _ = self.sw.derivatives(theta)
            d = theta.shape[-1]
            sh = theta[None] + H * np.concatenate([np.eye(d), -np.eye(d)])[:, None, :]
            dAs = self.sw.connection_derivative(sh)
            d2A = np.moveaxis((dAs[:d] - dAs[d:]) / (2 * H), 0, -1)  # (K, 3, i, j, l)
            d2A = 0.5 * (d2A + np.swapaxes(d2A, -1, -2))
            Pi = np.broadcast_to(np.eye(d), (phi.size, d, d)) if self.proj is None else self.proj(phi)
            self._g = {key: (theta, A, dA, d2A, Pi)}
        return self._g[key]

    def steps(self, r_mid, dr, phi_mid, dphi, derivatives=True):
        theta, A, dA, d2A, Pi = self._grid(phi_mid)
        delta = r_mid - theta
        if self.base is not None:
            xi, dxr, dxdr = self.base.steps(r_mid, dr, phi_mid, dphi, derivatives)
        else:
            Ad = A + np.einsum("...kaij,...kj->...kai", dA, delta)
            xi = np.einsum("...kai,...ki->...ka", Ad, dr)
            dxr = np.einsum("...kaij,...ki->...kaj", dA, dr) if derivatives else None
            dxdr = Ad if derivatives else None
        if not self.second:
            return xi, dxr, dxdr
        pd = np.einsum("kij,...kj->...ki", Pi, delta)
        Q = 0.5 * np.einsum("kaijl,...kj,...kl->...kai", d2A, pd, pd)
        xi = xi + np.einsum("...kai,...ki->...ka", Q, dr)
        if not derivatives:
            return xi, None, None
        t = np.einsum("kaijl,...kl,...ki->...kaj", d2A, pd, dr)  # d/d(pd_j)
        dxr = dxr + np.einsum("...kaj,kjm->...kam", t, Pi)
        return xi, dxr, dxdr + Q

    def metric(self, r_mid, phi_mid, derivatives=True):
        if self.base is not None:
            return self.base.metric(r_mid, phi_mid, derivatives)
        M = self.sw.metric(r_mid)
        return M, (self.sw.metric_derivative(r_mid) if derivatives else None)


def span_projector(space, model, X):
    """P-orthogonal projector onto span of directions X (k, n) of space, P = C^-1."""
    U = np.linalg.qr(np.asarray(X, float).T)[0]

    def proj(phi):
        W = np.asarray(space.jacobian(np.zeros(space.n_params), phi)) @ U  # (K, d, k)
        P = np.linalg.inv(np.asarray(model.covariance(phi), float))
        PW = P @ W
        G = np.swapaxes(W, -1, -2) @ PW
        return W @ np.linalg.solve(G, np.swapaxes(PW, -1, -2))

    return proj


def search(field, space, radius, iterations=50, extra=None):
    k = space.n_params
    g = eff.efficiency_and_gradient(field, space, np.zeros(k), "x", 256).gradient
    Hm = _hessian(field, space, "x", 256)
    _, xq = trust_region_gain(g, Hm, radius)
    x, best, base = best_gait_in_region(field, space, radius, start=xq, iterations=iterations, extra=extra)
    return x, (best - base) / abs(base)


def over_spans(field_of, x1, space, radius, iterate):
    """(label, (headroom, best gait)) of the search on field_of(X) for the spans X of the first 1, 2, ...
    searches' best gaits, until a best gait lies in the span (5 %) or field_of gives None."""
    X = [x1]
    for it in range(iterate):
        f = field_of(X)
        if f is None:
            return
        x, h = search(f, space, radius, extra=X[-1])
        yield f"it{it + 1},k={len(X)}", (h, x)
        resid = x - np.array(X).T @ np.linalg.lstsq(np.array(X).T, x, rcond=None)[0]
        if np.linalg.norm(resid) < 0.05 * np.linalg.norm(x):
            return
        X.append(x)


def cos(a, b):
    return float(a @ b / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-300))


def main(links, cycles, seeds, gait="optimum", iterate=4):
    scale = {"optimum": 1.0, "half amplitude": 0.5}[gait]
    sw = Swimmer(links)
    par, _ = gaits.parse_gait_spec(STARTS[links], links - 1)
    p_opt, _ = cached_true_optimum(links, STARTS[links])
    for seed in seeds:
        t0 = time.process_time()
        sim_seed = int(np.random.SeedSequence([links, int(scale * 100), cycles, seed]).generate_state(1)[0])
        table = from_frame(simulate(sw, gaits.Gait(par, scale * p_opt), cycles, seed=sim_seed))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model = LocalModel(cost="swimmer").fit(table)
        fpar, fp = cycle_parameterization(model.cycle_.coefficients_)
        space = trusted_subspace(fpar, fp, model.covariance)
        radius = float(links - 1)
        m1 = eff.ModelField(model, 0.0, {}, cost_order=2)
        true0 = float(eff.efficiency(sw, space, np.zeros(space.n_params)))

        def tgain(x, space=space, true0=true0):
            return float(eff.efficiency(sw, space, x)) / true0 - 1.0

        out = {"links": links, "cycles": cycles, "seed": seed, "n": space.n_params}
        xt, ht = search(eff.SwimmerField(sw), space, radius)
        out["truth"] = (ht, ht, 1.0)
        res = {}
        for name, field in (
            ("T1", Augmented(sw, model, second=False)),
            ("T2", Augmented(sw, model)),
            ("M1", m1),
        ):
            x, h = search(field, space, radius)
            res[name] = x
            out[name] = (h, tgain(x), cos(x, xt))
        x1 = res["M1"]
        for name, field in (
            ("M1+K*(u1)", Augmented(sw, model, base=m1, proj=span_projector(space, model, x1[None]))),
            ("M1+K*(all)", Augmented(sw, model, base=m1)),
            ("T1+K*(u1)", Augmented(sw, model, proj=span_projector(space, model, x1[None]))),
        ):
            x, h = search(field, space, radius, extra=x1)
            res[name] = x
            out[name] = (h, tgain(x), cos(x, xt))
        # iterate the true curvature's span over the found directions, then the code's fitted curvature's
        boot = _Bootstrap(model, table)
        curve = _curvature_stage(model, boot, space, m1)
        fields = {
            "M1+K*": lambda X, model=model, m1=m1, space=space: Augmented(
                sw, model, base=m1, proj=span_projector(space, model, np.array(X))
            ),
            "curved": lambda X, curve=curve: curve(np.array(X)),
        }
        for name, field_of in fields.items():
            for label, entry in over_spans(field_of, x1, space, radius, iterate):
                out[f"{name}({label})"] = (entry[0], tgain(entry[1]), cos(entry[1], xt))
        out["cpu"] = time.process_time() - t0
        print(json.dumps(out), flush=True)


if __name__ == "__main__":
    links, cycles = int(sys.argv[1]), int(sys.argv[2])
    seeds = [int(s) for s in sys.argv[3].split(",")]
    main(links, cycles, seeds, *(sys.argv[4:5] or []))
