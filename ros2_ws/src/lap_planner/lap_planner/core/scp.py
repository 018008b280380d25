"""Algorithm 1 (thesis II-F): sequential convex programming on the speed profile.

    vbar <- v of Problem 2
    repeat: solve Problem 3 at vbar; stop when max |v - vbar| < eps_v; vbar <- v
    (a loss table over the motor speed (16) read at vbar and a ratio gamma_bar iterated alike,
    until the heat the reading at gamma_bar charges is that of the plan's own ratio, and a
    temperature factor of (16) read at the previous solve's temperatures thetabar)

v is taken as 1 / (dt/ds) of each solve (where the motor-speed limit binds, E_kin and the
dt/ds*v >= 1 cone may be slack; the lethargy is the speed the lap time sees). Each Problem 3 is
rebuilt with the new vbar: at N = 1360 building and canonicalising take about 0.15 s against
more than a second in Clarabel (see the benchmark), so CVXPY Parameters (DPP) do not pay.

The result reports temperatures from a re-simulation of the network along the solution with
the exact losses (``models.thermal.simulate``), not the relaxed SOCP variables.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from lap_planner.core.errors import SolveError
from lap_planner.core.models import motor as mt
from lap_planner.core.models import thermal as tn
from lap_planner.core.models.scenario import ThermalScenario, scenario
from lap_planner.core.models.transmission import transmission
from lap_planner.core.ocp import (Layout, OCPSolution, averaged_along, solve_problem2,
                                  solve_problem3)
from lap_planner.core.params import NODE_NAMES, Config, with_overrides
from lap_planner.core.track import Track

if TYPE_CHECKING:
    from lap_planner.core.nlp import NLPResult

LIMIT_MARGIN_DEGC = 0.5          # a node within this of its limit is "limiting"


@dataclass(frozen=True)
class Iteration:
    lap_time_s: float
    dv_inf_mps: float | None      # None for the first solve (Problem 2)
    solver_status: str
    solve_time_s: float           # wall time of this solve (build + compile + Clarabel)
    solver_time_s: float          # inside Clarabel
    build_time_s: float           # CVXPY expressions + canonicalisation
    solver_iterations: int
    design_ratio: float


@dataclass(frozen=True)
class LapResult:
    """A solved lap: the final convex solution and how it was reached."""

    solution: OCPSolution
    thermal: ThermalScenario
    converged: bool
    history: tuple[Iteration, ...]
    wall_time_s: float
    temperatures_degC: np.ndarray          # (6, N+1) re-simulated, exact losses
    planned_temperatures_degC: np.ndarray | None   # (6, N+1) the SOCP's own, None for off
    speeds_mps: tuple[np.ndarray, ...] = ()  # v of every solve (Problem 2, then Problem 3s)

    @property
    def max_temperature_degC(self) -> dict[str, float]:
        return {n: float(np.max(self.temperatures_degC[i])) for i, n in enumerate(NODE_NAMES)}

    def limiting_node(self, cfg: Config) -> str | None:
        """The node that reaches its planned limit (within 0.5 degC; the limit less its
        thermal margin), the closest one if several; None if no node does (without thermal
        constraints: one that exceeds it)."""
        margin = tn.planning_limits_degC(cfg.thermal) - np.max(self.temperatures_degC, axis=1)
        i = int(np.argmin(margin))
        return NODE_NAMES[i] if margin[i] <= LIMIT_MARGIN_DEGC else None


class Anderson:
    """Anderson acceleration of the fixed point vbar = G(vbar) of Algorithm 1.

    With memory 0 this is the thesis' plain iteration vbar <- v. Otherwise the next vbar
    combines the last m+1 solves so that their residuals v - vbar cancel in least squares
    (type-II Anderson mixing). The map is a contraction with an oscillating lap time (its
    dominant eigenvalue is negative), which is where mixing pays most. A step is kept
    inside [lower, v_max] and falls back to the plain iterate when the residual grew."""

    def __init__(self, memory: int, lower: float, upper: np.ndarray):
        self.memory, self.lower, self.upper = memory, lower, upper
        self.xs: list[np.ndarray] = []
        self.gs: list[np.ndarray] = []

    def next(self, x: np.ndarray, g: np.ndarray) -> np.ndarray:
        if self.memory == 0:
            return g
        f = g - x
        if self.xs and np.max(np.abs(f)) > np.max(np.abs(self.gs[-1] - self.xs[-1])):
            self.xs, self.gs = [], []                     # residual grew: restart mixing
        self.xs.append(x)
        self.gs.append(g)
        self.xs, self.gs = self.xs[-(self.memory + 1):], self.gs[-(self.memory + 1):]
        if len(self.xs) == 1:
            return g
        fs = np.array([gi - xi for xi, gi in zip(self.xs, self.gs)])
        d_f = (fs[1:] - fs[:-1]).T                          # (N, m)
        d_g = (np.array(self.gs[1:]) - np.array(self.gs[:-1])).T
        gamma, *_ = np.linalg.lstsq(d_f, fs[-1], rcond=None)
        return np.clip(g - d_g @ gamma, self.lower, self.upper)


def _record(sol: OCPSolution, dv: float | None) -> Iteration:
    st = sol.stats
    return Iteration(lap_time_s=sol.lap_time_s, dv_inf_mps=dv, solver_status=st.status,
                     solve_time_s=st.wall_time_s, solver_time_s=st.solver_time_s,
                     build_time_s=st.build_time_s + st.compile_time_s,
                     solver_iterations=st.iterations, design_ratio=sol.design_ratio)


def motor_operating_point(sol: OCPSolution, cfg: Config):
    """Speed [m/s], motor speed [rad/s] and power per motor [W] along a solution, (N,) each."""
    p = sol.profile
    return p.v_mps, p.omega_m_radps, p.P_m_W / cfg.motor.count


def resimulate(sol: OCPSolution, cfg: Config, initial: ThermalScenario) -> np.ndarray:
    """Node temperatures [degC], (6, N+1), from the network along the solution's operating
    point, from the scenario's start (cold: the coolant temperature, long run: periodic)."""
    v, w, p = motor_operating_point(sol, cfg)
    cell = sol.profile.cell_m
    theta0 = initial.start_temperature_degC(cfg.thermal, cell, v, w, p)
    return tn.simulate(cfg.thermal, cell, v, w, p, theta0)


READINGS = ("held", "linear")


def reintegrate(track: Track, cfg: Config, result: LapResult, reading: str,
                step_m: float = 1.0) -> np.ndarray:
    """The network integrated along a plan (solved on ``track``) on a uniform grid of
    ``step_m`` [m] from the plan's start temperatures, the car's speed linear in s between
    the nodes and its inputs (motor force and ratio) read as ``held`` (each node's until the
    next node) or ``linear``; returns the temperatures at the plan's nodes and the line
    [degC], (6, N+1), to set against the plan's own (``LapResult.temperatures_degC``)."""
    if reading not in READINGS:
        raise ValueError(f"reading {reading!r}; allowed: " + ", ".join(READINGS))
    p, length = result.solution.profile, track.length_m
    n = max(4, int(round(length / step_m)))
    s = np.arange(n) * (length / n)
    v = track.at(p.v_mps, s)
    if reading == "linear":
        force, gamma = track.at(p.F_m_N, s), track.at(p.gamma, s)
    else:
        node = np.searchsorted(track.s_m, s + 1e-9 * step_m, side="right") - 1
        force, gamma = p.F_m_N[node], p.gamma[node]
    omega, p_m = mt.wheel_ratio(cfg, gamma) * v, force * v / cfg.motor.count
    theta = tn.simulate(cfg.thermal, length / n, v, omega, p_m, result.temperatures_degC[:, 0])
    nodes = np.append(p.s_m, length)
    return np.array([np.interp(nodes, np.append(s, length), row) for row in theta])


def table_reading_error(cfg: Config, profile, gammabar: np.ndarray) -> float:
    """How far a loss table's reading at the ratio ``gammabar`` (what Problem 3 was given) is
    from its reading at the plan's own ratio: per node, sum over the lap of |P_i(omega_bar)
    - P_i(omega)| dt over the lap's heat sum P_i(omega) dt, at the plan's power and
    temperatures; the largest over the nodes. Where the ratio is free to move without
    changing the losses (a CVT coasting, a flat stretch of the table) it may move on: what
    must settle is the heat the plan was charged."""
    th, p = cfg.thermal, profile
    per_motor = p.P_m_W / cfg.motor.count
    theta = p.theta_degC[:, :-1]
    own = mt.node_losses_W(th, p.omega_m_radps, per_motor, theta)
    read = mt.node_losses_W(th, mt.wheel_ratio(cfg, gammabar) * p.v_mps, per_motor, theta)
    heat = np.maximum(own @ p.dt_s, 1e-12)
    return float(np.max((np.abs(read - own) @ p.dt_s) / heat))


FREEZE_AVERAGED_AFTER = 2      # Problem 3 iterations whose vbar add cells to average


def solve_lap(track: Track, cfg: Config, thermal: ThermalScenario | str = "off",
              progress: Callable[[str], None] | None = None,
              layout: Layout | None = None, start: LapResult | None = None) -> LapResult:
    """Problem 2 (``thermal='off'``) or Algorithm 1 (``cold-start`` / ``long-run`` or a
    ``FromState``), on a stint's ``layout`` (``ocp.Layout``: a ``Track.repeated`` grid's
    battery budgets, one per lap or one for all, and its ends; default: one lap's).
    ``start``: a solution on the same grid whose speed, ratio and temperatures Algorithm 1
    starts from instead of Problem 2's (a neighbouring scenario's; it saves the first
    iterations).

    Raises InfeasibleError/SolveError from a failed solve; a run that does not converge
    within ``algorithm.max_iterations`` returns ``converged=False`` with its last iterate."""
    thermal = scenario(thermal)
    say = progress or (lambda msg: None)
    t0 = time.perf_counter()
    v_max = track.v_max_mps(cfg.vehicle, cfg.mass_kg)
    history, speeds = [], []
    if start is None or not thermal.constrained:
        sol = solve_problem2(track, cfg, layout)
        history.append(_record(sol, None))
        speeds.append(sol.profile.v_mps)
        say(f"Problem 2: lap {sol.lap_time_s:.3f} s in {sol.stats.wall_time_s:.2f} s")
    else:
        sol = start.solution
    if not thermal.constrained:        # the network along Problem 2's lap, from a cold start
        temps = resimulate(sol, cfg, thermal)
        return LapResult(solution=sol, thermal=thermal, converged=True, history=tuple(history),
                         wall_time_s=time.perf_counter() - t0, temperatures_degC=temps,
                         planned_temperatures_degC=None, speeds_mps=tuple(speeds))
    alg = cfg.algorithm
    vbar = sol.profile.v_mps
    converged = False
    # with a loss table over the motor speed (16), the ratio it is read at is a second fixed
    # point: mixed with the speed (as gamma * a typical speed, so that both weigh alike)
    table = cfg.thermal.losses.speed_dependent
    n, gbar, (g_lo, g_hi) = track.n_points, sol.profile.gamma, transmission(cfg).ratio_span()
    v_ref = float(np.mean(vbar))
    accel = Anderson(alg.anderson_memory, lower=np.concatenate(
        [np.full(n, 0.5 * np.min(vbar)), np.full(n, g_lo * v_ref)]),
        upper=np.concatenate([v_max, np.full(n, g_hi * v_ref)]))
    # with a temperature factor in the losses, the temperatures it is read at are a third
    # fixed point, iterated plainly (a weak coupling: 0.4 % of a winding's loss per K),
    # starting from Problem 2's lap re-simulated from the coolant's temperature and held
    # within the planning limits (its periodic state may not exist: a lap that overheats
    # heats the copper, which then loses more)
    hot = cfg.thermal.losses.temperature_dependent
    tbar = None
    if hot:
        tbar = (resimulate(sol, cfg, scenario("cold-start")) if start is None
                else start.solution.profile.theta_degC)[:, :-1]
        tbar = np.minimum(tbar, tn.planning_limits_degC(cfg.thermal)[:, None])
    averaged = np.zeros(track.n_points)
    for k in range(1, alg.max_iterations + 1):
        # the cells averaged: those of the first two speed profiles (Problem 2's and the first
        # Problem 3's, where the braking points settle), then fixed, so that the iteration
        # converges to one problem's fixed point (a set that followed each vbar could
        # alternate between two, and a growing one slows the last iterations)
        if k <= FREEZE_AVERAGED_AFTER:
            averaged = np.maximum(averaged, averaged_along(track, cfg, vbar))
        sol = solve_problem3(track, cfg, thermal, vbar, v_max_mps=v_max, averaged=averaged,
                             gammabar=gbar, thetabar=tbar, layout=layout)
        v, gamma = sol.profile.v_mps, sol.profile.gamma
        dv = float(np.max(np.abs(v - vbar)))
        d_loss = table_reading_error(cfg, sol.profile, gbar) if table else 0.0
        d_theta = 0.0
        if hot:
            theta = sol.profile.theta_degC[:, :-1]
            d_theta, tbar = float(np.max(np.abs(theta - tbar))), theta
        history.append(_record(sol, dv))
        speeds.append(v)
        say(f"Problem 3 iteration {k}: lap {sol.lap_time_s:.3f} s, max|v - vbar| = "
            f"{dv:.2e} m/s" + (f", table read {100 * d_loss:.3f} % off" if table else "")
            + (f", max|theta - thetabar| = {d_theta:.2f} degC" if hot else "")
            + f", {sol.stats.wall_time_s:.2f} s")
        if not np.all(np.isfinite(v)):
            raise SolveError(f"Problem 3 iteration {k} returned a non-finite speed profile")
        if (dv < alg.tolerance_mps and d_theta < alg.tolerance_degC
                and d_loss < alg.tolerance_loss_fraction):
            converged = True
            break
        mixed = accel.next(np.concatenate([vbar, gbar * v_ref]),
                           np.concatenate([v, (gamma if table else gbar) * v_ref]))
        vbar, gbar = mixed[:n], mixed[n:] / v_ref
    temps = resimulate(sol, cfg, thermal)
    return LapResult(solution=sol, thermal=thermal, converged=converged,
                     history=tuple(history), wall_time_s=time.perf_counter() - t0,
                     temperatures_degC=temps,
                     planned_temperatures_degC=sol.profile.theta_degC,
                     speeds_mps=tuple(speeds))


def margin_cost_s(track: Track, cfg: Config, result: LapResult) -> float | None:
    """What the thermal margins cost [s]: the lap time of ``result`` less that of Problem 3
    at its own speed with no margins (a difference at the fixed point, first order in the
    margins); None without a thermal network or without margins."""
    if not result.thermal.constrained or not np.any(tn.margins_degC(cfg.thermal) > 0):
        return None
    free = with_overrides(cfg, {"thermal.margin_floor_degC": 0.0,
                                **{f"thermal.margin_degC.{n}": 0.0 for n in NODE_NAMES}})
    sol = solve_problem3(track, free, result.thermal, result.solution.profile.v_mps,
                         v_max_mps=track.v_max_mps(cfg.vehicle, cfg.mass_kg),
                         averaged=result.solution.profile.averaged,
                         gammabar=result.solution.profile.gamma,
                         thetabar=result.solution.profile.theta_degC[:, :-1])
    return float(result.solution.lap_time_s - sol.lap_time_s)


@dataclass(frozen=True)
class Refined:
    """Algorithm 1 followed by Problem 1 (``--nlp``)."""

    convex: LapResult               # what Algorithm 1 found (always kept)
    nlp: NLPResult                # what IPOPT did
    lap: LapResult | None           # the NLP solution with re-simulated temperatures, if any


def refine_with_nlp(track: Track, cfg: Config, convex: LapResult,
                    progress: Callable[[str], None] | None = None) -> Refined:
    """Problem 1 with IPOPT, started from Algorithm 1's solution (thesis IV). A failed or
    unfinished NLP never replaces the convex result: ``lap`` is then None."""
    from lap_planner.core.nlp import Problem1
    say = progress or (lambda msg: None)
    v_max = track.v_max_mps(cfg.vehicle, cfg.mass_kg)
    problem = Problem1(track, cfg, convex.thermal, v_max,
                       averaged=convex.solution.profile.averaged)
    res = problem.solve(problem.start_from(convex.solution))
    say(f"Problem 1 (IPOPT): {res.return_status} after {res.iterations} iterations, lap "
        f"{res.lap_time_s:.3f} s, setup {res.setup_time_s:.2f} s, solve {res.solve_time_s:.2f} s")
    if res.solution is None:
        return Refined(convex=convex, nlp=res, lap=None)
    temps = resimulate(res.solution, cfg, convex.thermal)
    lap = LapResult(solution=res.solution, thermal=convex.thermal, converged=True,
                    history=convex.history, wall_time_s=res.setup_time_s + res.solve_time_s,
                    temperatures_degC=temps,
                    planned_temperatures_degC=res.solution.profile.theta_degC,
                    speeds_mps=(res.solution.profile.v_mps,))
    return Refined(convex=convex, nlp=res, lap=lap)
