"""The energy frontier (race strategy issue, item 3): the best lap time against the energy
allowed per lap, and what one more megajoule is worth at each point.

Each point is Problem 1 (IPOPT) at that budget, started from its neighbour's solution: the
budget is a bound of Problem 1 (26), so one problem serves every point, built once from
Algorithm 1's solution at the first (largest) budget. Its multiplier of the budget is the
slope d lap time / d energy [s/MJ] (``Problem1.sensitivities``), so the frontier's slope and
its sensitivity agree to the curvature between points. The points go from the largest budget
down: the lap only gets harder, and below the least feasible budget every point is
infeasible (the budget only tightens (26)). A point IPOPT does not solve from its neighbour
is solved again from its own Algorithm 1; if IPOPT still fails there, Algorithm 1's lap is
kept with Problem 3's duals (``source`` says which). Without the thermal network
(``thermal`` off) each point is Problem 2, whose duals are exact.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from lap_planner.core.errors import InfeasibleError, SolveError
from lap_planner.core.models.scenario import ThermalScenario, scenario
from lap_planner.core.ocp import OCPSolution, solve_problem2
from lap_planner.core.params import Config, with_overrides
from lap_planner.core.scp import solve_lap
from lap_planner.core.track import Track


@dataclass(frozen=True)
class FrontierPoint:
    energy_budget_J: float
    status: str                        # ok | infeasible | failed (``reason`` says why)
    lap_time_s: float | None = None
    energy_used_J: float | None = None
    energy_s_per_MJ: float | None = None   # d lap time / d budget (<= 0)
    source: str = ""                   # problem1 | problem2 | problem3 (see module docstring)
    iterations: int = 0                # IPOPT's, or the convex solves of Algorithm 1
    reason: str = ""


def _point(energy_J: float, sol: OCPSolution, source: str, iterations: int) -> FrontierPoint:
    sens = sol.sensitivities
    return FrontierPoint(energy_budget_J=energy_J, status="ok", lap_time_s=sol.lap_time_s,
                         energy_used_J=sol.energy_used_J,
                         energy_s_per_MJ=None if sens is None else sens.energy_s_per_MJ,
                         source=source, iterations=iterations)


def energy_frontier(track: Track, cfg: Config, thermal: ThermalScenario | str,
                    energies_J: Sequence[float],
                    progress: Callable[[str], None] | None = None) -> list[FrontierPoint]:
    """One point per budget of ``energies_J`` [J], in the order given."""
    say = progress or (lambda msg: None)
    thermal = scenario(thermal)
    order = sorted(range(len(energies_J)), key=lambda k: -energies_J[k])
    points: dict[int, FrontierPoint] = {}
    problem, x = None, None
    for done, k in enumerate(order, 1):
        energy = float(energies_J[k])
        at = with_overrides(cfg, {"battery.energy_budget_J": energy})
        if any(p.status == "infeasible" and p.energy_budget_J > energy
               for p in points.values()):
            points[k] = FrontierPoint(energy, "infeasible",
                                      reason="below a budget already infeasible")
        else:
            try:
                if not thermal.constrained:
                    points[k] = _point(energy, solve_problem2(track, at), "problem2", 1)
                else:
                    points[k], problem, x = _problem1_point(track, at, thermal, problem, x)
            except InfeasibleError as exc:
                points[k] = FrontierPoint(energy, "infeasible", reason=str(exc).splitlines()[0])
            except SolveError as exc:
                points[k] = FrontierPoint(energy, "failed", reason=str(exc).splitlines()[0])
        p = points[k]
        say(f"frontier {done}/{len(order)}: {energy / 1e6:g} MJ: " + (
            f"lap {p.lap_time_s:.3f} s, {p.energy_s_per_MJ:+.4f} s/MJ ({p.source})"
            if p.status == "ok" else f"{p.status} ({p.reason})"))
    return [points[k] for k in range(len(energies_J))]


def _problem1_point(track: Track, cfg: Config, thermal: ThermalScenario, problem, x):
    """Problem 1 at ``cfg``'s budget from the neighbour's solution ``x`` (None: from this
    budget's Algorithm 1, building ``problem`` if there is none yet)."""
    from lap_planner.core.nlp import Problem1
    energy = cfg.battery.energy_budget_J
    if problem is not None and x is not None:
        problem.set_energy_budget(energy)
        res = problem.solve(x)
        if res.solution is not None:
            return _point(energy, res.solution, "problem1", res.iterations), problem, res.x
    lap = solve_lap(track, cfg, thermal)          # raises InfeasibleError below the least
    if problem is None:
        problem = Problem1(track, cfg, thermal, track.v_max_mps(cfg.vehicle, cfg.mass_kg),
                           averaged=lap.solution.profile.averaged)
    problem.set_energy_budget(energy)
    res = problem.solve(problem.start_from(lap.solution))
    if res.solution is not None:
        return _point(energy, res.solution, "problem1", res.iterations), problem, res.x
    return _point(energy, lap.solution, "problem3", len(lap.history)), problem, None


def slopes(points: Sequence[FrontierPoint]) -> list[tuple[float, float, float]]:
    """Between neighbouring solved points (by budget): (midpoint budget [J], the frontier's
    own slope [s/MJ], the mean of the two points' sensitivities [s/MJ]); for a lap time
    quadratic in the budget the two are equal."""
    ok = sorted((p for p in points if p.status == "ok" and p.energy_s_per_MJ is not None),
                key=lambda p: p.energy_budget_J)
    return [(0.5 * (a.energy_budget_J + b.energy_budget_J),
             (b.lap_time_s - a.lap_time_s) / ((b.energy_budget_J - a.energy_budget_J) / 1e6),
             0.5 * (a.energy_s_per_MJ + b.energy_s_per_MJ)) for a, b in zip(ok, ok[1:])]


def energy_span(text: str, where: str = "--energy-mj") -> np.ndarray:
    """``A:B:N`` [MJ] -> N budgets [J] from A to B (ValueError naming the option)."""
    parts = text.split(":")
    try:
        low, high, n = float(parts[0]), float(parts[1]), int(parts[2])
        ok = len(parts) == 3 and 0 < low < high < 1e3 and 2 <= n <= MAX_POINTS
    except (ValueError, IndexError):
        ok = False
    if not ok:
        raise ValueError(f"{where} {text}: allowed: A:B:N, budgets from A to B MJ (0 < A < B "
                         f"< 1000) at N points (2 to {MAX_POINTS})")
    return np.linspace(low, high, n) * 1e6


MAX_POINTS = 200
