"""Solve a CVXPY problem with Clarabel called directly on the compiled conic form.

CVXPY compiles the problem (``get_problem_data``) into min c'x s.t. b - A x in K with K a
product of a zero cone, a non-negative cone and second-order cones. We then call
``clarabel.DefaultSolver`` ourselves, for two reasons measured on Problem 3:

- Clarabel's own verdict is sometimes ``InsufficientProgress`` when it has in fact converged:
  on Problem 3 at N = 1363 its scaled primal residual stalls at 1e-3 in the homogeneous
  embedding while the returned point satisfies every constraint of the unscaled conic form to
  1e-9 and its objective agrees with a run with iterative refinement to 4e-7 relative.
  We judge such a point by its own residuals and duality gap, not by the status alone.
- The variable values are read straight from x (no second pass through CVXPY's inversion);
  the duals of the constraints a caller asks for (``duals=``) are mapped back through CVXPY's
  own inversion of its compilation, as an accepted point.

A point is accepted when the equality residual and the cone violations (relative to each row's
or cone's size) are below ``accept_tol`` (1e-5) and the relative duality gap below
10 * accept_tol; otherwise the caller gets a SolveError (or InfeasibleError
for a certificate of infeasibility).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from types import SimpleNamespace

import clarabel
import cvxpy as cp
import numpy as np
import scipy.sparse as sp

SOLVED = {"Solved": "optimal", "AlmostSolved": "optimal_inaccurate"}
INFEASIBLE = {"PrimalInfeasible", "AlmostPrimalInfeasible"}


@dataclass(frozen=True)
class ConicResult:
    status: str                 # optimal | optimal_inaccurate | infeasible | failed:<why>
    clarabel_status: str
    iterations: int
    compile_time_s: float
    solver_time_s: float
    objective: float
    max_residual: float         # worst equality residual / cone violation of the point
    rel_gap: float
    attempts: int = 1           # 1 + the retries it took (see RETRIES)
    duals: dict = field(default_factory=dict)   # constraint id -> its dual, as CVXPY shapes it
    point: tuple | None = None  # (x, z) of an accepted point, for ``duals``


def _cones(dims):
    cones = []
    if dims.zero:
        cones.append(clarabel.ZeroConeT(dims.zero))
    if dims.nonneg:
        cones.append(clarabel.NonnegativeConeT(dims.nonneg))
    cones += [clarabel.SecondOrderConeT(int(k)) for k in dims.soc]
    if dims.exp or dims.psd or getattr(dims, "p3d", None):
        raise ValueError("only zero, non-negative and second-order cones are supported")
    return cones


def _violation(residual: np.ndarray, b: np.ndarray, dims) -> float:
    """Largest violation of b - A x in K, relative to the size of each row or cone
    (the model is scaled so that its entries are O(1-100))."""
    worst = 0.0
    zero, nonneg = dims.zero, dims.nonneg
    if zero:
        scale = np.maximum(1.0, np.abs(b[:zero]))
        worst = max(worst, float(np.max(np.abs(residual[:zero]) / scale)))
    if nonneg:
        scale = np.maximum(1.0, np.abs(b[zero:zero + nonneg]))
        worst = max(worst, float(np.max(-residual[zero:zero + nonneg] / scale, initial=0.0)))
    off = zero + nonneg
    socs = np.asarray(dims.soc, dtype=int)
    for k in np.unique(socs):                         # vectorised per cone size
        starts = off + np.concatenate([[0], np.cumsum(socs)[:-1]])[socs == k]
        block = residual[starts[:, None] + np.arange(k)[None, :]]
        gap = np.linalg.norm(block[:, 1:], axis=1) - block[:, 0]
        worst = max(worst, float(np.max(gap / np.maximum(1.0, np.abs(block[:, 0])),
                                        initial=0.0)))
    return worst


# What to try when a solve fails the acceptance test, cheapest first: a longer equilibration
# (Ruiz scaling of the KKT system; measured: a Le Mans solve that stalled without it needed 83
# iterations with iterative refinement), then iterative refinement (slower, but its KKT solves
# are accurate enough where the fast ones stalled).
RETRIES = ({"equilibrate_max_iter": 25}, {"iterative_refinement": True})


def solve(problem: cp.Problem, *, max_iter: int, tol: float, iterative_refinement: bool,
          verbose: bool = False, accept_tol: float = 1e-5,
          duals: Sequence[cp.Constraint] = ()) -> ConicResult:
    """Solve ``problem`` in place (variable values are set when a point is accepted; the
    duals of ``duals`` are in the result's ``duals``).

    A point that fails the acceptance test is solved again with each of ``RETRIES`` in turn
    until one is accepted."""
    t0 = time.perf_counter()
    data, chain, inverse = problem.get_problem_data(cp.CLARABEL, solver_opts={})
    compile_s = time.perf_counter() - t0
    opts = dict(max_iter=max_iter, tol=tol, verbose=verbose, accept_tol=accept_tol,
                iterative_refinement=iterative_refinement)
    res = _solve_once(problem, data, **opts)
    for retry in RETRIES:
        if not res.status.startswith("failed"):
            break
        if all(opts.get(k, None) == v for k, v in retry.items()):
            continue                                  # already solved with this setting
        again = _solve_once(problem, data, **{**opts, **retry})
        res = dataclasses.replace(again, solver_time_s=res.solver_time_s + again.solver_time_s,
                                  iterations=res.iterations + again.iterations,
                                  attempts=res.attempts + 1)
    found = _duals(chain, inverse, duals, res) if duals and res.point is not None else {}
    return dataclasses.replace(res, compile_time_s=compile_s, duals=found, point=None)


def _duals(chain, inverse, constraints: Sequence[cp.Constraint], res: ConicResult) -> dict:
    """The duals of ``constraints`` at an accepted point, by CVXPY's inversion of its own
    compilation (the point handed to it as Clarabel's solution); for a constraint g(x) <= b
    the dual is -d(objective)/db."""
    x, z = res.point
    raw = SimpleNamespace(status="Solved", x=x, z=z, obj_val=res.objective, solve_time=0.0,
                          iterations=res.iterations)
    dual = chain.invert(raw, inverse).dual_vars
    return {c.id: np.asarray(dual[c.id], dtype=float) for c in constraints if c.id in dual}


def _solve_once(problem: cp.Problem, data: dict, *, max_iter: int, tol: float,
                iterative_refinement: bool, verbose: bool, accept_tol: float,
                equilibrate_max_iter: int = 10) -> ConicResult:
    t1 = time.perf_counter()
    a = data["A"].tocsc()
    b, c, dims = np.asarray(data["b"]), np.asarray(data["c"]), data["dims"]
    settings = clarabel.DefaultSettings()
    settings.verbose = verbose
    settings.max_iter = max_iter
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = tol
    settings.iterative_refinement_enable = iterative_refinement
    settings.equilibrate_max_iter = equilibrate_max_iter
    n = a.shape[1]
    q = data.get("P")                   # a quadratic objective term (none in Problems 2 and 3)
    q = sp.csc_matrix((n, n)) if q is None else sp.csc_matrix(q)
    raw = clarabel.DefaultSolver(sp.triu(q, format="csc"), c, a, b, _cones(dims),
                                 settings).solve()
    t2 = time.perf_counter()
    name = str(raw.status)
    x, z = np.asarray(raw.x), np.asarray(raw.z)
    offset = float(data.get("offset", 0.0) or 0.0)
    base = dict(clarabel_status=name, iterations=int(raw.iterations),
                compile_time_s=0.0, solver_time_s=t2 - t1)
    if name in INFEASIBLE:
        return ConicResult(status="infeasible", objective=np.inf, max_residual=np.inf,
                           rel_gap=np.inf, **base)
    if x.size != n or not np.all(np.isfinite(x)):
        return ConicResult(status=f"failed:{name}", objective=np.nan, max_residual=np.inf,
                           rel_gap=np.inf, **base)
    curvature = 0.5 * float(x @ (q @ x))
    primal = float(c @ x) + curvature
    dual = (-float(b @ z) - curvature if z.size == b.size and np.all(np.isfinite(z))
            else -np.inf)
    gap = abs(primal - dual) / max(1.0, abs(primal))
    worst = _violation(b - a @ x, b, dims)
    if name in SOLVED:
        status = SOLVED[name]
    elif worst <= accept_tol and gap <= accept_tol * 10:
        status = "optimal_inaccurate"       # converged in fact; Clarabel's scaled test stalled
    else:
        return ConicResult(status=f"failed:{name}", objective=primal + offset,
                           max_residual=worst, rel_gap=gap, **base)
    columns = data[cp.settings.PARAM_PROB].var_id_to_col
    for var in problem.variables():
        start = columns[var.id]
        var.value = x[start:start + var.size].reshape(var.shape, order="F")
    return ConicResult(status=status, objective=primal + offset, max_residual=worst,
                       rel_gap=gap, point=(x, z), **base)
