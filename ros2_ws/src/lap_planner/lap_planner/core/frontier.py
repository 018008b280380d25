"""Frontiers (race strategy issue, item 3): the best lap time against one bound of the problem,
the energy allowed per lap (``EnergyAxis``) or a node's temperature limit (``LimitAxis``),
and what one more unit of it is worth at each point.

Each point is Problem 1 (IPOPT) at that value, started from its neighbour's solution and
multipliers (IPOPT's warm start): both are bounds of Problem 1 ((26), (18)), so one problem
serves every point (``Problem1.set_bounds``), built once from Algorithm 1's solution at the
first value. Its multiplier of the bound is the slope d lap time / d value
(``Problem1.sensitivities``), so a frontier's slope and its sensitivity agree to the
curvature between points. The points go from the largest value down: the lap only gets
harder, and below a value found infeasible every point is infeasible (a smaller value only
tightens the bound). A point IPOPT does not solve from its neighbour is solved again from
its own Algorithm 1; if IPOPT still fails there, Algorithm 1's lap is kept with Problem 3's
duals (``source`` says which). Where the neighbour's bound did not bind, its lap is carried
over without a solve (``source`` carried: ``Problem1.carried``, its battery run again from the
new budget) when it holds every row and bound there: a tighter bound only removes laps, so
one as fast as the looser problem's best is the tighter one's best too. Without the thermal
network (``thermal`` off) each point is Problem 2, whose duals are exact."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from lap_planner.core.errors import InfeasibleError, SolveError
from lap_planner.core.models.scenario import ThermalScenario, scenario
from lap_planner.core.ocp import OCPSolution, solve_problem2
from lap_planner.core.params import NODE_NAMES, Config, with_overrides
from lap_planner.core.scp import solve_lap
from lap_planner.core.track import Track

MAX_POINTS = 200


@dataclass(frozen=True)
class EnergyAxis:
    """The energy budget per lap [J]; its price d lap time / d budget [s/MJ]."""

    column = "energy_budget_J"
    price_column = "energy_s_per_MJ"
    unit, scale, low, high = "MJ", 1e6, 0.0, 1e3          # as written on the command line
    name = "energy budget per lap"

    @staticmethod
    def key() -> str:
        return "battery.energy_budget_J"

    @staticmethod
    def price(sol: OCPSolution) -> float | None:
        return None if sol.sensitivities is None else sol.sensitivities.energy_s_per_MJ


@dataclass(frozen=True)
class LimitAxis:
    """A node's temperature limit [degC]; its price d lap time / d limit [s/K]."""

    node: str
    price_column = "limit_s_per_K"
    unit, scale, low, high = "degC", 1.0, 0.0, 400.0

    @property
    def column(self) -> str:
        return f"limit_{self.node}_degC"

    @property
    def name(self) -> str:
        return f"{self.node} limit"

    def key(self) -> str:
        return f"thermal.limit_degC.{self.node}"

    def price(self, sol: OCPSolution) -> float | None:
        s = sol.sensitivities
        return None if s is None else float(s.limit_s_per_K[NODE_NAMES.index(self.node)])


Axis = EnergyAxis | LimitAxis


@dataclass(frozen=True)
class FrontierPoint:
    value: float                       # the axis' value, SI (J or degC)
    status: str                        # ok | infeasible | failed (``reason`` says why)
    lap_time_s: float | None = None
    energy_used_J: float | None = None
    price: float | None = None         # d lap time / d value, per the axis' unit (<= 0)
    source: str = ""                   # problem1 | carried | problem2 | problem3 (docstring)
    iterations: int = 0                # IPOPT's, or the convex solves of Algorithm 1
    reason: str = ""


def frontier(track: Track, cfg: Config, thermal: ThermalScenario | str, axis: Axis,
             values: Sequence[float],
             progress: Callable[[str], None] | None = None) -> list[FrontierPoint]:
    """One point per value of ``values`` (SI), in the order given."""
    say = progress or (lambda msg: None)
    thermal = scenario(thermal)
    if isinstance(axis, LimitAxis) and not thermal.constrained:
        raise ValueError("a limit frontier needs the thermal network (cold-start or long-run)")
    order = sorted(range(len(values)), key=lambda k: -values[k])
    points: dict[int, FrontierPoint] = {}
    problem, last = None, None
    for done, k in enumerate(order, 1):
        value = float(values[k])
        at = with_overrides(cfg, {axis.key(): value})
        if any(p.status == "infeasible" and p.value > value for p in points.values()):
            points[k] = FrontierPoint(value, "infeasible",
                                      reason=f"below a {axis.name} already infeasible")
        else:
            try:
                if not thermal.constrained:
                    points[k] = _point(axis, value, solve_problem2(track, at), "problem2", 1)
                else:
                    points[k], problem, last = _problem1_point(track, at, thermal, axis,
                                                               value, problem, last)
            except InfeasibleError as exc:
                points[k] = FrontierPoint(value, "infeasible", reason=str(exc).splitlines()[0])
            except SolveError as exc:
                points[k] = FrontierPoint(value, "failed", reason=str(exc).splitlines()[0])
        p = points[k]
        say(f"frontier {done}/{len(order)}: {value / axis.scale:g} {axis.unit}: " + (
            f"lap {p.lap_time_s:.3f} s, {p.price:+.4f} s per {axis.unit.replace('degC', 'K')}"
            f" ({p.source})" if p.status == "ok" else f"{p.status} ({p.reason})"))
    return [points[k] for k in range(len(values))]


def _point(axis: Axis, value: float, sol: OCPSolution, source: str, iterations: int
           ) -> FrontierPoint:
    return FrontierPoint(value=value, status="ok", lap_time_s=sol.lap_time_s,
                         energy_used_J=sol.energy_used_J, price=axis.price(sol), source=source,
                         iterations=iterations)


def _problem1_point(track: Track, cfg: Config, thermal: ThermalScenario, axis: Axis,
                    value: float, problem, last):
    """Problem 1 with ``cfg``'s bounds from the neighbour's solution and multipliers
    ``last`` (an NLPResult; None: from this value's Algorithm 1, building ``problem`` if there
    is none yet)."""
    from lap_planner.core.nlp import Problem1
    if problem is not None and last is not None:
        problem.set_bounds(cfg)
        if axis.price(last.solution) == 0.0:      # the neighbour's bound did not bind
            x = problem.carried(last.x)
            if x is not None:
                sol = dataclasses.replace(problem.to_solution(x), sensitivities=(
                    problem.sensitivities(x, last.lam_x, last.lam_g)))
                return (_point(axis, value, sol, "carried", 0), problem,
                        dataclasses.replace(last, x=x, solution=sol))
        res = problem.solve(last.x, multipliers=last)
        if res.solution is not None:
            return _point(axis, value, res.solution, "problem1", res.iterations), problem, res
    lap = solve_lap(track, cfg, thermal)          # raises InfeasibleError below the least
    if problem is None:
        problem = Problem1(track, cfg, thermal, track.v_max_mps(cfg.vehicle, cfg.mass_kg),
                           averaged=lap.solution.profile.averaged)
    else:
        problem.set_bounds(cfg)
    res = problem.solve(problem.start_from(lap.solution))
    if res.solution is not None:
        return _point(axis, value, res.solution, "problem1", res.iterations), problem, res
    return _point(axis, value, lap.solution, "problem3", len(lap.history)), problem, None


def slopes(points: Sequence[FrontierPoint], scale: float = 1.0
           ) -> list[tuple[float, float, float]]:
    """Between neighbouring solved points (by value): (midpoint value, the frontier's own
    slope and the mean of the two points' prices, both per ``scale`` of the value); for a
    lap time quadratic in the value the two are equal."""
    ok = sorted((p for p in points if p.status == "ok" and p.price is not None),
                key=lambda p: p.value)
    return [(0.5 * (a.value + b.value), (b.lap_time_s - a.lap_time_s) / ((b.value - a.value)
                                                                         / scale),
             0.5 * (a.price + b.price)) for a, b in zip(ok, ok[1:])]


def parse_span(text: str, axis: Axis, where: str) -> np.ndarray:
    """``A:B:N`` in the axis' unit -> N values (SI) from A to B (ValueError naming
    ``where``)."""
    parts = text.split(":")
    try:
        low, high, n = float(parts[0]), float(parts[1]), int(parts[2])
        ok = len(parts) == 3 and axis.low < low < high < axis.high and 2 <= n <= MAX_POINTS
    except (ValueError, IndexError):
        ok = False
    if not ok:
        raise ValueError(f"{where}: allowed: A:B:N, values from A to B {axis.unit} "
                         f"({axis.low:g} < A < B < {axis.high:g}) at N points (2 to "
                         f"{MAX_POINTS})")
    return np.linspace(low, high, n) * axis.scale
