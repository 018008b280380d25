"""Receding-horizon Algorithm 1: what the planner node computes (pure core, no ROS).

The online planner keeps a *reference plan*, the offline long-run optimum (Algorithm 1 with
theta(0) = theta(S), thesis II-F) on the planner's grid, and re-plans from the measured state:

- the horizon starts at the first grid node ahead of the car and covers one lap (default:
  the rest of this lap and over the line into the next one up to the car's position) or
  ``planner.horizon_m``;
- the network starts at the measured node temperatures and must end no hotter than the
  reference lap's periodic temperatures there (or than now, if hotter): the long-run
  condition at the end of the horizon, so every plan leaves a sustainable state;
- the battery starts with what is left of this lap's allocation, the next lap's allocation
  (``battery.energy_budget_J``, as in the thesis' energy per lap) begins at the line, and the
  horizon ends with at least the reference's energy there;
- the node losses are the model's scaled by the loss estimator's correction
  (``VehicleState.loss_scale``, ``core.estimation``), so every replan uses the model as
  learnt so far;
- Problem 3 is solved at the previous plan's speed (warm start) ``planner.replan_iterations``
  times (one by default: a real-time iteration of Algorithm 1, which converges over
  successive replans since the horizon moves little between them).

A ``Plan`` is indexed by the position along the lap, so setpoints are taken at the measured
position whatever the plan's age.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from lap_planner.core.errors import SolveError
from lap_planner.core.models import battery as bt
from lap_planner.core.models.battery import RaceEnergy
from lap_planner.core.models.motor import max_motor_force_N
from lap_planner.core.models import thermal as tn
from lap_planner.core.models.scenario import SCENARIOS
from lap_planner.core.models.transmission import transmission
from lap_planner.core.ocp import Entry, Horizon, OCPSolution, horizon_blocks, solve_blocks
from lap_planner.core.params import NODE_NAMES, Config
from lap_planner.core.race_control import SpeedCap
from lap_planner.core.scp import solve_lap
from lap_planner.core.signals import Plan, PeriodicTargets, StintTargets, VehicleState
from lap_planner.core.stint import plan_stint, stint_targets
from lap_planner.core.track import Track, load_track, max_speed_profile

# how far a race's first measured state may be from the grid state its first stint plan was
# made from: speed [m/s], any node [K], battery [share of it]
GRID_TOLERANCE = (2.0, 2.0, 0.01)


def corrected(cfg: Config, state: VehicleState) -> Config:
    """``cfg`` as the estimator corrects it (``state``): each node's losses Q_i scaled by its
    loss scale (alpha_i Q_i stays PSD, Problem 3 stays convex) and the thermal margins it
    allows; ``cfg`` itself without an estimate."""
    th = cfg.thermal
    if state.loss_scale is not None and any(a != 1.0 for a in state.loss_scale):
        th = dataclasses.replace(th, losses=th.losses.scaled(state.loss_scale))
    if state.margin_degC is not None:
        th = dataclasses.replace(th, margin_degC=dataclasses.replace(
            th.margin_degC, **dict(zip(NODE_NAMES, map(float, state.margin_degC)))))
    return cfg if th is cfg.thermal else dataclasses.replace(cfg, thermal=th)


@dataclass
class Replanner:
    """Builds and solves the horizon problems on the planner's own grid (``planner.ds_m``)."""

    cfg: Config
    track: Track = field(init=False)
    v_max_mps: np.ndarray = field(init=False)
    _fine: tuple | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        c = self.cfg
        self.track = load_track(c.track.name, c.planner.ds_m, c.track.curvature_smoothing_m)
        self.v_max_mps = self.track.v_max_mps(c.vehicle, c.mass_kg)

    @property
    def lap_length_m(self) -> float:
        return self.track.length_m

    def v_max_at(self, s_m: float) -> float:
        return float(self.track.at(self.v_max_mps, s_m))

    def track_v_max_at(self, s_m: float) -> float:
        """v_max at ``s_m`` on the track's own grid (``track.ds_m``; a coarser planner grid's
        linear reading is faster out of a corner than the car may go); the planner grid's
        own when the two are one (the default), loaded once otherwise."""
        if self._fine is None:
            c = self.cfg
            if c.track.ds_m == c.planner.ds_m:
                self._fine = (self.track, self.v_max_mps)
            else:
                fine = load_track(c.track.name, c.track.ds_m, c.track.curvature_smoothing_m)
                self._fine = (fine, fine.v_max_mps(c.vehicle, c.mass_kg))
        track, v_max = self._fine
        return float(track.at(v_max, s_m))

    def reference(self) -> Plan:
        """The offline long-run optimum (Algorithm 1) on the planner grid, as a closed plan."""
        t0 = time.perf_counter()
        lap = solve_lap(self.track, self.cfg, SCENARIOS["long-run"])
        p = lap.solution.profile
        self.fix_ratio(lap.solution.design_ratio)
        return Plan(start_m=0.0, lap_length_m=self.lap_length_m, d_m=p.s_m.copy(),
                    t_s=p.t_s, v_mps=p.v_mps, F_m_N=p.F_m_N, gamma=p.gamma, E_b_J=p.E_b_J,
                    theta_degC=lap.temperatures_degC[:, :-1], closed=True, source="reference",
                    solve_time_s=time.perf_counter() - t0, iterations=len(lap.history),
                    status="converged" if lap.converged else "not converged",
                    lap_time_s=lap.solution.lap_time_s,
                    E_end_J=self.cfg.battery.energy_budget_J - lap.solution.energy_used_J,
                    design_ratio=lap.solution.design_ratio, prices=lap.solution.sensitivities)

    def stint(self, state: VehicleState, laps: int) -> StintTargets:
        """The stint plan of the ``laps`` laps still to race (``core.stint``, stacked) on the
        planner grid from the measured state as if at the line (the model as the estimator
        corrects it, the speed the car has), as the replans' targets."""
        t0 = time.perf_counter()
        cfg = corrected(self.cfg, state)
        top = float(self.v_max_mps[0])
        race_energy = RaceEnergy.of(cfg)
        budget = reserve = None
        k = state.energy_scale
        if not race_energy.refilled_at_line:     # what is left of the race's one budget, but
            reserve = cfg.planner.stint_reserve_fraction * race_energy.capacity_J  # a reserve,
            budget = max(float(state.energy_J) - reserve, 0.0) / k     # in the model's terms
        result = plan_stint(self.track, cfg, laps, "stacked",
                            start_degC=np.minimum(state.theta_degC,
                                                  tn.planning_limits_degC(cfg.thermal)),
                            stint_budget_J=budget, full_budget_J=race_energy.capacity_J / k,
                            entry=Entry(v0_mps=min(max(state.v_mps, 1.0), top),
                                        v_end_max_mps=top))
        targets = stint_targets(result, cfg, state.lap, time.perf_counter() - t0)
        if reserve is not None:          # the targets in the battery's terms, reserve and all
            targets = dataclasses.replace(targets, E_b_J=targets.E_b_J * k + reserve,
                                          energy_J=tuple(e * k for e in targets.energy_J))
        return targets

    def grid_state(self) -> VehicleState:
        """The state a race starts from as the planner expects it (the first stint plan's,
        made before the start): at the line at ``planner.start_speed_mps`` (at most v_max
        there), the motor at the model's coolant temperature, the battery full."""
        cfg = self.cfg
        return VehicleState(s_m=0.0, v_mps=min(cfg.planner.start_speed_mps,
                                               float(self.v_max_mps[0])),
                            theta_degC=np.full(6, cfg.thermal.coolant_temperature_degC),
                            energy_J=RaceEnergy.of(cfg).capacity_J, lap=0)

    def off_grid(self, state: VehicleState) -> str | None:
        """How a measured first state is not the one ``grid_state`` expected (None if it
        is, within GRID_TOLERANCE): a stint plan made from the grid is then made again."""
        grid = self.grid_state()
        dv_mps, dtheta_K, de = GRID_TOLERANCE
        hot = np.abs(np.asarray(state.theta_degC) - grid.theta_degC)
        if abs(state.v_mps - grid.v_mps) > dv_mps:
            return f"speed {state.v_mps:.1f} m/s, not {grid.v_mps:.1f}"
        if np.max(hot) > dtheta_K:
            k = int(np.argmax(hot))
            return (f"{NODE_NAMES[k]} at {state.theta_degC[k]:.1f} degC, not "
                    f"{grid.theta_degC[k]:.1f}")
        if abs(state.energy_J - grid.energy_J) > de * grid.energy_J:
            return f"battery {state.energy_J / 1e6:.2f} MJ, not {grid.energy_J / 1e6:.2f}"
        return None

    def fix_ratio(self, ratio: float) -> None:
        """The car's gear ratio (FGT gamma_1, CVT gamma_max) is a design choice made once, by
        the reference plan: replans keep it fixed."""
        self.cfg = transmission(self.cfg).fixing_ratio(self.cfg, ratio)

    def horizon_nodes(self, s_m: float) -> tuple[np.ndarray, bool]:
        """Grid indices of the horizon starting at the first node ahead of ``s_m``, and
        whether it is one whole lap (closed)."""
        tr = self.track
        n_lap, cell = tr.n_points, tr.cell_m
        i0 = int(np.searchsorted(tr.s_m, s_m % self.lap_length_m - 1e-9 * cell.min())) % n_lap
        h = self.cfg.planner.horizon_m
        if h <= 0 or h >= self.lap_length_m:
            n = n_lap
        else:                       # the fewest nodes whose cells cover h (at least 4)
            reach = np.cumsum(np.roll(cell, -i0))
            n = min(n_lap, max(4, int(np.searchsorted(reach, h * (1 - 1e-12))) + 1))
        return (i0 + np.arange(n)) % n_lap, n == n_lap

    def far_nodes(self, idx: np.ndarray) -> np.ndarray:
        """Which of the horizon's nodes ``idx`` a replan keeps (positions into ``idx``): every
        node over the first ``planner.near_m``, then one per ``planner.far_ds_m`` (whole
        cells of the planner grid), and always the line, where the next lap's energy begins.
        Far cells are replanned many times before the car reaches them: they shape the
        setpoints only through what the plan leaves for later (README, "Nodes": planner)."""
        p, cell = self.cfg.planner, self.track.cell_m[idx]
        if p.far_ds_m <= 1.5 * cell.max():
            return np.arange(idx.size)
        start = np.concatenate([[0.0], np.cumsum(cell[:-1])])
        slack = 1e-3 * cell.min()                  # a lap's cells are whole only to rounding
        keep, last = [], -np.inf
        for j in range(idx.size):
            if start[j] <= p.near_m + slack or idx[j] == 0 \
                    or start[j] - last >= p.far_ds_m - slack:
                keep.append(j)
                last = start[j]
        return np.asarray(keep)

    def reachable_mps(self, cfg: Config, state: VehicleState, previous: Plan,
                      s0_m: float) -> float:
        """The fastest the first node of a horizon at ``s0_m`` may plan: as fast as the car
        can be there from its measured state, the motor envelope's force at its speed (at the
        last plan's ratio there; it only falls as the car gets faster) over the distance, drag
        and grade left out (an upper bound).
        Problem 3 would leave the first node's speed free: faster, its kinetic energy came for
        free, and under a binding energy budget a replan spent it on regeneration (its first
        node braked with the motor while the car, far slower, came to a standstill behind
        it). No lower bound: one from the braking envelope changed no lap (72.85 s either
        way) and made a replan infeasible where a car too fast for what is ahead must slow
        down more than the plan's braking allows."""
        ahead = (s0_m - state.s_m) % self.lap_length_m
        v = max(float(state.v_mps), 1.0)
        gamma = float(previous.sample(s0_m)["gamma"])
        accel = float(max_motor_force_N(cfg, gamma, v)) / cfg.mass_kg
        return float(np.sqrt(v * v + 2.0 * accel * ahead))

    @staticmethod
    def to_flag(idx: np.ndarray) -> np.ndarray:
        """The horizon ``idx`` cut at the line (the race's last lap: nothing to plan past the
        flag), unless that leaves it fewer than 4 nodes (the last metres before it)."""
        at_line = np.flatnonzero(idx[1:] == 0)
        return idx[:at_line[0] + 1] if at_line.size and at_line[0] + 1 >= 4 else idx

    @staticmethod
    def _race_energy_end(cfg: Config, stint: StintTargets | None, reference: Plan,
                         energy0: float, ref_start: dict, ref_end: dict, at_end: float,
                         line: int | None) -> float:
        """The energy a horizon must leave of the race's one budget: the stint plan's there
        (which holds the race's reserve back until the flag), so a car that has drawn more
        than planned draws less over the horizon, and one that has saved spends it; but it
        never asks to win back more than half of what the plan draws over the horizon.
        Before the first stint plan: what the reference lap draws over the horizon."""
        if stint is not None:
            planned = float(ref_start["E_b_J"]) - float(ref_end["E_b_J"])
            e_end = min(float(ref_end["E_b_J"]), energy0 - 0.5 * max(planned, 0.0))
        elif line is None:
            e_end = energy0 - (float(ref_start["E_b_J"]) - at_end)
        else:
            e_end = energy0 - (float(ref_start["E_b_J"]) - reference.E_end_J) \
                - (cfg.battery.energy_budget_J - float(ref_end["E_b_J"]))
        return max(0.0, e_end)

    def _horizon_track(self, idx: np.ndarray, closed: bool) -> tuple[Track, np.ndarray]:
        """The horizon ``idx`` as a track from its start on the nodes ``far_nodes`` keeps.
        A kept node owns the planner nodes nearer to it than to its neighbours (as every grid
        is sampled, ``Track.on_grid``): their tightest curvature; a cell's grade is the mean
        over the cells it absorbs (its height change)."""
        tr, keep = self.track, self.far_nodes(idx)
        fine = tr.cell_m[idx]
        start = np.concatenate([[0.0], np.cumsum(fine[:-1])])
        at = start[keep]
        owner = np.searchsorted(0.5 * (at[:-1] + at[1:]), start, side="right")
        if closed:                         # past the last node's half: the start's, a lap on
            owner[start >= 0.5 * (at[-1] + fine.sum())] = 0
        kappa = tr.curvature_1pm[idx]
        tight, total = np.zeros(keep.size), np.zeros(keep.size)
        np.maximum.at(tight, owner, np.abs(kappa))
        np.add.at(total, owner, kappa)
        cells = np.add.reduceat(fine, keep)
        return Track(name=f"{tr.name}@{tr.s_m[idx[0]]:.0f}m", length_m=float(cells.sum()),
                     s_m=np.concatenate([[0.0], np.cumsum(cells[:-1])]),
                     curvature_1pm=np.where(total < 0, -tight, tight),
                     grade_rad=np.add.reduceat(tr.grade_rad[idx] * fine, keep) / cells,
                     xy_m=tr.xy_m), keep

    def replan(self, state: VehicleState, previous: Plan, reference: Plan,
               stint: StintTargets | None = None) -> Plan | None:
        """Problem 3 from ``state`` over the horizon, warm-started at ``previous``'s speed,
        ending on the ``stint`` plan's targets for the lap it ends in if given, else on the
        reference lap's (the long-run rule). None when nothing is left to plan: a race on
        one budget whose horizon would begin past the flag (the car in the last cell before
        it; ``previous`` takes it there). Raises SolveError/InfeasibleError when it fails."""
        t0 = time.perf_counter()
        cfg, track = corrected(self.cfg, state), self.track
        race_energy = RaceEnergy.of(cfg)
        idx, closed = self.horizon_nodes(state.s_m)
        over = idx[0] == 0 and state.s_m % self.lap_length_m > 0.5 * track.cell_m[-1]
        lap = state.lap + int(over)               # the lap of the horizon's first node
        if stint is not None and not race_energy.refilled_at_line:
            if lap >= stint.first_lap + stint.laps:
                return None
            if stint.is_last(lap):
                idx, closed = self.to_flag(idx), False
        end_s = (track.s_m[idx[-1]] + track.cell_m[idx[-1]]) % self.lap_length_m
        ends_at_line = (idx[-1] + 1) % track.n_points == 0
        sub, keep = self._horizon_track(idx, closed)
        v_max = self.v_max_mps[idx[keep]]
        if keep.size < idx.size:                 # far cells: their envelope on their cells
            v_max = np.where(np.diff(np.append(keep, idx.size)) == 1, v_max,
                             max_speed_profile(sub, cfg.vehicle, cfg.mass_kg, closed))
        if state.speed_cap is not None:          # a neutralisation: the cap, braked into
            v_max = np.minimum(v_max, max_speed_profile(
                sub, cfg.vehicle, cfg.mass_kg, closed,
                cap_mps=state.speed_cap.on(track.s_m[idx[keep]])))
        idx = idx[keep]
        s_nodes = track.s_m[idx]
        v0_max = min(self.reachable_mps(cfg, state, previous, s_nodes[0]), float(v_max[0]))
        line = int(np.flatnonzero(idx == 0)[0]) if 0 in idx[1:] else None
        targets = stint or PeriodicTargets(reference)
        ref_start = targets.sample(lap, s_nodes[0])
        end_lap = lap + int(line is not None)
        ref_end = targets.sample(end_lap, self.lap_length_m if ends_at_line else end_s)
        at_end = targets.E_end_J(lap) if ends_at_line else float(ref_end["E_b_J"])
        energy0 = float(state.energy_J)
        whole, scale, floor = None, 1.0, 0.0
        if not race_energy.refilled_at_line:      # one budget for the race, in the model's
            scale = state.energy_scale            # terms: the car draws k times its plans'
            e_end = self._race_energy_end(cfg, stint, reference, energy0, ref_start, ref_end,
                                          at_end, line)
            # the reserve is kept all the way, not only at the horizon's end (``Allotment``)
            floor = min(cfg.planner.stint_reserve_fraction * race_energy.capacity_J, e_end,
                        energy0) / scale
            e_end /= scale
            energy0, whole = energy0 / scale, race_energy.capacity_J / scale
        else:
            if over:         # the first node is over the line: the next lap's allocation, and
                energy0 = cfg.battery.energy_budget_J   # what this lap left is no more
            if line is not None:
                e_end = float(ref_end["E_b_J"])
            else:            # no line: keep the surplus or deficit the car has against the ref
                e_end = max(0.0, min(at_end, energy0 - (float(ref_start["E_b_J"]) - at_end)))
        horizon = Horizon(theta0_degC=np.asarray(state.theta_degC, dtype=float),
                          theta_end_max_degC=targets.end_temperature_degC(
                              end_lap, ref_end, ref_start, state.theta_degC,
                              reference.sample(end_s)["theta_degC"]),
                          energy0_J=energy0, energy_end_min_J=e_end,
                          line_node=None if whole else line, whole_budget_J=whole,
                          v0_max_mps=v0_max, energy_floor_J=floor)
        blocks = horizon_blocks(horizon, closed, float(ref_end["v_mps"]))
        last = previous.sample(s_nodes)
        vbar, gbar = np.clip(last["v_mps"], 1.0, v_max), last["gamma"]
        hot = cfg.thermal.losses.temperature_dependent
        tbar = np.asarray(last["theta_degC"], dtype=float).reshape(6, -1) if hot else None
        sol, dv, done = None, None, 0
        # replans charge every cell the trapezoid's heat (never cooler than the plant's): the
        # cell averages of Algorithm 1 cost a replan 40 % at 30 m cells, and the plan's
        # predictions come from the re-simulation (``_plan``), which averages every cell
        flat = np.zeros(idx.size)
        for solves in range(1, cfg.planner.replan_iterations + 1):
            done = solves
            sol = solve_blocks(sub, cfg, blocks, v_max_mps=v_max, vbar_mps=vbar, averaged=flat,
                               gammabar=gbar, thetabar=tbar)
            v = sol.profile.v_mps
            if not np.all(np.isfinite(v)):
                raise SolveError("the horizon problem returned a non-finite speed profile")
            dv = float(np.max(np.abs(v - vbar)))
            if dv < cfg.algorithm.tolerance_mps:
                break
            vbar, gbar = np.clip(v, 1.0, v_max), sol.profile.gamma
            tbar = sol.profile.theta_degC[:, :-1] if hot else None
        return self._plan(cfg, sol, s_nodes[0], closed, horizon, time.perf_counter() - t0,
                          done, dv, state.speed_cap, scale)

    def _plan(self, cfg: Config, sol: OCPSolution, start_m: float, closed: bool,
              horizon: Horizon, solve_time_s: float, iterations: int, dv: float | None,
              speed_cap: SpeedCap | None, energy_scale: float) -> Plan:
        p = sol.profile
        # temperatures and battery re-simulated with the exact models from the measured state
        v, w, pm = p.v_mps, p.omega_m_radps, p.P_m_W / cfg.motor.count
        theta = tn.simulate(cfg.thermal, p.cell_m, v, w, pm, horizon.theta0_degC)[:, :-1]
        _, energy = bt.discharge(cfg, p.F_b_N * v, p.dt_s, soe_dependent=True,
                                 allotment=horizon.allotment(cfg, v.size))
        energy = energy * energy_scale                  # in the battery's terms
        return Plan(start_m=float(start_m), lap_length_m=self.lap_length_m,
                    d_m=p.s_m.copy(), t_s=p.t_s, v_mps=v, F_m_N=p.F_m_N, gamma=p.gamma,
                    E_b_J=energy[:-1], theta_degC=theta, closed=closed, source="replan",
                    solve_time_s=solve_time_s, iterations=iterations, status=sol.stats.status,
                    dv_inf_mps=dv, lap_time_s=sol.lap_time_s, E_end_J=float(energy[-1]),
                    design_ratio=sol.design_ratio, speed_cap=speed_cap,
                    energy_scale=float(energy_scale), prices=sol.sensitivities)
