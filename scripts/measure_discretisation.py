"""Measure a second-order discretisation of the lap time (1) and the dynamics (4) against the
thesis' forward Euler (README, "An adaptive grid"), on Problem 2 (FGT, no thermal network,
the default energy per lap), where the adaptive grid would need it.

The trapezoidal variant (trapezoidal collocation, as the simulator reads the setpoints:
linear between nodes): lap time sum_i ds_i (dt/ds[i] + dt/ds[i+1]) / 2; dynamics
(E_kin[i+1] - E_kin[i]) / ds_i = (F_p[i] + F_p[i+1]) / 2 - (F_d[i] + F_d[i+1]) / 2 with a
propulsion force F_p per node under (6), (11). Its blocks live here, not in the product: the
measurement is why (it is slower than forward Euler at every spacing).

    .venv/bin/python scripts/measure_discretisation.py [track] [ds_m ...]
prints one line per scheme and spacing: nodes, lap time, its offset from forward Euler at the
finest spacing given, the ratio gamma_1 and the wall time.
"""

from __future__ import annotations

import sys
import time

import cvxpy as cp
import numpy as np

from lap_planner.core.models import vehicle as vh
from lap_planner.core.models.algebra import CVXPY
from lap_planner.core.models.scale import ENERGY, FORCE, KINETIC_PRICE, LETHARGY
from lap_planner.core.ocp import problem2_blocks, rotated_cone, solve_blocks
from lap_planner.core.params import load_config
from lap_planner.core.track import load_track


def _next(x):
    """x at node i+1 around the closed lap."""
    return cp.hstack([x[1:], x[:1]])


def trapezoidal_lethargy(b) -> None:
    d, u = cp.Variable(b.n, name="dtds"), cp.Variable(b.n, name="v")
    b.q.update(dtds=d, v=u)
    b.constraints.append(rotated_cone(d, u, np.full(b.n, np.sqrt(vh.lethargy_product()))))
    b.objective_terms.append(vh.lap_time(b.cell, LETHARGY * 0.5 * (d + _next(d)), CVXPY))


def trapezoidal_kinetics(b) -> None:
    e, u = cp.Variable(b.n, name="E_kin"), b.q["v"]
    k = vh.kinetic_coefficient(b.mass)
    b.priced["vmax"] = e <= vh.kinetic_cap(b.mass, b.v_max_mps)
    b.constraints += [b.priced["vmax"],
                      cp.SOC(e + 1, cp.vstack([2 * np.sqrt(k) * u, e - 1]), axis=0)]
    res = vh.resistance(b.cfg, b.mass, b.track.grade_rad)
    drag = res.per_kinetic_1pm * ENERGY / FORCE * e + res.static_N / FORCE
    f_p = cp.Variable(b.n, name="F_p")
    b.constraints.append(cp.multiply(ENERGY / FORCE / b.cell, _next(e) - e)
                         == 0.5 * (f_p + _next(f_p)) - 0.5 * (drag + _next(drag)))
    b.q.update(E_kin=e, F_p=f_p)
    b.objective_terms.append(KINETIC_PRICE * cp.sum(e))


def main() -> None:
    args = sys.argv[1:]
    name = args[0] if args else "le_mans"
    spacings = [float(x) for x in args[1:]] or [1.0, 2.5, 5.0, 10.0, 20.0, 40.0, 80.0]
    cfg = load_config()
    euler = problem2_blocks()
    trapezoid = (trapezoidal_lethargy, trapezoidal_kinetics) + euler[2:]
    finest = None
    for scheme, blocks in (("forward Euler", euler), ("trapezoid", trapezoid)):
        for ds in sorted(spacings):
            track = load_track(name, ds)
            t0 = time.perf_counter()
            sol = solve_blocks(track, cfg, blocks)
            wall = time.perf_counter() - t0
            d = sol.profile.dtds_spm
            lap = float(np.sum(track.cell_m * (d if blocks is euler
                                               else 0.5 * (d + np.roll(d, -1)))))
            finest = lap if finest is None else finest
            print(f"{scheme:13s} ds {ds:5.1f} m  N {track.n_points:5d}  lap {lap:9.3f} s  "
                  f"({100 * (lap / finest - 1):+.3f} %)  gamma_1 {sol.design_ratio:.4f}  "
                  f"{wall:.2f} s", flush=True)


if __name__ == "__main__":
    main()
