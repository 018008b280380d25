"""Stints (race strategy issue, item 1): N laps planned together, the motor's temperatures
carried from each lap into the next, the battery drawing on a budget per lap (the rule of a
single lap) or on one budget for the stint.

Two methods, as types:

- ``Stacked``: Algorithm 1 on the N laps end to end (``Track.repeated``): one Problem 3 of
  N times the nodes per iteration, the network continuous across the lines, the battery's
  chain restarting at each line (``Allotment.per_lap``) or running through (``Allotment.total``).
  Exact (the stint's optimum at the grid), and the reference of the others; its cost grows
  with N (a Problem 3 of 10 Le Mans laps at 30 m takes about 7 s, against 0.7 s for one lap).
- ``Independent``: every lap planned alone, as the planner node does today: from the state
  the lap before left, to a state no hotter than the long-run lap's start (from which the
  periodic lap can run for ever: the network is monotone, so it stays sustainable), with the
  lap's own energy. "N independently planned laps", the baseline a stint plan must beat.
  A free end for every lap instead (each the fastest it can be) is not a plan: it leaves a
  node at its limit where its neighbours still heat it, and a later lap has no feasible plan
  (it happens on Le Mans at 30 m).

The design ratio (FGT gamma_1, CVT gamma_max) is one for the stint: fixed in the config, or
chosen by the stacked solve over the stint, by the independent laps from the long-run lap.
Every method reports the stint re-simulated in one piece along its plan with the exact
losses (``models.thermal.simulate``) from the start state.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from lap_planner.core.errors import ConfigError
from lap_planner.core.models import thermal as tn
from lap_planner.core.models.battery import Allotment
from lap_planner.core.models.scenario import FromState, scenario
from lap_planner.core.models.transmission import transmission
from lap_planner.core.ocp import Entry, Layout, OCPSolution, Profile
from lap_planner.core.params import NODE_NAMES, Config
from lap_planner.core.race_control import MIN_CAP_MPS, SpeedCap
from lap_planner.core.scp import LapResult, motor_operating_point, solve_lap
from lap_planner.core.signals import StintTargets
from lap_planner.core.track import MAX_NODES, Track

MAX_LAPS = 100
TARGET_BINDS_K = 2.0       # a node the plan takes this close to its limit is held to the plan


@dataclass(frozen=True)
class StintLap:
    """One lap of a stint, from the stint's re-simulation."""

    lap_time_s: float
    energy_used_J: float
    start_temperature_degC: np.ndarray      # (6,)
    end_temperature_degC: np.ndarray        # (6,)
    max_temperature_degC: np.ndarray        # (6,)


@dataclass(frozen=True)
class Solve:
    """One Algorithm 1 run of a method: what it planned and how long it took."""

    label: str
    iterations: int
    converged: bool
    wall_time_s: float


@dataclass(frozen=True)
class StintResult:
    """A planned stint: ``lap`` is the whole stint as one lap on ``track`` (the stint's grid,
    ``Track.repeated``), its temperatures re-simulated from ``start_degC``."""

    method: str
    track: Track
    lap_nodes: int
    lap: LapResult
    laps: tuple[StintLap, ...]
    solves: tuple[Solve, ...]
    wall_time_s: float
    allotment: Allotment
    energy_J: np.ndarray             # what the battery gives over each cell of the stint [J]

    @property
    def total_time_s(self) -> float:
        return float(sum(lap.lap_time_s for lap in self.laps))

    @property
    def converged(self) -> bool:
        return self.lap.converged                # every solve of the method converged

    @property
    def lap_index(self) -> np.ndarray:
        """The lap (1-based) of every node of the stint, (N laps * nodes,)."""
        return np.repeat(np.arange(1, len(self.laps) + 1), self.lap_nodes)


Say = Callable[[str], None]


def _solve(label: str, track: Track, cfg: Config, thermal, say: Say, solves: list,
           **kw) -> LapResult:
    say(f"{label}:")
    r = solve_lap(track, cfg, thermal, progress=lambda m: say("  " + m), **kw)
    solves.append(Solve(label, len(r.history), r.converged, r.wall_time_s))
    return r


def _with_ratio(cfg: Config, result: LapResult) -> Config:
    """``cfg`` with the design ratio fixed at the one ``result`` chose (one car, one ratio)."""
    return transmission(cfg).fixing_ratio(cfg, result.solution.design_ratio)


def _state(cfg: Config, theta_degC: np.ndarray) -> np.ndarray:
    """A planned state of the network (6,) [degC] within the planning limits (a solve's
    tolerance may leave it a hair above)."""
    return np.minimum(theta_degC, tn.planning_limits_degC(cfg.thermal))


class Method:
    name = ""
    energy_totals = True        # whether it plans a stint budget (``Allotment.total``)
    neutralises = True          # whether it plans a neutralisation (a cap, an entry speed)

    def plan(self, track: Track, grid: Track, cfg: Config, laps: int, start_degC: np.ndarray,
             layout: Layout, say: Say, solves: list) -> list[LapResult] | LapResult:
        """The stint's laps of ``track`` (one LapResult per lap, or one on ``grid``, the
        stint's: ``track.repeated``, capped by a neutralisation, with its ``layout``); the
        per-lap methods take ``battery.energy_budget_J`` for every lap."""
        raise NotImplementedError


class Stacked(Method):
    name = "stacked"

    def plan(self, track, grid, cfg, laps, start_degC, layout, say, solves):
        return _solve(f"the {laps} laps as one problem ({grid.n_points} nodes)", grid, cfg,
                      FromState(start_degC), say, solves, layout=layout)


class Independent(Method):
    name = "independent"
    energy_totals = neutralises = False

    def plan(self, track, grid, cfg, laps, start_degC, layout, say, solves):
        run = _solve("the long-run lap (the end state of every lap)", track, cfg,
                     scenario("long-run"), say, solves)
        cfg = _with_ratio(cfg, run)
        end = _state(cfg, run.planned_temperatures_degC[:, 0])
        out, theta, prev = [], start_degC, run
        for k in range(1, laps + 1):
            r = _solve(f"lap {k} alone", track, cfg, FromState(theta, end_max_degC=end), say,
                       solves, start=prev)
            out.append(r)
            theta, prev = _state(cfg, r.planned_temperatures_degC[:, -1]), r
        return out


METHODS = {m.name: m for m in (Stacked(), Independent())}


def _allotment(cfg: Config, lap_nodes: int, laps: int, stint_budget_J: float | None,
               full_J: float | None) -> Allotment:
    if stint_budget_J is None:
        return Allotment.per_lap(cfg, [k * lap_nodes for k in range(laps)])
    return Allotment.total(cfg, stint_budget_J, full_J)


@dataclass(frozen=True)
class NeutralisedLap:
    """Race control's speed ``cap`` (``core.race_control.SpeedCap``) on lap ``lap``
    (1-based) of a stint. The stint's v_max is capped there, the braking into it included."""

    lap: int
    cap: SpeedCap

    def cap_on(self, track: Track, laps: int) -> np.ndarray:
        """The cap on the stint's grid of ``laps`` laps of ``track`` (inf elsewhere)."""
        cap = np.full((laps, track.n_points), np.inf)
        cap[self.lap - 1] = self.cap.on(track.s_m)
        return cap.reshape(-1)


def _joined(laps: list[LapResult], track: Track) -> OCPSolution:
    """One solution on the stint's grid from the laps' solutions on the lap's."""
    ps = [r.solution.profile for r in laps]
    length, n = track.length_m, track.n_points

    def cat(name):
        return np.concatenate([np.broadcast_to(getattr(p, name), (n,)) for p in ps])

    def cat_nodes(name):                      # (6, N+1) per lap: the nodes, then the end
        return np.concatenate([getattr(p, name)[:, :-1] for p in ps]
                              + [getattr(ps[-1], name)[:, -1:]], axis=1)

    names = ("cell_m", "dtds_spm", "v_mps", "v_max_mps", "E_kin_J", "F_m_N", "gamma",
             "omega_m_radps", "F_dc_N", "F_b_N", "F_i_N", "E_b_J", "averaged")
    profile = Profile(s_m=np.concatenate([p.s_m + k * length for k, p in enumerate(ps)]),
                      **{k: cat(k) for k in names},
                      theta_degC=cat_nodes("theta_degC"),
                      node_losses_W=np.concatenate([p.node_losses_W for p in ps], axis=1),
                      midpoint_losses_W=np.concatenate([p.midpoint_losses_W for p in ps],
                                                       axis=1))
    first = laps[0].solution
    return replace(first, lap_time_s=float(sum(r.solution.lap_time_s for r in laps)),
                   energy_used_J=float(sum(r.solution.energy_used_J for r in laps)),
                   profile=profile, sensitivities=None)


def check_request(track: Track, cfg: Config, laps: int, method: str | Method = "stacked",
                  start_degC=None, stint_budget_J: float | None = None,
                  neutralisation: NeutralisedLap | None = None, entry: Entry | None = None
                  ) -> tuple[Method, np.ndarray]:
    """The method and the start state (6,) [degC] of a stint ``plan_stint`` can plan, or a
    ConfigError that says what to change."""
    m = METHODS.get(method, method) if isinstance(method, str) else method
    if not isinstance(m, Method):
        raise ConfigError(f"stint method {method!r}; allowed: " + ", ".join(METHODS))
    most = min(MAX_LAPS, MAX_NODES // track.n_points)
    if not 1 <= laps <= most:
        raise ConfigError(f"--laps {laps}; allowed: 1 to {most} (at most {MAX_LAPS}, and "
                          f"{MAX_NODES} grid nodes in all)")
    if stint_budget_J is not None and not m.energy_totals:
        raise ConfigError(f"a stint budget (--stint-energy-mj) with the {m.name} method; "
                          "allowed: --method stacked (the others plan per-lap energy)")
    if stint_budget_J is not None and not stint_budget_J > 0:
        raise ConfigError(f"--stint-energy-mj {stint_budget_J / 1e6:g}; allowed: > 0")
    if (neutralisation is not None or entry is not None) and not m.neutralises:
        raise ConfigError(f"a neutralisation with the {m.name} method; allowed: "
                          "--method stacked")
    if neutralisation is not None:
        if not 1 <= neutralisation.lap <= laps:
            raise ConfigError(f"neutralisation on lap {neutralisation.lap}; allowed: 1 to "
                              f"{laps}")
        cap = neutralisation.cap.cap_mps
        if not MIN_CAP_MPS <= cap <= cfg.vehicle.top_speed_mps:
            raise ConfigError(f"neutralisation speed {cap * 3.6:g} km/h; allowed: "
                              f"{MIN_CAP_MPS * 3.6:g} to the car's top speed "
                              f"{cfg.vehicle.top_speed_mps * 3.6:.0f} km/h")
    limits = tn.planning_limits_degC(cfg.thermal)
    start = (np.full(6, cfg.thermal.coolant_temperature_degC) if start_degC is None
             else np.asarray(start_degC, dtype=float).reshape(6))
    if np.any(start > limits) or np.any(start < -50.0):
        bad = int(np.argmax(np.maximum(start - limits, -50.0 - start)))
        raise ConfigError(f"start temperature {NODE_NAMES[bad]} = {start[bad]:g} degC; "
                          f"allowed: -50 degC to the node's planning limit {limits[bad]:g} degC")
    return m, start


def plan_stint(track: Track, cfg: Config, laps: int, method: str | Method = "stacked",
               start_degC=None, stint_budget_J: float | None = None,
               progress: Say | None = None, neutralisation: NeutralisedLap | None = None,
               full_budget_J: float | None = None, entry: Entry | None = None) -> StintResult:
    """A stint of ``laps`` laps of ``track`` from ``start_degC`` (6,) [degC] (default: the
    coolant's temperature, a cold start), each lap with ``battery.energy_budget_J`` or the
    stint with ``stint_budget_J`` [J] (what is left of ``full_budget_J``, if given, the
    budget of a stint already under way), under a ``neutralisation`` if given; a flying stint
    whose end meets its start (8), or one from the line at a given speed (``entry``, a stint
    already under way). Raises ConfigError for a bad request and the solver's
    InfeasibleError/SolveError."""
    say = progress or (lambda msg: None)
    m, start = check_request(track, cfg, laps, method, start_degC, stint_budget_J,
                             neutralisation, entry)
    grid = track.repeated(laps)
    if neutralisation is not None:
        grid = grid.capped(neutralisation.cap_on(track, laps))
    t0 = time.perf_counter()
    solves: list[Solve] = []
    allot = _allotment(cfg, track.n_points, laps, stint_budget_J, full_budget_J)
    planned = m.plan(track, grid, cfg, laps, start, Layout(allot, entry), say, solves)
    sol = planned.solution if isinstance(planned, LapResult) else _joined(planned, track)
    v, w, p = motor_operating_point(sol, cfg)
    temps = tn.simulate(cfg.thermal, sol.profile.cell_m, v, w, p, start)
    lap = LapResult(solution=sol, thermal=FromState(start),
                    converged=all(s.converged for s in solves),
                    history=(planned.history if isinstance(planned, LapResult)
                             else tuple(h for r in planned for h in r.history)),
                    wall_time_s=time.perf_counter() - t0, temperatures_degC=temps,
                    planned_temperatures_degC=sol.profile.theta_degC)
    n = track.n_points
    energy = sol.profile.F_i_N * sol.profile.cell_m            # drawn over each cell [J]
    per_lap = tuple(
        StintLap(lap_time_s=float(np.sum(sol.profile.dt_s[k * n:(k + 1) * n])),
                 energy_used_J=float(np.sum(energy[k * n:(k + 1) * n])),
                 start_temperature_degC=temps[:, k * n].copy(),
                 end_temperature_degC=temps[:, (k + 1) * n].copy(),
                 max_temperature_degC=np.max(temps[:, k * n:(k + 1) * n + 1], axis=1))
        for k in range(laps))
    return StintResult(method=m.name, track=grid, lap_nodes=n, lap=lap, laps=per_lap,
                       solves=tuple(solves), wall_time_s=time.perf_counter() - t0,
                       allotment=allot, energy_J=energy)


@dataclass(frozen=True)
class NeutralisationCase:
    """What a neutralisation of lap ``lap`` does to a planned stint: laps ``lap`` to N
    re-planned (``stint``) from the state the plan reaches at the start of that lap (its
    temperatures, and what is left of a stint budget), the lap under the cap."""

    lap: int
    stint: StintResult
    total_time_s: float          # the laps before it as planned, then the re-planned ones


def neutralisation_table(track: Track, cfg: Config, planned: StintResult, cap_mps: float,
                         stint_budget_J: float | None = None,
                         progress: Say | None = None) -> list[NeutralisationCase]:
    """For every lap k of the stacked stint ``planned``: the stint re-planned under a
    neutralisation of lap k (``cap_mps`` over all of it), the new targets of laps k to N.
    The state at the line is the plan's: its re-simulated temperatures (held within the
    planning limits, which they may exceed by the re-simulation's error), its speed (at most
    the cap: the car slowed before the line) and what is left of a stint budget; the stint
    ends no faster than the plan does."""
    say = progress or (lambda msg: None)
    laps, n = len(planned.laps), track.n_points
    v = planned.lap.solution.profile.v_mps
    cases = []
    for k in range(1, laps + 1):
        before = planned.laps[:k - 1]
        left = (None if stint_budget_J is None
                else stint_budget_J - sum(x.energy_used_J for x in before))
        say(f"neutralisation on lap {k} of {laps}:")
        sub = plan_stint(track, cfg, laps - k + 1, "stacked",
                         start_degC=_state(cfg, planned.laps[k - 1].start_temperature_degC),
                         stint_budget_J=left, full_budget_J=stint_budget_J,
                         neutralisation=NeutralisedLap(lap=1, cap=SpeedCap(cap_mps)),
                         entry=Entry(v0_mps=min(v[(k - 1) * n], cap_mps), v_end_max_mps=v[0]),
                         progress=lambda m: say("  " + m))
        total = sum(x.lap_time_s for x in before) + sub.total_time_s
        cases.append(NeutralisationCase(lap=k, stint=sub, total_time_s=total))
        say(f"  stint {total:.2f} s ({total - planned.total_time_s:+.2f} s)")
    return cases


def stint_targets(result: StintResult, cfg: Config, first_lap: int = 0,
                  solve_time_s: float = 0.0) -> StintTargets:
    """The planner's targets (``core.signals.StintTargets``) from a stint planned with a
    budget per lap: per lap, the re-simulated temperatures (within the planning limits),
    what is left of the lap's allocation and the speed, at its nodes and its end."""
    n, laps = result.lap_nodes, len(result.laps)
    p = result.lap.solution.profile
    limits = tn.planning_limits_degC(cfg.thermal)
    theta = np.minimum(result.lap.temperatures_degC, limits[:, None])    # (6, laps n + 1)
    v = np.append(p.v_mps, p.v_mps[-1])
    nodes = [slice(k * n, (k + 1) * n) for k in range(laps)]          # a lap's nodes
    ends = [slice(k * n, (k + 1) * n + 1) for k in range(laps)]       # ... and its end
    binds = np.array([np.max(theta[:, k * n:], axis=1) for k in range(laps)]) \
        >= limits - TARGET_BINDS_K
    return StintTargets(
        first_lap=int(first_lap), lap_length_m=result.track.length_m / laps,
        s_m=p.s_m[:n].copy(), theta_degC=np.stack([theta[:, sl] for sl in ends]),
        E_b_J=np.stack([np.append(p.E_b_J[sl], p.E_b_J[sl][-1] - result.energy_J[sl][-1])
                        for sl in nodes]),
        v_mps=np.stack([v[sl] for sl in ends]),
        lap_times_s=tuple(x.lap_time_s for x in result.laps),
        energy_J=tuple(x.energy_used_J for x in result.laps),
        limits_degC=limits, binds=binds, solve_time_s=float(solve_time_s))
